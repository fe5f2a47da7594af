//! `moco train`: AdamW with warm-up and cosine decay, gradient clipping, EMA weights,
//! condition dropout for CFG, validation loss each epoch, loss curves (CSV + PNG) and
//! resumable checkpoints; with `--distill TEACHER`, a few-step student of a trained
//! denoiser (distill.rs), resumed and logged the same way. The run's flags and report
//! (args.rs) sit below this loop and the evaluator's trainer, which both read them.

mod args;
pub mod bench;
mod distill;
pub mod fused_step;
mod log;
mod loss;
mod schedule;
mod set;
mod vars;

pub use args::{default_sources, TrainArgs, TrainReport, TrainTarget};
pub use loss::{validation_loss, TensorBatch};
pub use set::{dims_of, TrainSet, STANDING_SPEED};
pub(crate) use vars::{named_vars, set_vars};

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::checkpoint::CheckpointMeta;
use super::denoiser::{Config, Denoiser, ModelKind};
use super::diffusion::Schedule;
use super::optim::AdamW;
use super::ModelError;
use crate::encode::AUDIO_FEATURE_DIM;
use crate::motion::features::FEATURE_LAYOUT_VERSION;
use crate::motion::stats::FeatureStats;
use log::{write_plot, TrainState};
use loss::{collate, diffusion_loss_with, validate, ValShape, WristSpeed};
use schedule::{ema_decay, learning_rate};
use set::Example;

use super::checkpoint::TRAJECTORY_SCALE;

/// Keeps freed memory in the heap instead of returning it to the system: a training step
/// allocates and frees hundreds of tensors of a few MB, and glibc's defaults map each
/// one afresh (page faults and zeroing), 18 % of a T2M step (`moco bench train`).
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator thresholds; the values are within range.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TOP_PAD, 256 << 20);
    }
}

