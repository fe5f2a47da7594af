//! Training the evaluator: the T2M shards' clips and captions, the symmetric InfoNCE
//! loss with near-duplicate captions masked, validation R-precision, resumable runs.

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use candle_core::{DType, Device, Result as CResult, Tensor, D};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{collate_motion, r_precision, r_precision_hits, CaptionSet, EvaluatorConfig, EvaluatorMeta, EvaluatorNet};
use crate::encode::text::TextEncoder;
use crate::model::optim::AdamW;
use crate::model::train::{TrainArgs, TrainReport};
use crate::model::ModelError;
use crate::motion::dataset::{split_shards, CaptionIndex};
use crate::motion::features::{BODY_DIM, FEATURE_LAYOUT_VERSION};
use crate::motion::stats::FeatureStats;

/// Clips of the T2M shards for the evaluator: raw body features, windows, captions.
struct EvalSet {
    /// Raw body features of all clips, `frames × 205` concatenated.
    body: Vec<f32>,
    /// (first frame, length, clip) of training windows.
    windows: Vec<(usize, usize, usize)>,
    /// Per clip: its caption ids and its (first frame, frames).
    clip_captions: Vec<Vec<usize>>,
    clip_span: Vec<(usize, usize)>,
}

fn load_set(dir: &Path, sources: &[String], split: &str, captions: &mut CaptionIndex) -> Result<EvalSet, ModelError> {
    let mut set = EvalSet {
        body: Vec::new(),
        windows: Vec::new(),
        clip_captions: Vec::new(),
        clip_span: Vec::new(),
    };
    for shard in split_shards(dir, sources, split) {
        let shard = shard?;
        let frame0 = set.body.len() / BODY_DIM;
        let clip0 = set.clip_captions.len();
        set.body.extend_from_slice(&shard.body);
        for clip in &shard.clips {
            let ids = clip.captions.iter().map(|c| captions.id(c)).collect();
            set.clip_captions.push(ids);
            set.clip_span.push((frame0 + clip.frame_offset, clip.frames));
        }
        set.windows
            .extend(shard.windows.iter().map(|&(s, l, c)| (s + frame0, l, c + clip0)));
    }
    if set.windows.is_empty() {
        return Err(ModelError::Invalid(format!(
            "no {split} clips for the evaluator in {} (sources {sources:?}): run `moco dataset build` first",
            dir.display()
        )));
    }
    Ok(set)
}

#[derive(Serialize, Deserialize, Default, Clone)]
struct EvalTrainState {
    step: usize,
    minutes: f64,
    last_train: Option<f64>,
    last_val: Option<f64>,
    val_r1: Option<f64>,
    val_r3: Option<f64>,
    val_queries: usize,
}

/// Symmetric InfoNCE over a batch; `dup[i][j]` excludes near-duplicate captions as
/// negatives (the diagonal always counts).
fn info_nce(m: &Tensor, t: &Tensor, dup: &[Vec<bool>], temperature: f32) -> CResult<Tensor> {
    let b = dup.len();
    let logits = (m.matmul(&t.t()?)? / temperature as f64)?;
    let bias: Vec<f32> = (0..b)
        .flat_map(|i| (0..b).map(move |j| (i, j)))
        .map(|(i, j)| if i != j && dup[i][j] { -1e9 } else { 0.0 })
        .collect();
    let bias = Tensor::from_vec(bias, (b, b), m.device())?;
    let eye: Vec<f32> = (0..b * b).map(|k| if k / b == k % b { 1.0 } else { 0.0 }).collect();
    let eye = Tensor::from_vec(eye, (b, b), m.device())?;
    let l = (logits + bias)?;
    let m2t = candle_nn::ops::log_softmax(&l, D::Minus1)?;
    let t2m = candle_nn::ops::log_softmax(&l.t()?, D::Minus1)?;
    let pick = |x: &Tensor| -> CResult<Tensor> { (x * &eye)?.sum_all()? / b as f64 };
    (pick(&m2t)? + pick(&t2m)?)? * -0.5
}

