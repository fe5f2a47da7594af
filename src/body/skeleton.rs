//! The SMPL-X joint tree (names, parents, body-part groups) and the rest skeleton.

use glam::Vec3;

use super::rest_data::{REST_HEAD_TOP, REST_JOINT_POSITIONS};

/// Number of SMPL-X joints.
pub const JOINT_COUNT: usize = 55;

/// SMPL-X joint names, in SMPL-X order.
pub const JOINT_NAMES: [&str; JOINT_COUNT] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "jaw",
    "left_eye",
    "right_eye",
    "left_index1",
    "left_index2",
    "left_index3",
    "left_middle1",
    "left_middle2",
    "left_middle3",
    "left_pinky1",
    "left_pinky2",
    "left_pinky3",
    "left_ring1",
    "left_ring2",
    "left_ring3",
    "left_thumb1",
    "left_thumb2",
    "left_thumb3",
    "right_index1",
    "right_index2",
    "right_index3",
    "right_middle1",
    "right_middle2",
    "right_middle3",
    "right_pinky1",
    "right_pinky2",
    "right_pinky3",
    "right_ring1",
    "right_ring2",
    "right_ring3",
    "right_thumb1",
    "right_thumb2",
    "right_thumb3",
];

/// Parent of each joint (-1 for the pelvis), SMPL-X's kinematic tree.
pub const PARENTS: [i32; JOINT_COUNT] = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15, 20, 25, 26, 20, 28, 29, 20,
    31, 32, 20, 34, 35, 20, 37, 38, 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
];

/// Index of a joint by its SMPL-X name.
pub fn joint_index(name: &str) -> Option<usize> {
    JOINT_NAMES.iter().position(|n| *n == name)
}

/// The 22 SMPL body joints whose rotations are in the 205-number body features.
pub const BODY_JOINT_COUNT: usize = 22;
/// The 24 SMPL joints whose positions are in the body features: the 22 body joints plus
/// the left and right "hand" joints, for which SMPL-X has the middle-finger bases.
pub const SMPL24_JOINTS: [usize; 24] = [
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 28, 43,
];
/// The 30 finger joints of the details (left hand then right hand).
pub const FINGER_JOINTS: std::ops::Range<usize> = 25..55;
/// The jaw joint.
pub const JAW: usize = 22;

/// Names for the SMPL-X joint indices the code refers to.
pub mod joint {
    pub const PELVIS: usize = 0;
    pub const LEFT_HIP: usize = 1;
    pub const RIGHT_HIP: usize = 2;
    pub const SPINE1: usize = 3;
    pub const LEFT_KNEE: usize = 4;
    pub const RIGHT_KNEE: usize = 5;
    pub const SPINE2: usize = 6;
    pub const LEFT_ANKLE: usize = 7;
    pub const RIGHT_ANKLE: usize = 8;
    pub const SPINE3: usize = 9;
    pub const LEFT_FOOT: usize = 10;
    pub const RIGHT_FOOT: usize = 11;
    pub const NECK: usize = 12;
    pub const LEFT_COLLAR: usize = 13;
    pub const RIGHT_COLLAR: usize = 14;
    pub const HEAD: usize = 15;
    pub const LEFT_SHOULDER: usize = 16;
    pub const RIGHT_SHOULDER: usize = 17;
    pub const LEFT_ELBOW: usize = 18;
    pub const RIGHT_ELBOW: usize = 19;
    pub const LEFT_WRIST: usize = 20;
    pub const RIGHT_WRIST: usize = 21;
    pub const JAW: usize = super::JAW;
    pub const LEFT_EYE: usize = 23;
    pub const RIGHT_EYE: usize = 24;
    /// Each hand's finger bases; a finger's three joints follow one another.
    pub const LEFT_INDEX1: usize = 25;
    pub const LEFT_MIDDLE1: usize = 28;
    pub const LEFT_PINKY1: usize = 31;
    pub const LEFT_RING1: usize = 34;
    pub const LEFT_THUMB1: usize = 37;
    pub const RIGHT_INDEX1: usize = 40;
    pub const RIGHT_MIDDLE1: usize = 43;
    pub const RIGHT_PINKY1: usize = 46;
    pub const RIGHT_RING1: usize = 49;
    pub const RIGHT_THUMB1: usize = 52;
}

/// Body parts a condition can drive (paper, appendix B; STMC's `bptools`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BodyPart {
    Legs,
    Spine,
    Head,
    LeftArm,
    RightArm,
    Hands,
    Face,
}

