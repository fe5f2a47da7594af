//! The step loop (eq. 9, 10, 13): one pass of the decoupled MOCO sampler over a planned
//! scene. At every denoising step each crop's denoiser predicts x̂0 from the same noisy
//! body b_t; predictions are assembled per body part with the timeline's masks
//! (cross-fades or DiffCollage at seams), trajectory crops replace the root velocity
//! with T2V's L-BFGS-guided prediction, and the assembled x̂0 is stepped to t−1. All
//! crops of one denoiser go through one batched forward pass (chunks of at most
//! [`super::crops::MAX_CROPS_PER_FORWARD`] crops in a long scene), conditional and
//! unconditional rows together (CFG). Then [`finish`] decodes the result.
//!
//! Below everything that runs a pass (the baselines, in-painting, [`super::sampler`]):
//! it calls none of them.

use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::control::Control;
use super::crops::{Assembly, Crop, CropBatch};
use super::library::{Drawn, MotionLibrary};
use super::models::Models;
use super::prepare::{plan, prepare, Plan, Prepared};
use super::scene::{ConditionKind, Sampler, Scene, StepRule};
use super::timeline::{resolve, Assignment, BODY_PARTS};
use super::MocoError;
use crate::body::Skeleton;
use crate::model::checkpoint::Checkpoint;
use crate::model::diffusion::Schedule;
use crate::motion::features::{
    apply_details, body_layout, body_part_dims, decode_body, detail_layout, encode_body_on_ground, BODY_DIM,
    DETAIL_DIM, FEATURE_FPS,
};
use crate::motion::filter::{lowpass_zero_lag, lowpass_zero_lag_ends, Ends};
use crate::motion::Motion;

/// The result of sampling.
pub struct Generated {
    /// Seconds spent in each denoiser's forward passes (`t2m`, `s2g` and `s2d` with the
    /// assembly of their crops; `t2v` with the trajectory crops' own), then in the work
    /// around them: `root` (the whole take's root solve and world controls, every step),
    /// `encode` (prompts embedded, speech features), `retrieval` (the library's
    /// captures drawn), `prepare` (crops planned, each denoiser's condition projected
    /// once), `between` (low-pass and solver steps), `cleanup` (planted feet, keys and
    /// targets on the result) and `finish` (decoding and re-encoding the result).
    pub timings: Vec<(&'static str, f64)>,
    pub motion: Motion,
    pub assignment: Assignment,
    /// Denormalised body features, `frames × 205`.
    pub body: Vec<f32>,
    /// Denormalised details, `frames × 286` (empty without S2D).
    pub details: Vec<f32>,
    /// The captured excerpts text conditions drew on ([`super::library`]).
    pub references: Vec<Drawn>,
}

fn randn(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| StandardNormal.sample(rng)).collect()
}

/// What the sampler tells its caller as it goes: progress after every denoising step
/// and, when asked for, that step's x̂0 as a motion (the take forming). Watching changes
/// nothing of the result: the preview is decoded from a copy.
pub trait Observer {
    /// `step` of `total` steps are done.
    fn progress(&mut self, step: usize, total: usize);
    /// Whether [`Self::preview`] is wanted (decoding x̂0 costs a little every step).
    fn wants_preview(&self) -> bool {
        false
    }
    /// x̂0 after `step` of `total` steps, decoded to the whole take's frames without the
    /// clean-up of the result (planted feet, keys, targets).
    fn preview(&mut self, _step: usize, _total: usize, _motion: Motion) {}
}

/// A progress callback alone.
pub(crate) struct ProgressOnly<'a>(pub(crate) &'a mut dyn FnMut(usize, usize));

impl Observer for ProgressOnly<'_> {
    fn progress(&mut self, step: usize, total: usize) {
        (self.0)(step, total)
    }
}

/// Keeps the last step's x̂0 as a motion: the sampled take before the clean-up (for
/// measuring what guidance did before IK finishes the job).
#[derive(Default)]
pub struct LastEstimate {
    pub motion: Option<Motion>,
}

