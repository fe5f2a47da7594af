//! A TMR-like contrastive text–motion evaluator: the yardstick for text-to-motion
//! R-precision and FID (paper §4.2). A motion encoder (pairs of body-feature frames →
//! tokens, a small pre-LN transformer with a summary token) and a text projection (the
//! frozen MiniLM sentence embedding through a two-layer MLP) map into one unit-length
//! embedding space, trained with a symmetric InfoNCE loss at a fixed temperature. As in
//! TMR, captions that are near-duplicates of a row's own caption (MiniLM cosine above
//! `duplicate_threshold`) are not used as its negatives: several clips share one label.
//!
//! Checkpoint folder (`models/evaluator/`): `config.json` ([`EvaluatorMeta`]),
//! `model.safetensors` (weights), `stats.safetensors` (the body-feature normalisation it
//! was trained with), `loss.csv`; `train_state.*` for resuming (not committed).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Module, Result as CResult, Tensor, D};
use candle_nn::{linear, LayerNorm, Linear, VarBuilder, VarMap};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::denoiser::{dropout, ln, sinusoidal};
use super::optim::AdamW;
use super::train::{TrainArgs, TrainReport};
use super::ModelError;
use crate::encode::text::{cosine, TextEncoder, TEXT_DIM};
use crate::motion::dataset::{split_shards, CaptionIndex};
use crate::motion::features::{BODY_DIM, FEATURE_LAYOUT_VERSION};
use crate::motion::stats::FeatureStats;

/// Sizes and loss settings of the evaluator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvaluatorConfig {
    /// Body features per frame (205).
    pub input_dim: usize,
    /// Sentence-embedding width (384, MiniLM).
    pub text_dim: usize,
    /// Consecutive frames merged into one token (halves the sequence at 20 fps).
    pub frames_per_token: usize,
    pub latent: usize,
    pub layers: usize,
    pub heads: usize,
    pub ff: usize,
    /// Width of the shared embedding space.
    pub embed_dim: usize,
    pub dropout: f32,
    /// InfoNCE temperature τ (TMR: 0.1).
    pub temperature: f32,
    /// Training crops are between these lengths (frames at 20 fps); longer motions are
    /// embedded from their centre `max_frames`.
    pub min_frames: usize,
    pub max_frames: usize,
    /// MiniLM cosine above which two captions count as the same description (see
    /// [`CaptionSet`]).
    pub duplicate_threshold: f32,
}

impl Default for EvaluatorConfig {
    fn default() -> Self {
        EvaluatorConfig {
            input_dim: BODY_DIM,
            text_dim: TEXT_DIM,
            frames_per_token: 2,
            latent: 128,
            layers: 3,
            heads: 4,
            ff: 256,
            embed_dim: 128,
            dropout: 0.1,
            temperature: 0.1,
            min_frames: 30,
            max_frames: 120,
            duplicate_threshold: 0.95,
        }
    }
}

/// What `config.json` of an evaluator holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvaluatorMeta {
    /// Always "evaluator" (tells it apart from a denoiser's config).
    pub kind: String,
    pub config: EvaluatorConfig,
    pub feature_layout_version: u32,
    /// Normalisation file, relative to the folder.
    pub stats: String,
    pub text_encoder: String,
    pub trained_steps: usize,
    pub trained_minutes: f64,
    pub train_loss: Option<f64>,
    pub val_loss: Option<f64>,
    /// Motion→text retrieval on the held-out clips, each against 31 other captions.
    pub val_r1: Option<f64>,
    pub val_r3: Option<f64>,
    pub val_queries: usize,
    pub data: String,
}

/// Pre-LN self-attention block with an additive key mask.
struct Block {
    ln1: LayerNorm,
    qkv: Linear,
    out: Linear,
    ln2: LayerNorm,
    ff1: Linear,
    ff2: Linear,
    heads: usize,
}

impl Block {
    fn new(cfg: &EvaluatorConfig, vb: VarBuilder) -> CResult<Block> {
        let d = cfg.latent;
        Ok(Block {
            ln1: ln(d, vb.pp("ln1"))?,
            qkv: linear(d, 3 * d, vb.pp("qkv"))?,
            out: linear(d, d, vb.pp("out"))?,
            ln2: ln(d, vb.pp("ln2"))?,
            ff1: linear(d, cfg.ff, vb.pp("ff1"))?,
            ff2: linear(cfg.ff, d, vb.pp("ff2"))?,
            heads: cfg.heads,
        })
    }

