//! Batches on the device, the diffusion loss (x̂0 MSE plus the velocity term) and the
//! validation loss at fixed noise.

use std::path::Path;

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::args::default_sources;
use super::set::{dims_of, Example, TrainSet};
use crate::model::denoiser::{masked_mse, Denoiser};
use crate::model::diffusion::Schedule;
use crate::model::ModelError;
use crate::motion::stats::FeatureStats;

/// A padded batch on the device.
pub struct TensorBatch {
    pub x0: Tensor,
    pub cond: Tensor,
    pub mask: Tensor,
    pub keep: Tensor,
    /// Per-example weights over the feature dims `(B × D)`, when some example's source
    /// drives only part of the body (an upper-body capture); None: every dim counts.
    pub dims: Option<Tensor>,
}

pub(super) fn collate(
    examples: &[Example],
    input_dim: usize,
    cond_dim: usize,
    token_cond: bool,
    keep: &[f32],
    dev: &Device,
) -> candle_core::Result<TensorBatch> {
    let b = examples.len();
    let t = examples.iter().map(|e| e.len).max().unwrap_or(1);
    let mut x = vec![0.0f32; b * t * input_dim];
    let mut mask = vec![0.0f32; b * t];
    let mut cond = vec![0.0f32; if token_cond { b * cond_dim } else { b * t * cond_dim }];
    for (i, e) in examples.iter().enumerate() {
        x[i * t * input_dim..i * t * input_dim + e.len * input_dim].copy_from_slice(&e.x0);
        mask[i * t..i * t + e.len].fill(1.0);
        if token_cond {
            cond[i * cond_dim..(i + 1) * cond_dim].copy_from_slice(&e.cond);
        } else {
            cond[i * t * cond_dim..i * t * cond_dim + e.len * cond_dim].copy_from_slice(&e.cond);
        }
    }
    let cond = if token_cond {
        Tensor::from_vec(cond, (b, cond_dim), dev)?
    } else {
        Tensor::from_vec(cond, (b, t, cond_dim), dev)?
    };
    let dims = match examples.iter().any(|e| e.dims.is_some()) {
        true => {
            let w: Vec<f32> = examples
                .iter()
                .flat_map(|e| match &e.dims {
                    Some(d) => d.clone(),
                    None => vec![1.0; input_dim],
                })
                .collect();
            Some(Tensor::from_vec(w, (b, input_dim), dev)?)
        }
        false => None,
    };
    Ok(TensorBatch {
        x0: Tensor::from_vec(x, (b, t, input_dim), dev)?,
        cond,
        mask: Tensor::from_vec(mask, (b, t), dev)?,
        keep: Tensor::from_vec(keep.to_vec(), b, dev)?,
        dims,
    })
}

/// [`masked_mse`] with per-example dim weights `(B × D)`: the mean squared error over
/// the real frames and the dims each example's source drives.
pub(super) fn weighted_mse(
    pred: &Tensor,
    target: &Tensor,
    frame_mask: &Tensor,
    dims: Option<&Tensor>,
) -> candle_core::Result<Tensor> {
    let Some(w) = dims else {
        return masked_mse(pred, target, frame_mask);
    };
    let err = (pred - target)?
        .sqr()?
        .broadcast_mul(&w.unsqueeze(1)?)?
        .sum(candle_core::D::Minus1)?;
    let m = frame_mask.to_dtype(candle_core::DType::F32)?;
    let total = (&err * &m)?.sum_all()?;
    let count = m.broadcast_mul(&w.sum_keepdim(1)?)?.sum_all()?.to_scalar::<f32>()? as f64;
    total / count.max(1.0)
}

/// The plain x̂0 loss of a batch (its frame mask and dim weights).
pub(super) fn batch_mse(pred: &Tensor, batch: &TensorBatch) -> candle_core::Result<Tensor> {
    weighted_mse(pred, &batch.x0, &batch.mask, batch.dims.as_ref())
}

