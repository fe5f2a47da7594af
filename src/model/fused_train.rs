//! The denoiser's transformer blocks for training, forward and hand-written backward,
//! on plain f32 buffers: candle's autograd made a T2M step ~2.2 s on two cores, two
//! thirds of it in the backward, mostly in elementwise ops that each allocate and sweep
//! a fresh tensor (bias adds, GELU with libm's erf, softmax, dropout masks drawn as
//! tensors, layer norms), with the matmuls at a quarter of the machine's peak. Here each
//! op is one pass over rows a task keeps in cache, the products go straight to gemm, the
//! dropout masks come from a counter hash (so the backward recomputes them instead of
//! storing them), and only what the backward needs is kept: the normalised rows, the
//! modulated inputs of the projections, the attention probabilities and the
//! feed-forward's pre-activations.
//!
//! The block is the one of `denoiser.rs` (pre-LN; adaLN modulation `ln(x)·(1 + s) + t`
//! before the self-attention and the feed-forward; a sequence model's cross-attention
//! over its per-frame context between them; dropout on each attention's output, the
//! hidden activations and the feed-forward output). Tested against
//! candle's autograd by the tests of `train/fused_step.rs` (every gradient within 1e-4 of
//! the largest of its tensor).
//!
//! Every sum over rows (weight, bias and norm gradients) is made of partial sums over
//! fixed blocks of rows added in order, so a step gives the same bits on any number of
//! threads.

use candle_core::{bail, Result};
use rayon::prelude::*;

use super::fused::{erf_approx, exp_approx, lanes, softmax_row, wide_fn, OutPtr};

/// Rows per task of the row-blocked products and passes: a block of 256 rows of the
/// input, the output and the feed-forward's hidden layer stays in the core's L2 cache.
const ROWS: usize = 256;

/// Rows per partial sum of a weight gradient (`dYᵀ·X` over the batch's rows): a fixed
/// split, so the sum's order does not depend on the thread count.
const SUM_ROWS: usize = 1024;

/// Sizes of one batch through the blocks: `batch × tokens` rows of `latent` numbers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shape {
    pub batch: usize,
    pub tokens: usize,
    pub latent: usize,
    pub heads: usize,
    pub ff: usize,
}

impl Shape {
    fn rows(&self) -> usize {
        self.batch * self.tokens
    }
}

/// One block's weights, or their gradients, as contiguous f32 in candle's layouts: a
/// `Linear`'s weight `(out, in)` row-major; q, k and v stacked `(3d, d)`.
#[derive(Clone, Debug, Default)]
pub struct BlockWeights {
    pub ln1_w: Vec<f32>,
    pub ln1_b: Vec<f32>,
    pub qkv_w: Vec<f32>,
    pub qkv_b: Vec<f32>,
    pub o_w: Vec<f32>,
    pub o_b: Vec<f32>,
    pub ln3_w: Vec<f32>,
    pub ln3_b: Vec<f32>,
    pub ff1_w: Vec<f32>,
    pub ff1_b: Vec<f32>,
    pub ff2_w: Vec<f32>,
    pub ff2_b: Vec<f32>,
    /// A sequence model's cross-attention.
    pub cross: Option<CrossWeights>,
}

/// A block's cross-attention weights (or gradients): its layer norm, the query
/// projection, k and v stacked `(2d, d)`, the output projection.
#[derive(Clone, Debug, Default)]
pub struct CrossWeights {
    pub ln2_w: Vec<f32>,
    pub ln2_b: Vec<f32>,
    pub q_w: Vec<f32>,
    pub q_b: Vec<f32>,
    pub kv_w: Vec<f32>,
    pub kv_b: Vec<f32>,
    pub o_w: Vec<f32>,
    pub o_b: Vec<f32>,
}

impl BlockWeights {
    /// Zeros of the shapes of a block of `s`, with or without cross-attention.
    pub fn zeros(s: Shape, cross: bool) -> BlockWeights {
        let (d, ff) = (s.latent, s.ff);
        let z = |n: usize| vec![0f32; n];
        let cross = cross.then(|| CrossWeights {
            ln2_w: z(d),
            ln2_b: z(d),
            q_w: z(d * d),
            q_b: z(d),
            kv_w: z(2 * d * d),
            kv_b: z(2 * d),
            o_w: z(d * d),
            o_b: z(d),
        });
        BlockWeights {
            cross,
            ln1_w: z(d),
            ln1_b: z(d),
            qkv_w: z(3 * d * d),
            qkv_b: z(3 * d),
            o_w: z(d * d),
            o_b: z(d),
            ln3_w: z(d),
            ln3_b: z(d),
            ff1_w: z(ff * d),
            ff1_b: z(ff),
            ff2_w: z(d * ff),
            ff2_b: z(d),
        }
    }

    /// Checks every buffer's length against `s`.
    fn check(&self, s: Shape) -> Result<()> {
        let z = BlockWeights::zeros(s, self.cross.is_some());
        let mut pairs = vec![
            (&self.ln1_w, &z.ln1_w, "ln1.weight"),
            (&self.ln1_b, &z.ln1_b, "ln1.bias"),
            (&self.qkv_w, &z.qkv_w, "attn q/k/v weight"),
            (&self.qkv_b, &z.qkv_b, "attn q/k/v bias"),
            (&self.o_w, &z.o_w, "attn.o.weight"),
            (&self.o_b, &z.o_b, "attn.o.bias"),
            (&self.ln3_w, &z.ln3_w, "ln3.weight"),
            (&self.ln3_b, &z.ln3_b, "ln3.bias"),
            (&self.ff1_w, &z.ff1_w, "ff1.weight"),
            (&self.ff1_b, &z.ff1_b, "ff1.bias"),
            (&self.ff2_w, &z.ff2_w, "ff2.weight"),
            (&self.ff2_b, &z.ff2_b, "ff2.bias"),
        ];
        if let (Some(c), Some(zc)) = (&self.cross, &z.cross) {
            pairs.extend([
                (&c.ln2_w, &zc.ln2_w, "ln2.weight"),
                (&c.ln2_b, &zc.ln2_b, "ln2.bias"),
                (&c.q_w, &zc.q_w, "cross.q.weight"),
                (&c.q_b, &zc.q_b, "cross.q.bias"),
                (&c.kv_w, &zc.kv_w, "cross k/v weight"),
                (&c.kv_b, &zc.kv_b, "cross k/v bias"),
                (&c.o_w, &zc.o_w, "cross.o.weight"),
                (&c.o_b, &zc.o_b, "cross.o.bias"),
            ]);
        }
        for (have, want, name) in pairs {
            if have.len() != want.len() {
                bail!(
                    "fused training block: {name} has {} values, the shape needs {}",
                    have.len(),
                    want.len()
                );
            }
        }
        Ok(())
    }
}