    fn forward(&self, x: &Tensor, key_bias: &Tensor, p: f32, train: bool) -> CResult<Tensor> {
        let (b, t, d) = x.dims3()?;
        let dh = d / self.heads;
        let h = self.ln1.forward(x)?;
        let qkv = self.qkv.forward(&h)?.reshape((b, t, 3, self.heads, dh))?;
        let part = |i: usize| -> CResult<Tensor> { qkv.narrow(2, i, 1)?.squeeze(2)?.transpose(1, 2)?.contiguous() };
        let (q, k, v) = (part(0)?, part(1)?, part(2)?);
        let att = (q.matmul(&k.t()?)? / (dh as f64).sqrt())?;
        let att = att.broadcast_add(&key_bias.reshape((b, 1, 1, t))?)?;
        let att = candle_nn::ops::softmax_last_dim(&att)?;
        let o = att.matmul(&v)?.transpose(1, 2)?.reshape((b, t, d))?;
        let x = (x + dropout(&self.out.forward(&o)?, p, train)?)?;
        let h = self.ln2.forward(&x)?;
        let h = self
            .ff2
            .forward(&dropout(&self.ff1.forward(&h)?.gelu_erf()?, p, train)?)?;
        &x + dropout(&h, p, train)?
    }
}

/// The two encoders.
pub struct EvaluatorNet {
    pub config: EvaluatorConfig,
    input: Linear,
    summary: Tensor,
    blocks: Vec<Block>,
    ln_out: LayerNorm,
    motion_out: Linear,
    text1: Linear,
    text2: Linear,
    device: Device,
}

fn unit_rows(x: &Tensor) -> CResult<Tensor> {
    let n = (x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()? + 1e-8)?;
    x.broadcast_div(&n)
}

impl EvaluatorNet {
    /// Builds the network; over a checkpoint, every tensor's name and shape is checked.
    pub fn new(config: EvaluatorConfig, vb: VarBuilder) -> CResult<EvaluatorNet> {
        let d = config.latent;
        let vm = vb.pp("motion");
        let blocks = (0..config.layers)
            .map(|i| Block::new(&config, vm.pp(format!("blocks.{i}"))))
            .collect::<CResult<_>>()?;
        Ok(EvaluatorNet {
            input: linear(config.input_dim * config.frames_per_token, d, vm.pp("input"))?,
            summary: vm.get_with_hints((1, 1, d), "summary", candle_nn::Init::Randn { mean: 0.0, stdev: 0.02 })?,
            blocks,
            ln_out: ln(d, vm.pp("ln_out"))?,
            motion_out: linear(d, config.embed_dim, vm.pp("out"))?,
            text1: linear(config.text_dim, d, vb.pp("text.fc1"))?,
            text2: linear(d, config.embed_dim, vb.pp("text.fc2"))?,
            device: vb.device().clone(),
            config,
        })
    }

    /// Unit motion embeddings `(B, E)` of normalised features `(B, T, 205)` with frame
    /// mask `(B, T)`; `T` must be a multiple of `frames_per_token`.
    pub fn embed_motion(&self, x: &Tensor, mask: &Tensor, train: bool) -> CResult<Tensor> {
        let cfg = &self.config;
        let (b, t, f) = x.dims3()?;
        let k = cfg.frames_per_token;
        let n = t / k;
        let tokens = x.reshape((b, n, k * f))?;
        // A token is real if any of its frames is.
        let tok_mask = mask.reshape((b, n, k))?.max(D::Minus1)?;
        let h = self.input.forward(&tokens)?.broadcast_add(&sinusoidal(
            &(0..n).map(|p| p as f32).collect::<Vec<_>>(),
            cfg.latent,
            &self.device,
        )?)?;
        let s = self.summary.broadcast_as((b, 1, cfg.latent))?.contiguous()?;
        let mut h = Tensor::cat(&[s, h], 1)?;
        let bias = Tensor::cat(
            &[
                Tensor::zeros((b, 1), DType::F32, &self.device)?,
                ((tok_mask.to_dtype(DType::F32)? - 1.0)? * 1e9)?,
            ],
            1,
        )?;
        for block in &self.blocks {
            h = block.forward(&h, &bias, cfg.dropout, train)?;
        }
        let summary = self.ln_out.forward(&h.narrow(1, 0, 1)?.squeeze(1)?)?;
        unit_rows(&self.motion_out.forward(&summary)?)
    }

