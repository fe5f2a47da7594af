//! In-place kernels for the denoisers' inference forward (no autograd): each replaces a
//! chain of candle ops that would allocate and sweep a fresh tensor per op (bias add,
//! GELU, attention scale + key mask + softmax, adaLN modulation, residual add). Every
//! kernel does the same f32 operations in the same order as the chain it replaces, so
//! the fused forward gives the same bits as the training-path forward (tested in
//! `tests/denoiser.rs`). Rows are split over the CPU threads (rayon).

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

/// x ← x + bias (bias over the last dim), then GELU (erf) when `gelu`; or, with
/// `whole`, x ← x + y for a `y` of x's own shape.
struct BiasAct {
    gelu: bool,
    whole: bool,
}

impl InplaceOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "bias-act"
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
        let gelu = self.gelu;
        x.par_chunks_mut(n * rows_per_task(n, x.len() / n)).for_each(|rows| {
            for row in rows.chunks_exact_mut(n) {
                for (v, b) in row.iter_mut().zip(bias) {
                    let h = *v + b;
                    // candle's gelu_erf, term for term.
                    *v = if gelu {
                        (libm::erff(h * std::f32::consts::FRAC_1_SQRT_2) + 1.) * 0.5 * h
                    } else {
                        h
                    };
                }
            }
        });
        Ok(())
    }
}

/// `x (…, n)` ← x + bias, in place.
pub fn add_bias_(x: &Tensor, bias: &Tensor) -> Result<()> {
    x.inplace_op2(
        bias,
        &BiasAct {
            gelu: false,
            whole: false,
        },
    )
}

/// `x (…, n)` ← GELU(x + bias), in place.
pub fn add_bias_gelu_(x: &Tensor, bias: &Tensor) -> Result<()> {
    x.inplace_op2(
        bias,
        &BiasAct {
            gelu: true,
            whole: false,
        },
    )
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
    x.inplace_op2(
        &y.contiguous()?,
        &BiasAct {
            gelu: false,
            whole: true,
        },
    )
}

/// A raw pointer the rayon tasks of [`attention`] write through, each into its own
/// disjoint rows and columns of the output.
#[derive(Clone, Copy)]
struct OutPtr(*mut f32);
// SAFETY: every task writes a disjoint (batch, head) block; the buffer outlives them.
unsafe impl Send for OutPtr {}
unsafe impl Sync for OutPtr {}

impl OutPtr {
    /// Through a method, so closures capture the whole `Send` wrapper, not the field.
    fn get(self) -> *mut f32 {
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
/// columns of the output — no scores tensor, no transposes. The same gemm products and
/// softmax as candle's batched matmul path, so the same bits.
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
    use candle_core::cpu::kernels::VecOps;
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
        for row in s.chunks_exact_mut(tk) {
            for (x, c) in row.iter_mut().zip(kb) {
                *x = (*x * scale + 0.0) + c;
            }
            let mut max = f32::NEG_INFINITY;
            // SAFETY: `row` holds `tk` values.
            unsafe { f32::vec_reduce_max(row.as_ptr(), &mut max, tk) };
            for x in row.iter_mut() {
                *x = (*x - max).exp();
            }
            let mut sum = 0f32;
            // SAFETY: as above.
            unsafe { f32::vec_reduce_sum(row.as_ptr(), &mut sum, tk) };
            for x in row.iter_mut() {
                *x /= sum;
            }
        }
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
