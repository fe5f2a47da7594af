//! The MOCO denoiser: a pre-LN transformer that predicts clean motion x̂0 from noisy
//! motion x_t, the timestep and a condition (as STMC/MDM, after candle-transformers'
//! model files: a `Config`, a `VarBuilder`, one struct per part).
//!
//! Tokens: [timestep, (text), registers…, frames…]. T2M takes its text embedding as one
//! token in self-attention; S2G, S2D and T2V attend to per-frame condition sequences
//! (audio features, trajectory) by cross-attention in every layer. The condition can be
//! dropped per batch row (`cond_keep` = 0) for classifier-free guidance; a learned null
//! embedding stands in for it. Padded frames are masked out of every attention.
//!
//! Over 600 lines on purpose, one role: the denoiser's model file (config, attention,
//! blocks, FiLM, forward), one file as candle-transformers keeps each model.

use candle_core::{DType, Device, Module, Result, Tensor, D};
use candle_nn::{layer_norm, linear, LayerNorm, LayerNormConfig, Linear, VarBuilder};

use super::fused;
use serde::{Deserialize, Serialize};

/// Which of MOCO's four denoisers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// Text → body (205).
    T2m,
    /// Speech → body (205).
    S2g,
    /// Trajectory → root velocity (3).
    T2v,
    /// Speech → details: hands and face (286).
    S2d,
}

impl ModelKind {
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::T2m => "t2m",
            ModelKind::S2g => "s2g",
            ModelKind::T2v => "t2v",
            ModelKind::S2d => "s2d",
        }
    }
}

/// How the condition enters the model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CondKind {
    /// One vector per sample, as a token in self-attention.
    Token,
    /// One vector per frame, through cross-attention.
    Sequence,
}

/// Sizes of a denoiser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    pub kind: ModelKind,
    /// Numbers per frame of the motion it denoises.
    pub input_dim: usize,
    /// Numbers of the condition (per sample or per frame).
    pub cond_dim: usize,
    pub cond_kind: CondKind,
    pub latent: usize,
    pub layers: usize,
    pub heads: usize,
    pub ff: usize,
    pub dropout: f32,
    pub registers: usize,
    /// Diffusion steps of its training schedule.
    pub diffusion_steps: usize,
    /// Share of training rows whose condition is dropped (for CFG).
    pub cond_drop: f32,
    /// A direct condition path besides attention. Token conditions modulate every
    /// block's layer norms (DiT's adaLN-zero): a lone text token among ~120 frame
    /// tokens gets ~1/120 of the attention and trained too slowly to matter here,
    /// while a modulation reaches every frame at once. Sequence conditions are added
    /// to their own frame's token, so frame f sees the speech at f without having to
    /// find it by attention. Zero-initialised, so switching it on leaves a trained
    /// model's output as it was. Absent in older configs (off).
    #[serde(default)]
    pub cond_film: bool,
}

impl Config {
    /// Defaults measured for a 2-core CPU (see models/README.md); the paper's sizes
    /// (latent 512, 8 layers) are one `--latent 512 --layers 8` away.
    pub fn default_for(kind: ModelKind, cond_dim: usize) -> Config {
        let (input_dim, cond_kind, latent, layers, heads, ff) = match kind {
            ModelKind::T2m => (crate::motion::features::BODY_DIM, CondKind::Token, 256, 4, 4, 1024),
            ModelKind::S2g => (crate::motion::features::BODY_DIM, CondKind::Sequence, 256, 4, 4, 1024),
            ModelKind::S2d => (crate::motion::features::DETAIL_DIM, CondKind::Sequence, 256, 4, 4, 1024),
            ModelKind::T2v => (3, CondKind::Sequence, 64, 2, 4, 128),
        };
        Config {
            kind,
            input_dim,
            cond_dim,
            cond_kind,
            latent,
            layers,
            heads,
            ff,
            dropout: 0.1,
            registers: 2,
            diffusion_steps: 100,
            cond_drop: 0.1,
            cond_film: true,
        }
    }
}

/// Sinusoidal embedding of positions (frames, timesteps): `len × dim`.
pub(crate) fn sinusoidal(positions: &[f32], dim: usize, device: &Device) -> Result<Tensor> {
    let half = dim / 2;
    let mut v = vec![0.0f32; positions.len() * dim];
    for (i, &p) in positions.iter().enumerate() {
        for k in 0..half {
            let freq = (-(10_000f32.ln()) * k as f32 / half as f32).exp();
            v[i * dim + 2 * k] = (p * freq).sin();
            v[i * dim + 2 * k + 1] = (p * freq).cos();
        }
    }
    Tensor::from_vec(v, (positions.len(), dim), device)
}

/// The layer norm of every pre-LN block here (ε 1e-5).
pub(crate) fn ln(dim: usize, vb: VarBuilder) -> Result<LayerNorm> {
    layer_norm(
        dim,
        LayerNormConfig {
            eps: 1e-5,
            ..Default::default()
        },
        vb,
    )
}

