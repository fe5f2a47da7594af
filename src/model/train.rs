//! `moco train`: AdamW with warm-up and cosine decay, gradient clipping, EMA weights,
//! condition dropout for CFG, validation loss each epoch, loss curves (CSV + PNG) and
//! resumable checkpoints.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::checkpoint::CheckpointMeta;
use super::denoiser::{masked_mse, Config, Denoiser, ModelKind};
use super::diffusion::Schedule;
use super::optim::AdamW;
use super::ModelError;
use crate::encode::audio::{analyze, AudioClip};
use crate::encode::text::{TextEncoder, TEXT_DIM};
use crate::encode::vad::SileroVad;
use crate::encode::AUDIO_FEATURE_DIM;
use crate::motion::dataset::{split_shards, CaptionIndex, Shard};
use crate::motion::features::{body_layout, BODY_DIM, FEATURE_LAYOUT_VERSION};
use crate::motion::stats::FeatureStats;

/// Trajectories are divided by this many metres before entering T2V.
pub const TRAJECTORY_SCALE: f32 = 2.0;

#[derive(clap::Args, Debug, Clone)]
pub struct TrainArgs {
    /// Which model: a denoiser, or the text–motion evaluator used by `moco eval`.
    #[arg(long, value_enum)]
    pub model: TrainTarget,
    /// Folder of shards from `moco dataset build` (default ~/.cache/moco-studio/shards).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Checkpoint folder; an existing one is resumed.
    #[arg(long)]
    pub out: PathBuf,
    /// Which shard sources (default: t2m bandai,cmu; t2v bandai,cmu,beat2; s2g/s2d beat2).
    #[arg(long, value_delimiter = ',')]
    pub sources: Option<Vec<String>>,
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    #[arg(long, default_value_t = 2e-4)]
    pub lr: f64,
    /// Steps of the whole schedule (warm-up + cosine decay); training may stop earlier.
    #[arg(long, default_value_t = 20_000)]
    pub steps: usize,
    #[arg(long, default_value_t = 200)]
    pub warmup: usize,
    /// Stop after this many minutes (a checkpoint is written first).
    #[arg(long)]
    pub max_minutes: Option<f64>,
    /// CPU threads for candle (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Longest training window in frames (windows are cropped at random to it).
    #[arg(long, default_value_t = 120)]
    pub max_frames: usize,
    #[arg(long)]
    pub latent: Option<usize>,
    #[arg(long)]
    pub layers: Option<usize>,
    #[arg(long)]
    pub heads: Option<usize>,
    #[arg(long)]
    pub ff: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write a checkpoint every N steps.
    #[arg(long, default_value_t = 200)]
    pub checkpoint_every: usize,
    /// Validate every N steps (default: once per epoch of training windows).
    #[arg(long)]
    pub val_every: Option<usize>,
    #[arg(long, default_value_t = 0.999)]
    pub ema: f64,
    /// Hide the progress bar (logs a line per validation instead).
    #[arg(long)]
    pub quiet: bool,
    /// Switch on the direct condition path (`cond_film`: adaLN-zero modulation by the
    /// text, or speech/trajectory added to each frame) when resuming a checkpoint that
    /// lacks it: the new tensors start at zero, so the model starts out exactly as it
    /// was, and everything else resumes with its optimiser state.
    #[arg(long)]
    pub film: bool,
    /// Weight of the velocity term (MDM's L_vel): the squared error of x̂0's
    /// frame-to-frame differences, on top of the plain x̂0 error. It penalises
    /// frame-to-frame noise twice as hard as the plain loss does, which is what makes
    /// a briefly trained model jittery. 0 trains on the plain loss alone.
    #[arg(long, default_value_t = 1.0)]
    pub velocity_loss: f64,
    /// S2G only: share of each batch drawn from sources without speech (e.g.
    /// `--sources beat2,bandai`): their standing windows (mean root speed under 0.25 m/s,
    /// the upper-body actions) are trained with the null condition, widening the
    /// unconditional prior that speech guidance works from. Validation stays on speech.
    #[arg(long, default_value_t = 0.25)]
    pub silent_share: f64,
}

/// One training example: normalised target frames and its condition.
struct Example {
    x0: Vec<f32>,
    cond: Vec<f32>,
    len: usize,
}

/// Mean planar speed of the root over raw body features (`frames × 205`), in m/s.
fn mean_root_speed(body: &[f32]) -> f32 {
    let frames = body.len() / BODY_DIM;
    let total: f32 = body
        .chunks_exact(BODY_DIM)
        .map(|f| f[1].hypot(f[2]) * crate::motion::features::FEATURE_FPS)
        .sum();
    total / frames.max(1) as f32
}