    /// Unit text embeddings `(B, E)` of MiniLM sentence embeddings `(B, 384)`.
    pub fn embed_text(&self, text: &Tensor, train: bool) -> CResult<Tensor> {
        let h = dropout(&self.text1.forward(text)?.gelu_erf()?, self.config.dropout, train)?;
        unit_rows(&self.text2.forward(&h)?)
    }
}

/// A loaded evaluator with its normalisation.
pub struct Evaluator {
    pub dir: PathBuf,
    pub meta: EvaluatorMeta,
    pub net: EvaluatorNet,
    pub stats: FeatureStats,
}

impl Evaluator {
    /// Loads `dir` (config.json, model.safetensors, stats.safetensors).
    pub fn load(dir: &Path) -> Result<Evaluator, ModelError> {
        let cfg_path = dir.join("config.json");
        let text = std::fs::read_to_string(&cfg_path).map_err(|e| {
            ModelError::file(
                &cfg_path,
                format!(
                    "{e}: train it with `moco train --model evaluator --out {}`",
                    dir.display()
                ),
            )
        })?;
        let meta: EvaluatorMeta =
            serde_json::from_str(&text).map_err(|e| ModelError::file(&cfg_path, format!("invalid: {e}")))?;
        if meta.kind != "evaluator" {
            return Err(ModelError::file(
                &cfg_path,
                format!("kind {:?} is not an evaluator", meta.kind),
            ));
        }
        if meta.feature_layout_version != FEATURE_LAYOUT_VERSION {
            return Err(ModelError::file(
                &cfg_path,
                format!(
                    "feature layout version {} but this build uses {FEATURE_LAYOUT_VERSION}: retrain the evaluator",
                    meta.feature_layout_version
                ),
            ));
        }
        let weights = dir.join("model.safetensors");
        if !weights.exists() {
            return Err(ModelError::file(&weights, "missing"));
        }
        // SAFETY: read-only memory map of a file we do not modify while it is mapped.
        let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&weights], DType::F32, &Device::Cpu) }
            .map_err(|e| ModelError::file(&weights, format!("not a safetensors file: {e}")))?;
        let net = EvaluatorNet::new(meta.config.clone(), vb).map_err(|e| ModelError::file(&weights, e.to_string()))?;
        let stats = FeatureStats::load(&dir.join(&meta.stats), "", meta.config.input_dim)?;
        Ok(Evaluator {
            dir: dir.to_path_buf(),
            meta,
            net,
            stats,
        })
    }

    /// Embeddings of motions given as raw (denormalised) body features, `frames × 205`
    /// each; motions longer than `max_frames` are embedded from their centre.
    pub fn embed_motions(&self, motions: &[&[f32]]) -> Result<Vec<Vec<f32>>, ModelError> {
        let cfg = &self.net.config;
        let mut out = Vec::with_capacity(motions.len());
        for chunk in motions.chunks(64) {
            let crops: Vec<Vec<f32>> = chunk
                .iter()
                .map(|m| {
                    let frames = m.len() / cfg.input_dim;
                    let len = frames.min(cfg.max_frames);
                    let s = (frames - len) / 2;
                    let mut c = m[s * cfg.input_dim..(s + len) * cfg.input_dim].to_vec();
                    self.stats.normalize(&mut c);
                    c
                })
                .collect();
            let (x, mask) = collate_motion(&crops, cfg, &self.net.device)?;
            out.extend(self.net.embed_motion(&x, &mask, false)?.to_vec2::<f32>()?);
        }
        Ok(out)
    }

    /// Embeddings of texts given as MiniLM sentence embeddings.
    pub fn embed_texts(&self, sentence_embeddings: &[Vec<f32>]) -> Result<Vec<Vec<f32>>, ModelError> {
        let mut out = Vec::with_capacity(sentence_embeddings.len());
        for chunk in sentence_embeddings.chunks(256) {
            let flat: Vec<f32> = chunk.iter().flatten().copied().collect();
            let t = Tensor::from_vec(flat, (chunk.len(), self.net.config.text_dim), &self.net.device)?;
            out.extend(self.net.embed_text(&t, false)?.to_vec2::<f32>()?);
        }
        Ok(out)
    }
}

