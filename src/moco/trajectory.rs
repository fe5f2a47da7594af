//! Trajectory control: the forward kinematics
//! of root velocities (heading-frame XY velocity + yaw rate, integrated), and L-BFGS
//! guidance (eq. 12) that pulls T2V's predicted velocities onto the path.

use argmin::core::{CostFunction, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;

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

/// ‖FK(v) − path‖² summed over frames, plus `step`·‖Δpos − Δpath‖² (each frame's
/// displacement against the path's: it keeps the pace and makes the problem well
/// conditioned, since a position error alone is a cumulative sum of velocity errors),
/// plus `reg`·‖v − v̂0‖² to stay near the prediction.
struct PathCost<'a> {
    target: &'a [[f64; 2]],
    prior: &'a [[f64; 3]],
    reg: f64,
    step: f64,
}

impl PathCost<'_> {
    /// R(yaw_k)·u_k − (c_{k+1} − c_k).
    fn displacement_error(&self, v: &[[f64; 3]], pos: &[[f64; 2]], k: usize) -> [f64; 2] {
        let moved = [
            pos.get(k + 1).map_or(0.0, |p| p[0]) - pos[k][0],
            pos.get(k + 1).map_or(0.0, |p| p[1]) - pos[k][1],
        ];
        let _ = v;
        [
            moved[0] - (self.target[k + 1][0] - self.target[k][0]),
            moved[1] - (self.target[k + 1][1] - self.target[k][1]),
        ]
    }

    fn unpack(p: &[f64]) -> Vec<[f64; 3]> {
        p.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
    }
}

impl CostFunction for PathCost<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let v = Self::unpack(p);
        let pos = integrate(&v);
        let mut c = 0.0;
        for (q, t) in pos.iter().zip(self.target) {
            c += (q[0] - t[0]).powi(2) + (q[1] - t[1]).powi(2);
        }
        for k in 0..v.len().min(self.target.len()).saturating_sub(1) {
            let d = self.displacement_error(&v, &pos, k);
            c += self.step * (d[0] * d[0] + d[1] * d[1]);
        }
        for (a, b) in v.iter().zip(self.prior) {
            c += self.reg * ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2));
        }
        Ok(c)
    }
}

impl Gradient for PathCost<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    /// Analytic: with e_t = pos_t − c_t and E_k = Σ_{t>k} e_t, ∂/∂u_k = 2 R(yaw_k)ᵀ E_k and
    /// ∂/∂ω_j = Σ_{k>j} 2 (R′(yaw_k) u_k)·E_k.
    fn gradient(&self, p: &Vec<f64>) -> Result<Vec<f64>, argmin::core::Error> {
        let v = Self::unpack(p);
        let n = v.len();
        let pos = integrate(&v);
        let mut yaw = vec![0.0f64; n];
        for k in 1..n {
            yaw[k] = yaw[k - 1] + v[k - 1][2];
        }
        let mut g = vec![0.0f64; 3 * n];
        let mut e_suffix = [0.0f64; 2];
        let mut w_suffix = 0.0f64;
        for k in (0..n).rev() {
            // E_k sums the errors of frames after k (velocity k moves frame k + 1 on);
            // the displacement term adds its own error for velocity k.
            let (s, c) = yaw[k].sin_cos();
            let u = v[k];
            let d = if k + 1 < n.min(self.target.len()) {
                self.displacement_error(&v, &pos, k)
            } else {
                [0.0, 0.0]
            };
            let gk = [e_suffix[0] + self.step * d[0], e_suffix[1] + self.step * d[1]];
            g[3 * k] = 2.0 * (c * gk[0] + s * gk[1]);
            g[3 * k + 1] = 2.0 * (-s * gk[0] + c * gk[1]);
            g[3 * k + 2] = w_suffix;
            let ru = [-s * u[0] - c * u[1], c * u[0] - s * u[1]];
            w_suffix += 2.0 * (ru[0] * gk[0] + ru[1] * gk[1]);
            let e = [pos[k][0] - self.target[k][0], pos[k][1] - self.target[k][1]];
            e_suffix[0] += e[0];
            e_suffix[1] += e[1];
        }
        for (k, b) in self.prior.iter().enumerate() {
            for d in 0..3 {
                g[3 * k + d] += 2.0 * self.reg * (v[k][d] - b[d]);
            }
        }
        Ok(g)
    }
}