/// Mean planar root speed below which an S2G window of a speechless source counts as
/// standing (an upper-body action), in m/s.
pub const STANDING_SPEED: f32 = 0.25;

/// Windows and conditions for one model kind.
pub struct TrainSet {
    kind: ModelKind,
    input_dim: usize,
    cond_dim: usize,
    windows: Vec<(usize, usize, usize)>,
    /// Normalised target features per shard frame (concatenated shards).
    targets: Vec<f32>,
    /// Per-frame condition (sequence kinds) or per-clip text embeddings.
    seq_cond: Vec<f32>,
    clip_captions: Vec<Vec<usize>>,
    caption_embs: Vec<Vec<f32>>,
    traj: Vec<f32>,
    /// Indices into `windows` of speechless S2G windows (standing upper-body actions of
    /// mocap without audio): trained with the null condition only, so they widen the
    /// unconditional gesture prior that guidance starts from.
    silent: Vec<usize>,
    /// The other windows.
    voiced: Vec<usize>,
}

impl TrainSet {
    fn empty(kind: ModelKind) -> TrainSet {
        let (input_dim, cond_dim) = dims_of(kind);
        TrainSet {
            kind,
            input_dim,
            cond_dim,
            windows: Vec::new(),
            targets: Vec::new(),
            seq_cond: Vec::new(),
            clip_captions: Vec::new(),
            caption_embs: Vec::new(),
            traj: Vec::new(),
            silent: Vec::new(),
            voiced: Vec::new(),
        }
    }

    /// Loads the shards of `split` for `kind`.
    pub fn load(
        kind: ModelKind,
        dir: &Path,
        sources: &[String],
        split: &str,
        stats: &FeatureStats,
        text: Option<&TextEncoder>,
        vad: Option<&SileroVad>,
    ) -> Result<TrainSet, ModelError> {
        let mut set = TrainSet::empty(kind);
        let (input_dim, cond_dim) = (set.input_dim, set.cond_dim);
        let mut caption_index = CaptionIndex::default();
        for shard in split_shards(dir, sources, split) {
            let shard = shard?;
            let path = &shard.path;
            let frame0 = set.targets.len() / input_dim;
            let clip0 = set.clip_captions.len();
            let frames = shard.body.len() / BODY_DIM;
            let mut windows = shard.windows.clone();
            let mut silent = false;
            match kind {
                ModelKind::T2m => {
                    let mut b = shard.body.clone();
                    stats.normalize(&mut b);
                    set.targets.extend(b);
                }
                ModelKind::T2v => {
                    let mut v: Vec<f32> = (0..frames)
                        .flat_map(|f| shard.body[f * BODY_DIM..(f + 1) * BODY_DIM][body_layout::ROOT_MOTION].to_vec())
                        .collect();
                    stats.normalize(&mut v);
                    set.targets.extend(v);
                    set.traj.extend_from_slice(&shard.trajectory);
                }
                ModelKind::S2g if shard.audio.is_none() => {
                    // Only as extra training data: validation stays on speech.
                    if split != "train" {
                        continue;
                    }
                    silent = true;
                    windows.retain(|&(s, l, _)| {
                        mean_root_speed(&shard.body[s * BODY_DIM..(s + l) * BODY_DIM]) < STANDING_SPEED
                    });
                    let mut t = shard.body.clone();
                    stats.normalize(&mut t);
                    set.targets.extend(t);
                    set.seq_cond.extend(std::iter::repeat_n(0.0, frames * cond_dim));
                }
                ModelKind::S2g | ModelKind::S2d => {
                    let audio = shard.audio.as_ref().ok_or_else(|| {
                        ModelError::Invalid(format!(
                            "{}: no audio; {} trains on speech shards",
                            path.display(),
                            kind.name()
                        ))
                    })?;
                    let mut t = if kind == ModelKind::S2g {
                        shard.body.clone()
                    } else {
                        shard
                            .details
                            .clone()
                            .ok_or_else(|| ModelError::Invalid(format!("{}: no details", path.display())))?
                    };
                    stats.normalize(&mut t);
                    set.targets.extend(t);
                    set.seq_cond.extend(clip_audio_features(&shard, audio, vad)?);
                }
            }
            for clip in &shard.clips {
                set.clip_captions
                    .push(clip.captions.iter().map(|c| caption_index.id(c)).collect());
            }
            let first = set.windows.len();
            set.windows
                .extend(windows.iter().map(|&(s, l, c)| (s + frame0, l, c + clip0)));
            let added = first..set.windows.len();
            if silent {
                set.silent.extend(added);
            } else {
                set.voiced.extend(added);
            }
        }
        if set.windows.is_empty() {
            return Err(ModelError::Invalid(format!(
                "no {split} windows for {} in {} (sources {sources:?}): run `moco dataset build` first",
                kind.name(),
                dir.display()
            )));
        }
        if kind == ModelKind::T2m {
            let enc = text.ok_or_else(|| ModelError::Invalid("T2M needs the text encoder".into()))?;
            let refs: Vec<&str> = caption_index.captions.iter().map(String::as_str).collect();
            set.caption_embs = enc.embed_batch(&refs)?;
        }
        Ok(set)
    }

