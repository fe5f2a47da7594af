//! Whole-body reaching: turn a frame's body joints so chosen joints reach world
//! positions, by L-BFGS (argmin) on an exact FK gradient. The pose keys' world positions
//! and the effector targets use it twice: as guidance on every denoising step's x̂0
//! (so the denoisers build the motion through the goal) and to hit the goal exactly on
//! the finished take.
//!
//! Each movable joint `k` gets a rotation vector ω_k in its parent's frame
//! (`local'_k = exp(ω_k)·local_k`); the cost is Σ w‖p_j(ω) − goal_j‖² + Σ s_k·λ‖ω_k‖²,
//! the stiffness `s_k` keeping the spine and the joints nobody asked to move where the
//! motion had them. The gradient of a goal through joint `k` is
//! `J_l(ω_k)ᵀ R_parentᵀ ((p_j − p_k) × (p_j − goal_j))`, with `J_l` the left Jacobian of
//! SO(3), so L-BFGS sees the true derivative away from ω = 0 too.

use argmin::core::{CostFunction, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use glam::{DMat3, DQuat, DVec3, Quat, Vec3};

use crate::body::{Skeleton, BODY_JOINT_COUNT, PARENTS};

/// A joint that should be at a world position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointGoal {
    /// One of the 22 body joints.
    pub joint: usize,
    pub position: Vec3,
}

/// Regularisation per unit stiffness: turning a joint by 1 rad costs as much as missing
/// a goal by 1 cm, so goals win by far and untouched joints stay put.
const REG: f64 = 1e-4;
/// Iterations of L-BFGS; 63 unknowns converge in far fewer on reachable goals.
pub const MAX_ITERS: u64 = 60;

/// How freely each of the 22 body joints may turn: `f32::INFINITY` holds it fixed,
/// 1 is a limb joint; the spine is stiffer so a reach bends the arm before the back.
pub type Stiffness = [f32; BODY_JOINT_COUNT];

/// Stiffness for an effector on `end`: only the joints above it move, up to (not
/// including) the pelvis; the spine at ×10 and a collar at ×3 when `end` is a wrist.
pub fn chain_stiffness(end: usize) -> Stiffness {
    use crate::body::joint::*;
    let mut s = [f32::INFINITY; BODY_JOINT_COUNT];
    let mut j = PARENTS[end];
    while j > 0 {
        let j_us = j as usize;
        s[j_us] = match j_us {
            SPINE1 | SPINE2 | SPINE3 => 10.0,
            LEFT_COLLAR | RIGHT_COLLAR => 3.0,
            _ => 1.0,
        };
        j = PARENTS[j_us];
    }
    s
}

/// Stiffness for a whole-body key: every body joint movable, the pelvis's tilt and the
/// spine stiffer.
pub fn body_stiffness() -> Stiffness {
    use crate::body::joint::*;
    let mut s = [1.0; BODY_JOINT_COUNT];
    s[PELVIS] = 10.0;
    for j in [SPINE1, SPINE2, SPINE3] {
        s[j] = 10.0;
    }
    s
}

/// The result of a reach.
#[derive(Clone, Debug)]
pub struct Reached {
    /// Per body joint, the turn applied in its parent's frame (`local'_k = delta_k·local_k`);
    /// identity for fixed joints. Blending a neighbouring frame by `w` is
    /// `slerp(I, delta_k, w)·local_k`.
    pub delta: [Quat; BODY_JOINT_COUNT],
    /// The largest remaining distance of a goal (m).
    pub worst_miss_m: f32,
    /// Which goal that is.
    pub worst_joint: usize,
}

struct Problem<'a> {
    offsets: [DVec3; BODY_JOINT_COUNT],
    local: [DQuat; BODY_JOINT_COUNT],
    root: DVec3,
    goals: &'a [(usize, DVec3)],
    /// Movable joints and their regularisation weight.
    movable: Vec<(usize, f64)>,
}

/// World rotations and positions of the 22 body joints.
type Fk = ([DQuat; BODY_JOINT_COUNT], [DVec3; BODY_JOINT_COUNT]);

