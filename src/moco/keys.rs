//! Pose keys and effector targets: read from files, imposed on x̂0 at every denoising
//! step (keyed rotations written into the estimate around the key; keyed world
//! positions and effector targets reached by the FK-gradient solve of
//! [`crate::motion::reach`] on the estimate's pose, so the next steps build the motion
//! through them), and hit exactly at the end (rotations, the same solve, two-bone IK)
//! blended in and out over [`BLEND_FRAMES`].

use glam::{Quat, Vec2, Vec3};

// Pose files are read below the scene (which reads its keys); named here too, where
// the editor and the eval look for them.
pub use super::pose_file::{pose_from_file, pose_of_frame, positions_of_frame, FilePose};
use super::scene::{ConditionKind, Effector, Scene};
use super::timeline::frame_span;
use super::MocoError;
use crate::body::rotation::{quat_from_rot6d, remove_yaw, rot6d_from_quat, yaw_of};
use crate::body::skeleton::SMPL24_JOINTS;
use crate::body::{fk::fk_frame, BodyPart, Skeleton, BODY_JOINT_COUNT, JOINT_COUNT};
use crate::motion::features::Placement;
use crate::motion::features::{body_layout as layout, BODY_DIM};
use crate::motion::ik::{falloff, frame_pose, solve_two_bone, Limb};
use crate::motion::reach::{body_stiffness, chain_stiffness, reach_pose, JointGoal, Stiffness};
use crate::motion::Motion;

/// Frames over which a key's or target's correction fades in and out (0.5 s at 20 fps).
pub const BLEND_FRAMES: usize = 10;
/// Frames on either side of a key whose x̂0 is pulled toward it during sampling.
const IMPUTE_FRAMES: usize = 2;
/// A target the limb misses by more than this after IK is reported unreachable (m).
pub const REACH_TOLERANCE_M: f32 = 0.02;

/// A pose key as the sampler uses it.
#[derive(Clone, Debug)]
pub struct PoseKey {
    pub condition: usize,
    pub frame_idx: usize,
    /// Parent-relative rotations of the 22 body joints (joint 0 in the world); empty
    /// when the key pins positions only.
    pub rotations: Vec<Quat>,
    /// Which joints are keyed (their rotations, positions, or both).
    pub keyed: [bool; BODY_JOINT_COUNT],
    /// The pelvis position, when the legs are keyed and the key has one.
    pub root: Option<Vec3>,
    /// World positions of the 22 body joints, when the key pins positions.
    pub positions: Option<Vec<Vec3>>,
}

/// An effector target as the sampler uses it.
#[derive(Clone, Debug)]
pub struct Target {
    pub condition: usize,
    pub joint: Effector,
    pub frames: (usize, usize),
    pub position: Vec3,
}

/// The scene's keys and targets, in frames.
pub fn collect(scene: &Scene) -> (Vec<PoseKey>, Vec<Target>) {
    let frames = scene.frames();
    let mut keys = Vec::new();
    let mut targets = Vec::new();
    for (i, c) in scene.conditions.iter().enumerate() {
        let (a, _) = frame_span(c.start_secs, c.end_secs, frames);
        let a = a.min(frames.saturating_sub(1));
        match &c.kind {
            ConditionKind::Pose {
                rotations,
                root,
                positions,
                ..
            } => {
                let parts: Vec<BodyPart> = if c.parts.is_empty() {
                    BodyPart::ALL.to_vec()
                } else {
                    c.parts.clone()
                };
                let mut keyed = [false; BODY_JOINT_COUNT];
                for p in &parts {
                    for &j in p.joints() {
                        if j < BODY_JOINT_COUNT {
                            keyed[j] = true;
                        }
                    }
                }
                let positions: Option<Vec<Vec3>> =
                    (positions.len() == BODY_JOINT_COUNT).then(|| positions.iter().map(|p| Vec3::from(*p)).collect());
                // Positions alone place the pelvis where they put it.
                let root = root
                    .map(Vec3::from)
                    .or_else(|| positions.as_ref().map(|p| p[0]))
                    .filter(|_| keyed[0]);
                keys.push(PoseKey {
                    condition: i,
                    frame_idx: a,
                    rotations: rotations.iter().map(|q| Quat::from_array(*q).normalize()).collect(),
                    keyed,
                    root,
                    positions,
                });
            }
            ConditionKind::Effector { joint, position } => {
                let end = ((c.end_secs * crate::motion::features::FEATURE_FPS).round() as usize)
                    .clamp(a + 1, frames.max(a + 1));
                targets.push(Target {
                    condition: i,
                    joint: *joint,
                    frames: (a, end.min(frames)),
                    position: Vec3::from(*position),
                });
            }
            _ => {}
        }
    }
    (keys, targets)
}

