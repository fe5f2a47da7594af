//! Shared by the integration tests.
#![allow(dead_code)]

use std::path::Path;

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use moco::model::checkpoint::{save_checkpoint, CheckpointMeta};
use moco::model::denoiser::{Config, Denoiser, ModelKind};
use moco::model::train::dims_of;
use moco::motion::stats::FeatureStats;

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
        let vm = VarMap::new();
        Denoiser::new(c.clone(), VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
        let w = vm
            .data()
            .lock()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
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
