//! `moco train --distill TEACHER`: a few-step student distilled from a trained denoiser.
//!
//! Progressive distillation (Salimans & Ho 2022) in one round of `substeps`: the
//! student's levels are the DPM-Solver++ grid of `steps` evaluations, the teacher's the
//! grid of `steps × substeps`, which holds the student's levels (both are evenly spaced
//! over the same training schedule). From x_t at a student level, the teacher runs its
//! `substeps` DPM-Solver++(2M) updates down to the next student level; the student's
//! target is the x̂0 that carries one first-order (DDIM) update from x_t to exactly that
//! point. At the lowest level the sampler's result is x̂0 itself, so the target there
//! is the teacher's final x̂0. The target stays an x̂0, so the student is a denoiser of
//! the teacher's kind and MOCO still composes its x̂0 per part at every step.
//! Classifier-free guidance is folded in: a conditional row's target comes from the
//! teacher's guided x̂0 (u + w·(c − u)), an unconditional row's (the CFG dropout
//! share, and speechless windows) from its unconditional one, so the sampler runs one
//! row per crop and DiffCollage's unconditional crops still have their model.

use std::path::Path;

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::loss::{collate, randn, velocity_mse, TensorBatch, ValShape};
use super::set::{Example, TrainSet};
use crate::model::checkpoint::{Checkpoint, DistillCard};
use crate::model::denoiser::{masked_mse, CondCache, Denoiser, ModelKind};
use crate::model::diffusion::Schedule;
use crate::model::ModelError;

/// The teacher's batch rows ([`Distiller::teacher_rows`]).
struct TeacherRows {
    /// Batch row of each teacher row.
    pick: Vec<u32>,
    pick_t: Tensor,
    cache: CondCache,
}

/// Validation windows of a distillation run (their inputs and targets are fixed, so
/// the teacher runs on them once).
const VAL_WINDOWS: usize = 64;

/// One batch with the student's inputs and targets.
struct Targets {
    x_t: Tensor,
    timesteps: Vec<u32>,
    mask: Tensor,
    cond: Tensor,
    keep: Tensor,
    target: Tensor,
}

/// The teacher, both step grids, and the fixed validation batches.
pub(super) struct Distiller {
    pub(super) teacher: Checkpoint,
    student: Schedule,
    fine: Schedule,
    substeps: usize,
    guidance: f64,
    pub(super) card: DistillCard,
    val: Vec<(f32, Targets)>,
    /// Extra weight on the root-motion dims' error in training (`--distill-root-weight`;
    /// `train` allows it above 0 for body models only).
    pub(super) root_weight: f64,
}

impl Distiller {
    /// Loads the teacher in `dir` and checks it is a `kind` denoiser.
    pub(super) fn load(
        dir: &Path,
        kind: ModelKind,
        steps: usize,
        substeps: usize,
        guidance: f64,
    ) -> Result<Distiller, ModelError> {
        let teacher = Checkpoint::load(dir, &Device::Cpu)?;
        if teacher.model.config.kind != kind {
            return Err(ModelError::file(
                &dir.join("config.json"),
                format!(
                    "a {} denoiser, but --model is {}: distil a teacher of the model trained",
                    teacher.model.config.kind.name(),
                    kind.name()
                ),
            ));
        }
        let full = Schedule::cosine(teacher.model.config.diffusion_steps);
        if steps == 0 || substeps == 0 || steps * substeps >= full.len() {
            return Err(ModelError::Invalid(format!(
                "--distill-steps {steps} × --distill-substeps {substeps} must be at least 1 and below the {} training levels",
                full.len()
            )));
        }
        let (student, fine) = (
            full.respaced_for_solver(steps),
            full.respaced_for_solver(steps * substeps),
        );
        // Level k of the student is level (k + 1)·substeps − 1 of the teacher.
        if (0..steps).any(|k| student.model_timesteps[k] != fine.model_timesteps[(k + 1) * substeps - 1]) {
            return Err(ModelError::Invalid(format!(
                "the {steps}-step grid {:?} is not inside the {}-step one {:?}",
                student.model_timesteps,
                steps * substeps,
                fine.model_timesteps
            )));
        }
        let card = DistillCard {
            teacher: dir.display().to_string(),
            teacher_trained_steps: teacher.meta.trained_steps,
            method: format!(
                "progressive distillation, one round: one first-order step of the student matches {substeps} DPM-Solver++(2M) steps of the teacher; guidance folded in"
            ),
            sampler: "dpmpp".into(),
            sampler_steps: steps,
            teacher_steps: steps * substeps,
            guidance_folded: Some(guidance as f32),
        };
        Ok(Distiller {
            teacher,
            student,
            fine,
            substeps,
            guidance,
            card,
            val: Vec::new(),
            root_weight: 0.0,
        })
    }

