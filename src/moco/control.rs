//! What the animator pinned, applied to the take: every denoising step gets the world
//! root solve ([`super::root_solve`]: paths where they were drawn, waypoints, keys'
//! roots, standing still where nothing says move) and the pose keys written into x̂0;
//! the finished motion gets planted feet, then the keys and effector targets hit
//! exactly.

use glam::Vec2;

use super::keys::{collect, PoseKey, Target};
use super::root_solve::{solve_root, RootTargets};
use super::scene::{ConditionKind, Scene};
use super::timeline::{frame_span, Assignment, Owner};
use super::trajectory::canonical_path;
use super::MocoError;
use crate::body::rotation::wrap_angle;
use crate::body::{BodyPart, Skeleton};
use crate::motion::contact::{plant_feet, CleanupReport, ContactSettings};
use crate::motion::features::{body_layout as layout, root_track, Placement, BODY_DIM};
use crate::motion::stats::FeatureStats;
use crate::motion::Motion;

/// Longest sway period a standing speaker keeps, seconds: slower root motion is drift
/// (walking off) and is taken out of the prior ([`sway_in_place`]).
pub const SWAY_DETREND_SECS: f32 = 4.0;
/// Fastest a standing speaker's pelvis moves, m/s (real speakers: means of 0.01–0.15).
pub const MAX_SWAY_SPEED_MPS: f64 = 0.25;
/// Fastest a standing speaker turns, degrees per second.
pub const MAX_SWAY_TURN_DEG_PER_SEC: f64 = 45.0;

/// The root velocity prior of standing frames (speech, or nothing, drives the legs and
/// no path crosses): the denoisers' own velocity with its drift taken out (the mean over
/// [`SWAY_DETREND_SECS`] around each frame subtracted, within each standing stretch) and
/// its speed capped, so a speaker shifts weight and sways as real ones do but does not
/// walk off; the turn rate likewise (turning to and fro, not spinning round).
pub fn sway_in_place(prior: &mut [[f64; 3]], standing: &[bool]) {
    let half = (SWAY_DETREND_SECS * crate::motion::features::FEATURE_FPS / 2.0) as usize;
    let cap = MAX_SWAY_SPEED_MPS / crate::motion::features::FEATURE_FPS as f64;
    let yaw_cap = MAX_SWAY_TURN_DEG_PER_SEC.to_radians() / crate::motion::features::FEATURE_FPS as f64;
    let n = prior.len().min(standing.len());
    let mut f = 0;
    while f < n {
        if !standing[f] {
            f += 1;
            continue;
        }
        let start = f;
        while f < n && standing[f] {
            f += 1;
        }
        let run: Vec<[f64; 3]> = prior[start..f].to_vec();
        // Prefix sums for the centred moving mean.
        let mut acc = vec![[0.0f64; 3]; run.len() + 1];
        for (i, v) in run.iter().enumerate() {
            acc[i + 1] = [acc[i][0] + v[0], acc[i][1] + v[1], acc[i][2] + v[2]];
        }
        for (i, v) in run.iter().enumerate() {
            let (a, b) = (i.saturating_sub(half), (i + half + 1).min(run.len()));
            let k = (b - a) as f64;
            let mut d = [0.0; 3];
            for (c, x) in d.iter_mut().enumerate() {
                *x = v[c] - (acc[b][c] - acc[a][c]) / k;
            }
            let speed = d[0].hypot(d[1]);
            if speed > cap {
                d = [d[0] * cap / speed, d[1] * cap / speed, d[2]];
            }
            prior[start + i] = [d[0], d[1], d[2].clamp(-yaw_cap, yaw_cap)];
        }
    }
}

/// Prompt of the walk a path implies where no text drives the legs, and of the run for
/// paths faster than [`RUN_SPEED_MPS`].
pub const IMPLIED_WALK: &str = "a person walks forward";
pub const IMPLIED_RUN: &str = "a person runs forward";
pub const RUN_SPEED_MPS: f32 = 2.5;

