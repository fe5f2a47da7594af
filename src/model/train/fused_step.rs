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

use super::loss::{randn, velocity_mse, TensorBatch};
use crate::model::denoiser::{masked_mse, Denoiser};
use crate::model::diffusion::Schedule;
use crate::model::fused_train::{self, BlockWeights, Dropout, Shape};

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

/// The blocks' weights as the kernels' buffers, from the model's 16 tensors per block.
fn block_weights(params: &[[&Tensor; 16]]) -> candle_core::Result<Vec<BlockWeights>> {
    params
        .iter()
        .map(|p| {
            let qkv_w = [values(p[2])?, values(p[4])?, values(p[6])?].concat();
            let qkv_b = [values(p[3])?, values(p[5])?, values(p[7])?].concat();
            Ok(BlockWeights {
                ln1_w: values(p[0])?,
                ln1_b: values(p[1])?,
                qkv_w,
                qkv_b,
                o_w: values(p[8])?,
                o_b: values(p[9])?,
                ln3_w: values(p[10])?,
                ln3_b: values(p[11])?,
                ff1_w: values(p[12])?,
                ff1_b: values(p[13])?,
                ff2_w: values(p[14])?,
                ff2_b: values(p[15])?,
            })
        })
        .collect()
}

/// Puts one block's gradients into `store` under its 16 tensors.
fn insert_block_grads(store: &mut GradStore, p: &[&Tensor; 16], g: BlockWeights) -> candle_core::Result<()> {
    let d = g.ln1_w.len();
    let grad = |t: &Tensor, v: &[f32]| Tensor::from_slice(v, t.shape(), t.device());
    let pieces: [(usize, &[f32]); 16] = [
        (0, &g.ln1_w),
        (1, &g.ln1_b),
        (2, &g.qkv_w[..d * d]),
        (3, &g.qkv_b[..d]),
        (4, &g.qkv_w[d * d..2 * d * d]),
        (5, &g.qkv_b[d..2 * d]),
        (6, &g.qkv_w[2 * d * d..]),
        (7, &g.qkv_b[2 * d..]),
        (8, &g.o_w),
        (9, &g.o_b),
        (10, &g.ln3_w),
        (11, &g.ln3_b),
        (12, &g.ff1_w),
        (13, &g.ff1_b),
        (14, &g.ff2_w),
        (15, &g.ff2_b),
    ];
    for (i, v) in pieces {
        store.insert(p[i], grad(p[i], v)?);
    }
    Ok(())
}

