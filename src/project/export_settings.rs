//! How a take is exported (kept with the project so the next export repeats it) and the
//! one list of formats the CLI, the export window and the exporters share.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// File format of an export.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExportFormat {
    /// Binary glTF: skeleton, skinned character, animation in one file.
    #[default]
    Glb,
    /// glTF JSON with its buffer in a `.bin` beside it (named by its content hash).
    Gltf,
    /// BVH on our skeleton (Y up, centimetres).
    Bvh,
    /// SMPL-X parameters (`poses`, `trans`, `expressions`), Y up.
    Npz,
}

impl ExportFormat {
    /// All formats, in menu order.
    pub const ALL: [ExportFormat; 4] = [
        ExportFormat::Glb,
        ExportFormat::Gltf,
        ExportFormat::Bvh,
        ExportFormat::Npz,
    ];

    /// The file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            ExportFormat::Glb => "glb",
            ExportFormat::Gltf => "gltf",
            ExportFormat::Bvh => "bvh",
            ExportFormat::Npz => "npz",
        }
    }

    /// A short description for file dialogs.
    pub fn description(self) -> &'static str {
        match self {
            ExportFormat::Glb => "glTF binary (character + animation)",
            ExportFormat::Gltf => "glTF with .bin (character + animation)",
            ExportFormat::Bvh => "BVH motion capture",
            ExportFormat::Npz => "SMPL-X parameters (.npz)",
        }
    }

    /// Whether the format carries a mesh (the others are skeleton motion only).
    pub fn has_mesh(self) -> bool {
        matches!(self, ExportFormat::Glb | ExportFormat::Gltf)
    }

    /// The format of an output path, from its extension (any case); None when unknown.
    pub fn of_path(path: &Path) -> Option<ExportFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        ExportFormat::ALL.into_iter().find(|f| f.extension() == ext)
    }
}

/// How the take is exported, kept with the project so the next export repeats it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ExportSettings {
    pub format: ExportFormat,
    pub fps: f32,
    pub skeleton_only: bool,
    pub in_place: bool,
    /// The user's own skinned .glb to animate instead of the default human.
    pub rig: Option<PathBuf>,
    /// Our joint name → the rig's bone name (edited in the export window).
    pub bone_map: std::collections::BTreeMap<String, String>,
}

impl ExportSettings {
    pub fn validate(&self) -> Result<(), String> {
        crate::limits::check_range(
            "export.fps",
            self.fps,
            crate::limits::MIN_FPS,
            crate::limits::MAX_FPS,
            "fps",
        )
    }

    /// The user's rig this export animates: only a .glb carries one; other formats write
    /// our skeleton.
    pub fn rig_for(&self, format: ExportFormat) -> Option<&Path> {
        self.rig.as_deref().filter(|_| format == ExportFormat::Glb)
    }

    /// Whether an export in `format` carries MOCO Studio's default human.
    pub fn uses_default_human(&self, format: ExportFormat) -> bool {
        format.has_mesh() && !self.skeleton_only && self.rig_for(format).is_none()
    }
}

impl Default for ExportSettings {
    fn default() -> Self {
        ExportSettings {
            format: ExportFormat::Glb,
            fps: 30.0,
            skeleton_only: false,
            in_place: false,
            rig: None,
            bone_map: Default::default(),
        }
    }
}
