//! `moco eval vocabulary`: does a text-only take do what its prompt says?
//!
//! Each prompt (phrased as users write them) names an action and a kinematic test of it
//! on the take's world joints (Z up, metres, floor at z = 0, 20 fps): pelvis height,
//! hands near the floor, feet off the floor together, heading change, travel in the
//! body's own frame, and so on. Every test is checked on real capture first
//! ([`RealCheck`]): a CMU trial of the action passes, and a walk (or, for the tests a walk
//! should pass, a clip standing in place) fails; `moco eval vocabulary --check-real` and
//! `tests/vocabulary.rs` run those checks.

use glam::Vec3;

use super::metrics::FPS;

/// The 24 SMPL joints of one frame, world space.
pub type Joints = [Vec3; 24];

const PELVIS: usize = 0;
const L_KNEE: usize = 4;
const R_KNEE: usize = 5;
const NECK: usize = 12;
const HEAD: usize = 15;
const L_SHOULDER: usize = 16;
const R_SHOULDER: usize = 17;
const L_WRIST: usize = 20;
const R_WRIST: usize = 21;
const FEET: [usize; 4] = [7, 8, 10, 11];
const L_FOOT: [usize; 2] = [7, 10];
const R_FOOT: [usize; 2] = [8, 11];

/// A body side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
    Either,
}

/// A direction in the body's starting frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    Forward,
    Backward,
    Left,
    Right,
}

/// The kinematic tests.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Test {
    /// The pelvis stays at least `drop_m` below standing height for `secs` (sit, squat).
    PelvisLow { drop_m: f32, secs: f32 },
    /// Low pelvis within the take, then standing again at its end (sit down and stand up,
    /// squats).
    DownAndUp,
    /// Starts low (sitting, lying, kneeling) and ends standing.
    StandUp,
    /// Lying: the torso within 35° of horizontal with the pelvis below 0.4 m, for 0.5 s.
    LieDown,
    /// A knee within 0.15 m of the floor for 0.5 s.
    Kneel,
    /// Both hands within 0.25 m of the floor on 30 % of frames and travel ≥ 0.3 m.
    Crawl,
    /// `count` flight phases: all feet above 6 cm for ≥ 0.1 s.
    Flight { count: usize },
    /// Flight phases on one foot: `count` flights, the other foot up (≥ 10 cm) on 35 %.
    HopOneFoot { count: usize },
    /// Two cycles of hands above the head with the feet apart, back to together.
    JumpingJacks,
    /// A foot ≥ 0.45 m above the floor while the other is down.
    Kick,
    /// A wrist ≥ 0.45 m in front of the shoulders at chest height, moving ≥ 2 m/s.
    Punch,
    /// A wrist ≥ 4 m/s with the hand above the shoulder in the half second before.
    Throw,
    /// A hand below 0.35 m, standing again at the end (pick something up).
    PickUp,
    /// A hand of `side` (or both hands) above the head for 0.5 s.
    HandsUp { side: Side, both: bool },
    /// A hand above the shoulder swinging side to side (≥ 3 reversals of ≥ 4 cm).
    Wave,
    /// The torso tips ≥ 35° forward while the pelvis stays high (bow, bend over).
    Bow,
    /// Net heading change of at least `min_deg` (signed: + left, − right; 0 either way).
    Turn { min_deg: f32, side: Side },
    /// Travel ≥ `min_m` in `dir` of the starting frame, more than across it, facing
    /// within 60° of the start.
    Travel { dir: Direction, min_m: f32 },
    /// Mean planar speed of the root at least `min_mps` (a run, a jog).
    Speed { min_mps: f32 },
    /// One foot off the floor (≥ 8 cm) for 2 s with travel under 0.5 m.
    BalanceOneLeg,
    /// A foot ≥ 0.3 m high while travelling ≥ 0.5 m (step over, high steps).
    HighStep,
    /// The pelvis rises ≥ 0.25 m over its start, or both feet stay ≥ 0.2 m up for 1 s.
    Climb,
    /// From standing to the pelvis below 0.5 m with the torso tipped ≥ 45°.
    Fall,
    /// Both hands ≥ 0.35 m in front of the pelvis and ≥ 0.6 m up for 0.5 s (push).
    PushForward,
    /// A hand within 0.2 m of the head for 0.5 s (drink, salute, phone).
    HandToHead,
    /// The hands meet (≤ 0.12 m) in front of the chest twice (clap).
    Clap,
    /// Moves in place rhythmically: ≥ 1 m/s of mean wrist speed or ≥ 270° of turning
    /// with the root within 2 m of the start (dance).
    Dance,
}

/// One prompt of the benchmark.
#[derive(Clone, Debug)]
pub struct VocabularyPrompt {
    pub prompt: std::borrow::Cow<'static, str>,
    pub action: &'static str,
    pub test: Test,
    pub secs: f32,
}