fn learning_rate(args: &TrainArgs, step: usize) -> f64 {
    if step < args.warmup {
        return args.lr * (step + 1) as f64 / args.warmup.max(1) as f64;
    }
    let p = ((step - args.warmup) as f64 / (args.steps.saturating_sub(args.warmup).max(1)) as f64).min(1.0);
    args.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()))
}

/// The held-out queries: each val clip's centre crop (up to `max_frames`) with its first
/// caption.
fn val_queries(set: &EvalSet, cfg: &EvaluatorConfig) -> (Vec<Vec<f32>>, Vec<usize>) {
    let mut crops = Vec::new();
    let mut gt = Vec::new();
    for (c, &(start, frames)) in set.clip_span.iter().enumerate() {
        let len = frames.min(cfg.max_frames);
        let s = start + (frames - len) / 2;
        crops.push(set.body[s * BODY_DIM..(s + len) * BODY_DIM].to_vec());
        gt.push(set.clip_captions[c][0]);
    }
    (crops, gt)
}

/// Validation: InfoNCE on batches of the held-out queries and motion→text R1/R3 against
/// pools of 32 captions (each query's own + 31 of the other val captions).
fn validate(
    net: &EvaluatorNet,
    stats: &FeatureStats,
    queries: &(Vec<Vec<f32>>, Vec<usize>),
    caption_embs: &[Vec<f32>],
    dup: &dyn Fn(usize, usize) -> bool,
) -> Result<(f64, f64, f64, usize), ModelError> {
    let cfg = &net.config;
    let (crops, gt) = queries;
    let mut motion_embs = Vec::new();
    for chunk in crops.chunks(64) {
        let normed: Vec<Vec<f32>> = chunk
            .iter()
            .map(|c| {
                let mut c = c.clone();
                stats.normalize(&mut c);
                c
            })
            .collect();
        let (x, mask) = collate_motion(&normed, cfg, &net.device)?;
        motion_embs.extend(net.embed_motion(&x, &mask, false)?.to_vec2::<f32>()?);
    }
    // Text side over the captions the queries use.
    let mut used: Vec<usize> = gt.clone();
    used.sort_unstable();
    used.dedup();
    let pos: HashMap<usize, usize> = used.iter().enumerate().map(|(i, &c)| (c, i)).collect();
    let flat: Vec<f32> = used.iter().flat_map(|&c| caption_embs[c].clone()).collect();
    let t = Tensor::from_vec(flat, (used.len(), cfg.text_dim), &net.device)?;
    let text_embs = net.embed_text(&t, false)?.to_vec2::<f32>()?;
    let local_gt: Vec<usize> = gt.iter().map(|c| pos[c]).collect();
    let (r1, r3, n) = r_precision(&r_precision_hits(
        &motion_embs,
        &local_gt,
        &text_embs,
        &|a, b| dup(used[a], used[b]),
        32,
        7,
    ));
    // Loss over consecutive batches of 32 queries.
    let (mut total, mut count) = (0.0, 0usize);
    for start in (0..gt.len()).step_by(32) {
        let end = (start + 32).min(gt.len());
        if end - start < 2 {
            continue;
        }
        let rows: Vec<usize> = (start..end).collect();
        let m = Tensor::from_vec(
            rows.iter().flat_map(|&i| motion_embs[i].clone()).collect::<Vec<_>>(),
            (rows.len(), cfg.embed_dim),
            &net.device,
        )?;
        let tt = Tensor::from_vec(
            rows.iter()
                .flat_map(|&i| text_embs[local_gt[i]].clone())
                .collect::<Vec<_>>(),
            (rows.len(), cfg.embed_dim),
            &net.device,
        )?;
        let d: Vec<Vec<bool>> = rows
            .iter()
            .map(|&i| rows.iter().map(|&j| dup(gt[i], gt[j])).collect())
            .collect();
        total += info_nce(&m, &tt, &d, cfg.temperature)?.to_scalar::<f32>()? as f64 * rows.len() as f64;
        count += rows.len();
    }
    Ok((total / count.max(1) as f64, r1, r3, n))
}