    pub fn len(&self) -> usize {
        self.windows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.windows.is_empty()
    }

    /// Number of speechless (null-condition only) windows.
    pub fn silent_len(&self) -> usize {
        self.silent.len()
    }

    /// A random window: a speechless one with probability `silent_share` (when there
    /// are any), otherwise one with its condition. Returns the index and whether it is
    /// speechless.
    fn pick(&self, silent_share: f64, rng: &mut ChaCha8Rng) -> (usize, bool) {
        if !self.silent.is_empty() && (self.voiced.is_empty() || rng.random::<f64>() < silent_share) {
            return (self.silent[rng.random_range(0..self.silent.len())], true);
        }
        (self.voiced[rng.random_range(0..self.voiced.len())], false)
    }

    /// Window `idx`, cropped at random to `max_frames`, with a random caption.
    fn example(&self, idx: usize, max_frames: usize, rng: &mut ChaCha8Rng) -> Example {
        let (start, len, clip) = self.windows[idx];
        let crop = len.min(max_frames);
        let s = start
            + if len > crop {
                rng.random_range(0..=len - crop)
            } else {
                0
            };
        let d = self.input_dim;
        let x0 = self.targets[s * d..(s + crop) * d].to_vec();
        let cond = match self.kind {
            ModelKind::T2m => {
                let caps = &self.clip_captions[clip];
                let pick = caps[rng.random_range(0..caps.len())];
                self.caption_embs[pick].clone()
            }
            ModelKind::T2v => {
                // The path from the window's first frame, in its heading frame.
                let (x0p, y0p, yaw0) = (self.traj[s * 3], self.traj[s * 3 + 1], self.traj[s * 3 + 2]);
                let (sn, cs) = (-yaw0).sin_cos();
                (s..s + crop)
                    .flat_map(|f| {
                        let (dx, dy) = (self.traj[f * 3] - x0p, self.traj[f * 3 + 1] - y0p);
                        [
                            (cs * dx - sn * dy) / TRAJECTORY_SCALE,
                            (sn * dx + cs * dy) / TRAJECTORY_SCALE,
                        ]
                    })
                    .collect()
            }
            ModelKind::S2g | ModelKind::S2d => self.seq_cond[s * self.cond_dim..(s + crop) * self.cond_dim].to_vec(),
        };
        Example { x0, cond, len: crop }
    }
}

/// Audio features of every clip of a speech shard, frame-aligned with its motion.
fn clip_audio_features(shard: &Shard, audio: &[f32], vad: Option<&SileroVad>) -> Result<Vec<f32>, ModelError> {
    let spf = crate::motion::dataset::SAMPLES_PER_FRAME;
    let mut out = Vec::new();
    for clip in &shard.clips {
        let samples = audio[clip.frame_offset * spf..(clip.frame_offset + clip.frames) * spf].to_vec();
        let ac = AudioClip {
            path: shard.path.clone(),
            samples,
            source_rate: 16_000,
            source_channels: 1,
        };
        let f = analyze(&ac, vad)?;
        let mut feats = f.features;
        feats.resize(clip.frames * AUDIO_FEATURE_DIM, 0.0);
        out.extend(feats);
    }
    Ok(out)
}

/// Input and condition widths per kind.
pub fn dims_of(kind: ModelKind) -> (usize, usize) {
    match kind {
        ModelKind::T2m => (BODY_DIM, TEXT_DIM),
        ModelKind::T2v => (3, 2),
        ModelKind::S2g => (BODY_DIM, AUDIO_FEATURE_DIM),
        ModelKind::S2d => (crate::motion::features::DETAIL_DIM, AUDIO_FEATURE_DIM),
    }
}