/// Dropout of a training step: probability `p`, masks drawn from `seed`.
#[derive(Clone, Copy, Debug)]
pub struct Dropout {
    pub p: f32,
    pub seed: u32,
}

impl Dropout {
    /// The seed of one dropout site (`site` 0–3) of block `block`.
    fn site(self, block: usize, site: usize) -> Dropout {
        Dropout {
            p: self.p,
            seed: hash32(self.seed ^ hash32((block * 4 + site) as u32 + 0x5bd1_e995)),
        }
    }
}

/// A 32-bit integer hash (murmur3's finaliser): vectorises with AVX2, unlike a 64-bit one.
#[inline(always)]
fn hash32(x: u32) -> u32 {
    let mut h = x;
    h ^= h >> 16;
    h = h.wrapping_mul(0x85eb_ca6b);
    h ^= h >> 13;
    h = h.wrapping_mul(0xc2b2_ae35);
    h ^ (h >> 16)
}

wide_fn! {
    /// `x[i] ← x[i] · mask(seed, first + i) / (1 − p)`: the same mask for a forward value
    /// and its gradient.
    fn dropout_rows(x: &mut [f32], first: u32, seed: u32, threshold: u32, scale: f32) {
        for (i, v) in x.iter_mut().enumerate() {
            let h = hash32((first.wrapping_add(i as u32)).wrapping_mul(0x9e37_79b1) ^ seed);
            *v = if h >= threshold { *v * scale } else { 0.0 };
        }
    }
}

/// Dropout in place (the forward value or its gradient).
fn dropout_(x: &mut [f32], drop: Dropout) {
    if drop.p <= 0.0 {
        return;
    }
    let threshold = (drop.p.clamp(0.0, 1.0) as f64 * u32::MAX as f64) as u32;
    let scale = 1.0 / (1.0 - drop.p);
    x.par_chunks_mut(1 << 16).enumerate().for_each(|(c, chunk)| {
        dropout_rows(chunk, (c << 16) as u32, drop.seed, threshold, scale);
    });
}

/// A matrix operand: its values from the first element, row and column strides.
#[derive(Clone, Copy)]
struct Mat<'a> {
    data: &'a [f32],
    rs: usize,
    cs: usize,
}

fn mat(data: &[f32], rs: usize, cs: usize) -> Mat<'_> {
    Mat { data, rs, cs }
}

/// Whether an `rows × cols` operand with these strides stays inside its values.
fn fits(m: Mat, rows: usize, cols: usize) -> bool {
    rows == 0 || cols == 0 || (rows - 1) * m.rs + (cols - 1) * m.cs < m.data.len()
}

/// `dst (m × n, row stride dst_rs) ← [dst +] lhs (m × k) · rhs (k × n)` on one thread
/// (the callers split the work into tasks).
fn mm(
    dst: &mut [f32],
    dst_rs: usize,
    (m, n, k): (usize, usize, usize),
    lhs: Mat,
    rhs: Mat,
    accumulate: bool,
) -> Result<()> {
    if m == 0 || n == 0 {
        return Ok(());
    }
    if (m - 1) * dst_rs + n > dst.len() {
        bail!("fused training: a {m} × {n} product does not fit its destination");
    }
    // SAFETY: the destination's extent was checked just above.
    unsafe { mm_ptr(dst.as_mut_ptr(), dst_rs, (m, n, k), lhs, rhs, accumulate) }
}

/// [`mm`] into a raw destination, for tasks that each write their own columns of one
/// buffer; the operands are checked here.
///
/// # Safety
/// `dst` must be valid for writes of `m` rows of `n` values at row stride `dst_rs`, and
/// no other task may write them meanwhile.
unsafe fn mm_ptr(
    dst: *mut f32,
    dst_rs: usize,
    (m, n, k): (usize, usize, usize),
    lhs: Mat,
    rhs: Mat,
    accumulate: bool,
) -> Result<()> {
    if m == 0 || n == 0 {
        return Ok(());
    }
    if !(fits(lhs, m, k) && fits(rhs, k, n)) {
        bail!("fused training: a {m} × {k} · {k} × {n} product does not fit its operands");
    }
    gemm::gemm(
        m,
        n,
        k,
        dst,
        1,
        dst_rs as isize,
        accumulate,
        lhs.data.as_ptr(),
        lhs.cs as isize,
        lhs.rs as isize,
        rhs.data.as_ptr(),
        rhs.cs as isize,
        rhs.rs as isize,
        if accumulate { 1.0 } else { 0.0 },
        1.0,
        false,
        false,
        false,
        gemm::Parallelism::None,
    );
    Ok(())
}

/// `w (out × in)` → `(in × out)`, row-major (gemm packs a row-major right operand with
/// plain copies).
fn transpose(w: &[f32], out: usize, inp: usize) -> Vec<f32> {
    let mut t = vec![0f32; w.len()];
    for o in 0..out {
        for i in 0..inp {
            t[i * out + o] = w[o * inp + i];
        }
    }
    t
}

