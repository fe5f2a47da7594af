//! Retrieval: the captured excerpts text conditions draw from the motion library
//! ([`super::library`]), laid over the take as a [`Pull`] that the step loop moves x̂0
//! towards, strongly at high noise and less towards the clean end.

use super::library::{Drawn, MotionLibrary};
use super::prepare::Conditions;
use super::scene::{ConditionKind, Scene};
use super::timeline::{Assignment, BODY_PARTS};
use crate::motion::features::{body_layout, body_part_dims, BODY_DIM, FEATURE_FPS};

/// Above this share of the training schedule's noise, x̂0 follows a text clip's captured
/// excerpt fully (times the scene's `retrieval`); from there to the clean end the
/// share falls linearly to [`RETRIEVAL_AT_END`]. High noise fixes the action's coarse
/// shape (where the pelvis goes, when the feet leave the floor); the low-noise steps
/// are a quarter the model's: detail, style and the seams with what is around. Chosen
/// with `moco eval vocabulary` on the fast sampler (46 prompts, 2 seeds; the pull ending
/// at 0.4 passed 26, ending at 0.1 27, at 0.5 33, the capture alone 34; with short
/// captures held and the root the capture's, 0.5 passed 36 and 0.75 37, other phrasings
/// 29 both): a few-step student that never saw an action pulls it back towards what it
/// knows when let go early (arms stretched over the head came down 6 cm).
pub const RETRIEVAL_FULL_ABOVE: f32 = 0.3;
/// See [`RETRIEVAL_FULL_ABOVE`].
pub const RETRIEVAL_AT_END: f32 = 0.75;
/// The share of the root's dims (height, ground velocity, turn rate) taken from the
/// capture at the clean end: all of it. Where the body goes is the action's coarse
/// shape; half the model's velocity walked sidesteps forward (+1 m in 6 s) and balancing
/// off its spot (`moco eval vocabulary`: 36 → 37 of 46 prompts, other phrasings 27 → 28).
pub const RETRIEVAL_ROOT_AT_END: f32 = 1.0;
/// A capture shorter than its clip that ends slower than this (root and joints, m/s)
/// and travels slower than this on average is held on its last pose for the rest of the
/// clip; one still moving (a run, a squat half done) or one that walks and stops leaves
/// the rest to the model, which carries the motion on.
pub const HOLD_BELOW_MPS: f32 = 0.5;
/// Frames over which a capture's pull fades in and out at its clip's ends (where the
/// neighbours' seams are).
const RETRIEVAL_RAMP_FRAMES: usize = 10;

/// The captures text conditions drew on, laid over the take (normalised features),
/// each value weighted by whether that condition owns its part at that frame.
pub(super) struct Pull {
    target: Vec<f32>,
    /// Per frame and body part ([`BODY_PARTS`]): every dim of a part is pulled alike.
    weight: Vec<f32>,
    /// The body part of each body dim (none: never pulled).
    part_of: Vec<Option<usize>>,
    /// Which capture each text condition drew on, in condition order.
    pub(super) drawn: Vec<Drawn>,
}

