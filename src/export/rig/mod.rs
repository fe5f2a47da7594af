//! Retargeting a take onto a user's own skinned humanoid (a `.glb`), and exporting that
//! rig animated: its own meshes, skins, materials, textures and extras are kept byte for
//! byte; its animations are replaced by the take.
//!
//! Bones are mapped onto our joints by name patterns ([`BoneMap::auto`]: Hips, Spine,
//! UpperLeg/UpLeg/Thigh, Mixamo's `mixamorig:` names, Unreal's `thigh_l`, Left/Right,
//! L/R, `.L`, `_l` …), into an editable map saved as JSON. The transfer works on world
//! rotations: each mapped rig bone first turns from its own rest pose onto ours (the bone
//! aimed along our bone; pelvis and chest also matched left–right), then takes our joint's
//! world rotation relative to our rest pose (a T-pose with world-aligned frames). Bones
//! left unmapped keep their rest rotation relative to their parent. The pelvis's travel is
//! scaled by the ratio of leg lengths, over the rig's floor (its lowest vertex under the
//! feet at rest, [`RigMeasurements`]), and moves the lowest node above all mapped bones;
//! on planted frames its height puts the planted soles on that floor.

mod bone_map;
mod glb_edit;
mod measure;
mod retarget;
mod soles;
mod validate;

pub use bone_map::BoneMap;
pub use glb_edit::{retargeted_glb_bytes, write_retargeted_glb};
pub use measure::RigMeasurements;
pub use retarget::{retarget, RigAnimation};

use std::collections::BTreeMap;
use std::path::Path;

use glam::{Mat4, Quat, Vec3};
use serde_json::Value;

use super::ExportError;
use validate::rig_err;

/// One node of a rig, at rest.
#[derive(Clone, Debug)]
pub struct RigNode {
    pub name: String,
    pub parent: Option<usize>,
    pub translation: Vec3,
    pub rotation: Quat,
    pub scale: Vec3,
    /// Whether some skin uses it as a joint (only joints can be mapped).
    pub is_joint: bool,
}

/// A user's skinned rig, read from a `.glb`.
#[derive(Clone, Debug)]
pub struct Rig {
    /// Where it came from, for messages.
    pub path: String,
    pub nodes: Vec<RigNode>,
    /// Node indices parents-first.
    order: Vec<usize>,
    /// The glTF JSON as read (kept whole so the export loses nothing).
    json: Value,
    /// The GLB's binary chunk.
    bin: Vec<u8>,
    /// Its vertices at rest and how they are skinned, by the joint that moves them most
    /// (subsampled; for the soles of its feet).
    points: BTreeMap<usize, Vec<soles::SkinPoint>>,
}

impl Rig {
    /// Reads a skinned `.glb`.
    pub fn load(path: &Path) -> Result<Rig, ExportError> {
        let bytes = crate::fsio::read_limited(path, crate::limits::MAX_RIG_BYTES)
            .map_err(|e| rig_err(&path.display().to_string(), e.message))?;
        Rig::from_glb_bytes(&bytes, &path.display().to_string())
    }

    /// Parses GLB bytes; `what` names them in errors.
    pub fn from_glb_bytes(bytes: &[u8], what: &str) -> Result<Rig, ExportError> {
        // gltf 1.4 panics on some malformed files (an accessor index out of range in
        // its validation, found by fuzzing): that is an error about the file, not a crash.
        std::panic::catch_unwind(|| Rig::parse_glb(bytes, what)).unwrap_or_else(|_| {
            Err(rig_err(
                what,
                "the glTF reader failed on malformed data; re-export the rig from your tool as .glb",
            ))
        })
    }