impl PoseKey {
    /// The pelvis heading of the key (our convention), when it places the root: the
    /// pelvis rotation's, or with positions only the hips' (left hip along +X at rest).
    pub fn heading(&self) -> Option<f32> {
        self.root?;
        if let Some(q) = self.rotations.first() {
            return Some(yaw_of(*q));
        }
        let p = self.positions.as_ref()?;
        use crate::body::joint::{LEFT_HIP, RIGHT_HIP};
        let lateral = (p[LEFT_HIP] - p[RIGHT_HIP]).truncate();
        (lateral.length() > 1e-4).then(|| lateral.y.atan2(lateral.x))
    }

    /// Whether joint `j`'s rotation is keyed.
    fn rotation_keyed(&self, j: usize) -> bool {
        self.keyed[j] && self.rotations.len() == BODY_JOINT_COUNT
    }

    /// The keyed joints' world positions as goals (the pelvis is the root's business).
    fn position_goals(&self) -> Vec<JointGoal> {
        let Some(p) = &self.positions else {
            return Vec::new();
        };
        (1..BODY_JOINT_COUNT)
            .filter(|&j| self.keyed[j])
            .map(|j| JointGoal {
                joint: j,
                position: p[j],
            })
            .collect()
    }

    /// Writes the key into raw (denormalised) body features `body` (`frames × 205`)
    /// around its frame: keyed rotations, the pelvis height, and the joint positions of
    /// the frame's pose with the keyed rotations in it, blended by distance to the key.
    pub fn impose_on_features(&self, body: &mut [f32], skeleton: &Skeleton) {
        let frames = body.len() / BODY_DIM;
        let lo = self.frame_idx.saturating_sub(IMPUTE_FRAMES);
        let hi = (self.frame_idx + IMPUTE_FRAMES + 1).min(frames);
        for f in lo..hi {
            let w = falloff((f as f32 - self.frame_idx as f32).abs(), (IMPUTE_FRAMES + 1) as f32);
            let row = &mut body[f * BODY_DIM..(f + 1) * BODY_DIM];
            let mut local = [Quat::IDENTITY; JOINT_COUNT];
            for (j, q) in local.iter_mut().enumerate().take(BODY_JOINT_COUNT) {
                let o = layout::ROTATIONS.start + 6 * j;
                *q = if self.rotation_keyed(j) {
                    if j == 0 {
                        remove_yaw(self.rotations[0])
                    } else {
                        self.rotations[j]
                    }
                } else {
                    quat_from_rot6d(&row[o..o + 6])
                };
            }
            let height = match self.root {
                Some(r) => r.z,
                None => row[layout::ROOT_HEIGHT.start],
            };
            let pose = fk_frame(skeleton, &local, Vec3::new(0.0, 0.0, height));
            let mix = |dst: &mut f32, v: f32| *dst = (1.0 - w) * *dst + w * v;
            mix(&mut row[layout::ROOT_HEIGHT.start], height);
            for j in 0..BODY_JOINT_COUNT {
                if self.rotation_keyed(j) {
                    let o = layout::ROTATIONS.start + 6 * j;
                    let r6 = rot6d_from_quat(local[j]);
                    for d in 0..6 {
                        mix(&mut row[o + d], r6[d]);
                    }
                }
            }
            for (k, &j) in SMPL24_JOINTS[1..].iter().enumerate() {
                let o = layout::POSITIONS.start + 3 * k;
                let p = pose.positions[j];
                for d in 0..3 {
                    mix(&mut row[o + d], p[d]);
                }
            }
        }
    }

    /// Reaches the key's world positions on this step's x̂0 (raw body features, `track`
    /// the root's floor point and heading per frame after the root solve) around its
    /// frame, pulled in by distance to the key over [`BLEND_FRAMES`].
    pub fn guide(&self, body: &mut [f32], track: &[(Vec2, f32)], placement: &Placement, skeleton: &Skeleton) {
        let goals = self.position_goals();
        if goals.is_empty() {
            return;
        }
        // As wide as the final correction's fade: a pull over ±2 frames (as rotations
        // are imposed) left 1.21× the unkeyed jitter around the key (worst 1.64×), ±10
        // frames 1.13× (worst 1.48×) on `moco eval trajectory --suites keys`.
        let k = self.frame_idx;
        reach_rows(
            body,
            track,
            placement.ground_z,
            skeleton,
            &goals,
            &body_stiffness(),
            k.saturating_sub(BLEND_FRAMES)..k + BLEND_FRAMES + 1,
            |f| falloff((f as f32 - k as f32).abs(), (BLEND_FRAMES + 1) as f32),
        );
    }

