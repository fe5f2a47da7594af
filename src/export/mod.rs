//! Export of takes: BVH on the project's skeleton and SMPL-X-style `.npz`.

pub mod bvh;
pub mod npz;

/// Errors of export; they name the output file.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("{path}: {message}")]
    Write { path: String, message: String },
}

impl ExportError {
    pub(crate) fn write(path: &std::path::Path, message: impl std::fmt::Display) -> ExportError {
        ExportError::Write {
            path: path.display().to_string(),
            message: message.to_string(),
        }
    }
}
