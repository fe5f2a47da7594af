//! One world-space solve of the root over the whole take: at every denoising step the
//! assembled x̂0's root velocities (heading-frame XY velocity + yaw rate per frame) are
//! replaced by the velocities nearest to them whose integrated path, from the scene's
//! start placement, lies on the drawn paths at their times, passes the waypoints and
//! faces along the path tangent.
//!
//! The cost, over floor positions p_f, headings θ_f and the velocities between them:
//! - prior: Σ_k r_k ‖R(θ_k)ᵀ(p_{k+1} − p_k) − û_k‖² + r_k ρ (θ_{k+1} − θ_k − ω̂_k)²
//!   (the denoisers' velocities; r_k small on path frames, where the path decides);
//! - path: Σ_f ‖p_f − c_f‖² + σ ‖(p_{f+1} − p_f) − (c_{f+1} − c_f)‖² on path frames;
//! - heading: Σ_f h_f (θ_f − τ_f)² (path tangent, waypoint or key headings);
//! - waypoints and keys: W ‖p_f − c_f‖² at their frames.
//!
//! For fixed headings the cost is quadratic in the positions, and every term links only
//! neighbouring frames, so the minimum is one tridiagonal solve per axis (exact, O(n));
//! for fixed positions the prior's best heading at each frame is the one that turns û_k
//! onto the travelled displacement (weight r_k |û_k||Δp_k|, the term's curvature), and
//! the headings are again one tridiagonal solve. A few alternations of the two exact
//! block solves converge; the count is fixed, so the cost per step is bounded (a few
//! microseconds per frame) and the result deterministic. Frames before a late path walk
//! to its start, turning toward it; frames after it carry on with the prior.

use std::f64::consts::{PI, TAU};

/// Alternations of the heading and position solves.
const ALTERNATIONS: usize = 4;
/// Weight of the prior velocity per frame where no path is active (m/frame)⁻².
pub const PRIOR_WEIGHT: f64 = 1.0;
/// …and on path frames, where the drawn path decides.
pub const PRIOR_WEIGHT_ON_PATH: f64 = 1e-3;
/// Yaw-rate prior relative to the velocity prior: 1 rad/s of yaw-rate error costs about
/// what 0.5 m/s of velocity error does.
const YAW_RATE_WEIGHT: f64 = 0.25;
/// Path position weight per frame, and its displacement weight (keeps the pace and
/// conditions the problem: a position alone is a sum of velocities).
const PATH_WEIGHT: f64 = 1.0;
const PATH_STEP_WEIGHT: f64 = 10.0;
/// Heading weight per path frame (against the tangent): with the yaw-rate prior this
/// smooths corners over about five frames.
pub const PATH_HEADING_WEIGHT: f64 = 0.01;
/// Weight of a waypoint's (or key's) position: effectively exact.
pub const WAYPOINT_WEIGHT: f64 = 100.0;
/// Weight of a waypoint's (or key's) heading: effectively exact too.
pub const WAYPOINT_HEADING_WEIGHT: f64 = 100.0;

/// What the solve pulls toward, per frame (`frames` entries each).
#[derive(Clone, Debug)]
pub struct RootTargets {
    /// Floor position and heading (our convention: 0 faces −Y) of frame 0.
    pub start_xy: [f64; 2],
    pub start_yaw: f64,
    /// The prior velocities (vx, vy in the heading frame, ω), metres and radians per frame.
    pub prior: Vec<[f64; 3]>,
    /// Weight of the prior per frame ([`PRIOR_WEIGHT`], [`PRIOR_WEIGHT_ON_PATH`]).
    pub prior_weight: Vec<f64>,
    /// A floor position to be at, with its weight.
    pub position: Vec<Option<([f64; 2], f64)>>,
    /// The world displacement from frame f to f + 1 along a path (weight [`PATH_STEP_WEIGHT`]).
    pub step: Vec<Option<[f64; 2]>>,
    /// A heading to face (our convention), with its weight.
    pub heading: Vec<Option<(f64, f64)>>,
}

impl RootTargets {
    /// No targets: the prior alone, from `start`.
    pub fn new(prior: Vec<[f64; 3]>, start_xy: [f64; 2], start_yaw: f64) -> RootTargets {
        let n = prior.len();
        RootTargets {
            start_xy,
            start_yaw,
            prior,
            prior_weight: vec![PRIOR_WEIGHT; n],
            position: vec![None; n],
            step: vec![None; n],
            heading: vec![None; n],
        }
    }