    /// Hits the key exactly at its frame: each keyed rotation (and the root) is turned
    /// onto the key there, then the keyed world positions are reached; the same
    /// corrections fade out over [`BLEND_FRAMES`]. An error names the condition and the
    /// joint when a keyed position is out of the bones' reach.
    pub fn apply_exact(&self, motion: &mut Motion, skeleton: &Skeleton, label: &str) -> Result<(), MocoError> {
        let n = motion.frame_count();
        if self.frame_idx >= n {
            return Ok(());
        }
        let k = self.frame_idx;
        for j in 0..BODY_JOINT_COUNT {
            if !self.rotation_keyed(j) {
                continue;
            }
            let current = motion.local_rotations[k * JOINT_COUNT + j];
            // Without a root the key does not say where the body faces: keep its heading.
            let key = if j == 0 && self.root.is_none() {
                crate::body::rotation::rot_z(yaw_of(current)) * remove_yaw(self.rotations[0])
            } else {
                self.rotations[j]
            };
            let delta = (key * current.inverse()).normalize();
            for f in k.saturating_sub(BLEND_FRAMES)..(k + BLEND_FRAMES + 1).min(n) {
                let w = falloff((f as f32 - k as f32).abs(), (BLEND_FRAMES + 1) as f32);
                let q = &mut motion.local_rotations[f * JOINT_COUNT + j];
                *q = if f == k {
                    key
                } else {
                    (Quat::IDENTITY.slerp(delta, w) * *q).normalize()
                };
            }
        }
        if let Some(root) = self.root {
            let delta = root - motion.root_translation[k];
            for f in k.saturating_sub(BLEND_FRAMES)..(k + BLEND_FRAMES + 1).min(n) {
                let w = falloff((f as f32 - k as f32).abs(), (BLEND_FRAMES + 1) as f32);
                motion.root_translation[f] += delta * w;
            }
            motion.root_translation[k] = root;
        }
        let goals = self.position_goals();
        if goals.is_empty() {
            return Ok(());
        }
        let base = k * JOINT_COUNT;
        let r = reach_pose(
            skeleton,
            &motion.local_rotations[base..base + BODY_JOINT_COUNT],
            motion.root_translation[k],
            &goals,
            &body_stiffness(),
        );
        for f in k.saturating_sub(BLEND_FRAMES)..(k + BLEND_FRAMES + 1).min(n) {
            let w = falloff((f as f32 - k as f32).abs(), (BLEND_FRAMES + 1) as f32);
            for (j, d) in r.delta.iter().enumerate() {
                if *d != Quat::IDENTITY {
                    let q = &mut motion.local_rotations[f * JOINT_COUNT + j];
                    *q = (Quat::IDENTITY.slerp(*d, w) * *q).normalize();
                }
            }
        }
        if r.worst_miss_m > REACH_TOLERANCE_M {
            return Err(MocoError::Scene(format!(
                "{label}: unreachable: the {} misses its keyed position by {:.2} m; the positions must fit this skeleton's bones (take them from a frame of a take or a BVH/npz file, `pin: \"positions\"`)",
                crate::body::skeleton::JOINT_NAMES[r.worst_joint],
                r.worst_miss_m
            )));
        }
        Ok(())
    }
}

/// Reaches world `goals` on the frames `span` of raw body features (`track`: the
/// root's floor point and heading per frame), each goal pulled from where the frame has
/// the joint by `weight(frame)`; rewrites the turned joints' rotations and every joint
/// position of those rows.
#[allow(clippy::too_many_arguments)]
fn reach_rows(
    body: &mut [f32],
    track: &[(Vec2, f32)],
    ground_z: f32,
    skeleton: &Skeleton,
    goals: &[JointGoal],
    stiffness: &Stiffness,
    span: std::ops::Range<usize>,
    weight: impl Fn(usize) -> f32,
) {
    let frames = (body.len() / BODY_DIM).min(track.len());
    for f in span.start.min(frames)..span.end.min(frames) {
        let row = &mut body[f * BODY_DIM..(f + 1) * BODY_DIM];
        reach_row(row, skeleton, track[f], ground_z, goals, weight(f), stiffness);
    }
}