/// Trains (or resumes) a denoiser, or the evaluator.
pub fn train(args: &TrainArgs) -> Result<TrainReport, ModelError> {
    keep_freed_memory();
    let Some(model_kind) = args.model.denoiser() else {
        return super::evaluator::train(args);
    };
    let started = Instant::now();
    let dev = Device::Cpu;
    let data = args.data.clone().unwrap_or_else(crate::motion::dataset::default_shards);
    let sources = args.sources.clone().unwrap_or_else(|| default_sources(model_kind));
    std::fs::create_dir_all(&args.out).map_err(|e| ModelError::file(&args.out, e.to_string()))?;
    let (input_dim, cond_dim) = dims_of(model_kind);
    let mut distiller = load_distiller(args, model_kind)?;
    let (stats, cond_stats) = normalisation(distiller.as_ref(), args, model_kind, &data)?;
    if model_kind == ModelKind::T2m && distiller.is_none() {
        copy_phrases(&data, &args.out)?;
    }
    let (text, vad) = set::condition_encoders(model_kind)?;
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
    let body_parts = report_training_data(&train_set, &sources, args.silent_share);

    // Model: resume the config of an existing run, else defaults with overrides.
    let resumed = resumed_meta(&args.out, distiller.is_some())?;
    let config = match (&distiller, &resumed) {
        (Some(d), None) => d.teacher.meta.model.clone(),
        _ => model_config(args, resumed.as_ref(), model_kind, input_dim, cond_dim),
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
    let state_path = args.out.join("train_state.safetensors");
    let state = vars::resume(args, resumed.as_ref(), &named, &mut ema, &mut opt, &state_path, &dev)?;
    if let (Some(d), None) = (&distiller, &resumed) {
        start_as_teacher(d, &named, &mut ema, &dev)?;
    }
    let sched = match &distiller {
        Some(d) => d.student_grid().clone(),
        None => Schedule::cosine(config.diffusion_steps),
    };
    let csv_path = args.out.join("loss.csv");
    let csv = log::open_csv(&csv_path, state.step)?;
    let bar = log::progress_bar(args, state.step);
    FeatureStats::save_many(
        &[("", &stats), ("cond_", &cond_stats)],
        &args.out.join("stats.safetensors"),
    )?;
    let checkpoint = Checkpoint {
        out: &args.out,
        state_path,
        csv_path,
        named: &named,
        config: &config,
        kind: model_kind,
        sources: &sources,
        card: distiller.as_ref().map(|d| d.card.clone()),
        body_parts,
        stats: &stats,
        cond_stats: &cond_stats,
    };
    let shape = ValShape {
        batch: args.batch,
        max_frames: args.max_frames,
        input_dim,
        cond_dim,
        token: config.cond_kind == super::denoiser::CondKind::Token,
    };
    if let (Some(d), Some(v)) = (distiller.as_mut(), &val_set) {
        d.prepare_validation(v, &shape, &dev)?;
    }
    let run = Loop {
        args,
        started,
        dev: &dev,
        model: &model,
        named: &named,
        distiller: distiller.as_ref(),
        sched: &sched,
        shape: &shape,
        train_set: &train_set,
        val_set: val_set.as_ref(),
        checkpoint: &checkpoint,
        wrist_speed: match distiller {
            Some(_) => None,
            None => WristSpeed::new(args.wrist_speed_loss, &stats, &dev)?,
        },
    };
    let state = run.run(state, &mut opt, &mut ema, csv, &bar)?;
    bar.finish();
    Ok(TrainReport {
        steps: state.step,
        train_loss: state.last_train.unwrap_or(f64::NAN),
        val_loss: state.last_val,
        out: args.out.clone(),
    })
}

/// With `--distill TEACHER`, the distiller of its `--distill-cfg` guidance and
/// root-motion weight; `None` without.
fn load_distiller(args: &TrainArgs, model_kind: ModelKind) -> Result<Option<distill::Distiller>, ModelError> {
    let Some(dir) = &args.distill else {
        return Ok(None);
    };
    let w = args
        .distill_cfg
        .ok_or_else(|| ModelError::Invalid("--distill needs the guidance weight to fold in (--distill-cfg)".into()))?;
    let root_weight = args.distill_root_weight;
    let body = matches!(model_kind, ModelKind::T2m | ModelKind::S2g);
    if !(root_weight.is_finite() && (0.0..=1e3).contains(&root_weight)) || (root_weight > 0.0 && !body) {
        return Err(ModelError::Invalid(format!(
            "--distill-root-weight {root_weight}: must be 0 to 1000, and above 0 only for a body model (t2m, s2g)"
        )));
    }
    let mut d = distill::Distiller::load(dir, model_kind, args.distill_steps, args.distill_substeps, w)?;
    d.root_weight = root_weight;
    if root_weight > 0.0 {
        d.card.method += &format!("; root-motion error weighted {root_weight} in training");
    }
    Ok(Some(d))
}

/// The motion and condition normalisation: a student keeps its teacher's (the sampler
/// composes them all); a resumed run its own; a new one the data's, conditions as they are.
fn normalisation(
    distiller: Option<&distill::Distiller>,
    args: &TrainArgs,
    model_kind: ModelKind,
    data: &std::path::Path,
) -> Result<(FeatureStats, FeatureStats), ModelError> {
    if let Some(d) = distiller {
        return Ok((d.teacher.stats.clone(), d.teacher.cond_stats.clone()));
    }
    let (input_dim, cond_dim) = dims_of(model_kind);
    Ok((
        resumed_stats(&args.out, input_dim)?.map_or_else(|| set::motion_stats(model_kind, data), Ok)?,
        FeatureStats {
            mean: vec![0.0; cond_dim],
            std: vec![1.0; cond_dim],
        },
    ))
}

/// The phrases of the captions a text model learns from travel with it (the editor's
/// suggestions; `moco pack` ships them): `data`'s phrases.json copied into `out`.
fn copy_phrases(data: &std::path::Path, out: &std::path::Path) -> Result<(), ModelError> {
    let phrases = data.join("phrases.json");
    if !phrases.exists() {
        return Ok(());
    }
    let bytes = std::fs::read(&phrases).map_err(|e| ModelError::file(&phrases, e.to_string()))?;
    let dst = out.join("phrases.json");
    crate::fsio::write_atomic(&dst, &bytes).map_err(|e| ModelError::file(&dst, e.message))
}

/// Says what the training data hold; the body parts they drive, when only some.
fn report_training_data(
    train_set: &TrainSet,
    sources: &[String],
    silent_share: f64,
) -> Option<Vec<crate::body::BodyPart>> {
    // A model that learned only some parts says which (an upper-body capture's).
    let body_parts = train_set.body_parts();
    if let Some(parts) = &body_parts {
        let names: Vec<&str> = parts.iter().map(|p| p.name()).collect();
        eprintln!(
            "the training data drives only {}: the model card says so",
            names.join(", ")
        );
    }
    if train_set.silent_len() > 0 {
        eprintln!(
            "{} of {} training windows have no speech (standing, from {sources:?}): {:.0} % of each batch, null condition",
            train_set.silent_len(),
            train_set.len(),
            100.0 * silent_share
        );
    }
    body_parts
}

/// The model card of a run already in `out`, if any; an error when it is a student
/// and this is not a distillation, or the other way round.
fn resumed_meta(out: &std::path::Path, distilling: bool) -> Result<Option<CheckpointMeta>, ModelError> {
    let resumed: Option<CheckpointMeta> = std::fs::read_to_string(out.join("config.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    if let Some(meta) = &resumed {
        if meta.distilled.is_some() != distilling {
            return Err(ModelError::file(
                &out.join("config.json"),
                if distilling {
                    "a normal training run: resume it without --distill, or distil into a new --out"
                } else {
                    "a distilled student: resume it with --distill and its teacher (model card `distilled.teacher`)"
                },
            ));
        }
    }
    Ok(resumed)
}

/// A new student starts as its teacher: its weights and EMA.
fn start_as_teacher(
    d: &distill::Distiller,
    named: &[(String, Var)],
    ema: &mut HashMap<String, Tensor>,
    dev: &Device,
) -> Result<(), ModelError> {
    let path = d.teacher.dir.join("model.safetensors");
    let t = candle_core::safetensors::load(&path, dev).map_err(|e| ModelError::file(&path, e.to_string()))?;
    set_vars(named, &t, &path, "", &|_| false)?;
    for (name, var) in named {
        ema.insert(name.clone(), var.as_tensor().copy()?);
    }
    Ok(())
}

/// Where and what a checkpoint writes: the weights, EMA and optimiser state, the model
/// card, the run's state and its loss plot.
struct Checkpoint<'a> {
    out: &'a std::path::Path,
    state_path: std::path::PathBuf,
    csv_path: std::path::PathBuf,
    named: &'a [(String, Var)],
    config: &'a Config,
    kind: ModelKind,
    sources: &'a [String],
    card: Option<super::checkpoint::DistillCard>,
    body_parts: Option<Vec<crate::body::BodyPart>>,
    stats: &'a FeatureStats,
    cond_stats: &'a FeatureStats,
}

impl Checkpoint<'_> {
    fn write(&self, state: &TrainState, opt: &AdamW, ema: &HashMap<String, Tensor>) -> Result<(), ModelError> {
        let mut all: HashMap<String, Tensor> = HashMap::new();
        for (name, var) in self.named {
            all.insert(format!("w.{name}"), var.as_tensor().clone());
            if let Some(e) = ema.get(name) {
                all.insert(format!("ema.{name}"), e.clone());
            }
        }
        for (k, v) in opt.state() {
            all.insert(k, v);
        }
        super::checkpoint::save_tensors(&all, &self.state_path)?;
        let mut meta = checkpoint_meta(self.config, self.kind, state, self.sources);
        meta.distilled = self.card.clone();
        meta.body_parts = self.body_parts.clone();
        super::checkpoint::save_checkpoint(self.out, &meta, ema, self.stats, self.cond_stats)?;
        let sj = serde_json::to_string(state).map_err(|e| ModelError::Invalid(e.to_string()))?;
        let state_json = self.out.join("train_state.json");
        crate::fsio::write_atomic(&state_json, sj.as_bytes()).map_err(|e| ModelError::file(&state_json, e.message))?;
        write_plot(&self.csv_path, &self.out.join("loss.png"));
        Ok(())
    }
}