/// Refines predicted velocities so their integrated path follows `target` (both from
/// the origin, heading 0); `iters` L-BFGS iterations. The search starts from the
/// prediction with its yaw rates replaced by the path's turning (heading follows the
/// path, as the paper has it), which keeps the problem near its convex basin. Falls back
/// to the prediction if the solver fails.
pub fn guide_velocities(prior: &[[f64; 3]], target: &[[f64; 2]], iters: u64) -> Vec<[f64; 3]> {
    let problem = PathCost {
        target,
        prior,
        reg: 1e-3,
        step: 10.0,
    };
    let n = prior.len().min(target.len());
    let mut init: Vec<f64> = prior.iter().flat_map(|v| v.iter().copied()).collect();
    if n >= 2 {
        let tangent = |k: usize| -> Option<f64> {
            let (a, b) = (target[k.min(n - 2)], target[(k + 1).min(n - 1)]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            (dx.hypot(dy) > 1e-4).then(|| dx.atan2(-dy))
        };
        let mut last = tangent(0).unwrap_or(0.0);
        for k in 0..n {
            let next = tangent(k + 1).unwrap_or(last);
            init[3 * k + 2] =
                (next - last + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            last = next;
        }
    }
    let solver = LBFGS::new(MoreThuenteLineSearch::new(), 7);
    let run = Executor::new(problem, solver)
        .configure(|s| s.param(init).max_iters(iters))
        .run();
    match run {
        Ok(r) => match argmin::core::State::get_best_param(r.state()) {
            Some(p) => PathCost::unpack(p),
            None => prior.to_vec(),
        },
        Err(e) => {
            tracing::warn!("trajectory guidance failed: {e}");
            prior.to_vec()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_matches_finite_differences() {
        let prior: Vec<[f64; 3]> = (0..12)
            .map(|k| [0.02 * (k as f64).sin(), -0.05, 0.03 * (k as f64 * 0.7).cos()])
            .collect();
        let target: Vec<[f64; 2]> = (0..12).map(|k| [0.1 * k as f64, -0.02 * k as f64]).collect();
        let cost = PathCost {
            target: &target,
            prior: &prior,
            reg: 0.1,
            step: 3.0,
        };
        let p: Vec<f64> = prior.iter().flat_map(|v| v.iter().map(|x| x + 0.01)).collect();
        let g = cost.gradient(&p).unwrap();
        for i in 0..p.len() {
            let mut a = p.clone();
            let mut b = p.clone();
            a[i] += 1e-6;
            b[i] -= 1e-6;
            let fd = (cost.cost(&a).unwrap() - cost.cost(&b).unwrap()) / 2e-6;
            assert!((fd - g[i]).abs() < 1e-4 * (1.0 + fd.abs()), "dim {i}: {fd} vs {}", g[i]);
        }
    }

    #[test]
    fn guidance_pulls_a_straight_walk_onto_a_curve() {
        let n = 60;
        let prior: Vec<[f64; 3]> = (0..n).map(|_| [0.0, -0.06, 0.0]).collect();
        let target: Vec<[f64; 2]> = (0..n)
            .map(|k| {
                let a = k as f64 * 0.02;
                [1.5 * (1.0 - a.cos()), -1.5 * a.sin()]
            })
            .collect();
        let before: f64 = integrate(&prior)
            .iter()
            .zip(&target)
            .map(|(p, t)| ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt())
            .sum::<f64>()
            / n as f64;
        let v = guide_velocities(&prior, &target, 30);
        let after: f64 = integrate(&v)
            .iter()
            .zip(&target)
            .map(|(p, t)| ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt())
            .sum::<f64>()
            / n as f64;
        assert!(after < 0.2 * before && after < 0.02, "{before} → {after}");
    }
}