/// `moco train --model evaluator`: trains (or resumes) the evaluator on the T2M shards
/// (default sources bandai, cmu). Uses `--batch` (default 32; 64 recommended), `--lr`,
/// `--steps`, `--warmup`, `--max-minutes`, `--checkpoint-every`, `--val-every`,
/// `--latent`, `--layers`, `--heads`, `--ff`, `--seed`.
pub fn train(args: &TrainArgs) -> Result<TrainReport, ModelError> {
    let started = Instant::now();
    let dev = Device::Cpu;
    let data = args.data.clone().unwrap_or_else(crate::motion::dataset::default_shards);
    let sources = args
        .sources
        .clone()
        .unwrap_or_else(|| vec!["bandai".to_string(), "cmu".to_string()]);
    std::fs::create_dir_all(&args.out).map_err(|e| ModelError::file(&args.out, e.to_string()))?;
    let stats = FeatureStats::load(&data.join("stats.safetensors"), "body_", BODY_DIM)?;
    let text = TextEncoder::load_default()?;
    let mut captions = CaptionIndex::default();
    let train_set = load_set(&data, &sources, "train", &mut captions)?;
    let val_set = load_set(&data, &sources, "val", &mut captions).ok();
    let refs: Vec<&str> = captions.captions.iter().map(String::as_str).collect();
    let caption_embs = text.embed_batch(&refs)?;

    let cfg_path = args.out.join("config.json");
    let resumed: Option<EvaluatorMeta> = std::fs::read_to_string(&cfg_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let config = evaluator_config(args, resumed.as_ref());
    let all_clips: Vec<Vec<usize>> = train_set
        .clip_captions
        .iter()
        .chain(val_set.iter().flat_map(|v| v.clip_captions.iter()))
        .cloned()
        .collect();
    let caption_set = CaptionSet::new(captions.captions, caption_embs, &all_clips, config.duplicate_threshold);
    let dups = Duplicates {
        set: &caption_set,
        cache: Default::default(),
    };

    let varmap = VarMap::new();
    let net = EvaluatorNet::new(config.clone(), VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
    let named = crate::model::train::named_vars(&varmap)?;
    let mut opt = AdamW::new(named.clone(), 0.01)?;
    let checkpoint = EvalCheckpoint {
        out: &args.out,
        cfg_path,
        state_path: args.out.join("train_state.safetensors"),
        weights_path: args.out.join("model.safetensors"),
        named: &named,
        config: &config,
        data_note: format!(
            "moco dataset build shards from {sources:?} (Bandai Namco CC BY-NC 4.0, CMU free): non-commercial"
        ),
    };
    let state = checkpoint.resume(&mut opt, resumed.as_ref(), &dev)?;
    let queries = val_set.as_ref().map(|v| val_queries(v, &config));
    let csv_path = args.out.join("loss.csv");
    // Rows past the checkpoint are logged again by this run; see `AppendLog`.
    let resume_step = (state.step > 0).then_some(state.step as u64);
    let csv = crate::fsio::AppendLog::open(
        &csv_path,
        "step,minutes,lr,train_loss,val_loss,val_r1,val_r3",
        resume_step,
    )
    .map_err(|e| ModelError::file(&csv_path, e.message))?;
    FeatureStats::save_many(&[("", &stats)], &args.out.join("stats.safetensors"))?;
    let run = EvalLoop {
        args,
        started,
        dev: &dev,
        net: &net,
        stats: &stats,
        train_set: &train_set,
        queries: queries.as_ref(),
        dups: &dups,
        checkpoint: &checkpoint,
    };
    let state = run.run(state, &mut opt, csv, &csv_path)?;
    Ok(TrainReport {
        steps: state.step,
        train_loss: state.last_train.unwrap_or(f64::NAN),
        val_loss: state.last_val,
        out: args.out.clone(),
    })
}

/// A resumed run's configuration, else the defaults with the size flags applied.
fn evaluator_config(args: &TrainArgs, resumed: Option<&EvaluatorMeta>) -> EvaluatorConfig {
    match resumed {
        Some(m) => m.config.clone(),
        None => {
            let mut c = EvaluatorConfig::default();
            c.latent = args.latent.unwrap_or(c.latent);
            c.layers = args.layers.unwrap_or(c.layers);
            c.heads = args.heads.unwrap_or(c.heads);
            c.ff = args.ff.unwrap_or(c.ff);
            c.max_frames = args.max_frames.min(c.max_frames);
            c
        }
    }
}

/// Whether two captions are near duplicates, each pair worked out once.
struct Duplicates<'a> {
    set: &'a CaptionSet,
    cache: std::cell::RefCell<HashMap<(usize, usize), bool>>,
}

impl Duplicates<'_> {
    fn of(&self, a: usize, b: usize) -> bool {
        let key = (a.min(b), a.max(b));
        if let Some(&v) = self.cache.borrow().get(&key) {
            return v;
        }
        let v = self.set.duplicate(a, b);
        self.cache.borrow_mut().insert(key, v);
        v
    }
}