/// `ln(x)`, through ops that backpropagate in training. candle-nn's `LayerNorm` takes
/// a fused op without a backward for contiguous rows (`apply_op3_no_bwd`), which made
/// every layer norm inside the blocks a wall for the gradient: their weights never
/// trained (the shipped models' are still exactly 1 and 0), and no block's branch
/// passed gradient to the rows before it, only the residual stream did. Inference keeps
/// the fused op (the same values).
pub(crate) fn norm(ln: &LayerNorm, x: &Tensor, train: bool) -> Result<Tensor> {
    match (train, ln.bias()) {
        (true, Some(b)) => candle_nn::ops::layer_norm_slow(x, ln.weight(), b, 1e-5),
        _ => ln.forward(x),
    }
}

/// Softmax over the last dim, through ops that backpropagate in training: candle-nn's
/// `softmax_last_dim` has no backward (`apply_op1_no_bwd`), so no gradient reached
/// attention's queries and keys, and every model trained before the hand-written
/// backward kept the random q and k projections it started with.
pub(crate) fn softmax(x: &Tensor, train: bool) -> Result<Tensor> {
    match train {
        true => candle_nn::ops::softmax(x, D::Minus1),
        false => candle_nn::ops::softmax_last_dim(x),
    }
}

/// Dropout in training only.
pub(crate) fn dropout(x: &Tensor, p: f32, train: bool) -> Result<Tensor> {
    if train && p > 0.0 {
        candle_nn::ops::dropout(x, p)
    } else {
        Ok(x.clone())
    }
}

/// Multi-head attention with an additive key mask (0 or −1e9 per key).
struct Attention {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    heads: usize,
}

impl Attention {
    fn new(dim: usize, heads: usize, vb: VarBuilder) -> Result<Attention> {
        Ok(Attention {
            q: linear(dim, dim, vb.pp("q"))?,
            k: linear(dim, dim, vb.pp("k"))?,
            v: linear(dim, dim, vb.pp("v"))?,
            o: linear(dim, dim, vb.pp("o"))?,
            heads,
        })
    }

    fn forward(&self, x: &Tensor, ctx: &Tensor, key_bias: &Tensor, train: bool) -> Result<Tensor> {
        let (b, tq, d) = x.dims3()?;
        let tk = ctx.dim(1)?;
        let dh = d / self.heads;
        let split = |t: Tensor, n: usize| t.reshape((b, n, self.heads, dh))?.transpose(1, 2)?.contiguous();
        let q = split(self.q.forward(x)?, tq)?;
        let k = split(self.k.forward(ctx)?, tk)?;
        let v = split(self.v.forward(ctx)?, tk)?;
        let att = (q.matmul(&k.t()?)? / (dh as f64).sqrt())?;
        let att = att.broadcast_add(&key_bias.reshape((b, 1, 1, tk))?)?;
        let att = softmax(&att, train)?;
        let out = att.matmul(&v)?.transpose(1, 2)?.reshape((b, tq, d))?;
        self.o.forward(&out)
    }

    /// Keys and values of a cross-attention context `(B, Tk, d)`, side by side
    /// `(B, Tk, 2d)`: they depend on the context alone, so a sampler computes them once
    /// per generation ([`Denoiser::prepare`]).
    fn cross_kv(&self, ctx: &Tensor) -> Result<Tensor> {
        RowMajor::of(&[&self.k, &self.v])?.forward(ctx, None)
    }

    /// `residual + Attention::forward(x, …)` for inference, the same operations: q, k
    /// and v of self-attention in one product `qkv` (for cross-attention, `qkv` is q
    /// alone and k and v of the context come precomputed from
    /// [`Attention::cross_kv`]), heads read in place, scale, key mask and softmax in one
    /// sweep, the output projection's bias and the residual added as its rows are made.
    fn forward_fused(
        &self,
        x: &Tensor,
        (qkv, o): (&RowMajor, &RowMajor),
        cross_kv: Option<&Tensor>,
        key_bias: &Tensor,
        residual: &Tensor,
    ) -> Result<Tensor> {
        let (b, tq, d) = x.dims3()?;
        let (h, dh) = (self.heads, d / self.heads);
        let heads = |proj, col| fused::Heads { proj, col };
        let proj = qkv.forward(x, None)?;
        let (q, k, v) = match cross_kv {
            None => (heads(&proj, 0), heads(&proj, d), heads(&proj, 2 * d)),
            Some(kv) => (heads(&proj, 0), heads(kv, 0), heads(kv, d)),
        };
        let out = fused::attention(q, k, v, h, dh, &key_bias.contiguous()?, 1.0 / (dh as f64).sqrt())?;
        o.forward(&out.reshape((b, tq, d))?, Some(residual))
    }
}

/// A `Linear` for the fused inference path: its weight transposed to row-major
/// `(in, out)` (gemm packs a row-major right operand with plain copies) and its bias;
/// several side by side `(in, n·out)` (q, k and v in one product). Made once per
/// generation ([`CondCache`]), not per step.
struct RowMajor {
    w_t: Tensor,
    bias: Tensor,
}

