//! `moco train`: AdamW with warm-up and cosine decay, gradient clipping, EMA weights,
//! condition dropout for CFG, validation loss each epoch, loss curves (CSV + PNG) and
//! resumable checkpoints.

mod log;
mod loss;
mod schedule;
mod set;
mod vars;

pub use loss::{validation_loss, TensorBatch};
pub use set::{dims_of, TrainSet, STANDING_SPEED};
pub(crate) use vars::{named_vars, set_vars};

use std::collections::HashMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::checkpoint::CheckpointMeta;
use super::denoiser::{Config, Denoiser, ModelKind};
use super::diffusion::Schedule;
use super::optim::AdamW;
use super::ModelError;
use crate::encode::text::TextEncoder;
use crate::encode::vad::SileroVad;
use crate::encode::AUDIO_FEATURE_DIM;
use crate::motion::features::{body_layout, BODY_DIM, FEATURE_LAYOUT_VERSION};
use crate::motion::stats::FeatureStats;
use log::{upgrade_csv_header, write_plot, TrainState, CSV_HEADER};
use loss::{collate, diffusion_loss, validate, ValShape};
use schedule::learning_rate;
use set::Example;

// Kept here as a path too: the sampler names it `model::train::TRAJECTORY_SCALE`.
pub use super::checkpoint::TRAJECTORY_SCALE;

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
    let mut csv = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&csv_path)
        .map_err(|e| ModelError::file(&csv_path, e.to_string()))?;
    if state.step > 0 {
        upgrade_csv_header(&csv_path)?;
    }
    if state.step == 0 {
        writeln!(csv, "{CSV_HEADER}").map_err(|e| ModelError::file(&csv_path, e.to_string()))?;
    }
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
            writeln!(
                csv,
                "{},{:.3},{:.6},{:.6},{},{:.4},{},{:.6}",
                state.step,
                state.minutes,
                lr,
                train_loss,
                val_loss.map(|v| format!("{v:.6}")).unwrap_or_default(),
                grad_norm,
                val_null.map(|v| format!("{v:.6}")).unwrap_or_default(),
                train_velocity,
            )
            .map_err(|e| ModelError::file(&csv_path, e.to_string()))?;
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
