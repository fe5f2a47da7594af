//! The step loop (eq. 9, 10, 13): one pass of the decoupled MOCO sampler over a planned
//! scene. At every denoising step each crop's denoiser predicts x̂0 from the same noisy
//! body b_t; predictions are assembled per body part with the timeline's masks
//! (cross-fades or DiffCollage at seams), trajectory crops replace the root velocity
//! with T2V's L-BFGS-guided prediction, and the assembled x̂0 is stepped to t−1. All
//! crops of one denoiser go through one batched forward pass (chunks of at most
//! [`super::crops::MAX_CROPS_PER_FORWARD`] crops in a long scene), conditional and
//! unconditional rows together (CFG). It takes a [`Plan`] (and, in-painting, the
//! [`Known`] take) and hands the last x̂0 to Finish ([`super::finish`]) as an
//! [`Estimate`]; it calls no other stage.

use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::crops::{Assembly, Crop, CropBatch};
use super::plan::Plan;
use super::retrieval::{retrieval_lambda, Pull, RETRIEVAL_AT_END, RETRIEVAL_ROOT_AT_END};
use super::scene::{Sampler, Scene, StepRule};
use super::timeline::BODY_PARTS;
use super::MocoError;
use crate::body::Skeleton;
use crate::model::checkpoint::Checkpoint;
use crate::model::diffusion::Schedule;
use crate::motion::features::{
    apply_details, body_part_dims, decode_body, detail_layout, BODY_DIM, DETAIL_DIM, FEATURE_FPS,
};
use crate::motion::filter::{lowpass_zero_lag, lowpass_zero_lag_ends, Ends};
use crate::motion::Motion;

