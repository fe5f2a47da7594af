//! Export of takes: glTF 2.0 (GLB / .gltf) with the skinned character, BVH on the
//! project's skeleton, SMPL-X-style `.npz`, and retargeting onto a user's own rig.
//! `gltf.rs` builds the document; `morph.rs` (the face shapes as morph targets, below
//! it) is handed the options' fields it needs.

pub mod bvh;
pub mod glb_check;
pub mod gltf;
pub mod morph;
pub mod npz;
pub mod rig;
pub mod take;

/// Errors of export; each names the file at fault and what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The output could not be written.
    #[error("{path}: {message}")]
    Write { path: String, message: String },
    /// The take, options or character cannot be exported as they are.
    #[error("{path}: {message}")]
    Invalid { path: String, message: String },
    /// A user's rig could not be read or mapped.
    #[error("{path}: {message}")]
    Rig { path: String, message: String },
}

impl ExportError {
    pub(crate) fn write(path: &std::path::Path, message: impl std::fmt::Display) -> ExportError {
        ExportError::Write {
            path: path.display().to_string(),
            message: message.to_string(),
        }
    }
}