/// Where the evaluator's checkpoints go, and what its model card says.
struct EvalCheckpoint<'a> {
    out: &'a Path,
    cfg_path: std::path::PathBuf,
    state_path: std::path::PathBuf,
    weights_path: std::path::PathBuf,
    named: &'a [(String, candle_core::Var)],
    config: &'a EvaluatorConfig,
    data_note: String,
}

impl EvalCheckpoint<'_> {
    /// The run's state and weights: its last checkpoint's (with the optimiser's), else
    /// a shipped model's (with a fresh optimiser), else a new run's.
    fn resume(
        &self,
        opt: &mut AdamW,
        resumed: Option<&EvaluatorMeta>,
        dev: &Device,
    ) -> Result<EvalTrainState, ModelError> {
        let (state_path, weights_path) = (&self.state_path, &self.weights_path);
        let mut state = EvalTrainState::default();
        if state_path.exists() {
            let t = candle_core::safetensors::load(state_path, dev)
                .map_err(|e| ModelError::file(state_path, e.to_string()))?;
            state =
                serde_json::from_str(&std::fs::read_to_string(self.out.join("train_state.json")).unwrap_or_default())
                    .unwrap_or_default();
            crate::model::train::set_vars(self.named, &t, state_path, "w.", &|_| false)?;
            opt.load_state(&t, state.step, &|_| false)
                .map_err(|e| ModelError::file(state_path, e.to_string()))?;
        } else if let (Some(meta), true) = (resumed, weights_path.exists()) {
            // Only the shipped weights (a clean clone): continue with a fresh optimiser.
            let t = candle_core::safetensors::load(weights_path, dev)
                .map_err(|e| ModelError::file(weights_path, e.to_string()))?;
            crate::model::train::set_vars(self.named, &t, weights_path, "", &|_| false)?;
            state.step = meta.trained_steps;
            state.minutes = meta.trained_minutes;
            // Fresh moments need fresh bias correction: counting from the run's step would
            // scale the first updates by up to 1/sqrt(1 - beta2) (about 3x).
            opt.step = 0;
        }
        Ok(state)
    }

    fn write(&self, state: &EvalTrainState, opt: &AdamW) -> Result<(), ModelError> {
        let cfg_path = &self.cfg_path;
        let mut weights: HashMap<String, Tensor> = HashMap::new();
        let mut all: HashMap<String, Tensor> = HashMap::new();
        for (name, var) in self.named {
            weights.insert(name.clone(), var.as_tensor().clone());
            all.insert(format!("w.{name}"), var.as_tensor().clone());
        }
        for (k, v) in opt.state() {
            all.insert(k, v);
        }
        crate::model::checkpoint::save_tensors(&all, &self.state_path)?;
        crate::model::checkpoint::save_tensors(&weights, &self.weights_path)?;
        let meta = EvaluatorMeta {
            kind: "evaluator".into(),
            config: self.config.clone(),
            feature_layout_version: FEATURE_LAYOUT_VERSION,
            stats: "stats.safetensors".into(),
            text_encoder: "all-MiniLM-L6-v2 sentence embedding (384), frozen".into(),
            trained_steps: state.step,
            trained_minutes: state.minutes,
            train_loss: state.last_train,
            val_loss: state.last_val,
            val_r1: state.val_r1,
            val_r3: state.val_r3,
            val_queries: state.val_queries,
            data: self.data_note.clone(),
        };
        let json = serde_json::to_string_pretty(&meta).map_err(|e| ModelError::file(cfg_path, e.to_string()))?;
        crate::fsio::write_atomic(cfg_path, json.as_bytes()).map_err(|e| ModelError::file(cfg_path, e.message))?;
        let sj = serde_json::to_string(state).map_err(|e| ModelError::Invalid(e.to_string()))?;
        let state_json = self.out.join("train_state.json");
        crate::fsio::write_atomic(&state_json, sj.as_bytes()).map_err(|e| ModelError::file(&state_json, e.message))
    }
}

