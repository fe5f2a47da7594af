//! The character on the GPU: positions (re-uploaded when the face's expression changes),
//! skinning attributes with per-surface colours, and a coarser index list for ghosts.

use eframe::wgpu;
use eframe::wgpu::util::DeviceExt;
use glam::Vec3;

use crate::body::character::{Character, Surface};

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct MeshAttributes {
    pub(super) normal: [f32; 3],
    pub(super) joints: [u16; 4],
    pub(super) weights: [f32; 4],
    pub(super) color: [u8; 4],
}

/// Albedo (sRGB bytes) of a surface.
fn surface_color(surface: Surface) -> [u8; 4] {
    match surface {
        Surface::Skin => [198, 160, 138, 255],
        Surface::Eye => [235, 235, 232, 255],
    }
}

pub(super) struct GpuCharacter {
    pub(super) positions: wgpu::Buffer,
    pub(super) attributes: wgpu::Buffer,
    pub(super) indices: wgpu::Buffer,
    pub(super) index_count: u32,
    /// A coarser mesh for ghosts (vertex clustering): translucent onion skins do not
    /// need full detail, and software rasterisers pay per triangle.
    pub(super) ghost_indices: wgpu::Buffer,
    pub(super) ghost_index_count: u32,
    /// A mesh between the two for a moving picture drawn at reduced resolution on a
    /// software adapter: its cells are about a pixel there, and such a rasteriser pays
    /// for every triangle's setup.
    pub(super) moving_indices: wgpu::Buffer,
    pub(super) moving_index_count: u32,
    /// Expression coefficients last uploaded into `positions`.
    pub(super) uploaded_expressions: Vec<f32>,
    /// Face weights last uploaded into `positions`.
    pub(super) uploaded_face: Vec<f32>,
}

pub(super) fn upload_character(device: &wgpu::Device, c: &Character) -> GpuCharacter {
    let mut colors = vec![surface_color(Surface::Skin); c.vertex_count()];
    for s in &c.submeshes {
        let tri = &c.indices[s.first_index as usize..(s.first_index + s.index_count) as usize];
        for &i in tri {
            colors[i as usize] = surface_color(s.surface);
        }
        if s.surface == Surface::Eye && !tri.is_empty() {
            // The iris: the front cap of the eyeball (eyes look along −Y at rest).
            let centre = tri.iter().map(|&i| c.positions[i as usize]).sum::<Vec3>() / tri.len() as f32;
            for &i in tri {
                let d = (c.positions[i as usize] - centre).normalize_or_zero();
                if d.y < -0.8 {
                    colors[i as usize] = [70, 52, 40, 255];
                }
            }
        }
    }
    let attributes: Vec<MeshAttributes> = (0..c.vertex_count())
        .map(|v| MeshAttributes {
            normal: c.normals[v].to_array(),
            joints: c.joints[v],
            weights: c.weights[v],
            color: colors[v],
        })
        .collect();
    let positions = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("moco character positions"),
        contents: bytemuck::cast_slice(&c.positions),
        usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
    });
    let attributes = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("moco character attributes"),
        contents: bytemuck::cast_slice(&attributes),
        usage: wgpu::BufferUsages::VERTEX,
    });
    let indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("moco character indices"),
        contents: bytemuck::cast_slice(&c.indices),
        usage: wgpu::BufferUsages::INDEX,
    });
    let coarse = clustered_indices(&c.positions, &c.indices, GHOST_CELL_M);
    let ghost_indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("moco ghost indices"),
        contents: bytemuck::cast_slice(&coarse),
        usage: wgpu::BufferUsages::INDEX,
    });
    let moving = clustered_indices(&c.positions, &c.indices, MOVING_CELL_M);
    let moving_indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("moco moving indices"),
        contents: bytemuck::cast_slice(&moving),
        usage: wgpu::BufferUsages::INDEX,
    });
    GpuCharacter {
        moving_indices,
        moving_index_count: moving.len() as u32,
        positions,
        attributes,
        indices,
        index_count: c.indices.len() as u32,
        ghost_indices,
        ghost_index_count: coarse.len() as u32,
        uploaded_expressions: Vec::new(),
        uploaded_face: Vec::new(),
    }
}

/// Cell size of the ghosts' vertex clustering.
const GHOST_CELL_M: f32 = 0.03;
/// Cell size of the moving picture's mesh: about a pixel of a character half the view's
/// height at half resolution.
const MOVING_CELL_M: f32 = 0.015;

/// Vertex-clustering simplification: every vertex snaps to the first vertex of its grid
/// cell, triangles that collapse are dropped. The result indexes the same vertices.
pub fn clustered_indices(positions: &[Vec3], indices: &[u32], cell_m: f32) -> Vec<u32> {
    let mut first: std::collections::HashMap<(i32, i32, i32), u32> = std::collections::HashMap::new();
    let map: Vec<u32> = positions
        .iter()
        .enumerate()
        .map(|(v, p)| {
            let k = (*p / cell_m).floor();
            *first.entry((k.x as i32, k.y as i32, k.z as i32)).or_insert(v as u32)
        })
        .collect();
    let mut out = Vec::new();
    for t in indices.chunks_exact(3) {
        let (a, b, c) = (map[t[0] as usize], map[t[1] as usize], map[t[2] as usize]);
        if a != b && b != c && a != c {
            out.extend([a, b, c]);
        }
    }
    out
}