    /// The student's levels (what training draws a level from).
    pub(super) fn student_grid(&self) -> &Schedule {
        &self.student
    }

    /// The teacher's rows for `batch`: each row once, and once more without its
    /// condition where it keeps one (for the guidance), with what of the teacher's
    /// forward depends on the condition alone, made once for all its substeps.
    fn teacher_rows(&self, batch: &TensorBatch, keep: &[f32]) -> Result<TeacherRows, ModelError> {
        let dev = batch.x0.device();
        let mut pick: Vec<u32> = Vec::new();
        let mut row_keep: Vec<f32> = Vec::new();
        for (r, &k) in keep.iter().enumerate() {
            pick.push(r as u32);
            row_keep.push(k);
            if k > 0.5 {
                pick.push(r as u32);
                row_keep.push(0.0);
            }
        }
        let pick_t = Tensor::from_vec(pick.clone(), pick.len(), dev)?;
        let mask = batch.mask.index_select(&pick_t, 0)?;
        let cond = batch.cond.index_select(&pick_t, 0)?;
        let keep_t = Tensor::from_vec(row_keep, pick.len(), dev)?;
        let cache = self.teacher.model.prepare_tensor(&cond, &mask, &keep_t)?;
        Ok(TeacherRows { pick, pick_t, cache })
    }

    /// The teacher's x̂0 for rows `x` (`rows × frames·dim`) at teacher levels `idx`:
    /// guided where the row keeps its condition, unconditional where not.
    fn teacher_x0(
        &self,
        x: &[Vec<f32>],
        idx: &[usize],
        batch: &TensorBatch,
        keep: &[f32],
        rows: &TeacherRows,
    ) -> Result<Vec<Vec<f32>>, ModelError> {
        let (b, t, d) = batch.x0.dims3()?;
        let dev = batch.x0.device();
        let xs = Tensor::from_vec(x.concat(), (b, t, d), dev)?.index_select(&rows.pick_t, 0)?;
        let n = rows.pick.len();
        let ts: Vec<u32> = rows
            .pick
            .iter()
            .map(|&r| self.fine.model_timesteps[idx[r as usize]])
            .collect();
        let pred = self.teacher.model.forward_prepared(&xs, &ts, &rows.cache, false)?;
        let pred = pred.reshape((n, t * d))?.to_vec2::<f32>()?;
        let w = self.guidance as f32;
        let mut out = Vec::with_capacity(b);
        let mut row = 0;
        for &k in keep {
            if k > 0.5 {
                let (c, u) = (&pred[row], &pred[row + 1]);
                out.push(c.iter().zip(u).map(|(c, u)| u + w * (c - u)).collect());
                row += 2;
            } else {
                out.push(pred[row].clone());
                row += 1;
            }
        }
        Ok(out)
    }

