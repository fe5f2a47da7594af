//! SMPL-X-style `.npz` of a take (the BEAT2/BEATX layout: `poses` frames × 165
//! axis-angle, `trans`, `expressions` frames × 100, `mocap_frame_rate`), Y up like
//! SMPL-X, so SMPL-X tools and our own importer read it. A take made with speech also
//! carries its ARKit face curves (`face_curves` frames × 10 at the take's rate, named in
//! `face_curve_names`), so `moco export take.npz` and region regeneration keep the
//! lip-sync: the SMPL-X expression space has no mapping from ARKit shapes, so
//! `expressions` stays the take's own.

use std::io::Write;
use std::path::Path;

use super::ExportError;
use crate::body::face::FACE_SHAPE_NAMES;
use crate::body::rotation::axis_angle_from_quat;
use crate::body::JOINT_COUNT;
use crate::encode::face::{FaceCurves, FACE_CURVE_COUNT};
use crate::motion::npz::{npy_header, z_up_from_y_up};
use crate::motion::{Motion, EXPRESSION_COUNT};

/// Characters of each name in `face_curve_names` (numpy `<U24`).
const NAME_CHARS: usize = 24;

/// Writes `motion` as an SMPL-X npz, with `face` (resampled to the take's frames) when
/// given, and `loop` (an int 1) when the take is a seamless loop.
pub fn write_npz(motion: &Motion, face: Option<&FaceCurves>, looped: bool, path: &Path) -> Result<(), ExportError> {
    let n = motion.frame_count();
    let c = z_up_from_y_up().conjugate();
    // Built in memory, then written by the one atomic writer; each entry's data is made
    // and written into the archive one at a time, so an hour-long take holds one entry
    // beside the archive rather than every entry twice.
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let mut put = |name: &str, descr: &str, shape: &[usize], data: &[u8]| -> Result<(), ExportError> {
        zip.start_file(name, opts).map_err(|e| ExportError::write(path, e))?;
        zip.write_all(&npy_header(descr, shape))
            .map_err(|e| ExportError::write(path, e))?;
        zip.write_all(data).map_err(|e| ExportError::write(path, e))
    };
    let mut poses = Vec::with_capacity(n * JOINT_COUNT * 3 * 4);
    for q in &motion.local_rotations {
        let aa = axis_angle_from_quat(c * *q * c.conjugate());
        for v in aa.to_array() {
            poses.extend(v.to_le_bytes());
        }
    }
    put("poses.npy", "<f4", &[n, JOINT_COUNT * 3], &poses)?;
    drop(poses);
    let trans: Vec<u8> = motion
        .root_translation
        .iter()
        .flat_map(|t| (c * *t).to_array())
        .flat_map(|v| (v as f64).to_le_bytes())
        .collect();
    put("trans.npy", "<f8", &[n, 3], &trans)?;
    let expr: Vec<u8> = motion
        .expressions
        .iter()
        .flat_map(|v| (*v as f64).to_le_bytes())
        .collect();
    put("expressions.npy", "<f8", &[n, EXPRESSION_COUNT], &expr)?;
    drop(expr);
    let fps = (motion.fps.round() as i32).to_le_bytes();
    put("mocap_frame_rate.npy", "<i4", &[], &fps)?;
    if looped {
        put("loop.npy", "<i4", &[], &1i32.to_le_bytes())?;
    }
    if let Some(face) = face {
        let curves = face.resampled(motion.fps, n);
        let w: Vec<u8> = curves.weights.iter().flat_map(|v| v.to_le_bytes()).collect();
        put("face_curves.npy", "<f4", &[n, FACE_CURVE_COUNT], &w)?;
        let names: Vec<u8> = FACE_SHAPE_NAMES
            .iter()
            .flat_map(|name| {
                let mut chars: Vec<u32> = name.chars().map(|c| c as u32).take(NAME_CHARS).collect();
                chars.resize(NAME_CHARS, 0);
                chars.into_iter().flat_map(u32::to_le_bytes)
            })
            .collect();
        put(
            "face_curve_names.npy",
            &format!("<U{NAME_CHARS}"),
            &[FACE_CURVE_COUNT],
            &names,
        )?;
    }
    let bytes = zip.finish().map_err(|e| ExportError::write(path, e))?.into_inner();
    super::gltf::write_file(path, &bytes)
}

/// What a take written by [`write_npz`] carries beside its motion.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TakeExtras {
    /// Its face curves at the take's own rate; `None` when it has none (an older take,
    /// or another tool's npz).
    pub face: Option<FaceCurves>,
    /// Marked as a seamless loop.
    pub looped: bool,
}

/// The face curves and loop flag of a take written by [`write_npz`], in one read.
pub fn read_take_extras(path: &Path) -> Result<TakeExtras, ExportError> {
    let invalid = |message: String| ExportError::Invalid {
        path: path.display().to_string(),
        message,
    };
    let arrays = crate::motion::npz::read_npz(path, &["face_curves", "mocap_frame_rate", "loop"])
        .map_err(|e| invalid(e.to_string()))?;
    let get = |name: &str| arrays.iter().find(|(n, _)| n == name).map(|(_, a)| a);
    let looped = get("loop").is_some_and(|a| a.data.first().is_some_and(|&v| v == 1.0));
    let Some(curves) = get("face_curves") else {
        return Ok(TakeExtras { face: None, looped });
    };
    if curves.shape.len() != 2 || curves.shape[1] != FACE_CURVE_COUNT {
        return Err(invalid(format!(
            "`face_curves` has shape {:?}, expected [frames, {FACE_CURVE_COUNT}] ({})",
            curves.shape,
            FACE_SHAPE_NAMES.join(", ")
        )));
    }
    let fps = get("mocap_frame_rate")
        .and_then(|a| a.data.first().copied())
        .ok_or_else(|| invalid("`face_curves` without `mocap_frame_rate`".into()))?;
    if !(fps.is_finite() && (1.0..=1000.0).contains(&fps)) {
        return Err(invalid(format!("`mocap_frame_rate` {fps} is outside 1–1000")));
    }
    if curves.data.iter().any(|v| !v.is_finite()) {
        return Err(invalid("`face_curves` holds non-finite numbers".into()));
    }
    Ok(TakeExtras {
        face: Some(FaceCurves {
            fps: fps as f32,
            weights: curves.data.iter().map(|&v| (v as f32).clamp(0.0, 1.0)).collect(),
        }),
        looped,
    })
}
