//! One entry point for exporting a take, [`export_take`]: the CLI's `generate` and
//! `export` and the editor's File → Export all call it, so format choice, rig loading and
//! bone-map checking happen in one place.

use std::path::Path;

use super::gltf::{BufferPlacement, GltfOptions};
use super::rig::{BoneMap, Rig};
use super::ExportError;
use crate::body::character::Character;
use crate::body::Skeleton;
use crate::motion::Motion;
use crate::project::{ExportFormat, ExportSettings};

/// The format of an output path, from its extension.
pub fn format_of(path: &Path) -> Result<ExportFormat, ExportError> {
    ExportFormat::of_path(path).ok_or_else(|| ExportError::Invalid {
        path: path.display().to_string(),
        message: "unknown output type; write .glb, .gltf, .bvh or .npz".into(),
    })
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
) -> Result<ExportFormat, ExportError> {
    let format = format_of(path)?;
    match format {
        ExportFormat::Glb => super::gltf::write_glb(path, motion, character, options)?,
        ExportFormat::Gltf => super::gltf::write_gltf(path, motion, character, options, BufferPlacement::Paired)?,
        ExportFormat::Bvh | ExportFormat::Npz => {
            let take = super::gltf::prepared_for(motion, options, &path.display().to_string())?;
            if format == ExportFormat::Bvh {
                let skeleton = character.map(|c| c.skeleton.clone()).unwrap_or_else(Skeleton::rest);
                super::bvh::write_bvh(&take, &skeleton, options.fps, path)?;
            } else {
                super::npz::write_npz(&take, options.face_curves.as_ref(), options.looped, path)?;
            }
        }
    }
    Ok(format)
}

/// What the caller already holds for an export (the editor keeps both between exports);
/// what is None is loaded by [`export_take`] when the export needs it.
#[derive(Clone, Copy, Default)]
pub struct Loaded<'a> {
    /// The rig read from `settings.rig`.
    pub rig: Option<&'a Rig>,
    /// MOCO Studio's default human.
    pub character: Option<&'a Character>,
    /// Its face curves over the take (None: from the take alone).
    pub face_curves: Option<&'a crate::encode::face::FaceCurves>,
    /// The take is a seamless loop (its scene's `loop`): engines are told to loop it.
    pub looped: bool,
}

/// What [`export_take`] wrote.
#[derive(Clone, Debug)]
pub struct Exported {
    pub format: ExportFormat,
    /// The bone map that drove the user's rig (None when no rig was animated).
    pub bone_map: Option<BoneMap>,
}

/// The bone map of `settings` for `rig`, checked against it; bones matched by name when
/// the settings name none.
pub fn bone_map_for(settings: &ExportSettings, rig: &Rig) -> Result<BoneMap, ExportError> {
    if settings.bone_map.is_empty() {
        return BoneMap::auto(rig);
    }
    let map = BoneMap {
        version: 1,
        bones: settings.bone_map.clone(),
    };
    map.check(rig, &format!("the bone map for {}", rig.path))?;
    Ok(map)
}

/// Writes `motion` to `path` as `settings` say, in the format of the path's extension,
/// resampled to `settings.fps`, the clip named `animation_name`:
/// - a `.glb` with `settings.rig` is that rig animated through [`bone_map_for`];
/// - other glTF carries the default human (from the data root's assets) unless
///   `settings.skeleton_only`;
/// - BVH and npz are our skeleton's motion.
pub fn export_take(
    path: &Path,
    motion: &Motion,
    settings: &ExportSettings,
    loaded: Loaded<'_>,
    animation_name: &str,
) -> Result<Exported, ExportError> {
    let invalid = |message: String| ExportError::Invalid {
        path: path.display().to_string(),
        message,
    };
    settings.validate().map_err(invalid)?;
    let format = format_of(path)?;
    let options = GltfOptions {
        fps: settings.fps,
        skeleton_only: settings.skeleton_only,
        in_place: settings.in_place,
        animation_name: animation_name.to_string(),
        face_curves: loaded.face_curves.cloned(),
        looped: loaded.looped,
    };
    if let Some(rig_path) = settings.rig_for(format) {
        let read;
        let rig = match loaded.rig {
            Some(r) => r,
            None => {
                read = Rig::load(rig_path)?;
                &read
            }
        };
        let map = bone_map_for(settings, rig)?;
        super::rig::write_retargeted_glb(path, rig, &map, motion, &options)?;
        return Ok(Exported {
            format,
            bone_map: Some(map),
        });
    }
    let read;
    let character = match loaded.character {
        _ if !settings.uses_default_human(format) => None,
        Some(c) => Some(c),
        None => {
            read = Character::default_human(&crate::resources::assets_dir())
                .map_err(|e| invalid(format!("cannot load the default character: {e}")))?;
            Some(&read)
        }
    };
    write_take(path, motion, character, &options)?;
    Ok(Exported { format, bone_map: None })
}
