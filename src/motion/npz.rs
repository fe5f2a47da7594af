//! BEAT2 / BEATX `.npz` import (SMPL-X: `poses` frames×165 axis-angle, `trans`,
//! `expressions` frames×100, `mocap_frame_rate`), read with [`crate::body::npy`].

use std::path::Path;

use glam::Vec3;

use super::{Motion, MotionError, EXPRESSION_COUNT};
pub use crate::body::npy::{npy_header, parse_npy, write_npy, z_up_from_y_up, NpyArray, NpyError};
use crate::body::rotation::quat_from_axis_angle;
use crate::body::{Skeleton, JOINT_COUNT};

impl From<NpyError> for MotionError {
    fn from(e: NpyError) -> MotionError {
        match e {
            NpyError::Invalid { file, message } => MotionError::Invalid { file, message },
            NpyError::Io { file, source } => MotionError::Io { file, source },
        }
    }
}

/// [`crate::body::npy::read_npz`] with motion errors.
pub fn read_npz(path: &Path, names: &[&str]) -> Result<Vec<(String, NpyArray)>, MotionError> {
    Ok(crate::body::npy::read_npz(path, names)?)
}

/// Loads a BEAT2 SMPL-X clip as a [`Motion`] on our skeleton. SMPL-X local rotations
/// are relative to its T-pose with world-aligned joint frames, the same convention as
/// ours, so they carry over after the change of up axis (conjugation by the axis
/// change); the motion is then grounded.
pub fn load_beat2(path: &Path, skeleton: &Skeleton) -> Result<Motion, MotionError> {
    Ok(load_take(path)?.grounded(skeleton))
}

/// An SMPL-X npz exactly as written (no floor levelling): a take of ours to edit,
/// whose frames must stay as they are.
pub fn load_take(path: &Path) -> Result<Motion, MotionError> {
    let arrays = read_npz(path, &TAKE_ARRAYS)?;
    take_from_arrays(&arrays, &path.display().to_string())
}

/// The entries of an SMPL-X take.
pub const TAKE_ARRAYS: [&str; 4] = ["poses", "trans", "expressions", "mocap_frame_rate"];

/// A take from its arrays as [`read_npz`] returns them; `file` names it in errors.
pub fn take_from_arrays(arrays: &[(String, NpyArray)], file: &str) -> Result<Motion, MotionError> {
    let file = file.to_string();
    let get = |name: &str| arrays.iter().find(|(n, _)| n == name).map(|(_, a)| a);
    let poses =
        get("poses").ok_or_else(|| MotionError::invalid(&file, "no `poses` array (frames × 165 axis-angle)"))?;
    let trans = get("trans").ok_or_else(|| MotionError::invalid(&file, "no `trans` array (frames × 3)"))?;
    if poses.shape.len() != 2 || poses.shape[1] != JOINT_COUNT * 3 {
        return Err(MotionError::invalid(
            &file,
            format!("`poses` has shape {:?}, expected [frames, 165]", poses.shape),
        ));
    }
    let frames = poses.shape[0];
    if frames == 0 {
        return Err(MotionError::invalid(&file, "`poses` has no frames"));
    }
    if trans.shape != [frames, 3] {
        return Err(MotionError::invalid(
            &file,
            format!("`trans` has shape {:?}, expected [{frames}, 3]", trans.shape),
        ));
    }
    let fps = match get("mocap_frame_rate") {
        Some(a) if a.data.len() == 1 && a.data[0] > 0.0 && a.data[0].is_finite() => a.data[0] as f32,
        Some(a) => {
            return Err(MotionError::invalid(
                &file,
                format!(
                    "`mocap_frame_rate` {:?} is not a positive number; allowed: {} to {} fps",
                    a.data,
                    crate::limits::MIN_FPS,
                    crate::limits::MAX_FPS
                ),
            ))
        }
        None => 30.0,
    };
    use crate::limits::{check_range, MAX_DURATION_SECS, MAX_FPS, MAX_FRAMES, MIN_FPS};
    check_range("`mocap_frame_rate`", fps, MIN_FPS, MAX_FPS, "fps").map_err(|e| MotionError::invalid(&file, e))?;
    if frames > MAX_FRAMES {
        return Err(MotionError::invalid(
            &file,
            format!("`poses` has {frames} frames; allowed: at most {MAX_FRAMES}"),
        ));
    }
    let secs = frames as f32 / fps;
    if secs > MAX_DURATION_SECS {
        return Err(MotionError::invalid(
            &file,
            format!("{frames} frames at {fps} fps make {secs:.0} s; allowed: at most {MAX_DURATION_SECS} s"),
        ));
    }
    let mut expressions = vec![0.0f32; frames * EXPRESSION_COUNT];
    let mut has_details = true;
    match get("expressions") {
        Some(e) if e.shape.len() == 2 && e.shape[0] == frames => {
            let k = e.shape[1].min(EXPRESSION_COUNT);
            for t in 0..frames {
                for c in 0..k {
                    expressions[t * EXPRESSION_COUNT + c] = e.data[t * e.shape[1] + c] as f32;
                }
            }
        }
        Some(e) => {
            return Err(MotionError::invalid(
                &file,
                format!("`expressions` has shape {:?}, expected [{frames}, 100]", e.shape),
            ));
        }
        None => has_details = false,
    }
    let c = z_up_from_y_up();
    let mut local_rotations = Vec::with_capacity(frames * JOINT_COUNT);
    let mut root_translation = Vec::with_capacity(frames);
    for t in 0..frames {
        for j in 0..JOINT_COUNT {
            let o = t * JOINT_COUNT * 3 + j * 3;
            let aa = Vec3::new(poses.data[o] as f32, poses.data[o + 1] as f32, poses.data[o + 2] as f32);
            if !aa.is_finite() {
                return Err(MotionError::invalid(
                    &file,
                    format!("`poses` frame {t}, joint {j} is not finite"),
                ));
            }
            local_rotations.push((c * quat_from_axis_angle(aa) * c.conjugate()).normalize());
        }
        let tr = Vec3::new(
            trans.data[t * 3] as f32,
            trans.data[t * 3 + 1] as f32,
            trans.data[t * 3 + 2] as f32,
        );
        root_translation.push(c * tr);
    }
    let m = Motion {
        fps,
        local_rotations,
        root_translation,
        expressions,
        has_details,
    };
    m.validate(&file)?;
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
        write_npy(descr, shape, data)
    }

    #[test]
    fn reads_npy_and_rejects_bad_ones() {
        let data: Vec<u8> = [1.5f32, -2.0, 3.0, 4.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let a = parse_npy(&npy("<f4", &[2, 2], &data), "x").unwrap();
        assert_eq!(a.shape, vec![2, 2]);
        assert_eq!(a.data, vec![1.5, -2.0, 3.0, 4.0]);
        let scalar = parse_npy(&npy("<i4", &[], &30i32.to_le_bytes()), "x").unwrap();
        assert_eq!(scalar.data, vec![30.0]);
        let e = parse_npy(&npy("<f4", &[3, 2], &data), "clip.npz (poses.npy)")
            .unwrap_err()
            .to_string();
        assert!(e.contains("clip.npz (poses.npy)") && e.contains("truncated"), "{e}");
        let e = parse_npy(&npy("<U7", &[], b"female\0"), "x").unwrap_err().to_string();
        assert!(e.contains("not numeric"), "{e}");
        assert!(parse_npy(b"garbage", "x").is_err());
    }
}
