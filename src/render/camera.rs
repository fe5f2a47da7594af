//! The viewport camera: orbit / pan / zoom around a target point (Z up), frame-all,
//! projection of world points to pixels and ray–floor picking.
//!
//! Pixel coordinates are relative to the viewport's top-left corner, y down, in the same
//! unit as the `size` passed in (egui points or physical pixels — only their ratio matters).

use glam::{Mat4, Vec2, Vec3, Vec4Swizzles};

/// An orbiting perspective camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// The point the camera looks at and orbits around.
    pub target: Vec3,
    /// Heading of the camera around the target: 0 puts it on −Y (in front of a
    /// character at rest, which faces −Y), positive turns it anticlockwise seen from above.
    pub yaw_rad: f32,
    /// Elevation above the floor plane, radians (positive looks down).
    pub pitch_rad: f32,
    /// Distance from the target, metres.
    pub distance_m: f32,
    /// Vertical field of view.
    pub fov_y_rad: f32,
}

impl Default for Camera {
    /// A three-quarter view of a standing character at the origin.
    fn default() -> Camera {
        Camera {
            target: Vec3::new(0.0, 0.0, 0.9),
            yaw_rad: -0.55,
            pitch_rad: 0.18,
            distance_m: 4.2,
            fov_y_rad: 40f32.to_radians(),
        }
    }
}

impl Camera {
    /// The close-up face preset: in front of the head (`head` its world position,
    /// `facing_yaw_rad` the way the character faces, 0 = −Y) at 0.6 m, a little above
    /// the mouth, narrow lens.
    pub fn face_close_up(head: Vec3, facing_yaw_rad: f32) -> Camera {
        Camera {
            target: head + Vec3::new(0.0, 0.0, 0.03),
            yaw_rad: facing_yaw_rad,
            pitch_rad: 0.06,
            distance_m: 0.6,
            fov_y_rad: 28f32.to_radians(),
        }
    }
}

/// Limits keeping the camera above the floor-ish and out of degenerate views.
const PITCH_LIMIT_RAD: f32 = 1.5;
const MIN_DISTANCE_M: f32 = 0.2;
const MAX_DISTANCE_M: f32 = 200.0;
/// Radians of orbit per pixel dragged.
pub const ORBIT_RAD_PER_PX: f32 = 0.008;

impl Camera {
    /// The camera position.
    pub fn eye(&self) -> Vec3 {
        let (sy, cy) = self.yaw_rad.sin_cos();
        let (sp, cp) = self.pitch_rad.sin_cos();
        self.target + self.distance_m * Vec3::new(sy * cp, -cy * cp, sp)
    }

    /// Near and far clip distances for the current distance.
    fn clip_range(&self) -> (f32, f32) {
        let near = (self.distance_m * 0.01).clamp(0.01, 1.0);
        (near, (self.distance_m * 20.0).max(100.0))
    }

    /// `view_from_world`.
    pub fn view(&self) -> Mat4 {
        glam::camera::rh::view::look_at_mat4(self.eye(), self.target, Vec3::Z)
    }

    /// `clip_from_view` for a viewport of aspect ratio width / height (wgpu depth 0..1).
    pub fn projection(&self, aspect: f32) -> Mat4 {
        let (near, far) = self.clip_range();
        // wgpu's NDC: y up, depth 0..1 (the DirectX convention).
        glam::camera::rh::proj::directx::perspective(self.fov_y_rad, aspect.max(1e-3), near, far)
    }

    /// `clip_from_world`.
    pub fn view_proj(&self, aspect: f32) -> Mat4 {
        self.projection(aspect) * self.view()
    }

    /// Turns the camera around the target by a mouse drag of `delta_px`.
    pub fn orbit(&mut self, delta_px: Vec2) {
        self.yaw_rad -= delta_px.x * ORBIT_RAD_PER_PX;
        self.pitch_rad = (self.pitch_rad + delta_px.y * ORBIT_RAD_PER_PX).clamp(-PITCH_LIMIT_RAD, PITCH_LIMIT_RAD);
    }

    /// Moves the target in the view plane so the scene follows a drag of `delta_px` in
    /// a viewport `viewport_height_px` tall.
    pub fn pan(&mut self, delta_px: Vec2, viewport_height_px: f32) {
        let metres_per_px = 2.0 * self.distance_m * (0.5 * self.fov_y_rad).tan() / viewport_height_px.max(1.0);
        let forward = (self.target - self.eye()).normalize_or_zero();
        let right = forward.cross(Vec3::Z).normalize_or(Vec3::X);
        let up = right.cross(forward);
        self.target += (-delta_px.x * right + delta_px.y * up) * metres_per_px;
    }

    /// Moves towards the target (positive `steps`, e.g. scroll lines) or away.
    pub fn zoom(&mut self, steps: f32) {
        self.distance_m = (self.distance_m * (-0.12 * steps).exp()).clamp(MIN_DISTANCE_M, MAX_DISTANCE_M);
    }