/// Frame-to-frame differences along time (`batch × frames × …` → one frame fewer).
fn frame_diff(x: &Tensor) -> candle_core::Result<Tensor> {
    let n = x.dim(1)?;
    x.narrow(1, 1, n - 1)? - x.narrow(1, 0, n - 1)?
}

/// Per pair of neighbouring frames, 1 where both are real (`batch × frames` mask →
/// one frame fewer).
fn pair_mask(frame_mask: &Tensor) -> candle_core::Result<Tensor> {
    let m = frame_mask.to_dtype(candle_core::DType::F32)?;
    let n = m.dim(1)?;
    m.narrow(1, 1, n - 1)? * m.narrow(1, 0, n - 1)?
}

/// The velocity loss of a batch (its frame mask and dim weights).
pub(super) fn batch_velocity_mse(pred: &Tensor, batch: &TensorBatch) -> candle_core::Result<Tensor> {
    let n = pred.dim(1)?;
    if n < 2 {
        return pred.zeros_like()?.sum_all();
    }
    weighted_mse(
        &frame_diff(pred)?,
        &frame_diff(&batch.x0)?,
        &pair_mask(&batch.mask)?,
        batch.dims.as_ref(),
    )
}

/// Body-feature dims of the left and right wrists' positions (SMPL joints 20 and 21,
/// relative to the pelvis's floor point: see `motion::features`).
const WRIST_DIMS: std::ops::Range<usize> = 193..199;

/// The wrists' speed term of the loss (`TrainArgs::wrist_speed_loss`): per frame pair,
/// the squared difference of x̂0's and the target's wrist speeds in m/s, over pairs of
/// real frames.
pub struct WristSpeed {
    pub(super) weight: f64,
    /// Per wrist dim, its normalisation's standard deviation times the frame rate: a
    /// normalised frame difference times this is metres per second.
    scale: Tensor,
}

impl WristSpeed {
    /// `None` when off or for models whose features are not the body's.
    pub(super) fn new(weight: f64, stats: &FeatureStats, dev: &Device) -> candle_core::Result<Option<WristSpeed>> {
        if weight <= 0.0 || stats.std.len() != crate::motion::features::BODY_DIM {
            return Ok(None);
        }
        let fps = crate::motion::features::FEATURE_FPS;
        let scale: Vec<f32> = WRIST_DIMS.map(|d| stats.std[d] * fps).collect();
        Ok(Some(WristSpeed {
            weight,
            scale: Tensor::from_vec(scale, (1, 1, WRIST_DIMS.len()), dev)?,
        }))
    }

    /// The term's value (unweighted) for `pred` against the batch's targets.
    pub(super) fn loss(&self, pred: &Tensor, batch: &TensorBatch) -> candle_core::Result<Tensor> {
        let n = pred.dim(1)?;
        if n < 2 {
            return pred.zeros_like()?.sum_all();
        }
        let speeds = |x: &Tensor| -> candle_core::Result<Tensor> {
            let w = x.narrow(2, WRIST_DIMS.start, WRIST_DIMS.len())?;
            let d = frame_diff(&w)?.broadcast_mul(&self.scale)?;
            let sq = d.sqr()?;
            let left = sq.narrow(2, 0, 3)?.sum_keepdim(2)?;
            let right = sq.narrow(2, 3, 3)?.sum_keepdim(2)?;
            // The small floor keeps the root's gradient finite for a still wrist.
            Tensor::cat(&[left, right], 2)?.affine(1.0, 1e-6)?.sqrt()
        };
        let err = (speeds(pred)? - speeds(&batch.x0)?)?
            .sqr()?
            .sum(candle_core::D::Minus1)?;
        let pairs = pair_mask(&batch.mask)?;
        let count = pairs.sum_all()?.to_scalar::<f32>()? as f64 * 2.0;
        (&err * &pairs)?.sum_all()? / count.max(1.0)
    }
}