/// [`reach_rows`] on one row, `floor` its root's floor point and heading.
fn reach_row(
    row: &mut [f32],
    skeleton: &Skeleton,
    floor: (Vec2, f32),
    ground_z: f32,
    goals: &[JointGoal],
    w: f32,
    stiffness: &Stiffness,
) {
    if w <= 0.0 {
        return;
    }
    let mut local = [Quat::IDENTITY; JOINT_COUNT];
    for (j, q) in local.iter_mut().enumerate().take(BODY_JOINT_COUNT) {
        let o = layout::ROTATIONS.start + 6 * j;
        *q = quat_from_rot6d(&row[o..o + 6]);
    }
    // The row is in the frame's heading frame, pelvis over the floor point.
    let height = row[layout::ROOT_HEIGHT.start];
    let root = Vec3::new(0.0, 0.0, height);
    let heading_inv = crate::body::rotation::rot_z(-floor.1);
    let pose = fk_frame(skeleton, &local, root);
    let local_goals: Vec<JointGoal> = goals
        .iter()
        .map(|g| {
            let here = heading_inv * (g.position - floor.0.extend(ground_z));
            JointGoal {
                joint: g.joint,
                position: pose.positions[g.joint].lerp(here, w),
            }
        })
        .collect();
    let r = reach_pose(skeleton, &local, root, &local_goals, stiffness);
    for (j, d) in r.delta.iter().enumerate() {
        if *d == Quat::IDENTITY {
            continue;
        }
        local[j] = (*d * local[j]).normalize();
        if j == 0 {
            // The pelvis feature carries no heading: the root's yaw rate does.
            local[0] = remove_yaw(local[0]);
        }
        let o = layout::ROTATIONS.start + 6 * j;
        row[o..o + 6].copy_from_slice(&rot6d_from_quat(local[j]));
    }
    let pose = fk_frame(skeleton, &local, root);
    for (k, &j) in SMPL24_JOINTS[1..].iter().enumerate() {
        let o = layout::POSITIONS.start + 3 * k;
        row[o..o + 3].copy_from_slice(&pose.positions[j].to_array());
    }
}

impl Target {
    /// Pulls the effector toward the target on this step's x̂0 (raw body features,
    /// `track` as for [`PoseKey::guide`]) over its frames, fading in and out over
    /// [`BLEND_FRAMES`] as [`Target::apply_exact`] does, by the FK-gradient solve on the
    /// joints above it.
    pub fn guide(&self, body: &mut [f32], track: &[(Vec2, f32)], placement: &Placement, skeleton: &Skeleton) {
        let (a, b) = self.frames;
        let goal = [JointGoal {
            joint: self.joint.joint(),
            position: self.position,
        }];
        reach_rows(
            body,
            track,
            placement.ground_z,
            skeleton,
            &goal,
            &chain_stiffness(self.joint.joint()),
            a.saturating_sub(BLEND_FRAMES)..b + BLEND_FRAMES,
            |f| self.weight_at(f),
        );
    }

    /// 1 over the target's frames, fading to 0 over [`BLEND_FRAMES`] outside them.
    fn weight_at(&self, f: usize) -> f32 {
        let (a, b) = self.frames;
        let d = if f < a {
            (a - f) as f32
        } else if f >= b {
            (f + 1 - b) as f32
        } else {
            0.0
        };
        falloff(d, (BLEND_FRAMES + 1) as f32)
    }

    /// Reaches the target with two-bone IK over its frames, fading in and out over
    /// [`BLEND_FRAMES`]; an error names the condition when the limb cannot reach it.
    pub fn apply_exact(&self, motion: &mut Motion, skeleton: &Skeleton, label: &str) -> Result<(), MocoError> {
        let n = motion.frame_count();
        let (a, b) = (self.frames.0.min(n), self.frames.1.min(n));
        let end = self.joint.joint();
        let limb = Limb::ending_at(end);
        let mut worst = (0.0f32, a);
        for f in a.saturating_sub(BLEND_FRAMES)..(b + BLEND_FRAMES).min(n) {
            let w = self.weight_at(f);
            let pose = frame_pose(motion, skeleton, f);
            let goal = pose.positions[end].lerp(self.position, w);
            let miss = solve_two_bone(motion, skeleton, &pose, f, limb, goal);
            if (a..b).contains(&f) && miss > worst.0 {
                worst = (miss, f);
            }
        }
        if worst.0 > REACH_TOLERANCE_M {
            return Err(MocoError::Scene(format!(
                "{label}: unreachable: the {} misses it by {:.2} m at {:.2} s; move the target within reach of the body or add a waypoint that brings the body closer",
                self.joint.name(),
                worst.0,
                worst.1 as f32 / motion.fps
            )));
        }
        Ok(())
    }
}