impl Problem<'_> {
    fn locals(&self, p: &[f64]) -> [DQuat; BODY_JOINT_COUNT] {
        let mut local = self.local;
        for (i, &(k, _)) in self.movable.iter().enumerate() {
            let w = DVec3::new(p[3 * i], p[3 * i + 1], p[3 * i + 2]);
            local[k] = DQuat::from_scaled_axis(w) * local[k];
        }
        local
    }

    fn fk(&self, local: &[DQuat; BODY_JOINT_COUNT]) -> Fk {
        let mut rot = [DQuat::IDENTITY; BODY_JOINT_COUNT];
        let mut pos = [DVec3::ZERO; BODY_JOINT_COUNT];
        rot[0] = local[0];
        pos[0] = self.root;
        for j in 1..BODY_JOINT_COUNT {
            let par = PARENTS[j] as usize;
            pos[j] = pos[par] + rot[par] * self.offsets[j];
            rot[j] = rot[par] * local[j];
        }
        (rot, pos)
    }
}

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let (_, pos) = self.fk(&self.locals(p));
        let miss: f64 = self.goals.iter().map(|(j, g)| (pos[*j] - *g).length_squared()).sum();
        let reg: f64 = self
            .movable
            .iter()
            .enumerate()
            .map(|(i, &(_, w))| w * (p[3 * i].powi(2) + p[3 * i + 1].powi(2) + p[3 * i + 2].powi(2)))
            .sum();
        Ok(miss + reg)
    }
}

impl Gradient for Problem<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, p: &Vec<f64>) -> Result<Vec<f64>, argmin::core::Error> {
        let (rot, pos) = self.fk(&self.locals(p));
        let mut g = vec![0.0; p.len()];
        for (i, &(k, w)) in self.movable.iter().enumerate() {
            let omega = DVec3::new(p[3 * i], p[3 * i + 1], p[3 * i + 2]);
            let parent_rot = if k == 0 {
                DQuat::IDENTITY
            } else {
                rot[PARENTS[k] as usize]
            };
            // Σ over goals below k of (p_j − p_k) × r_j, in the world.
            let mut torque = DVec3::ZERO;
            for (j, goal) in self.goals {
                if descends_from(*j, k) {
                    torque += (pos[*j] - pos[k]).cross(pos[*j] - *goal);
                }
            }
            let local_torque = parent_rot.inverse() * torque;
            let d = left_jacobian(omega).transpose() * local_torque * 2.0 + omega * (2.0 * w);
            g[3 * i] = d.x;
            g[3 * i + 1] = d.y;
            g[3 * i + 2] = d.z;
        }
        Ok(g)
    }
}

/// Whether `j` lies strictly below `k` in the tree.
fn descends_from(j: usize, k: usize) -> bool {
    let mut a = PARENTS[j];
    while a >= 0 {
        if a as usize == k {
            return true;
        }
        a = PARENTS[a as usize];
    }
    false
}