pub(super) fn randn(shape: &[usize], rng: &mut ChaCha8Rng, dev: &Device) -> candle_core::Result<Tensor> {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_vec(v, shape, dev)
}

/// One diffusion training loss: noise a batch at random levels and score x̂0. Returns
/// the plain x̂0 loss and, when `velocity_weight > 0`, the velocity loss (both masked
/// means per feature); the caller optimises `plain + velocity_weight · velocity`.
pub(super) fn diffusion_loss(
    model: &Denoiser,
    sched: &Schedule,
    batch: &TensorBatch,
    ts: &[usize],
    rng: &mut ChaCha8Rng,
    train: bool,
    velocity_weight: f64,
) -> candle_core::Result<(Tensor, Option<Tensor>)> {
    diffusion_loss_with(model, sched, batch, ts, rng, train, velocity_weight, None).map(|(p, v, _)| (p, v))
}

/// [`diffusion_loss`] with the wrists' speed term, when given: (plain, velocity, the
/// speed term weighted).
#[allow(clippy::too_many_arguments)]
pub(super) fn diffusion_loss_with(
    model: &Denoiser,
    sched: &Schedule,
    batch: &TensorBatch,
    ts: &[usize],
    rng: &mut ChaCha8Rng,
    train: bool,
    velocity_weight: f64,
    wrist_speed: Option<&WristSpeed>,
) -> candle_core::Result<(Tensor, Option<Tensor>, Option<Tensor>)> {
    let noise = randn(batch.x0.dims(), rng, batch.x0.device())?;
    let x_t = sched.q_sample(&batch.x0, ts, &noise)?;
    let timesteps: Vec<u32> = ts.iter().map(|&t| t as u32).collect();
    let pred = model.predict(&x_t, &timesteps, &batch.mask, &batch.cond, &batch.keep, train)?;
    let plain = batch_mse(&pred, batch)?;
    let speed = wrist_speed
        .map(|w| w.loss(&pred, batch)?.affine(w.weight, 0.0))
        .transpose()?;
    if velocity_weight <= 0.0 {
        return Ok((plain, None, speed));
    }
    Ok((plain, Some(batch_velocity_mse(&pred, batch)?), speed))
}

/// Squared error of the frame-to-frame differences of `pred` and `target`
/// (`batch × frames × dim`), over pairs of frames that are both real.
pub(super) fn velocity_mse(pred: &Tensor, target: &Tensor, frame_mask: &Tensor) -> candle_core::Result<Tensor> {
    let n = pred.dim(1)?;
    if n < 2 {
        return pred.zeros_like()?.sum_all();
    }
    masked_mse(&frame_diff(pred)?, &frame_diff(target)?, &pair_mask(frame_mask)?)
}

/// The validation loss a training run reports (up to 256 held-out windows of the
/// default sources, fixed noise levels and noise, batches of 32, windows ≤ 120 frames),
/// for any model of `kind` with its normalisation `stats`: lets `moco eval val-loss`
/// compare trained weights with a fresh initialisation on the same windows.
///
/// Returns the loss with each window's own condition and with the null condition: the
/// gap is how much the model uses its condition (none at all when they are equal).
pub fn validation_loss(model: &Denoiser, stats: &FeatureStats, data: &Path) -> Result<(f64, f64), ModelError> {
    let kind = model.config.kind;
    let (input_dim, cond_dim) = dims_of(kind);
    let (text, vad) = super::set::condition_encoders(kind)?;
    let set = TrainSet::load(
        kind,
        data,
        &default_sources(kind),
        "val",
        stats,
        text.as_ref(),
        vad.as_ref(),
    )?;
    let sched = Schedule::cosine(model.config.diffusion_steps);
    let token = model.config.cond_kind == crate::model::denoiser::CondKind::Token;
    let shape = ValShape {
        batch: 32,
        max_frames: 120,
        input_dim,
        cond_dim,
        token,
    };
    let with = validate(model, &sched, &set, &shape, 1.0, &Device::Cpu)?;
    let without = validate(model, &sched, &set, &shape, 0.0, &Device::Cpu)?;
    Ok((with, without))
}

