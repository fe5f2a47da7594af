//! Planted feet (after Kovar, Schreiner & Gleicher 2002, "Footskate cleanup for motion
//! capture editing"): foot contacts are detected from the heel (ankle) and toe (foot)
//! joints' height and speed with hysteresis; each contact is locked where the foot
//! landed; the legs are solved with two-bone IK so the planted joints stay put; the
//! corrections fade in and out over a few frames, and the pelvis is lowered only where a
//! leg could not otherwise reach (its floor position, and so the path, is kept).

use glam::Vec3;

use super::ik::{falloff, frame_pose, solve_two_bone, Limb};
use super::Motion;
use crate::body::{forward_kinematics, joint, Skeleton};

/// Thresholds of the contact detector (metres, m/s) and of the clean-up.
#[derive(Clone, Copy, Debug)]
pub struct ContactSettings {
    /// A joint this close above its standing height and slower than `on_speed` lands…
    pub on_height_m: f32,
    pub on_speed_mps: f32,
    /// …and lifts off once higher than `off_height_m` above it or faster than `off_speed`.
    pub off_height_m: f32,
    pub off_speed_mps: f32,
    /// While the body travels, a foot that skates is still the planted one: it moves
    /// slower than the pelvis, the swing foot two to three times faster. So the speed
    /// thresholds rise to these shares of the pelvis's ground speed.
    pub on_share_of_root: f32,
    pub off_share_of_root: f32,
    /// Height the toe of a swing foot clears at mid-swing (m above its standing
    /// height): generated swing feet drag a few centimetres over the floor where real
    /// walks lift them 5–10 cm.
    pub swing_clearance_m: f32,
    /// Share of the swing at each end over which the clearance ramps in and out.
    /// Defaults measured on 24 generated text-only takes per model (teacher at 20
    /// steps, the 5-step student): this ramp, 0.4 / 0.8 m/s and 1.5 Hz speed
    /// smoothing roughly halve the skating frames left (0.086 → 0.045 and 0.105 →
    /// 0.054) at equal jitter; see README.md, "Planted feet".
    pub swing_ramp_share: f32,
    /// The toe is lifted at least in proportion to how far it has moved over the floor
    /// from the plant it left (or is still short of the next): clear once it has
    /// travelled this far (m; 0 = by time alone). Real feet leave the floor before they
    /// move forward and land before they stop; a toe that sweeps forward at floor level
    /// is the drag an animator sees. 2 cm: on 120 generated text-only takes per model
    /// it takes the skating frames left from 0.030 to 0.012 (teacher) and 0.035 to 0.010
    /// (5-step student), jitter unchanged; README.md, "Planted feet".
    pub swing_lift_distance_m: f32,
    /// Smoothing of the toe's track through its locks: the least-jerk fit behaves as a
    /// zero-lag low-pass with this cut-off away from the locks (Hz; 0 = the locks' hard
    /// offsets, unsmoothed).
    pub target_smoothing_hz: f32,
    /// The pelvis is lowered at most this much for a leg to reach its lock; beyond it
    /// the foot stops short (a crouch reads worse than a centimetre of slide).
    pub max_pelvis_drop_m: f32,
    /// Cut-off of a zero-lag low-pass over the heel and toe tracks before their speeds
    /// are taken (Hz; 0 = off): generated feet jitter by centimetres a frame while
    /// planted, which reads as 1–3 m/s and would hide the plant.
    pub speed_smoothing_hz: f32,
    /// Contacts shorter than this many frames are dropped (a swing foot brushing the floor).
    pub min_frames: usize,
    /// Gaps of at most this many frames between two contacts, with the joint low
    /// throughout, are joined.
    pub max_gap_frames: usize,
    /// Frames over which a correction fades in before a contact and out after it.
    pub blend_frames: usize,
}

