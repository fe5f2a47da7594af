//! SMPL-X-style `.npz` of a take (the BEAT2/BEATX layout: `poses` frames × 165
//! axis-angle, `trans`, `expressions` frames × 100, `mocap_frame_rate`), Y up like
//! SMPL-X, so SMPL-X tools and our own importer read it.

use std::io::Write;
use std::path::Path;

use super::ExportError;
use crate::body::rotation::axis_angle_from_quat;
use crate::body::JOINT_COUNT;
use crate::motion::npz::{write_npy as npy, z_up_from_y_up};
use crate::motion::{Motion, EXPRESSION_COUNT};

/// Writes `motion` as an SMPL-X npz.
pub fn write_npz(motion: &Motion, path: &Path) -> Result<(), ExportError> {
    let n = motion.frame_count();
    let c = z_up_from_y_up().conjugate();
    let mut poses = Vec::with_capacity(n * JOINT_COUNT * 3 * 4);
    for q in &motion.local_rotations {
        let aa = axis_angle_from_quat(c * *q * c.conjugate());
        for v in aa.to_array() {
            poses.extend(v.to_le_bytes());
        }
    }
    let trans: Vec<u8> = motion
        .root_translation
        .iter()
        .flat_map(|t| (c * *t).to_array())
        .flat_map(|v| (v as f64).to_le_bytes())
        .collect();
    let expr: Vec<u8> = motion
        .expressions
        .iter()
        .flat_map(|v| (*v as f64).to_le_bytes())
        .collect();
    let fps = (motion.fps.round() as i32).to_le_bytes();
    // Built in memory, then written by the one atomic writer.
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let entries: [(&str, Vec<u8>); 4] = [
        ("poses.npy", npy("<f4", &[n, JOINT_COUNT * 3], &poses)),
        ("trans.npy", npy("<f8", &[n, 3], &trans)),
        ("expressions.npy", npy("<f8", &[n, EXPRESSION_COUNT], &expr)),
        ("mocap_frame_rate.npy", npy("<i4", &[], &fps)),
    ];
    for (name, bytes) in entries {
        zip.start_file(name, opts).map_err(|e| ExportError::write(path, e))?;
        zip.write_all(&bytes).map_err(|e| ExportError::write(path, e))?;
    }
    let bytes = zip.finish().map_err(|e| ExportError::write(path, e))?.into_inner();
    super::gltf::write_file(path, &bytes)
}