/// Batch layout of a validation pass.
pub(super) struct ValShape {
    pub(super) batch: usize,
    pub(super) max_frames: usize,
    pub(super) input_dim: usize,
    pub(super) cond_dim: usize,
    pub(super) token: bool,
}

/// Loss on up to 256 validation windows at fixed noise levels and noise (seed 1234),
/// with the condition kept (`keep` 1) or replaced by the null embedding (0).
pub(super) fn validate(
    model: &Denoiser,
    sched: &Schedule,
    set: &TrainSet,
    shape: &ValShape,
    keep: f32,
    dev: &Device,
) -> Result<f64, ModelError> {
    let ValShape {
        batch,
        max_frames,
        input_dim,
        cond_dim,
        token,
    } = *shape;
    let mut rng = ChaCha8Rng::seed_from_u64(1234);
    let n = set.len().min(256);
    let mut total = 0.0;
    let mut count = 0;
    for chunk in (0..n).collect::<Vec<_>>().chunks(batch) {
        let examples: Vec<Example> = chunk
            .iter()
            .map(|&i| set.example(i * set.len() / n, max_frames, &mut rng))
            .collect();
        let keep = vec![keep; chunk.len()];
        let batch = collate(&examples, input_dim, cond_dim, token, &keep, dev)?;
        let ts: Vec<usize> = chunk.iter().map(|&i| (i * 37) % sched.len()).collect();
        let (loss, _) = diffusion_loss(model, sched, &batch, &ts, &mut rng, false, 0.0)?;
        total += loss.to_scalar::<f32>()? as f64 * chunk.len() as f64;
        count += chunk.len();
    }
    Ok(total / count.max(1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The speed term ignores which way a wrist moves, sees how fast, and leaves the
    /// padding frame out: a wrist moving 0.05 m a frame (1 m/s at 20 fps) predicted
    /// moving as fast the other way costs nothing, predicted still costs 1 (m/s)².
    #[test]
    fn wrist_speed_sees_speed_not_direction() {
        use crate::motion::features::BODY_DIM;
        let dev = Device::Cpu;
        let frames = 5;
        let stats = FeatureStats {
            mean: vec![0.0; BODY_DIM],
            std: vec![1.0; BODY_DIM],
        };
        let term = WristSpeed::new(1.0, &stats, &dev).unwrap().unwrap();
        let track = |step: f32, last_jump: f32| -> Tensor {
            let mut x = vec![0.0f32; frames * BODY_DIM];
            for f in 0..frames {
                let at = if f == frames - 1 { last_jump } else { step * f as f32 };
                x[f * BODY_DIM + WRIST_DIMS.start] = at;
            }
            Tensor::from_vec(x, (1, frames, BODY_DIM), &dev).unwrap()
        };
        let mut mask = vec![1.0f32; frames];
        mask[frames - 1] = 0.0;
        let batch = TensorBatch {
            x0: track(0.05, 0.0),
            cond: Tensor::zeros((1, 4), candle_core::DType::F32, &dev).unwrap(),
            mask: Tensor::from_vec(mask, (1, frames), &dev).unwrap(),
            keep: Tensor::ones(1, candle_core::DType::F32, &dev).unwrap(),
            dims: None,
        };
        let loss = |p: &Tensor| term.loss(p, &batch).unwrap().to_scalar::<f32>().unwrap();
        // Three real pairs moving, a padded last frame that jumps 5 m.
        let reversed = loss(&track(-0.05, 5.0));
        let still = loss(&track(0.0, 0.0));
        assert!(reversed.abs() < 1e-4, "{reversed}");
        // Left wrist 1 m/s short on every real pair, right wrist still in both: (1 + 0) / 2.
        assert!((still - 0.5).abs() < 1e-3, "{still}");
        assert!(WristSpeed::new(0.0, &stats, &dev).unwrap().is_none());
    }

    /// A smooth target, and two predictions with the same plain error: an offset and
    /// alternating frame noise. Only the noise costs velocity loss, and the last
    /// (padding) frame does not count.
    #[test]
    fn velocity_loss_sees_frame_noise_but_not_an_offset() {
        let dev = Device::Cpu;
        let frames = 6;
        let target: Vec<f32> = (0..frames).map(|f| (f as f32 * 0.3).sin()).collect();
        let offset: Vec<f32> = target.iter().map(|v| v + 0.1).collect();
        let noisy: Vec<f32> = target
            .iter()
            .enumerate()
            .map(|(f, v)| if f % 2 == 0 { v + 0.1 } else { v - 0.1 })
            .collect();
        let t = |v: &[f32]| Tensor::from_vec(v.to_vec(), (1, frames, 1), &dev).unwrap();
        let mut mask = vec![1.0f32; frames];
        mask[frames - 1] = 0.0;
        let mask = Tensor::from_vec(mask, (1, frames), &dev).unwrap();
        let loss = |p: &[f32]| {
            (
                masked_mse(&t(p), &t(&target), &mask)
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap(),
                velocity_mse(&t(p), &t(&target), &mask)
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap(),
            )
        };
        let (plain_offset, vel_offset) = loss(&offset);
        let (plain_noisy, vel_noisy) = loss(&noisy);
        assert!((plain_offset - plain_noisy).abs() < 1e-6 && (plain_offset - 0.01).abs() < 1e-6);
        assert!(vel_offset.abs() < 1e-9, "{vel_offset}");
        // Each real pair of frames differs by 0.2 from the target's step: 0.04.
        assert!((vel_noisy - 0.04).abs() < 1e-6, "{vel_noisy}");
    }

    /// An upper-body example scores only its own dims: an error confined to the dims it
    /// does not drive costs nothing, and one on its dims averages over those dims alone,
    /// while a full-body example in the same batch still counts all of its dims.
    #[test]
    fn dim_weights_score_only_the_dims_a_source_drives() {
        let dev = Device::Cpu;
        let (b, t, d) = (2, 3, 4);
        let target = Tensor::zeros((b, t, d), candle_core::DType::F32, &dev).unwrap();
        // Example 0 drives dims 0 and 1; example 1 all four.
        let dims = Tensor::from_vec(vec![1f32, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0], (b, d), &dev).unwrap();
        let mask = Tensor::ones((b, t), candle_core::DType::F32, &dev).unwrap();
        let pred_of = |e0: [f32; 4], e1: [f32; 4]| {
            let v: Vec<f32> = (0..t).flat_map(|_| e0).chain((0..t).flat_map(|_| e1)).collect();
            Tensor::from_vec(v, (b, t, d), &dev).unwrap()
        };
        let loss = |p: &Tensor| {
            weighted_mse(p, &target, &mask, Some(&dims))
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        assert_eq!(loss(&pred_of([0.0, 0.0, 5.0, 5.0], [0.0; 4])), 0.0);
        // 3 frames × (1 + 1) over 3 × (2 + 4) weighted entries.
        let l = loss(&pred_of([1.0, 1.0, 0.0, 0.0], [0.0; 4]));
        assert!((l - 6.0 / 18.0).abs() < 1e-6, "{l}");
        let l = loss(&pred_of([0.0; 4], [0.0, 0.0, 0.0, 3.0]));
        assert!((l - 27.0 / 18.0).abs() < 1e-6, "{l}");
        // Without weights it is the plain masked mean.
        let p = pred_of([0.0, 0.0, 5.0, 5.0], [0.0; 4]);
        let plain = weighted_mse(&p, &target, &mask, None)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!((plain - 150.0 / 24.0).abs() < 1e-5, "{plain}");
    }
}