/// The scene with a walk (or run) prompt under every stretch of path that no text
/// clip covers: a drawn path means "walk there", and the legs should step along it
/// rather than stand while the root slides. The prompts go after the user's conditions,
/// so their indices are unchanged. Audio-only takes are left as they are.
pub fn with_implied_walks(scene: &Scene) -> Scene {
    let mut out = scene.clone();
    if scene.variant == super::scene::Variant::AudioOnly {
        return out;
    }
    let texts = text_spans(scene);
    for c in &scene.conditions {
        let ConditionKind::Trajectory { points } = &c.kind else {
            continue;
        };
        let length: f32 = points
            .windows(2)
            .map(|w| Vec2::from(w[1]).distance(Vec2::from(w[0])))
            .sum();
        let speed = length / (c.end_secs - c.start_secs).max(1e-3);
        let prompt = if speed > RUN_SPEED_MPS {
            IMPLIED_RUN
        } else {
            IMPLIED_WALK
        };
        for (a, b) in minus_spans((c.start_secs, c.end_secs), &texts) {
            if b - a >= 0.5 {
                out.conditions.push(super::scene::SceneCondition::text(prompt, a, b));
            }
        }
    }
    out
}

/// The spans (seconds) of the scene's text clips.
fn text_spans(scene: &Scene) -> Vec<(f32, f32)> {
    scene
        .conditions
        .iter()
        .filter(|c| matches!(c.kind, ConditionKind::Text { .. }))
        .map(|c| (c.start_secs, c.end_secs))
        .collect()
}

/// `span` (seconds) minus the `taken` spans.
fn minus_spans(span: (f32, f32), taken: &[(f32, f32)]) -> Vec<(f32, f32)> {
    let mut free = vec![span];
    for &(a, b) in taken {
        free = free
            .into_iter()
            .flat_map(|(x, y)| {
                let mut parts = Vec::new();
                if a > x {
                    parts.push((x, a.min(y)));
                }
                if b < y {
                    parts.push((b.max(x), y));
                }
                if b <= x || a >= y {
                    parts = vec![(x, y)];
                }
                parts
            })
            .filter(|(x, y)| y - x > 1e-3)
            .collect();
    }
    free
}

/// The prompt that stands a speaker whose speech model learned no legs.
pub const IMPLIED_STAND: &str = "a person stands still";

/// The scene with a standing prompt on the legs under every stretch of speech that no
/// text clip covers, when the speech model learned only some parts (`s2g_parts`, from
/// its model card: a model trained on upper-body captures has no legs worth using).
/// Those frames still stand in place ([`Control`] treats the prompt as standing).
pub fn with_implied_stance(scene: &Scene, s2g_parts: Option<&[BodyPart]>) -> Scene {
    let mut out = scene.clone();
    let Some(parts) = s2g_parts else {
        return out;
    };
    if parts.contains(&BodyPart::Legs) || scene.variant == super::scene::Variant::AudioOnly {
        return out;
    }
    let texts = text_spans(scene);
    for c in &scene.conditions {
        let drives_legs = c.parts.is_empty() || c.parts.contains(&BodyPart::Legs);
        if !matches!(c.kind, ConditionKind::Audio { .. }) || !drives_legs {
            continue;
        }
        for (a, b) in minus_spans((c.start_secs, c.end_secs), &texts) {
            if b - a >= 0.25 {
                let mut stand = super::scene::SceneCondition::text(IMPLIED_STAND, a, b);
                stand.parts = vec![BodyPart::Legs];
                out.conditions.push(stand);
            }
        }
    }
    out
}

/// The scene's constraints, in frames and world metres.
pub struct Control {
    frames: usize,
    /// Where frame 0 stands: a path that starts with the scene places the character at
    /// its start, facing along it; otherwise the origin, facing −Y.
    pub placement: Placement,
    /// Paths: first frame and the floor point per frame.
    paths: Vec<(usize, Vec<Vec2>)>,
    guide_paths: bool,
    /// Whether keys' positions and targets are reached on x̂0 at every step.
    guide_reach: bool,
    /// Waypoints: frames, floor point, heading (our convention).
    waypoints: Vec<(usize, usize, Vec2, Option<f32>)>,
    pub keys: Vec<PoseKey>,
    pub targets: Vec<Target>,
    /// Frames whose legs nothing drives to move (speech, or no condition) and no path
    /// crosses: their prior velocity is standing still.
    standing: Vec<bool>,
    foot_cleanup: bool,
}

