//! Forward kinematics on the SMPL-X tree, batched over frames.

use glam::{Quat, Vec3};

use super::skeleton::{Skeleton, JOINT_COUNT, PARENTS};

/// World-space joint transforms of one frame.
#[derive(Clone, Debug)]
pub struct Pose {
    /// `world_from_joint` rotations.
    pub rotations: [Quat; JOINT_COUNT],
    /// Joint positions in metres.
    pub positions: [Vec3; JOINT_COUNT],
}

/// Forward kinematics of one frame: local rotations (parent-relative) and the pelvis's
/// world position.
pub fn fk_frame(skeleton: &Skeleton, local: &[Quat], root_translation: Vec3) -> Pose {
    let mut rotations = [Quat::IDENTITY; JOINT_COUNT];
    let mut positions = [Vec3::ZERO; JOINT_COUNT];
    rotations[0] = local[0];
    positions[0] = root_translation;
    for j in 1..JOINT_COUNT {
        let p = PARENTS[j] as usize;
        positions[j] = positions[p] + rotations[p] * skeleton.offsets[j];
        rotations[j] = rotations[p] * local[j];
    }
    Pose { rotations, positions }
}

/// Forward kinematics of many frames: `local` holds `frames × 55` rotations.
pub fn forward_kinematics(skeleton: &Skeleton, local: &[Quat], root_translation: &[Vec3]) -> Vec<Pose> {
    local
        .chunks_exact(JOINT_COUNT)
        .zip(root_translation)
        .map(|(l, t)| fk_frame(skeleton, l, *t))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fk_matches_a_hand_computed_arm() {
        let s = Skeleton::rest();
        let rest = s.rest_positions();
        let mut local = [Quat::IDENTITY; JOINT_COUNT];
        // Left shoulder (16) turned 90° about Z: the arm, along +X at rest, points along +Y
        // (backwards); the elbow (18) then bent 90° about Z again: the forearm points -X.
        local[16] = Quat::from_rotation_z(std::f32::consts::FRAC_PI_2);
        local[18] = Quat::from_rotation_z(std::f32::consts::FRAC_PI_2);
        let root = Vec3::new(1.0, 2.0, 0.9);
        let pose = fk_frame(&s, &local, root);
        let shoulder = root + rest[16];
        let upper = (rest[18] - rest[16]).length();
        let fore = (rest[20] - rest[18]).length();
        let elbow = shoulder + Vec3::new(0.0, upper, 0.0);
        let wrist = elbow + Vec3::new(-fore, 0.0, 0.0);
        assert!((pose.positions[16] - shoulder).length() < 1e-5);
        assert!(
            (pose.positions[18] - elbow).length() < 1e-5,
            "{:?} vs {elbow:?}",
            pose.positions[18]
        );
        assert!((pose.positions[20] - wrist).length() < 1e-5);
        // Untouched joints sit at rest + root.
        assert!((pose.positions[10] - (root + rest[10])).length() < 1e-6);
    }
}