/// Where a test is shown to hold on real capture: a CMU trial (a span of its frames at
/// 20 fps after retargeting) that must pass, and one that must fail.
#[derive(Clone, Debug)]
pub struct RealCheck {
    pub action: &'static str,
    pub pass: (&'static str, f32, f32),
    pub fail: (&'static str, f32, f32),
}

/// Pelvis height of our skeleton standing (m), measured on the rest pose.
pub fn standing_pelvis_m() -> f32 {
    let s = crate::body::Skeleton::rest();
    let rest = s.rest_positions();
    let floor = FEET.iter().map(|&j| rest[j].z).fold(f32::INFINITY, f32::min);
    rest[PELVIS].z - floor
}

/// Measures on a take that the tests share.
pub struct Kinematics {
    pub joints: Vec<Joints>,
    pub stand_m: f32,
    /// Facing direction (unit, XY) per frame.
    pub facing: Vec<Vec3>,
}

fn flat(v: Vec3) -> Vec3 {
    Vec3::new(v.x, v.y, 0.0)
}

impl Kinematics {
    pub fn new(joints: Vec<Joints>) -> Kinematics {
        let facing = joints
            .iter()
            .map(|j| {
                // Our skeleton's left is +Y when it faces +X (Z up).
                let across = flat(j[1] - j[2]);
                let f = across.cross(Vec3::Z);
                if f.length() > 1e-6 {
                    f.normalize()
                } else {
                    Vec3::X
                }
            })
            .collect();
        Kinematics {
            joints,
            stand_m: standing_pelvis_m(),
            facing,
        }
    }

    fn n(&self) -> usize {
        self.joints.len()
    }
    fn frames(&self, secs: f32) -> usize {
        ((secs * FPS).round() as usize).max(1)
    }
    fn foot_h(&self, t: usize, foot: &[usize]) -> f32 {
        foot.iter().map(|&k| self.joints[t][k].z).fold(f32::INFINITY, f32::min)
    }
    fn lowest_foot(&self, t: usize) -> f32 {
        self.foot_h(t, &FEET)
    }
    fn torso_tilt_deg(&self, t: usize) -> f32 {
        let v = self.joints[t][NECK] - self.joints[t][PELVIS];
        v.angle_between(Vec3::Z).to_degrees()
    }
    /// Longest run of consecutive frames where `f` holds.
    fn longest(&self, f: impl Fn(usize) -> bool) -> usize {
        let (mut best, mut run) = (0, 0);
        for t in 0..self.n() {
            if f(t) {
                run += 1;
                best = best.max(run);
            } else {
                run = 0;
            }
        }
        best
    }
    /// Number of runs of ≥ `min` frames where `f` holds.
    fn runs(&self, min: usize, f: impl Fn(usize) -> bool) -> usize {
        let (mut count, mut run) = (0, 0);
        for t in 0..=self.n() {
            if t < self.n() && f(t) {
                run += 1;
            } else {
                if run >= min {
                    count += 1;
                }
                run = 0;
            }
        }
        count
    }
    fn share(&self, f: impl Fn(usize) -> bool) -> f32 {
        (0..self.n()).filter(|&t| f(t)).count() as f32 / self.n().max(1) as f32
    }
    /// Mean of `f` over the last `secs`.
    fn tail_mean(&self, secs: f32, f: impl Fn(usize) -> f32) -> f32 {
        let k = self.frames(secs).min(self.n());
        (self.n() - k..self.n()).map(f).sum::<f32>() / k.max(1) as f32
    }
    fn head_mean(&self, secs: f32, f: impl Fn(usize) -> f32) -> f32 {
        let k = self.frames(secs).min(self.n());
        (0..k).map(f).sum::<f32>() / k.max(1) as f32
    }
    fn pelvis(&self, t: usize) -> f32 {
        self.joints[t][PELVIS].z
    }
    fn heading(&self, t: usize) -> f32 {
        self.facing[t].y.atan2(self.facing[t].x)
    }
    /// Net signed heading change (unwrapped), degrees.
    fn heading_change_deg(&self) -> f32 {
        let mut total = 0.0f32;
        for t in 1..self.n() {
            total += crate::body::rotation::wrap_angle(self.heading(t) - self.heading(t - 1));
        }
        total.to_degrees()
    }
    fn abs_turning_deg(&self) -> f32 {
        (1..self.n())
            .map(|t| crate::body::rotation::wrap_angle(self.heading(t) - self.heading(t - 1)).abs())
            .sum::<f32>()
            .to_degrees()
    }
    /// Root travel from the first frame, in the first frame's body frame (forward, left).
    fn travel(&self) -> (f32, f32) {
        let d = flat(self.joints[self.n() - 1][PELVIS] - self.joints[0][PELVIS]);
        let f = self.facing[0];
        let left = Vec3::Z.cross(f);
        (d.dot(f), d.dot(left))
    }
    fn max_dist_from_start(&self) -> f32 {
        (0..self.n())
            .map(|t| flat(self.joints[t][PELVIS] - self.joints[0][PELVIS]).length())
            .fold(0.0, f32::max)
    }
    fn mean_root_speed(&self) -> f32 {
        let path: f32 = (1..self.n())
            .map(|t| flat(self.joints[t][PELVIS] - self.joints[t - 1][PELVIS]).length())
            .sum();
        path / ((self.n().max(2) - 1) as f32 / FPS)
    }
    fn wrist_speed(&self, t: usize, w: usize) -> f32 {
        if t == 0 {
            return 0.0;
        }
        (self.joints[t][w] - self.joints[t - 1][w]).length() * FPS
    }
    /// Wrist position in the frame's body frame relative to the pelvis: (forward, left, up).
    fn wrist_local(&self, t: usize, w: usize) -> Vec3 {
        let d = self.joints[t][w] - self.joints[t][PELVIS];
        let f = self.facing[t];
        let left = Vec3::Z.cross(f);
        Vec3::new(d.dot(f), d.dot(left), self.joints[t][w].z)
    }
    fn wrists(side: Side) -> Vec<usize> {
        match side {
            Side::Left => vec![L_WRIST],
            Side::Right => vec![R_WRIST],
            Side::Either => vec![L_WRIST, R_WRIST],
        }
    }
}

/// A test's verdict on one take, with the measure it rests on.
#[derive(Clone, Debug)]
pub struct Verdict {
    pub pass: bool,
    pub measured: String,
}

fn verdict(pass: bool, measured: String) -> Verdict {
    Verdict { pass, measured }
}

/// Runs `test` on a take's world joints (20 fps). Fewer than 10 frames fail.
pub fn judge(test: Test, joints: Vec<Joints>) -> Verdict {
    // One function because it is a flat match over the tests, one arm per test kind.
    if joints.len() < 10 || joints.iter().any(|j| j.iter().any(|v| !v.is_finite())) {
        return verdict(false, "fewer than 10 frames, or non-finite joints".into());
    }
    let k = Kinematics::new(joints);
    let n = k.n();
    let stand = k.stand_m;
    match test {
        Test::PelvisLow { drop_m, secs } => {
            let run = k.longest(|t| k.pelvis(t) < stand - drop_m);
            let low = (0..n).map(|t| k.pelvis(t)).fold(f32::INFINITY, f32::min);
            verdict(
                run >= k.frames(secs),
                format!(
                    "lowest pelvis {low:.2} m (standing {stand:.2}); {:.2} s below",
                    run as f32 / FPS
                ),
            )
        }
        Test::DownAndUp => {
            let low = (0..n).map(|t| k.pelvis(t)).fold(f32::INFINITY, f32::min);
            let end = k.tail_mean(0.3, |t| k.pelvis(t));
            let start = k.head_mean(0.3, |t| k.pelvis(t));
            verdict(
                low < stand - 0.25 && end > low + 0.2 && start.max(end) > stand - 0.2,
                format!("pelvis start {start:.2}, lowest {low:.2}, end {end:.2} m"),
            )
        }
        Test::StandUp => {
            let start = k.head_mean(0.5, |t| k.pelvis(t));
            let end = k.tail_mean(0.5, |t| k.pelvis(t));
            let tilt_end = k.tail_mean(0.5, |t| k.torso_tilt_deg(t));
            verdict(
                start < stand - 0.25 && end > stand - 0.15 && tilt_end < 35.0,
                format!("pelvis {start:.2} → {end:.2} m, end torso tilt {tilt_end:.0}°"),
            )
        }
        Test::LieDown => {
            let run = k.longest(|t| k.torso_tilt_deg(t) > 55.0 && k.pelvis(t) < 0.4);
            let tilt = (0..n).map(|t| k.torso_tilt_deg(t)).fold(0.0, f32::max);
            verdict(
                run >= k.frames(0.5),
                format!("torso tilt up to {tilt:.0}°, {:.2} s lying", run as f32 / FPS),
            )
        }
        Test::Kneel => {
            let run = k.longest(|t| k.joints[t][L_KNEE].z.min(k.joints[t][R_KNEE].z) < 0.15);
            let low = (0..n)
                .map(|t| k.joints[t][L_KNEE].z.min(k.joints[t][R_KNEE].z))
                .fold(f32::INFINITY, f32::min);
            verdict(
                run >= k.frames(0.5),
                format!("lowest knee {low:.2} m, {:.2} s down", run as f32 / FPS),
            )
        }
        Test::Crawl => {
            let share = k.share(|t| k.joints[t][L_WRIST].z < 0.25 && k.joints[t][R_WRIST].z < 0.25);
            let travel = k.max_dist_from_start();
            verdict(
                share >= 0.3 && travel >= 0.3,
                format!(
                    "hands on the floor {:.0} % of frames, travel {travel:.2} m",
                    share * 100.0
                ),
            )
        }
        Test::Flight { count } => {
            let flights = k.runs(2, |t| k.lowest_foot(t) > 0.06);
            verdict(flights >= count, format!("{flights} flight phases"))
        }
        Test::HopOneFoot { count } => {
            let flights = k.runs(2, |t| k.lowest_foot(t) > 0.06);
            let up = k
                .share(|t| k.foot_h(t, &L_FOOT) > 0.1)
                .max(k.share(|t| k.foot_h(t, &R_FOOT) > 0.1));
            verdict(
                flights >= count && up >= 0.35,
                format!("{flights} flights, one foot up {:.0} % of frames", up * 100.0),
            )
        }
        Test::JumpingJacks => {
            let up = |t: usize| {
                let j = &k.joints[t];
                let sep = flat(j[7] - j[8]).length();
                j[L_WRIST].z > j[HEAD].z && j[R_WRIST].z > j[HEAD].z && sep > 0.4
            };
            let cycles = k.runs(1, up);
            verdict(
                cycles >= 2,
                format!("{cycles} cycles of hands over the head with the feet apart"),
            )
        }
        Test::Kick => {
            let kick = |t: usize| {
                let (l, r) = (k.foot_h(t, &L_FOOT), k.foot_h(t, &R_FOOT));
                (l > 0.45 && r < 0.12) || (r > 0.45 && l < 0.12)
            };
            let high = (0..n)
                .map(|t| k.foot_h(t, &L_FOOT).max(k.foot_h(t, &R_FOOT)))
                .fold(0.0, f32::max);
            verdict((0..n).any(kick), format!("highest foot {high:.2} m"))
        }
        Test::Punch => {
            let mut best = 0.0f32;
            let hit = (1..n).any(|t| {
                [L_WRIST, R_WRIST].iter().any(|&w| {
                    let l = k.wrist_local(t, w);
                    let sh = k.joints[t][L_SHOULDER].z.max(k.joints[t][R_SHOULDER].z);
                    best = best.max(l.x);
                    l.x > 0.45 && (l.z - sh).abs() < 0.3 && k.wrist_speed(t, w).max(k.wrist_speed(t - 1, w)) > 2.0
                })
            });
            verdict(hit, format!("wrist reaches {best:.2} m in front of the pelvis"))
        }
        Test::Throw => {
            let window = k.frames(0.5);
            let mut peak = 0.0f32;
            let hit = (1..n).any(|t| {
                [L_WRIST, R_WRIST].iter().any(|&w| {
                    let s = k.wrist_speed(t, w);
                    peak = peak.max(s);
                    let side = if w == L_WRIST { L_SHOULDER } else { R_SHOULDER };
                    s > 4.0 && (t.saturating_sub(window)..=t).any(|u| k.joints[u][w].z > k.joints[u][side].z)
                })
            });
            verdict(hit, format!("peak wrist speed {peak:.1} m/s"))
        }
        Test::PickUp => {
            let low = (0..n)
                .map(|t| k.joints[t][L_WRIST].z.min(k.joints[t][R_WRIST].z))
                .fold(f32::INFINITY, f32::min);
            let end = k.tail_mean(0.3, |t| k.pelvis(t));
            verdict(
                low < 0.35 && end > stand - 0.25,
                format!("lowest hand {low:.2} m, pelvis at the end {end:.2} m"),
            )
        }
        Test::HandsUp { side, both } => {
            let ws = Kinematics::wrists(side);
            let above = |t: usize, w: usize| k.joints[t][w].z > k.joints[t][HEAD].z;
            let run = if both {
                k.longest(|t| above(t, L_WRIST) && above(t, R_WRIST))
            } else {
                ws.iter().map(|&w| k.longest(|t| above(t, w))).max().unwrap_or(0)
            };
            let top = (0..n)
                .map(|t| k.joints[t][L_WRIST].z.min(k.joints[t][R_WRIST].z) - k.joints[t][HEAD].z)
                .fold(f32::NEG_INFINITY, f32::max);
            verdict(
                run >= k.frames(0.5),
                format!(
                    "{:.2} s with the hand(s) above the head (lower hand's best {top:+.2} m)",
                    run as f32 / FPS
                ),
            )
        }
        Test::Wave => {
            let mut best = 0usize;
            for w in [L_WRIST, R_WRIST] {
                let sh = if w == L_WRIST { L_SHOULDER } else { R_SHOULDER };
                // Reversals of the wrist's sideways motion while it is up, ≥ 4 cm apart.
                let mut reversals = 0;
                let mut anchor: Option<f32> = None;
                let mut dir = 0i32;
                for t in 0..n {
                    if k.joints[t][w].z < k.joints[t][sh].z {
                        anchor = None;
                        dir = 0;
                        continue;
                    }
                    let y = k.wrist_local(t, w).y;
                    match anchor {
                        None => anchor = Some(y),
                        Some(a) => {
                            let d = y - a;
                            if d.abs() >= 0.04 {
                                let s = d.signum() as i32;
                                if dir != 0 && s != dir {
                                    reversals += 1;
                                }
                                dir = s;
                                anchor = Some(y);
                            }
                        }
                    }
                }
                best = best.max(reversals);
            }
            verdict(best >= 3, format!("{best} side-to-side reversals of a raised hand"))
        }
        Test::Bow => {
            let run = k.longest(|t| k.torso_tilt_deg(t) > 35.0 && k.pelvis(t) > stand - 0.2);
            let tilt = (0..n).map(|t| k.torso_tilt_deg(t)).fold(0.0, f32::max);
            verdict(
                run >= k.frames(0.2),
                format!(
                    "torso tilts up to {tilt:.0}°, {:.2} s bowed with the hips up",
                    run as f32 / FPS
                ),
            )
        }
        Test::Turn { min_deg, side } => {
            let d = k.heading_change_deg();
            let pass = match side {
                Side::Left => d >= min_deg,
                Side::Right => d <= -min_deg,
                Side::Either => d.abs() >= min_deg,
            };
            verdict(pass, format!("heading change {d:+.0}°"))
        }
        Test::Travel { dir, min_m } => {
            let (fwd, left) = k.travel();
            let along = match dir {
                Direction::Forward => fwd,
                Direction::Backward => -fwd,
                Direction::Left => left,
                Direction::Right => -left,
            };
            let across = match dir {
                Direction::Forward | Direction::Backward => left.abs(),
                _ => fwd.abs(),
            };
            let turned = k.heading_change_deg().abs();
            verdict(
                along >= min_m && along > across && turned < 60.0,
                format!("travel {fwd:+.2} m forward, {left:+.2} m left; turned {turned:.0}°"),
            )
        }
        Test::Speed { min_mps } => {
            let s = k.mean_root_speed();
            verdict(s >= min_mps, format!("mean root speed {s:.2} m/s"))
        }
        Test::BalanceOneLeg => {
            let l = k.longest(|t| k.foot_h(t, &L_FOOT) > 0.08);
            let r = k.longest(|t| k.foot_h(t, &R_FOOT) > 0.08);
            let one = l.max(r);
            let travel = k.max_dist_from_start();
            verdict(
                one >= k.frames(2.0) && travel < 0.5,
                format!("one foot up for {:.2} s, travel {travel:.2} m", one as f32 / FPS),
            )
        }
        Test::HighStep => {
            let high = (0..n)
                .map(|t| k.foot_h(t, &L_FOOT).max(k.foot_h(t, &R_FOOT)))
                .fold(0.0, f32::max);
            let travel = k.max_dist_from_start();
            verdict(
                high >= 0.3 && travel >= 0.5,
                format!("highest foot {high:.2} m, travel {travel:.2} m"),
            )
        }
        Test::Climb => {
            let start = k.head_mean(0.3, |t| k.pelvis(t));
            let top = (0..n).map(|t| k.pelvis(t)).fold(0.0, f32::max);
            let up = k.longest(|t| k.lowest_foot(t) > 0.2);
            verdict(
                top - start >= 0.25 || up >= k.frames(1.0),
                format!(
                    "pelvis rises {:.2} m; both feet up {:.2} s",
                    top - start,
                    up as f32 / FPS
                ),
            )
        }
        Test::Fall => {
            let start = k.head_mean(0.3, |t| k.pelvis(t));
            let fell = (0..n).any(|t| k.pelvis(t) < 0.5 && k.torso_tilt_deg(t) > 45.0);
            let low = (0..n).map(|t| k.pelvis(t)).fold(f32::INFINITY, f32::min);
            verdict(
                start > stand - 0.25 && fell,
                format!("pelvis {start:.2} → lowest {low:.2} m"),
            )
        }
        Test::PushForward => {
            let run = k.longest(|t| {
                [L_WRIST, R_WRIST].iter().all(|&w| {
                    let l = k.wrist_local(t, w);
                    l.x > 0.35 && l.z > 0.6
                })
            });
            let reach = (0..n)
                .map(|t| k.wrist_local(t, L_WRIST).x.min(k.wrist_local(t, R_WRIST).x))
                .fold(f32::NEG_INFINITY, f32::max);
            verdict(
                run >= k.frames(0.5),
                format!(
                    "{:.2} s with both hands pushed forward (best reach {reach:.2} m)",
                    run as f32 / FPS
                ),
            )
        }
        Test::HandToHead => {
            let run = [L_WRIST, R_WRIST]
                .iter()
                .map(|&w| k.longest(|t| (k.joints[t][w] - k.joints[t][HEAD]).length() < 0.2))
                .max()
                .unwrap_or(0);
            verdict(
                run >= k.frames(0.5),
                format!("{:.2} s with a hand at the head", run as f32 / FPS),
            )
        }
        Test::Clap => {
            let claps = k.runs(1, |t| {
                let j = &k.joints[t];
                (j[L_WRIST] - j[R_WRIST]).length() < 0.12 && k.wrist_local(t, L_WRIST).x > 0.1
            });
            verdict(claps >= 2, format!("{claps} times the hands meet in front"))
        }
        Test::Dance => {
            // Wrist speed relative to the body, so walking's own swing does not count.
            let rel = (1..n)
                .map(|t| {
                    [L_WRIST, R_WRIST]
                        .iter()
                        .map(|&w| {
                            ((k.joints[t][w] - k.joints[t][PELVIS]) - (k.joints[t - 1][w] - k.joints[t - 1][PELVIS]))
                                .length()
                                * FPS
                        })
                        .sum::<f32>()
                        / 2.0
                })
                .sum::<f32>()
                / (n - 1) as f32;
            let turning = k.abs_turning_deg();
            let travel = k.max_dist_from_start();
            verdict(
                (rel >= 1.0 || turning >= 270.0) && travel < 2.0 && k.mean_root_speed() < 0.9,
                format!(
                    "wrist speed about the pelvis {rel:.2} m/s, turning {turning:.0}°, travel {travel:.2} m, speed {:.2} m/s",
                    k.mean_root_speed()
                ),
            )
        }
    }
}

/// Prompts of a file, one per line as `action<TAB>prompt`, each judged by the built-in
/// test of its action: how other phrasings than the built-in ones are checked.
pub fn read_prompts(path: &std::path::Path) -> anyhow::Result<Vec<VocabularyPrompt>> {
    let text = crate::fsio::read_text_limited(path, 1 << 20).map_err(|e| anyhow::anyhow!("{e}"))?;
    let builtin = prompts();
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let Some((action, prompt)) = line.split_once('\t') else {
            anyhow::bail!("{}:{}: write `action<TAB>prompt`", path.display(), i + 1);
        };
        let Some(b) = builtin.iter().find(|b| b.action == action.trim()) else {
            let mut actions: Vec<&str> = builtin.iter().map(|b| b.action).collect();
            actions.dedup();
            anyhow::bail!(
                "{}:{}: unknown action {:?}; known: {}",
                path.display(),
                i + 1,
                action.trim(),
                actions.join(", ")
            );
        };
        out.push(VocabularyPrompt {
            prompt: prompt.trim().to_string().into(),
            action: b.action,
            test: b.test,
            secs: b.secs,
        });
    }
    if out.is_empty() {
        anyhow::bail!("{}: no prompts (one per line: `action<TAB>prompt`)", path.display());
    }
    Ok(out)
}

/// The prompts, as a new user writes them.
pub fn prompts() -> Vec<VocabularyPrompt> {
    // One function because it is the prompt table: one entry per prompt.
    use Direction as D;
    use Test as T;
    let p = |prompt: &'static str, action: &'static str, test: Test| VocabularyPrompt {
        prompt: prompt.into(),
        action,
        test,
        secs: 6.0,
    };
    vec![
        p(
            "a person sits down on a chair",
            "sit",
            T::PelvisLow {
                drop_m: 0.25,
                secs: 0.5,
            },
        ),
        p(
            "sit down",
            "sit",
            T::PelvisLow {
                drop_m: 0.25,
                secs: 0.5,
            },
        ),
        p("someone sits down and then stands back up", "sit_stand", T::DownAndUp),
        p("stand up from the chair", "stand_up", T::StandUp),
        p("a person does squats", "squat", T::DownAndUp),
        p("squat down low", "squat", T::PelvisLow { drop_m: 0.3, secs: 0.5 }),
        p("kneel down on one knee", "kneel", T::Kneel),
        p(
            "a person crouches down",
            "crouch",
            T::PelvisLow { drop_m: 0.3, secs: 0.5 },
        ),
        p("lie down on the floor", "lie_down", T::LieDown),
        p("get up off the ground", "get_up", T::StandUp),
        p("crawls on hands and knees", "crawl", T::Crawl),
        p("a person jumps up and down", "jump", T::Flight { count: 2 }),
        p("jump forward", "jump_forward", T::Flight { count: 1 }),
        p("hop on one leg", "hop", T::HopOneFoot { count: 2 }),
        p("doing jumping jacks", "jumping_jacks", T::JumpingJacks),
        p("a person kicks with the right leg", "kick", T::Kick),
        p("kick something in front of you", "kick", T::Kick),
        p("throws a punch", "punch", T::Punch),
        p("a boxer punching", "punch", T::Punch),
        p("a person throws a ball overhand", "throw", T::Throw),
        p("picks something up off the floor", "pick_up", T::PickUp),
        p("bend down and pick up a box", "pick_up", T::PickUp),
        p(
            "raise both hands above the head",
            "hands_up",
            T::HandsUp {
                side: Side::Either,
                both: true,
            },
        ),
        p(
            "reach up high with the right hand",
            "hand_up",
            T::HandsUp {
                side: Side::Right,
                both: false,
            },
        ),
        p(
            "stretch the arms up over the head",
            "stretch",
            T::HandsUp {
                side: Side::Either,
                both: true,
            },
        ),
        p("wave hello", "wave", T::Wave),
        p("a person waves with the left hand", "wave", T::Wave),
        p("takes a bow", "bow", T::Bow),
        p("bends over", "bow", T::Bow),
        p(
            "turns around",
            "turn_around",
            T::Turn {
                min_deg: 135.0,
                side: Side::Either,
            },
        ),
        p(
            "turn to the left",
            "turn",
            T::Turn {
                min_deg: 60.0,
                side: Side::Left,
            },
        ),
        p(
            "a person turns right",
            "turn",
            T::Turn {
                min_deg: 60.0,
                side: Side::Right,
            },
        ),
        p(
            "steps backwards several paces",
            "walk_back",
            T::Travel {
                dir: D::Backward,
                min_m: 0.6,
            },
        ),
        p(
            "walk backwards",
            "walk_back",
            T::Travel {
                dir: D::Backward,
                min_m: 0.6,
            },
        ),
        p(
            "sidesteps to the left",
            "sidestep_left",
            T::Travel {
                dir: D::Left,
                min_m: 0.5,
            },
        ),
        p(
            "side step to the right",
            "sidestep_right",
            T::Travel {
                dir: D::Right,
                min_m: 0.5,
            },
        ),
        p(
            "walks forward",
            "walk",
            T::Travel {
                dir: D::Forward,
                min_m: 2.0,
            },
        ),
        p("a person runs", "run", T::Speed { min_mps: 2.0 }),
        p("jogging", "jog", T::Speed { min_mps: 1.5 }),
        p("balances on one leg", "balance", T::BalanceOneLeg),
        p("steps over an obstacle", "step_over", T::HighStep),
        p("climbs up a ladder", "climb", T::Climb),
        p("trips and falls down", "fall", T::Fall),
        p("pushes a heavy object", "push", T::PushForward),
        p("drinks from a cup", "drink", T::HandToHead),
        p("a person dances", "dance", T::Dance),
    ]
}

/// Real trials each test is checked on (trial id, start and end seconds; 0, 0 = whole).
pub fn real_checks() -> Vec<RealCheck> {
    let c = |action, pass, fail| RealCheck { action, pass, fail };
    let walk = ("07_01", 0.0, 0.0);
    let stand = ("143_18", 0.0, 2.0);
    vec![
        c("sit", ("143_18", 0.0, 8.0), walk),
        c("sit_stand", ("143_18", 3.0, 11.0), walk),
        c("stand_up", ("143_18", 3.0, 7.0), walk),
        c("squat", ("13_29", 26.0, 34.0), walk),
        c("crouch", ("13_29", 25.0, 33.0), walk),
        c("kneel", ("133_01", 0.0, 8.0), walk),
        c("lie_down", ("90_18", 0.0, 0.0), walk),
        c("get_up", ("111_06", 2.5, 10.5), walk),
        c("crawl", ("111_03", 0.0, 8.0), walk),
        c("jump", ("49_02", 0.0, 8.0), walk),
        c("jump_forward", ("118_13", 0.0, 0.0), walk),
        c("hop", ("132_23", 0.0, 0.0), walk),
        c("jumping_jacks", ("13_29", 0.0, 8.0), walk),
        c("kick", ("74_03", 0.0, 0.0), walk),
        c("punch", ("86_11", 8.5, 16.5), walk),
        c("throw", ("10_03", 0.0, 0.0), walk),
        c("pick_up", ("02_06", 0.0, 8.0), walk),
        c("hands_up", ("111_32", 0.0, 0.0), walk),
        c("hand_up", ("13_29", 8.0, 16.0), walk),
        c("stretch", ("111_32", 0.0, 0.0), walk),
        c("wave", ("143_27", 0.0, 8.0), walk),
        c("bow", ("02_06", 0.0, 8.0), walk),
        c("turn_around", ("69_14", 4.5, 12.5), walk),
        c("turn", ("69_14", 0.0, 8.0), walk),
        c("walk_back", ("69_51", 0.0, 3.0), walk),
        c("sidestep_left", ("122_16", 0.0, 0.0), walk),
        c("sidestep_right", ("83_68", 0.0, 0.0), walk),
        c("walk", walk, stand),
        c("run", ("09_01", 0.0, 0.0), walk),
        c("jog", ("09_01", 0.0, 0.0), walk),
        c("balance", ("49_20", 0.0, 0.0), walk),
        c("step_over", ("111_29", 0.0, 0.0), walk),
        c("climb", ("01_02", 0.0, 8.0), walk),
        c("fall", ("90_18", 0.0, 0.0), walk),
        c("push", ("81_05", 0.0, 8.0), walk),
        c("drink", ("13_09", 0.0, 8.0), walk),
        c("dance", ("05_02", 0.0, 8.0), walk),
    ]
}

/// World joints (20 fps) of a real clip: `FILE` whole, or seconds `start..end` of it
/// (`end` 0 = to its end).
pub fn real_joints(path: &std::path::Path, start_secs: f32, end_secs: f32) -> anyhow::Result<Vec<Joints>> {
    let skeleton = crate::body::Skeleton::rest();
    let motion = crate::motion::retarget::load_bvh_motion(path, &skeleton)?;
    let m = motion.resampled(FPS);
    let n = m.frame_count();
    let a = ((start_secs * FPS) as usize).min(n);
    let b = if end_secs > 0.0 {
        ((end_secs * FPS) as usize).min(n)
    } else {
        n
    };
    anyhow::ensure!(
        b > a + 10,
        "{}: the span {start_secs}–{end_secs} s has under 10 frames",
        path.display()
    );
    Ok(world_joints(&m.slice(a..b), &skeleton))
}

/// World joints of a motion at 20 fps, through the body features as every take is
/// measured ([`super::metrics::joints_of`]).
fn world_joints(motion_20fps: &crate::motion::Motion, skeleton: &crate::body::Skeleton) -> Vec<Joints> {
    let (body, _) = crate::motion::features::encode_body(motion_20fps, skeleton);
    super::metrics::joints_of(&body)
}

/// The committed cut of `trial`'s span: `ID_START_END.bvh`, in tenths of a second
/// (`scripts/cut_bvh.py` makes them).
pub fn fixture_name(trial: &str, span: (f32, f32)) -> String {
    format!(
        "{trial}_{}_{}.bvh",
        (span.0 * 10.0).round() as i32,
        (span.1 * 10.0).round() as i32
    )
}

/// Where a check's trial is read from: the committed cut (already the span, see
/// [`fixture_name`]), else the unpacked database (`CACHE/cmu_full/cmu_bvh24/SS/ID.bvh`).
pub fn real_source(trial: &str, span: (f32, f32), fixtures: &std::path::Path) -> (std::path::PathBuf, f32, f32) {
    let cut = fixtures.join(fixture_name(trial, span));
    if cut.exists() {
        return (cut, 0.0, 0.0);
    }
    let subject = trial.split('_').next().unwrap_or(trial);
    let full = crate::motion::dataset::default_cache()
        .join("cmu_full/cmu_bvh24")
        .join(subject)
        .join(format!("{trial}.bvh"));
    (full, span.0, span.1)
}

/// Every test on its real clips: the action's trial must pass and the other must fail.
pub fn check_real(fixtures: &std::path::Path) -> anyhow::Result<serde_json::Value> {
    let mut rows = Vec::new();
    let mut ok = 0;
    let checks = real_checks();
    for c in &checks {
        let Some(p) = prompts().into_iter().find(|p| p.action == c.action) else {
            anyhow::bail!("real check `{}` has no prompt", c.action);
        };
        let run = |(trial, a, b): (&str, f32, f32)| -> anyhow::Result<Verdict> {
            let (path, a, b) = real_source(trial, (a, b), fixtures);
            Ok(judge(p.test, real_joints(&path, a, b)?))
        };
        let (pos, neg) = match (run(c.pass), run(c.fail)) {
            (Ok(a), Ok(b)) => (a, b),
            (Err(e), _) | (_, Err(e)) => {
                rows.push(serde_json::json!({"action": c.action, "holds": false, "error": format!("{e:#}")}));
                continue;
            }
        };
        let holds = pos.pass && !neg.pass;
        ok += holds as usize;
        rows.push(serde_json::json!({
            "action": c.action,
            "test": format!("{:?}", p.test),
            "real_trial": c.pass.0, "real_passes": pos.pass, "real": pos.measured,
            "other_trial": c.fail.0, "other_fails": !neg.pass, "other": neg.measured,
            "holds": holds,
        }));
    }
    Ok(serde_json::json!({"checks": rows, "tests_that_hold": ok, "tests": checks.len()}))
}

/// For each check, the first span of at most `max_secs` (in steps of half a second) of
/// its real trial where the test passes: how the committed cuts were chosen.
pub fn find_spans(max_secs: f32) -> anyhow::Result<serde_json::Value> {
    let mut rows = serde_json::Map::new();
    let none = std::path::Path::new("");
    for c in real_checks() {
        let Some(p) = prompts().into_iter().find(|p| p.action == c.action) else {
            continue;
        };
        let (path, a, b) = real_source(c.pass.0, (c.pass.1, c.pass.2), none);
        let all = real_joints(&path, a, b)?;
        let total = all.len() as f32 / FPS;
        let mut found = None;
        let mut start = 0.0f32;
        while start + 1.0 < total && found.is_none() {
            let end = (start + max_secs).min(total);
            let slice = all[(start * FPS) as usize..(end * FPS) as usize].to_vec();
            if judge(p.test, slice).pass {
                found = Some((a + start, a + end));
            }
            start += 0.5;
        }
        rows.insert(
            c.action.to_string(),
            serde_json::json!({"trial": c.pass.0, "secs": total, "span": found}),
        );
    }
    Ok(serde_json::Value::Object(rows))
}

/// `moco eval vocabulary`: every prompt, text-only, at `seeds` seeds; a prompt passes
/// when any seed's take passes its test.
/// `(sampler, steps, cfg_text, retrieval)`: the sampler and its steps, the text
/// guidance weight and the pull of the library's captures (`None`: a scene's default).
pub fn eval_vocabulary(
    models: &std::path::Path,
    (sampler, steps, cfg_text, retrieval): (crate::moco::scene::Sampler, usize, Option<f32>, Option<f32>),
    seeds: u64,
    list: &[VocabularyPrompt],
    filter: Option<&str>,
) -> anyhow::Result<serde_json::Value> {
    use crate::moco::scene::{Scene, SceneCondition};
    use anyhow::Context;
    let m = crate::moco::sampler::Models::load(models);
    let skeleton = crate::body::Skeleton::rest();
    let cancel = std::sync::atomic::AtomicBool::new(false);
    let mut rows = Vec::new();
    let (mut passed, mut total) = (0usize, 0usize);
    let mut per_action: std::collections::BTreeMap<&str, (usize, usize)> = Default::default();
    let started = std::time::Instant::now();
    for p in list {
        if filter.is_some_and(|f| !p.prompt.contains(f) && p.action != f) {
            continue;
        }
        let mut takes = Vec::new();
        for seed in 0..seeds {
            let mut s = Scene::with_sampler(p.secs, sampler, steps);
            s.seed = seed;
            if let Some(w) = cfg_text {
                s.cfg.text = w;
            }
            if let Some(r) = retrieval {
                s.retrieval = r;
            }
            s.conditions = vec![SceneCondition::text(&p.prompt, 0.0, p.secs)];
            let g = crate::moco::sampler::generate(&s, &m, &mut |_, _| {}, &cancel)
                .with_context(|| format!("prompt {:?}, seed {seed}", p.prompt))?;
            let drew = g
                .references
                .first()
                .map(|d| format!("{} {:?} ({:.2})", d.clip, d.caption, d.similarity));
            takes.push((judge(p.test, world_joints(&g.motion.resampled(FPS), &skeleton)), drew));
        }
        let pass = takes.iter().any(|(v, _)| v.pass);
        passed += pass as usize;
        total += 1;
        let e = per_action.entry(p.action).or_default();
        e.0 += pass as usize;
        e.1 += 1;
        rows.push(serde_json::json!({
            "prompt": p.prompt, "action": p.action, "test": format!("{:?}", p.test), "pass": pass,
            "seeds": takes.iter().map(|(v, drew)| serde_json::json!({"pass": v.pass, "measured": v.measured, "drew_on": drew})).collect::<Vec<_>>(),
        }));
    }
    Ok(serde_json::json!({
        "sampler": sampler.name(), "steps": steps, "seeds": seeds,
        "cfg_text": cfg_text.unwrap_or(crate::moco::scene::CfgWeights::default().text),
        "retrieval": retrieval.unwrap_or(1.0),
        "library": m.library.as_ref().map(|l| format!("{} ({} captures)", crate::eval::record::recorded_path(&l.path), l.clips.len())),
        "passed": passed, "prompts": total,
        "pass_rate": if total > 0 { passed as f64 / total as f64 } else { 0.0 },
        "per_action": per_action.iter().map(|(a, (p, n))| (a.to_string(), serde_json::json!(format!("{p}/{n}")))).collect::<serde_json::Map<_, _>>(),
        "wall_secs": started.elapsed().as_secs_f64(),
        "results": rows,
    }))
}

/// `moco eval vocabulary --library-only`: the motion library without the model. For
/// every prompt, the captures its draw weighs ([`MotionLibrary::candidates`]), each
/// judged by the prompt's test on the window the draw would hand the sampler and on the
/// best 6 s-or-clip-long window of the excerpt; and the window each seed draws. It
/// separates what the library cannot give (no capture passes anywhere) from what the
/// draw picks wrongly (a capture passes elsewhere) and what the sampler loses (the drawn
/// window passes, the take does not).
pub fn eval_library_only(
    models: &std::path::Path,
    seeds: u64,
    list: &[VocabularyPrompt],
    filter: Option<&str>,
) -> anyhow::Result<serde_json::Value> {
    use crate::motion::features::{BODY_DIM, FEATURE_FPS};
    let m = crate::moco::sampler::Models::load(models);
    let text = m.text.as_ref().map_err(|e| anyhow::anyhow!("the text encoder: {e}"))?;
    let lib = m
        .library
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("{}: no motion library (library/)", models.display()))?;
    let judge_body = |test: Test, body: &[f32]| judge(test, super::metrics::joints_of(body));
    let (mut drawn_pass, mut kept_pass, mut any_pass, mut total) = (0usize, 0usize, 0usize, 0usize);
    let mut rows = Vec::new();
    for p in list {
        if filter.is_some_and(|f| !p.prompt.contains(f) && p.action != f) {
            continue;
        }
        total += 1;
        let frames = (p.secs * FEATURE_FPS).round() as usize;
        let queries = crate::moco::library::query_embeddings(text, &p.prompt)?;
        let Some(cands) = lib.candidates(&p.prompt, &queries, frames) else {
            rows.push(serde_json::json!({"prompt": p.prompt, "action": p.action, "candidates": []}));
            continue;
        };
        let mut listed = Vec::new();
        let (mut some_kept, mut some_any) = (false, false);
        for c in &cands {
            let here = judge_body(p.test, c.window(frames));
            let have = c.body.len() / BODY_DIM;
            // Every 0.5 s, and the last start too (the aligner tries it).
            let last = have.saturating_sub(frames);
            let best = (0..=last)
                .step_by(10)
                .chain(std::iter::once(last))
                .find(|&s| judge_body(p.test, &c.body[s * BODY_DIM..(s + frames).min(have) * BODY_DIM]).pass);
            some_kept |= c.kept && here.pass;
            some_any |= best.is_some();
            listed.push(serde_json::json!({
                "clip": lib.clips[c.clip].name, "caption": lib.captions[c.caption], "mirrored": c.mirrored,
                "similarity": c.similarity, "score": c.score, "fit": c.fit, "kept": c.kept,
                "from_secs": c.start as f32 / FEATURE_FPS, "window_passes": here.pass, "window": here.measured,
                "a_window_passing_from_secs": best.map(|s| s as f32 / FEATURE_FPS),
            }));
        }
        // The clip starts at frame 0, as every take of the benchmark's does.
        let salt = crate::moco::library::draw_salt(&p.prompt, 0);
        let drawn: Vec<serde_json::Value> = (0..seeds)
            .map(|seed| match lib.draw(&p.prompt, &queries, seed, salt, frames) {
                Some(r) => {
                    let v = judge_body(p.test, &r.body);
                    serde_json::json!({"clip": r.clip, "from_secs": r.from_secs, "pass": v.pass, "measured": v.measured})
                }
                None => serde_json::json!(null),
            })
            .collect();
        let drew = drawn.iter().any(|d| d["pass"].as_bool() == Some(true));
        drawn_pass += drew as usize;
        kept_pass += some_kept as usize;
        any_pass += some_any as usize;
        rows.push(serde_json::json!({
            "prompt": p.prompt, "action": p.action, "drawn_passes": drew, "a_kept_window_passes": some_kept,
            "some_window_passes": some_any, "drawn": drawn, "candidates": listed,
        }));
    }
    Ok(serde_json::json!({
        "prompts": total, "seeds": seeds,
        "drawn_window_passes": drawn_pass,
        "a_kept_candidate_s_window_passes": kept_pass,
        "some_window_of_a_candidate_passes": any_pass,
        "library": format!("{} ({} captures)", crate::eval::record::recorded_path(&lib.path), lib.clips.len()),
        "results": rows,
    }))
}

