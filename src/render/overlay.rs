//! Paths on the floor as triangles for the overlay pipeline: a quad per segment, round
//! joins, handle discs.

use glam::Vec2;

/// A polyline on the floor.
#[derive(Clone, Debug, PartialEq)]
pub struct FloorPath {
    /// Points on the floor, metres.
    pub points: Vec<Vec2>,
    /// Linear RGBA.
    pub color: [f32; 4],
    pub width_m: f32,
    /// Draw a handle disc on every point (editable paths).
    pub handles: bool,
    /// A handle drawn larger and brighter (hovered or dragged).
    pub highlighted_handle: Option<usize>,
}

/// Paths float this high over the floor so they win the depth test.
pub(super) const PATH_LIFT_M: f32 = 0.004;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct OverlayVertex {
    pub(super) position: [f32; 3],
    pub(super) color: [f32; 4],
}

/// A path as floor triangles: a quad per segment, a disc at every joint (round joins),
/// and handle discs.
pub(super) fn path_triangles(path: &FloorPath, out: &mut Vec<OverlayVertex>) {
    let z = PATH_LIFT_M;
    let half = 0.5 * path.width_m.max(0.002);
    let color = path.color;
    let mut quad = |a: Vec2, b: Vec2, c: Vec2, d: Vec2, z: f32, color: [f32; 4]| {
        for p in [a, b, c, a, c, d] {
            out.push(OverlayVertex {
                position: [p.x, p.y, z],
                color,
            });
        }
    };
    for w in path.points.windows(2) {
        let dir = (w[1] - w[0]).normalize_or_zero();
        if dir == Vec2::ZERO {
            continue;
        }
        let n = Vec2::new(-dir.y, dir.x) * half;
        quad(w[0] - n, w[1] - n, w[1] + n, w[0] + n, z, color);
    }
    let disc = |out: &mut Vec<OverlayVertex>, c: Vec2, r: f32, z: f32, color: [f32; 4]| {
        const SIDES: usize = 12;
        for k in 0..SIDES {
            let a0 = k as f32 / SIDES as f32 * std::f32::consts::TAU;
            let a1 = (k + 1) as f32 / SIDES as f32 * std::f32::consts::TAU;
            for p in [c, c + r * Vec2::from_angle(a0), c + r * Vec2::from_angle(a1)] {
                out.push(OverlayVertex {
                    position: [p.x, p.y, z],
                    color,
                });
            }
        }
    };
    if path.points.len() > 2 {
        for p in &path.points[1..path.points.len() - 1] {
            disc(out, *p, half, z, color);
        }
    }
    if path.handles {
        let dark = [color[0] * 0.35, color[1] * 0.35, color[2] * 0.35, 1.0];
        for (k, p) in path.points.iter().enumerate() {
            let hot = path.highlighted_handle == Some(k);
            let r = if hot { 0.07 } else { 0.045 };
            disc(out, *p, r, z + 0.001, dark);
            let inner = if hot { [1.0, 0.95, 0.6, 1.0] } else { color };
            disc(out, *p, r * 0.65, z + 0.002, inner);
        }
    }
}
