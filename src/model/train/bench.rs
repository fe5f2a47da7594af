//! `moco bench train`: where a training step's time goes (forward and loss, backward,
//! AdamW, EMA) for a denoiser's shape, its GFLOP/s and share of the machine's matmul
//! peak. The batch is Gaussian numbers of the model's shape: the arithmetic of a step
//! does not depend on the values.

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::loss::{diffusion_loss, randn, TensorBatch};
use super::vars::named_vars;
use crate::model::denoiser::{CondKind, Config, Denoiser};
use crate::model::diffusion::Schedule;
use crate::model::optim::AdamW;
use crate::model::ModelError;

/// Seconds per stage of `steps` training steps (after one warm-up step) at `batch` ×
/// `frames`, best and mean, with the step's FLOPs (forward ≈ 1, backward ≈ 2 passes).
/// `fused`: the blocks' hand-written backward ([`super::fused_step`]; one stage for the
/// forward and backward), else candle's autograd throughout.
pub fn bench_train_step(
    config: &Config,
    batch: usize,
    frames: usize,
    steps: usize,
    matmul_gflops: f64,
    keep_freed: bool,
    fused: bool,
) -> Result<serde_json::Value, ModelError> {
    if keep_freed {
        super::keep_freed_memory();
    }
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let model = Denoiser::new(config.clone(), VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
    let named = named_vars(&vm)?;
    let mut opt = AdamW::new(named.clone(), 0.01)?;
    let mut ema: HashMap<String, Tensor> = named
        .iter()
        .map(|(k, v)| Ok((k.clone(), v.as_tensor().copy()?)))
        .collect::<Result<_, candle_core::Error>>()?;
    let sched = Schedule::cosine(config.diffusion_steps);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let x0 = randn(&[batch, frames, config.input_dim], &mut rng, &dev)?;
    let cond = match config.cond_kind {
        CondKind::Token => randn(&[batch, config.cond_dim], &mut rng, &dev)?,
        CondKind::Sequence => randn(&[batch, frames, config.cond_dim], &mut rng, &dev)?,
    };
    let tb = TensorBatch {
        x0,
        cond,
        mask: Tensor::ones((batch, frames), DType::F32, &dev)?,
        keep: Tensor::ones(batch, DType::F32, &dev)?,
        dims: None,
    };
    let ts: Vec<usize> = (0..batch).map(|i| (i * 7919) % sched.len()).collect();
    let stages: &[&str] = match fused {
        true => &["forward_and_backward", "adamw", "ema"],
        false => &["forward_and_loss", "backward", "adamw", "ema"],
    };
    let mut secs: Vec<Vec<f64>> = vec![Vec::new(); stages.len()];
    for step in 0..=steps {
        let mut t = Instant::now();
        let mut lap = |k: usize, t: &mut Instant| {
            if step > 0 {
                secs[k].push(t.elapsed().as_secs_f64());
            }
            *t = Instant::now();
        };
        let fused_grads = match fused {
            true => super::fused_step::loss_and_grads(&model, &sched, &tb, &ts, &mut rng, 1.0, None)?,
            false => None,
        };
        let grads = match fused_grads {
            Some(g) => {
                g.plain.to_scalar::<f32>()?;
                lap(0, &mut t);
                g.grads
            }
            None => {
                let (plain, velocity) = diffusion_loss(&model, &sched, &tb, &ts, &mut rng, true, 1.0)?;
                let loss = match velocity {
                    Some(v) => (plain + v)?,
                    None => plain,
                };
                loss.to_scalar::<f32>()?;
                lap(0, &mut t);
                let grads = loss.backward()?;
                lap(1, &mut t);
                grads
            }
        };
        let k = stages.len() - 2;
        opt.step(&grads, 1e-4, 1.0)?;
        lap(k, &mut t);
        for (name, var) in &named {
            if let Some(e) = ema.get_mut(name) {
                *e = ((&*e * 0.999)? + (var.as_tensor().detach() * 0.001)?)?.detach();
            }
        }
        lap(k + 1, &mut t);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let best = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let step_mean: f64 = secs.iter().map(|v| mean(v)).sum();
    let flops = 3.0 * Denoiser::flops_per_frame(config, frames) * (batch * frames) as f64;
    let gflops = flops / step_mean / 1e9;
    let mut per_stage = serde_json::Map::new();
    for (k, name) in stages.iter().enumerate() {
        per_stage.insert(
            name.to_string(),
            serde_json::json!({"mean_secs": mean(&secs[k]), "best_secs": best(&secs[k]), "share": mean(&secs[k]) / step_mean}),
        );
    }
    Ok(serde_json::json!({
        "model": config.kind.name(),
        "backward": if fused { "fused (hand-written blocks)" } else { "candle autograd" },
        "latent": config.latent, "layers": config.layers, "ff": config.ff,
        "parameters": Denoiser::parameter_count(config),
        "batch": batch, "frames": frames, "steps_timed": steps,
        "step_secs": step_mean,
        "steps_per_sec": 1.0 / step_mean,
        "gflop_per_step": flops / 1e9,
        "gflops": gflops,
        "share_of_matmul_peak": gflops / matmul_gflops,
        "stages": per_stage,
    }))
}