/// `out (R × n) ← x (R × k) · w_t (k × n) + bias`, in row blocks.
fn linear_fwd(x: &[f32], k: usize, w_t: &[f32], bias: &[f32], out: &mut [f32]) -> Result<()> {
    let n = bias.len();
    if k == 0 || n == 0 || !x.len().is_multiple_of(k) || out.len() != x.len() / k * n || w_t.len() != k * n {
        bail!("fused training: a linear layer's input, weight and output disagree");
    }
    out.par_chunks_mut(ROWS * n)
        .zip(x.par_chunks(ROWS * k))
        .try_for_each(|(o, xs)| {
            let m = xs.len() / k;
            mm(o, n, (m, n, k), mat(xs, k, 1), mat(w_t, n, 1), false)?;
            add_bias_rows(o, bias);
            Ok(())
        })
}

wide_fn! {
    fn add_bias_rows(x: &mut [f32], bias: &[f32]) {
        for row in x.chunks_exact_mut(bias.len()) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += b;
            }
        }
    }
}

wide_fn! {
    /// `sums += column sums of rows`.
    fn column_sums(rows: &[f32], sums: &mut [f32]) {
        for row in rows.chunks_exact(sums.len()) {
            for (s, v) in sums.iter_mut().zip(row) {
                *s += v;
            }
        }
    }
}

/// Gradients of `y = x · wᵀ + b` for `dy (R × n)`: `dx (R × k) ← dy · w` (when asked),
/// `dw (n × k) += dyᵀ · x`, `db += Σ dy`.
fn linear_bwd(dy: &[f32], x: &[f32], w: &[f32], dx: Option<&mut [f32]>, dw: &mut [f32], db: &mut [f32]) -> Result<()> {
    let n = db.len();
    let k = w.len().checked_div(n).unwrap_or(0);
    if n == 0 || k == 0 || !dy.len().is_multiple_of(n) || x.len() != dy.len() / n * k || dw.len() != n * k {
        bail!("fused training: a linear layer's gradient shapes disagree");
    }
    if let Some(dx) = dx {
        dx.par_chunks_mut(ROWS * k)
            .zip(dy.par_chunks(ROWS * n))
            .try_for_each(|(o, g)| {
                let m = g.len() / n;
                mm(o, k, (m, k, n), mat(g, n, 1), mat(w, k, 1), false)
            })?;
    }
    let rows = dy.len() / n;
    let parts: Vec<(Vec<f32>, Vec<f32>)> = (0..rows.div_ceil(SUM_ROWS))
        .into_par_iter()
        .map(|c| {
            let (r0, r1) = (c * SUM_ROWS, ((c + 1) * SUM_ROWS).min(rows));
            let (g, xs) = (&dy[r0 * n..r1 * n], &x[r0 * k..r1 * k]);
            let mut pw = vec![0f32; n * k];
            let mut pb = vec![0f32; n];
            // dyᵀ: the block's rows read as columns.
            mm(&mut pw, k, (n, k, r1 - r0), mat(g, 1, n), mat(xs, k, 1), false)?;
            column_sums(g, &mut pb);
            Ok((pw, pb))
        })
        .collect::<Result<_>>()?;
    for (pw, pb) in parts {
        dw.iter_mut().zip(&pw).for_each(|(a, b)| *a += b);
        db.iter_mut().zip(&pb).for_each(|(a, b)| *a += b);
    }
    Ok(())
}

const LN_EPS: f32 = 1e-5;

wide_fn! {
    /// Layer norm of each `g.len()`-long row: `xhat = (x − mean)·rstd`, `y = xhat·g + b`.
    fn ln_rows(x: &[f32], g: &[f32], b: &[f32], xhat: &mut [f32], rstd: &mut [f32], y: &mut [f32]) {
        let d = g.len();
        for (((xr, hr), r), yr) in x
            .chunks_exact(d)
            .zip(xhat.chunks_exact_mut(d))
            .zip(rstd.iter_mut())
            .zip(y.chunks_exact_mut(d))
        {
            let mean = lanes(xr, 0.0, |a, v| a + v) / d as f32;
            for (h, v) in hr.iter_mut().zip(xr) {
                *h = v - mean;
            }
            let var = dot8(hr, hr) / d as f32;
            let inv = 1.0 / (var + LN_EPS).sqrt();
            *r = inv;
            for (((h, o), gi), bi) in hr.iter_mut().zip(yr.iter_mut()).zip(g).zip(b) {
                *h *= inv;
                *o = *h * gi + bi;
            }
        }
    }
}

/// Layer norm of `x (R × d)` into `xhat`, `rstd (R)` and `y`.
fn ln_fwd(x: &[f32], g: &[f32], b: &[f32], xhat: &mut [f32], rstd: &mut [f32], y: &mut [f32]) {
    let d = g.len();
    x.par_chunks(ROWS * d)
        .zip(xhat.par_chunks_mut(ROWS * d))
        .zip(rstd.par_chunks_mut(ROWS))
        .zip(y.par_chunks_mut(ROWS * d))
        .for_each(|(((x, h), r), y)| ln_rows(x, g, b, h, r, y));
}

wide_fn! {
    /// Per row: `dx += rstd·(dxhat − mean(dxhat) − xhat·mean(dxhat·xhat))` with
    /// `dxhat = dy·g`; `dg += dy·xhat`, `db += dy`.
    fn ln_bwd_rows(dy: &[f32], xhat: &[f32], rstd: &[f32], g: &[f32], dx: &mut [f32], dg: &mut [f32], db: &mut [f32]) {
        let d = g.len();
        let mut dxhat = vec![0f32; d];
        for (((gr, hr), r), xr) in dy
            .chunks_exact(d)
            .zip(xhat.chunks_exact(d))
            .zip(rstd)
            .zip(dx.chunks_exact_mut(d))
        {
            for ((o, gv), gi) in dxhat.iter_mut().zip(gr).zip(g) {
                *o = gv * gi;
            }
            let m1 = lanes(&dxhat, 0.0, |a, v| a + v) / d as f32;
            let m2 = dot8(&dxhat, hr) / d as f32;
            for ((x, o), hv) in xr.iter_mut().zip(&dxhat).zip(hr) {
                *x += r * (o - m1 - hv * m2);
            }
            for (((a, b), gv), hv) in dg.iter_mut().zip(db.iter_mut()).zip(gr).zip(hr) {
                *a += gv * hv;
                *b += gv;
            }
        }
    }
}