/// [`super::loss::diffusion_loss`] in training mode and its backward, with the blocks'
/// hand-written backward; `None` for a model it does not cover (cross-attention), which
/// trains on the autograd path. Draws the same noise from `rng` as that path, then one
/// number for the dropout masks.
pub fn loss_and_grads(
    model: &Denoiser,
    sched: &Schedule,
    batch: &TensorBatch,
    ts: &[usize],
    rng: &mut ChaCha8Rng,
    velocity_weight: f64,
) -> candle_core::Result<Option<StepGrads>> {
    let Some(params) = model.block_parameters() else {
        return Ok(None);
    };
    let noise = randn(batch.x0.dims(), rng, batch.x0.device())?;
    let x_t = sched.q_sample(&batch.x0, ts, &noise)?;
    let timesteps: Vec<u32> = ts.iter().map(|&t| t as u32).collect();
    let cache = model.prepare_training(&batch.cond, &batch.mask, &batch.keep)?;
    let Some(head) = model.forward_head(&x_t, &timesteps, &cache)? else {
        return Ok(None);
    };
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
    let drop = Dropout {
        p: cfg.dropout,
        seed: rng.next_u32(),
    };
    let mut h = values(&head.h)?;
    let tape = fused_train::forward(&mut h, &weights, mods.as_deref(), shape, &key_bias, drop)?;

    // The loss from the blocks' output, a leaf.
    let out = Var::from_tensor(&Tensor::from_vec(h, (b, n, d), head.h.device())?)?;
    let pred = model.forward_tail(out.as_tensor(), head.prefix)?;
    let plain = masked_mse(&pred, &batch.x0, &batch.mask)?;
    let velocity = match velocity_weight > 0.0 {
        true => Some(velocity_mse(&pred, &batch.x0, &batch.mask)?),
        false => None,
    };
    let loss = match &velocity {
        Some(v) => (&plain + (v * velocity_weight)?)?,
        None => plain.clone(),
    };
    let mut grads = loss.backward()?;
    let Some(d_out) = grads.remove(out.as_tensor()) else {
        candle_core::bail!("fused training: the loss does not depend on the blocks' output");
    };
    let mut dh = values(&d_out)?;
    let (block_grads, dmods) = fused_train::backward(&mut dh, &weights, mods.as_deref(), tape)?;

    // Through the parts before the blocks: d(Σ input · gradient)/dθ is their share.
    let dh = Tensor::from_vec(dh, (b, n, d), head.h.device())?;
    let mut carry = (&head.h * &dh)?.sum_all()?;
    if let (Some(m), Some(dm)) = (&head.modulations, &dmods) {
        for (mt, g) in m.iter().zip(dm) {
            let g = Tensor::from_slice(g, mt.shape(), mt.device())?;
            carry = (carry + (mt * g)?.sum_all()?)?;
        }
    }
    grads.extend(carry.backward()?)?;
    for (p, g) in params.iter().zip(block_grads) {
        insert_block_grads(&mut grads, p, g)?;
    }
    Ok(Some(StepGrads { plain, velocity, grads }))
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

    /// A small T2M-shaped model with every weight drawn at random (FiLM's zero start
    /// included, so its gradients are tested too), dropout off so both paths compute the
    /// same function; the numbers are arithmetic inputs, not motion.
    fn model(dropout: f32) -> (Denoiser, VarMap) {
        let dev = Device::Cpu;
        let mut cfg = Config::default_for(ModelKind::T2m, 16);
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

    fn batch() -> TensorBatch {
        let dev = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut mask = vec![1f32; 3 * 10];
        mask[27..].fill(0.0);
        TensorBatch {
            x0: randn(&[3, 10, 12], &mut rng, &dev).unwrap(),
            cond: randn(&[3, 16], &mut rng, &dev).unwrap(),
            mask: Tensor::from_vec(mask, (3, 10), &dev).unwrap(),
            keep: Tensor::from_vec(vec![1f32, 0.0, 1.0], 3, &dev).unwrap(),
        }
    }

    #[test]
    fn the_fused_step_gives_autograds_loss_and_gradients() {
        let (m, vm) = model(0.0);
        let sched = Schedule::cosine(m.config.diffusion_steps);
        let b = batch();
        let ts = [3usize, 50, 97];
        let (plain, vel) = diffusion_loss(&m, &sched, &b, &ts, &mut ChaCha8Rng::seed_from_u64(9), true, 1.0).unwrap();
        let vel = vel.unwrap();
        let reference = (&plain + &vel).unwrap().backward().unwrap();
        let fused = loss_and_grads(&m, &sched, &b, &ts, &mut ChaCha8Rng::seed_from_u64(9), 1.0)
            .unwrap()
            .unwrap();
        let scalar = |t: &Tensor| t.to_scalar::<f32>().unwrap();
        eprintln!(
            "plain {} {} vel {} {}",
            scalar(&plain),
            scalar(&fused.plain),
            scalar(&vel),
            scalar(fused.velocity.as_ref().unwrap())
        );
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
            let w = match reference.get(v.as_tensor()) {
                Some(want) => values(want).unwrap(),
                None if name.ends_with("attn.k.bias") => vec![0.0; h.len()],
                None => panic!("{name}: no reference gradient"),
            };
            if name.ends_with("attn.k.bias") {
                assert!(h.iter().all(|x| x.abs() < 1e-6), "{name}: {h:?}");
                continue;
            }
            let scale = w.iter().fold(0f32, |a, x| a.max(x.abs()));
            let err = w.iter().zip(&h).fold(0f32, |a, (x, y)| a.max((x - y).abs()));
            if !(scale > 0.0 && err <= 1e-4 * scale + 1e-7) {
                bad.push(format!("{name}: error {err} against {scale}"));
            }
        }
        assert!(bad.is_empty(), "{bad:#?}");
    }

    #[test]
    fn dropout_changes_the_step_and_a_seed_repeats_it() {
        let (m, _) = model(0.1);
        let sched = Schedule::cosine(m.config.diffusion_steps);
        let b = batch();
        let ts = [3usize, 50, 97];
        let run = |seed| {
            let s = loss_and_grads(&m, &sched, &b, &ts, &mut ChaCha8Rng::seed_from_u64(seed), 0.0)
                .unwrap()
                .unwrap();
            assert!(s.velocity.is_none());
            s.plain.to_scalar::<f32>().unwrap()
        };
        assert_eq!(run(9), run(9));
        let (plain, _) = diffusion_loss(&m, &sched, &b, &ts, &mut ChaCha8Rng::seed_from_u64(9), false, 0.0).unwrap();
        assert_ne!(run(9), plain.to_scalar::<f32>().unwrap());
    }

    #[test]
    fn a_cross_attention_model_stays_on_the_autograd_path() {
        let dev = Device::Cpu;
        let mut cfg = Config::default_for(ModelKind::T2v, 4);
        cfg.cond_kind = CondKind::Sequence;
        let vm = VarMap::new();
        let m = Denoiser::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let b = TensorBatch {
            x0: randn(&[2, 8, 3], &mut rng, &dev).unwrap(),
            cond: randn(&[2, 8, 4], &mut rng, &dev).unwrap(),
            mask: Tensor::ones((2, 8), DType::F32, &dev).unwrap(),
            keep: Tensor::ones(2, DType::F32, &dev).unwrap(),
        };
        let sched = Schedule::cosine(m.config.diffusion_steps);
        assert!(loss_and_grads(&m, &sched, &b, &[1, 2], &mut rng, 1.0)
            .unwrap()
            .is_none());
    }
}