    /// Aims at the centre of a box and backs off until it fits the view of aspect
    /// width / height, keeping the viewing direction.
    pub fn frame_bounds(&mut self, lo: Vec3, hi: Vec3, aspect: f32) {
        let centre = 0.5 * (lo + hi);
        let radius = (0.5 * (hi - lo).length()).max(0.1);
        let half_v = 0.5 * self.fov_y_rad;
        let half_h = (half_v.tan() * aspect.max(1e-3)).atan();
        let half = half_v.min(half_h);
        self.target = centre;
        self.distance_m = (radius / half.sin() * 1.05).clamp(MIN_DISTANCE_M, MAX_DISTANCE_M);
    }

    /// Where a world point lands in a viewport of `size`; None behind the camera.
    pub fn project(&self, point: Vec3, size: Vec2) -> Option<Vec2> {
        let clip = self.view_proj(size.x / size.y) * point.extend(1.0);
        if clip.w <= 1e-6 {
            return None;
        }
        let ndc = clip.xy() / clip.w;
        Some(Vec2::new((ndc.x + 1.0) * 0.5 * size.x, (1.0 - ndc.y) * 0.5 * size.y))
    }

    /// The ray from the eye through a pixel: (origin, unit direction).
    pub fn ray(&self, pixel: Vec2, size: Vec2) -> (Vec3, Vec3) {
        let ndc = Vec2::new(2.0 * pixel.x / size.x - 1.0, 1.0 - 2.0 * pixel.y / size.y);
        let inv = self.view_proj(size.x / size.y).inverse();
        let near = inv.project_point3(ndc.extend(0.0));
        let far = inv.project_point3(ndc.extend(1.0));
        let eye = self.eye();
        (eye, (far - near).normalize_or(self.target - eye))
    }

    /// The floor point (z = 0) under a pixel; None where the ray misses the floor (at or
    /// above the horizon, or farther than 1 km).
    pub fn pick_floor(&self, pixel: Vec2, size: Vec2) -> Option<Vec2> {
        let (o, d) = self.ray(pixel, size);
        if d.z >= -1e-6 {
            return None;
        }
        let t = -o.z / d.z;
        (t > 0.0 && t < 1000.0).then(|| (o + t * d).truncate())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picking_inverts_projection_on_the_floor() {
        let cam = Camera::default();
        let size = Vec2::new(1280.0, 800.0);
        for p in [Vec2::new(0.0, 0.0), Vec2::new(1.5, -2.0), Vec2::new(-0.7, 0.4)] {
            let px = cam.project(p.extend(0.0), size).unwrap();
            let back = cam.pick_floor(px, size).unwrap();
            assert!((back - p).length() < 1e-3, "{p} → {px} → {back}");
        }
        // The target projects to the viewport centre; the sky misses the floor.
        let c = cam.project(cam.target, size).unwrap();
        assert!((c - size / 2.0).length() < 1e-3);
        assert!(cam.pick_floor(Vec2::new(640.0, 0.0), size).is_none());
    }

    #[test]
    fn orbit_pan_zoom_and_frame() {
        let mut cam = Camera::default();
        let d0 = cam.distance_m;
        cam.zoom(3.0);
        assert!(cam.distance_m < d0);
        cam.zoom(-3.0);
        assert!((cam.distance_m - d0).abs() < 1e-4);
        // Panning right moves the scene right: the old target moves right on screen.
        let size = Vec2::new(800.0, 600.0);
        let old = cam.target;
        cam.pan(Vec2::new(100.0, 0.0), size.y);
        let px = cam.project(old, size).unwrap();
        assert!((px.x - 500.0).abs() < 1.0 && (px.y - 300.0).abs() < 1.0, "{px}");
        // Orbit keeps distance and target.
        let t = cam.target;
        cam.orbit(Vec2::new(50.0, 1e5));
        assert_eq!(cam.target, t);
        assert!(cam.pitch_rad <= PITCH_LIMIT_RAD);
        assert!(((cam.eye() - t).length() - cam.distance_m).abs() < 1e-4);
        // Framing a box puts all its corners on screen.
        let (lo, hi) = (Vec3::new(-1.0, -3.0, 0.0), Vec3::new(2.0, 1.0, 1.8));
        let mut cam = Camera::default();
        cam.frame_bounds(lo, hi, size.x / size.y);
        for k in 0..8 {
            let p = Vec3::new(
                if k & 1 == 0 { lo.x } else { hi.x },
                if k & 2 == 0 { lo.y } else { hi.y },
                if k & 4 == 0 { lo.z } else { hi.z },
            );
            let px = cam.project(p, size).unwrap();
            assert!(
                px.x >= 0.0 && px.x <= size.x && px.y >= 0.0 && px.y <= size.y,
                "{p} → {px}"
            );
        }
    }
}