/// The evaluator's training loop and what it reads.
struct EvalLoop<'a> {
    args: &'a TrainArgs,
    started: Instant,
    dev: &'a Device,
    net: &'a EvaluatorNet,
    stats: &'a FeatureStats,
    train_set: &'a EvalSet,
    queries: Option<&'a (Vec<Vec<f32>>, Vec<usize>)>,
    dups: &'a Duplicates<'a>,
    checkpoint: &'a EvalCheckpoint<'a>,
}

impl EvalLoop<'_> {
    /// Steps from `state` until `--steps` or `--max-minutes`, validating, logging to
    /// `csv` and checkpointing as it goes and once at the end; the state it reached.
    fn run(
        &self,
        mut state: EvalTrainState,
        opt: &mut AdamW,
        mut csv: crate::fsio::AppendLog,
        csv_path: &Path,
    ) -> Result<EvalTrainState, ModelError> {
        let args = self.args;
        let caption_embs = &self.dups.set.embeddings;
        let dup = |a: usize, b: usize| self.dups.of(a, b);
        let mut rng = ChaCha8Rng::seed_from_u64(args.seed.wrapping_add(state.step as u64 * 7919));
        let val_every = args.val_every.unwrap_or(200).max(1);
        let deadline = args.max_minutes.map(|m| m * 60.0);
        let minutes_before = state.minutes;
        let (mut running, mut running_n) = (0.0f64, 0usize);
        while state.step < args.steps {
            if deadline.is_some_and(|d| self.started.elapsed().as_secs_f64() > d) {
                break;
            }
            let loss = self.batch_loss(&mut rng)?;
            let grads = loss.backward()?;
            let lr = learning_rate(args, state.step);
            opt.step(&grads, lr, 1.0)?;
            running += loss.to_scalar::<f32>()? as f64;
            running_n += 1;
            state.step += 1;
            state.minutes = minutes_before + self.started.elapsed().as_secs_f64() / 60.0;
            let mut val = None;
            if state.step.is_multiple_of(val_every) || state.step == args.steps {
                if let Some(q) = self.queries {
                    let v = validate(self.net, self.stats, q, caption_embs, &dup)?;
                    state.last_val = Some(v.0);
                    state.val_r1 = Some(v.1);
                    state.val_r3 = Some(v.2);
                    state.val_queries = v.3;
                    val = Some(v);
                }
            }
            if state.step.is_multiple_of(10) || val.is_some() {
                let train_loss = running / running_n.max(1) as f64;
                state.last_train = Some(train_loss);
                log_row(&mut csv, csv_path, &state, lr, train_loss, val)?;
                running = 0.0;
                running_n = 0;
            }
            if state.step.is_multiple_of(args.checkpoint_every.max(1)) {
                self.checkpoint.write(&state, opt)?;
            }
        }
        self.checkpoint.write(&state, opt)?;
        Ok(state)
    }

    /// The InfoNCE loss of one batch: random crops of random training windows, each
    /// with one of its clip's captions. The random draws come in this order, as runs
    /// always drew them.
    fn batch_loss(&self, rng: &mut ChaCha8Rng) -> Result<Tensor, ModelError> {
        let (set, config) = (self.train_set, self.checkpoint.config);
        let batch = self.args.batch;
        let mut crops = Vec::with_capacity(batch);
        let mut caps = Vec::with_capacity(batch);
        for _ in 0..batch {
            let (s, len, clip) = set.windows[rng.random_range(0..set.windows.len())];
            let hi = len.min(config.max_frames);
            let lo = config.min_frames.min(hi);
            let crop = rng.random_range(lo..=hi);
            let a = s + rng.random_range(0..=len - crop);
            let mut c = set.body[a * BODY_DIM..(a + crop) * BODY_DIM].to_vec();
            self.stats.normalize(&mut c);
            crops.push(c);
            let ids = &set.clip_captions[clip];
            caps.push(ids[rng.random_range(0..ids.len())]);
        }
        let (x, mask) = collate_motion(&crops, config, self.dev)?;
        let caption_embs = &self.dups.set.embeddings;
        let flat: Vec<f32> = caps.iter().flat_map(|&c| caption_embs[c].clone()).collect();
        let t = Tensor::from_vec(flat, (caps.len(), config.text_dim), self.dev)?;
        let d: Vec<Vec<bool>> = caps
            .iter()
            .map(|&i| caps.iter().map(|&j| self.dups.of(i, j)).collect())
            .collect();
        let m_emb = self.net.embed_motion(&x, &mask, true)?;
        let t_emb = self.net.embed_text(&t, true)?;
        Ok(info_nce(&m_emb, &t_emb, &d, config.temperature)?)
    }
}

