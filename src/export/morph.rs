//! The default human's ARKit face shapes in glTF: one morph target per shape (named in
//! the mesh's `extras.targetNames`, which Blender, three.js and Babylon read) and their
//! weights per key frame.

use glam::{Quat, Vec3};
use gltf_json as json;
use json::Index;

use super::gltf::GltfOptions;
use crate::body::face::FaceShapes;
use crate::encode::face::{face_curves, FACE_CURVE_COUNT};
use crate::motion::Motion;

/// Morph targets of `face`, offsets turned into glTF axes by `c`; `floats` stores a
/// VEC3 accessor with bounds.
pub(crate) fn face_targets(
    face: &FaceShapes,
    c: Quat,
    floats: &mut dyn FnMut(&[f32]) -> Index<json::Accessor>,
) -> Vec<json::mesh::MorphTarget> {
    (0..face.shapes.len())
        .map(|k| {
            let d: Vec<f32> = face.dense(k).iter().flat_map(|d: &Vec3| (c * *d).to_array()).collect();
            json::mesh::MorphTarget {
                positions: Some(floats(&d)),
                normals: None,
                tangents: None,
            }
        })
        .collect()
}

/// `{"targetNames": [...]}` for the mesh.
pub(crate) fn target_names_extras() -> json::extras::Extras {
    let names = serde_json::json!({ "targetNames": crate::body::face::FACE_SHAPE_NAMES });
    serde_json::value::to_raw_value(&names).ok()
}

/// Weights of `count` face targets for each frame of `take` (already at
/// `options.fps`): the options' curves, or the take's own (jaw joint and blinks).
pub(crate) fn face_weights(take: &Motion, options: &GltfOptions, count: usize) -> Vec<f32> {
    let own;
    let curves = match &options.face_curves {
        Some(c) => c,
        None => {
            own = face_curves(take, None, 0, options.fps);
            &own
        }
    };
    let mut w = Vec::with_capacity(take.frame_count() * count);
    for f in 0..take.frame_count() {
        let row = curves.frame(f);
        w.extend((0..count).map(|k| {
            if k < FACE_CURVE_COUNT {
                row.get(k).copied().unwrap_or(0.0)
            } else {
                0.0
            }
        }));
    }
    w
}