impl BodyPart {
    /// All parts, in display order.
    pub const ALL: [BodyPart; 7] = [
        BodyPart::Legs,
        BodyPart::Spine,
        BodyPart::Head,
        BodyPart::LeftArm,
        BodyPart::RightArm,
        BodyPart::Hands,
        BodyPart::Face,
    ];

    /// The snake_case name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            BodyPart::Legs => "legs",
            BodyPart::Spine => "spine",
            BodyPart::Head => "head",
            BodyPart::LeftArm => "left_arm",
            BodyPart::RightArm => "right_arm",
            BodyPart::Hands => "hands",
            BodyPart::Face => "face",
        }
    }

    /// Parses a snake_case part name.
    pub fn from_name(name: &str) -> Option<BodyPart> {
        BodyPart::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The SMPL-X joints of this part.
    pub fn joints(self) -> &'static [usize] {
        use joint::*;
        match self {
            BodyPart::Legs => &[
                PELVIS,
                LEFT_HIP,
                RIGHT_HIP,
                LEFT_KNEE,
                RIGHT_KNEE,
                LEFT_ANKLE,
                RIGHT_ANKLE,
                LEFT_FOOT,
                RIGHT_FOOT,
            ],
            BodyPart::Spine => &[SPINE1, SPINE2, SPINE3],
            BodyPart::Head => &[NECK, HEAD],
            // The middle-finger base stands for the hand (SMPL's "hand" joint).
            BodyPart::LeftArm => &[LEFT_COLLAR, LEFT_SHOULDER, LEFT_ELBOW, LEFT_WRIST, LEFT_MIDDLE1],
            BodyPart::RightArm => &[RIGHT_COLLAR, RIGHT_SHOULDER, RIGHT_ELBOW, RIGHT_WRIST, RIGHT_MIDDLE1],
            BodyPart::Hands => &[
                25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49, 50,
                51, 52, 53, 54,
            ],
            BodyPart::Face => &[JAW, LEFT_EYE, RIGHT_EYE],
        }
    }

    /// The part that owns a body-feature joint (one of the 22 body joints or the two
    /// SMPL hand joints), for the body-feature masks.
    pub fn of_body_joint(joint: usize) -> Option<BodyPart> {
        [
            BodyPart::Legs,
            BodyPart::Spine,
            BodyPart::Head,
            BodyPart::LeftArm,
            BodyPart::RightArm,
        ]
        .into_iter()
        .find(|p| p.joints().contains(&joint))
    }
}

/// For each joint, its mirror image (left ↔ right).
pub fn mirror_joint(joint: usize) -> usize {
    let name = JOINT_NAMES[joint];
    let other = if let Some(rest) = name.strip_prefix("left_") {
        format!("right_{rest}")
    } else if let Some(rest) = name.strip_prefix("right_") {
        format!("left_{rest}")
    } else {
        return joint;
    };
    joint_index(&other).unwrap_or(joint)
}

/// A skeleton on the SMPL-X tree: per-joint offsets from the parent in the rest pose.
///
/// Rest pose convention (SMPL-X's, in a Z-up world): a T-pose, facing -Y, the
/// character's left along +X, every joint frame aligned with the world at rest, so a
/// local rotation of identity everywhere is the T-pose.
#[derive(Clone, Debug, PartialEq)]
pub struct Skeleton {
    /// Offset of each joint from its parent, in metres (the pelvis's is zero).
    pub offsets: [Vec3; JOINT_COUNT],
}

impl Skeleton {
    /// MOCO Studio's rest skeleton, from the CC0 MakeHuman/MPFB2 game-engine rig.
    pub fn rest() -> Skeleton {
        let mut offsets = [Vec3::ZERO; JOINT_COUNT];
        for (j, offset) in offsets.iter_mut().enumerate() {
            let p = Vec3::from(REST_JOINT_POSITIONS[j]);
            *offset = match PARENTS[j] {
                -1 => Vec3::ZERO,
                parent => p - Vec3::from(REST_JOINT_POSITIONS[parent as usize]),
            };
        }
        Skeleton { offsets }
    }

    /// Rest positions of all joints with the pelvis at the origin.
    pub fn rest_positions(&self) -> [Vec3; JOINT_COUNT] {
        let mut p = [Vec3::ZERO; JOINT_COUNT];
        for j in 1..JOINT_COUNT {
            p[j] = p[PARENTS[j] as usize] + self.offsets[j];
        }
        p
    }

    /// Offset of the head's top above the head joint (for drawing and end sites).
    pub fn head_top_offset(&self) -> Vec3 {
        Vec3::from(REST_HEAD_TOP) - Vec3::from(REST_JOINT_POSITIONS[15])
    }