    fn parse_glb(bytes: &[u8], what: &str) -> Result<Rig, ExportError> {
        let glb = gltf::binary::Glb::from_slice(bytes).map_err(|e| {
            rig_err(
                what,
                format!("not a binary glTF (.glb) file ({e}); export the rig from your tool as .glb"),
            )
        })?;
        let doc = gltf::Gltf::from_slice(bytes).map_err(|e| rig_err(what, format!("invalid glTF: {e}")))?;
        let json: Value =
            serde_json::from_slice(&glb.json).map_err(|e| rig_err(what, format!("invalid glTF JSON: {e}")))?;
        let bin = glb.bin.map(|b| b.into_owned()).unwrap_or_default();
        let mut nodes: Vec<RigNode> = doc
            .nodes()
            .map(|n| {
                let (t, r, s) = n.transform().decomposed();
                RigNode {
                    name: n.name().unwrap_or("").to_string(),
                    parent: None,
                    translation: Vec3::from(t),
                    rotation: Quat::from_array(r).normalize(),
                    scale: Vec3::from(s),
                    is_joint: false,
                }
            })
            .collect();
        if doc.skins().len() == 0 {
            return Err(rig_err(
                what,
                "the file has no skin (no bones bound to a mesh); export a skinned humanoid",
            ));
        }
        let (parents, warnings) = validate::check_rig(&doc, &bin, what)?;
        // What the export checks before writing, checked on the way in (accessors inside
        // their views, finite floats, indices in bounds), so an accepted rig exports clean.
        crate::export::glb_check::check_document(&json, &bin).map_err(|e| {
            rig_err(
                what,
                format!("{e}; fix it in your tool or export the rig again as .glb"),
            )
        })?;
        for w in warnings {
            tracing::warn!("{what}: {w}");
        }
        for (n, p) in nodes.iter_mut().zip(&parents) {
            n.parent = *p;
        }
        for s in doc.skins() {
            for j in s.joints() {
                nodes[j.index()].is_joint = true;
            }
        }
        let order = validate::parents_first(&parents)
            .ok_or_else(|| rig_err(what, "the node hierarchy has a cycle (a node is its own ancestor)"))?;
        let joints: Vec<bool> = nodes.iter().map(|n| n.is_joint).collect();
        let mut rig = Rig {
            path: what.to_string(),
            nodes,
            order,
            json,
            bin,
            points: BTreeMap::new(),
        };
        let rest_world = rig.world(&BTreeMap::new(), &BTreeMap::new());
        rig.points = soles::vertex_points(&doc, &rig.bin, &rest_world, &parents, &joints);
        Ok(rig)
    }

    /// Names of the bones (skin joints), in file order, for a bone-map editor.
    pub fn bone_names(&self) -> Vec<&str> {
        self.nodes
            .iter()
            .filter(|n| n.is_joint)
            .map(|n| n.name.as_str())
            .collect()
    }

    /// The joint node named `name`; an error if none or several are.
    fn bone(&self, name: &str, what: &str) -> Result<usize, ExportError> {
        let found: Vec<usize> = (0..self.nodes.len())
            .filter(|&i| self.nodes[i].is_joint && self.nodes[i].name == name)
            .collect();
        match found.as_slice() {
            [one] => Ok(*one),
            [] => Err(rig_err(
                what,
                format!(
                    "no bone of {} is named `{name}` (bones: {})",
                    self.path,
                    self.bone_names().join(", ")
                ),
            )),
            _ => Err(rig_err(
                what,
                format!(
                    "{} bones are named `{name}` in {}; rename them apart",
                    found.len(),
                    self.path
                ),
            )),
        }
    }

    fn depth(&self, mut n: usize) -> usize {
        let mut d = 0;
        while let Some(p) = self.nodes[n].parent {
            d += 1;
            n = p;
        }
        d
    }

    fn is_ancestor(&self, a: usize, mut n: usize) -> bool {
        while let Some(p) = self.nodes[n].parent {
            if p == a {
                return true;
            }
            n = p;
        }
        false
    }

    /// World matrices with some local rotations and translations replaced.
    pub fn world(&self, rotations: &BTreeMap<usize, Quat>, translations: &BTreeMap<usize, Vec3>) -> Vec<Mat4> {
        let mut w = vec![Mat4::IDENTITY; self.nodes.len()];
        for &i in &self.order {
            let n = &self.nodes[i];
            let r = rotations.get(&i).copied().unwrap_or(n.rotation);
            let t = translations.get(&i).copied().unwrap_or(n.translation);
            let local = Mat4::from_scale_rotation_translation(n.scale, r, t);
            w[i] = match n.parent {
                Some(p) => w[p] * local,
                None => local,
            };
        }
        w
    }
}