impl RowMajor {
    fn of(ls: &[&Linear]) -> Result<RowMajor> {
        let w = Tensor::cat(&ls.iter().map(|l| l.weight()).collect::<Vec<_>>(), 0)?;
        let bias = Tensor::cat(&ls.iter().map(|l| bias_of(l)).collect::<Result<Vec<_>>>()?, 0)?;
        Ok(RowMajor {
            w_t: w.t()?.contiguous()?,
            bias,
        })
    }

    /// `x · w_t + bias (+ residual)`.
    fn forward(&self, x: &Tensor, residual: Option<&Tensor>) -> Result<Tensor> {
        fused::linear(x, &self.w_t, &self.bias, residual)
    }
}

/// The fused path's weights ([`RowMajor`]) of the whole denoiser, and the frame
/// positions repeated for every row (the input projection's residual).
struct FusedWeights {
    input: RowMajor,
    blocks: Vec<BlockWeights>,
    output: RowMajor,
    pe_rows: Tensor,
}

/// One block's [`RowMajor`] weights.
struct BlockWeights {
    qkv: RowMajor,
    o: RowMajor,
    /// Cross-attention's query and output projections.
    cross: Option<(RowMajor, RowMajor)>,
    ff1: RowMajor,
    ff2: RowMajor,
}

/// A layer's bias (every attention and feed-forward projection here has one).
fn bias_of(l: &Linear) -> Result<Tensor> {
    l.bias()
        .cloned()
        .ok_or_else(|| candle_core::Error::Msg("a denoiser projection without bias".into()))
}

/// Pre-LN block: self-attention, optional cross-attention, feed-forward.
struct Block {
    ln1: LayerNorm,
    attn: Attention,
    cross: Option<(LayerNorm, Attention)>,
    ln3: LayerNorm,
    ff1: Linear,
    ff2: Linear,
}

impl Block {
    fn new(cfg: &Config, vb: VarBuilder) -> Result<Block> {
        let d = cfg.latent;
        let cross = match cfg.cond_kind {
            CondKind::Sequence => Some((ln(d, vb.pp("ln2"))?, Attention::new(d, cfg.heads, vb.pp("cross"))?)),
            CondKind::Token => None,
        };
        Ok(Block {
            ln1: ln(d, vb.pp("ln1"))?,
            attn: Attention::new(d, cfg.heads, vb.pp("attn"))?,
            cross,
            ln3: ln(d, vb.pp("ln3"))?,
            ff1: linear(d, cfg.ff, vb.pp("ff1"))?,
            ff2: linear(cfg.ff, d, vb.pp("ff2"))?,
        })
    }

    /// `film`: per-row `(scale1, shift1, scale2, shift2)`, each `(B, 1, d)`, applied
    /// as `ln(x)·(1 + scale) + shift` before the self-attention and the feed-forward.
    fn forward(
        &self,
        x: &Tensor,
        self_bias: &Tensor,
        cond: Option<(&Tensor, &Tensor)>,
        film: Option<&[Tensor; 4]>,
        p: f32,
        train: bool,
    ) -> Result<Tensor> {
        let modulate = |h: Tensor, scale: usize| -> Result<Tensor> {
            match film {
                Some(f) => h.broadcast_mul(&(&f[scale] + 1.0)?)?.broadcast_add(&f[scale + 1]),
                None => Ok(h),
            }
        };
        let h = modulate(norm(&self.ln1, x, train)?, 0)?;
        let mut x = (x + dropout(&self.attn.forward(&h, &h, self_bias, train)?, p, train)?)?;
        if let (Some((ln2, cross)), Some((ctx, ctx_bias))) = (&self.cross, cond) {
            let h = norm(ln2, &x, train)?;
            x = (&x + dropout(&cross.forward(&h, ctx, ctx_bias, train)?, p, train)?)?;
        }
        let h = modulate(norm(&self.ln3, &x, train)?, 2)?;
        let h = self
            .ff2
            .forward(&dropout(&self.ff1.forward(&h)?.gelu_erf()?, p, train)?)?;
        &x + dropout(&h, p, train)?
    }

    /// Keys and values of this block's cross-attention over the context `ctx`; `None`
    /// for a block without cross-attention.
    fn cross_kv(&self, ctx: &Tensor) -> Result<Option<Tensor>> {
        self.cross.as_ref().map(|(_, attn)| attn.cross_kv(ctx)).transpose()
    }

    /// This block's weights for the fused path.
    fn weights(&self) -> Result<BlockWeights> {
        let cross = match &self.cross {
            Some((_, a)) => Some((RowMajor::of(&[&a.q])?, RowMajor::of(&[&a.o])?)),
            None => None,
        };
        let a = &self.attn;
        Ok(BlockWeights {
            qkv: RowMajor::of(&[&a.q, &a.k, &a.v])?,
            o: RowMajor::of(&[&a.o])?,
            cross,
            ff1: RowMajor::of(&[&self.ff1])?,
            ff2: RowMajor::of(&[&self.ff2])?,
        })
    }