/// What the step loop hands to Finish: the last step's x̂0 (normalised as the
/// denoisers see it) and the loop's seconds per part.
pub(super) struct Estimate {
    /// x̂0 of the body, `frames × 205`.
    pub(super) body: Vec<f32>,
    /// x̂0 of the details, `frames × 286` (zeros without S2D).
    pub(super) details: Vec<f32>,
    /// `t2m`, `s2g`, `t2v`, `s2d`, `root`, `encode`, `retrieval`, `prepare`, `between`
    /// (see [`super::finish::Generated::timings`]; encoding and retrieval are the
    /// pass's, outside the loop).
    pub(super) timings: Vec<(&'static str, f64)>,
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

impl<'a> Offset<'a> {
    /// Steps `offset + 1 ..` of `total`, previews passed on.
    pub(crate) fn new(inner: &'a mut dyn Observer, offset: usize, total: usize) -> Offset<'a> {
        Offset {
            inner,
            offset,
            total,
            previews: true,
        }
    }

    /// The same without previews (a pass whose frames are not the take's).
    pub(crate) fn without_previews(mut self) -> Offset<'a> {
        self.previews = false;
        self
    }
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
    /// The kept take's body and details normalised as the denoisers see them.
    fn normalised(&self, t2m: &Checkpoint, s2d: Option<&Checkpoint>) -> (Vec<f32>, Vec<f32>) {
        let mut b = self.body.clone();
        t2m.stats.normalize(&mut b);
        let mut d = self.details.clone();
        if let Some(s2d) = s2d {
            s2d.stats.normalize(&mut d);
        }
        (b, d)
    }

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

/// The denoising loop: at every level each denoiser predicts x̂0 for its crops, the
/// predictions are assembled per part, the trajectory and the world controls act on
/// the assembled x̂0, and the chosen sampler steps to the next level.
#[allow(clippy::too_many_arguments)]
pub(super) fn sample(
    scene: &Scene,
    plan: &Plan,
    pull: Option<&Pull>,
    known: Option<&Known>,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Estimate, MocoError> {
    let started = std::time::Instant::now();
    let frames = scene.frames();
    let (t2m, s2d, control, sched) = (plan.t2m, plan.s2d, &plan.control, &plan.schedule);
    let skeleton = Skeleton::rest();
    let mut rng = ChaCha8Rng::seed_from_u64(scene.seed);
    let n_steps = sched.len();
    let mut b_t = randn(frames * BODY_DIM, &mut rng);
    let mut d_t = randn(frames * DETAIL_DIM, &mut rng);
    // In-painting: the kept take, normalised as the denoisers see it, and its own noise.
    let mut known_rng = ChaCha8Rng::seed_from_u64(scene.seed ^ 0x1a9a_17ed);
    let kept_norm = known.map(|k| k.normalised(t2m, s2d));
    if let (Some(k), Some((kb, kd))) = (known, &kept_norm) {
        let ab = sched.alphas_cumprod[n_steps - 1];
        impose_noisy(&mut b_t, kb, &k.body_weight, ab, &mut known_rng);
        impose_noisy(&mut d_t, kd, &k.details_weight, ab, &mut known_rng);
    }
    let mut clock = [0.0f64; 5];
    let mut b0 = vec![0.0f32; frames * BODY_DIM];
    let mut d0 = vec![0.0f32; frames * DETAIL_DIM];
    let mut solver = Solver::new(t2m, plan);
    let denoisers = Denoisers::new(t2m, plan)?;
    let prepare_secs = started.elapsed().as_secs_f64();
    for i in (0..n_steps).rev() {
        if cancel.load(Ordering::Relaxed) {
            return Err(MocoError::Cancelled);
        }
        let ts = sched.model_timesteps[i];
        b0 = denoisers.body_x0(&b_t, ts, frames, &mut clock)?;
        if let Some(pull) = pull {
            let t_max = t2m.model.config.diffusion_steps;
            pull.apply(
                &mut b0,
                retrieval_lambda(scene, ts, t_max, RETRIEVAL_AT_END),
                retrieval_lambda(scene, ts, t_max, RETRIEVAL_ROOT_AT_END),
            );
        }
        smooth_body(scene, &mut b0);
        let tick = std::time::Instant::now();
        steer_root(scene, plan, denoisers.t2v.as_ref(), &b_t, &mut b0, ts, frames)?;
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
        if let Some(mut details) = denoisers.details_x0(&d_t, ts, frames)? {
            if let (Some(k), Some((_, kd))) = (known, &kept_norm) {
                for ((x, kv), w) in details.iter_mut().zip(kd).zip(&k.details_weight) {
                    *x = w * *x + (1.0 - w) * kv;
                }
            }
            d0 = details;
        }
        clock[3] += tick.elapsed().as_secs_f64();
        if s2d.is_some() {
            smooth_fingers(scene, &mut d0);
        }
        solver.step(scene, sched, i, (&b0, &d0), (&mut b_t, &mut d_t), &mut rng)?;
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
    let loop_secs = started.elapsed().as_secs_f64() - prepare_secs;
    // The noisy take and the solver's memory are done with; an hour's are a few hundred
    // MB, freed before the result is decoded and cleaned up.
    drop((b_t, d_t, solver, kept_norm));
    Ok(Estimate {
        body: b0,
        details: d0,
        timings: vec![
            ("t2m", clock[0]),
            ("s2g", clock[1]),
            ("t2v", clock[2]),
            ("s2d", clock[3]),
            ("root", clock[4]),
            ("encode", 0.0),
            ("retrieval", 0.0),
            ("prepare", prepare_secs),
            ("between", (loop_secs - clock.iter().sum::<f64>()).max(0.0)),
        ],
    })
}

/// Each denoiser's crops and batched rows for a pass (their conditions' projections
/// made once for every step).
struct Denoisers<'a> {
    t2m_crops: Vec<&'a Crop>,
    s2g_crops: Vec<&'a Crop>,
    detail_crops: Vec<&'a Crop>,
    t2m: CropBatch<'a>,
    s2g: Option<CropBatch<'a>>,
    s2d: Option<CropBatch<'a>>,
    t2v: Option<CropBatch<'a>>,
    body_dims: Vec<Vec<usize>>,
    all_details: Vec<Vec<usize>>,
}

impl<'a> Denoisers<'a> {
    fn new(t2m: &'a Checkpoint, plan: &'a Plan) -> Result<Denoisers<'a>, MocoError> {
        let t2m_crops: Vec<&Crop> = plan.t2m_crops.iter().collect();
        let s2g_crops: Vec<&Crop> = plan.s2g_crops.iter().collect();
        let detail_crops: Vec<&Crop> = plan.detail_crops.iter().collect();
        let t2v_crops: Vec<&Crop> = plan.t2v_crops.iter().collect();
        Ok(Denoisers {
            t2m: CropBatch::new(t2m, &t2m_crops, BODY_DIM)?,
            s2g: plan.s2g.map(|m| CropBatch::new(m, &s2g_crops, BODY_DIM)).transpose()?,
            s2d: plan
                .s2d
                .map(|m| CropBatch::new(m, &detail_crops, DETAIL_DIM))
                .transpose()?,
            t2v: plan.t2v.map(|m| CropBatch::new(m, &t2v_crops, 3)).transpose()?,
            t2m_crops,
            s2g_crops,
            detail_crops,
            body_dims: BODY_PARTS.iter().map(|&p| body_part_dims(p)).collect(),
            all_details: vec![(0..DETAIL_DIM).collect()],
        })
    }

    /// The body's x̂0 at model timestep `ts`: T2M's crops, then S2G's, assembled per
    /// part (seconds into `clock[0]` and `clock[1]`).
    fn body_x0(&self, b_t: &[f32], ts: u32, frames: usize, clock: &mut [f64; 5]) -> Result<Vec<f32>, MocoError> {
        let tick = std::time::Instant::now();
        // Each crop's prediction goes into the assembly as it comes (T2M's, then
        // S2G's), so a long scene never holds them all.
        let mut body = Assembly::new(frames, BODY_DIM, &self.body_dims);
        self.t2m.predict_each(b_t, ts, &mut |k, p| {
            body.add(self.t2m_crops[k], &p);
            Ok(())
        })?;
        clock[0] += tick.elapsed().as_secs_f64();
        let tick = std::time::Instant::now();
        if let Some(batch) = &self.s2g {
            batch.predict_each(b_t, ts, &mut |k, p| {
                body.add(self.s2g_crops[k], &p);
                Ok(())
            })?;
        }
        clock[1] += tick.elapsed().as_secs_f64();
        Ok(body.finish())
    }

    /// The details' x̂0 from S2D's crops (None without S2D).
    fn details_x0(&self, d_t: &[f32], ts: u32, frames: usize) -> Result<Option<Vec<f32>>, MocoError> {
        let Some(batch) = &self.s2d else {
            return Ok(None);
        };
        let mut details = Assembly::new(frames, DETAIL_DIM, &self.all_details);
        batch.predict_each(d_t, ts, &mut |k, p| {
            details.add(self.detail_crops[k], &p);
            Ok(())
        })?;
        Ok(Some(details.finish()))
    }
}

/// The body's x̂0 low-passed.
fn smooth_body(scene: &Scene, b0: &mut [f32]) {
    // x̂0 is an estimate of clean motion, so it has no business jerking from frame to
    // frame; taking that off at every step keeps the next steps from treating a
    // mid-noise estimate's wobble as signal and building on it. Per-dimension
    // normalisation is affine, so filtering normalised features is the same. The
    // path's root velocities are smoothed before L-BFGS, which must have the last word
    // on them for the root to stay on the path.
    // The ends are filtered too: the denoisers' first and last frames are their
    // noisiest, and kept they pop (feet sliding 20 cm in the first frame).
    lowpass_zero_lag_ends(
        b0,
        BODY_DIM,
        0..BODY_DIM,
        scene.smoothing_hz(),
        FEATURE_FPS,
        Ends::Filtered,
    );
}

/// The fingers' x̂0 low-passed (as the body's, [`smooth_body`]).
fn smooth_fingers(scene: &Scene, d0: &mut [f32]) {
    lowpass_zero_lag_ends(
        d0,
        DETAIL_DIM,
        detail_layout::FINGERS,
        scene.smoothing_hz(),
        FEATURE_FPS,
        Ends::Filtered,
    );
}

/// The chosen sampler's step from one level to the next, with the multistep solver's
/// memory: the previous level's composed x̂0 (none for what is stepped first-order).
struct Solver {
    prev_body: Option<Vec<f32>>,
    prev_details: Option<Vec<f32>>,
    body_first_order: bool,
    details_first_order: bool,
}

impl Solver {
    fn new(t2m: &Checkpoint, plan: &Plan) -> Solver {
        // A distilled student is trained for first-order steps: no multistep memory for
        // the features it predicts (the body's T2M and S2G, the details' S2D).
        let distilled = |c: Option<&Checkpoint>| c.is_some_and(|c| c.meta.distilled.is_some());
        Solver {
            prev_body: None,
            prev_details: None,
            body_first_order: distilled(Some(t2m)) || distilled(plan.s2g),
            details_first_order: distilled(plan.s2d),
        }
    }

    /// x_t of body and details stepped from level `i` by x̂0 `(b0, d0)`.
    fn step(
        &mut self,
        scene: &Scene,
        sched: &Schedule,
        i: usize,
        (b0, d0): (&[f32], &[f32]),
        (b_t, d_t): (&mut Vec<f32>, &mut Vec<f32>),
        rng: &mut ChaCha8Rng,
    ) -> Result<(), MocoError> {
        let frames = b0.len() / BODY_DIM;
        match scene.sampler {
            Sampler::Full => {
                *b_t = ancestral_step(scene, sched, b0, b_t, i, frames, BODY_DIM, rng)?;
                *d_t = ancestral_step(scene, sched, d0, d_t, i, frames, DETAIL_DIM, rng)?;
            }
            // The last level's x̂0 is the result: the solver's final jump to σ = 0.
            Sampler::Dpmpp if i > 0 => {
                *b_t = sched.dpmpp_2m_step(b_t, b0, self.prev_body.as_deref(), i);
                *d_t = sched.dpmpp_2m_step(d_t, d0, self.prev_details.as_deref(), i);
                // Only what a second-order step will read (a long take's copies are
                // large).
                self.prev_body = (!self.body_first_order).then(|| b0.to_vec());
                self.prev_details = (!self.details_first_order).then(|| d0.to_vec());
            }
            Sampler::Dpmpp => {}
        }
        Ok(())
    }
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
