//! `moco eval trajectory` (the paper's Table 4 on random paths) and `moco eval compose`
//! (does each part follow its own condition in a text + speech scene?).

use std::path::Path;
use std::sync::atomic::AtomicBool;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};

use super::metrics::trajectory_errors;
use crate::body::BodyPart;
use crate::encode::audio::load_audio;
use crate::moco::sampler::{generate, Models};
use crate::moco::scene::{ConditionKind, Scene, SceneCondition, Variant};
use crate::moco::trajectory::{canonical_path, resample_path};
use crate::motion::features::{body_part_dims, BODY_DIM};

/// A smooth random walk path of `secs` at 0.8–1.6 m/s with gentle turns.
fn random_path(rng: &mut rand_chacha::ChaCha8Rng, secs: f32) -> Vec<[f32; 2]> {
    let speed = rng.random_range(0.8..1.6f32);
    let mut heading = rng.random_range(-3.1..3.1f32);
    let mut turn = rng.random_range(-0.4..0.4f32);
    let (mut x, mut y) = (0.0f32, 0.0f32);
    let mut pts = vec![[x, y]];
    let n = (secs * 4.0) as usize;
    for _ in 0..n {
        turn = (turn + rng.random_range(-0.15..0.15f32)).clamp(-0.6, 0.6);
        heading += turn * 0.25;
        x += heading.sin() * speed * 0.25;
        y -= heading.cos() * speed * 0.25;
        pts.push([x, y]);
    }
    pts
}

/// Table 4: trajectory errors over `paths` random paths, with and without L-BFGS.
pub fn eval_trajectory(models: &Path, paths: usize, steps: usize, seed: u64) -> Result<Value> {
    let m = Models::load(models);
    let cancel = AtomicBool::new(false);
    let secs = 6.0;
    let mut rows = Vec::new();
    for guided in [false, true] {
        let mut sums = [0.0f64; 4];
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        for i in 0..paths {
            let pts = random_path(&mut r, secs);
            let mut s = Scene::new(secs);
            s.steps = steps;
            s.seed = seed + i as u64;
            s.trajectory_guidance = guided;
            s.conditions = vec![SceneCondition {
                kind: ConditionKind::Trajectory { points: pts.clone() },
                start_secs: 0.0,
                end_secs: secs,
                parts: vec![],
                cfg: None,
            }];
            let g = generate(&s, &m, &mut |_, _| {}, &cancel)?;
            let path = resample_path(&pts, s.frames());
            let (canon, _, _) = canonical_path(&path);
            let target: Vec<[f64; 2]> = canon.iter().map(|p| [p.x as f64, p.y as f64]).collect();
            let e = trajectory_errors(&g.body, &target);
            sums[0] += e.average_location_m;
            sums[1] += e.goal_location_m;
            sums[2] += e.average_orientation_rad;
            sums[3] += e.goal_orientation_rad;
        }
        let k = paths.max(1) as f64;
        rows.push(json!({
            "lbfgs": guided,
            "average_location_m": sums[0] / k,
            "goal_location_m": sums[1] / k,
            "average_orientation_rad": sums[2] / k,
            "goal_orientation_rad": sums[3] / k,
        }));
    }
    Ok(
        json!({ "eval": "trajectory", "paths": paths, "secs": secs, "steps": steps, "paper_table4": {"without": [0.564, 1.207], "with": [0.075, 0.124]}, "rows": rows }),
    )
}

/// Pearson correlation.
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len()) as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma).powi(2);
        sbb += (y - mb).powi(2);
    }
    sab / (saa.sqrt() * sbb.sqrt()).max(1e-12)
}

