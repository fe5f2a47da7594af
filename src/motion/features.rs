//! The paper's per-frame features: 205 body numbers (STMC's "smplrifke" layout: Z up,
//! 20 fps, heading-canonical, root velocities integrated on decode) and 286 details
//! (30 finger joints 6D, jaw 6D, 100 expression coefficients).
//!
//! Body layout (half-open ranges):
//! `[0,1)` pelvis height above the ground · `[1,3)` pelvis XY velocity in the heading
//! frame (last frame extrapolated) · `[3,4)` yaw angular velocity · `[4,136)` 22 body
//! joints × 6D (the pelvis with its heading removed) · `[136,205)` 23 joints × 3
//! positions relative to the pelvis's floor point, in the heading frame.

use glam::{Quat, Vec2, Vec3};

use super::{Motion, EXPRESSION_COUNT};
use crate::body::rotation::{quat_from_rot6d, remove_yaw, rot6d_from_quat, rot_z, wrap_angle, yaw_of};
use crate::body::skeleton::joint::PELVIS;
use crate::body::skeleton::{BodyPart, BODY_JOINT_COUNT, FINGER_JOINTS, JAW, SMPL24_JOINTS};
use crate::body::{Skeleton, JOINT_COUNT};

/// Numbers per frame of the body features.
pub const BODY_DIM: usize = 205;
/// Numbers per frame of the details.
pub const DETAIL_DIM: usize = 286;
/// Frame rate of the features.
pub const FEATURE_FPS: f32 = 20.0;
/// Version of the feature layout, stored with datasets and checkpoints.
pub const FEATURE_LAYOUT_VERSION: u32 = 1;

/// Ranges of the body layout.
pub mod body_layout {
    use std::ops::Range;
    pub const ROOT_HEIGHT: Range<usize> = 0..1;
    pub const ROOT_VELOCITY: Range<usize> = 1..3;
    pub const YAW_VELOCITY: Range<usize> = 3..4;
    /// Root velocity and yaw velocity together: what T2V denoises.
    pub const ROOT_MOTION: Range<usize> = ROOT_VELOCITY.start..YAW_VELOCITY.end;
    pub const ROTATIONS: Range<usize> = 4..136;
    pub const POSITIONS: Range<usize> = 136..205;
}

/// Ranges of the details layout.
pub mod detail_layout {
    use std::ops::Range;
    pub const FINGERS: Range<usize> = 0..180;
    pub const JAW: Range<usize> = 180..186;
    pub const EXPRESSIONS: Range<usize> = 186..286;
}

/// Where frame 0 of an encoded motion stood in the world: encoding canonicalises it
/// away (start at the origin, heading 0, ground at z = 0); decoding can put it back.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Placement {
    /// Pelvis floor point of frame 0.
    pub xy: Vec2,
    /// Heading of frame 0 (radians about Z).
    pub yaw: f32,
    /// Height of the ground the motion was measured against.
    pub ground_z: f32,
}

/// Body features of a motion (which must be at [`FEATURE_FPS`] for the model; any rate
/// encodes). Returns `frames × 205` numbers and frame 0's placement.
pub fn encode_body(motion: &Motion, skeleton: &Skeleton) -> (Vec<f32>, Placement) {
    encode_body_on_ground(motion, skeleton, None)
}