/// Layer-norm backward over `R × d` rows; `dx` accumulates, `dg` and `db` accumulate
/// partial sums over [`SUM_ROWS`] blocks in order.
fn ln_bwd(dy: &[f32], xhat: &[f32], rstd: &[f32], g: &[f32], dx: &mut [f32], dg: &mut [f32], db: &mut [f32]) {
    let d = g.len();
    let parts: Vec<(Vec<f32>, Vec<f32>)> = dy
        .par_chunks(SUM_ROWS * d)
        .zip(xhat.par_chunks(SUM_ROWS * d))
        .zip(rstd.par_chunks(SUM_ROWS))
        .zip(dx.par_chunks_mut(SUM_ROWS * d))
        .map(|(((gy, h), r), x)| {
            let (mut pg, mut pb) = (vec![0f32; d], vec![0f32; d]);
            ln_bwd_rows(gy, h, r, g, x, &mut pg, &mut pb);
            (pg, pb)
        })
        .collect();
    for (pg, pb) in parts {
        dg.iter_mut().zip(&pg).for_each(|(a, b)| *a += b);
        db.iter_mut().zip(&pb).for_each(|(a, b)| *a += b);
    }
}

/// adaLN's `y ← y·(1 + scale[b]) + shift[b]` in place, `mods (B × 4d)` holding per batch
/// row `[scale1, shift1, scale2, shift2]`; `which` 0 (before attention) or 2 (before the
/// feed-forward).
fn modulate_fwd(y: &mut [f32], mods: &[f32], s: Shape, which: usize) {
    let d = s.latent;
    y.par_chunks_mut(s.tokens * d).enumerate().for_each(|(bi, rows)| {
        let m = &mods[bi * 4 * d..(bi + 1) * 4 * d];
        let (sc, sh) = (&m[which * d..(which + 1) * d], &m[(which + 1) * d..(which + 2) * d]);
        for row in rows.chunks_exact_mut(d) {
            for ((v, a), b) in row.iter_mut().zip(sc).zip(sh) {
                *v = *v * (1.0 + a) + b;
            }
        }
    });
}

/// Backward of [`modulate_fwd`]: `dy ← dy·(1 + scale)` in place, and into `dmods` the
/// sums over each batch row's tokens of `dy·y` (scale) and `dy` (shift); `y` the
/// unmodulated layer-norm output, rebuilt from `xhat` with the norm's `g`, `b`.
fn modulate_bwd(
    dy: &mut [f32],
    xhat: &[f32],
    (g, b): (&[f32], &[f32]),
    mods: &[f32],
    dmods: &mut [f32],
    s: Shape,
    which: usize,
) {
    let d = s.latent;
    dy.par_chunks_mut(s.tokens * d)
        .zip(xhat.par_chunks(s.tokens * d))
        .zip(dmods.par_chunks_mut(4 * d))
        .enumerate()
        .for_each(|(bi, ((gy, h), dm))| {
            let m = &mods[bi * 4 * d..(bi + 1) * 4 * d];
            let sc = &m[which * d..(which + 1) * d];
            let (dsc, dsh) = dm[which * d..(which + 2) * d].split_at_mut(d);
            for (gr, hr) in gy.chunks_exact_mut(d).zip(h.chunks_exact(d)) {
                for i in 0..d {
                    let y = hr[i] * g[i] + b[i];
                    dsc[i] += gr[i] * y;
                    dsh[i] += gr[i];
                    gr[i] *= 1.0 + sc[i];
                }
            }
        });
}

wide_fn! {
    /// GELU (erf) of `u` into `out`.
    fn gelu_rows(u: &[f32], out: &mut [f32]) {
        for (o, v) in out.iter_mut().zip(u) {
            *o = (erf_approx(v * std::f32::consts::FRAC_1_SQRT_2) + 1.0) * 0.5 * v;
        }
    }
}

wide_fn! {
    /// `g ← g · GELU'(u)`: GELU'(u) = ½(1 + erf(u/√2)) + u·φ(u).
    fn gelu_bwd_rows(g: &mut [f32], u: &[f32]) {
        const INV_SQRT_2PI: f32 = 0.398_942_3;
        for (gv, v) in g.iter_mut().zip(u) {
            let cdf = 0.5 * (1.0 + erf_approx(v * std::f32::consts::FRAC_1_SQRT_2));
            let pdf = exp_approx(-0.5 * v * v) * INV_SQRT_2PI;
            *gv *= cdf + v * pdf;
        }
    }
}

/// `Σ a·b` in eight interleaved lanes (vectorises), always in the same order.
#[inline(always)]
fn dot8(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    for (l, (x, y)) in ra.iter().zip(rb).enumerate() {
        acc[l] += x * y;
    }
    let [a, b, c, d, e, f, g, h] = acc;
    ((a + e) + (c + g)) + ((b + f) + (d + h))
}

wide_fn! {
    /// One row of the softmax backward: `ds ← p ⊙ (dp − Σ dp ⊙ p) · scale`.
    fn softmax_bwd_row(dp: &mut [f32], p: &[f32], scale: f32) {
        let dot = dot8(dp, p);
        for (x, pv) in dp.iter_mut().zip(p) {
            *x = pv * (*x - dot) * scale;
        }
    }
}