impl Pull {
    /// Draws each text condition's capture from `library` (by its prompt's embedding in
    /// `prep`) and lays them over the take; `None` when nothing is drawn.
    pub(super) fn new(
        scene: &Scene,
        library: Option<&MotionLibrary>,
        prep: &Conditions,
        assignment: &Assignment,
        stats: &crate::motion::stats::FeatureStats,
        frames: usize,
    ) -> Option<Pull> {
        let library = library.filter(|_| scene.retrieval > 0.0)?;
        let part_dims: Vec<Vec<usize>> = BODY_PARTS.iter().map(|&p| body_part_dims(p)).collect();
        let mut target = vec![0.0f32; frames * BODY_DIM];
        let parts = part_dims.len();
        let mut weight = vec![0.0f32; frames * parts];
        let mut part_of = vec![None; BODY_DIM];
        for (p, dims) in part_dims.iter().enumerate() {
            for &d in dims {
                part_of[d] = Some(p);
            }
        }
        let mut drawn = Vec::new();
        for (i, c) in scene.conditions.iter().enumerate() {
            let (ConditionKind::Text { prompt }, Some(emb)) = (&c.kind, prep.retrieval.get(&i)) else {
                continue;
            };
            let (a, b) = super::timeline::frame_span(c.start_secs, c.end_secs, frames);
            let salt = super::library::draw_salt(prompt, a);
            let Some(r) = library.draw(prompt, emb, scene.seed, salt, b - a) else {
                continue;
            };
            drawn.push(r.drawn(i));
            let mut body = r.body.clone();
            hold_to(&mut body, b - a);
            stats.normalize(&mut body);
            let strength = r.strength();
            // A capture longer than its clip gives its middle (as a caption describes
            // the whole capture, not its start).
            let have = body.len() / BODY_DIM;
            let skip = have.saturating_sub(b - a) / 2;
            let e = b.min(a + have - skip);
            for f in a..e {
                // Fade at an end that meets other frames, not at the take's own ends.
                let ramp = RETRIEVAL_RAMP_FRAMES as f32;
                let w_in = if a == 0 { 1.0 } else { (f - a + 1) as f32 / ramp };
                let w_out = if e == frames { 1.0 } else { (e - f) as f32 / ramp };
                let w = w_in.min(w_out).min(1.0) * strength;
                let src = &body[(skip + f - a) * BODY_DIM..(skip + f - a + 1) * BODY_DIM];
                for (p, dims) in part_dims.iter().enumerate() {
                    if assignment.body[f][p] != super::timeline::Owner::Condition(i) {
                        continue;
                    }
                    for &d in dims {
                        target[f * BODY_DIM + d] = src[d];
                    }
                    weight[f * parts + p] = w;
                }
            }
        }
        (!drawn.is_empty()).then_some(Pull {
            target,
            weight,
            part_of,
            drawn,
        })
    }

    /// x̂0 moved `lambda` of the way to the captures where they apply (`lambda_root` on
    /// the root's dims).
    pub(super) fn apply(&self, b0: &mut [f32], lambda: f32, lambda_root: f32) {
        if lambda <= 0.0 && lambda_root <= 0.0 {
            return;
        }
        let parts = BODY_PARTS.len();
        for (f, (row, target)) in b0
            .chunks_exact_mut(BODY_DIM)
            .zip(self.target.chunks_exact(BODY_DIM))
            .enumerate()
        {
            for (d, ((x, t), part)) in row.iter_mut().zip(target).zip(&self.part_of).enumerate() {
                // Unpulled dims too (weight 0), as every dim always was: the same bits.
                let w = part.map_or(0.0, |p| self.weight[f * parts + p]);
                let l = if d < body_layout::ROOT_MOTION.end {
                    lambda_root
                } else {
                    lambda
                };
                *x += l * w * (t - *x);
            }
        }
    }
}

/// A capture shorter than its clip (raw body features), held on its last pose to
/// `frames` when it ends at rest ([`HOLD_BELOW_MPS`]): standing where it ended, no root
/// velocity, so what the prompt asked for ("sidesteps to the left", "falls down") stays
/// done instead of the model's own motion filling the rest of the clip.
fn hold_to(body: &mut Vec<f32>, frames: usize) {
    let have = body.len() / BODY_DIM;
    // A walk or run that stops at its end is still locomotion: the clip asks for it
    // throughout, and the model carries it on.
    if have == 0 || have >= frames || end_speed_mps(body) >= HOLD_BELOW_MPS || ground_speed_mps(body) >= HOLD_BELOW_MPS
    {
        return;
    }
    let mut last = body[(have - 1) * BODY_DIM..have * BODY_DIM].to_vec();
    last[body_layout::ROOT_MOTION].fill(0.0);
    for _ in have..frames {
        body.extend_from_slice(&last);
    }
}

/// Mean ground speed of the root over raw body features (m/s).
fn ground_speed_mps(body: &[f32]) -> f32 {
    let v = body_layout::ROOT_VELOCITY.start;
    let rows = body.chunks_exact(BODY_DIM);
    let n = rows.len().max(1) as f32;
    rows.map(|f| f[v].hypot(f[v + 1])).sum::<f32>() / n * FEATURE_FPS
}

