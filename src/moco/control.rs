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
use crate::body::Skeleton;
use crate::motion::contact::{plant_feet, CleanupReport, ContactSettings};
use crate::motion::features::{body_layout as layout, root_track, Placement, BODY_DIM};
use crate::motion::stats::FeatureStats;
use crate::motion::Motion;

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
    let texts: Vec<(f32, f32)> = scene
        .conditions
        .iter()
        .filter(|c| matches!(c.kind, ConditionKind::Text { .. }))
        .map(|c| (c.start_secs, c.end_secs))
        .collect();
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
        // The path's span minus the text clips.
        let mut free = vec![(c.start_secs, c.end_secs)];
        for &(a, b) in &texts {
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
        for (a, b) in free {
            if b - a >= 0.5 {
                out.conditions.push(super::scene::SceneCondition::text(prompt, a, b));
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
                        Some(Owner::Condition(i)) => !matches!(scene.conditions[i].kind, ConditionKind::Text { .. }),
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
        let prior: Vec<[f64; 3]> = raw
            .chunks_exact(BODY_DIM)
            .zip(&self.standing)
            .map(|(f, &stand)| {
                let yaw_rate = f[layout::YAW_VELOCITY.start] as f64;
                if stand {
                    [0.0, 0.0, yaw_rate]
                } else {
                    [f[v.start] as f64, f[v.start + 1] as f64, yaw_rate]
                }
            })
            .collect();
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

    /// The finished motion: feet planted (when on), then keys and targets hit exactly.
    /// `label(i)` names condition `i` in errors.
    pub fn finish(
        &self,
        motion: &mut Motion,
        skeleton: &Skeleton,
        label: &dyn Fn(usize) -> String,
    ) -> Result<Option<CleanupReport>, MocoError> {
        let report = self
            .foot_cleanup
            .then(|| plant_feet(motion, skeleton, &ContactSettings::default()));
        for k in &self.keys {
            k.apply_exact(motion, skeleton, &label(k.condition))?;
        }
        for t in &self.targets {
            t.apply_exact(motion, skeleton, &label(t.condition))?;
        }
        Ok(report)
    }

    /// Whether [`Control::finish`] changes the motion.
    pub fn edits_result(&self) -> bool {
        self.foot_cleanup || !self.keys.is_empty() || !self.targets.is_empty()
    }
}
