//! The default human's ARKit face shapes in glTF: one morph target per shape (named in
//! the mesh's `extras.targetNames`, which Blender, three.js and Babylon read) and their
//! weights per key frame.

use glam::{Quat, Vec3};
use gltf_json as json;
use json::Index;

use crate::body::face::FaceShapes;
use crate::encode::face::{face_curves as face_curves_of, FaceCurves, FACE_CURVE_COUNT};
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

/// Weights of `count` face targets for each frame of `take` (already at `fps`):
/// `face_curves` (the glTF options'), or the take's own (jaw joint and blinks). Takes
/// the options' two fields, not the options, so this file stays below gltf.rs.
pub(crate) fn face_weights(take: &Motion, face_curves: Option<&FaceCurves>, fps: f32, count: usize) -> Vec<f32> {
    let own;
    let curves = match face_curves {
        Some(c) => c,
        None => {
            own = face_curves_of(take, None, 0, fps);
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