    /// [`Block::forward`] for inference with the kernels of [`fused`] and this block's
    /// [`BlockWeights`]: the same operations in the same order, without a fresh tensor
    /// per elementwise op. `cross`: this block's cross-attention keys and values
    /// ([`Block::cross_kv`]) and their key mask.
    fn forward_fused(
        &self,
        x: &Tensor,
        w: &BlockWeights,
        self_bias: &Tensor,
        cross: Option<(&Tensor, &Tensor)>,
        film: Option<&[Tensor; 4]>,
    ) -> Result<Tensor> {
        let modulate = |h: &Tensor, scale: usize| -> Result<()> {
            match film {
                Some(f) => fused::modulate_(h, &(&f[scale] + 1.0)?, &f[scale + 1]),
                None => Ok(()),
            }
        };
        let h = self.ln1.forward(x)?;
        modulate(&h, 0)?;
        let mut x = self.attn.forward_fused(&h, (&w.qkv, &w.o), None, self_bias, x)?;
        if let (Some((ln2, attn)), Some((kv, kv_bias)), Some((q, o))) = (&self.cross, cross, &w.cross) {
            x = attn.forward_fused(&ln2.forward(&x)?, (q, o), Some(kv), kv_bias, &x)?;
        }
        let h = self.ln3.forward(&x)?;
        modulate(&h, 2)?;
        fused::feed_forward(&h, &w.ff1.w_t, &w.ff1.bias, &w.ff2.w_t, &w.ff2.bias, &x)
    }
}

/// The condition of a batch.
pub enum Condition<'a> {
    /// `(B, cond_dim)` (T2M's text embedding).
    Token(&'a Tensor),
    /// `(B, T, cond_dim)` aligned with the motion frames (audio features, trajectory).
    Sequence(&'a Tensor),
}

/// A denoiser's inputs for one batch.
pub struct Batch<'a> {
    /// Noisy motion `(B, T, input_dim)`, normalised.
    pub x_t: &'a Tensor,
    /// Training-schedule timestep per row.
    pub timesteps: &'a [u32],
    /// `(B, T)`: 1 for real frames, 0 for padding.
    pub frame_mask: &'a Tensor,
    pub cond: Condition<'a>,
    /// `(B,)`: 1 keeps the condition, 0 replaces it by the null embedding.
    pub cond_keep: &'a Tensor,
}

/// The modulation path of [`Config::cond_film`] for token conditions.
struct Film {
    cond_in: Linear,
    null: Tensor,
    per_block: Vec<Linear>,
}

/// A zero-initialised `Linear`.
fn zero_linear(i: usize, o: usize, vb: VarBuilder) -> Result<Linear> {
    let zero = candle_nn::Init::Const(0.0);
    Ok(Linear::new(
        vb.get_with_hints((o, i), "weight", zero)?,
        Some(vb.get_with_hints(o, "bias", zero)?),
    ))
}

impl Film {
    fn new(cfg: &Config, vb: VarBuilder) -> Result<Film> {
        let d = cfg.latent;
        let per_block = (0..cfg.layers)
            .map(|i| zero_linear(d, 4 * d, vb.pp(format!("block.{i}"))))
            .collect::<Result<_>>()?;
        Ok(Film {
            cond_in: linear(cfg.cond_dim, d, vb.pp("cond_in"))?,
            null: vb.get_with_hints(d, "null", candle_nn::Init::Randn { mean: 0.0, stdev: 0.02 })?,
            per_block,
        })
    }

    /// The condition's part of the modulation: the projection of `c` `(B, cond_dim)`,
    /// kept per row by `keep` `(B, 1, 1)` (the null embedding where dropped), `(B, 1, d)`.
    fn condition(&self, c: &Tensor, keep: &Tensor) -> Result<Tensor> {
        let d = self.null.dim(0)?;
        // Sentence embeddings are unit vectors (entries ~1/√dim): scale them to unit
        // entries so the fresh projection sees differences between prompts.
        let scale = (c.dim(D::Minus1)? as f64).sqrt();
        let proj = self.cond_in.forward(&(c * scale)?)?.unsqueeze(1)?;
        let null = self.null.reshape((1, 1, d))?;
        proj.broadcast_mul(keep)?
            .broadcast_add(&null.broadcast_mul(&(1.0 - keep)?)?)
    }

    /// Per block, the `(B, 1, 4d)` modulation `[scale1, shift1, scale2, shift2]` for the
    /// condition's part `blended` ([`Film::condition`]) at timestep embedding `temb`
    /// `(B, 1, d)`.
    fn modulations(&self, blended: &Tensor, temb: &Tensor) -> Result<Vec<Tensor>> {
        let m = (blended + temb)?.silu()?;
        self.per_block.iter().map(|l| l.forward(&m)).collect()
    }
}

