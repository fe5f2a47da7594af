//! Analytic two-bone IK on a motion's local rotations (hip–knee–ankle,
//! shoulder–elbow–wrist), and the smooth in/out weight every correction is blended with.

use glam::{Quat, Vec3};

use super::Motion;
use crate::body::rotation::swing;
use crate::body::{fk::fk_frame, Pose, Skeleton, JOINT_COUNT, PARENTS};

/// A limb: root joint (hip / shoulder), middle (knee / elbow), end (ankle / wrist).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limb {
    pub root: usize,
    pub mid: usize,
    pub end: usize,
}

impl Limb {
    /// The limb ending at `end` (its parent and grandparent).
    pub fn ending_at(end: usize) -> Limb {
        let mid = PARENTS[end].max(0) as usize;
        let root = PARENTS[mid].max(0) as usize;
        Limb { root, mid, end }
    }
}

/// Raised-cosine falloff: 1 at distance 0, 0 at `radius` and beyond.
pub fn falloff(distance: f32, radius: f32) -> f32 {
    if radius <= 0.0 {
        return if distance <= 0.0 { 1.0 } else { 0.0 };
    }
    let x = (distance / radius).clamp(0.0, 1.0);
    0.5 * (1.0 + (std::f32::consts::PI * x).cos())
}

/// Turns the limb of frame `frame_idx` so its end reaches `target` (world metres),
/// keeping the bend in the plane the limb already bends in and the end joint's world
/// orientation. Returns how far the end still is from the target (0 when reachable).
/// `pose` must be that frame's FK; it is left stale.
pub fn solve_two_bone(
    motion: &mut Motion,
    skeleton: &Skeleton,
    pose: &Pose,
    frame_idx: usize,
    limb: Limb,
    target: Vec3,
) -> f32 {
    let (a, b, c) = (
        pose.positions[limb.root],
        pose.positions[limb.mid],
        pose.positions[limb.end],
    );
    let l1 = skeleton.offsets[limb.mid].length();
    let l2 = skeleton.offsets[limb.end].length();
    let to_target = target - a;
    let reach = l1 + l2;
    let dist = to_target.length();
    let Some(u) = to_target.try_normalize() else {
        return (c - target).length();
    };
    // Keep a sliver of bend: a fully straight limb has no plane to bend in next frame.
    let d = dist.clamp((l1 - l2).abs() + 1e-4, reach * 0.9999);
    let cos_a = ((l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d)).clamp(-1.0, 1.0);
    let sin_a = (1.0 - cos_a * cos_a).max(0.0).sqrt();
    // Bend direction: the current middle joint off the root→target line, else the
    // current end-to-middle offset, else any perpendicular.
    let perp = |v: Vec3| (v - u * u.dot(v)).try_normalize();
    let n = perp(b - a)
        .or_else(|| perp(b - c))
        .unwrap_or_else(|| u.any_orthonormal_vector());
    let b_new = a + u * (l1 * cos_a) + n * (l1 * sin_a);
    let c_new = a + u * d;
    let base = frame_idx * JOINT_COUNT;
    let parent_world = if limb.root == 0 {
        Quat::IDENTITY
    } else {
        pose.rotations[PARENTS[limb.root] as usize]
    };
    let root_world = (swing(b - a, b_new - a) * pose.rotations[limb.root]).normalize();
    // The middle joint after the root turned, then turned onto the new end.
    let mid_world_turned = root_world * motion.local_rotations[base + limb.mid];
    let end_dir_turned = mid_world_turned * skeleton.offsets[limb.end];
    let mid_world = (swing(end_dir_turned, c_new - b_new) * mid_world_turned).normalize();
    motion.local_rotations[base + limb.root] = (parent_world.inverse() * root_world).normalize();
    motion.local_rotations[base + limb.mid] = (root_world.inverse() * mid_world).normalize();
    motion.local_rotations[base + limb.end] = (mid_world.inverse() * pose.rotations[limb.end]).normalize();
    (c_new - target).length()
}

/// FK of one frame of a motion.
pub fn frame_pose(motion: &Motion, skeleton: &Skeleton, frame_idx: usize) -> Pose {
    fk_frame(
        skeleton,
        motion.frame_rotations(frame_idx),
        motion.root_translation[frame_idx],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::joint;

    #[test]
    fn two_bone_ik_reaches_and_keeps_the_foot_orientation() {
        let sk = Skeleton::rest();
        let mut m = Motion::rest(20.0, 1, &sk);
        // Bend the knee a little so the leg has a plane.
        m.local_rotations[joint::LEFT_KNEE] = Quat::from_rotation_x(0.3);
        let pose = frame_pose(&m, &sk, 0);
        let foot_rot = pose.rotations[joint::LEFT_ANKLE];
        let target = pose.positions[joint::LEFT_ANKLE] + Vec3::new(0.05, -0.15, 0.1);
        let miss = solve_two_bone(&mut m, &sk, &pose, 0, Limb::ending_at(joint::LEFT_ANKLE), target);
        assert!(miss < 1e-4, "{miss}");
        let after = frame_pose(&m, &sk, 0);
        assert!((after.positions[joint::LEFT_ANKLE] - target).length() < 1e-4);
        assert!(after.rotations[joint::LEFT_ANKLE].angle_between(foot_rot) < 1e-3);
        // The other leg is untouched.
        assert!((after.positions[joint::RIGHT_ANKLE] - pose.positions[joint::RIGHT_ANKLE]).length() < 1e-6);
        // Out of reach: the limb straightens toward it and reports the miss.
        let far = pose.positions[joint::LEFT_HIP] + Vec3::new(0.0, 0.0, -2.0);
        let miss = solve_two_bone(&mut m, &sk, &after, 0, Limb::ending_at(joint::LEFT_ANKLE), far);
        assert!(miss > 1.0, "{miss}");
    }
}