impl Default for ContactSettings {
    fn default() -> Self {
        ContactSettings {
            on_height_m: 0.03,
            on_speed_mps: 0.4,
            off_height_m: 0.05,
            off_speed_mps: 0.8,
            on_share_of_root: 0.75,
            off_share_of_root: 1.1,
            swing_clearance_m: 0.07,
            swing_ramp_share: 0.15,
            swing_lift_distance_m: 0.02,
            target_smoothing_hz: 6.0,
            max_pelvis_drop_m: 0.03,
            speed_smoothing_hz: 1.5,
            min_frames: 3,
            max_gap_frames: 2,
            blend_frames: 4,
        }
    }
}

/// Per foot (left, right), per joint (heel = ankle, toe = foot joint): contact per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FootContacts {
    pub heel: [Vec<bool>; 2],
    pub toe: [Vec<bool>; 2],
}

/// Longest slide one lock absorbs (m); see [`lock_offsets`].
const MAX_LOCK_SLIDE_M: f32 = 0.35;

const HEELS: [usize; 2] = [joint::LEFT_ANKLE, joint::RIGHT_ANKLE];
const TOES: [usize; 2] = [joint::LEFT_FOOT, joint::RIGHT_FOOT];

/// Heights of the heel and toe joints above the floor when standing on the rest skeleton.
fn standing_heights(skeleton: &Skeleton) -> (f32, f32) {
    let p = skeleton.rest_positions();
    let floor = p[joint::LEFT_FOOT].z.min(p[joint::RIGHT_FOOT].z) - Skeleton::FOOT_JOINT_HEIGHT;
    (p[joint::LEFT_ANKLE].z - floor, p[joint::LEFT_FOOT].z - floor)
}

/// Contact flags of one joint's track (`z` heights above its standing height, speeds,
/// and the pelvis's ground speed per frame).
fn detect_track(height: &[f32], speed: &[f32], root_speed: &[f32], s: &ContactSettings) -> Vec<bool> {
    let mut on = false;
    let mut out: Vec<bool> = height
        .iter()
        .zip(speed)
        .zip(root_speed)
        .map(|((&h, &v), &r)| {
            on = if on {
                h <= s.off_height_m && v <= s.off_speed_mps.max(s.off_share_of_root * r)
            } else {
                h <= s.on_height_m && v <= s.on_speed_mps.max(s.on_share_of_root * r)
            };
            on
        })
        .collect();
    // A foot that stays low but slides for a frame or two between two plants is one
    // plant that skated: join them, so the lock holds it through.
    let mut f = 0;
    while f < out.len() {
        if !out[f] && f > 0 && out[f - 1] {
            let a = f;
            while f < out.len() && !out[f] {
                f += 1;
            }
            if f < out.len() && f - a <= s.max_gap_frames && height[a..f].iter().all(|&h| h <= s.off_height_m) {
                out[a..f].iter_mut().for_each(|x| *x = true);
            }
        } else {
            f += 1;
        }
    }
    // Drop contacts too short to be plants.
    let mut f = 0;
    while f < out.len() {
        if out[f] {
            let a = f;
            while f < out.len() && out[f] {
                f += 1;
            }
            if f - a < s.min_frames {
                out[a..f].iter_mut().for_each(|x| *x = false);
            }
        } else {
            f += 1;
        }
    }
    out
}