/// Where an attention's queries, keys and values lie: each a buffer of `(batch × rows)`
/// rows at a row stride, starting at its first column (the heads side by side from
/// there): self-attention reads all three out of one `qkv (R × 3d)`, cross-attention its
/// queries out of `q (R × d)` and keys and values out of `kv (B·T × 2d)`.
#[derive(Clone, Copy)]
struct Operands<'a> {
    q: (&'a [f32], usize),
    k: (&'a [f32], usize),
    v: (&'a [f32], usize),
    /// Query rows and key rows per batch row.
    nq: usize,
    nk: usize,
}

impl Operands<'_> {
    /// Whether every batch row's heads lie inside the buffers.
    fn fit(&self, batch: usize, d: usize) -> bool {
        let ok = |(buf, rs): (&[f32], usize), rows: usize| {
            rs >= d && (batch * rows == 0 || (batch * rows - 1) * rs + d <= buf.len())
        };
        ok(self.q, self.nq) && ok(self.k, self.nk) && ok(self.v, self.nk)
    }
}

/// Head columns from `col` of an operand's rows from `row`, with its row stride.
fn head_of((buf, rs): (&[f32], usize), row: usize, col: usize) -> (&[f32], usize) {
    (&buf[(row * rs + col).min(buf.len())..], rs)
}

/// Multi-head attention of every (batch row, head), `heads` heads over `d` columns:
/// probabilities into `p (B·heads × nq × nk)`, output into `o (B·nq × d)`, heads side
/// by side; `key_bias (B × nk)` additive.
fn attention_fwd(
    x: Operands,
    key_bias: &[f32],
    (batch, d, h): (usize, usize, usize),
    p: &mut [f32],
    o: &mut [f32],
) -> Result<()> {
    let (nq, nk) = (x.nq, x.nk);
    let dh = d / h;
    let scale = 1.0 / (dh as f32).sqrt();
    if !x.fit(batch, d) || p.len() != batch * h * nq * nk || o.len() != batch * nq * d || key_bias.len() != batch * nk {
        bail!("fused training: attention buffers disagree with the batch shape");
    }
    let dst = OutPtr(o.as_mut_ptr());
    p.par_chunks_mut(nq * nk).enumerate().try_for_each(|(bh, pb)| {
        let (bi, hi) = (bh / h, bh % h);
        let at = |op, rows| head_of(op, bi * rows, hi * dh);
        let ((q, qs), (k, ks), (v, vs)) = (at(x.q, nq), at(x.k, nk), at(x.v, nk));
        mm(pb, nk, (nq, nk, dh), mat(q, qs, 1), mat(k, 1, ks), false)?;
        let kb = &key_bias[bi * nk..(bi + 1) * nk];
        for row in pb.chunks_exact_mut(nk) {
            softmax_row(row, kb, scale);
        }
        // SAFETY: this task alone writes rows bi·nq..(bi+1)·nq of columns
        // hi·dh..(hi+1)·dh of `o`, which outlives the tasks (shapes checked above).
        unsafe {
            mm_ptr(
                dst.get().add(bi * nq * d + hi * dh),
                d,
                (nq, dh, nk),
                mat(pb, nk, 1),
                mat(v, vs, 1),
                false,
            )
        }
    })
}

/// Where an attention's gradients go: dQ, dK and dV as raw destinations with their row
/// strides, at the first column of head 0 (as [`Operands`]).
#[derive(Clone, Copy)]
struct GradOut {
    q: (OutPtr, usize),
    k: (OutPtr, usize),
    v: (OutPtr, usize),
}

/// Backward of [`attention_fwd`] for `d_o (B·nq × d)`: writes dQ, dK and dV (every
/// value of every head of every row) through `out`.
///
/// # Safety
/// `out`'s destinations must be valid for the writes of buffers of [`Operands::fit`]'s
/// extent at their strides, and not be read or written by anything else meanwhile.
unsafe fn attention_bwd(
    d_o: &[f32],
    x: Operands,
    p: &[f32],
    (batch, d, h): (usize, usize, usize),
    out: GradOut,
) -> Result<()> {
    let (nq, nk) = (x.nq, x.nk);
    let dh = d / h;
    let scale = 1.0 / (dh as f32).sqrt();
    if !x.fit(batch, d) || d_o.len() != batch * nq * d || p.len() != batch * h * nq * nk {
        bail!("fused training: attention gradient buffers disagree with the batch shape");
    }
    p.par_chunks(nq * nk).enumerate().try_for_each(|(bh, pb)| {
        let (bi, hi) = (bh / h, bh % h);
        let at = |op, rows| head_of(op, bi * rows, hi * dh);
        let ((q, qs), (k, ks), (v, vs)) = (at(x.q, nq), at(x.k, nk), at(x.v, nk));
        let dst = |(ptr, rs): (OutPtr, usize), rows: usize| (ptr.get().wrapping_add(bi * rows * rs + hi * dh), rs);
        let ((dq, dqs), (dk, dks), (dv, dvs)) = (dst(out.q, nq), dst(out.k, nk), dst(out.v, nk));
        let go = mat(&d_o[bi * nq * d + hi * dh..], d, 1);
        // SAFETY (the three writes below): this task alone writes rows of batch row bi
        // in the columns of head hi of dQ, dK and dV (the caller's promise for the rest).
        // dV = Pᵀ · dO.
        unsafe { mm_ptr(dv, dvs, (nk, dh, nq), mat(pb, 1, nk), go, false)? };
        // dP = dO · Vᵀ, then dS = P ⊙ (dP − rowsum(dP ⊙ P)) · scale.
        let mut ds = vec![0f32; nq * nk];
        mm(&mut ds, nk, (nq, nk, dh), go, mat(v, 1, vs), false)?;
        for (row, pr) in ds.chunks_exact_mut(nk).zip(pb.chunks_exact(nk)) {
            softmax_bwd_row(row, pr, scale);
        }
        // dQ = dS · K, dK = dSᵀ · Q.
        unsafe {
            mm_ptr(dq, dqs, (nq, dh, nk), mat(&ds, nk, 1), mat(k, ks, 1), false)?;
            mm_ptr(dk, dks, (nk, dh, nq), mat(&ds, 1, nk), mat(q, qs, 1), false)
        }
    })
}

/// [`Operands`] of self-attention over `qkv (R × 3d)`.
fn self_operands(qkv: &[f32], s: Shape) -> Operands<'_> {
    let d = s.latent;
    Operands {
        q: (qkv, 3 * d),
        k: (&qkv[d.min(qkv.len())..], 3 * d),
        v: (&qkv[(2 * d).min(qkv.len())..], 3 * d),
        nq: s.tokens,
        nk: s.tokens,
    }
}