/// [`encode_body`] against a known ground height (`None`: the lowest joint of the take,
/// as for captured data whose floor is unknown).
pub fn encode_body_on_ground(motion: &Motion, skeleton: &Skeleton, ground_z: Option<f32>) -> (Vec<f32>, Placement) {
    let poses = motion.poses(skeleton);
    let n = poses.len();
    let mut out = vec![0.0f32; n * BODY_DIM];
    if n == 0 {
        return (out, Placement::default());
    }
    let ground_z = ground_z.unwrap_or_else(|| {
        poses
            .iter()
            .flat_map(|p| SMPL24_JOINTS.iter().map(move |&j| p.positions[j].z))
            .fold(f32::INFINITY, f32::min)
    });
    let yaw: Vec<f32> = poses.iter().map(|p| yaw_of(p.rotations[PELVIS])).collect();
    let traj: Vec<Vec2> = poses.iter().map(|p| p.positions[PELVIS].truncate()).collect();
    let mut vel: Vec<Vec2> = traj.windows(2).map(|w| w[1] - w[0]).collect();
    match vel.len() {
        0 => vel.push(Vec2::ZERO),
        1 => vel.push(vel[0]),
        k => vel.push(2.0 * vel[k - 1] - vel[k - 2]),
    }
    for (t, pose) in poses.iter().enumerate() {
        let f = &mut out[t * BODY_DIM..(t + 1) * BODY_DIM];
        let heading_inv = rot_z(-yaw[t]);
        f[0] = pose.positions[PELVIS].z - ground_z;
        let v = heading_inv * vel[t].extend(0.0);
        f[1] = v.x;
        f[2] = v.y;
        f[3] = if t + 1 < n {
            wrap_angle(yaw[t + 1] - yaw[t])
        } else {
            0.0
        };
        let local = motion.frame_rotations(t);
        for j in 0..BODY_JOINT_COUNT {
            let q = if j == 0 {
                remove_yaw(pose.rotations[0])
            } else {
                local[j]
            };
            let o = body_layout::ROTATIONS.start + 6 * j;
            f[o..o + 6].copy_from_slice(&rot6d_from_quat(q));
        }
        let floor = traj[t].extend(ground_z);
        for (k, &j) in SMPL24_JOINTS[1..].iter().enumerate() {
            let p = heading_inv * (pose.positions[j] - floor);
            let o = body_layout::POSITIONS.start + 3 * k;
            f[o..o + 3].copy_from_slice(&p.to_array());
        }
    }
    let placement = Placement {
        xy: traj[0],
        yaw: yaw[0],
        ground_z,
    };
    (out, placement)
}

/// Motion from body features (`frames × 205`), placed at `placement`. Joints outside
/// the 22 body joints are left at rest; use [`apply_details`] for hands and face.
pub fn decode_body(features: &[f32], fps: f32, placement: Placement) -> Motion {
    let n = features.len() / BODY_DIM;
    let mut local_rotations = vec![Quat::IDENTITY; n * JOINT_COUNT];
    let mut root_translation = Vec::with_capacity(n);
    let mut yaw = placement.yaw;
    let mut xy = placement.xy;
    for t in 0..n {
        let f = &features[t * BODY_DIM..(t + 1) * BODY_DIM];
        let heading = rot_z(yaw);
        root_translation.push(xy.extend(f[0] + placement.ground_z));
        for j in 0..BODY_JOINT_COUNT {
            let o = body_layout::ROTATIONS.start + 6 * j;
            let q = quat_from_rot6d(&f[o..o + 6]);
            // The pelvis feature carries no yaw by construction (the heading is the
            // integrated yaw rate); a model's stray yaw there is dropped so the body faces
            // where the root solve turned it.
            local_rotations[t * JOINT_COUNT + j] = if j == PELVIS {
                (heading * remove_yaw(q)).normalize()
            } else {
                q
            };
        }
        // Integrate: the velocity of frame t moves the root to frame t + 1.
        let v = heading * Vec3::new(f[1], f[2], 0.0);
        xy += v.truncate();
        yaw += f[3];
    }
    Motion {
        fps,
        local_rotations,
        root_translation,
        expressions: vec![0.0; n * EXPRESSION_COUNT],
        has_details: false,
    }
}

/// The root's floor point and heading per frame of body features placed at
/// `placement`, integrated as [`decode_body`] does.
pub fn root_track(features: &[f32], placement: Placement) -> Vec<(Vec2, f32)> {
    let (mut yaw, mut xy) = (placement.yaw, placement.xy);
    features
        .chunks_exact(BODY_DIM)
        .map(|f| {
            let here = (xy, yaw);
            xy += (rot_z(yaw) * Vec3::new(f[1], f[2], 0.0)).truncate();
            yaw += f[3];
            here
        })
        .collect()
}

