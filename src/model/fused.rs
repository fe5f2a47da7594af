//! In-place kernels for the denoisers' inference forward (no autograd): each replaces a
//! chain of candle ops that would allocate and sweep a fresh tensor per op (bias add,
//! GELU, attention scale + key mask + softmax, adaLN modulation, residual add). Bias,
//! modulation and residual kernels do the same f32 operations in the same order as the
//! chain they replace; GELU's erf and softmax's exp are vectorisable approximations
//! (|erf error| ≤ 5e-7, exp relative error ≤ 1e-7, against libm's ~1 ulp), since the
//! scalar libm calls were a third of the forward's time. So the fused forward is within
//! ~1e-5 of the training path (tested in `tests/denoiser.rs`), and deterministic: the
//! same ops in the same order on every run, with or without AVX2 (no fused
//! multiply-adds, fixed-order sums). Rows are split over the CPU threads (rayon).

use candle_core::{bail, CpuStorage, InplaceOp2, InplaceOp3, Layout, Result, Tensor};
use rayon::prelude::*;

/// Rows per rayon task, so small tensors are not split into tasks smaller than the cost
/// of handing them out.
fn rows_per_task(row_len: usize, rows: usize) -> usize {
    (16_384 / row_len.max(1)).clamp(1, rows.max(1))
}

fn contiguous_f32<'a>(s: &'a mut CpuStorage, l: &Layout, name: &str) -> Result<&'a mut [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&mut v[a..b]),
        _ => bail!("{name}: needs a contiguous f32 tensor"),
    }
}

fn read_f32<'a>(s: &'a CpuStorage, l: &Layout, name: &str) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => bail!("{name}: needs a contiguous f32 operand"),
    }
}