/// Detects contacts on a motion (floor at z = 0, Z up).
pub fn detect_contacts(motion: &Motion, skeleton: &Skeleton, s: &ContactSettings) -> FootContacts {
    let poses = motion.poses(skeleton);
    let (heel_h, toe_h) = standing_heights(skeleton);
    let n = poses.len();
    // Central differences where there are neighbours.
    let speed_of = |at: &dyn Fn(usize) -> Vec3| -> Vec<f32> {
        (0..n)
            .map(|f| {
                let (a, b) = (f.saturating_sub(1), (f + 1).min(n.saturating_sub(1)));
                if a == b {
                    return 0.0;
                }
                (at(b) - at(a)).truncate().length() * motion.fps / (b - a) as f32
            })
            .collect()
    };
    // The pelvis's ground speed over about a step (±0.2 s), so one stride's sway does
    // not decide.
    let raw_root = speed_of(&|f| motion.root_translation[f]);
    let half = (0.2 * motion.fps).round().max(1.0) as usize;
    let root_speed: Vec<f32> = (0..n)
        .map(|f| {
            let (a, b) = (f.saturating_sub(half), (f + half + 1).min(n));
            raw_root[a..b].iter().sum::<f32>() / (b - a).max(1) as f32
        })
        .collect();
    let speeds: Vec<Vec<f32>> = [HEELS[0], HEELS[1], TOES[0], TOES[1]]
        .iter()
        .map(|&j| {
            let mut rows: Vec<f32> = poses.iter().flat_map(|p| p.positions[j].to_array()).collect();
            // Ends filtered like the middle: a take's first frames are judged by their
            // neighbours, not by the drift an odd reflection would carry through them
            // (generated takes start still, and a foot left unplanted there slides).
            crate::motion::filter::lowpass_zero_lag_ends(
                &mut rows,
                3,
                0..2,
                s.speed_smoothing_hz,
                motion.fps,
                crate::motion::filter::Ends::Filtered,
            );
            speed_of(&|f| Vec3::from_slice(&rows[f * 3..f * 3 + 3]))
        })
        .collect();
    // A foot's speed: the slower of its heel and toe (one of them rests while it rolls).
    let foot_speed: Vec<Vec<f32>> = (0..2)
        .map(|side| (0..n).map(|f| speeds[side][f].min(speeds[2 + side][f])).collect())
        .collect();
    let track = |side: usize, j: usize, rest: f32, own: &[f32]| -> Vec<bool> {
        let height: Vec<f32> = poses.iter().map(|p| p.positions[j].z - rest).collect();
        // While travelling, the foot that carries the body is the slower one even when it
        // skates: a joint counts as slow when it is no faster than the other foot.
        let other = &foot_speed[1 - side];
        let speed: Vec<f32> = (0..n)
            .map(|f| {
                if own[f] <= other[f] && root_speed[f] > s.on_speed_mps {
                    own[f].min(s.on_share_of_root * root_speed[f])
                } else {
                    own[f]
                }
            })
            .collect();
        detect_track(&height, &speed, &root_speed, s)
    };
    FootContacts {
        heel: [
            track(0, HEELS[0], heel_h, &speeds[0]),
            track(1, HEELS[1], heel_h, &speeds[1]),
        ],
        toe: [
            track(0, TOES[0], toe_h, &speeds[2]),
            track(1, TOES[1], toe_h, &speeds[3]),
        ],
    }
}

/// Contiguous runs of `true`.
fn segments(flags: &[bool]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut f = 0;
    while f < flags.len() {
        if flags[f] {
            let a = f;
            while f < flags.len() && flags[f] {
                f += 1;
            }
            out.push((a, f));
        } else {
            f += 1;
        }
    }
    out
}

/// Per frame, the offset that moves a joint onto its locked positions: the lock inside
/// each contact (where the joint was on average), fading to zero
/// over `blend` frames around it.
fn lock_offsets(track: &[Vec3], flags: &[bool], blend: usize) -> Vec<Vec3> {
    let n = track.len();
    let mut offset = vec![Vec3::ZERO; n];
    let mut weight = vec![0.0f32; n];
    // A plant over which the foot slid far is held in stretches of at most
    // MAX_LOCK_SLIDE_M each: one lock would stretch the leg after the body.
    let mut locks = Vec::new();
    for (a, b) in segments(flags) {
        let mut start = a;
        for f in a..b {
            if (track[f] - track[start]).truncate().length() > MAX_LOCK_SLIDE_M {
                locks.push((start, f));
                start = f;
            }
        }
        locks.push((start, b));
    }
    for (a, b) in locks {
        let mean = track[a..b].iter().copied().sum::<Vec3>() / (b - a) as f32;
        let lock = mean;
        for f in a..b {
            offset[f] = lock - track[f];
            weight[f] = 1.0;
        }
        // Fade: hold the edge offset, weighted down, unless a nearer contact owns the frame.
        for k in 1..=blend {
            let w = falloff(k as f32, (blend + 1) as f32);
            if a >= k && weight[a - k] < w {
                offset[a - k] = (lock - track[a]) * w;
                weight[a - k] = w;
            }
            if b - 1 + k < n && weight[b - 1 + k] < w {
                offset[b - 1 + k] = (lock - track[b - 1]) * w;
                weight[b - 1 + k] = w;
            }
        }
    }
    offset
}

