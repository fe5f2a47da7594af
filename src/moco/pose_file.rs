//! A pose read from a capture: one frame of a BVH or BEAT2/SMPL-X `.npz` file, or of a
//! motion, as a pose key's rotations, pelvis and joint positions on our skeleton. Below
//! the scene, which reads its keys' files when it loads.

use std::path::Path;

use crate::body::{Skeleton, BODY_JOINT_COUNT};
use crate::motion::ik::frame_pose;
use crate::motion::Motion;

/// A pose read from a file: the 22 body-joint rotations, the pelvis position and the
/// 22 joints' world positions.
pub type FilePose = (Vec<[f32; 4]>, [f32; 3], Vec<[f32; 3]>);

/// The 22 body-joint rotations (joint 0: the pelvis's world rotation), the pelvis
/// position and the joints' world positions of frame `frame_idx` of a BVH or
/// BEAT2/SMPL-X npz file, on our skeleton.
pub fn pose_from_file(path: &Path, frame_idx: usize) -> Result<FilePose, String> {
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
    let (r, t) = pose_of_frame(&motion, frame_idx);
    Ok((r, t, positions_of_frame(&motion, &sk, frame_idx)))
}

/// The world positions of the 22 body joints at frame `frame_idx`.
pub fn positions_of_frame(motion: &Motion, skeleton: &Skeleton, frame_idx: usize) -> Vec<[f32; 3]> {
    let pose = frame_pose(motion, skeleton, frame_idx);
    pose.positions[..BODY_JOINT_COUNT]
        .iter()
        .map(|p| p.to_array())
        .collect()
}

/// A pose key captured from frame `frame_idx` of a motion.
pub fn pose_of_frame(motion: &Motion, frame_idx: usize) -> (Vec<[f32; 4]>, [f32; 3]) {
    let r = motion.frame_rotations(frame_idx);
    let rotations = r[..BODY_JOINT_COUNT].iter().map(|q| q.to_array()).collect();
    (rotations, motion.root_translation[frame_idx].to_array())
}