/// `$name(args)` runs `$body` compiled for AVX2 where the CPU has it (its loops then
/// vectorise 8 wide), else as built: the same IEEE operations either way (no fused
/// multiply-adds), so the same bits on every x86-64.
macro_rules! wide_fn {
    ($(#[$m:meta])* fn $name:ident($($a:ident: $t:ty),*) $body:block) => {
        $(#[$m])*
        fn $name($($a: $t),*) {
            #[inline(always)]
            fn plain($($a: $t),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($a: $t),*) {
                    plain($($a),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2 (checked just above).
                    return unsafe { avx2($($a),*) };
                }
            }
            plain($($a),*)
        }
    };
}
pub(crate) use wide_fn;

wide_fn! {
    /// Rows of `x` (each `bias.len()` long) ← x + bias, then GELU when `gelu`.
    fn bias_rows(x: &mut [f32], bias: &[f32], gelu: bool) {
        for row in x.chunks_exact_mut(bias.len()) {
            if gelu {
                for (v, b) in row.iter_mut().zip(bias) {
                    *v = gelu_erf(*v + b);
                }
            } else {
                for (v, b) in row.iter_mut().zip(bias) {
                    *v += b;
                }
            }
        }
    }
}

wide_fn! {
    /// Rows of `x` ← (x + bias) + residual: the output projection's bias, then the
    /// residual connection, in the order of the training path.
    fn bias_residual_rows(x: &mut [f32], bias: &[f32], residual: &[f32]) {
        for (row, res) in x.chunks_exact_mut(bias.len()).zip(residual.chunks_exact(bias.len())) {
            for ((v, b), r) in row.iter_mut().zip(bias).zip(res) {
                *v = (*v + b) + r;
            }
        }
    }
}

wide_fn! {
    /// Every `key_bias.len()`-long row of attention scores ← softmax(row · scale + bias).
    fn softmax_rows(s: &mut [f32], key_bias: &[f32], scale: f32) {
        for row in s.chunks_exact_mut(key_bias.len()) {
            softmax_row(row, key_bias, scale);
        }
    }
}

/// erf as a rational function of x² (the approximation of Eigen and XLA), clamped to
/// ±4 where erf is 1 to f32 precision: |error| ≤ 5e-7, no branches, so it vectorises.
#[inline(always)]
pub(crate) fn erf_approx(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = -2.726_142_3e-10f32;
    for c in [
        2.770_681_4e-8f32,
        -2.101_024e-6,
        -5.692_506_4e-5,
        -7.349_906_3e-4,
        -2.954_6e-3,
        -1.609_603_3e-2,
    ] {
        p = p * x2 + c;
    }
    let mut q = -1.456_607_2e-5f32;
    for c in [-2.133_740_6e-4f32, -1.682_827e-3, -7.373_329e-3, -1.426_474e-2] {
        q = q * x2 + c;
    }
    x * p / q
}

/// GELU with erf, as candle's `gelu_erf` but with [`erf_approx`].
#[inline(always)]
pub(crate) fn gelu_erf(h: f32) -> f32 {
    (erf_approx(h * std::f32::consts::FRAC_1_SQRT_2) + 1.) * 0.5 * h
}

/// eˣ by Cephes' range reduction and polynomial (relative error ≤ 1e-7), branch-free;
/// x below −87 (masked keys: −1e9) gives ~1e-38, where exact exp gives 0.
#[inline(always)]
pub(crate) fn exp_approx(x: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0; // 1.5·2²³: adding it rounds to an integer
    let x = x.clamp(-87.0, 88.0);
    let t = x * std::f32::consts::LOG2_E + ROUND;
    let n = (t.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    let fx = t - ROUND;
    let r = x - fx * 0.693_359_4 - fx * -2.121_944_4e-4;
    let mut y = 1.987_569_1e-4f32;
    for c in [1.398_2e-3f32, 8.333_452e-3, 4.166_579_6e-2, 0.166_666_65, 0.5] {
        y = y * r + c;
    }
    let y = y * r * r + r + 1.0;
    y * f32::from_bits((n.wrapping_add(127) << 23) as u32)
}

/// Sum or max of a row in eight interleaved lanes (vectorises), always in the same order.
#[inline(always)]
pub(crate) fn lanes(row: &[f32], init: f32, op: impl Fn(f32, f32) -> f32) -> f32 {
    let mut acc = [init; 8];
    let mut chunks = row.chunks_exact(8);
    for c in &mut chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a = op(*a, *v);
        }
    }
    for (a, v) in acc.iter_mut().zip(chunks.remainder()) {
        *a = op(*a, *v);
    }
    let [a, b, c, d, e, f, g, h] = acc;
    op(op(op(a, e), op(c, g)), op(op(b, f), op(d, h)))
}

/// One attention row in place: scores · scale + key bias, then softmax.
#[inline(always)]
pub(crate) fn softmax_row(row: &mut [f32], key_bias: &[f32], scale: f32) {
    for (x, c) in row.iter_mut().zip(key_bias) {
        *x = *x * scale + c;
    }
    let max = lanes(row, f32::NEG_INFINITY, |a, b| if b > a { b } else { a });
    for x in row.iter_mut() {
        *x = exp_approx(*x - max);
    }
    let inv = 1.0 / lanes(row, 0.0, |a, b| a + b);
    for x in row.iter_mut() {
        *x *= inv;
    }
}

/// x ← x + bias (bias over the last dim); or, with `whole`, x ← x + y for a `y` of
/// x's own shape.
struct BiasAct {
    whole: bool,
}

impl InplaceOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "bias-add"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let x = contiguous_f32(s1, l1, self.name())?;
        let bias = read_f32(s2, l2, self.name())?;
        let n = bias.len();
        if n == 0 || x.len() % n != 0 || (self.whole && n != x.len()) {
            bail!("bias-act: an operand of {n} does not fit {} values", x.len());
        }
        if self.whole {
            x.par_chunks_mut(16_384)
                .zip(bias.par_chunks(16_384))
                .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(u, v)| *u += v));
            return Ok(());
        }
        x.par_chunks_mut(n * rows_per_task(n, x.len() / n)).for_each(|rows| {
            bias_rows(rows, bias, false);
        });
        Ok(())
    }
}

/// `x (…, n)` ← x + bias, in place.
pub fn add_bias_(x: &Tensor, bias: &Tensor) -> Result<()> {
    x.inplace_op2(bias, &BiasAct { whole: false })
}