/// The left Jacobian of SO(3): exp(φ + δ) ≈ exp(J_l(φ)·δ)·exp(φ).
fn left_jacobian(phi: DVec3) -> DMat3 {
    let theta2 = phi.length_squared();
    let (a, b) = if theta2 < 1e-8 {
        (0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
    } else {
        let theta = theta2.sqrt();
        ((1.0 - theta.cos()) / theta2, (theta - theta.sin()) / (theta2 * theta))
    };
    let skew = DMat3::from_cols(
        DVec3::new(0.0, phi.z, -phi.y),
        DVec3::new(-phi.z, 0.0, phi.x),
        DVec3::new(phi.y, -phi.x, 0.0),
    );
    DMat3::IDENTITY + skew * a + skew * skew * b
}

/// Turns the body joints of one frame (`local`: parent-relative rotations, joint 0 in
/// the world; `root`: the pelvis position, which stays) so the goals are reached as
/// nearly as the bones allow. Joints with infinite stiffness do not move; a goal on a
/// joint no movable joint is above is left as it is.
pub fn reach_pose(
    skeleton: &Skeleton,
    local: &[Quat],
    root: Vec3,
    goals: &[JointGoal],
    stiffness: &Stiffness,
) -> Reached {
    let mut offsets = [DVec3::ZERO; BODY_JOINT_COUNT];
    let mut loc = [DQuat::IDENTITY; BODY_JOINT_COUNT];
    for j in 0..BODY_JOINT_COUNT {
        offsets[j] = skeleton.offsets[j].as_dvec3();
        loc[j] = local[j].as_dquat().normalize();
    }
    let goals_d: Vec<(usize, DVec3)> = goals
        .iter()
        .filter(|g| g.joint < BODY_JOINT_COUNT && g.position.is_finite())
        .map(|g| (g.joint, g.position.as_dvec3()))
        .collect();
    let movable: Vec<(usize, f64)> = (0..BODY_JOINT_COUNT)
        .filter(|&k| stiffness[k].is_finite() && goals_d.iter().any(|(j, _)| descends_from(*j, k)))
        .map(|k| (k, REG * stiffness[k].max(0.0) as f64))
        .collect();
    let problem = Problem {
        offsets,
        local: loc,
        root: root.as_dvec3(),
        goals: &goals_d,
        movable,
    };
    let mut best = vec![0.0; 3 * problem.movable.len()];
    if !best.is_empty() && !goals_d.is_empty() {
        let solver = LBFGS::new(MoreThuenteLineSearch::new(), 7)
            .with_tolerance_grad(1e-10)
            .and_then(|s| s.with_tolerance_cost(1e-14));
        if let Ok(solver) = solver {
            let run = Executor::new(&problem, solver)
                .configure(|s| s.param(best.clone()).max_iters(MAX_ITERS))
                .run();
            match run {
                Ok(r) => {
                    if let Some(p) = argmin::core::State::get_best_param(r.state()) {
                        if p.iter().all(|x| x.is_finite()) {
                            best = p.clone();
                        }
                    }
                }
                Err(e) => tracing::warn!("reach: L-BFGS failed, keeping the pose: {e}"),
            }
        }
    }
    let mut delta = [Quat::IDENTITY; BODY_JOINT_COUNT];
    for (i, &(k, _)) in problem.movable.iter().enumerate() {
        let w = DVec3::new(best[3 * i], best[3 * i + 1], best[3 * i + 2]);
        delta[k] = DQuat::from_scaled_axis(w).as_quat();
    }
    let (_, pos) = problem.fk(&problem.locals(&best));
    let (mut worst_miss_m, mut worst_joint) = (0.0f32, goals.first().map_or(0, |g| g.joint));
    for (j, g) in &goals_d {
        let d = (pos[*j] - *g).length() as f32;
        if d > worst_miss_m {
            worst_miss_m = d;
            worst_joint = *j;
        }
    }
    Reached {
        delta,
        worst_miss_m,
        worst_joint,
    }
}

impl CostFunction for &Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        (*self).cost(p)
    }
}

