//! Pose keys and effector targets: read from files, imposed on x̂0 at every denoising
//! step (the keyed features written into the estimate around the key, so the next steps
//! build the motion through it), and hit exactly at the end by rotations and two-bone IK
//! blended in and out over [`BLEND_FRAMES`].

use std::path::Path;

use glam::{Quat, Vec3};

use super::scene::{ConditionKind, Effector, Scene};
use super::timeline::frame_span;
use super::MocoError;
use crate::body::rotation::{quat_from_rot6d, remove_yaw, rot6d_from_quat, yaw_of};
use crate::body::skeleton::SMPL24_JOINTS;
use crate::body::{fk::fk_frame, BodyPart, Skeleton, BODY_JOINT_COUNT, JOINT_COUNT};
use crate::motion::features::{body_layout as layout, BODY_DIM};
use crate::motion::ik::{falloff, frame_pose, solve_two_bone, Limb};
use crate::motion::Motion;

/// Frames over which a key's or target's correction fades in and out (0.5 s at 20 fps).
pub const BLEND_FRAMES: usize = 10;
/// Frames on either side of a key whose x̂0 is pulled toward it during sampling.
const IMPUTE_FRAMES: usize = 2;
/// A target the limb misses by more than this after IK is reported unreachable (m).
pub const REACH_TOLERANCE_M: f32 = 0.02;

/// The 22 body-joint rotations (joint 0: the pelvis's world rotation) and the pelvis
/// position of frame `frame_idx` of a BVH or BEAT2/SMPL-X npz file, on our skeleton.
pub fn pose_from_file(path: &Path, frame_idx: usize) -> Result<(Vec<[f32; 4]>, [f32; 3]), String> {
    let sk = Skeleton::rest();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let motion = match ext.as_str() {
        "bvh" => crate::motion::retarget::load_bvh_motion(path, &sk).map_err(|e| e.to_string())?,
        "npz" => crate::motion::npz::load_beat2(path, &sk).map_err(|e| e.to_string())?,
        _ => return Err(format!("{}: a pose key reads a .bvh or .npz file", path.display())),
    };
    if frame_idx >= motion.frame_count() {
        return Err(format!(
            "{}: frame_idx {frame_idx} is past its last frame ({})",
            path.display(),
            motion.frame_count().saturating_sub(1)
        ));
    }
    Ok(pose_of_frame(&motion, frame_idx))
}

/// A pose key captured from frame `frame_idx` of a motion.
pub fn pose_of_frame(motion: &Motion, frame_idx: usize) -> (Vec<[f32; 4]>, [f32; 3]) {
    let r = motion.frame_rotations(frame_idx);
    let rotations = r[..BODY_JOINT_COUNT].iter().map(|q| q.to_array()).collect();
    (rotations, motion.root_translation[frame_idx].to_array())
}

/// A pose key as the sampler uses it.
#[derive(Clone, Debug)]
pub struct PoseKey {
    pub condition: usize,
    pub frame_idx: usize,
    /// Parent-relative rotations of the 22 body joints (joint 0 in the world).
    pub rotations: Vec<Quat>,
    /// Which of them are keyed.
    pub keyed: [bool; BODY_JOINT_COUNT],
    /// The pelvis position, when the legs are keyed and the key has one.
    pub root: Option<Vec3>,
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
            ConditionKind::Pose { rotations, root, .. } => {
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
                keys.push(PoseKey {
                    condition: i,
                    frame_idx: a,
                    rotations: rotations.iter().map(|q| Quat::from_array(*q).normalize()).collect(),
                    keyed,
                    root: root.filter(|_| keyed[0]).map(Vec3::from),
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
    /// The pelvis heading of the key (our convention), when it places the root.
    pub fn heading(&self) -> Option<f32> {
        self.root.map(|_| yaw_of(self.rotations[0]))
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
                *q = if self.keyed[j] {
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
                if self.keyed[j] {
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

    /// Hits the key exactly at its frame: each keyed rotation (and the root) is turned
    /// onto the key there, the same correction fading out over [`BLEND_FRAMES`].
    pub fn apply_exact(&self, motion: &mut Motion) {
        let n = motion.frame_count();
        if self.frame_idx >= n {
            return;
        }
        let k = self.frame_idx;
        for j in 0..BODY_JOINT_COUNT {
            if !self.keyed[j] {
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
    }
}

impl Target {
    /// Reaches the target with two-bone IK over its frames, fading in and out over
    /// [`BLEND_FRAMES`]; an error names the condition when the limb cannot reach it.
    pub fn apply_exact(&self, motion: &mut Motion, skeleton: &Skeleton, label: &str) -> Result<(), MocoError> {
        let n = motion.frame_count();
        let (a, b) = (self.frames.0.min(n), self.frames.1.min(n));
        let end = self.joint.joint();
        let limb = Limb::ending_at(end);
        let mut worst = (0.0f32, a);
        for f in a.saturating_sub(BLEND_FRAMES)..(b + BLEND_FRAMES).min(n) {
            let d = if f < a {
                (a - f) as f32
            } else if f >= b {
                (f + 1 - b) as f32
            } else {
                0.0
            };
            let w = falloff(d, (BLEND_FRAMES + 1) as f32);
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