/// Lifts the foot between two plants so its toe clears `s.swing_clearance_m` above its
/// standing height `toe_h` through the swing, ramping over `s.swing_ramp_share` of it at
/// each end, or sooner once the toe is `s.swing_lift_distance_m` over the floor from
/// either plant; frames that clear already are left as they are.
fn add_swing_clearance(correction: &mut [Vec3], toe: &[Vec3], planted: &[bool], toe_h: f32, s: &ContactSettings) {
    let clearance_m = s.swing_clearance_m;
    let ramp = s.swing_ramp_share.clamp(0.01, 0.5);
    let plants = segments(planted);
    for w in plants.windows(2) {
        let (a, b) = (w[0].1, w[1].0);
        if b <= a + 2 {
            continue;
        }
        let len = (b - a) as f32;
        // Where the toe is over the floor (with the locks' offsets), and the two plants'.
        let xy = |f: usize| (toe[f] + correction[f]).truncate();
        let (from, to) = (xy(a - 1), xy(b));
        // A plateau with smooth ramps over the swing's first and last `ramp` share: real
        // toes leave the floor within a frame or two of push-off, and a toe skimming the
        // floor over a longer ramp reads (and measures) as a skate.
        let shape: Vec<f32> = (a..b)
            .map(|f| {
                let u = ((f - a) as f32 + 0.5) / len;
                let mut x = (u.min(1.0 - u) / ramp).clamp(0.0, 1.0);
                if s.swing_lift_distance_m > 0.0 {
                    let d = (xy(f) - from).length().min((xy(f) - to).length());
                    x = x.max((d / s.swing_lift_distance_m).clamp(0.0, 1.0));
                }
                x * x * (3.0 - 2.0 * x)
            })
            .collect();
        // Only where the toe is below the clearance, by what it lacks: lifting the whole
        // swing by its worst frame's shortfall put the swing's peak at 18 cm (median, 120
        // generated takes) against real walks' 11; this way 12.
        for (f, &k) in (a..b).zip(&shape) {
            let lack = (toe_h + clearance_m) * k - (toe[f].z + correction[f].z);
            correction[f].z += lack.max(0.0);
        }
    }
}

/// Weight that pins a frame in [`min_jerk_fit`] (against 1 elsewhere).
const PIN_WEIGHT: f64 = 1e6;
/// Frames on either side of a lock's move within a long plant that the foot steps over.
const STEP_OVER_FRAMES: usize = 3;