impl Gradient for &Problem<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, p: &Vec<f64>) -> Result<Vec<f64>, argmin::core::Error> {
        (*self).gradient(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::fk::fk_frame;
    use crate::body::joint;

    fn walk_frame() -> (Skeleton, Vec<Quat>, Vec3) {
        let sk = Skeleton::rest();
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/bandai_walk_normal.bvh");
        let m = crate::motion::retarget::load_bvh_motion(std::path::Path::new(path), &sk).unwrap();
        let f = m.frame_count() / 2;
        (sk, m.frame_rotations(f).to_vec(), m.root_translation[f])
    }

    #[test]
    fn gradient_matches_finite_differences_away_from_zero() {
        let (sk, local, root) = walk_frame();
        let pose = fk_frame(&sk, &local, root);
        let goals = [
            (
                joint::RIGHT_WRIST,
                (pose.positions[joint::RIGHT_WRIST] + Vec3::new(0.2, -0.1, 0.3)).as_dvec3(),
            ),
            (
                joint::LEFT_ANKLE,
                (pose.positions[joint::LEFT_ANKLE] + Vec3::new(0.0, 0.1, 0.1)).as_dvec3(),
            ),
        ];
        let mut offsets = [DVec3::ZERO; BODY_JOINT_COUNT];
        let mut loc = [DQuat::IDENTITY; BODY_JOINT_COUNT];
        for j in 0..BODY_JOINT_COUNT {
            offsets[j] = sk.offsets[j].as_dvec3();
            loc[j] = local[j].as_dquat();
        }
        let stiff = body_stiffness();
        let problem = Problem {
            offsets,
            local: loc,
            root: root.as_dvec3(),
            goals: &goals,
            movable: (0..BODY_JOINT_COUNT).map(|k| (k, REG * stiff[k] as f64)).collect(),
        };
        let p: Vec<f64> = (0..3 * BODY_JOINT_COUNT)
            .map(|i| 0.3 * ((i as f64) * 1.7).sin())
            .collect();
        let g = problem.gradient(&p).unwrap();
        for i in 0..p.len() {
            let (mut a, mut b) = (p.clone(), p.clone());
            a[i] += 1e-6;
            b[i] -= 1e-6;
            let fd = (problem.cost(&a).unwrap() - problem.cost(&b).unwrap()) / 2e-6;
            assert!(
                (fd - g[i]).abs() < 1e-5 * (1.0 + fd.abs()),
                "param {i}: {fd} vs {}",
                g[i]
            );
        }
    }

    #[test]
    fn a_real_pose_is_recovered_from_its_joint_positions() {
        // The positions of a captured walk frame, asked of a different frame of the walk:
        // every joint comes back within 2 mm although 60 parameters moved.
        let sk = Skeleton::rest();
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/bandai_walk_normal.bvh");
        let m = crate::motion::retarget::load_bvh_motion(std::path::Path::new(path), &sk).unwrap();
        let (a, b) = (5, m.frame_count() - 5);
        let target = fk_frame(&sk, m.frame_rotations(b), m.root_translation[a]);
        let goals: Vec<JointGoal> = (1..BODY_JOINT_COUNT)
            .map(|j| JointGoal {
                joint: j,
                position: target.positions[j],
            })
            .collect();
        let local = m.frame_rotations(a).to_vec();
        let before = fk_frame(&sk, &local, m.root_translation[a]);
        let moved = goals
            .iter()
            .map(|g| (before.positions[g.joint] - g.position).length())
            .fold(0.0f32, f32::max);
        assert!(moved > 0.1, "the frames are too alike to test: {moved}");
        let r = reach_pose(&sk, &local, m.root_translation[a], &goals, &body_stiffness());
        assert!(
            r.worst_miss_m < 0.002,
            "worst {} at joint {}",
            r.worst_miss_m,
            r.worst_joint
        );
        let mut after = local.clone();
        for j in 0..BODY_JOINT_COUNT {
            after[j] = r.delta[j] * after[j];
        }
        let pose = fk_frame(&sk, &after, m.root_translation[a]);
        for g in &goals {
            assert!((pose.positions[g.joint] - g.position).length() < 0.002);
        }
    }

    #[test]
    fn a_wrist_reaches_with_the_arm_and_leaves_the_legs_alone() {
        let (sk, local, root) = walk_frame();
        let pose = fk_frame(&sk, &local, root);
        let goal = pose.positions[joint::RIGHT_WRIST] + Vec3::new(0.15, -0.2, 0.35);
        let r = reach_pose(
            &sk,
            &local,
            root,
            &[JointGoal {
                joint: joint::RIGHT_WRIST,
                position: goal,
            }],
            &chain_stiffness(joint::RIGHT_WRIST),
        );
        assert!(r.worst_miss_m < 0.005, "{}", r.worst_miss_m);
        for j in [
            joint::PELVIS,
            joint::LEFT_HIP,
            joint::LEFT_KNEE,
            joint::LEFT_SHOULDER,
            joint::RIGHT_WRIST,
        ] {
            assert_eq!(r.delta[j], Quat::IDENTITY, "joint {j} moved");
        }
        // The arm did the work: the shoulder turned more than the stiff spine.
        let turn = |j: usize| r.delta[j].angle_between(Quat::IDENTITY);
        assert!(
            turn(joint::RIGHT_SHOULDER) > turn(joint::SPINE3),
            "{} vs {}",
            turn(joint::RIGHT_SHOULDER),
            turn(joint::SPINE3)
        );
        // Out of reach: it stretches toward it and says how far it is.
        let far = reach_pose(
            &sk,
            &local,
            root,
            &[JointGoal {
                joint: joint::RIGHT_WRIST,
                position: root + Vec3::new(3.0, 0.0, 0.0),
            }],
            &chain_stiffness(joint::RIGHT_WRIST),
        );
        assert!(far.worst_miss_m > 1.5, "{}", far.worst_miss_m);
    }
}