/// A padded batch on the device.
pub struct TensorBatch {
    pub x0: Tensor,
    pub cond: Tensor,
    pub mask: Tensor,
    pub keep: Tensor,
}

fn collate(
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
    Ok(TensorBatch {
        x0: Tensor::from_vec(x, (b, t, input_dim), dev)?,
        cond,
        mask: Tensor::from_vec(mask, (b, t), dev)?,
        keep: Tensor::from_vec(keep.to_vec(), b, dev)?,
    })
}

fn randn(shape: &[usize], rng: &mut ChaCha8Rng, dev: &Device) -> candle_core::Result<Tensor> {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_vec(v, shape, dev)
}

/// One diffusion training loss: noise a batch at random levels and score x̂0. Returns
/// the plain x̂0 loss and, when `velocity_weight > 0`, the velocity loss (both masked
/// means per feature); the caller optimises `plain + velocity_weight · velocity`.
fn diffusion_loss(
    model: &Denoiser,
    sched: &Schedule,
    batch: &TensorBatch,
    ts: &[usize],
    rng: &mut ChaCha8Rng,
    train: bool,
    velocity_weight: f64,
) -> candle_core::Result<(Tensor, Option<Tensor>)> {
    let noise = randn(batch.x0.dims(), rng, batch.x0.device())?;
    let x_t = sched.q_sample(&batch.x0, ts, &noise)?;
    let timesteps: Vec<u32> = ts.iter().map(|&t| t as u32).collect();
    let pred = model.predict(&x_t, &timesteps, &batch.mask, &batch.cond, &batch.keep, train)?;
    let plain = masked_mse(&pred, &batch.x0, &batch.mask)?;
    if velocity_weight <= 0.0 {
        return Ok((plain, None));
    }
    Ok((plain, Some(velocity_mse(&pred, &batch.x0, &batch.mask)?)))
}

/// Squared error of the frame-to-frame differences of `pred` and `target`
/// (`batch × frames × dim`), over pairs of frames that are both real.
fn velocity_mse(pred: &Tensor, target: &Tensor, frame_mask: &Tensor) -> candle_core::Result<Tensor> {
    let n = pred.dim(1)?;
    if n < 2 {
        return pred.zeros_like()?.sum_all();
    }
    let diff = |x: &Tensor| -> candle_core::Result<Tensor> { x.narrow(1, 1, n - 1)? - x.narrow(1, 0, n - 1)? };
    let m = frame_mask.to_dtype(candle_core::DType::F32)?;
    let pair_mask = (m.narrow(1, 1, n - 1)? * m.narrow(1, 0, n - 1)?)?;
    masked_mse(&diff(pred)?, &diff(target)?, &pair_mask)
}

const CSV_HEADER: &str = "step,minutes,lr,train_loss,val_loss,grad_norm,val_loss_null_condition,train_velocity_loss";

/// Progress of a run, kept in `train_state.json`.
#[derive(serde::Serialize, serde::Deserialize, Default, Clone)]
struct TrainState {
    step: usize,
    minutes: f64,
    best_val: Option<f64>,
    last_train: Option<f64>,
    last_val: Option<f64>,
}

fn learning_rate(args: &TrainArgs, step: usize) -> f64 {
    if step < args.warmup {
        return args.lr * (step + 1) as f64 / args.warmup as f64;
    }
    let p = ((step - args.warmup) as f64 / (args.steps.saturating_sub(args.warmup).max(1)) as f64).min(1.0);
    args.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()))
}

/// What the run did.
pub struct TrainReport {
    pub steps: usize,
    pub train_loss: f64,
    pub val_loss: Option<f64>,
    pub out: PathBuf,
}

/// The shard sources a denoiser trains on by default.
pub fn default_sources(kind: ModelKind) -> Vec<String> {
    match kind {
        ModelKind::T2m => vec!["bandai", "cmu"],
        ModelKind::T2v => vec!["bandai", "cmu", "beat2"],
        ModelKind::S2g | ModelKind::S2d => vec!["beat2"],
    }
    .into_iter()
    .map(String::from)
    .collect()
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
    let text = if kind == ModelKind::T2m {
        Some(TextEncoder::load_default()?)
    } else {
        None
    };
    let vad = match kind {
        ModelKind::S2g | ModelKind::S2d => SileroVad::load(&crate::encode::vad::default_weights()).ok(),
        _ => None,
    };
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
    let token = model.config.cond_kind == super::denoiser::CondKind::Token;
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
struct ValShape {
    batch: usize,
    max_frames: usize,
    input_dim: usize,
    cond_dim: usize,
    token: bool,
}

/// What `moco train --model` trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TrainTarget {
    T2m,
    S2g,
    T2v,
    S2d,
    /// The contrastive text–motion evaluator (src/model/evaluator.rs).
    Evaluator,
}