    /// Frames `a..a + path.len()` follow `path` (floor points per frame, world metres):
    /// positions, displacements and the tangent heading; the prior is weakened there.
    pub fn add_path(&mut self, a: usize, path: &[[f64; 2]]) {
        let n = self.prior.len();
        let len = path.len().min(n.saturating_sub(a));
        for k in 0..len {
            let f = a + k;
            self.position[f] = Some((path[k], PATH_WEIGHT));
            self.prior_weight[f] = PRIOR_WEIGHT_ON_PATH;
            if k + 1 < len {
                self.step[f] = Some([path[k + 1][0] - path[k][0], path[k + 1][1] - path[k][1]]);
            }
        }
        // Tangent headings, unwrapped along the path (aligned to the solve's branch later).
        let tangent = |k: usize| -> Option<f64> {
            let (i, j) = if k + 1 < len {
                (k, k + 1)
            } else {
                (k.saturating_sub(1), k)
            };
            let (dx, dy) = (path[j][0] - path[i][0], path[j][1] - path[i][1]);
            (dx.hypot(dy) > 1e-4).then(|| dx.atan2(-dy))
        };
        let mut last: Option<f64> = None;
        for k in 0..len {
            if let Some(t) = tangent(k) {
                let t = match last {
                    Some(l) => l + wrap(t - l),
                    None => t,
                };
                self.heading[a + k] = Some((t, PATH_HEADING_WEIGHT));
                last = Some(t);
            }
        }
    }

    /// Be at `xy` at frame `f` (and face `heading` when given).
    pub fn add_waypoint(&mut self, f: usize, xy: [f64; 2], heading: Option<f64>) {
        if f >= self.prior.len() {
            return;
        }
        self.position[f] = Some((xy, WAYPOINT_WEIGHT));
        if let Some(h) = heading {
            self.heading[f] = Some((h, WAYPOINT_HEADING_WEIGHT));
        }
    }

    /// Whether anything beyond the prior constrains the root.
    pub fn is_constrained(&self) -> bool {
        self.position.iter().any(Option::is_some) || self.heading.iter().any(Option::is_some)
    }
}

/// Angle wrapped to (−π, π].
fn wrap(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI {
        w + TAU
    } else {
        w
    }
}

/// Minimises Σ_k w_k (q_{k+1} − q_k − d_k)² + Σ_f u_f (q_f − c_f)² over q_1..q_{n−1}
/// with q_0 fixed (a chain: the normal equations are tridiagonal; Thomas algorithm).
/// `pair` has n − 1 entries (w_k, d_k), `unary` n entries (u_f, c_f; u_0 is ignored).
fn solve_chain(q0: f64, pair: &[(f64, f64)], unary: &[(f64, f64)]) -> Vec<f64> {
    let n = unary.len();
    let mut q = vec![q0; n];
    if n < 2 {
        return q;
    }
    // Unknowns 1..n, indexed i = f − 1.
    let m = n - 1;
    let mut diag = vec![0.0f64; m];
    let mut off = vec![0.0f64; m]; // off[i] couples i and i + 1
    let mut rhs = vec![0.0f64; m];
    for (k, &(w, d)) in pair.iter().enumerate().take(m) {
        // Term w (q_{k+1} − q_k − d)²: unknown k + 1 → index k; q_k → index k − 1.
        let w = w.max(1e-9);
        diag[k] += w;
        rhs[k] += w * d;
        if k == 0 {
            rhs[0] += w * q0;
        } else {
            diag[k - 1] += w;
            rhs[k - 1] -= w * d;
            off[k - 1] -= w;
        }
    }
    for (f, &(u, c)) in unary.iter().enumerate().skip(1) {
        diag[f - 1] += u;
        rhs[f - 1] += u * c;
    }
    // Forward sweep.
    let mut c_prime = vec![0.0f64; m];
    let mut d_prime = vec![0.0f64; m];
    for i in 0..m {
        let sub = if i > 0 { off[i - 1] } else { 0.0 };
        let denom = diag[i] - if i > 0 { sub * c_prime[i - 1] } else { 0.0 };
        let denom = if denom.abs() < 1e-300 { 1e-300 } else { denom };
        c_prime[i] = off[i] / denom;
        d_prime[i] = (rhs[i] - if i > 0 { sub * d_prime[i - 1] } else { 0.0 }) / denom;
    }
    let mut x = vec![0.0f64; m];
    for i in (0..m).rev() {
        x[i] = d_prime[i] - if i + 1 < m { c_prime[i] * x[i + 1] } else { 0.0 };
    }
    q[1..].copy_from_slice(&x);
    q
}