/// `x (B, T, d)` ← x · scale[b] + shift[b] (adaLN; `scale` already holds 1 + s).
struct Modulate;

impl InplaceOp3 for Modulate {
    fn name(&self) -> &'static str {
        "modulate"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<()> {
        let x = contiguous_f32(s1, l1, self.name())?;
        let scale = read_f32(s2, l2, self.name())?;
        let shift = read_f32(s3, l3, self.name())?;
        let d = l1.dims().last().copied().unwrap_or(0);
        let b = l1.dims().first().copied().unwrap_or(0);
        if d == 0 || b == 0 || scale.len() != b * d || shift.len() != b * d {
            bail!("modulate: scale/shift must be (B, 1, d)");
        }
        let per_batch = x.len() / b;
        x.par_chunks_mut(per_batch).enumerate().for_each(|(bi, xs)| {
            let (sc, sh) = (&scale[bi * d..(bi + 1) * d], &shift[bi * d..(bi + 1) * d]);
            for row in xs.chunks_exact_mut(d) {
                for ((v, s), t) in row.iter_mut().zip(sc).zip(sh) {
                    *v = *v * s + t;
                }
            }
        });
        Ok(())
    }
}

/// `x (B, T, d)` ← x · scale + shift with `scale`, `shift` `(B, 1, d)`, in place.
pub fn modulate_(x: &Tensor, scale: &Tensor, shift: &Tensor) -> Result<()> {
    x.inplace_op3(&scale.contiguous()?, &shift.contiguous()?, &Modulate)
}

/// `x ← x + y` in place (a residual connection into a fresh branch output).
pub fn add_(x: &Tensor, y: &Tensor) -> Result<()> {
    x.inplace_op2(&y.contiguous()?, &BiasAct { whole: true })
}

/// A raw pointer the rayon tasks of [`attention`] write through, each into its own
/// disjoint rows and columns of the output.
#[derive(Clone, Copy)]
pub(crate) struct OutPtr(pub(crate) *mut f32);
// SAFETY: every task writes a disjoint (batch, head) block; the buffer outlives them.
unsafe impl Send for OutPtr {}
unsafe impl Sync for OutPtr {}

impl OutPtr {
    /// Through a method, so closures capture the whole `Send` wrapper, not the field.
    pub(crate) fn get(self) -> *mut f32 {
        self.0
    }
}

fn slice_of<'a>(storage: &'a candle_core::Storage, layout: &Layout, name: &str) -> Result<&'a [f32]> {
    match (storage, layout.contiguous_offsets()) {
        (candle_core::Storage::Cpu(CpuStorage::F32(v)), Some((a, b))) => Ok(&v[a..b]),
        _ => bail!("attention: {name} must be a contiguous f32 CPU tensor"),
    }
}

/// Where one attention operand's heads lie in a projection: `(B, T, width)` rows, head
/// `i` at columns `col + i·dh`.
pub struct Heads<'a> {
    pub proj: &'a Tensor,
    pub col: usize,
}

/// dst (m × n, row stride `dst_rs`) = lhs (m × k) · rhs (k × n), operands given as
/// (pointer, row stride, column stride); one thread (the caller parallelises), the
/// products candle's matmul makes.
///
/// # Safety
/// Every pointer with its strides must stay inside its buffer.
#[allow(clippy::too_many_arguments)]
unsafe fn product(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: usize,
    lhs: (*const f32, usize, usize),
    rhs: (*const f32, usize, usize),
) {
    gemm::gemm(
        m,
        n,
        k,
        dst,
        1,
        dst_rs as isize,
        false,
        lhs.0,
        lhs.2 as isize,
        lhs.1 as isize,
        rhs.0,
        rhs.2 as isize,
        rhs.1 as isize,
        0.0,
        1.0,
        false,
        false,
        false,
        gemm::Parallelism::None,
    )
}

