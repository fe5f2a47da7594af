//! Shared by the integration tests.
#![allow(dead_code)]

use std::path::Path;

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use moco::model::checkpoint::{save_checkpoint, CheckpointMeta};
use moco::model::denoiser::{Config, Denoiser, ModelKind};
use moco::model::train::dims_of;
use moco::motion::stats::FeatureStats;

/// A tensor of `t`'s shape drawn like its initialisation (normal, with its mean and
/// spread; constants stay constant), from a generator seeded by the variable's name:
/// candle's own initialisers are unseeded, so tiny models would differ on every run.
fn seeded_like(name: &str, t: &candle_core::Tensor) -> candle_core::Tensor {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let values: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
    let n = values.len().max(1) as f64;
    let mean = values.iter().map(|&v| v as f64).sum::<f64>() / n;
    let std = (values.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n).sqrt();
    if std == 0.0 {
        return t.clone();
    }
    let seed = name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    });
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let normal = rand_distr::Normal::new(mean, std).unwrap();
    let drawn: Vec<f32> = (0..values.len()).map(|_| normal.sample(&mut rng) as f32).collect();
    candle_core::Tensor::from_vec(drawn, t.dims(), t.device()).unwrap()
}

/// Writes tiny untrained T2M, S2G, T2V and S2D checkpoints (latent 32, one layer) into
/// `dir`: real code paths, seconds to run.
pub fn write_tiny_models(dir: &Path) {
    for kind in [ModelKind::T2m, ModelKind::S2g, ModelKind::T2v, ModelKind::S2d] {
        let (input, cond) = dims_of(kind);
        let mut c = Config::default_for(kind, cond);
        c.input_dim = input;
        c.latent = 32;
        c.layers = 1;
        c.heads = 2;
        c.ff = 64;
        // No dropout: candle draws its masks from an unseeded generator, and a test that
        // trains these models must see the same losses on every run.
        c.dropout = 0.0;
        let vm = VarMap::new();
        Denoiser::new(c.clone(), VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
        let w = vm
            .data()
            .lock()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.clone(), seeded_like(k, v.as_tensor())))
            .collect();
        // Shared normalisation with realistic root velocities (5 cm and 0.05 rad per
        // frame); T2V takes the three root-velocity dims of it.
        let mut std = vec![1.0; input];
        match kind {
            ModelKind::T2v => std = vec![0.05; 3],
            ModelKind::T2m | ModelKind::S2g => std[1..4].fill(0.05),
            ModelKind::S2d => {}
        }
        let stats = FeatureStats {
            mean: vec![0.0; input],
            std,
        };
        let cs = FeatureStats {
            mean: vec![0.0; cond],
            std: vec![1.0; cond],
        };
        let meta = CheckpointMeta::new(c, "test", "none");
        save_checkpoint(&dir.join(kind.name()), &meta, &w, &stats, &cs).unwrap();
    }
}