/// Joint positions straight from the position features (the 24 SMPL joints, pelvis
/// first), integrated into the world like [`decode_body`]: what a model predicts,
/// without FK.
pub fn decode_body_positions(features: &[f32], placement: Placement) -> Vec<[Vec3; 24]> {
    let n = features.len() / BODY_DIM;
    let mut out = Vec::with_capacity(n);
    let (mut yaw, mut xy) = (placement.yaw, placement.xy);
    for t in 0..n {
        let f = &features[t * BODY_DIM..(t + 1) * BODY_DIM];
        let heading = rot_z(yaw);
        let floor = xy.extend(placement.ground_z);
        let mut joints = [Vec3::ZERO; 24];
        joints[0] = floor + Vec3::new(0.0, 0.0, f[0]);
        for k in 0..23 {
            let o = body_layout::POSITIONS.start + 3 * k;
            joints[k + 1] = floor + heading * Vec3::new(f[o], f[o + 1], f[o + 2]);
        }
        out.push(joints);
        xy += (heading * Vec3::new(f[1], f[2], 0.0)).truncate();
        yaw += f[3];
    }
    out
}

/// Details of a motion: `frames × 286` (finger and jaw local rotations as 6D, then the
/// expression coefficients).
pub fn encode_details(motion: &Motion) -> Vec<f32> {
    let n = motion.frame_count();
    let mut out = vec![0.0f32; n * DETAIL_DIM];
    for t in 0..n {
        let f = &mut out[t * DETAIL_DIM..(t + 1) * DETAIL_DIM];
        let local = motion.frame_rotations(t);
        for (k, j) in FINGER_JOINTS.enumerate() {
            f[6 * k..6 * k + 6].copy_from_slice(&rot6d_from_quat(local[j]));
        }
        f[detail_layout::JAW].copy_from_slice(&rot6d_from_quat(local[JAW]));
        f[detail_layout::EXPRESSIONS]
            .copy_from_slice(&motion.expressions[t * EXPRESSION_COUNT..(t + 1) * EXPRESSION_COUNT]);
    }
    out
}

/// Writes details (`frames × 286`) into a motion's fingers, jaw and expressions.
pub fn apply_details(motion: &mut Motion, details: &[f32]) {
    let n = motion.frame_count().min(details.len() / DETAIL_DIM);
    for t in 0..n {
        let f = &details[t * DETAIL_DIM..(t + 1) * DETAIL_DIM];
        let local = &mut motion.local_rotations[t * JOINT_COUNT..(t + 1) * JOINT_COUNT];
        for (k, j) in FINGER_JOINTS.enumerate() {
            local[j] = quat_from_rot6d(&f[6 * k..6 * k + 6]);
        }
        local[JAW] = quat_from_rot6d(&f[detail_layout::JAW]);
        motion.expressions[t * EXPRESSION_COUNT..(t + 1) * EXPRESSION_COUNT]
            .copy_from_slice(&f[detail_layout::EXPRESSIONS]);
    }
    motion.has_details = true;
}

/// The body-feature dims a body part owns (STMC's `bptools`): rotations and positions
/// of its joints, and for the legs the root features `[0, 4)`. Hands and face own no
/// body dims (they live in the details).
pub fn body_part_dims(part: BodyPart) -> Vec<usize> {
    let mut dims = Vec::new();
    if part == BodyPart::Legs {
        dims.extend(body_layout::ROOT_HEIGHT.start..body_layout::YAW_VELOCITY.end);
    }
    let (rot, pos) = (body_layout::ROTATIONS.start, body_layout::POSITIONS.start);
    for j in (0..BODY_JOINT_COUNT).filter(|&j| BodyPart::of_body_joint(j) == Some(part)) {
        dims.extend(rot + 6 * j..rot + 6 * j + 6);
    }
    for (k, &j) in SMPL24_JOINTS[1..].iter().enumerate() {
        if BodyPart::of_body_joint(j) == Some(part) {
            dims.extend(pos + 3 * k..pos + 3 * k + 3);
        }
    }
    dims.sort_unstable();
    dims
}