/// Multi-head attention core for inference, read straight out of the projections
/// (no head-split copies): queries `q`, keys `k` and values `v` (`(B, T, width)` each,
/// possibly the same fused q/k/v product), `heads` × `dh`, additive `key_bias (B, Tk)`
/// → `(B, Tq, heads·dh)`, heads side by side. Each (batch, head) is one rayon task:
/// Q·Kᵀ into a scratch block, scale + mask + softmax in place, ·V straight into its
/// columns of the output — no scores tensor, no transposes. The same gemm products as
/// candle's batched matmul path; the softmax's exp is [`exp_approx`].
#[allow(clippy::too_many_arguments)]
pub fn attention(
    q: Heads,
    k: Heads,
    v: Heads,
    heads: usize,
    dh: usize,
    key_bias: &Tensor,
    scale: f64,
) -> Result<Tensor> {
    let (b, tq, wq) = q.proj.dims3()?;
    let (_, tk, wk) = k.proj.dims3()?;
    let (_, _, wv) = v.proj.dims3()?;
    let (qs, ql) = q.proj.storage_and_layout();
    let (ks, kl) = k.proj.storage_and_layout();
    let (vs, vl) = v.proj.storage_and_layout();
    let (bs, bl) = key_bias.storage_and_layout();
    let (qd, kd, vd) = (
        slice_of(&qs, ql, "q")?,
        slice_of(&ks, kl, "k")?,
        slice_of(&vs, vl, "v")?,
    );
    let bias = slice_of(&bs, bl, "key bias")?;
    let d = heads * dh;
    if q.col + d > wq
        || k.col + d > wk
        || v.col + d > wv
        || kd.len() != b * tk * wk
        || vd.len() != b * tk * wv
        || bias.len() != b * tk
    {
        bail!("attention: shapes of q, k, v and the key bias disagree");
    }
    let mut out = vec![0f32; b * tq * d];
    let dst = OutPtr(out.as_mut_ptr());
    let scale = scale as f32;
    (0..b * heads).into_par_iter().for_each(|bh| {
        let (bi, hi) = (bh / heads, bh % heads);
        let qp = &qd[bi * tq * wq + q.col + hi * dh..];
        let kp = &kd[bi * tk * wk + k.col + hi * dh..];
        let vp = &vd[bi * tk * wv + v.col + hi * dh..];
        let mut s = vec![0f32; tq * tk];
        // SAFETY: the pointers and strides stay inside q, k, s (sizes checked above).
        unsafe {
            product(
                tq,
                tk,
                dh,
                s.as_mut_ptr(),
                tk,
                (qp.as_ptr(), wq, 1),
                (kp.as_ptr(), 1, wk),
            )
        };
        let kb = &bias[bi * tk..(bi + 1) * tk];
        softmax_rows(&mut s, kb, scale);
        // SAFETY: this task alone writes rows bi·tq.. of columns hi·dh..(hi+1)·dh.
        let at = bi * tq * d + hi * dh;
        unsafe {
            product(
                tq,
                dh,
                tk,
                dst.get().add(at),
                d,
                (s.as_ptr(), tk, 1),
                (vp.as_ptr(), wv, 1),
            )
        };
    });
    Tensor::from_vec(out, (b, tq, d), &candle_core::Device::Cpu)
}

/// Rows per task of [`feed_forward`] and [`linear`]: a task's rows of the input, its
/// output and (for the feed-forward) its `rows × ff` hidden block stay in the core's L2
/// cache between the products instead of going to memory and back.
const FF_ROWS: usize = 256;

/// Rows per task for `rows` rows: [`FF_ROWS`], but small batches (a single crop's
/// conditional and unconditional rows) split into at least four tasks so both cores
/// work. A function of the row count alone, so the same products on any machine.
fn rows_per_block(rows: usize) -> usize {
    rows.div_ceil(4).next_multiple_of(8).clamp(16, FF_ROWS)
}

/// The contiguous f32 slices of the storages `guards` hold, checked, named for errors.
fn slices<'a, G: std::ops::Deref<Target = candle_core::Storage>, const N: usize>(
    guards: &'a [(G, &'a Layout); N],
    names: [&str; N],
) -> Result<[&'a [f32]; N]> {
    let mut out = [&[][..]; N];
    for (i, ((st, l), name)) in guards.iter().zip(names).enumerate() {
        out[i] = slice_of(st, l, name)?;
    }
    Ok(out)
}