/// Phrase keywords whose action a kinematic test can see, for checking caption
/// alignment ([`eval_caption_alignment`]).
fn test_of_phrase(phrase: &str) -> Option<Test> {
    let p = phrase.to_lowercase();
    let has = |w: &str| p.split(|c: char| !c.is_alphanumeric()).any(|x| x == w) || (w.contains(' ') && p.contains(w));
    Some(if has("jumping jacks") || has("jumping jack") {
        Test::JumpingJacks
    } else if has("squat") || has("squats") {
        Test::PelvisLow {
            drop_m: 0.25,
            secs: 0.3,
        }
    } else if has("sit") || has("sits") || has("sitting") {
        Test::PelvisLow {
            drop_m: 0.25,
            secs: 0.5,
        }
    } else if has("crawl") || has("crawls") || has("crawling") {
        Test::Crawl
    } else if has("kick") || has("kicks") {
        Test::Kick
    } else if has("punch") || has("punches") || has("boxing") {
        Test::Punch
    } else if has("jump") || has("jumps") || has("hop") || has("hops") {
        Test::Flight { count: 1 }
    } else if has("lie") || has("lay") || has("laying") || has("lying") {
        Test::LieDown
    } else if has("pick up") || has("scoop up") {
        Test::PickUp
    } else if has("bend over") {
        Test::Bow
    } else if has("climb") {
        Test::Climb
    } else if has("run") || has("jog") || has("running") || has("jogging") {
        Test::Speed { min_mps: 1.5 }
    } else if has("wave") {
        Test::Wave
    } else {
        return None;
    })
}