impl Control {
    /// `paths` are the trajectory conditions' spans and resampled points; `legs` the
    /// assignment whose legs owners decide where the character stands.
    pub fn new(scene: &Scene, paths: &[(usize, usize, Vec<Vec2>)], legs: &Assignment) -> Control {
        let frames = scene.frames();
        let placement = match paths.iter().find(|(a, _, _)| *a == 0) {
            Some((_, _, path)) => {
                let (_, start, yaw) = canonical_path(path);
                Placement {
                    xy: start,
                    yaw: wrap_angle(yaw),
                    ground_z: 0.0,
                }
            }
            None => Placement::default(),
        };
        let mut on_path = vec![false; frames];
        for (a, b, _) in paths {
            on_path[*a..*b].iter_mut().for_each(|x| *x = true);
        }
        let standing = (0..frames)
            .map(|f| {
                !on_path[f]
                    && match legs.body.get(f).map(|r| r[0]) {
                        Some(Owner::Condition(i)) => match &scene.conditions[i].kind {
                            ConditionKind::Text { prompt } => prompt == IMPLIED_STAND,
                            _ => true,
                        },
                        _ => true,
                    }
            })
            .collect();
        let mut waypoints = Vec::new();
        for c in &scene.conditions {
            if let ConditionKind::Waypoint { position, heading_deg } = &c.kind {
                let (a, b) = frame_span(c.start_secs, c.end_secs, frames);
                waypoints.push((
                    a.min(frames.saturating_sub(1)),
                    b,
                    Vec2::from(*position),
                    heading_deg.map(f32::to_radians),
                ));
            }
        }
        let (keys, targets) = collect(scene);
        Control {
            frames,
            placement,
            paths: paths.iter().map(|(a, _, p)| (*a, p.clone())).collect(),
            guide_paths: scene.trajectory_guidance,
            guide_reach: scene.reach_guidance,
            waypoints,
            keys,
            targets,
            standing,
            foot_cleanup: scene.foot_cleanup,
        }
    }

    /// Only the placement: for results whose parts were finished apart.
    pub fn placement_only(mut self) -> Control {
        self.keys.clear();
        self.targets.clear();
        self.foot_cleanup = false;
        self
    }

    /// Whether the per-step solve has anything to do.
    pub fn steers_sampling(&self) -> bool {
        (self.guide_paths && !self.paths.is_empty())
            || !self.waypoints.is_empty()
            || !self.keys.is_empty()
            || !self.targets.is_empty()
            || self.standing.iter().any(|&s| s)
    }

    /// One step's control on x̂0 (normalised body features, `frames × 205`, `stats` the
    /// body normalisation): the root solve, the pose keys' rotations, then their world
    /// positions and the effector targets reached on the solved root (the FK-gradient
    /// guidance of [`crate::motion::reach`]).
    pub fn apply_step(&self, b0: &mut [f32], stats: &FeatureStats, skeleton: &Skeleton) {
        if !self.steers_sampling() {
            return;
        }
        let mut raw = b0.to_vec();
        stats.denormalize(&mut raw);
        self.solve_root_of(&mut raw);
        for k in &self.keys {
            k.impose_on_features(&mut raw, skeleton);
        }
        if self.guide_reach && (!self.targets.is_empty() || self.keys.iter().any(|k| k.positions.is_some())) {
            let track = root_track(&raw, self.placement);
            for k in &self.keys {
                k.guide(&mut raw, &track, &self.placement, skeleton);
            }
            for t in &self.targets {
                t.guide(&mut raw, &track, &self.placement, skeleton);
            }
        }
        stats.normalize(&mut raw);
        b0.copy_from_slice(&raw);
    }

    /// The root targets for raw body features.
    pub fn root_targets(&self, raw: &[f32]) -> RootTargets {
        let v = &layout::ROOT_VELOCITY;
        let mut prior: Vec<[f64; 3]> = raw
            .chunks_exact(BODY_DIM)
            .map(|f| {
                let yaw_rate = f[layout::YAW_VELOCITY.start] as f64;
                [f[v.start] as f64, f[v.start + 1] as f64, yaw_rate]
            })
            .collect();
        sway_in_place(&mut prior, &self.standing);
        let p = self.placement;
        let mut t = RootTargets::new(prior, [p.xy.x as f64, p.xy.y as f64], p.yaw as f64);
        if self.guide_paths {
            for (a, path) in &self.paths {
                let pts: Vec<[f64; 2]> = path.iter().map(|q| [q.x as f64, q.y as f64]).collect();
                t.add_path(*a, &pts);
            }
        }
        for &(a, b, xy, heading) in &self.waypoints {
            for f in a..b.max(a + 1).min(self.frames) {
                t.add_waypoint(f, [xy.x as f64, xy.y as f64], heading.map(|h| h as f64));
            }
        }
        for k in &self.keys {
            if let Some(r) = k.root {
                t.add_waypoint(k.frame_idx, [r.x as f64, r.y as f64], k.heading().map(|h| h as f64));
            }
        }
        t
    }

