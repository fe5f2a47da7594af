//! A training step with the blocks' hand-written backward ([`crate::model::fused_train`]):
//! candle's autograd keeps the small parts around them (the input projection and
//! positions, the timestep, text and register tokens and the FiLM modulations before
//! them; the output norm, projection and loss after them), and the blocks run on plain
//! buffers in between. The blocks' output enters the loss as a leaf variable, so the
//! loss's backward gives its gradient; the blocks' backward turns that into their
//! weights' gradients and the gradient of their inputs; and one more backward, of
//! `Σ input · its gradient`, carries those through the parts before the blocks. The
//! result is one gradient store, as `loss.backward()` would give, for AdamW.

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use rand::RngCore;
use rand_chacha::ChaCha8Rng;

use super::loss::{batch_mse, batch_velocity_mse, randn, TensorBatch};
use crate::model::denoiser::Denoiser;
use crate::model::diffusion::Schedule;
use crate::model::fused_train::{self, BlockWeights, Context, CrossWeights, Dropout, Shape};

/// What a fused step gives: the plain x̂0 loss, the velocity loss (when weighted) and
/// the gradients of `plain + velocity_weight · velocity`.
pub struct StepGrads {
    pub plain: Tensor,
    pub velocity: Option<Tensor>,
    pub grads: GradStore,
}

fn values(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

/// The blocks' weights as the kernels' buffers, from the model's tensors per block
/// ([`Denoiser::block_parameters`]: 16, or 26 with cross-attention).
fn block_weights(params: &[Vec<&Tensor>]) -> candle_core::Result<Vec<BlockWeights>> {
    params
        .iter()
        .map(|p| {
            if p.len() != 16 && p.len() != 26 {
                candle_core::bail!("fused training: a block of {} tensors", p.len());
            }
            let cross = match p.len() {
                26 => Some(CrossWeights {
                    ln2_w: values(p[16])?,
                    ln2_b: values(p[17])?,
                    q_w: values(p[18])?,
                    q_b: values(p[19])?,
                    kv_w: [values(p[20])?, values(p[22])?].concat(),
                    kv_b: [values(p[21])?, values(p[23])?].concat(),
                    o_w: values(p[24])?,
                    o_b: values(p[25])?,
                }),
                _ => None,
            };
            Ok(BlockWeights {
                ln1_w: values(p[0])?,
                ln1_b: values(p[1])?,
                qkv_w: [values(p[2])?, values(p[4])?, values(p[6])?].concat(),
                qkv_b: [values(p[3])?, values(p[5])?, values(p[7])?].concat(),
                o_w: values(p[8])?,
                o_b: values(p[9])?,
                ln3_w: values(p[10])?,
                ln3_b: values(p[11])?,
                ff1_w: values(p[12])?,
                ff1_b: values(p[13])?,
                ff2_w: values(p[14])?,
                ff2_b: values(p[15])?,
                cross,
            })
        })
        .collect()
}

/// Puts one block's gradients into `store` under its tensors (the order of
/// [`block_weights`]).
fn insert_block_grads(store: &mut GradStore, p: &[&Tensor], g: BlockWeights) -> candle_core::Result<()> {
    let d = g.ln1_w.len();
    let mut pieces: Vec<&[f32]> = vec![
        &g.ln1_w,
        &g.ln1_b,
        &g.qkv_w[..d * d],
        &g.qkv_b[..d],
        &g.qkv_w[d * d..2 * d * d],
        &g.qkv_b[d..2 * d],
        &g.qkv_w[2 * d * d..],
        &g.qkv_b[2 * d..],
        &g.o_w,
        &g.o_b,
        &g.ln3_w,
        &g.ln3_b,
        &g.ff1_w,
        &g.ff1_b,
        &g.ff2_w,
        &g.ff2_b,
    ];
    if let Some(c) = &g.cross {
        pieces.extend([
            &c.ln2_w[..],
            &c.ln2_b,
            &c.q_w,
            &c.q_b,
            &c.kv_w[..d * d],
            &c.kv_b[..d],
            &c.kv_w[d * d..],
            &c.kv_b[d..],
            &c.o_w,
            &c.o_b,
        ]);
    }
    if pieces.len() != p.len() {
        candle_core::bail!("fused training: {} gradients for {} tensors", pieces.len(), p.len());
    }
    for (t, v) in p.iter().zip(pieces) {
        store.insert(t, Tensor::from_slice(v, t.shape(), t.device())?);
    }
    Ok(())
}

/// The inputs of one training forward: noisy motion at its timesteps, and the batch's
/// condition, frame mask and keep flags.
pub struct StepInput<'a> {
    pub x_t: &'a Tensor,
    pub timesteps: &'a [u32],
    pub cond: &'a Tensor,
    pub mask: &'a Tensor,
    pub keep: &'a Tensor,
}