/// The training loop's fixed inputs: the model and its data, the schedule, and where
/// checkpoints go.
struct Loop<'a> {
    args: &'a TrainArgs,
    started: Instant,
    dev: &'a Device,
    model: &'a Denoiser,
    named: &'a [(String, Var)],
    distiller: Option<&'a distill::Distiller>,
    sched: &'a Schedule,
    shape: &'a ValShape,
    train_set: &'a TrainSet,
    val_set: Option<&'a TrainSet>,
    checkpoint: &'a Checkpoint<'a>,
    /// The wrists' speed term (`--wrist-speed-loss`); never for students, which match
    /// their teachers' outputs.
    wrist_speed: Option<WristSpeed>,
}

impl Loop<'_> {
    /// Steps from `state` until `--steps` or `--max-minutes`, logging to `csv` and `bar`
    /// and checkpointing as it goes and once at the end; the state it reached.
    fn run(
        &self,
        mut state: TrainState,
        opt: &mut AdamW,
        ema: &mut HashMap<String, Tensor>,
        mut csv: crate::fsio::AppendLog,
        bar: &indicatif::ProgressBar,
    ) -> Result<TrainState, ModelError> {
        let args = self.args;
        if args.val_every == Some(0) || args.checkpoint_every == 0 {
            return Err(ModelError::Invalid(
                "--val-every and --checkpoint-every count steps: give 1 or more".into(),
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(args.seed.wrapping_add(state.step as u64 * 7919));
        let val_every = args.val_every.unwrap_or((self.train_set.len() / args.batch).max(1));
        let csv_path = &self.checkpoint.csv_path;
        let minutes_before = state.minutes;
        let mut running = log::Running::default();
        let deadline = args.max_minutes.map(|m| m * 60.0);
        while state.step < args.steps {
            if deadline.is_some_and(|d| self.started.elapsed().as_secs_f64() > d) {
                break;
            }
            let (batch, ts) = draw_batch(
                self.train_set,
                args,
                self.checkpoint.config,
                self.shape,
                self.sched,
                &mut rng,
                self.dev,
            )?;
            let (plain, velocity, grads) = self.loss_and_grads(&batch, &ts, &mut rng)?;
            let lr = learning_rate(args, state.step);
            let grad_norm = opt.step(&grads, lr, 1.0)?;
            update_ema(self.named, ema, ema_decay(args, state.step))?;
            // The logged training loss stays the plain x̂0 loss, comparable across runs
            // with and without the velocity term (which gets its own column).
            running.add(
                plain.to_scalar::<f32>()? as f64,
                velocity.map(|v| v.to_scalar::<f32>()).transpose()?.unwrap_or(0.0) as f64,
            );
            state.step += 1;
            state.minutes = minutes_before + self.started.elapsed().as_secs_f64() / 60.0;
            bar.set_position(state.step as u64);
            bar.set_message(format!("loss {:.4}", running.mean_loss()));
            let val = match self.val_set {
                Some(v) if state.step.is_multiple_of(val_every) => Some(match self.distiller {
                    Some(d) => record_validation(d.validate(self.model)?, &mut state),
                    None => validation_step(self.model, self.sched, v, self.shape, self.dev, &mut state)?,
                }),
                _ => None,
            };
            if state.step.is_multiple_of(10) || val.is_some() {
                let row = log::Row {
                    lr,
                    grad_norm,
                    val_loss: val.map(|v| v.0),
                    val_null: val.map(|v| v.1),
                };
                log::write_row(&mut csv, csv_path, &mut state, &mut running, &row, args.quiet)?;
            }
            if state.step.is_multiple_of(args.checkpoint_every) {
                self.checkpoint.write(&state, opt, ema)?;
            }
        }
        self.checkpoint.write(&state, opt, ema)?;
        Ok(state)
    }

    /// One batch's plain loss, velocity loss and gradients: by the fused step where the
    /// model has one (and `--autograd` is off), else by candle's autograd.
    fn loss_and_grads(
        &self,
        batch: &TensorBatch,
        ts: &[usize],
        rng: &mut ChaCha8Rng,
    ) -> Result<(Tensor, Option<Tensor>, candle_core::backprop::GradStore), ModelError> {
        let (model, velocity_loss) = (self.model, self.args.velocity_loss);
        let speed = self.wrist_speed.as_ref();
        let fused = match (self.distiller, self.args.autograd) {
            (_, true) => None,
            (None, false) => fused_step::loss_and_grads(model, self.sched, batch, ts, rng, velocity_loss, speed)?,
            (Some(d), false) => d.fused_loss(model, batch, ts, rng, velocity_loss)?,
        };
        if let Some(s) = fused {
            return Ok((s.plain, s.velocity, s.grads));
        }
        let (plain, velocity, speed) = match self.distiller {
            Some(d) => {
                let (p, v) = d.loss(model, batch, ts, rng, velocity_loss)?;
                (p, v, None)
            }
            None => diffusion_loss_with(model, self.sched, batch, ts, rng, true, velocity_loss, speed)?,
        };
        let mut loss = match &velocity {
            Some(v) => (&plain + (v * velocity_loss)?)?,
            None => plain.clone(),
        };
        if let Some(s) = speed {
            loss = (loss + s)?;
        }
        let grads = loss.backward()?;
        Ok((plain, velocity, grads))
    }
}

/// The normalisation a resumed run was trained with (its `stats.safetensors`), kept so
/// that fine-tuning on a rebuilt dataset (whose statistics moved) still composes with the
/// other shipped models; `None` for a new run.
fn resumed_stats(out: &std::path::Path, dim: usize) -> Result<Option<FeatureStats>, ModelError> {
    let path = out.join("stats.safetensors");
    if !(out.join("config.json").exists() && path.exists()) {
        return Ok(None);
    }
    Ok(Some(FeatureStats::load(&path, "", dim)?))
}

/// The model's configuration: a resumed run's own (with `--film` added if asked), else
/// the defaults for `kind` with the size flags applied.
fn model_config(
    args: &TrainArgs,
    resumed: Option<&CheckpointMeta>,
    kind: ModelKind,
    input_dim: usize,
    cond_dim: usize,
) -> Config {
    match resumed {
        Some(m) => {
            let mut c = m.model.clone();
            c.cond_film |= args.film;
            c
        }
        None => {
            let mut c = Config::default_for(kind, cond_dim);
            c.input_dim = input_dim;
            c.latent = args.latent.unwrap_or(c.latent);
            c.layers = args.layers.unwrap_or(c.layers);
            c.heads = args.heads.unwrap_or(c.heads);
            c.ff = args.ff.unwrap_or(c.ff);
            c
        }
    }
}

/// What `config.json` says of a run at `state`.
fn checkpoint_meta(config: &Config, kind: ModelKind, state: &TrainState, sources: &[String]) -> CheckpointMeta {
    CheckpointMeta {
        model: config.clone(),
        feature_layout_version: FEATURE_LAYOUT_VERSION,
        condition: match kind {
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
        distilled: None,
        body_parts: None,
        data: data_card(sources),
    }
}

/// What a model card says of its training data and their licences.
pub fn data_card(sources: &[String]) -> String {
    let mut licences = Vec::new();
    for s in sources {
        licences.push(match s.as_str() {
            "bandai" => "Bandai Namco Research Motion Dataset: CC BY-NC 4.0",
            "cmu" => "CMU Graphics Lab mocap (mocap.cs.cmu.edu): free for all uses; KIT-ML sentences (Plappert et al. 2016): research use with attribution",
            "beat2" => "BEAT2: non-commercial research",
            _ => "a user's own data: see its licence",
        });
    }
    let nc = sources.iter().any(|s| s == "bandai" || s == "beat2");
    format!(
        "moco dataset build shards from {sources:?} ({}): {}",
        licences.join("; "),
        if nc { "non-commercial" } else { "as its data allow" }
    )
}

/// One training batch: windows picked (speechless ones at their share), cropped, their
/// conditions kept or dropped (CFG dropout; always dropped for speechless windows), and a
/// noise level per example. The random draws come in this order, as runs always drew them.
fn draw_batch(
    set: &TrainSet,
    args: &TrainArgs,
    config: &Config,
    shape: &ValShape,
    sched: &Schedule,
    rng: &mut ChaCha8Rng,
    dev: &Device,
) -> Result<(TensorBatch, Vec<usize>), ModelError> {
    let picks: Vec<(usize, bool)> = (0..args.batch).map(|_| set.pick(args.silent_share, rng)).collect();
    let examples: Vec<Example> = picks
        .iter()
        .map(|&(i, _)| set.example(i, args.max_frames, rng))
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
    let batch = collate(&examples, shape.input_dim, shape.cond_dim, shape.token, &keep, dev)?;
    let ts: Vec<usize> = (0..args.batch).map(|_| rng.random_range(0..sched.len())).collect();
    Ok((batch, ts))
}

/// Moves the EMA weights towards the current ones by `1 − decay`.
fn update_ema(named: &[(String, Var)], ema: &mut HashMap<String, Tensor>, decay: f64) -> Result<(), ModelError> {
    for (name, var) in named {
        if let Some(e) = ema.get_mut(name) {
            // Detached, or every EMA tensor would hold the graph of all earlier ones.
            *e = ((&*e * decay)? + (var.as_tensor().detach() * (1.0 - decay))?)?.detach();
        }
    }
    Ok(())
}

/// The validation losses with and without the condition, recorded in `state`.
fn validation_step(
    model: &Denoiser,
    sched: &Schedule,
    set: &TrainSet,
    shape: &ValShape,
    dev: &Device,
    state: &mut TrainState,
) -> Result<(f64, f64), ModelError> {
    let val_loss = validate(model, sched, set, shape, 1.0, dev)?;
    let val_null = validate(model, sched, set, shape, 0.0, dev)?;
    Ok(record_validation((val_loss, val_null), state))
}

/// Records validation losses (with, without the condition) in `state`.
fn record_validation((val_loss, val_null): (f64, f64), state: &mut TrainState) -> (f64, f64) {
    state.last_val = Some(val_loss);
    state.best_val = Some(state.best_val.map_or(val_loss, |b| b.min(val_loss)));
    (val_loss, val_null)
}