impl Observer for LastEstimate {
    fn progress(&mut self, _step: usize, _total: usize) {}
    fn wants_preview(&self) -> bool {
        true
    }
    fn preview(&mut self, _step: usize, _total: usize, motion: Motion) {
        self.motion = Some(motion);
    }
}

/// Another observer's steps `offset + 1 ..` of `total` (passes run one after another).
pub(crate) struct Offset<'a> {
    pub inner: &'a mut dyn Observer,
    pub offset: usize,
    pub total: usize,
    /// Whether this pass's x̂0 is passed on (false: a pass whose frames are not the take's).
    pub previews: bool,
}

impl Observer for Offset<'_> {
    fn progress(&mut self, step: usize, _total: usize) {
        self.inner.progress(self.offset + step, self.total)
    }
    fn wants_preview(&self) -> bool {
        self.previews && self.inner.wants_preview()
    }
    fn preview(&mut self, step: usize, _total: usize, motion: Motion) {
        self.inner.preview(self.offset + step, self.total, motion)
    }
}

/// What in-painting keeps of a take ([`super::inpaint`]): over the scene's frames, the
/// kept take's raw features and, per frame and dim, how much of the denoisers' x̂0 is
/// used (1 inside the regenerated region and parts, 0 where the take is kept, a ramp in
/// the blend margin).
pub(crate) struct Known {
    /// Raw (denormalised) body features of the kept take, `frames × 205`.
    pub body: Vec<f32>,
    /// Raw details of the kept take, `frames × 286`.
    pub details: Vec<f32>,
    /// Weight of the generated x̂0 per body value, `frames × 205`.
    pub body_weight: Vec<f32>,
    /// Weight of the generated x̂0 per detail value, `frames × 286`.
    pub details_weight: Vec<f32>,
    /// Where frame 0 of the kept take stands (replaces the scene's placement).
    pub placement: crate::motion::features::Placement,
    /// Per frame: the kept take's floor point and heading, to pin the root solve to
    /// where the root is kept (`None` where it is regenerated, or everywhere when the
    /// root is kept as a whole).
    pub root_pins: Vec<Option<([f64; 2], f64)>>,
}

impl Known {
    /// x̂0 (normalised) with the kept take blended in, and the regenerated root solved to
    /// leave and rejoin the kept root.
    fn impose_body(&self, b0: &mut [f32], kept_norm: &[f32], stats: &crate::motion::stats::FeatureStats) {
        for ((x, k), w) in b0.iter_mut().zip(kept_norm).zip(&self.body_weight) {
            *x = w * *x + (1.0 - w) * k;
        }
        if self.root_pins.iter().all(Option::is_none) {
            return;
        }
        use crate::motion::features::body_layout as layout;
        let mut raw = b0.to_vec();
        stats.denormalize(&mut raw);
        let (vel, yaw) = (layout::ROOT_VELOCITY.start, layout::YAW_VELOCITY.start);
        let prior: Vec<[f64; 3]> = raw
            .chunks_exact(BODY_DIM)
            .map(|f| [f[vel] as f64, f[vel + 1] as f64, f[yaw] as f64])
            .collect();
        let p = self.placement;
        let mut t = super::root_solve::RootTargets::new(prior, [p.xy.x as f64, p.xy.y as f64], p.yaw as f64);
        for (f, pin) in self.root_pins.iter().enumerate() {
            if let Some((xy, heading)) = pin {
                t.add_waypoint(f, *xy, Some(*heading));
            }
        }
        let (v, _) = super::root_solve::solve_root(&t);
        for (f, row) in raw.chunks_exact_mut(BODY_DIM).enumerate() {
            // Only where the root is regenerated: the kept frames keep their velocities.
            if self.body_weight[f * BODY_DIM + vel] > 0.0 {
                row[vel] = v[f][0] as f32;
                row[vel + 1] = v[f][1] as f32;
                row[yaw] = v[f][2] as f32;
            }
        }
        stats.normalize(&mut raw);
        for (f, (row, src)) in b0
            .chunks_exact_mut(BODY_DIM)
            .zip(raw.chunks_exact(BODY_DIM))
            .enumerate()
        {
            if self.body_weight[f * BODY_DIM + vel] > 0.0 {
                row[vel..yaw + 1].copy_from_slice(&src[vel..yaw + 1]);
            }
        }
    }
}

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
struct Pull {
    target: Vec<f32>,
    /// Per frame and body part ([`BODY_PARTS`]): every dim of a part is pulled alike.
    weight: Vec<f32>,
    /// The body part of each body dim (none: never pulled).
    part_of: Vec<Option<usize>>,
    /// Which capture each text condition drew on, in condition order.
    drawn: Vec<Drawn>,
}

