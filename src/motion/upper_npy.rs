//! Upper-body captures stored as world joint positions and orientations: the 9-joint
//! `(frames, 9, 7)` `.npy` layout in which the ZEGGS speech takes circulate (hips,
//! Spine2, Spine3, both shoulders, elbows and wrists; x y z in metres, Y up, then a
//! world quaternion x y z w; 60 fps; the actor's right side is −x).
//!
//! Only the pelvis, spine and arms are known, so the legs, neck and head rest on their
//! parents and [`upper_body_dims`] names the body-feature dims that hold real motion:
//! training masks the rest (`moco dataset build --speech`).

use std::path::Path;

use glam::{Quat, Vec3};

use super::retarget::{aim_joint, push_local_rotations};
use super::{Motion, MotionError, EXPRESSION_COUNT};
use crate::body::rotation::{rot_z, rotation_between_frames, yaw_of};
use crate::body::skeleton::{joint, BodyPart};
use crate::body::{Skeleton, JOINT_COUNT, PARENTS};
use crate::motion::features::{body_layout, body_part_dims};

/// Joints of the layout, in file order.
pub const UPPER_JOINTS: [&str; 9] = [
    "Hips",
    "Spine2",
    "Spine3",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
];

/// The frame rate of the ZEGGS 9-joint files (their own README; the `.npy` has no rate).
pub const UPPER_NPY_FPS: f32 = 60.0;

/// Body-feature dims an upper-body capture really drives: the root (height, velocity,
/// turning), the pelvis rotation, the spine and both arms. Sorted.
pub fn upper_body_dims() -> Vec<usize> {
    let mut dims: Vec<usize> = (body_layout::ROOT_HEIGHT.start..body_layout::YAW_VELOCITY.end).collect();
    let pelvis_rot = body_layout::ROTATIONS.start + 6 * joint::PELVIS;
    dims.extend(pelvis_rot..pelvis_rot + 6);
    for part in [BodyPart::Spine, BodyPart::LeftArm, BodyPart::RightArm] {
        dims.extend(body_part_dims(part));
    }
    dims.sort_unstable();
    dims.dedup();
    dims
}

/// One frame of the layout, in our axes (Z up).
struct UpperPose {
    positions: [Vec3; 9],
    rotations: [Quat; 9],
}

/// Loads a `(frames, 9, 7)` upper-body `.npy` and retargets it onto `skeleton`.
pub fn load_upper_npy(path: &Path, skeleton: &Skeleton) -> Result<Motion, MotionError> {
    let file = path.display().to_string();
    let bytes = crate::fsio::read_limited(path, crate::limits::MAX_NPZ_ENTRY_BYTES)
        .map_err(|e| MotionError::invalid(&file, e.message))?;
    let array = crate::body::npy::parse_npy(&bytes, &file)?;
    if array.shape.len() != 3 || array.shape[1] != 9 || array.shape[2] != 7 {
        return Err(MotionError::invalid(
            &file,
            format!(
                "array of shape {:?}; an upper-body capture is (frames, 9, 7): joints {} with x y z (m, Y up) and a world quaternion x y z w",
                array.shape,
                UPPER_JOINTS.join(", ")
            ),
        ));
    }
    let frames = array.shape[0];
    if frames < 2 {
        return Err(MotionError::invalid(&file, "the capture has fewer than 2 frames"));
    }
    if frames > crate::limits::MAX_FRAMES {
        return Err(MotionError::invalid(
            &file,
            format!(
                "{frames} frames, more than {} (one hour at 120 fps)",
                crate::limits::MAX_FRAMES
            ),
        ));
    }
    if let Some(i) = array.data.iter().position(|v| !v.is_finite()) {
        return Err(MotionError::invalid(
            &file,
            format!("value {i} (frame {}) is not a finite number", i / 63),
        ));
    }
    // Y up → Z up, as for BVH files.
    let to_ours = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
    let poses: Vec<UpperPose> = array
        .data
        .chunks_exact(63)
        .map(|f| {
            let mut positions = [Vec3::ZERO; 9];
            let mut rotations = [Quat::IDENTITY; 9];
            for j in 0..9 {
                let v = &f[j * 7..j * 7 + 7];
                positions[j] = to_ours * Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32);
                let q = Quat::from_xyzw(v[3] as f32, v[4] as f32, v[5] as f32, v[6] as f32);
                rotations[j] = (to_ours * q.normalize() * to_ours.conjugate()).normalize();
            }
            UpperPose { positions, rotations }
        })
        .collect();
    let arm = (poses[0].positions[4] - poses[0].positions[3]).length();
    if !(0.05..1.0).contains(&arm) {
        return Err(MotionError::invalid(
            &file,
            format!("the right upper arm is {arm:.3} m long in frame 0; positions must be in metres, joints in the order {}", UPPER_JOINTS.join(", ")),
        ));
    }
    let rest = skeleton.rest_positions();
    let hips_z0 = median(poses.iter().map(|p| p.positions[0].z).collect());
    let pelvis_z = skeleton.rest_pelvis_height();
    let mut local_rotations = Vec::with_capacity(frames * JOINT_COUNT);
    let mut root_translation = Vec::with_capacity(frames);
    for pose in &poses {
        push_local_rotations(&retarget_upper_pose(pose, &rest), &mut local_rotations);
        // The legs are ours and straight, so the pelvis keeps our standing height and
        // the capture's bob around its own median.
        let h = pose.positions[0];
        root_translation.push(Vec3::new(h.x, h.y, pelvis_z + h.z - hips_z0));
    }
    let motion = Motion {
        fps: UPPER_NPY_FPS,
        local_rotations,
        root_translation,
        expressions: vec![0.0; frames * EXPRESSION_COUNT],
        has_details: false,
    };
    motion.validate(&file)?;
    Ok(motion.grounded(skeleton))
}

fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// Our world rotations for one upper-body pose.
fn retarget_upper_pose(pose: &UpperPose, rest: &[Vec3; JOINT_COUNT]) -> [Quat; JOINT_COUNT] {
    let p = |j: usize| pose.positions[j];
    let mut g = [Quat::IDENTITY; JOINT_COUNT];
    let aim = |g: &mut [Quat; JOINT_COUNT], j: usize, c: usize, dir: Vec3| aim_joint(g, rest, j, c, dir);
    // The source's left (+x in its rest frame) and up (+y, our +z after the axis change)
    // carried by a joint's world orientation.
    let frame_of = |q: Quat| (q * Vec3::X, q * Vec3::Z);
    let rest_hips_mid = 0.5 * (rest[1] + rest[2]);
    let (left, up) = frame_of(pose.rotations[0]);
    g[0] = rotation_between_frames(rest[1] - rest[2], rest[9] - rest_hips_mid, left, up).unwrap_or(Quat::IDENTITY);
    aim(&mut g, joint::SPINE1, joint::SPINE2, p(1) - p(0));
    aim(&mut g, joint::SPINE2, joint::SPINE3, p(2) - p(1));
    let (left, up) = frame_of(pose.rotations[2]);
    g[joint::SPINE3] =
        rotation_between_frames(rest[13] - rest[14], rest[12] - rest[9], left, up).unwrap_or(g[joint::SPINE2]);
    // No neck, head or collar in the layout: they rest on the chest.
    for j in [joint::NECK, joint::HEAD, joint::LEFT_COLLAR, joint::RIGHT_COLLAR] {
        g[j] = g[PARENTS[j] as usize];
    }
    // Legs straight under the pelvis's heading (masked in training).
    let stand = rot_z(yaw_of(g[0]));
    for j in [1, 2, 4, 5, 7, 8, 10, 11] {
        g[j] = stand;
    }
    // File order: right shoulder, elbow, wrist at 3..6, left at 6..9.
    for (src, shoulder, elbow, wrist) in [
        (6usize, joint::LEFT_SHOULDER, joint::LEFT_ELBOW, joint::LEFT_WRIST),
        (3usize, joint::RIGHT_SHOULDER, joint::RIGHT_ELBOW, joint::RIGHT_WRIST),
    ] {
        aim(&mut g, shoulder, elbow, p(src + 1) - p(src));
        aim(&mut g, elbow, wrist, p(src + 2) - p(src + 1));
        let delta = pose.rotations[src + 2] * pose.rotations[src + 1].conjugate();
        g[wrist] = (delta * g[elbow]).normalize();
    }
    for j in 22..JOINT_COUNT {
        g[j] = g[PARENTS[j] as usize];
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_upper_body_dims_hold_the_arms_and_spine_and_not_the_legs_or_head() {
        let dims = upper_body_dims();
        for part in [BodyPart::Spine, BodyPart::LeftArm, BodyPart::RightArm] {
            assert!(body_part_dims(part).iter().all(|d| dims.contains(d)));
        }
        let legs = body_part_dims(BodyPart::Legs);
        let leg_rotation = body_layout::ROTATIONS.start + 6 * joint::LEFT_KNEE;
        assert!(legs.contains(&leg_rotation) && !dims.contains(&leg_rotation));
        assert!(body_part_dims(BodyPart::Head).iter().all(|d| !dims.contains(d)));
        assert!(dims.contains(&0) && dims.contains(&3));
    }
}
