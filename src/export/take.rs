//! One entry point for writing a take in any of the formats we export, picked by the
//! file extension (the CLI's `--out` and the editor's File → Export use it).

use std::path::Path;

use super::gltf::{BufferPlacement, GltfOptions};
use super::ExportError;
use crate::body::character::Character;
use crate::body::Skeleton;
use crate::motion::Motion;

/// The formats a take can be written in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TakeFormat {
    /// Binary glTF: skeleton, skinned character, animation in one file.
    Glb,
    /// glTF JSON with its buffer in a `.bin` beside it (named by its content hash).
    Gltf,
    /// BVH on our skeleton (Y up, centimetres).
    Bvh,
    /// SMPL-X parameters (`poses`, `trans`, `expressions`), Y up.
    Npz,
}

impl TakeFormat {
    /// All formats, in menu order.
    pub const ALL: [TakeFormat; 4] = [TakeFormat::Glb, TakeFormat::Gltf, TakeFormat::Bvh, TakeFormat::Npz];

    /// The file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            TakeFormat::Glb => "glb",
            TakeFormat::Gltf => "gltf",
            TakeFormat::Bvh => "bvh",
            TakeFormat::Npz => "npz",
        }
    }

    /// A short description for file dialogs.
    pub fn description(self) -> &'static str {
        match self {
            TakeFormat::Glb => "glTF binary (character + animation)",
            TakeFormat::Gltf => "glTF with .bin (character + animation)",
            TakeFormat::Bvh => "BVH motion capture",
            TakeFormat::Npz => "SMPL-X parameters (.npz)",
        }
    }

    /// Whether the format carries a mesh (the others are skeleton motion only).
    pub fn has_mesh(self) -> bool {
        matches!(self, TakeFormat::Glb | TakeFormat::Gltf)
    }

    /// The format of an output path, from its extension.
    pub fn from_path(path: &Path) -> Result<TakeFormat, ExportError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        TakeFormat::ALL
            .into_iter()
            .find(|f| f.extension() == ext)
            .ok_or_else(|| ExportError::Invalid {
                path: path.display().to_string(),
                message: "unknown output type; write .glb, .gltf, .bvh or .npz".into(),
            })
    }
}

/// Writes `motion` to `path` in the format its extension names, at `options.fps`
/// (resampled), in place if asked. glTF files carry `character` unless
/// `options.skeleton_only` or it is None; BVH uses the character's skeleton (ours when
/// None). Returns the format written.
pub fn write_take(
    path: &Path,
    motion: &Motion,
    character: Option<&Character>,
    options: &GltfOptions,
) -> Result<TakeFormat, ExportError> {
    let format = TakeFormat::from_path(path)?;
    match format {
        TakeFormat::Glb => super::gltf::write_glb(path, motion, character, options)?,
        TakeFormat::Gltf => super::gltf::write_gltf(path, motion, character, options, BufferPlacement::Paired)?,
        TakeFormat::Bvh | TakeFormat::Npz => {
            let take = super::gltf::prepared_take(motion, options.fps, options.in_place, &path.display().to_string())?;
            if format == TakeFormat::Bvh {
                let skeleton = character.map(|c| c.skeleton.clone()).unwrap_or_else(Skeleton::rest);
                super::bvh::write_bvh(&take, &skeleton, options.fps, path)?;
            } else {
                super::npz::write_npz(&take, path)?;
            }
        }
    }
    Ok(format)
}

/// [`write_take`] with MOCO Studio's default human (the CC0 MakeHuman mesh under
/// `assets_dir`, installed by scripts/setup) in glTF files; BVH, NPZ and skeleton-only
/// glTF do not need it and do not load it.
pub fn write_take_default_character(
    path: &Path,
    motion: &Motion,
    options: &GltfOptions,
    assets_dir: &Path,
) -> Result<TakeFormat, ExportError> {
    let format = TakeFormat::from_path(path)?;
    let character = if format.has_mesh() && !options.skeleton_only {
        Some(Character::default_human(assets_dir).map_err(|e| ExportError::Invalid {
            path: path.display().to_string(),
            message: format!("cannot load the default character: {e}"),
        })?)
    } else {
        None
    };
    write_take(path, motion, character.as_ref(), options)
}