impl TrainTarget {
    /// The denoiser it names, if it names one.
    pub fn denoiser(self) -> Option<ModelKind> {
        match self {
            TrainTarget::T2m => Some(ModelKind::T2m),
            TrainTarget::S2g => Some(ModelKind::S2g),
            TrainTarget::T2v => Some(ModelKind::T2v),
            TrainTarget::S2d => Some(ModelKind::S2d),
            TrainTarget::Evaluator => None,
        }
    }
}

/// The variables of a var map with their names.
pub(crate) fn named_vars(varmap: &VarMap) -> Result<Vec<(String, Var)>, ModelError> {
    Ok(varmap
        .data()
        .lock()
        .map_err(|_| ModelError::Invalid("var map poisoned".into()))?
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect())
}

/// Sets each variable from tensor `{prefix}{name}` of `tensors` (read from `file`, a
/// training state or shipped weights); only names for which `fresh` holds may be absent.
pub(crate) fn set_vars(
    named: &[(String, Var)],
    tensors: &HashMap<String, Tensor>,
    file: &Path,
    prefix: &str,
    fresh: &dyn Fn(&str) -> bool,
) -> Result<(), ModelError> {
    for (name, var) in named {
        let key = format!("{prefix}{name}");
        let Some(w) = tensors.get(&key) else {
            if fresh(name) {
                continue;
            }
            return Err(ModelError::file(file, format!("lacks `{key}`")));
        };
        var.set(&w.to_dtype(DType::F32)?)
            .map_err(|e| ModelError::file(file, format!("`{key}`: {e}")))?;
    }
    Ok(())
}