/// [`Operands`] of cross-attention: queries `q (R × d)`, keys and values `kv (B·T × 2d)`.
fn cross_operands<'a>(q: &'a [f32], kv: &'a [f32], s: Shape, frames: usize) -> Operands<'a> {
    let d = s.latent;
    Operands {
        q: (q, d),
        k: (kv, 2 * d),
        v: (&kv[d.min(kv.len())..], 2 * d),
        nq: s.tokens,
        nk: frames,
    }
}

/// What a block's backward needs of its forward.
pub struct Saved {
    xhat1: Vec<f32>,
    rstd1: Vec<f32>,
    /// The modulated norm, the q/k/v projection's input.
    a: Vec<f32>,
    qkv: Vec<f32>,
    p: Vec<f32>,
    /// The attention output before its projection.
    o: Vec<f32>,
    cross: Option<CrossSaved>,
    xhat3: Vec<f32>,
    rstd3: Vec<f32>,
    /// The modulated norm, the feed-forward's input.
    f: Vec<f32>,
    /// The feed-forward's pre-activations.
    u: Vec<f32>,
    /// GELU(u) after dropout, the second projection's input.
    gd: Vec<f32>,
}

/// What the cross-attention's backward needs.
struct CrossSaved {
    xhat2: Vec<f32>,
    rstd2: Vec<f32>,
    /// The norm, the query projection's input.
    h2: Vec<f32>,
    q: Vec<f32>,
    kv: Vec<f32>,
    p: Vec<f32>,
    o: Vec<f32>,
}

/// A sequence model's cross-attention context: `(B·T × d)` rows and their additive key
/// mask `(B × T)`.
#[derive(Clone, Copy)]
pub struct Context<'a> {
    pub rows: &'a [f32],
    pub key_bias: &'a [f32],
    pub frames: usize,
}

/// `out ← x · wᵀ + b` for a fresh `out` of `rows × b.len()`.
fn project(x: &[f32], k: usize, w: &[f32], b: &[f32]) -> Result<Vec<f32>> {
    let mut out = vec![0f32; x.len() / k.max(1) * b.len()];
    linear_fwd(x, k, &transpose(w, b.len(), k), b, &mut out)?;
    Ok(out)
}

/// One block's forward in place on `x (R × d)`; `mods (B × 4d)` its adaLN modulation.
fn block_fwd(
    x: &mut [f32],
    w: &BlockWeights,
    mods: Option<&[f32]>,
    s: Shape,
    (key_bias, ctx): (&[f32], Option<Context>),
    drop: [Dropout; 4],
) -> Result<Saved> {
    let (r, d, ff) = (s.rows(), s.latent, s.ff);
    let dims = (s.batch, d, s.heads);
    let (mut xhat1, mut rstd1, mut a) = (vec![0f32; r * d], vec![0f32; r], vec![0f32; r * d]);
    ln_fwd(x, &w.ln1_w, &w.ln1_b, &mut xhat1, &mut rstd1, &mut a);
    if let Some(m) = mods {
        modulate_fwd(&mut a, m, s, 0);
    }
    let qkv = project(&a, d, &w.qkv_w, &w.qkv_b)?;
    let mut p = vec![0f32; s.batch * s.heads * s.tokens * s.tokens];
    let mut o = vec![0f32; r * d];
    attention_fwd(self_operands(&qkv, s), key_bias, dims, &mut p, &mut o)?;
    let mut branch = project(&o, d, &w.o_w, &w.o_b)?;
    dropout_(&mut branch, drop[0]);
    add_(x, &branch);
    let cross = match (&w.cross, ctx) {
        (Some(c), Some(ctx)) => {
            let (mut xhat2, mut rstd2, mut h2) = (vec![0f32; r * d], vec![0f32; r], vec![0f32; r * d]);
            ln_fwd(x, &c.ln2_w, &c.ln2_b, &mut xhat2, &mut rstd2, &mut h2);
            let q = project(&h2, d, &c.q_w, &c.q_b)?;
            let kv = project(ctx.rows, d, &c.kv_w, &c.kv_b)?;
            let mut p = vec![0f32; s.batch * s.heads * s.tokens * ctx.frames];
            let mut o = vec![0f32; r * d];
            attention_fwd(
                cross_operands(&q, &kv, s, ctx.frames),
                ctx.key_bias,
                dims,
                &mut p,
                &mut o,
            )?;
            let mut branch = project(&o, d, &c.o_w, &c.o_b)?;
            dropout_(&mut branch, drop[3]);
            add_(x, &branch);
            Some(CrossSaved {
                xhat2,
                rstd2,
                h2,
                q,
                kv,
                p,
                o,
            })
        }
        (None, None) => None,
        _ => bail!("fused training: a block with cross-attention needs a context, and only it"),
    };
    let (mut xhat3, mut rstd3, mut f) = (vec![0f32; r * d], vec![0f32; r], vec![0f32; r * d]);
    ln_fwd(x, &w.ln3_w, &w.ln3_b, &mut xhat3, &mut rstd3, &mut f);
    if let Some(m) = mods {
        modulate_fwd(&mut f, m, s, 2);
    }
    let u = project(&f, d, &w.ff1_w, &w.ff1_b)?;
    let mut gd = vec![0f32; r * ff];
    gd.par_chunks_mut(ROWS * ff)
        .zip(u.par_chunks(ROWS * ff))
        .for_each(|(g, u)| gelu_rows(u, g));
    dropout_(&mut gd, drop[1]);
    linear_fwd(&gd, ff, &transpose(&w.ff2_w, d, ff), &w.ff2_b, &mut branch)?;
    dropout_(&mut branch, drop[2]);
    add_(x, &branch);
    Ok(Saved {
        xhat1,
        rstd1,
        a,
        qkv,
        p,
        o,
        cross,
        xhat3,
        rstd3,
        f,
        u,
        gd,
    })
}