    /// Noises `batch` to student levels `ks` and runs the teacher from there: the
    /// student's inputs and the x̂0 it should predict.
    fn targets(&self, batch: &TensorBatch, ks: &[usize], noise: &Tensor) -> Result<Targets, ModelError> {
        let m = self.substeps;
        let top: Vec<usize> = ks.iter().map(|&k| (k + 1) * m - 1).collect();
        let x_t = self.fine.q_sample(&batch.x0, &top, noise)?;
        let (b, t, d) = x_t.dims3()?;
        let start = x_t.reshape((b, t * d))?.to_vec2::<f32>()?;
        let keep = batch.keep.to_vec1::<f32>()?;
        let mut x = start.clone();
        let mut prev: Vec<Option<Vec<f32>>> = vec![None; b];
        let rows = self.teacher_rows(batch, &keep)?;
        for j in 0..m {
            let idx: Vec<usize> = top.iter().map(|&l| l - j).collect();
            let x0 = self.teacher_x0(&x, &idx, batch, &keep, &rows)?;
            for (r, x0) in x0.into_iter().enumerate() {
                // A fresh multistep per segment: the first update is first order.
                if idx[r] > 0 {
                    x[r] = self.fine.dpmpp_2m_step(&x[r], &x0, prev[r].as_deref(), idx[r]);
                }
                prev[r] = Some(x0);
            }
        }
        let at = |k: usize| {
            let ab = self.student.alphas_cumprod[k];
            (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32)
        };
        let mut target = Vec::with_capacity(b * t * d);
        for r in 0..b {
            let k = ks[r];
            if k == 0 {
                target.extend(prev[r].take().unwrap_or_default());
                continue;
            }
            // x' = (σ'/σ)·x_t + (α' − α·σ'/σ)·x̃, solved for x̃.
            let ((a, s), (a1, s1)) = (at(k), at(k - 1));
            let (cx, cd) = (s1 / s, a1 - a * s1 / s);
            target.extend(x[r].iter().zip(&start[r]).map(|(x1, x0)| (x1 - cx * x0) / cd));
        }
        Ok(Targets {
            x_t,
            timesteps: ks.iter().map(|&k| self.student.model_timesteps[k]).collect(),
            mask: batch.mask.clone(),
            cond: batch.cond.clone(),
            keep: batch.keep.clone(),
            target: Tensor::from_vec(target, (b, t, d), batch.x0.device())?,
        })
    }

    /// The distillation loss of a batch at student levels `ks` (indices of the
    /// student's grid): the plain x̂0 error against the teacher's target and, when
    /// `velocity_weight > 0`, the velocity term, as [`super::loss::diffusion_loss`].
    pub(super) fn loss(
        &self,
        model: &Denoiser,
        batch: &TensorBatch,
        ks: &[usize],
        rng: &mut ChaCha8Rng,
        velocity_weight: f64,
    ) -> Result<(Tensor, Option<Tensor>), ModelError> {
        let noise = randn(batch.x0.dims(), rng, batch.x0.device())?;
        let tg = self.targets(batch, ks, &noise)?;
        let (plain, velocity, root) = student_loss(model, &tg, true, velocity_weight, self.root_weight > 0.0)?;
        Ok((with_root(plain, root, self.root_weight)?, velocity))
    }

    /// [`Distiller::loss`] and its gradients through the blocks' hand-written backward
    /// ([`super::fused_step::grads_of`]); `None` for a model it does not cover.
    pub(super) fn fused_loss(
        &self,
        model: &Denoiser,
        batch: &TensorBatch,
        ks: &[usize],
        rng: &mut ChaCha8Rng,
        velocity_weight: f64,
    ) -> Result<Option<super::fused_step::StepGrads>, ModelError> {
        if model.block_parameters().is_none() {
            return Ok(None);
        }
        let noise = randn(batch.x0.dims(), rng, batch.x0.device())?;
        let tg = self.targets(batch, ks, &noise)?;
        let input = super::fused_step::StepInput {
            x_t: &tg.x_t,
            timesteps: &tg.timesteps,
            cond: &tg.cond,
            mask: &tg.mask,
            keep: &tg.keep,
        };
        let root_weight = self.root_weight;
        let out = super::fused_step::grads_of(model, &input, rand::RngCore::next_u32(rng), |pred| {
            let (plain, velocity, root) = losses_of(pred, &tg, velocity_weight, root_weight > 0.0)?;
            let plain = with_root(plain, root, root_weight)?;
            let total = match &velocity {
                Some(v) => (&plain + (v * velocity_weight)?)?,
                None => plain.clone(),
            };
            Ok((total, (plain, velocity)))
        })?;
        Ok(out.map(|((plain, velocity), grads)| super::fused_step::StepGrads { plain, velocity, grads }))
    }