/// A block's `(B, 1, 4d)` modulation as its four `(B, 1, d)` parts.
fn split_modulation(out: &Tensor) -> Result<[Tensor; 4]> {
    let d = out.dim(D::Minus1)? / 4;
    Ok([
        out.narrow(D::Minus1, 0, d)?,
        out.narrow(D::Minus1, d, d)?,
        out.narrow(D::Minus1, 2 * d, d)?,
        out.narrow(D::Minus1, 3 * d, d)?,
    ])
}

/// What of a forward pass depends only on the condition, the frame mask and the keep
/// flags, not on x_t or the timestep: the positional embedding, the condition's
/// projections (T2M's text token and its adaLN projection; a sequence model's per-frame
/// context, its per-frame addition and every block's cross-attention keys and values),
/// the registers and the key masks. A sampler makes it once per generation
/// ([`Denoiser::prepare`]) and runs every denoising step on it
/// ([`Denoiser::forward_prepared`]); [`Denoiser::forward`] makes one per call. The
/// same operations on the same values either way, so the same bits.
pub struct CondCache {
    rows: usize,
    frames: usize,
    /// Frame positions `(T, d)`.
    pe: Tensor,
    /// T2M's text token `(B, 1, d)`, blended with the null embedding by `keep`.
    token: Option<Tensor>,
    /// T2M's adaLN projection of the text `(B, 1, d)` ([`Film::condition`]).
    film: Option<Tensor>,
    /// A sequence model's per-frame addition to the frame tokens `(B, T, d)`.
    frame_add: Option<Tensor>,
    /// A sequence model's cross-attention context `(B, T, d)`.
    context: Option<Tensor>,
    /// Per block, the cross-attention keys and values of `context` `(B, T, 2d)`; empty
    /// for the training path (which projects them in its own ops).
    cross_kv: Vec<Tensor>,
    /// The fused path's weights; `None` for the training path.
    weights: Option<FusedWeights>,
    registers: Option<Tensor>,
    /// Additive key masks: of the frames `(B, T)`, and of every token `(B, prefix + T)`.
    frame_bias: Tensor,
    self_bias: Tensor,
}

impl CondCache {
    /// Rows of the batch it was made for.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The additive key mask of the self-attention `(B, prefix + T)`.
    pub(crate) fn self_bias(&self) -> &Tensor {
        &self.self_bias
    }

    /// A sequence model's cross-attention context `(B, T, d)` and its key mask `(B, T)`.
    pub(crate) fn context(&self) -> Option<(&Tensor, &Tensor)> {
        self.context.as_ref().map(|c| (c, &self.frame_bias))
    }
}

/// A training forward up to the blocks ([`Denoiser::forward_head`]).
pub(crate) struct Head {
    /// The blocks' input `(B, prefix + T, d)`.
    pub h: Tensor,
    /// Per block, its adaLN modulation `(B, 1, 4d)`; `None` without FiLM.
    pub modulations: Option<Vec<Tensor>>,
    /// Tokens before the frames.
    pub prefix: usize,
}

/// A MOCO denoiser.
pub struct Denoiser {
    pub config: Config,
    input: Linear,
    time1: Linear,
    time2: Linear,
    cond_proj: Linear,
    cond_null: Tensor,
    registers: Option<Tensor>,
    /// adaLN-zero conditioning (`Config::cond_film`): its own projection of the raw
    /// condition, its own null embedding, and one zero-initialised modulation per block.
    film: Option<Film>,
    /// `Config::cond_film` for sequence conditions: condition frame → frame token.
    frame_add: Option<Linear>,
    blocks: Vec<Block>,
    ln_out: LayerNorm,
    output: Linear,
    device: Device,
    /// Inference through the in-place kernels (the default); off, the training path's
    /// candle ops (the reference the fused path is tested and benchmarked against).
    fused: bool,
}

impl Denoiser {
    /// Builds the model; with a VarBuilder over a checkpoint, every tensor's name and
    /// shape is checked (candle's errors name the tensor).
    pub fn new(config: Config, vb: VarBuilder) -> Result<Denoiser> {
        let d = config.latent;
        let blocks = (0..config.layers)
            .map(|i| Block::new(&config, vb.pp(format!("blocks.{i}"))))
            .collect::<Result<_>>()?;
        let registers = if config.registers > 0 {
            Some(vb.get_with_hints(
                (config.registers, d),
                "registers",
                candle_nn::Init::Randn { mean: 0.0, stdev: 0.02 },
            )?)
        } else {
            None
        };
        let (film, frame_add) = match (config.cond_film, config.cond_kind) {
            (true, CondKind::Token) => (Some(Film::new(&config, vb.pp("film"))?), None),
            (true, CondKind::Sequence) => (None, Some(zero_linear(config.cond_dim, d, vb.pp("film.frame"))?)),
            (false, _) => (None, None),
        };
        Ok(Denoiser {
            film,
            frame_add,
            input: linear(config.input_dim, d, vb.pp("input"))?,
            time1: linear(d, d, vb.pp("time1"))?,
            time2: linear(d, d, vb.pp("time2"))?,
            cond_proj: linear(config.cond_dim, d, vb.pp("cond_proj"))?,
            cond_null: vb.get_with_hints(d, "cond_null", candle_nn::Init::Randn { mean: 0.0, stdev: 0.02 })?,
            registers,
            blocks,
            ln_out: ln(d, vb.pp("ln_out"))?,
            output: linear(d, config.input_dim, vb.pp("output"))?,
            device: vb.device().clone(),
            fused: true,
            config,
        })
    }