/// A fresh `len`-value buffer the rayon tasks fill through [`OutPtr`]: not zeroed first,
/// as every product here overwrites its destination (`read_dst` false).
fn uninit_buffer(len: usize) -> (Vec<f32>, OutPtr) {
    let mut v: Vec<f32> = Vec::with_capacity(len);
    let ptr = OutPtr(v.as_mut_ptr());
    (v, ptr)
}

/// A linear layer for inference: `x (…, k)` · `w_t (k, n)` + `bias (n)`, plus
/// `residual (…, n)` when given (added after the bias, as the training path's
/// `x + Linear(h)`), in row blocks of [`FF_ROWS`], one single-threaded product per rayon
/// task: on two cores that scales better than one product split inside gemm, and the
/// bias and residual are added while the block is still in cache.
pub fn linear(x: &Tensor, w_t: &Tensor, bias: &Tensor, residual: Option<&Tensor>) -> Result<Tensor> {
    let dims = x.dims().to_vec();
    let Some((&k, lead)) = dims.split_last() else {
        bail!("linear: x must have at least one dimension");
    };
    let (k1, n) = w_t.dims2()?;
    let rows: usize = lead.iter().product();
    let x = x.contiguous()?;
    let residual = match residual {
        Some(r) => r.contiguous()?,
        // An empty stand-in keeps one code path for the guards; never read.
        None => Tensor::zeros(0, candle_core::DType::F32, &candle_core::Device::Cpu)?,
    };
    let guards = [
        x.storage_and_layout(),
        w_t.storage_and_layout(),
        bias.storage_and_layout(),
        residual.storage_and_layout(),
    ];
    let [xd, wd, bd, rd] = slices(&guards, ["x", "w_t", "bias", "residual"])?;
    let with_residual = !rd.is_empty();
    if k1 != k || wd.len() != k * n || bd.len() != n || (with_residual && rd.len() != rows * n) {
        bail!("linear: x (…, {k}), the weight ({k1} × {n}), the bias and the residual disagree");
    }
    let (mut out, dst) = uninit_buffer(rows * n);
    let per = rows_per_block(rows);
    (0..rows.div_ceil(per)).into_par_iter().for_each(|blk| {
        let r0 = blk * per;
        let m = per.min(rows - r0);
        // SAFETY: this task alone writes rows r0..r0 + m of the output, which has
        // rows × n values of capacity; x has rows × k values.
        let o = unsafe {
            let at = dst.get().add(r0 * n);
            product(m, n, k, at, n, (xd[r0 * k..].as_ptr(), k, 1), (wd.as_ptr(), n, 1));
            std::slice::from_raw_parts_mut(at, m * n)
        };
        if with_residual {
            bias_residual_rows(o, bd, &rd[r0 * n..(r0 + m) * n]);
        } else {
            bias_rows(o, bd, false);
        }
    });
    // SAFETY: the tasks above wrote every one of the rows × n values.
    unsafe { out.set_len(rows * n) };
    let mut shape = lead.to_vec();
    shape.push(n);
    Tensor::from_vec(out, shape, &candle_core::Device::Cpu)
}