/// Pads normalised crops (`frames × 205` each) to one length, a multiple of
/// `frames_per_token`: `(B, T, 205)` and the frame mask `(B, T)`.
fn collate_motion(crops: &[Vec<f32>], cfg: &EvaluatorConfig, dev: &Device) -> CResult<(Tensor, Tensor)> {
    let f = cfg.input_dim;
    let k = cfg.frames_per_token.max(1);
    let longest = crops.iter().map(|c| c.len() / f).max().unwrap_or(1).max(1);
    let t = longest.div_ceil(k) * k;
    let b = crops.len();
    let mut x = vec![0.0f32; b * t * f];
    let mut mask = vec![0.0f32; b * t];
    for (i, c) in crops.iter().enumerate() {
        let n = c.len() / f;
        x[i * t * f..i * t * f + n * f].copy_from_slice(&c[..n * f]);
        mask[i * t..i * t + n].fill(1.0);
    }
    Ok((
        Tensor::from_vec(x, (b, t, f), dev)?,
        Tensor::from_vec(mask, (b, t), dev)?,
    ))
}

/// Motion→text retrieval in pools of `pool` captions (the HumanML3D/TMR protocol's
/// batches of 32): for every query motion `i`, its own caption `gt[i]` (an index into
/// `texts`) and `pool − 1` others drawn (seeded) from `texts`, none a near-duplicate of
/// the query's caption (`duplicate(a, b)`), are ranked by cosine to the motion. Returns
/// the share of queries whose caption ranks first and in the top three (0–1), and the
/// number of queries.
pub fn r_precision(
    motions: &[Vec<f32>],
    gt: &[usize],
    texts: &[Vec<f32>],
    duplicate: &dyn Fn(usize, usize) -> bool,
    pool: usize,
    seed: u64,
) -> (f64, f64, usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut top1, mut top3, mut n) = (0usize, 0usize, 0usize);
    for (m, &g) in motions.iter().zip(gt) {
        let mut others: Vec<usize> = (0..texts.len()).filter(|&j| j != g && !duplicate(g, j)).collect();
        if others.is_empty() {
            continue;
        }
        others.shuffle(&mut rng);
        others.truncate(pool.saturating_sub(1));
        let own = cosine(m, &texts[g]);
        let better = others.iter().filter(|&&j| cosine(m, &texts[j]) >= own).count();
        n += 1;
        if better == 0 {
            top1 += 1;
        }
        if better < 3 {
            top3 += 1;
        }
    }
    let k = n.max(1) as f64;
    (top1 as f64 / k, top3 as f64 / k, n)
}

/// The captions of a dataset with what decides which are "the same description":
/// phrasings of one clip's labels (every clip lists all its phrasings) are; so are two
/// captions whose MiniLM cosine exceeds the threshold, unless they differ in the words
/// left/right, which MiniLM barely sees ("waves the right hand" vs "the left hand":
/// 0.976) and the mirrored data depends on.
pub struct CaptionSet {
    pub captions: Vec<String>,
    /// MiniLM sentence embeddings, one per caption.
    pub embeddings: Vec<Vec<f32>>,
    group: Vec<usize>,
    sides: Vec<u8>,
    threshold: f32,
}

fn side_words(caption: &str) -> u8 {
    caption
        .split(|c: char| !c.is_alphanumeric())
        .fold(0u8, |acc, w| match w {
            "left" => acc | 1,
            "right" => acc | 2,
            _ => acc,
        })
}

impl CaptionSet {
    /// `clip_captions`: per clip, the ids of its captions (phrasings of one label).
    pub fn new(
        captions: Vec<String>,
        embeddings: Vec<Vec<f32>>,
        clip_captions: &[Vec<usize>],
        threshold: f32,
    ) -> CaptionSet {
        // Union-find over the phrasings listed together by some clip.
        let mut parent: Vec<usize> = (0..captions.len()).collect();
        fn root(p: &mut [usize], mut i: usize) -> usize {
            while p[i] != i {
                p[i] = p[p[i]];
                i = p[i];
            }
            i
        }
        for ids in clip_captions {
            for w in ids.windows(2) {
                let (a, b) = (root(&mut parent, w[0]), root(&mut parent, w[1]));
                parent[a.max(b)] = a.min(b);
            }
        }
        let group = (0..captions.len()).map(|i| root(&mut parent, i)).collect();
        let sides = captions.iter().map(|c| side_words(c)).collect();
        CaptionSet {
            captions,
            embeddings,
            group,
            sides,
            threshold,
        }
    }

