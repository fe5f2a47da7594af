//! Pointer strokes on the floor → walk paths: each pointer position picked onto the
//! floor plane, smoothed, and resampled at an even spacing.

use glam::Vec2;

use super::camera::Camera;
use crate::motion::path::resample_path;

/// Spacing of drawn-path points, metres (about two steps per point at walking pace).
pub const PATH_SPACING_M: f32 = 0.25;

/// The floor path a pointer stroke draws: `stroke_px` (viewport pixels, see
/// [`Camera::pick_floor`]) picked onto the floor, points closer than 1 cm to the last
/// dropped (a pointer at rest), smoothed and resampled every `spacing_m`. Points above
/// the horizon are skipped. Empty when fewer than two points land on the floor.
pub fn floor_path_from_stroke(camera: &Camera, stroke_px: &[Vec2], size: Vec2, spacing_m: f32) -> Vec<Vec2> {
    let mut floor: Vec<Vec2> = Vec::new();
    for p in stroke_px {
        if let Some(q) = camera.pick_floor(*p, size) {
            if floor.last().is_none_or(|l| l.distance(q) >= 0.01) {
                floor.push(q);
            }
        }
    }
    if floor.len() < 2 {
        return Vec::new();
    }
    smooth_and_resample(&floor, spacing_m)
}

/// A polyline smoothed (hand jitter removed, end points kept) and resampled at an even
/// spacing (at least two points).
pub fn smooth_and_resample(points: &[Vec2], spacing_m: f32) -> Vec<Vec2> {
    if points.len() < 2 {
        return points.to_vec();
    }
    // Resample finely first so the smoothing window is a distance, not a point count.
    let fine_step = 0.02;
    let n_fine = ((path_length(points) / fine_step).ceil() as usize + 1).max(2);
    let raw: Vec<[f32; 2]> = points.iter().map(|p| p.to_array()).collect();
    let mut fine = resample_path(&raw, n_fine);
    // Three passes of a 5-tap moving average (≈ a 10 cm Gaussian), ends pinned.
    for _ in 0..3 {
        let prev = fine.clone();
        for i in 1..fine.len() - 1 {
            let lo = i.saturating_sub(2);
            let hi = (i + 2).min(fine.len() - 1);
            let sum: Vec2 = prev[lo..=hi].iter().copied().sum();
            fine[i] = sum / (hi - lo + 1) as f32;
        }
    }
    let n = ((path_length(&fine) / spacing_m.max(1e-3)).round() as usize + 1).max(2);
    let fine: Vec<[f32; 2]> = fine.iter().map(|p| p.to_array()).collect();
    resample_path(&fine, n)
}

/// Length of a polyline.
pub fn path_length(points: &[Vec2]) -> f32 {
    points.windows(2).map(|w| w[0].distance(w[1])).sum()
}