/// `x ← x + y`.
fn add_(x: &mut [f32], y: &[f32]) {
    x.par_chunks_mut(1 << 16)
        .zip(y.par_chunks(1 << 16))
        .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(u, v)| *u += v));
}

/// The cross-attention branch of [`block_bwd`]: `dx` gains its input's gradient, `dctx`
/// the context's (accumulated); `branch` is scratch of `dx`'s size.
fn cross_attention_bwd(
    dx: &mut [f32],
    branch: &mut [f32],
    (c, sv, g): (&CrossWeights, &CrossSaved, &mut CrossWeights),
    (ctx, dctx): (Context, &mut [f32]),
    s: Shape,
    drop3: Dropout,
) -> Result<()> {
    branch.copy_from_slice(dx);
    dropout_(branch, drop3);
    let (r, d) = (s.rows(), s.latent);
    let dims = (s.batch, d, s.heads);
    let mut d_o = vec![0f32; r * d];
    linear_bwd(branch, &sv.o, &c.o_w, Some(&mut d_o), &mut g.o_w, &mut g.o_b)?;
    let mut dq = vec![0f32; r * d];
    let mut dkv = vec![0f32; sv.kv.len()];
    let x = cross_operands(&sv.q, &sv.kv, s, ctx.frames);
    let out = GradOut {
        q: (OutPtr(dq.as_mut_ptr()), d),
        k: (OutPtr(dkv.as_mut_ptr()), 2 * d),
        v: (OutPtr(dkv.as_mut_ptr().wrapping_add(d)), 2 * d),
    };
    // SAFETY: dq is R × d, and dkv B·T × 2d with dK in its first d columns and
    // dV in the next d: the extents of `x`, written by nothing else meanwhile.
    unsafe { attention_bwd(&d_o, x, &sv.p, dims, out)? };
    let mut dctx_here = vec![0f32; dctx.len()];
    linear_bwd(&dkv, ctx.rows, &c.kv_w, Some(&mut dctx_here), &mut g.kv_w, &mut g.kv_b)?;
    add_(dctx, &dctx_here);
    linear_bwd(&dq, &sv.h2, &c.q_w, Some(&mut *branch), &mut g.q_w, &mut g.q_b)?;
    ln_bwd(branch, &sv.xhat2, &sv.rstd2, &c.ln2_w, dx, &mut g.ln2_w, &mut g.ln2_b);
    Ok(())
}

/// One block's backward: `dx` holds the gradient of its output and becomes that of its
/// input; the weights' gradients go into `grads` (accumulated), the modulation's into
/// `dmods (B × 4d)`, the context's into `dctx (B·T × d)` (accumulated).
#[allow(clippy::too_many_arguments)]
fn block_bwd(
    dx: &mut [f32],
    w: &BlockWeights,
    saved: &Saved,
    mods: Option<(&[f32], &mut [f32])>,
    ctx: Option<(Context, &mut [f32])>,
    s: Shape,
    drop: [Dropout; 4],
    grads: &mut BlockWeights,
) -> Result<()> {
    let (r, d, ff) = (s.rows(), s.latent, s.ff);
    let dims = (s.batch, d, s.heads);
    let (mods, mut dmods) = match mods {
        Some((m, dm)) => (Some(m), Some(dm)),
        None => (None, None),
    };
    // Feed-forward branch.
    let mut branch = dx.to_vec();
    dropout_(&mut branch, drop[2]);
    let mut dh = vec![0f32; r * ff];
    linear_bwd(
        &branch,
        &saved.gd,
        &w.ff2_w,
        Some(&mut dh),
        &mut grads.ff2_w,
        &mut grads.ff2_b,
    )?;
    dropout_(&mut dh, drop[1]);
    dh.par_chunks_mut(ROWS * ff)
        .zip(saved.u.par_chunks(ROWS * ff))
        .for_each(|(g, u)| gelu_bwd_rows(g, u));
    linear_bwd(
        &dh,
        &saved.f,
        &w.ff1_w,
        Some(&mut branch),
        &mut grads.ff1_w,
        &mut grads.ff1_b,
    )?;
    std::mem::drop(dh);
    if let (Some(m), Some(dm)) = (mods, dmods.as_deref_mut()) {
        modulate_bwd(&mut branch, &saved.xhat3, (&w.ln3_w, &w.ln3_b), m, dm, s, 2);
    }
    ln_bwd(
        &branch,
        &saved.xhat3,
        &saved.rstd3,
        &w.ln3_w,
        dx,
        &mut grads.ln3_w,
        &mut grads.ln3_b,
    );
    // Cross-attention branch.
    match (&w.cross, &saved.cross, grads.cross.as_mut(), ctx) {
        (Some(c), Some(sv), Some(g), Some((ctx, dctx))) => {
            cross_attention_bwd(dx, &mut branch, (c, sv, g), (ctx, dctx), s, drop[3])?;
        }
        (None, None, None, None) => {}
        _ => bail!("fused training: a block's cross-attention, its tape and its context disagree"),
    }
    // Attention branch.
    branch.copy_from_slice(dx);
    dropout_(&mut branch, drop[0]);
    let mut d_o = vec![0f32; r * d];
    linear_bwd(
        &branch,
        &saved.o,
        &w.o_w,
        Some(&mut d_o),
        &mut grads.o_w,
        &mut grads.o_b,
    )?;
    let mut dqkv = vec![0f32; r * 3 * d];
    let base = OutPtr(dqkv.as_mut_ptr());
    let out = GradOut {
        q: (base, 3 * d),
        k: (OutPtr(base.get().wrapping_add(d)), 3 * d),
        v: (OutPtr(base.get().wrapping_add(2 * d)), 3 * d),
    };
    // SAFETY: dqkv is R × 3d with dQ, dK and dV side by side, the extents of the
    // self-attention's operands, written by nothing else meanwhile.
    unsafe { attention_bwd(&d_o, self_operands(&saved.qkv, s), &saved.p, dims, out)? };
    linear_bwd(
        &dqkv,
        &saved.a,
        &w.qkv_w,
        Some(&mut branch),
        &mut grads.qkv_w,
        &mut grads.qkv_b,
    )?;
    if let (Some(m), Some(dm)) = (mods, dmods) {
        modulate_bwd(&mut branch, &saved.xhat1, (&w.ln1_w, &w.ln1_b), m, dm, s, 0);
    }
    ln_bwd(
        &branch,
        &saved.xhat1,
        &saved.rstd1,
        &w.ln1_w,
        dx,
        &mut grads.ln1_w,
        &mut grads.ln1_b,
    );
    Ok(())
}