/// The pre-LN block's feed-forward with its residual, for inference:
/// `x + (GELU(h·w1t + b1)·w2t + b2)`, `h` and `x` `(B, T, d)`, `w1t (d, ff)`, `w2t (ff, d)`
/// (`Linear` weights transposed to row-major, once per generation: gemm packs a
/// row-major right operand with plain copies and a transposed one element by element,
/// in every task). Row block by row block, one rayon task each: the hidden activations
/// never exist as a whole tensor. The same products, bias, GELU and residual as the
/// training path's `Linear`s, `gelu_erf` and add, with [`erf_approx`] for erf.
pub fn feed_forward(h: &Tensor, w1t: &Tensor, b1: &Tensor, w2t: &Tensor, b2: &Tensor, x: &Tensor) -> Result<Tensor> {
    let (b, t, d) = h.dims3()?;
    let (d1, ff) = w1t.dims2()?;
    let (h, x) = (h.contiguous()?, x.contiguous()?);
    let guards = [
        h.storage_and_layout(),
        w1t.storage_and_layout(),
        b1.storage_and_layout(),
        w2t.storage_and_layout(),
        b2.storage_and_layout(),
        x.storage_and_layout(),
    ];
    let [hd, w1d, b1d, w2d, b2d, xd] = slices(&guards, ["h", "w1", "b1", "w2", "b2", "x"])?;
    if d1 != d || w2d.len() != d * ff || b1d.len() != ff || b2d.len() != d || xd.len() != hd.len() {
        bail!("feed_forward: shapes of h, the weights and the residual disagree");
    }
    let rows = b * t;
    let (mut out, dst) = uninit_buffer(rows * d);
    let per = rows_per_block(rows);
    (0..rows.div_ceil(per)).into_par_iter().for_each(|blk| {
        let r0 = blk * per;
        let m = per.min(rows - r0);
        let (mut mid, mid_ptr) = uninit_buffer(m * ff);
        // SAFETY: m rows of h from r0 by w1t (d × ff), into `mid` (m × ff of capacity);
        // then `mid` by w2t (ff × d) into this task's own rows of the output.
        let o = unsafe {
            product(
                m,
                ff,
                d,
                mid_ptr.get(),
                ff,
                (hd[r0 * d..].as_ptr(), d, 1),
                (w1d.as_ptr(), ff, 1),
            );
            mid.set_len(m * ff);
            bias_rows(&mut mid, b1d, true);
            let at = dst.get().add(r0 * d);
            product(m, d, ff, at, d, (mid.as_ptr(), ff, 1), (w2d.as_ptr(), d, 1));
            std::slice::from_raw_parts_mut(at, m * d)
        };
        bias_residual_rows(o, b2d, &xd[r0 * d..(r0 + m) * d]);
    });
    // SAFETY: the tasks above wrote every one of the rows × d values.
    unsafe { out.set_len(rows * d) };
    Tensor::from_vec(out, (b, t, d), &candle_core::Device::Cpu)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_approximations_stay_within_their_stated_error() {
        // A dense grid over every input the forward can produce, and the far tails.
        let grid = (-600_000..=600_000).map(|i| i as f32 * 1e-5);
        let mut worst_erf = 0f64;
        let mut worst_exp = 0f64;
        for x in grid.chain([-1e9, -50.0, -4.5, 4.5, 50.0, 1e9]) {
            worst_erf = worst_erf.max((erf_approx(x) as f64 - libm::erf(x as f64)).abs());
            let e = (x * 14.5).clamp(-87.0, 0.0);
            let exact = (e as f64).exp();
            worst_exp = worst_exp.max((exp_approx(e) as f64 - exact).abs() / exact);
        }
        assert!(worst_erf <= 5e-7, "erf error {worst_erf}");
        assert!(worst_exp <= 2e-7, "exp relative error {worst_exp}");
        // Masked keys (score − 1e9) vanish next to any visible one.
        assert!(exp_approx(-1e9) < 1e-37);
        assert!(erf_approx(f32::NAN).is_nan() && gelu_erf(f32::NAN).is_nan());
    }

    #[test]
    fn a_softmax_row_sums_to_one_and_ignores_masked_keys() {
        let mut row: Vec<f32> = (0..123).map(|i| (i as f32 * 0.37).sin() * 9.0).collect();
        let mut bias = vec![0f32; 123];
        bias[100..].fill(-1e9);
        softmax_row(&mut row, &bias, 0.125);
        let total: f64 = row.iter().map(|&v| v as f64).sum();
        assert!((total - 1.0).abs() < 1e-6, "sum {total}");
        assert!(row[100..].iter().all(|&v| v < 1e-30));
        // Against an f64 softmax of the same scores.
        let scores: Vec<f64> = (0..100).map(|i| (i as f32 * 0.37).sin() as f64 * 9.0 * 0.125).collect();
        let m = scores.iter().cloned().fold(f64::MIN, f64::max);
        let z: f64 = scores.iter().map(|s| (s - m).exp()).sum();
        for (v, s) in row.iter().zip(&scores) {
            assert!((*v as f64 - (s - m).exp() / z).abs() < 1e-7);
        }
    }
}