    /// Height of the foot joints above the floor when standing (joints sit inside the
    /// foot, not on its sole); retargeting places the lowest foot joint this high.
    pub const FOOT_JOINT_HEIGHT: f32 = 0.01;

    /// Leg length: hip → knee → ankle, averaged over both legs.
    pub fn leg_length(&self) -> f32 {
        let l = self.offsets[4].length() + self.offsets[7].length();
        let r = self.offsets[5].length() + self.offsets[8].length();
        0.5 * (l + r)
    }

    /// Height of the pelvis above the floor at rest.
    pub fn rest_pelvis_height(&self) -> f32 {
        let p = self.rest_positions();
        -p[10].z.min(p[11].z) + Self::FOOT_JOINT_HEIGHT
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_names_match_their_indices() {
        use joint::*;
        for (j, name) in [
            (PELVIS, "pelvis"),
            (LEFT_HIP, "left_hip"),
            (RIGHT_HIP, "right_hip"),
            (SPINE1, "spine1"),
            (LEFT_KNEE, "left_knee"),
            (RIGHT_KNEE, "right_knee"),
            (SPINE2, "spine2"),
            (LEFT_ANKLE, "left_ankle"),
            (RIGHT_ANKLE, "right_ankle"),
            (SPINE3, "spine3"),
            (LEFT_FOOT, "left_foot"),
            (RIGHT_FOOT, "right_foot"),
            (NECK, "neck"),
            (LEFT_COLLAR, "left_collar"),
            (RIGHT_COLLAR, "right_collar"),
            (HEAD, "head"),
            (LEFT_SHOULDER, "left_shoulder"),
            (RIGHT_SHOULDER, "right_shoulder"),
            (LEFT_ELBOW, "left_elbow"),
            (RIGHT_ELBOW, "right_elbow"),
            (LEFT_WRIST, "left_wrist"),
            (RIGHT_WRIST, "right_wrist"),
            (JAW, "jaw"),
            (LEFT_EYE, "left_eye"),
            (RIGHT_EYE, "right_eye"),
            (LEFT_INDEX1, "left_index1"),
            (LEFT_MIDDLE1, "left_middle1"),
            (LEFT_PINKY1, "left_pinky1"),
            (LEFT_RING1, "left_ring1"),
            (LEFT_THUMB1, "left_thumb1"),
            (RIGHT_INDEX1, "right_index1"),
            (RIGHT_MIDDLE1, "right_middle1"),
            (RIGHT_PINKY1, "right_pinky1"),
            (RIGHT_RING1, "right_ring1"),
            (RIGHT_THUMB1, "right_thumb1"),
        ] {
            assert_eq!(JOINT_NAMES[j], name);
        }
        assert_eq!(SMPL24_JOINTS[22..], [LEFT_MIDDLE1, RIGHT_MIDDLE1]);
    }

    #[test]
    fn tree_is_topologically_ordered_and_named() {
        for j in 1..JOINT_COUNT {
            assert!((PARENTS[j] as usize) < j, "parent of {} after it", JOINT_NAMES[j]);
        }
        assert_eq!(JOINT_NAMES[22], "jaw");
        assert_eq!(JOINT_NAMES[40], "right_index1");
        assert_eq!(JOINT_NAMES[PARENTS[40] as usize], "right_wrist");
    }

    #[test]
    fn rest_skeleton_is_mirror_symmetric_and_human_sized() {
        let s = Skeleton::rest();
        let p = s.rest_positions();
        for j in 0..JOINT_COUNT {
            let m = mirror_joint(j);
            assert!(
                (p[j] - Vec3::new(-p[m].x, p[m].y, p[m].z)).length() < 1e-6,
                "{}",
                JOINT_NAMES[j]
            );
        }
        let height = (p[15] + s.head_top_offset()).z - p[10].z;
        assert!((1.55..1.9).contains(&height), "height {height}");
        assert!(p[16].x > 0.1, "left shoulder on +X");
        assert!(p[10].y < p[7].y, "toes in front (-Y) of the ankle");
        // T-pose: the arm is horizontal.
        assert!((p[20].z - p[16].z).abs() < 1e-5);
    }

    #[test]
    fn parts_partition_the_body_feature_joints() {
        let mut seen = vec![0; JOINT_COUNT];
        for part in [
            BodyPart::Legs,
            BodyPart::Spine,
            BodyPart::Head,
            BodyPart::LeftArm,
            BodyPart::RightArm,
        ] {
            for &j in part.joints() {
                seen[j] += 1;
            }
        }
        for &j in &SMPL24_JOINTS {
            assert_eq!(seen[j], 1, "{}", JOINT_NAMES[j]);
        }
    }
}