    /// Inference through the fused kernels (default) or the training path's ops.
    pub fn set_fused(&mut self, fused: bool) {
        self.fused = fused;
    }

    /// Predicts x̂0 `(B, T, input_dim)`.
    pub fn forward(&self, batch: &Batch, train: bool) -> Result<Tensor> {
        let cache = self.prepare_for(&batch.cond, batch.frame_mask, batch.cond_keep, self.fused && !train)?;
        self.forward_prepared(batch.x_t, batch.timesteps, &cache, train)
    }

    /// The parts of a forward pass that stay the same at every denoising step of a
    /// generation ([`CondCache`]), for `frame_mask` `(B, T)` and `cond_keep` `(B,)`.
    pub fn prepare(&self, cond: &Condition, frame_mask: &Tensor, cond_keep: &Tensor) -> Result<CondCache> {
        self.prepare_for(cond, frame_mask, cond_keep, self.fused)
    }

    /// [`Denoiser::prepare`]; with `fused`, every block's cross-attention keys and
    /// values and its [`BlockWeights`] too (the fused inference path's).
    fn prepare_for(&self, cond: &Condition, frame_mask: &Tensor, cond_keep: &Tensor, fused: bool) -> Result<CondCache> {
        let cfg = &self.config;
        let (b, t) = frame_mask.dims2()?;
        let d = cfg.latent;
        let dev = &self.device;
        let frames: Vec<f32> = (0..t).map(|i| i as f32).collect();
        let pe = sinusoidal(&frames, d, dev)?;
        let keep = cond_keep.to_dtype(DType::F32)?.reshape((b, 1, 1))?;
        let null = self.cond_null.reshape((1, 1, d))?;
        // Blend by the keep flag: rows with keep = 0 see only the null embedding.
        let blend = |proj: &Tensor| -> Result<Tensor> {
            proj.broadcast_mul(&keep)?
                .broadcast_add(&null.broadcast_mul(&(1.0 - &keep)?)?)
        };
        let film = match (&self.film, cond) {
            (Some(f), Condition::Token(c)) => Some(f.condition(c, &keep)?),
            _ => None,
        };
        let (mut token, mut context, mut frame_add) = (None, None, None);
        match cond {
            Condition::Token(c) => token = Some(blend(&self.cond_proj.forward(c)?.unsqueeze(1)?)?),
            Condition::Sequence(c) => {
                let proj = self.cond_proj.forward(c)?.broadcast_add(&pe)?;
                context = Some(blend(&proj)?);
                if let Some(add) = &self.frame_add {
                    // Dropped rows get nothing added: zero is this path's null.
                    frame_add = Some(add.forward(c)?.broadcast_mul(&keep)?);
                }
            }
        }
        let weights = match fused {
            true => Some(self.fused_weights(&pe, b)?),
            false => None,
        };
        let cross_kv = match (&context, fused) {
            (Some(ctx), true) => self
                .blocks
                .iter()
                .filter_map(|blk| blk.cross_kv(ctx).transpose())
                .collect::<Result<Vec<_>>>()?,
            _ => Vec::new(),
        };
        let registers = match &self.registers {
            Some(r) => Some(r.unsqueeze(0)?.broadcast_as((b, cfg.registers, d))?.contiguous()?),
            None => None,
        };
        let n_prefix = 1 + usize::from(token.is_some()) + if registers.is_some() { cfg.registers } else { 0 };
        // Additive key masks: prefix tokens always visible, padded frames never.
        let frame_bias = ((frame_mask.to_dtype(DType::F32)? - 1.0)? * 1e9)?;
        let self_bias = Tensor::cat(&[Tensor::zeros((b, n_prefix), DType::F32, dev)?, frame_bias.clone()], 1)?;
        Ok(CondCache {
            rows: b,
            frames: t,
            pe,
            token,
            film,
            frame_add,
            context,
            cross_kv,
            weights,
            registers,
            frame_bias,
            self_bias,
        })
    }

