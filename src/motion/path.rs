//! Walk paths on the floor: resampled to the frame rate, their heading, and turned into
//! T2V's canonical frame. Used by the sampler, the renderer and the evaluation alike.

use glam::Vec2;

/// A polyline resampled to `frames` points at constant speed along its length.
pub fn resample_path(points: &[[f32; 2]], frames: usize) -> Vec<Vec2> {
    let pts: Vec<Vec2> = points.iter().map(|p| Vec2::new(p[0], p[1])).collect();
    if pts.is_empty() || frames == 0 {
        return Vec::new();
    }
    let mut cum = vec![0.0f32];
    for w in pts.windows(2) {
        let last = cum[cum.len() - 1];
        cum.push(last + (w[1] - w[0]).length());
    }
    let total = cum[cum.len() - 1];
    if pts.len() == 1 || total <= 0.0 {
        return vec![pts[0]; frames];
    }
    (0..frames)
        .map(|k| {
            let s = if frames == 1 {
                0.0
            } else {
                total * k as f32 / (frames - 1) as f32
            };
            let i = cum.partition_point(|&c| c < s).clamp(1, pts.len() - 1);
            let (a, b) = (cum[i - 1], cum[i]);
            let t = if b > a { (s - a) / (b - a) } else { 0.0 };
            pts[i - 1].lerp(pts[i], t.clamp(0.0, 1.0))
        })
        .collect()
}

/// Heading (radians, our convention: 0 faces −Y) of a direction on the floor.
pub fn heading_of(dir: Vec2) -> f32 {
    // Forward at yaw θ is (sin θ, −cos θ).
    dir.x.atan2(-dir.y)
}

/// A path moved to start at the origin and turned so its first direction faces our
/// canonical forward (−Y): what T2V sees. Returns it with the start point and heading.
pub fn canonical_path(path: &[Vec2]) -> (Vec<Vec2>, Vec2, f32) {
    if path.is_empty() {
        return (Vec::new(), Vec2::ZERO, 0.0);
    }
    let start = path[0];
    // The first direction at least 5 cm away, so a tiny first segment does not decide.
    let dir = path
        .iter()
        .map(|p| *p - start)
        .find(|d| d.length() > 0.05)
        .unwrap_or(Vec2::new(0.0, -1.0));
    let yaw = heading_of(dir);
    let (s, c) = (-yaw).sin_cos();
    let out = path.iter().map(|p| {
        let d = *p - start;
        Vec2::new(c * d.x - s * d.y, s * d.x + c * d.y)
    });
    (out.collect(), start, yaw)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_resample_evenly_and_canonicalise() {
        let p = resample_path(&[[0.0, 0.0], [0.0, -1.0], [1.0, -1.0]], 5);
        assert_eq!(p.len(), 5);
        assert!((p[2] - Vec2::new(0.0, -1.0)).length() < 1e-5);
        assert!((p[4] - Vec2::new(1.0, -1.0)).length() < 1e-5);
        let (c, start, yaw) = canonical_path(&[Vec2::new(2.0, 3.0), Vec2::new(3.0, 3.0)]);
        assert_eq!(start, Vec2::new(2.0, 3.0));
        // Heading toward +X; canonical forward is −Y.
        assert!((c[1] - Vec2::new(0.0, -1.0)).length() < 1e-5, "{:?} yaw {yaw}", c[1]);
    }
}