/// Trains (or resumes) a denoiser, or the evaluator.
pub fn train(args: &TrainArgs) -> Result<TrainReport, ModelError> {
    let Some(model_kind) = args.model.denoiser() else {
        return super::evaluator::train(args);
    };
    let started = Instant::now();
    let dev = Device::Cpu;
    let data = args
        .data
        .clone()
        .unwrap_or_else(|| crate::motion::dataset::default_cache().join("shards"));
    let sources = args.sources.clone().unwrap_or_else(|| default_sources(model_kind));
    std::fs::create_dir_all(&args.out).map_err(|e| ModelError::file(&args.out, e.to_string()))?;
    let (input_dim, cond_dim) = dims_of(model_kind);
    // Normalisation: dataset stats restricted to what this model denoises.
    let ds_stats_path = data.join("stats.safetensors");
    let body = FeatureStats::load(&ds_stats_path, "body_", BODY_DIM)?;
    let stats = match model_kind {
        ModelKind::T2m | ModelKind::S2g => body,
        ModelKind::T2v => FeatureStats {
            mean: body.mean[body_layout::ROOT_MOTION].to_vec(),
            std: body.std[body_layout::ROOT_MOTION].to_vec(),
        },
        ModelKind::S2d => FeatureStats::load(&ds_stats_path, "details_", crate::motion::features::DETAIL_DIM)?,
    };
    let cond_stats = FeatureStats {
        mean: vec![0.0; cond_dim],
        std: vec![1.0; cond_dim],
    };
    let text = if model_kind == ModelKind::T2m {
        Some(TextEncoder::load_default()?)
    } else {
        None
    };
    let vad = match model_kind {
        ModelKind::S2g | ModelKind::S2d => SileroVad::load(&crate::encode::vad::default_weights()).ok(),
        _ => None,
    };
    let train_set = TrainSet::load(
        model_kind,
        &data,
        &sources,
        "train",
        &stats,
        text.as_ref(),
        vad.as_ref(),
    )?;
    let val_set = TrainSet::load(model_kind, &data, &sources, "val", &stats, text.as_ref(), vad.as_ref()).ok();
    if train_set.silent_len() > 0 {
        eprintln!(
            "{} of {} training windows have no speech (standing, from {sources:?}): {:.0} % of each batch, null condition",
            train_set.silent_len(),
            train_set.len(),
            100.0 * args.silent_share
        );
    }

    // Model: resume the config of an existing run, else defaults with overrides.
    let cfg_path = args.out.join("config.json");
    let resumed: Option<CheckpointMeta> = std::fs::read_to_string(&cfg_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let config = match &resumed {
        Some(m) => {
            let mut c = m.model.clone();
            c.cond_film |= args.film;
            c
        }
        None => {
            let mut c = Config::default_for(model_kind, cond_dim);
            c.input_dim = input_dim;
            c.latent = args.latent.unwrap_or(c.latent);
            c.layers = args.layers.unwrap_or(c.layers);
            c.heads = args.heads.unwrap_or(c.heads);
            c.ff = args.ff.unwrap_or(c.ff);
            c
        }
    };
    let varmap = VarMap::new();
    let model = Denoiser::new(config.clone(), VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
    let named = named_vars(&varmap)?;
    let mut opt = AdamW::new(named.clone(), 0.01)?;
    let mut ema: HashMap<String, Tensor> = named
        .iter()
        .map(|(k, v)| {
            (
                k.clone(),
                v.as_tensor().copy().unwrap_or_else(|_| v.as_tensor().clone()),
            )
        })
        .collect();
    let mut state = TrainState::default();
    // Tensors a resumed run may lack: the modulation path `--film` has just added.
    let newly_added = |name: &str| args.film && name.starts_with("film.");
    let state_path = args.out.join("train_state.safetensors");
    if state_path.exists() {
        let t = candle_core::safetensors::load(&state_path, &dev)
            .map_err(|e| ModelError::file(&state_path, e.to_string()))?;
        state = serde_json::from_str(&std::fs::read_to_string(args.out.join("train_state.json")).unwrap_or_default())
            .unwrap_or_default();
        set_vars(&named, &t, &state_path, "w.", &newly_added)?;
        for (name, _) in &named {
            if let Some(e) = t.get(&format!("ema.{name}")) {
                ema.insert(name.clone(), e.clone());
            }
        }
        opt.load_state(&t, state.step, &newly_added)
            .map_err(|e| ModelError::file(&state_path, e.to_string()))?;
    } else if let (Some(meta), true) = (&resumed, args.out.join("model.safetensors").exists()) {
        // Only the shipped (EMA) weights are here, e.g. from a clean clone: continue from
        // them with a fresh optimiser.
        let path = args.out.join("model.safetensors");
        let t = candle_core::safetensors::load(&path, &dev).map_err(|e| ModelError::file(&path, e.to_string()))?;
        set_vars(&named, &t, &path, "", &newly_added)?;
        for (name, var) in &named {
            if t.contains_key(name) {
                ema.insert(name.clone(), var.as_tensor().copy()?);
            }
        }
        state.step = meta.trained_steps;
        state.minutes = meta.trained_minutes;
        opt.step = meta.trained_steps;
    }
    let sched = Schedule::cosine(config.diffusion_steps);
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed.wrapping_add(state.step as u64 * 7919));
    let val_every = args.val_every.unwrap_or((train_set.len() / args.batch).max(1));
    let csv_path = args.out.join("loss.csv");
    // Rows past the checkpoint are logged again by this run; see `AppendLog`.
    let resume_step = (state.step > 0).then_some(state.step as u64);
    let mut csv = crate::fsio::AppendLog::open(&csv_path, CSV_HEADER, resume_step)
        .map_err(|e| ModelError::file(&csv_path, e.message))?;
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(args.steps as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps {msg} [{elapsed_precise} < {eta_precise}]")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(state.step as u64);
    let minutes_before = state.minutes;
    let mut running = 0.0f64;
    let mut running_vel = 0.0f64;
    let mut running_n = 0usize;
    let meta_for = |state: &TrainState| {
        CheckpointMeta {
        model: config.clone(),
        feature_layout_version: FEATURE_LAYOUT_VERSION,
        condition: match model_kind {
            ModelKind::T2m => "all-MiniLM-L6-v2 sentence embedding (384)".into(),
            ModelKind::T2v => format!("root path XY per frame from the window start, heading frame, metres / {TRAJECTORY_SCALE}"),
            _ => format!(
                "per-frame audio features ({AUDIO_FEATURE_DIM}: 40 log-mel, onset, energy, log f0, voicing, speech probability)"
            ),
        },
        stats: "stats.safetensors".into(),
        trained_steps: state.step,
        trained_minutes: state.minutes,
        train_loss: state.last_train,
        val_loss: state.last_val,
        data: format!("moco dataset build shards from {sources:?} (Bandai Namco CC BY-NC 4.0, BEAT2 non-commercial, CMU free): non-commercial"),
    }
    };
    FeatureStats::save_many(
        &[("", &stats), ("cond_", &cond_stats)],
        &args.out.join("stats.safetensors"),
    )?;
    let write_checkpoint = |state: &TrainState, opt: &AdamW, ema: &HashMap<String, Tensor>| -> Result<(), ModelError> {
        let mut all: HashMap<String, Tensor> = HashMap::new();
        for (name, var) in &named {
            all.insert(format!("w.{name}"), var.as_tensor().clone());
            if let Some(e) = ema.get(name) {
                all.insert(format!("ema.{name}"), e.clone());
            }
        }
        for (k, v) in opt.state() {
            all.insert(k, v);
        }
        super::checkpoint::save_tensors(&all, &state_path)?;
        super::checkpoint::save_checkpoint(&args.out, &meta_for(state), ema, &stats, &cond_stats)?;
        let sj = serde_json::to_string(state).map_err(|e| ModelError::Invalid(e.to_string()))?;
        let state_json = args.out.join("train_state.json");
        crate::fsio::write_atomic(&state_json, sj.as_bytes()).map_err(|e| ModelError::file(&state_json, e.message))?;
        write_plot(&csv_path, &args.out.join("loss.png"));
        Ok(())
    };
    let token = config.cond_kind == super::denoiser::CondKind::Token;
    let deadline = args.max_minutes.map(|m| m * 60.0);
    while state.step < args.steps {
        if deadline.is_some_and(|d| started.elapsed().as_secs_f64() > d) {
            break;
        }
        let picks: Vec<(usize, bool)> = (0..args.batch)
            .map(|_| train_set.pick(args.silent_share, &mut rng))
            .collect();
        let examples: Vec<Example> = picks
            .iter()
            .map(|&(i, _)| train_set.example(i, args.max_frames, &mut rng))
            .collect();
        let keep: Vec<f32> = picks
            .iter()
            .map(|&(_, silent)| {
                // Drawn for every example, so runs without speechless data draw as before.
                let dropped = rng.random::<f32>() < config.cond_drop;
                if dropped || silent {
                    0.0
                } else {
                    1.0
                }
            })
            .collect();
        let batch = collate(&examples, input_dim, cond_dim, token, &keep, &dev)?;
        let ts: Vec<usize> = (0..args.batch).map(|_| rng.random_range(0..sched.len())).collect();
        let (plain, velocity) = diffusion_loss(&model, &sched, &batch, &ts, &mut rng, true, args.velocity_loss)?;
        let loss = match &velocity {
            Some(v) => (&plain + (v * args.velocity_loss)?)?,
            None => plain.clone(),
        };
        let grads = loss.backward()?;
        let lr = learning_rate(args, state.step);
        let grad_norm = opt.step(&grads, lr, 1.0)?;
        let decay = args.ema.min((1.0 + state.step as f64) / (10.0 + state.step as f64));
        for (name, var) in &named {
            if let Some(e) = ema.get_mut(name) {
                // Detached, or every EMA tensor would hold the graph of all earlier ones.
                *e = ((&*e * decay)? + (var.as_tensor().detach() * (1.0 - decay))?)?.detach();
            }
        }
        // The logged training loss stays the plain x̂0 loss, comparable across runs
        // with and without the velocity term (which gets its own column).
        running += plain.to_scalar::<f32>()? as f64;
        running_vel += velocity.map(|v| v.to_scalar::<f32>()).transpose()?.unwrap_or(0.0) as f64;
        running_n += 1;
        state.step += 1;
        state.minutes = minutes_before + started.elapsed().as_secs_f64() / 60.0;
        bar.set_position(state.step as u64);
        bar.set_message(format!("loss {:.4}", running / running_n as f64));
        let mut val_loss = None;
        let mut val_null = None;
        if state.step % val_every == 0 {
            if let Some(v) = &val_set {
                let shape = ValShape {
                    batch: args.batch,
                    max_frames: args.max_frames,
                    input_dim,
                    cond_dim,
                    token,
                };
                val_loss = Some(validate(&model, &sched, v, &shape, 1.0, &dev)?);
                val_null = Some(validate(&model, &sched, v, &shape, 0.0, &dev)?);
                state.last_val = val_loss;
                state.best_val = Some(
                    state
                        .best_val
                        .map_or(val_loss.unwrap_or(f64::MAX), |b| b.min(val_loss.unwrap_or(f64::MAX))),
                );
            }
        }
        if state.step % 10 == 0 || val_loss.is_some() {
            let train_loss = running / running_n.max(1) as f64;
            let train_velocity = running_vel / running_n.max(1) as f64;
            state.last_train = Some(train_loss);
            csv.line(&format!(
                "{},{:.3},{:.6},{:.6},{},{:.4},{},{:.6}",
                state.step,
                state.minutes,
                lr,
                train_loss,
                val_loss.map(|v| format!("{v:.6}")).unwrap_or_default(),
                grad_norm,
                val_null.map(|v| format!("{v:.6}")).unwrap_or_default(),
                train_velocity,
            ))
            .map_err(|e| ModelError::file(&csv_path, e.message))?;
            if args.quiet && val_loss.is_some() {
                eprintln!(
                    "step {} train {:.4} (velocity {:.4}) val {:.4} (null condition {:.4})",
                    state.step,
                    train_loss,
                    train_velocity,
                    val_loss.unwrap_or(f64::NAN),
                    val_null.unwrap_or(f64::NAN)
                );
            }
            running = 0.0;
            running_vel = 0.0;
            running_n = 0;
        }
        if state.step % args.checkpoint_every == 0 {
            write_checkpoint(&state, &opt, &ema)?;
        }
    }
    write_checkpoint(&state, &opt, &ema)?;
    bar.finish();
    Ok(TrainReport {
        steps: state.step,
        train_loss: state.last_train.unwrap_or(f64::NAN),
        val_loss: state.last_val,
        out: args.out.clone(),
    })
}

/// Loss on up to 256 validation windows at fixed noise levels and noise (seed 1234),
/// with the condition kept (`keep` 1) or replaced by the null embedding (0).
fn validate(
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

/// Redraws loss.png from loss.csv (train in blue, validation in orange, validation with
/// the null condition in grey).
fn write_plot(csv: &Path, png: &Path) {
    let Ok(text) = std::fs::read_to_string(csv) else { return };
    let mut train = Vec::new();
    let mut val = Vec::new();
    let mut val_null = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 5 {
            continue;
        }
        let step: f64 = f[0].parse().unwrap_or(0.0);
        if let Ok(t) = f[3].parse::<f64>() {
            train.push((step, t));
        }
        if let Ok(v) = f[4].parse::<f64>() {
            val.push((step, v));
        }
        if let Some(Ok(v)) = f.get(6).map(|v| v.parse::<f64>()) {
            val_null.push((step, v));
        }
    }
    let series = [
        (&train[..], [40, 90, 220]),
        (&val[..], [240, 140, 20]),
        (&val_null[..], [150, 150, 150]),
    ];
    if let Err(e) = super::plot::plot_png(&series, png) {
        tracing::warn!("cannot write {}: {e}", png.display());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture_body(name: &str) -> Vec<f32> {
        let s = crate::body::Skeleton::rest();
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures")
            .join(name);
        let m = crate::motion::retarget::load_bvh_motion(&path, &s)
            .unwrap()
            .resampled(crate::motion::features::FEATURE_FPS);
        crate::motion::features::encode_body(&m, &s).0
    }

    /// Real Bandai clips: the wave goodbye stands (an S2G null-condition window), the
    /// walk does not.
    #[test]
    fn standing_windows_are_told_from_walking_ones() {
        let bye = mean_root_speed(&fixture_body("bandai_bye_normal.bvh"));
        let walk = mean_root_speed(&fixture_body("bandai_walk_normal.bvh"));
        assert!(
            bye < STANDING_SPEED && walk > 2.0 * STANDING_SPEED,
            "bye {bye} m/s, walk {walk} m/s"
        );
    }

    /// Batches draw speechless windows at the asked share, and a set without any
    /// draws exactly as before (window `i` for `random_range(0..len)`).
    #[test]
    fn picks_mix_speechless_windows_at_their_share() {
        let mut set = TrainSet::empty(ModelKind::S2g);
        set.windows = vec![(0, 1, 0); 10];
        set.voiced = (0..10).collect();
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(4), ChaCha8Rng::seed_from_u64(4));
        for _ in 0..50 {
            assert_eq!(set.pick(0.25, &mut a), (b.random_range(0..10), false));
        }
        set.silent = (6..10).collect();
        set.voiced = (0..6).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let draws: Vec<(usize, bool)> = (0..4000).map(|_| set.pick(0.25, &mut rng)).collect();
        let silent = draws.iter().filter(|d| d.1).count() as f64 / draws.len() as f64;
        assert!((silent - 0.25).abs() < 0.03, "{silent}");
        assert!(draws.iter().all(|&(i, s)| s == (i >= 6)));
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
}