/// The gradients of `loss(x̂0)` for the model's prediction x̂0 of `input` in training
/// mode, through the blocks' hand-written backward: `loss` returns the loss to
/// differentiate and what the caller keeps of it. `None` for a model it does not cover
/// (a projection or norm without bias), which trains on the autograd path.
pub fn grads_of<T>(
    model: &Denoiser,
    input: &StepInput,
    dropout_seed: u32,
    loss: impl FnOnce(&Tensor) -> candle_core::Result<(Tensor, T)>,
) -> candle_core::Result<Option<(T, GradStore)>> {
    let Some(params) = model.block_parameters() else {
        return Ok(None);
    };
    let cache = model.prepare_training(input.cond, input.mask, input.keep)?;
    let head = model.forward_head(input.x_t, input.timesteps, &cache)?;
    let cfg = &model.config;
    let (b, n, d) = head.h.dims3()?;
    let shape = Shape {
        batch: b,
        tokens: n,
        latent: d,
        heads: cfg.heads,
        ff: cfg.ff,
    };
    let weights = block_weights(&params)?;
    let mods = match &head.modulations {
        Some(m) => Some(m.iter().map(values).collect::<candle_core::Result<Vec<_>>>()?),
        None => None,
    };
    let key_bias = values(cache.self_bias())?;
    let context = match cache.context() {
        Some((c, bias)) => Some((c.clone(), values(c)?, values(bias)?, c.dim(1)?)),
        None => None,
    };
    let ctx = context.as_ref().map(|(_, rows, key_bias, frames)| Context {
        rows,
        key_bias,
        frames: *frames,
    });
    let drop = Dropout {
        p: cfg.dropout,
        seed: dropout_seed,
    };
    let mut h = values(&head.h)?;
    let tape = fused_train::forward(&mut h, &weights, mods.as_deref(), shape, (&key_bias, ctx), drop)?;

    // The loss from the blocks' output, a leaf.
    let out = Var::from_tensor(&Tensor::from_vec(h, (b, n, d), head.h.device())?)?;
    let pred = model.forward_tail(out.as_tensor(), head.prefix)?;
    let (total, kept) = loss(&pred)?;
    let mut grads = total.backward()?;
    let Some(d_out) = grads.remove(out.as_tensor()) else {
        candle_core::bail!("fused training: the loss does not depend on the blocks' output");
    };
    let mut dh = values(&d_out)?;
    let bg = fused_train::backward(&mut dh, &weights, mods.as_deref(), ctx, tape)?;

    // Through the parts before the blocks: d(Σ input · gradient)/dθ is their share.
    let dev = head.h.device();
    let mut carry = (&head.h * Tensor::from_vec(dh, (b, n, d), dev)?)?.sum_all()?;
    if let (Some(m), Some(dm)) = (&head.modulations, &bg.modulations) {
        for (mt, g) in m.iter().zip(dm) {
            carry = (carry + (mt * Tensor::from_slice(g, mt.shape(), dev)?)?.sum_all()?)?;
        }
    }
    if let (Some((c, ..)), Some(dc)) = (&context, &bg.context) {
        carry = (carry + (c * Tensor::from_slice(dc, c.shape(), dev)?)?.sum_all()?)?;
    }
    grads.extend(carry.backward()?)?;
    for (p, g) in params.iter().zip(bg.blocks) {
        insert_block_grads(&mut grads, p, g)?;
    }
    Ok(Some((kept, grads)))
}

