//! Trajectory helpers: the forward kinematics of root velocities (heading-frame XY
//! velocity + yaw rate, integrated). The paper's per-window L-BFGS guidance (eq. 12) is
//! replaced by the exact whole-take solve of [`super::root_solve`].

// Below both the sampler and the renderer (the path drawn is the path sampled).
pub use crate::motion::path::{canonical_path, heading_of, resample_path};

/// Root positions from velocities `(vx, vy, ω)` per frame (heading frame, metres and
/// radians per frame), starting at the origin with heading 0: the decoder's integration.
pub fn integrate(v: &[[f64; 3]]) -> Vec<[f64; 2]> {
    integrate_from(v, [0.0, 0.0], 0.0)
}

/// [`integrate`] from frame 0 at `start_xy`, facing `start_yaw`.
pub fn integrate_from(v: &[[f64; 3]], start_xy: [f64; 2], start_yaw: f64) -> Vec<[f64; 2]> {
    let mut out = Vec::with_capacity(v.len());
    let ([mut x, mut y], mut yaw) = (start_xy, start_yaw);
    for vt in v {
        out.push([x, y]);
        let (s, c) = yaw.sin_cos();
        x += c * vt[0] - s * vt[1];
        y += s * vt[0] + c * vt[1];
        yaw += vt[2];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integration_turns_the_velocity_with_the_heading() {
        // A quarter turn after the first step: the second step goes along +Y.
        let v = [
            [0.1, 0.0, std::f64::consts::FRAC_PI_2],
            [0.1, 0.0, 0.0],
            [0.0, 0.0, 0.0],
        ];
        let p = integrate_from(&v, [1.0, 2.0], 0.0);
        let expect = [[1.0, 2.0], [1.1, 2.0], [1.1, 2.1]];
        for (a, b) in p.iter().zip(&expect) {
            assert!(
                (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12,
                "{a:?} vs {b:?}"
            );
        }
    }
}