    /// Whether captions `a` and `b` describe the same motion (see the type's doc).
    pub fn duplicate(&self, a: usize, b: usize) -> bool {
        a == b
            || self.group[a] == self.group[b]
            || (self.sides[a] == self.sides[b] && cosine(&self.embeddings[a], &self.embeddings[b]) > self.threshold)
    }
}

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
    let (r1, r3, n) = r_precision(
        &motion_embs,
        &local_gt,
        &text_embs,
        &|a, b| dup(used[a], used[b]),
        32,
        7,
    );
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
    let data = args
        .data
        .clone()
        .unwrap_or_else(|| crate::motion::dataset::default_cache().join("shards"));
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
    let config = match &resumed {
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
    };
    let all_clips: Vec<Vec<usize>> = train_set
        .clip_captions
        .iter()
        .chain(val_set.iter().flat_map(|v| v.clip_captions.iter()))
        .cloned()
        .collect();
    let caption_set = CaptionSet::new(captions.captions, caption_embs, &all_clips, config.duplicate_threshold);
    let caption_embs = &caption_set.embeddings;
    let dup_cache: std::cell::RefCell<HashMap<(usize, usize), bool>> = Default::default();
    let dup = |a: usize, b: usize| -> bool {
        let key = (a.min(b), a.max(b));
        if let Some(&v) = dup_cache.borrow().get(&key) {
            return v;
        }
        let v = caption_set.duplicate(a, b);
        dup_cache.borrow_mut().insert(key, v);
        v
    };

    let varmap = VarMap::new();
    let net = EvaluatorNet::new(config.clone(), VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
    let named = super::train::named_vars(&varmap)?;
    let mut opt = AdamW::new(named.clone(), 0.01)?;
    let mut state = EvalTrainState::default();
    let state_path = args.out.join("train_state.safetensors");
    let weights_path = args.out.join("model.safetensors");
    if state_path.exists() {
        let t = candle_core::safetensors::load(&state_path, &dev)
            .map_err(|e| ModelError::file(&state_path, e.to_string()))?;
        state = serde_json::from_str(&std::fs::read_to_string(args.out.join("train_state.json")).unwrap_or_default())
            .unwrap_or_default();
        super::train::set_vars(&named, &t, &state_path, "w.", &|_| false)?;
        opt.load_state(&t, state.step, &|_| false)
            .map_err(|e| ModelError::file(&state_path, e.to_string()))?;
    } else if let (Some(meta), true) = (&resumed, weights_path.exists()) {
        // Only the shipped weights (a clean clone): continue with a fresh optimiser.
        let t = candle_core::safetensors::load(&weights_path, &dev)
            .map_err(|e| ModelError::file(&weights_path, e.to_string()))?;
        super::train::set_vars(&named, &t, &weights_path, "", &|_| false)?;
        state.step = meta.trained_steps;
        state.minutes = meta.trained_minutes;
        opt.step = meta.trained_steps;
    }
    let queries = val_set.as_ref().map(|v| val_queries(v, &config));
    let csv_path = args.out.join("loss.csv");
    // Rows past the checkpoint are logged again by this run; see `AppendLog`.
    let resume_step = (state.step > 0).then_some(state.step as u64);
    let mut csv = crate::fsio::AppendLog::open(
        &csv_path,
        "step,minutes,lr,train_loss,val_loss,val_r1,val_r3",
        resume_step,
    )
    .map_err(|e| ModelError::file(&csv_path, e.message))?;
    FeatureStats::save_many(&[("", &stats)], &args.out.join("stats.safetensors"))?;
    let data_note =
        format!("moco dataset build shards from {sources:?} (Bandai Namco CC BY-NC 4.0, CMU free): non-commercial");
    let write_checkpoint = |state: &EvalTrainState, opt: &AdamW| -> Result<(), ModelError> {
        let mut weights: HashMap<String, Tensor> = HashMap::new();
        let mut all: HashMap<String, Tensor> = HashMap::new();
        for (name, var) in &named {
            weights.insert(name.clone(), var.as_tensor().clone());
            all.insert(format!("w.{name}"), var.as_tensor().clone());
        }
        for (k, v) in opt.state() {
            all.insert(k, v);
        }
        super::checkpoint::save_tensors(&all, &state_path)?;
        super::checkpoint::save_tensors(&weights, &weights_path)?;
        let meta = EvaluatorMeta {
            kind: "evaluator".into(),
            config: config.clone(),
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
            data: data_note.clone(),
        };
        let json = serde_json::to_string_pretty(&meta).map_err(|e| ModelError::file(&cfg_path, e.to_string()))?;
        crate::fsio::write_atomic(&cfg_path, json.as_bytes()).map_err(|e| ModelError::file(&cfg_path, e.message))?;
        let sj = serde_json::to_string(state).map_err(|e| ModelError::Invalid(e.to_string()))?;
        let state_json = args.out.join("train_state.json");
        crate::fsio::write_atomic(&state_json, sj.as_bytes()).map_err(|e| ModelError::file(&state_json, e.message))
    };
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed.wrapping_add(state.step as u64 * 7919));
    let val_every = args.val_every.unwrap_or(200).max(1);
    let deadline = args.max_minutes.map(|m| m * 60.0);
    let minutes_before = state.minutes;
    let (mut running, mut running_n) = (0.0f64, 0usize);
    while state.step < args.steps {
        if deadline.is_some_and(|d| started.elapsed().as_secs_f64() > d) {
            break;
        }
        let mut crops = Vec::with_capacity(args.batch);
        let mut caps = Vec::with_capacity(args.batch);
        for _ in 0..args.batch {
            let (s, len, clip) = train_set.windows[rng.random_range(0..train_set.windows.len())];
            let hi = len.min(config.max_frames);
            let lo = config.min_frames.min(hi);
            let crop = rng.random_range(lo..=hi);
            let a = s + rng.random_range(0..=len - crop);
            let mut c = train_set.body[a * BODY_DIM..(a + crop) * BODY_DIM].to_vec();
            stats.normalize(&mut c);
            crops.push(c);
            let ids = &train_set.clip_captions[clip];
            caps.push(ids[rng.random_range(0..ids.len())]);
        }
        let (x, mask) = collate_motion(&crops, &config, &dev)?;
        let flat: Vec<f32> = caps.iter().flat_map(|&c| caption_embs[c].clone()).collect();
        let t = Tensor::from_vec(flat, (caps.len(), config.text_dim), &dev)?;
        let d: Vec<Vec<bool>> = caps
            .iter()
            .map(|&i| caps.iter().map(|&j| dup(i, j)).collect())
            .collect();
        let m_emb = net.embed_motion(&x, &mask, true)?;
        let t_emb = net.embed_text(&t, true)?;
        let loss = info_nce(&m_emb, &t_emb, &d, config.temperature)?;
        let grads = loss.backward()?;
        let lr = learning_rate(args, state.step);
        opt.step(&grads, lr, 1.0)?;
        running += loss.to_scalar::<f32>()? as f64;
        running_n += 1;
        state.step += 1;
        state.minutes = minutes_before + started.elapsed().as_secs_f64() / 60.0;
        let mut val = None;
        if state.step % val_every == 0 || state.step == args.steps {
            if let Some(q) = &queries {
                let v = validate(&net, &stats, q, caption_embs, &dup)?;
                state.last_val = Some(v.0);
                state.val_r1 = Some(v.1);
                state.val_r3 = Some(v.2);
                state.val_queries = v.3;
                val = Some(v);
            }
        }
        if state.step % 10 == 0 || val.is_some() {
            let train_loss = running / running_n.max(1) as f64;
            state.last_train = Some(train_loss);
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
            .map_err(|e| ModelError::file(&csv_path, e.message))?;
            if let Some(v) = val {
                eprintln!(
                    "step {} train {:.4} val {:.4} R1 {:.3} R3 {:.3} ({} queries)",
                    state.step, train_loss, v.0, v.1, v.2, v.3
                );
            }
            running = 0.0;
            running_n = 0;
        }
        if state.step % args.checkpoint_every.max(1) == 0 {
            write_checkpoint(&state, &opt)?;
        }
    }
    write_checkpoint(&state, &opt)?;
    Ok(TrainReport {
        steps: state.step,
        train_loss: state.last_train.unwrap_or(f64::NAN),
        val_loss: state.last_val,
        out: args.out.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn r_precision_counts_ranks_and_skips_duplicates() {
        // Three texts on axes; motion 0 is nearest its own text, motion 1 nearest text 0.
        let texts = vec![vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0], vec![0.0, 0.0, 1.0]];
        let motions = vec![vec![1.0, 0.1, 0.0], vec![1.0, 0.5, 0.0]];
        let (r1, r3, n) = r_precision(&motions, &[0, 1], &texts, &|_, _| false, 32, 0);
        assert_eq!(n, 2);
        assert!((r1 - 0.5).abs() < 1e-9, "{r1}");
        assert!((r3 - 1.0).abs() < 1e-9);
        // With text 0 a duplicate of text 1, motion 1's only competitor is text 2.
        let (r1, _, _) = r_precision(&motions, &[0, 1], &texts, &|a, b| a + b == 1, 32, 0);
        assert!((r1 - 1.0).abs() < 1e-9);
    }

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