impl Pull {
    /// Draws each text condition's capture from `library` (by its prompt's embedding in
    /// `prep`) and lays them over the take; `None` when nothing is drawn.
    fn new(
        scene: &Scene,
        library: Option<&MotionLibrary>,
        prep: &Prepared,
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
    fn apply(&self, b0: &mut [f32], lambda: f32, lambda_root: f32) {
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
fn retrieval_lambda(scene: &Scene, ts: u32, t_max: usize, at_end: f32) -> f32 {
    let tau = ts as f32 / t_max.max(1) as f32;
    let ramp = if tau >= RETRIEVAL_FULL_ABOVE {
        1.0
    } else {
        at_end + (1.0 - at_end) * tau.max(0.0) / RETRIEVAL_FULL_ABOVE
    };
    scene.retrieval * ramp
}

/// x_t where the take is kept: the kept take noised to this level (q_sample), blended by
/// the weights in the margin.
fn impose_noisy(x_t: &mut [f32], kept_norm: &[f32], weight: &[f32], alpha_bar: f64, rng: &mut ChaCha8Rng) {
    let (a, b) = (alpha_bar.sqrt() as f32, (1.0 - alpha_bar).sqrt() as f32);
    for ((x, k), w) in x_t.iter_mut().zip(kept_norm).zip(weight) {
        let e: f32 = StandardNormal.sample(rng);
        if *w < 1.0 {
            *x = w * *x + (1.0 - w) * (a * k + b * e);
        }
    }
}

/// One pass of the sampler over a validated scene of a one-pass variant (moco,
/// text-only, audio-only, weighted average), with part of the take known (in-painting)
/// or nothing known; [`super::baselines::generate_known`] picks the variant's passes.
pub(super) fn sample_scene(
    scene: &Scene,
    models: &Models,
    known: Option<&Known>,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    let implied = with_implied(scene, models);
    let scene = &implied;
    let frames = scene.frames();
    let t2m = t2m_of(scene, models)?;
    let tick = std::time::Instant::now();
    let prep = prepare(scene, models, frames)?;
    let encode_secs = tick.elapsed().as_secs_f64();
    let tick = std::time::Instant::now();
    let plan = plan(scene, models, &prep, frames)?;
    let plan_secs = tick.elapsed().as_secs_f64();
    let tick = std::time::Instant::now();
    // In-painting (a regenerated region, a loop's bridge) keeps the take around it,
    // which already holds the capture: the region is the denoisers' own, joined to it.
    let pull = match known {
        None => Pull::new(
            scene,
            models.library.as_ref(),
            &prep,
            &plan.resolved,
            &t2m.stats,
            frames,
        ),
        Some(_) => None,
    };
    let retrieval_secs = tick.elapsed().as_secs_f64();
    let mut g = sample(scene, t2m, &plan, &prep, pull.as_ref(), known, observer, cancel)?;
    for (k, secs) in g.timings.iter_mut() {
        match *k {
            "encode" => *secs += encode_secs,
            "retrieval" => *secs += retrieval_secs,
            "prepare" => *secs += plan_secs,
            _ => {}
        }
    }
    Ok(g)
}

/// The scene as sampled: with the walks and stances its clips imply.
pub(super) fn with_implied(scene: &Scene, models: &Models) -> Scene {
    let s2g_parts = models
        .s2g_for(scene.sampler, scene.steps)
        .get()
        .and_then(|c| c.meta.body_parts.clone());
    super::control::with_implied_stance(&super::control::with_implied_walks(scene), s2g_parts.as_deref())
}

/// The T2M the scene's sampler runs.
pub(super) fn t2m_of<'m>(scene: &Scene, models: &'m Models) -> Result<&'m Checkpoint, MocoError> {
    models.need(
        models.t2m_for(scene.sampler, scene.steps),
        "T2M",
        "every scene (its unconditional branch fills gaps)",
    )
}

/// The step levels of the chosen sampler over the denoisers' training schedule.
fn schedule_of(scene: &Scene, training_steps: usize) -> Schedule {
    let full = Schedule::cosine(training_steps);
    match scene.sampler {
        Sampler::Full => full.respaced(scene.steps),
        Sampler::Dpmpp => full.respaced_for_solver(scene.steps),
    }
}

/// The denoising loop: at every level each denoiser predicts x̂0 for its crops, the
/// predictions are assembled per part, the trajectory and the world controls act on
/// the assembled x̂0, and the chosen sampler steps to the next level.
#[allow(clippy::too_many_arguments)]
fn sample(
    scene: &Scene,
    t2m: &Checkpoint,
    plan: &Plan,
    prep: &Prepared,
    pull: Option<&Pull>,
    known: Option<&Known>,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    let started = std::time::Instant::now();
    let frames = scene.frames();
    let s2d = plan.s2d;
    let skeleton = Skeleton::rest();
    let mut control = Control::new(scene, &prep.paths, &resolve(scene, plan.modalities));
    let mut rng = ChaCha8Rng::seed_from_u64(scene.seed);
    let sched = schedule_of(scene, t2m.model.config.diffusion_steps);
    let n_steps = sched.len();
    let mut b_t = randn(frames * BODY_DIM, &mut rng);
    let mut d_t = randn(frames * DETAIL_DIM, &mut rng);
    // In-painting: the kept take, normalised as the denoisers see it, and its own noise.
    let mut known_rng = ChaCha8Rng::seed_from_u64(scene.seed ^ 0x1a9a_17ed);
    let kept_norm = known.map(|k| {
        let mut b = k.body.clone();
        t2m.stats.normalize(&mut b);
        let mut d = k.details.clone();
        if let Some(s2d) = s2d {
            s2d.stats.normalize(&mut d);
        }
        (b, d)
    });
    if let (Some(k), Some((kb, kd))) = (known, &kept_norm) {
        control.placement = k.placement;
        let ab = sched.alphas_cumprod[n_steps - 1];
        impose_noisy(&mut b_t, kb, &k.body_weight, ab, &mut known_rng);
        impose_noisy(&mut d_t, kd, &k.details_weight, ab, &mut known_rng);
    }
    let body_dims: Vec<Vec<usize>> = BODY_PARTS.iter().map(|&p| body_part_dims(p)).collect();
    let all_details: Vec<Vec<usize>> = vec![(0..DETAIL_DIM).collect()];
    let mut clock = [0.0f64; 5];
    let mut b0 = vec![0.0f32; frames * BODY_DIM];
    let mut d0 = vec![0.0f32; frames * DETAIL_DIM];
    // The multistep solver's memory: the previous level's composed x̂0 (none for what
    // is stepped first-order).
    let (mut prev_body, mut prev_details): (Option<Vec<f32>>, Option<Vec<f32>>) = (None, None);
    // A distilled student is trained for first-order steps: no multistep memory for
    // the features it predicts (the body's T2M and S2G, the details' S2D).
    let distilled = |c: Option<&Checkpoint>| c.is_some_and(|c| c.meta.distilled.is_some());
    let body_first_order = distilled(Some(t2m)) || distilled(plan.s2g);
    let details_first_order = distilled(s2d);
    let t2m_crops: Vec<&Crop> = plan.t2m_crops.iter().collect();
    let s2g_crops: Vec<&Crop> = plan.s2g_crops.iter().collect();
    let detail_crops: Vec<&Crop> = plan.detail_crops.iter().collect();
    // Each denoiser's rows, conditions and the condition's projections, once for every
    // step.
    let t2m_batch = CropBatch::new(t2m, &t2m_crops, BODY_DIM)?;
    let s2g_batch = plan.s2g.map(|m| CropBatch::new(m, &s2g_crops, BODY_DIM)).transpose()?;
    let s2d_batch = s2d.map(|m| CropBatch::new(m, &detail_crops, DETAIL_DIM)).transpose()?;
    let t2v_crops: Vec<&Crop> = plan.t2v_crops.iter().collect();
    let t2v_batch = plan.t2v.map(|m| CropBatch::new(m, &t2v_crops, 3)).transpose()?;
    let prepare_secs = started.elapsed().as_secs_f64();
    for i in (0..n_steps).rev() {
        if cancel.load(Ordering::Relaxed) {
            return Err(MocoError::Cancelled);
        }
        let ts = sched.model_timesteps[i];
        let tick = std::time::Instant::now();
        // Each crop's prediction goes into the assembly as it comes (T2M's, then
        // S2G's), so a long scene never holds them all.
        let mut body = Assembly::new(frames, BODY_DIM, &body_dims);
        t2m_batch.predict_each(&b_t, ts, &mut |k, p| {
            body.add(t2m_crops[k], &p);
            Ok(())
        })?;
        clock[0] += tick.elapsed().as_secs_f64();
        let tick = std::time::Instant::now();
        if let Some(batch) = &s2g_batch {
            batch.predict_each(&b_t, ts, &mut |k, p| {
                body.add(s2g_crops[k], &p);
                Ok(())
            })?;
        }
        clock[1] += tick.elapsed().as_secs_f64();
        b0 = body.finish();
        if let Some(pull) = pull {
            let t_max = t2m.model.config.diffusion_steps;
            pull.apply(
                &mut b0,
                retrieval_lambda(scene, ts, t_max, RETRIEVAL_AT_END),
                retrieval_lambda(scene, ts, t_max, RETRIEVAL_ROOT_AT_END),
            );
        }
        // x̂0 is an estimate of clean motion, so it has no business jerking from frame to
        // frame; taking that off at every step keeps the next steps from treating a
        // mid-noise estimate's wobble as signal and building on it. Per-dimension
        // normalisation is affine, so filtering normalised features is the same. The
        // path's root velocities are smoothed before L-BFGS, which must have the last word
        // on them for the root to stay on the path.
        // The ends are filtered too: the denoisers' first and last frames are their
        // noisiest, and kept they pop (feet sliding 20 cm in the first frame).
        lowpass_zero_lag_ends(
            &mut b0,
            BODY_DIM,
            0..BODY_DIM,
            scene.smoothing_hz(),
            FEATURE_FPS,
            Ends::Filtered,
        );
        let tick = std::time::Instant::now();
        steer_root(scene, plan, t2v_batch.as_ref(), &b_t, &mut b0, ts, frames)?;
        clock[2] += tick.elapsed().as_secs_f64();
        let tick = std::time::Instant::now();
        // The whole take's root in the world (paths where drawn, waypoints, standing
        // still where nothing says move) and the pose keys, on this step's x̂0.
        control.apply_step(&mut b0, &t2m.stats, &skeleton);
        if let (Some(k), Some((kb, _))) = (known, &kept_norm) {
            k.impose_body(&mut b0, kb, &t2m.stats);
        }
        clock[4] += tick.elapsed().as_secs_f64();
        let tick = std::time::Instant::now();
        if let Some(batch) = &s2d_batch {
            let mut details = Assembly::new(frames, DETAIL_DIM, &all_details);
            batch.predict_each(&d_t, ts, &mut |k, p| {
                details.add(detail_crops[k], &p);
                Ok(())
            })?;
            d0 = details.finish();
            if let (Some(k), Some((_, kd))) = (known, &kept_norm) {
                for ((x, kv), w) in d0.iter_mut().zip(kd).zip(&k.details_weight) {
                    *x = w * *x + (1.0 - w) * kv;
                }
            }
        }
        clock[3] += tick.elapsed().as_secs_f64();
        if s2d.is_some() {
            lowpass_zero_lag_ends(
                &mut d0,
                DETAIL_DIM,
                detail_layout::FINGERS,
                scene.smoothing_hz(),
                FEATURE_FPS,
                Ends::Filtered,
            );
        }
        match scene.sampler {
            Sampler::Full => {
                b_t = ancestral_step(scene, &sched, &b0, &b_t, i, frames, BODY_DIM, &mut rng)?;
                d_t = ancestral_step(scene, &sched, &d0, &d_t, i, frames, DETAIL_DIM, &mut rng)?;
            }
            // The last level's x̂0 is the result: the solver's final jump to σ = 0.
            Sampler::Dpmpp if i > 0 => {
                b_t = sched.dpmpp_2m_step(&b_t, &b0, prev_body.as_deref(), i);
                d_t = sched.dpmpp_2m_step(&d_t, &d0, prev_details.as_deref(), i);
                // Only what a second-order step will read (a long take's copies are
                // large).
                prev_body = (!body_first_order).then(|| b0.clone());
                prev_details = (!details_first_order).then(|| d0.clone());
            }
            Sampler::Dpmpp => {}
        }
        if let (Some(k), Some((kb, kd)), true) = (known, &kept_norm, i > 0) {
            let ab = sched.alphas_cumprod[i - 1];
            impose_noisy(&mut b_t, kb, &k.body_weight, ab, &mut known_rng);
            impose_noisy(&mut d_t, kd, &k.details_weight, ab, &mut known_rng);
        }
        if observer.wants_preview() {
            observer.preview(
                n_steps - i,
                n_steps,
                preview_motion(t2m, s2d, &b0, &d0, control.placement),
            );
        }
        observer.progress(n_steps - i, n_steps);
    }
    let finish_started = std::time::Instant::now();
    let loop_secs = (finish_started - started).as_secs_f64() - prepare_secs;
    // The noisy take and the solver's memory are done with; an hour's are a few hundred
    // MB, freed before the result is decoded and cleaned up.
    drop((b_t, d_t, prev_body, prev_details, kept_norm));
    let mut g = finish(scene, t2m, s2d, b0, d0, &control, frames, plan.resolved.clone())?;
    g.references = pull.map(|p| p.drawn.clone()).unwrap_or_default();
    let cleanup_secs = g.timings.iter().find(|(k, _)| *k == "cleanup").map_or(0.0, |t| t.1);
    g.timings = vec![
        ("t2m", clock[0]),
        ("s2g", clock[1]),
        ("t2v", clock[2]),
        ("s2d", clock[3]),
        ("root", clock[4]),
        ("encode", 0.0),
        ("retrieval", 0.0),
        ("prepare", prepare_secs),
        ("between", (loop_secs - clock.iter().sum::<f64>()).max(0.0)),
        ("cleanup", cleanup_secs),
        (
            "finish",
            (finish_started.elapsed().as_secs_f64() - cleanup_secs).max(0.0),
        ),
    ];
    Ok(g)
}

/// Trajectory crops: T2V's velocities (L-BFGS-guided) replace the root velocity dims
/// of x̂0 where a path is drawn.
fn steer_root(
    scene: &Scene,
    plan: &Plan,
    t2v_batch: Option<&CropBatch>,
    b_t: &[f32],
    b0: &mut [f32],
    ts: u32,
    frames: usize,
) -> Result<(), MocoError> {
    let (Some(t2v), Some(batch)) = (plan.t2v, t2v_batch) else {
        return Ok(());
    };
    let vel_x: Vec<f32> = (0..frames)
        .flat_map(|f| b_t[f * BODY_DIM + 1..f * BODY_DIM + 4].to_vec())
        .collect();
    let preds = batch.predict(&vel_x, ts)?;
    let mut num = vec![0.0f32; frames * 3];
    let mut den = vec![0.0f32; frames];
    for (c, p) in plan.traj_crops.iter().zip(preds) {
        let mut v = p.clone();
        t2v.stats.denormalize(&mut v);
        lowpass_zero_lag(&mut v, 3, 0..3, scene.smoothing_hz(), FEATURE_FPS);
        t2v.stats.normalize(&mut v);
        for (k, f) in (c.a..c.b).enumerate() {
            for d in 0..3 {
                num[f * 3 + d] += c.weight[k] * v[k * 3 + d];
            }
            den[f] += c.weight[k];
        }
    }
    for f in 0..frames {
        if den[f] > 1e-6 {
            for d in 0..3 {
                b0[f * BODY_DIM + 1 + d] = num[f * 3 + d] / den[f];
            }
        }
    }
    Ok(())
}

/// The full sampler's step from level `i` by the scene's step rule (fresh noise from
/// `rng`).
#[allow(clippy::too_many_arguments)]
fn ancestral_step(
    scene: &Scene,
    sched: &Schedule,
    x0: &[f32],
    xt: &[f32],
    i: usize,
    frames: usize,
    dim: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<f32>, MocoError> {
    let dev = Device::Cpu;
    let x0t = Tensor::from_vec(x0.to_vec(), (frames, dim), &dev)?;
    let noise = Tensor::from_vec(randn(frames * dim, rng), (frames, dim), &dev)?;
    let next = match scene.step_rule {
        StepRule::Ddpm => sched.ddpm_step(&x0t, &Tensor::from_vec(xt.to_vec(), (frames, dim), &dev)?, i, &noise)?,
        StepRule::Renoise => sched.renoise_step(&x0t, i, &noise)?,
    };
    Ok(next.flatten_all()?.to_vec1::<f32>()?)
}

/// A step's x̂0 (normalised) as a placed motion, for watching it form: decoded from a
/// copy, without the result's clean-up (planted feet, keys and targets are IK on the
/// whole take, too slow to run every step).
fn preview_motion(
    t2m: &Checkpoint,
    s2d: Option<&Checkpoint>,
    b0: &[f32],
    d0: &[f32],
    placement: crate::motion::features::Placement,
) -> Motion {
    let mut body = b0.to_vec();
    t2m.stats.denormalize(&mut body);
    let mut motion = decode_body(&body, FEATURE_FPS, placement);
    if let Some(s2d) = s2d {
        let mut details = d0.to_vec();
        s2d.stats.denormalize(&mut details);
        apply_details(&mut motion, &details);
    }
    motion
}

/// Denormalises x̂0 and decodes it into a placed motion.
#[allow(clippy::too_many_arguments)]
pub(super) fn finish(
    scene: &Scene,
    t2m: &Checkpoint,
    s2d: Option<&Checkpoint>,
    mut body: Vec<f32>,
    mut details: Vec<f32>,
    control: &Control,
    frames: usize,
    assignment: Assignment,
) -> Result<Generated, MocoError> {
    t2m.stats.denormalize(&mut body);
    let mut motion = decode_body(&body, FEATURE_FPS, control.placement);
    // Planted feet, keys and targets act on the skeleton's rotations; the features are
    // re-read from the result (with or without them) so metrics see what is exported.
    let skeleton = Skeleton::rest();
    let cleanup_started = std::time::Instant::now();
    if control.edits_result() {
        let cleanup = control.finish(&mut motion, &skeleton, &|i| scene.conditions[i].label(i))?;
        if let Some(r) = cleanup {
            tracing::debug!(
                "feet planted on {:?} frames, pelvis lowered ≤ {:.3} m",
                r.planted_frames,
                r.max_pelvis_drop_m
            );
        }
    }
    let cleanup_secs = cleanup_started.elapsed().as_secs_f64();
    body = encode_body_on_ground(&motion, &skeleton, Some(0.0)).0;
    match s2d {
        Some(s2d) => {
            s2d.stats.denormalize(&mut details);
            apply_details(&mut motion, &details);
        }
        None => details.clear(),
    }
    debug_assert_eq!(motion.frame_count(), frames);
    Ok(Generated {
        timings: vec![("cleanup", cleanup_secs)],
        motion,
        assignment,
        body,
        details,
        references: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