/// [`super::loss::diffusion_loss`] in training mode and its backward ([`grads_of`]).
/// Draws the same noise from `rng` as that path, then one number for the dropout masks.
pub fn loss_and_grads(
    model: &Denoiser,
    sched: &Schedule,
    batch: &TensorBatch,
    ts: &[usize],
    rng: &mut ChaCha8Rng,
    velocity_weight: f64,
    wrist_speed: Option<&super::loss::WristSpeed>,
) -> candle_core::Result<Option<StepGrads>> {
    if model.block_parameters().is_none() {
        return Ok(None);
    }
    let noise = randn(batch.x0.dims(), rng, batch.x0.device())?;
    let x_t = sched.q_sample(&batch.x0, ts, &noise)?;
    let timesteps: Vec<u32> = ts.iter().map(|&t| t as u32).collect();
    let input = StepInput {
        x_t: &x_t,
        timesteps: &timesteps,
        cond: &batch.cond,
        mask: &batch.mask,
        keep: &batch.keep,
    };
    let out = grads_of(model, &input, rng.next_u32(), |pred| {
        let plain = batch_mse(pred, batch)?;
        let velocity = match velocity_weight > 0.0 {
            true => Some(batch_velocity_mse(pred, batch)?),
            false => None,
        };
        let mut total = match &velocity {
            Some(v) => (&plain + (v * velocity_weight)?)?,
            None => plain.clone(),
        };
        if let Some(w) = wrist_speed {
            total = (total + w.loss(pred, batch)?.affine(w.weight, 0.0)?)?;
        }
        Ok((total, (plain, velocity)))
    })?;
    Ok(out.map(|((plain, velocity), grads)| StepGrads { plain, velocity, grads }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::denoiser::{CondKind, Config, ModelKind};
    use crate::model::train::loss::diffusion_loss;
    use crate::model::train::vars::named_vars;
    use candle_core::{DType, Device};
    use candle_nn::{VarBuilder, VarMap};
    use rand::SeedableRng;

    /// A small model of `kind` with every weight drawn at random (FiLM's zero start
    /// included, so its gradients are tested too); the numbers are arithmetic inputs,
    /// not motion.
    fn model(kind: ModelKind, dropout: f32) -> (Denoiser, VarMap) {
        let dev = Device::Cpu;
        let mut cfg = Config::default_for(kind, 16);
        cfg.input_dim = 12;
        cfg.latent = 32;
        cfg.layers = 2;
        cfg.heads = 4;
        cfg.ff = 64;
        cfg.dropout = dropout;
        let vm = VarMap::new();
        let m = Denoiser::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (_, v) in named_vars(&vm).unwrap() {
            let r = (randn(v.dims(), &mut rng, &dev).unwrap() * 0.2).unwrap();
            v.set(&r).unwrap();
        }
        (m, vm)
    }

    /// Three rows of 10 frames, the last row's last 3 padding, the middle row's
    /// condition dropped.
    fn batch(cond: CondKind) -> TensorBatch {
        let dev = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut mask = vec![1f32; 3 * 10];
        mask[27..].fill(0.0);
        let cond = match cond {
            CondKind::Token => randn(&[3, 16], &mut rng, &dev),
            CondKind::Sequence => randn(&[3, 10, 16], &mut rng, &dev),
        };
        TensorBatch {
            x0: randn(&[3, 10, 12], &mut rng, &dev).unwrap(),
            cond: cond.unwrap(),
            mask: Tensor::from_vec(mask, (3, 10), &dev).unwrap(),
            keep: Tensor::from_vec(vec![1f32, 0.0, 1.0], 3, &dev).unwrap(),
            dims: None,
        }
    }

    /// With dropout off both paths compute one function: the same loss, and every
    /// parameter's gradient within 1e-4 of its largest.
    fn matches_autograd(kind: ModelKind) {
        let (m, vm) = model(kind, 0.0);
        let sched = Schedule::cosine(m.config.diffusion_steps);
        let b = batch(m.config.cond_kind);
        let ts = [3usize, 50, 97];
        let (plain, vel) = diffusion_loss(&m, &sched, &b, &ts, &mut ChaCha8Rng::seed_from_u64(9), true, 1.0).unwrap();
        let vel = vel.unwrap();
        let reference = (&plain + &vel).unwrap().backward().unwrap();
        let fused = loss_and_grads(&m, &sched, &b, &ts, &mut ChaCha8Rng::seed_from_u64(9), 1.0, None)
            .unwrap()
            .unwrap();
        let scalar = |t: &Tensor| t.to_scalar::<f32>().unwrap();
        assert!((scalar(&plain) - scalar(&fused.plain)).abs() < 1e-5 * scalar(&plain));
        assert!((scalar(&vel) - scalar(fused.velocity.as_ref().unwrap())).abs() < 1e-5 * scalar(&vel));
        let vars = named_vars(&vm).unwrap();
        assert!(vars.len() > 40);
        let mut bad = Vec::new();
        for (name, v) in vars {
            let have = fused
                .grads
                .get(v.as_tensor())
                .unwrap_or_else(|| panic!("{name}: no fused gradient"));
            let h = values(have).unwrap();
            // A key's bias shifts every score of a query's row alike, which softmax
            // ignores: its gradient is zero, and candle's autograd leaves it out.
            if name.ends_with(".k.bias") {
                assert!(h.iter().all(|x| x.abs() < 1e-6), "{name}: {h:?}");
                continue;
            }
            let w = values(
                reference
                    .get(v.as_tensor())
                    .unwrap_or_else(|| panic!("{name}: no reference gradient")),
            )
            .unwrap();
            let scale = w.iter().fold(0f32, |a, x| a.max(x.abs()));
            let err = w.iter().zip(&h).fold(0f32, |a, (x, y)| a.max((x - y).abs()));
            if !(scale > 0.0 && err <= 1e-4 * scale + 1e-7) {
                bad.push(format!("{name}: error {err} against {scale}"));
            }
        }
        assert!(bad.is_empty(), "{bad:#?}");
    }

    #[test]
    fn the_fused_step_gives_autograds_loss_and_gradients_for_a_text_model() {
        matches_autograd(ModelKind::T2m);
    }

    #[test]
    fn the_fused_step_gives_autograds_loss_and_gradients_for_a_speech_model() {
        // Cross-attention over per-frame speech, and FiLM's per-frame addition.
        matches_autograd(ModelKind::S2g);
    }

    #[test]
    fn dropout_changes_the_step_and_a_seed_repeats_it() {
        let (m, _) = model(ModelKind::T2m, 0.1);
        let sched = Schedule::cosine(m.config.diffusion_steps);
        let b = batch(CondKind::Token);
        let ts = [3usize, 50, 97];
        let run = |seed| {
            let s = loss_and_grads(&m, &sched, &b, &ts, &mut ChaCha8Rng::seed_from_u64(seed), 0.0, None)
                .unwrap()
                .unwrap();
            assert!(s.velocity.is_none());
            s.plain.to_scalar::<f32>().unwrap()
        };
        assert_eq!(run(9), run(9));
        let (plain, _) = diffusion_loss(&m, &sched, &b, &ts, &mut ChaCha8Rng::seed_from_u64(9), false, 0.0).unwrap();
        assert_ne!(run(9), plain.to_scalar::<f32>().unwrap());
    }
}
