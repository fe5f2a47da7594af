//! A capture file onto our skeleton, by its extension. Apart from mod.rs, which the
//! readers build on (`Motion`, `MotionError`), so that mod.rs does not call back into them.

use super::{npz, retarget, upper_npy, Motion, MotionError};
use crate::body::Skeleton;

/// Loads a capture onto our skeleton by its extension: BVH (any skeleton with
/// recognisable bone names), a BEAT2 / SMPL-X `.npz`, or a 9-joint upper-body `.npy`
/// (ZEGGS's processed layout).
pub fn load_motion_file(path: &std::path::Path, skeleton: &Skeleton) -> Result<Motion, MotionError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "bvh" => retarget::load_bvh_motion(path, skeleton),
        "npz" => npz::load_beat2(path, skeleton),
        "npy" => upper_npy::load_upper_npy(path, skeleton),
        _ => Err(MotionError::invalid(
            &path.display().to_string(),
            "unknown motion file type: expected .bvh, .npz (SMPL-X / BEAT2) or .npy (9-joint upper body)",
        )),
    }
}