    /// Predicts x̂0 `(B, T, input_dim)` from `x_t` at `timesteps` with the condition
    /// parts of `cache` ([`Denoiser::prepare`], made for the same rows and frames).
    pub fn forward_prepared(&self, x_t: &Tensor, timesteps: &[u32], cache: &CondCache, train: bool) -> Result<Tensor> {
        let cfg = &self.config;
        let (b, t, _) = x_t.dims3()?;
        if (b, t) != (cache.rows, cache.frames) || timesteps.len() != b {
            candle_core::bail!(
                "forward_prepared: x_t is {b} × {t} with {} timesteps, but the condition was prepared for {} × {}",
                timesteps.len(),
                cache.rows,
                cache.frames
            );
        }
        let fused = !train && self.fused;
        // The fused path's weights from the cache; made here when it was made for the
        // training path.
        let made;
        let weights = match (&cache.weights, fused) {
            (_, false) => None,
            (Some(w), true) => Some(w),
            (None, true) => {
                made = self.fused_weights(&cache.pe, b)?;
                Some(&made)
            }
        };
        let head = self.head(x_t, timesteps, cache, weights)?;
        let film = match &head.modulations {
            Some(m) => Some(m.iter().map(split_modulation).collect::<Result<Vec<_>>>()?),
            None => None,
        };
        let mut h = head.h;
        for (i, block) in self.blocks.iter().enumerate() {
            let f = film.as_ref().map(|f| &f[i]);
            h = match weights.and_then(|w| w.blocks.get(i)) {
                None => {
                    let cond = cache.context.as_ref().map(|c| (c, &cache.frame_bias));
                    block.forward(&h, &cache.self_bias, cond, f, cfg.dropout, train)?
                }
                Some(w) => {
                    // Keys and values from the cache; projected here when it was made
                    // for the training path.
                    let kv = match (cache.cross_kv.get(i), &cache.context) {
                        (Some(kv), _) => Some(kv.clone()),
                        (None, Some(ctx)) => block.cross_kv(ctx)?,
                        (None, None) => None,
                    };
                    let cross = kv.as_ref().map(|kv| (kv, &cache.frame_bias));
                    block.forward_fused(&h, w, &cache.self_bias, cross, f)?
                }
            };
        }
        self.tail(&h, head.prefix, weights)
    }

    /// The forward up to the blocks: the frame tokens (input projection and positions,
    /// a sequence model's per-frame condition), the timestep, text and register tokens
    /// before them, and every block's FiLM modulation.
    fn head(&self, x_t: &Tensor, timesteps: &[u32], cache: &CondCache, weights: Option<&FusedWeights>) -> Result<Head> {
        let d = self.config.latent;
        let mut x = match weights {
            Some(w) => w.input.forward(x_t, Some(&w.pe_rows))?,
            None => self.input.forward(x_t)?.broadcast_add(&cache.pe)?,
        };
        let ts: Vec<f32> = timesteps.iter().map(|&s| s as f32).collect();
        let temb = self
            .time2
            .forward(&self.time1.forward(&sinusoidal(&ts, d, &self.device)?)?.silu()?)?
            .unsqueeze(1)?;
        let modulations = match (&self.film, &cache.film) {
            (Some(f), Some(blended)) => Some(f.modulations(blended, &temb)?),
            _ => None,
        };
        if let Some(add) = &cache.frame_add {
            x = (x + add)?;
        }
        let mut prefix = vec![temb];
        prefix.extend(cache.token.iter().cloned());
        prefix.extend(cache.registers.iter().cloned());
        let n_prefix = prefix.iter().map(|p| p.dim(1)).sum::<Result<usize>>()?;
        prefix.push(x);
        Ok(Head {
            h: Tensor::cat(&prefix, 1)?,
            modulations,
            prefix: n_prefix,
        })
    }

    /// The forward after the blocks: the frames' rows of `h`, normed and projected to x̂0.
    fn tail(&self, h: &Tensor, prefix: usize, weights: Option<&FusedWeights>) -> Result<Tensor> {
        let t = h.dim(1)? - prefix;
        let h = norm(&self.ln_out, &h.narrow(1, prefix, t)?, weights.is_none())?;
        match weights {
            Some(w) => w.output.forward(&h, None),
            None => self.output.forward(&h),
        }
    }

    /// [`Denoiser::prepare`] for the training path (no fused inference weights).
    pub(crate) fn prepare_training(&self, cond: &Tensor, frame_mask: &Tensor, cond_keep: &Tensor) -> Result<CondCache> {
        let cond = match self.config.cond_kind {
            CondKind::Token => Condition::Token(cond),
            CondKind::Sequence => Condition::Sequence(cond),
        };
        self.prepare_for(&cond, frame_mask, cond_keep, false)
    }

    /// The training forward up to the blocks, for a hand-written block backward
    /// ([`super::fused_train`]).
    pub(crate) fn forward_head(&self, x_t: &Tensor, timesteps: &[u32], cache: &CondCache) -> Result<Head> {
        self.head(x_t, timesteps, cache, None)
    }

    /// The training forward after the blocks, from their output `h (B, prefix + T, d)`.
    pub(crate) fn forward_tail(&self, h: &Tensor, prefix: usize) -> Result<Tensor> {
        self.tail(h, prefix, None)
    }

