//! Linear-blend skinning on the CPU for software adapters (lavapipe, llvmpipe): their
//! vertex shader runs on the CPU too, through the rasteriser's own vertex pipeline; here
//! it is one loop over the mesh in Rust. The result feeds `mesh.wgsl`'s `vs_preskinned`.

use glam::{Mat4, Vec3};

use crate::body::JOINT_COUNT;

/// A skinned vertex as the pre-skinned pipeline reads it: world position and normal
/// (not renormalised; the fragment shader normalises, as for the GPU-skinned mesh).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SkinnedVertex {
    pub position: [f32; 3],
    pub normal: [f32; 3],
}

/// Skins `rest` positions and `normals` by `skin` (skinning matrices, see
/// `Character::skinning_matrices`) with up to four weighted joints per vertex, as the
/// skinning shader does: the weighted sum of the matrices applied to the point and the
/// normal. `out` is refilled (its allocation kept across frames).
pub fn skin_into(
    rest: &[Vec3],
    normals: &[Vec3],
    joints: &[[u16; 4]],
    weights: &[[f32; 4]],
    skin: &[Mat4; JOINT_COUNT],
    out: &mut Vec<SkinnedVertex>,
) {
    out.clear();
    out.extend(
        rest.iter()
            .zip(normals)
            .zip(joints.iter().zip(weights))
            .map(|((p, n), (js, ws))| {
                let mut m = skin[usize::from(js[0]).min(JOINT_COUNT - 1)] * ws[0];
                for k in 1..4 {
                    // Weights are sorted largest first: the rest are unused slots.
                    if ws[k] == 0.0 {
                        break;
                    }
                    m += skin[usize::from(js[k]).min(JOINT_COUNT - 1)] * ws[k];
                }
                SkinnedVertex {
                    position: m.transform_point3(*p).to_array(),
                    normal: m.transform_vector3(*n).to_array(),
                }
            }),
    );
}
