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

/// x ← x + bias (bias over the last dim), then GELU (erf) when `gelu`.
struct BiasAct {
    gelu: bool,
}

impl InplaceOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "bias-act"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let x = contiguous_f32(s1, l1, self.name())?;
        let bias = read_f32(s2, l2, self.name())?;
        let n = bias.len();
        if n == 0 || x.len() % n != 0 {
            bail!("bias-act: bias of {n} does not divide {} values", x.len());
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
    x.inplace_op2(bias, &BiasAct { gelu: false })
}

/// `x (…, n)` ← GELU(x + bias), in place.
pub fn add_bias_gelu_(x: &Tensor, bias: &Tensor) -> Result<()> {
    x.inplace_op2(bias, &BiasAct { gelu: true })
}

/// Attention scores `(B, H, Tq, Tk)` ← softmax(scores · scale + key_bias[b]) over keys.
struct MaskedSoftmax {
    scale: f32,
    heads_times_queries: usize,
}

impl InplaceOp2 for MaskedSoftmax {
    fn name(&self) -> &'static str {
        "masked-softmax"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        use candle_core::cpu::kernels::VecOps;
        let x = contiguous_f32(s1, l1, self.name())?;
        let bias = read_f32(s2, l2, self.name())?;
        let tk = l1.dims().last().copied().unwrap_or(0);
        let per_batch = self.heads_times_queries * tk;
        if tk == 0 || per_batch == 0 || x.len() != bias.len() / tk * per_batch {
            bail!(
                "masked-softmax: {} scores do not match a key bias of {}",
                x.len(),
                bias.len()
            );
        }
        let (scale, hq) = (self.scale, self.heads_times_queries);
        x.par_chunks_mut(tk).enumerate().for_each(|(r, row)| {
            let kb = &bias[(r / hq) * tk..(r / hq + 1) * tk];
            for (v, b) in row.iter_mut().zip(kb) {
                // `scores / √dh` is candle's affine (v·m + 0), then the broadcast add.
                *v = (*v * scale + 0.0) + b;
            }
            let mut max = f32::NEG_INFINITY;
            // SAFETY: `row` holds `tk` > 0 values and `max` is a valid f32.
            unsafe { f32::vec_reduce_max(row.as_ptr(), &mut max, tk) };
            for v in row.iter_mut() {
                *v = (*v - max).exp();
            }
            let mut sum = 0f32;
            // SAFETY: as above.
            unsafe { f32::vec_reduce_sum(row.as_ptr(), &mut sum, tk) };
            for v in row.iter_mut() {
                *v /= sum;
            }
        });
        Ok(())
    }
}

/// Softmax over the keys of `scores (B, H, Tq, Tk)` after `· scale` and the additive key
/// bias `(B, Tk)`, in place.
pub fn masked_softmax_(scores: &Tensor, key_bias: &Tensor, scale: f64) -> Result<()> {
    let (_, h, tq, _) = scores.dims4()?;
    scores.inplace_op2(
        key_bias,
        &MaskedSoftmax {
            scale: scale as f32,
            heads_times_queries: h * tq,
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

/// x ← x + y, same shapes.
struct AddInto;

impl InplaceOp2 for AddInto {
    fn name(&self) -> &'static str {
        "add-into"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let x = contiguous_f32(s1, l1, self.name())?;
        let y = read_f32(s2, l2, self.name())?;
        if x.len() != y.len() {
            bail!("add-into: {} vs {} values", x.len(), y.len());
        }
        x.par_chunks_mut(16_384)
            .zip(y.par_chunks(16_384))
            .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(u, v)| *u += v));
        Ok(())
    }
}

/// `x ← x + y` in place (a residual connection into a fresh branch output).
pub fn add_(x: &Tensor, y: &Tensor) -> Result<()> {
    x.inplace_op2(&y.contiguous()?, &AddInto)
}