/// Replaces the hard-edged lock offsets by the smoothest toe track that still stands
/// exactly on each lock while planted: a foot eases into its lock instead of stopping
/// dead in a frame (a jerk), and the swing's frame-to-frame noise is taken off at
/// `target_smoothing_hz`. Frames where a long plant's lock moves on are left free, so
/// the foot steps over rather than jumping. Vertically, planted toes stay at or above
/// their standing height.
fn smooth_through_locks(
    correction: &mut [Vec3],
    toe: &[Vec3],
    planted: &[bool],
    toe_h: f32,
    s: &ContactSettings,
    fps: f32,
) {
    use crate::motion::filter::{jerk_weight_for_cutoff, min_jerk_fit};
    let n = toe.len();
    let lambda = jerk_weight_for_cutoff(s.target_smoothing_hz as f64, fps as f64);
    let mut goal: Vec<Vec3> = (0..n).map(|f| toe[f] + correction[f]).collect();
    let mut pinned = planted.to_vec();
    let moves: Vec<usize> = (1..n)
        .filter(|&f| planted[f] && planted[f - 1] && (goal[f] - goal[f - 1]).truncate().length() > 1e-4)
        .collect();
    for f in moves {
        // A lock that moves on within a plant (the foot slid far, see `lock_offsets`):
        // the foot takes a short step to the next one, lifted as a swing foot is,
        // rather than sliding there along the floor.
        for g in f.saturating_sub(STEP_OVER_FRAMES)..(f + STEP_OVER_FRAMES).min(n) {
            pinned[g] = false;
            let lift = falloff((g as f32 + 0.5 - f as f32).abs(), STEP_OVER_FRAMES as f32 + 0.5);
            goal[g].z = goal[g].z.max(toe_h + s.swing_clearance_m * lift);
        }
    }
    let xy_weight: Vec<f64> = pinned.iter().map(|&p| if p { PIN_WEIGHT } else { 1.0 }).collect();
    let fit_axis = |axis: usize, weight: &[f64], goal: &[Vec3]| -> Vec<f64> {
        let t: Vec<f64> = goal.iter().map(|g| g[axis] as f64).collect();
        min_jerk_fit(&t, weight, lambda)
    };
    let x = fit_axis(0, &xy_weight, &goal);
    let y = fit_axis(1, &xy_weight, &goal);
    // Planted frames hold their height (on the floor, or where they already stood above
    // it): left free, the fit carried the neighbouring swings' clearance into the plants.
    let mut z_weight: Vec<f64> = pinned.iter().map(|&p| if p { PIN_WEIGHT } else { 1.0 }).collect();
    let mut z = fit_axis(2, &z_weight, &goal);
    // Planted feet the smoothing pulled back into the floor: pin them at the height
    // they were lifted to (or the toe's standing height).
    let mut z_goal = goal.clone();
    let mut again = false;
    for f in 0..n {
        let floor = if correction[f].z > 0.0 {
            goal[f].z.max(toe_h)
        } else {
            toe_h
        };
        if planted[f] && (z[f] as f32) < floor - 1e-4 {
            z_weight[f] = PIN_WEIGHT;
            z_goal[f].z = floor;
            again = true;
        }
    }
    if again {
        z = fit_axis(2, &z_weight, &z_goal);
    }
    for f in 0..n {
        correction[f] = Vec3::new(x[f] as f32, y[f] as f32, z[f] as f32) - toe[f];
    }
}

/// What the clean-up did, for reports.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CleanupReport {
    /// Frames with a planted heel or toe, per foot.
    pub planted_frames: [usize; 2],
    /// Largest pelvis drop needed to reach a planted foot (m).
    pub max_pelvis_drop_m: f32,
}