    /// Fixes the validation batches (up to 64 windows at levels cycling through the
    /// grid, seed 1234, with and without the condition) and their teacher targets.
    pub(super) fn prepare_validation(
        &mut self,
        set: &TrainSet,
        shape: &ValShape,
        dev: &Device,
    ) -> Result<(), ModelError> {
        let mut rng = ChaCha8Rng::seed_from_u64(1234);
        let n = set.len().min(VAL_WINDOWS);
        let mut val = Vec::new();
        for keep in [1.0f32, 0.0] {
            for chunk in (0..n).collect::<Vec<_>>().chunks(shape.batch) {
                let examples: Vec<Example> = chunk
                    .iter()
                    .map(|&i| set.example(i * set.len() / n, shape.max_frames, &mut rng))
                    .collect();
                let batch = collate(
                    &examples,
                    shape.input_dim,
                    shape.cond_dim,
                    shape.token,
                    &vec![keep; chunk.len()],
                    dev,
                )?;
                let ks: Vec<usize> = chunk.iter().map(|&i| i % self.student.len()).collect();
                let noise = randn(batch.x0.dims(), &mut rng, dev)?;
                val.push((keep, self.targets(&batch, &ks, &noise)?));
            }
        }
        self.val = val;
        Ok(())
    }

    /// The validation losses with the condition and with the null condition.
    pub(super) fn validate(&self, model: &Denoiser) -> Result<(f64, f64), ModelError> {
        let mut sums = [(0.0f64, 0usize); 2];
        for (keep, tg) in &self.val {
            let (loss, _, _) = student_loss(model, tg, false, 0.0, false)?;
            let rows = tg.timesteps.len();
            let s = &mut sums[usize::from(*keep < 0.5)];
            s.0 += loss.to_scalar::<f32>()? as f64 * rows as f64;
            s.1 += rows;
        }
        let mean = |(total, n): (f64, usize)| total / n.max(1) as f64;
        Ok((mean(sums[0]), mean(sums[1])))
    }
}

/// The plain x̂0 error, the velocity term (when weighted) and the error of the root-motion
/// dims alone (when `root`: a body model's root velocity is 3 of its 205 dims, so the
/// plain loss barely sees a student that walks where its teacher stands).
fn student_loss(
    model: &Denoiser,
    tg: &Targets,
    train: bool,
    velocity_weight: f64,
    root: bool,
) -> Result<(Tensor, Option<Tensor>, Option<Tensor>), ModelError> {
    let pred = model.predict(&tg.x_t, &tg.timesteps, &tg.mask, &tg.cond, &tg.keep, train)?;
    Ok(losses_of(&pred, tg, velocity_weight, root)?)
}

/// The plain loss with the root-motion term's share added (when there is one).
fn with_root(plain: Tensor, root: Option<Tensor>, weight: f64) -> candle_core::Result<Tensor> {
    match root {
        Some(r) => plain + (r * weight)?,
        None => Ok(plain),
    }
}

/// [`student_loss`]'s three terms for the student's prediction `pred`.
fn losses_of(
    pred: &Tensor,
    tg: &Targets,
    velocity_weight: f64,
    root: bool,
) -> candle_core::Result<(Tensor, Option<Tensor>, Option<Tensor>)> {
    let plain = masked_mse(pred, &tg.target, &tg.mask)?;
    let velocity = if velocity_weight > 0.0 {
        Some(velocity_mse(pred, &tg.target, &tg.mask)?)
    } else {
        None
    };
    let dims = crate::motion::features::body_layout::ROOT_MOTION;
    let root = if root {
        let part = |x: &Tensor| x.narrow(2, dims.start, dims.len());
        Some(masked_mse(&part(pred)?, &part(&tg.target)?, &tg.mask)?)
    } else {
        None
    };
    Ok((plain, velocity, root))
}