/// Per block, its weights' gradients, and with FiLM its modulation's `(B × 4d)`; and
/// with a context, the context's `(B·T × d)`.
pub struct BlockGrads {
    pub blocks: Vec<BlockWeights>,
    pub modulations: Option<Vec<Vec<f32>>>,
    pub context: Option<Vec<f32>>,
}

/// The blocks' activations a backward needs, from [`forward`].
pub struct Tape {
    saved: Vec<Saved>,
    shape: Shape,
    drop: Dropout,
}

/// Every block forward in place on `h (B·N × d)`; `mods[i] (B × 4d)` block i's adaLN
/// modulation (`None` without FiLM), `key_bias (B × N)` the additive key mask, `ctx`
/// a sequence model's cross-attention context.
pub fn forward(
    h: &mut [f32],
    blocks: &[BlockWeights],
    mods: Option<&[Vec<f32>]>,
    s: Shape,
    (key_bias, ctx): (&[f32], Option<Context>),
    drop: Dropout,
) -> Result<Tape> {
    if s.heads == 0 || !s.latent.is_multiple_of(s.heads) || h.len() != s.rows() * s.latent {
        bail!(
            "fused training: {} values for {} rows of {} ({} heads)",
            h.len(),
            s.rows(),
            s.latent,
            s.heads
        );
    }
    if mods.is_some_and(|m| m.len() != blocks.len() || m.iter().any(|v| v.len() != s.batch * 4 * s.latent)) {
        bail!("fused training: the modulations do not fit the blocks");
    }
    if ctx.is_some_and(|c| c.rows.len() != s.batch * c.frames * s.latent || c.key_bias.len() != s.batch * c.frames) {
        bail!("fused training: the cross-attention context does not fit the batch");
    }
    let mut saved = Vec::with_capacity(blocks.len());
    for (i, w) in blocks.iter().enumerate() {
        w.check(s)?;
        let m = mods.map(|m| m[i].as_slice());
        saved.push(block_fwd(h, w, m, s, (key_bias, ctx), sites(drop, i))?);
    }
    Ok(Tape { saved, shape: s, drop })
}

fn sites(drop: Dropout, block: usize) -> [Dropout; 4] {
    [0, 1, 2, 3].map(|site| drop.site(block, site))
}

/// The backward of [`forward`]: `dh` the gradient of the last block's output, becomes
/// that of the first block's input.
pub fn backward(
    dh: &mut [f32],
    blocks: &[BlockWeights],
    mods: Option<&[Vec<f32>]>,
    ctx: Option<Context>,
    tape: Tape,
) -> Result<BlockGrads> {
    let s = tape.shape;
    if dh.len() != s.rows() * s.latent || tape.saved.len() != blocks.len() {
        bail!("fused training: the gradient does not fit the forward's tape");
    }
    let mut grads: Vec<BlockWeights> = blocks
        .iter()
        .map(|w| BlockWeights::zeros(s, w.cross.is_some()))
        .collect();
    let mut dmods: Option<Vec<Vec<f32>>> = mods.map(|m| m.iter().map(|v| vec![0f32; v.len()]).collect());
    let mut dctx = ctx.map(|c| vec![0f32; c.rows.len()]);
    let mut saved = tape.saved;
    for i in (0..blocks.len()).rev() {
        let Some(sv) = saved.pop() else {
            bail!("fused training: the tape lost block {i}");
        };
        let m = match (mods, dmods.as_mut()) {
            (Some(m), Some(dm)) => Some((m[i].as_slice(), dm[i].as_mut_slice())),
            _ => None,
        };
        let c = match (ctx, dctx.as_mut()) {
            (Some(c), Some(dc)) if blocks[i].cross.is_some() => Some((c, dc.as_mut_slice())),
            _ => None,
        };
        block_bwd(dh, &blocks[i], &sv, m, c, s, sites(tape.drop, i), &mut grads[i])?;
    }
    Ok(BlockGrads {
        blocks: grads,
        modulations: dmods,
        context: dctx,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dropout_keeps_its_share_scaled_and_repeats_its_mask() {
        let mut x = vec![1f32; 1 << 18];
        let drop = Dropout { p: 0.1, seed: 7 };
        dropout_(&mut x, drop);
        let kept = x.iter().filter(|&&v| v != 0.0).count() as f64 / x.len() as f64;
        assert!((kept - 0.9).abs() < 0.005, "kept {kept}");
        assert!(x.iter().all(|&v| v == 0.0 || (v - 1.0 / 0.9).abs() < 1e-6));
        let mut y = vec![1f32; 1 << 18];
        dropout_(&mut y, drop);
        assert_eq!(x, y);
        let mut z = vec![1f32; 1 << 18];
        dropout_(&mut z, Dropout { p: 0.1, seed: 8 });
        assert_ne!(x, z);
        // Neighbouring sites of one step draw different masks.
        let (a, b) = (drop.site(0, 0), drop.site(0, 1));
        assert_ne!(a.seed, b.seed);
    }

    #[test]
    fn a_product_that_does_not_fit_is_an_error() {
        let mut dst = vec![0f32; 4];
        let a = vec![1f32; 4];
        assert!(mm(&mut dst, 2, (2, 2, 3), mat(&a, 3, 1), mat(&a, 2, 1), false).is_err());
        assert!(mm(&mut dst, 2, (2, 2, 2), mat(&a, 2, 1), mat(&a, 2, 1), false).is_ok());
        assert_eq!(dst, vec![2.0; 4]);
    }
}