/// Plants the feet of `motion` in place (floor at z = 0): the heel and toe of each
/// contact are locked, toes kept at or above their standing height, the legs solved by
/// two-bone IK and the foot turned so the toe lands on its lock.
pub fn plant_feet(motion: &mut Motion, skeleton: &Skeleton, s: &ContactSettings) -> CleanupReport {
    let n = motion.frame_count();
    let mut report = CleanupReport::default();
    if n < 2 {
        return report;
    }
    let contacts = detect_contacts(motion, skeleton, s);
    let poses = forward_kinematics(skeleton, &motion.local_rotations, &motion.root_translation);
    let (heel_h, toe_h) = standing_heights(skeleton);
    // Per foot and frame, how far the whole foot moves (it moves rigidly: the ankle is
    // placed by IK and keeps its world orientation, so the toe moves with it).
    let mut correction = [vec![Vec3::ZERO; n], vec![Vec3::ZERO; n]];
    for side in 0..2 {
        let planted: Vec<bool> = (0..n)
            .map(|f| contacts.heel[side][f] || contacts.toe[side][f])
            .collect();
        report.planted_frames[side] = planted.iter().filter(|&&p| p).count();
        let toe: Vec<Vec3> = poses.iter().map(|p| p.positions[TOES[side]]).collect();
        // One lock per plant, on the ball of the foot (the toe joint): it is what stays
        // put from heel strike to push-off, and switching between a heel and a toe lock
        // within one plant would jump. Vertically the foot is only kept out of the floor:
        // neither its toe nor its heel (the ankle) lower than when standing flat.
        let toe_off = lock_offsets(&toe, &planted, s.blend_frames);
        for f in 0..n {
            let heel = poses[f].positions[HEELS[side]].z;
            let lift = if planted[f] {
                (toe_h - toe[f].z).max(heel_h - heel).max(0.0)
            } else {
                0.0
            };
            correction[side][f] = Vec3::new(toe_off[f].x, toe_off[f].y, lift);
        }
        // Swing clearance: between two plants, lift the foot so its toe clears
        // `swing_clearance_m` through the swing (nothing where it does already).
        if s.swing_clearance_m > 0.0 {
            add_swing_clearance(&mut correction[side], &toe, &planted, toe_h, s);
        }
        if s.target_smoothing_hz > 0.0 {
            smooth_through_locks(&mut correction[side], &toe, &planted, toe_h, s, motion.fps);
        }
    }
    // Lower the pelvis where a leg cannot reach its target (at most `max_pelvis_drop_m`),
    // smoothly.
    let mut drop = vec![0.0f32; n];
    for f in 0..n {
        for side in 0..2 {
            if correction[side][f] == Vec3::ZERO {
                continue;
            }
            let t = poses[f].positions[HEELS[side]] + correction[side][f];
            let limb = Limb::ending_at(HEELS[side]);
            let hip = poses[f].positions[limb.root];
            let reach = 0.995 * (skeleton.offsets[limb.mid].length() + skeleton.offsets[limb.end].length());
            let r = (t - hip).truncate().length();
            if r < reach {
                let need = (hip.z - t.z) - (reach * reach - r * r).sqrt();
                drop[f] = drop[f].max(need.min(s.max_pelvis_drop_m));
            }
        }
    }
    let radius = s.blend_frames as f32 + 1.0;
    for f in 0..n {
        let lo = f.saturating_sub(s.blend_frames);
        let hi = (f + s.blend_frames + 1).min(n);
        let d = (lo..hi)
            .map(|g| drop[g] * falloff((g as f32 - f as f32).abs(), radius))
            .fold(0.0f32, f32::max);
        if d > 0.0 {
            motion.root_translation[f].z -= d;
            report.max_pelvis_drop_m = report.max_pelvis_drop_m.max(d);
        }
    }
    for f in 0..n {
        for side in 0..2 {
            if correction[side][f].length() <= 1e-5 {
                continue;
            }
            let pose = frame_pose(motion, skeleton, f);
            let target = poses[f].positions[HEELS[side]] + correction[side][f];
            solve_two_bone(motion, skeleton, &pose, f, Limb::ending_at(HEELS[side]), target);
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hysteresis_keeps_a_contact_through_small_wobbles() {
        let s = ContactSettings::default();
        let h = [0.10, 0.02, 0.04, 0.02, 0.01, 0.08, 0.02, 0.10];
        let v = [0.0; 8];
        // Frame 2 (0.04) is above the landing height but below the lift-off height.
        let c = detect_track(&h, &v, &v, &s);
        assert_eq!(c, vec![false, true, true, true, true, false, false, false]);
    }

    #[test]
    fn locks_fade_in_and_out() {
        let track: Vec<Vec3> = (0..12).map(|f| Vec3::new(0.01 * f as f32, 0.0, 0.0)).collect();
        let flags: Vec<bool> = (0..12).map(|f| (4..8).contains(&f)).collect();
        let off = lock_offsets(&track, &flags, 2);
        // Inside the contact every frame lands on the mean (x = 0.055).
        for f in 4..8 {
            assert!((track[f].x + off[f].x - 0.055).abs() < 1e-6);
        }
        // Outside, the offset shrinks to zero.
        assert!(off[3].x.abs() < off[4].x.abs() && off[1].x == 0.0 && off[10].x == 0.0);
    }
}