    fn solve_root_of(&self, raw: &mut [f32]) {
        let t = self.root_targets(raw);
        let (v, _) = solve_root(&t);
        let (vel, yaw) = (layout::ROOT_VELOCITY.start, layout::YAW_VELOCITY.start);
        for (f, row) in raw.chunks_exact_mut(BODY_DIM).enumerate() {
            row[vel] = v[f][0] as f32;
            row[vel + 1] = v[f][1] as f32;
            row[yaw] = v[f][2] as f32;
        }
    }

    /// Feet planted on the finished motion (when the scene asks for it).
    pub fn plant_feet(&self, motion: &mut Motion, skeleton: &Skeleton) -> Option<CleanupReport> {
        self.foot_cleanup
            .then(|| plant_feet(motion, skeleton, &ContactSettings::default()))
    }

    /// The pose keys hit exactly on the finished motion; `label(i)` names condition `i`
    /// in errors.
    pub fn hit_keys(
        &self,
        motion: &mut Motion,
        skeleton: &Skeleton,
        label: &dyn Fn(usize) -> String,
    ) -> Result<(), MocoError> {
        for k in &self.keys {
            k.apply_exact(motion, skeleton, &label(k.condition))?;
        }
        Ok(())
    }

    /// The effector targets hit exactly on the finished motion (after the keys).
    pub fn hit_targets(
        &self,
        motion: &mut Motion,
        skeleton: &Skeleton,
        label: &dyn Fn(usize) -> String,
    ) -> Result<(), MocoError> {
        for t in &self.targets {
            t.apply_exact(motion, skeleton, &label(t.condition))?;
        }
        Ok(())
    }

    /// Whether the finish stages (feet, keys, targets) change the motion.
    pub fn edits_result(&self) -> bool {
        self.foot_cleanup || !self.keys.is_empty() || !self.targets.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::moco::scene::SceneCondition;

    #[test]
    fn a_speech_model_without_legs_gets_a_standing_prompt_where_no_text_drives_them() {
        let mut s = Scene::new(10.0);
        s.conditions = vec![
            SceneCondition::speech(std::path::Path::new("talk.wav"), 0.0, 0.0, 10.0),
            SceneCondition::text("a person waves", 2.0, 4.0),
        ];
        assert_eq!(with_implied_stance(&s, None).conditions.len(), 2);
        assert_eq!(with_implied_stance(&s, Some(&BodyPart::ALL)).conditions.len(), 2);
        let upper = [BodyPart::Spine, BodyPart::LeftArm, BodyPart::RightArm];
        let out = with_implied_stance(&s, Some(&upper));
        let added: Vec<(f32, f32)> = out.conditions[2..].iter().map(|c| (c.start_secs, c.end_secs)).collect();
        assert_eq!(added, vec![(0.0, 2.0), (4.0, 10.0)]);
        assert!(out.conditions[2..].iter().all(|c| c.parts == vec![BodyPart::Legs]
            && matches!(&c.kind, ConditionKind::Text { prompt } if prompt == IMPLIED_STAND)));
    }

    /// A standing stretch keeps the model's to-and-fro but not its drift: a steady walk
    /// at 1 m/s with a 0.05 m/s sway on top leaves only the sway; frames that walk
    /// (not standing) keep their velocity; a fast spin is capped.
    #[test]
    fn sway_keeps_the_to_and_fro_and_drops_the_drift() {
        let fps = crate::motion::features::FEATURE_FPS as f64;
        let n = 200;
        let mut prior: Vec<[f64; 3]> = (0..n)
            .map(|f| {
                let sway = 0.05 * (f as f64 * 2.0 * std::f64::consts::PI / fps).sin();
                [(1.0 + sway) / fps, 0.0, 3.0 / fps]
            })
            .collect();
        let standing: Vec<bool> = (0..n).map(|f| f < 150).collect();
        sway_in_place(&mut prior, &standing);
        let mid: f64 = prior[40..110].iter().map(|p| p[0]).sum::<f64>() / 70.0;
        assert!(mid.abs() * fps < 0.01, "drift {}", mid * fps);
        let peak = prior[40..110].iter().map(|p| p[0].abs()).fold(0.0, f64::max) * fps;
        assert!((0.03..0.07).contains(&peak), "sway {peak}");
        assert!(prior[..150]
            .iter()
            .all(|p| p[2].abs() <= MAX_SWAY_TURN_DEG_PER_SEC.to_radians() / fps + 1e-12));
        assert!((prior[160][0] * fps - 1.0).abs() < 0.06, "walking frames untouched");
    }
}
