//! BEAT2 / BEATX `.npz` import (SMPL-X: `poses` frames×165 axis-angle, `trans`,
//! `expressions` frames×100, `mocap_frame_rate`), and a small `.npy` reader for it.
//!
//! The `.npy` format is a short header plus raw little-endian data; reading it by hand
//! keeps errors precise (file, entry, field) for the few dtypes BEAT2 uses.

use std::io::Read;
use std::path::Path;

use glam::{Quat, Vec3};

use super::{Motion, MotionError, EXPRESSION_COUNT};
use crate::body::rotation::quat_from_axis_angle;
use crate::body::{Skeleton, JOINT_COUNT};

/// A numeric array read from an `.npy` entry, converted to f64.
#[derive(Clone, Debug)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

/// Largest entry we agree to read (BEAT2 clips are a few MB; this bounds memory).
const MAX_ENTRY_BYTES: u64 = 1 << 30;

/// Parses one `.npy` blob; `what` names it in errors.
pub fn parse_npy(bytes: &[u8], what: &str) -> Result<NpyArray, MotionError> {
    let bad = |m: &str| MotionError::invalid(what, m.to_string());
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("not an .npy array (bad magic)"));
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(&format!("unsupported .npy version {v}"))),
    };
    let header = bytes
        .get(start..start + header_len)
        .ok_or_else(|| bad("header is truncated"))?;
    let header = String::from_utf8_lossy(header);
    let field = |key: &str| -> Option<String> {
        let i = header.find(&format!("'{key}'"))?;
        let rest = header[i + key.len() + 2..].trim_start().strip_prefix(':')?.trim_start();
        if let Some(r) = rest.strip_prefix('(') {
            return Some(r[..r.find(')')?].to_string());
        }
        let end = rest.find([',', '}']).unwrap_or(rest.len());
        Some(rest[..end].trim().trim_matches('\'').to_string())
    };
    let descr = field("descr").ok_or_else(|| bad("header has no 'descr'"))?;
    if field("fortran_order").as_deref() == Some("True") {
        return Err(bad("Fortran-ordered arrays are not supported"));
    }
    let shape_text = field("shape").ok_or_else(|| bad("header has no 'shape'"))?;
    let mut shape = Vec::new();
    for s in shape_text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        shape.push(
            s.parse::<usize>()
                .map_err(|_| bad(&format!("bad shape `{shape_text}`")))?,
        );
    }
    let count: usize = shape.iter().product();
    let body = &bytes[start + header_len..];
    let (size, conv): (usize, fn(&[u8]) -> f64) = match descr.as_str() {
        "<f4" => (4, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64),
        "<f8" => (8, |b| {
            f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
        }),
        "<i4" => (4, |b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64),
        "<i8" => (8, |b| {
            i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f64
        }),
        // SMPL-X model files store faces and the kinematic tree unsigned.
        "<u4" => (4, |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64),
        "<u8" => (8, |b| {
            u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f64
        }),
        other => {
            return Err(bad(&format!(
                "dtype `{other}` is not numeric (expected <f4, <f8, <i4, <i8, <u4 or <u8)"
            )))
        }
    };
    let need = count.checked_mul(size).ok_or_else(|| bad("shape is too large"))?;
    if body.len() < need {
        return Err(bad(&format!("data is truncated: {} of {need} bytes", body.len())));
    }
    let data = body[..need].chunks_exact(size).map(conv).collect();
    Ok(NpyArray { shape, data })
}

/// Reads the named numeric entries of an `.npz` archive (missing names are skipped).
pub fn read_npz(path: &Path, names: &[&str]) -> Result<Vec<(String, NpyArray)>, MotionError> {
    let file = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|e| MotionError::io(path, e))?;
    let mut zip =
        zip::ZipArchive::new(f).map_err(|e| MotionError::invalid(&file, format!("not an .npz (zip) archive: {e}")))?;
    let mut out = Vec::new();
    for name in names {
        let entry_name = format!("{name}.npy");
        let mut entry = match zip.by_name(&entry_name) {
            Ok(e) => e,
            Err(zip::result::ZipError::FileNotFound) => continue,
            Err(e) => return Err(MotionError::invalid(&file, format!("entry `{entry_name}`: {e}"))),
        };
        if entry.size() > MAX_ENTRY_BYTES {
            return Err(MotionError::invalid(
                &file,
                format!("entry `{entry_name}` is {} bytes, over the 1 GiB limit", entry.size()),
            ));
        }
        let mut bytes = Vec::with_capacity(entry.size() as usize);
        entry
            .read_to_end(&mut bytes)
            .map_err(|e| MotionError::invalid(&file, format!("entry `{entry_name}` cannot be read: {e}")))?;
        out.push((name.to_string(), parse_npy(&bytes, &format!("{file} ({entry_name})"))?));
    }
    Ok(out)
}

/// An `.npy` blob (format 1.0) of raw little-endian `data` with dtype `descr`.
pub fn write_npy(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let shape_text = match shape.len() {
        0 => "()".to_string(),
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")
        ),
    };
    let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}");
    // The header is padded so the data starts on a 64-byte boundary.
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut v = b"\x93NUMPY\x01\x00".to_vec();
    v.extend((h.len() as u16).to_le_bytes());
    v.extend(h.as_bytes());
    v.extend(data);
    v
}

/// SMPL-X's Y-up world to ours (Z up): +90° about X, (x, y, z) → (x, −z, y).
pub fn z_up_from_y_up() -> Quat {
    Quat::from_rotation_x(std::f32::consts::FRAC_PI_2)
}

/// Loads a BEAT2 SMPL-X clip as a [`Motion`] on our skeleton. SMPL-X local rotations
/// are relative to its T-pose with world-aligned joint frames, the same convention as
/// ours, so they carry over after the change of up axis (conjugation by the axis
/// change); the motion is then grounded.
pub fn load_beat2(path: &Path, skeleton: &Skeleton) -> Result<Motion, MotionError> {
    let file = path.display().to_string();
    let arrays = read_npz(path, &["poses", "trans", "expressions", "mocap_frame_rate"])?;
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
                format!("`mocap_frame_rate` {:?} is not a positive number", a.data),
            ))
        }
        None => 30.0,
    };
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
    Ok(m.grounded(skeleton))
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