/// A 0/1 mask over the 205 body dims for a set of parts.
pub fn body_part_mask(parts: &[BodyPart]) -> [bool; BODY_DIM] {
    let mut mask = [false; BODY_DIM];
    for &p in parts {
        for d in body_part_dims(p) {
            mask[d] = true;
        }
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::EulerRot;

    /// A walking-like synthetic motion: turning while moving, limbs swinging.
    fn turning_walk(frames: usize) -> Motion {
        let s = Skeleton::rest();
        let mut m = Motion::rest(FEATURE_FPS, frames, &s);
        for f in 0..frames {
            let t = f as f32 / FEATURE_FPS;
            let yaw = 0.8 * t + 3.0;
            let q = &mut m.local_rotations[f * JOINT_COUNT..(f + 1) * JOINT_COUNT];
            q[0] = rot_z(yaw) * Quat::from_euler(EulerRot::YXZ, 0.05 * t.sin(), 0.1, 0.0);
            for (j, r) in q.iter_mut().enumerate().skip(1) {
                *r = Quat::from_euler(
                    EulerRot::XYZ,
                    (3.0 * t + j as f32).sin() * 0.6,
                    0.2 * (t + j as f32).cos(),
                    0.1,
                );
            }
            m.root_translation[f] = Vec3::new(2.0 * t.cos() + 5.0, 2.0 * t.sin() - 1.0, 0.9 + 0.02 * (6.0 * t).sin());
        }
        m
    }

    #[test]
    fn body_round_trip_reproduces_joint_positions() {
        let s = Skeleton::rest();
        let m = turning_walk(60);
        let (feats, placement) = encode_body(&m, &s);
        assert_eq!(feats.len(), 60 * BODY_DIM);
        let back = decode_body(&feats, FEATURE_FPS, placement);
        let (a, b) = (m.poses(&s), back.poses(&s));
        for (pa, pb) in a.iter().zip(&b) {
            for &j in &SMPL24_JOINTS {
                assert!((pa.positions[j] - pb.positions[j]).length() < 1e-3);
            }
        }
        // The position features agree with FK of the decoded rotations.
        let from_feats = decode_body_positions(&feats, placement);
        for (pa, joints) in a.iter().zip(&from_feats) {
            for (k, &j) in SMPL24_JOINTS.iter().enumerate() {
                assert!((pa.positions[j] - joints[k]).length() < 1e-3);
            }
        }
    }

    #[test]
    fn features_are_heading_canonical() {
        let s = Skeleton::rest();
        let m = turning_walk(30);
        let mut turned = m.clone();
        let r = rot_z(1.3);
        for f in 0..30 {
            turned.local_rotations[f * JOINT_COUNT] = r * m.local_rotations[f * JOINT_COUNT];
            turned.root_translation[f] = r * m.root_translation[f] + Vec3::new(3.0, -4.0, 0.5);
        }
        let (a, _) = encode_body(&m, &s);
        let (b, _) = encode_body(&turned, &s);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-4);
        }
    }

    #[test]
    fn part_dims_have_the_papers_sizes_and_partition_the_body() {
        assert_eq!(body_part_dims(BodyPart::Legs).len(), 82);
        assert_eq!(body_part_dims(BodyPart::Spine).len(), 27);
        assert_eq!(body_part_dims(BodyPart::Head).len(), 18);
        assert_eq!(body_part_dims(BodyPart::LeftArm).len(), 39);
        assert_eq!(body_part_dims(BodyPart::RightArm).len(), 39);
        let mut count = [0; BODY_DIM];
        for p in BodyPart::ALL {
            for d in body_part_dims(p) {
                count[d] += 1;
            }
        }
        assert!(count.iter().all(|&c| c == 1));
        let speech = body_part_mask(&[BodyPart::Head, BodyPart::LeftArm, BodyPart::RightArm]);
        assert_eq!(speech.iter().filter(|&&b| b).count(), 96);
    }

    #[test]
    fn details_round_trip() {
        let mut m = turning_walk(5);
        for (i, e) in m.expressions.iter_mut().enumerate() {
            *e = (i as f32 * 0.37).sin();
        }
        let d = encode_details(&m);
        let mut back = Motion::rest(FEATURE_FPS, 5, &Skeleton::rest());
        apply_details(&mut back, &d);
        assert_eq!(back.expressions, m.expressions);
        for t in 0..5 {
            for j in FINGER_JOINTS.chain([JAW]) {
                assert!(back.frame_rotations(t)[j].dot(m.frame_rotations(t)[j]).abs() > 1.0 - 1e-6);
            }
        }
    }
}