/// How fast raw body features move at their end: over the last quarter second, the
/// root's ground speed and height change plus the mean speed of the joints about the
/// pelvis (m/s).
fn end_speed_mps(body: &[f32]) -> f32 {
    let have = body.len() / BODY_DIM;
    let n = 5.min(have.saturating_sub(1));
    if n == 0 {
        return 0.0;
    }
    let pos = body_layout::POSITIONS;
    let joints = ((pos.end - pos.start) / 3) as f32;
    let v = body_layout::ROOT_VELOCITY.start;
    let mut sum = 0.0;
    for f in have - n..have {
        let (a, b) = (
            &body[(f - 1) * BODY_DIM..f * BODY_DIM],
            &body[f * BODY_DIM..(f + 1) * BODY_DIM],
        );
        let root = b[v].hypot(b[v + 1]) + (b[0] - a[0]).abs();
        let local: f32 = (pos.start..pos.end)
            .step_by(3)
            .map(|k| (0..3).map(|c| (b[k + c] - a[k + c]).powi(2)).sum::<f32>().sqrt())
            .sum();
        sum += root + local / joints;
    }
    sum / n as f32 * FEATURE_FPS
}

/// The share of x̂0 taken from the captures at model timestep `ts` of `t_max`, ending at
/// `at_end` at the clean end.
pub(super) fn retrieval_lambda(scene: &Scene, ts: u32, t_max: usize, at_end: f32) -> f32 {
    let tau = ts as f32 / t_max.max(1) as f32;
    let ramp = if tau >= RETRIEVAL_FULL_ABOVE {
        1.0
    } else {
        at_end + (1.0 - at_end) * tau.max(0.0) / RETRIEVAL_FULL_ABOVE
    };
    scene.retrieval * ramp
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::Skeleton;
    use crate::motion::features::encode_body_on_ground;

    fn cmu_cut(name: &str) -> Vec<f32> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/cmu_vocab")
            .join(name);
        let m = crate::motion::retarget::load_bvh_motion(&path, &Skeleton::rest()).unwrap();
        encode_body_on_ground(&m.resampled(FEATURE_FPS), &Skeleton::rest(), Some(0.0)).0
    }

    #[test]
    fn a_capture_that_ends_at_rest_is_held_and_one_still_moving_is_not() {
        // CMU 90_18 ends lying on the floor after a fall; 09_01 is a run throughout.
        let fall = cmu_cut("90_18_0_0.bvh");
        let run = cmu_cut("09_01_0_0.bvh");
        assert!(
            end_speed_mps(&fall) < HOLD_BELOW_MPS,
            "fall ends at {} m/s",
            end_speed_mps(&fall)
        );
        assert!(end_speed_mps(&run) > 2.0, "run ends at {} m/s", end_speed_mps(&run));
        let have = fall.len() / BODY_DIM;
        let mut held = fall.clone();
        hold_to(&mut held, have + 40);
        assert_eq!(held.len(), (have + 40) * BODY_DIM);
        assert_eq!(&held[..fall.len()], &fall[..], "the capture itself changed");
        let last = &fall[(have - 1) * BODY_DIM..];
        for row in held[fall.len()..].chunks_exact(BODY_DIM) {
            assert_eq!(&row[body_layout::ROOT_MOTION], &[0.0; 3], "held frames move the root");
            assert_eq!(&row[body_layout::ROTATIONS], &last[body_layout::ROTATIONS]);
            assert_eq!(row[0], last[0], "held frames change the pelvis height");
        }
        // A walk that comes to a stop is still a walk: left to the model.
        let walk = cmu_cut("07_01_0_0.bvh");
        assert!(
            ground_speed_mps(&walk) > HOLD_BELOW_MPS,
            "walk at {} m/s",
            ground_speed_mps(&walk)
        );
        let mut w = walk.clone();
        hold_to(&mut w, walk.len() / BODY_DIM + 40);
        assert_eq!(w, walk, "a walk was held on its last pose");
        assert!(
            ground_speed_mps(&fall) < HOLD_BELOW_MPS,
            "fall travels {} m/s",
            ground_speed_mps(&fall)
        );
        let mut moving = run.clone();
        hold_to(&mut moving, run.len() / BODY_DIM + 40);
        assert_eq!(moving, run, "a run was held on its last pose");
        // Long enough already: untouched.
        let mut long = fall.clone();
        hold_to(&mut long, have / 2);
        assert_eq!(long, fall);
    }
}