    /// Every block's parameters in a fixed order: ln1 weight, bias; attention q, k, v, o
    /// weight and bias each; ln3 weight, bias; ff1, ff2 weight and bias; then, with
    /// cross-attention, ln2 weight, bias and its q, k, v, o weight and bias each. `None`
    /// for a layer norm or projection without bias.
    pub(crate) fn block_parameters(&self) -> Option<Vec<Vec<&Tensor>>> {
        fn lin(l: &Linear) -> Option<[&Tensor; 2]> {
            Some([l.weight(), l.bias()?])
        }
        self.blocks
            .iter()
            .map(|b| {
                let a = &b.attn;
                let mut p = vec![b.ln1.weight(), b.ln1.bias()?];
                for l in [&a.q, &a.k, &a.v, &a.o] {
                    p.extend(lin(l)?);
                }
                p.extend([b.ln3.weight(), b.ln3.bias()?]);
                p.extend(lin(&b.ff1)?);
                p.extend(lin(&b.ff2)?);
                if let Some((ln2, c)) = &b.cross {
                    p.extend([ln2.weight(), ln2.bias()?]);
                    for l in [&c.q, &c.k, &c.v, &c.o] {
                        p.extend(lin(l)?);
                    }
                }
                Some(p)
            })
            .collect()
    }

    /// The fused path's weights for `rows` rows of frames at positions `pe (T, d)`.
    fn fused_weights(&self, pe: &Tensor, rows: usize) -> Result<FusedWeights> {
        let (t, d) = pe.dims2()?;
        Ok(FusedWeights {
            input: RowMajor::of(&[&self.input])?,
            blocks: self.blocks.iter().map(Block::weights).collect::<Result<_>>()?,
            output: RowMajor::of(&[&self.output])?,
            pe_rows: pe.unsqueeze(0)?.broadcast_as((rows, t, d))?.contiguous()?,
        })
    }

    /// [`Denoiser::prepare`] with the condition tensor read as this model's kind of
    /// condition (as [`Denoiser::predict`]).
    pub fn prepare_tensor(&self, cond: &Tensor, frame_mask: &Tensor, cond_keep: &Tensor) -> Result<CondCache> {
        let cond = match self.config.cond_kind {
            CondKind::Token => Condition::Token(cond),
            CondKind::Sequence => Condition::Sequence(cond),
        };
        self.prepare(&cond, frame_mask, cond_keep)
    }

    /// [`Denoiser::forward`] with the condition tensor read as this model's kind of
    /// condition (`(B, cond_dim)` for a token, `(B, T, cond_dim)` for a sequence).
    pub fn predict(
        &self,
        x_t: &Tensor,
        timesteps: &[u32],
        frame_mask: &Tensor,
        cond: &Tensor,
        cond_keep: &Tensor,
        train: bool,
    ) -> Result<Tensor> {
        let cond = match self.config.cond_kind {
            CondKind::Token => Condition::Token(cond),
            CondKind::Sequence => Condition::Sequence(cond),
        };
        self.forward(
            &Batch {
                x_t,
                timesteps,
                frame_mask,
                cond,
                cond_keep,
            },
            train,
        )
    }

    /// Number of parameters.
    pub fn parameter_count(config: &Config) -> usize {
        let d = config.latent;
        let lin = |i: usize, o: usize| i * o + o;
        let attn = 4 * lin(d, d);
        let block = 2 * d * 2
            + attn
            + lin(d, config.ff)
            + lin(config.ff, d)
            + if config.cond_kind == CondKind::Sequence {
                attn + 2 * d
            } else {
                0
            };
        let film = match (config.cond_film, config.cond_kind) {
            (true, CondKind::Token) => lin(config.cond_dim, d) + d + config.layers * lin(d, 4 * d),
            (true, CondKind::Sequence) => lin(config.cond_dim, d),
            (false, _) => 0,
        };
        film + lin(config.input_dim, d)
            + 2 * lin(d, d)
            + lin(config.cond_dim, d)
            + d
            + config.registers * d
            + config.layers * block
            + 2 * d
            + lin(d, config.input_dim)
    }

    /// Multiply–adds ×2 per frame for a window of `frames` frames (one forward pass).
    pub fn flops_per_frame(config: &Config, frames: usize) -> f64 {
        let d = config.latent as f64;
        let n = (frames + 1 + config.registers + usize::from(config.cond_kind == CondKind::Token)) as f64;
        let attn_proj = 4.0 * d * d;
        let mut per_token = 2.0 * (attn_proj + 2.0 * d * config.ff as f64) + 4.0 * n * d;
        if config.cond_kind == CondKind::Sequence {
            per_token += 2.0 * attn_proj + 4.0 * frames as f64 * d;
        }
        let io = 2.0 * (config.input_dim as f64 * d * 2.0 + config.cond_dim as f64 * d);
        (config.layers as f64 * per_token * n + io * frames as f64) / frames as f64
    }
}

/// Mean over the valid frames of the squared error, `(B, T, D)` with a `(B, T)` mask.
pub fn masked_mse(pred: &Tensor, target: &Tensor, frame_mask: &Tensor) -> Result<Tensor> {
    let d = pred.dim(D::Minus1)? as f64;
    let err = (pred - target)?.sqr()?.sum(D::Minus1)?;
    let m = frame_mask.to_dtype(DType::F32)?;
    let total = (err * &m)?.sum_all()?;
    total / (m.sum_all()?.to_scalar::<f32>()? as f64 * d).max(1.0)
}