/// How well segmented CMU labels line up with their trials: for every phrase of a
/// multi-action label whose action a kinematic test can see, does the segment it was
/// given pass that test — against cutting the trial into equal parts, and against any
/// segment of the trial passing (the test's reach)? Reads the unpacked database
/// (`moco dataset build` first).
pub fn eval_caption_alignment(data: &std::path::Path) -> anyhow::Result<serde_json::Value> {
    use crate::dataset::cmu;
    let index =
        cmu::load_annotations(&data.join("text_motion/cmu/cmu_text_annotations.json")).map_err(anyhow::Error::msg)?;
    let root = crate::motion::dataset::default_cache().join("cmu_full");
    let skeleton = crate::body::Skeleton::rest();
    let (mut ours, mut equal, mut reach, mut phrases_n) = (0usize, 0usize, 0usize, 0usize);
    let mut rows = Vec::new();
    for (trial, info) in &index {
        let Some(rel) = &info.bvh else { continue };
        let cmu::TrialText::Sequence(parts) = cmu::trial_text(info) else {
            continue;
        };
        let tests: Vec<Option<Test>> = parts.iter().map(|p| p.last().and_then(|s| test_of_phrase(s))).collect();
        if tests.iter().all(Option::is_none) {
            continue;
        }
        let Ok(motion) = crate::motion::retarget::load_bvh_motion(&root.join(rel), &skeleton) else {
            continue;
        };
        let (body, _) = crate::motion::features::encode_body(&motion.resampled(FPS), &skeleton);
        let joints = super::metrics::joints_of(&body);
        let n = joints.len();
        let k = parts.len();
        let segs = cmu::change_points(&body, k, 20);
        let eq: Vec<std::ops::Range<usize>> = (0..k).map(|i| i * n / k..(i + 1) * n / k).collect();
        let pass = |t: Test, r: &std::ops::Range<usize>| r.len() >= 10 && judge(t, joints[r.clone()].to_vec()).pass;
        for (i, t) in tests.iter().enumerate() {
            let Some(t) = *t else { continue };
            let own = pass(t, &segs[i]);
            let eq_own = pass(t, &eq[i]);
            let any = (0..n).step_by(10).any(|s| pass(t, &(s..(s + 120).min(n))));
            phrases_n += 1;
            ours += own as usize;
            equal += eq_own as usize;
            reach += any as usize;
            rows.push(serde_json::json!({"trial": trial, "phrase": parts[i].last(), "segment_passes": own, "equal_split_passes": eq_own, "some_6s_window_passes": any}));
        }
    }
    let share = |x: usize| {
        if phrases_n > 0 {
            x as f64 / phrases_n as f64
        } else {
            0.0
        }
    };
    Ok(serde_json::json!({
        "phrases_checked": phrases_n,
        "own_segment_passes": share(ours),
        "equal_split_segment_passes": share(equal),
        "some_window_of_the_trial_passes": share(reach),
        "rows": rows,
    }))
}