/// The solved velocities (vx, vy, ω) per frame, and the positions they integrate to
/// (`frames` points; frame 0 at the start). Non-finite targets are the caller's to refuse
/// ([`crate::moco::scene::Scene::validate`] does); the solve itself has a fixed count of
/// steps and cannot hang.
pub fn solve_root(t: &RootTargets) -> (Vec<[f64; 3]>, Vec<[f64; 2]>) {
    let n = t.prior.len();
    if n == 0 {
        return (Vec::new(), Vec::new());
    }
    // One extra point: the last velocity moves frame n − 1 to a point of its own.
    let np = n + 1;
    let mut yaw = vec![t.start_yaw; np];
    for k in 0..n {
        yaw[k + 1] = yaw[k] + t.prior[k][2];
    }
    let mut pos = vec![t.start_xy; np];
    let rot = |th: f64, v: [f64; 2]| -> [f64; 2] {
        let (s, c) = th.sin_cos();
        [c * v[0] - s * v[1], s * v[0] + c * v[1]]
    };
    for iter in 0..=ALTERNATIONS {
        if iter > 0 {
            // Headings for these positions.
            let mut unary = vec![(0.0f64, 0.0f64); np];
            for f in 0..n {
                let mut wsum = 0.0;
                let mut acc = 0.0;
                // The prior's best heading: turn û onto the travelled displacement.
                let u = [t.prior[f][0], t.prior[f][1]];
                let d = [pos[f + 1][0] - pos[f][0], pos[f + 1][1] - pos[f][1]];
                let (un, dn) = (u[0].hypot(u[1]), d[0].hypot(d[1]));
                if un > 1e-6 && dn > 1e-6 {
                    let w = t.prior_weight[f] * un * dn;
                    let target = d[1].atan2(d[0]) - u[1].atan2(u[0]);
                    wsum += w;
                    acc += w * (yaw[f] + wrap(target - yaw[f]));
                }
                if let Some((h, w)) = t.heading[f] {
                    // The branch of h nearest the current heading.
                    wsum += w;
                    acc += w * (yaw[f] + wrap(h - yaw[f]));
                }
                if wsum > 0.0 {
                    unary[f] = (wsum, acc / wsum);
                }
            }
            let pair: Vec<(f64, f64)> = (0..n)
                .map(|k| {
                    (
                        t.prior_weight[k].max(PRIOR_WEIGHT_ON_PATH) * YAW_RATE_WEIGHT,
                        t.prior[k][2],
                    )
                })
                .collect();
            yaw = solve_chain(t.start_yaw, &pair, &unary);
        }
        // Positions for these headings, x and y apart (the terms are isotropic).
        for axis in 0..2 {
            let pair: Vec<(f64, f64)> = (0..n)
                .map(|k| {
                    let prior_world = rot(yaw[k], [t.prior[k][0], t.prior[k][1]])[axis];
                    match t.step[k] {
                        // Both quadratics in the same difference: merge them.
                        Some(s) => {
                            let (a, b) = (t.prior_weight[k], PATH_STEP_WEIGHT);
                            (a + b, (a * prior_world + b * s[axis]) / (a + b))
                        }
                        None => (t.prior_weight[k], prior_world),
                    }
                })
                .collect();
            let unary: Vec<(f64, f64)> = (0..np)
                .map(|f| match t.position.get(f).copied().flatten() {
                    Some((c, w)) => (w, c[axis]),
                    None => (0.0, 0.0),
                })
                .collect();
            let q = solve_chain(t.start_xy[axis], &pair, &unary);
            for f in 0..np {
                pos[f][axis] = q[f];
            }
        }
    }
    let v = (0..n)
        .map(|k| {
            let d = [pos[k + 1][0] - pos[k][0], pos[k + 1][1] - pos[k][1]];
            let u = rot(-yaw[k], d);
            [u[0], u[1], yaw[k + 1] - yaw[k]]
        })
        .collect();
    pos.truncate(n);
    (v, pos)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::moco::trajectory::integrate_from;

    fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    #[test]
    fn chain_solve_matches_a_dense_solve() {
        // Pairs and unaries chosen by hand; the dense normal equations by Gaussian
        // elimination must agree.
        let pair = [(1.0, 0.5), (2.0, -0.25), (0.5, 1.0), (3.0, 0.0)];
        let unary = [(0.0, 0.0), (0.0, 0.0), (4.0, 1.0), (0.0, 0.0), (1.0, -2.0)];
        let q = solve_chain(0.3, &pair, &unary);
        let m = 4;
        let mut a = vec![vec![0.0f64; m + 1]; m];
        for (k, &(w, d)) in pair.iter().enumerate() {
            if k > 0 {
                a[k - 1][k - 1] += w;
                a[k - 1][k] -= w;
                a[k][k - 1] -= w;
                a[k - 1][m] -= w * d;
            } else {
                a[0][m] += w * 0.3;
            }
            a[k][k] += w;
            a[k][m] += w * d;
        }
        for (f, &(u, c)) in unary.iter().enumerate().skip(1) {
            a[f - 1][f - 1] += u;
            a[f - 1][m] += u * c;
        }
        for i in 0..m {
            let p = a[i][i];
            for j in 0..=m {
                a[i][j] /= p;
            }
            for r in 0..m {
                if r != i {
                    let factor = a[r][i];
                    for j in 0..=m {
                        a[r][j] -= factor * a[i][j];
                    }
                }
            }
        }
        for i in 0..m {
            assert!((q[i + 1] - a[i][m]).abs() < 1e-9, "{i}: {} vs {}", q[i + 1], a[i][m]);
        }
    }

    #[test]
    fn a_late_path_is_walked_where_it_was_drawn() {
        // 10 s of walking forward (−Y) at 1.2 m/s; a path from (3, 0) to (5, −3) over 5–9 s.
        let n = 200;
        let prior = vec![[0.0, -0.06, 0.0]; n];
        let mut t = RootTargets::new(prior, [0.0, 0.0], 0.0);
        let (a, b) = (100, 180);
        let path: Vec<[f64; 2]> = (0..b - a)
            .map(|k| {
                let s = k as f64 / (b - a - 1) as f64;
                [3.0 + 2.0 * s, -3.0 * s]
            })
            .collect();
        t.add_path(a, &path);
        let (v, pos) = solve_root(&t);
        let mean = (a..b).map(|f| dist(pos[f], path[f - a])).sum::<f64>() / (b - a) as f64;
        assert!(mean < 0.01, "mean distance {mean}");
        assert!(dist(pos[b - 1], path[b - a - 1]) < 0.02);
        // The positions are what the velocities integrate to.
        let again = integrate_from(&v, [0.0, 0.0], 0.0);
        assert!(again.iter().zip(&pos).all(|(p, q)| dist(*p, *q) < 1e-9));
        // Before the path the walk turns toward its start instead of crabbing sideways:
        // the heading-frame velocity stays mostly forward.
        let sideways = (20..a - 10).map(|k| v[k][0].abs()).sum::<f64>() / (a - 30) as f64;
        let forward = (20..a - 10).map(|k| -v[k][1]).sum::<f64>() / (a - 30) as f64;
        assert!(sideways < 0.3 * forward, "sideways {sideways} forward {forward}");
        // After the path the prior carries on (1.2 m/s).
        let speed_after = (b + 2..n - 1).map(|k| dist(pos[k + 1], pos[k])).sum::<f64>() / (n - b - 3) as f64;
        assert!((speed_after - 0.06).abs() < 0.01, "{speed_after}");
    }

    #[test]
    fn a_long_figure_eight_holds_to_the_end() {
        // 12 s figure-8 of 13 m: the whole-take solve has no per-window frames to drift in.
        let n = 240;
        let path: Vec<[f64; 2]> = (0..n)
            .map(|k| {
                let a = TAU * k as f64 / (n - 1) as f64;
                [2.0 * a.sin(), 1.2 * (2.0 * a).sin()]
            })
            .collect();
        // A prior that walks straight at the path's mean pace.
        let prior = vec![[0.0, -0.055, 0.0]; n];
        let start_yaw = (path[1][0] - path[0][0]).atan2(-(path[1][1] - path[0][1]));
        let mut t = RootTargets::new(prior, path[0], start_yaw);
        t.add_path(0, &path);
        let (_, pos) = solve_root(&t);
        let worst = (0..n).map(|f| dist(pos[f], path[f])).fold(0.0, f64::max);
        assert!(worst < 0.02, "worst {worst}");
    }

    #[test]
    fn standing_frames_stay_and_waypoints_are_hit() {
        let n = 240;
        let mut prior = vec![[0.0, 0.0, 0.0]; n];
        prior[10][1] = -0.2; // a stray step the prior wants
        let mut t = RootTargets::new(prior, [1.0, 2.0], 0.5);
        let (_, pos) = solve_root(&t);
        let travel = pos.iter().map(|p| dist(*p, [1.0, 2.0])).fold(0.0, f64::max);
        assert!(travel < 0.21, "{travel}");
        t.add_waypoint(200, [3.0, 2.0], Some(1.0));
        let (v, pos) = solve_root(&t);
        assert!(dist(pos[200], [3.0, 2.0]) < 0.01, "{:?}", pos[200]);
        let yaw_200 = 0.5 + v[..200].iter().map(|x| x[2]).sum::<f64>();
        assert!(wrap(yaw_200 - 1.0).abs() < 0.05, "{yaw_200}");
    }
}