/// One row of loss.csv, and a line on stderr when it carries a validation.
fn log_row(
    csv: &mut crate::fsio::AppendLog,
    csv_path: &Path,
    state: &EvalTrainState,
    lr: f64,
    train_loss: f64,
    val: Option<(f64, f64, f64, usize)>,
) -> Result<(), ModelError> {
    let fmt = |x: Option<f64>| x.map(|v| format!("{v:.5}")).unwrap_or_default();
    csv.line(&format!(
        "{},{:.3},{:.6},{:.5},{},{},{}",
        state.step,
        state.minutes,
        lr,
        train_loss,
        fmt(val.map(|v| v.0)),
        fmt(val.map(|v| v.1)),
        fmt(val.map(|v| v.2)),
    ))
    .map_err(|e| ModelError::file(csv_path, e.message))?;
    if let Some(v) = val {
        eprintln!(
            "step {} train {:.4} val {:.4} R1 {:.3} R3 {:.3} ({} queries)",
            state.step, train_loss, v.0, v.1, v.2, v.3
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn info_nce_is_low_for_matching_pairs_and_masks_duplicates() {
        let dev = Device::Cpu;
        let e = Tensor::from_vec(vec![1.0f32, 0.0, 0.0, 1.0], (2, 2), &dev).unwrap();
        let swapped = Tensor::from_vec(vec![0.0f32, 1.0, 1.0, 0.0], (2, 2), &dev).unwrap();
        let no = vec![vec![false; 2]; 2];
        let good = info_nce(&e, &e, &no, 0.1).unwrap().to_scalar::<f32>().unwrap();
        let bad = info_nce(&e, &swapped, &no, 0.1).unwrap().to_scalar::<f32>().unwrap();
        assert!(good < 1e-3 && bad > 5.0, "{good} {bad}");
        // Masking the only negative leaves nothing to contrast: zero loss.
        let all = vec![vec![true; 2]; 2];
        let masked = info_nce(&e, &swapped, &all, 0.1).unwrap().to_scalar::<f32>().unwrap();
        assert!(masked.abs() < 1e-4, "{masked}");
    }
}
