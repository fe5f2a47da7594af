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

mod train;

pub use train::train;

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Module, Result as CResult, Tensor, D};
use candle_nn::{linear, LayerNorm, Linear, VarBuilder};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::denoiser::{dropout, ln, norm, sinusoidal, softmax};
use super::ModelError;
use crate::encode::text::{cosine, TEXT_DIM};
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
        let h = norm(&self.ln1, x, train)?;
        let qkv = self.qkv.forward(&h)?.reshape((b, t, 3, self.heads, dh))?;
        let part = |i: usize| -> CResult<Tensor> { qkv.narrow(2, i, 1)?.squeeze(2)?.transpose(1, 2)?.contiguous() };
        let (q, k, v) = (part(0)?, part(1)?, part(2)?);
        let att = (q.matmul(&k.t()?)? / (dh as f64).sqrt())?;
        let att = att.broadcast_add(&key_bias.reshape((b, 1, 1, t))?)?;
        let att = softmax(&att, train)?;
        let o = att.matmul(&v)?.transpose(1, 2)?.reshape((b, t, d))?;
        let x = (x + dropout(&self.out.forward(&o)?, p, train)?)?;
        let h = norm(&self.ln2, &x, train)?;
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
        let summary = norm(&self.ln_out, &h.narrow(1, 0, 1)?.squeeze(1)?, train)?;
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
pub(super) fn collate_motion(crops: &[Vec<f32>], cfg: &EvaluatorConfig, dev: &Device) -> CResult<(Tensor, Tensor)> {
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

/// Motion→text R-precision from [`r_precision_hits`]: the share of queries whose
/// caption ranks first and in the top three (0–1), and the number of queries.
pub fn r_precision(hits: &[Option<(bool, bool)>]) -> (f64, f64, usize) {
    let (mut top1, mut top3, mut n) = (0usize, 0usize, 0usize);
    for &(a, b) in hits.iter().flatten() {
        n += 1;
        top1 += a as usize;
        top3 += b as usize;
    }
    let k = n.max(1) as f64;
    (top1 as f64 / k, top3 as f64 / k, n)
}

/// Motion→text retrieval in pools of `pool` captions (the HumanML3D/TMR protocol's
/// batches of 32): for every query motion `i`, its own caption `gt[i]` (an index into
/// `texts`) and `pool − 1` others drawn (seeded) from `texts`, none a near-duplicate of
/// the query's caption (`duplicate(a, b)`), are ranked by cosine to the motion. Per
/// query: whether its caption ranked first and in the top three ([`r_precision`] sums
/// them up), `None` for a query with no other caption to compete with.
pub fn r_precision_hits(
    motions: &[Vec<f32>],
    gt: &[usize],
    texts: &[Vec<f32>],
    duplicate: &dyn Fn(usize, usize) -> bool,
    pool: usize,
    seed: u64,
) -> Vec<Option<(bool, bool)>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    motions
        .iter()
        .zip(gt)
        .map(|(m, &g)| {
            let mut others: Vec<usize> = (0..texts.len()).filter(|&j| j != g && !duplicate(g, j)).collect();
            if others.is_empty() {
                return None;
            }
            others.shuffle(&mut rng);
            others.truncate(pool.saturating_sub(1));
            let own = cosine(m, &texts[g]);
            let better = others.iter().filter(|&&j| cosine(m, &texts[j]) >= own).count();
            Some((better == 0, better < 3))
        })
        .collect()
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn r_precision_counts_ranks_and_skips_duplicates() {
        // Three texts on axes; motion 0 is nearest its own text, motion 1 nearest text 0.
        let texts = vec![vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0], vec![0.0, 0.0, 1.0]];
        let motions = vec![vec![1.0, 0.1, 0.0], vec![1.0, 0.5, 0.0]];
        let (r1, r3, n) = r_precision(&r_precision_hits(&motions, &[0, 1], &texts, &|_, _| false, 32, 0));
        assert_eq!(n, 2);
        assert!((r1 - 0.5).abs() < 1e-9, "{r1}");
        assert!((r3 - 1.0).abs() < 1e-9);
        // With text 0 a duplicate of text 1, motion 1's only competitor is text 2.
        let (r1, _, _) = r_precision(&r_precision_hits(&motions, &[0, 1], &texts, &|a, b| a + b == 1, 32, 0));
        assert!((r1 - 1.0).abs() < 1e-9);
    }
}