/// Text + speech: lower body near text-only, arms following the speech energy.
pub fn eval_compose(models: &Path, audio: &Path, steps: usize, seeds: u64) -> Result<Value> {
    let m = Models::load(models);
    let cancel = AtomicBool::new(false);
    let secs = 10.0;
    let clip = load_audio(audio)?;
    let energy: Vec<f64> = clip
        .samples
        .chunks(800)
        .take((secs * 20.0) as usize)
        .map(|c| (c.iter().map(|v| (v * v) as f64).sum::<f64>() / c.len() as f64).sqrt())
        .collect();
    let legs = body_part_dims(BodyPart::Legs);
    // Arm joint positions: elbows, wrists and hands in the position block.
    let arm_pos: Vec<usize> = body_part_dims(BodyPart::LeftArm)
        .into_iter()
        .chain(body_part_dims(BodyPart::RightArm))
        .filter(|&d| d >= 136)
        .collect();
    let mut out = Vec::new();
    let (mut to_text, mut to_audio, mut corr_moco, mut corr_text) = (0.0, 0.0, 0.0, 0.0);
    for seed in 0..seeds {
        let mut s = Scene::new(secs);
        s.steps = steps;
        s.seed = seed;
        s.conditions = vec![
            SceneCondition::text("a person walks forward", 0.0, secs),
            SceneCondition::speech(audio, 0.0, 0.0, secs),
        ];
        let run = |v: Variant| -> Result<Vec<f32>> {
            let mut sv = s.clone();
            sv.variant = v;
            Ok(generate(&sv, &m, &mut |_, _| {}, &cancel)?.body)
        };
        let (moco, text, speech) = (run(Variant::Moco)?, run(Variant::TextOnly)?, run(Variant::AudioOnly)?);
        let dist = |a: &[f32], b: &[f32]| -> f64 {
            let frames = a.len() / BODY_DIM;
            let mut d = 0.0;
            for f in 0..frames {
                for &k in &legs {
                    d += (a[f * BODY_DIM + k] - b[f * BODY_DIM + k]).abs() as f64;
                }
            }
            d / (frames * legs.len()) as f64
        };
        let arm_energy = |b: &[f32]| -> Vec<f64> {
            let frames = b.len() / BODY_DIM;
            (0..frames)
                .map(|f| {
                    let g = f.saturating_sub(1);
                    arm_pos
                        .iter()
                        .map(|&k| (b[f * BODY_DIM + k] - b[g * BODY_DIM + k]).powi(2) as f64)
                        .sum::<f64>()
                        .sqrt()
                })
                .collect()
        };
        let (dt, da) = (dist(&moco, &text), dist(&moco, &speech));
        let (cm, ct) = (
            correlation(&arm_energy(&moco), &energy),
            correlation(&arm_energy(&text), &energy),
        );
        to_text += dt;
        to_audio += da;
        corr_moco += cm;
        corr_text += ct;
        out.push(json!({"seed": seed, "legs_l1_to_text_only": dt, "legs_l1_to_audio_only": da, "arm_energy_audio_corr_moco": cm, "arm_energy_audio_corr_text_only": ct}));
    }
    let k = seeds.max(1) as f64;
    Ok(json!({
        "eval": "compose",
        "scene": "10 s: text 'a person walks forward' + BEAT2 speech, both over the whole span",
        "mean": {
            "legs_l1_to_text_only": to_text / k,
            "legs_l1_to_audio_only": to_audio / k,
            "arm_energy_audio_corr_moco": corr_moco / k,
            "arm_energy_audio_corr_text_only": corr_text / k,
        },
        "runs": out,
    }))
}

/// For issue #6: each bundled denoiser's validation loss (the training run's measure,
/// recomputed on the same held-out windows) next to that of a freshly initialised model
/// of the same size (candle's default initialisation, so it varies a little per run).
pub fn eval_val_loss(models: &Path, data: Option<std::path::PathBuf>) -> Result<Value> {
    use candle_core::{DType, Device};
    use candle_nn::{VarBuilder, VarMap};
    let data = data.unwrap_or_else(|| crate::motion::dataset::default_cache().join("shards"));
    let mut rows = Vec::new();
    for name in ["t2m", "s2g", "t2v", "s2d"] {
        let dir = models.join(name);
        let ck = match crate::model::checkpoint::Checkpoint::load(&dir, &Device::Cpu) {
            Ok(c) => c,
            Err(e) => {
                rows.push(json!({"model": name, "error": e.to_string()}));
                continue;
            }
        };
        let (trained, trained_null) = crate::model::train::validation_loss(&ck.model, &ck.stats, &data)?;
        let vm = VarMap::new();
        let fresh = crate::model::denoiser::Denoiser::new(
            ck.meta.model.clone(),
            VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
        )?;
        let (untrained, _) = crate::model::train::validation_loss(&fresh, &ck.stats, &data)?;
        rows.push(json!({
            "model": name,
            "trained_steps": ck.meta.trained_steps,
            "val_loss_trained": trained,
            "val_loss_untrained": untrained,
            "val_loss_trained_null_condition": trained_null,
            "val_loss_reported_in_training": ck.meta.val_loss,
        }));
    }
    Ok(json!({
        "eval": "val-loss",
        "data": data.display().to_string(),
        "note": "x0-prediction MSE on normalised features over up to 256 held-out windows (fixed noise levels and noise, seed 1234)",
        "rows": rows,
    }))
}
