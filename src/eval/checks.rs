//! `moco eval trajectory` (the paper's Table 4 on random paths) and `moco eval compose`
//! (does each part follow its own condition in a text + speech scene?).

use std::path::Path;
use std::sync::atomic::AtomicBool;

use anyhow::Result;
use rand::SeedableRng;
use serde_json::{json, Value};

use super::metrics::trajectory_errors;
use crate::body::BodyPart;
use crate::encode::audio::load_audio;
use crate::moco::sampler::{generate, Models};
use crate::moco::scene::{ConditionKind, Sampler, Scene, SceneCondition, Variant};
use crate::motion::features::{body_part_dims, BODY_DIM};
use crate::motion::path::{canonical_path, resample_path};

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
            let pts = super::control::random_path(&mut r, secs, [0.0, 0.0]);
            let mut s = Scene::with_sampler(secs, Sampler::Full, steps);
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

/// Pearson correlation (0 for a constant series).
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    crate::eval::metrics::pearson(a, b).unwrap_or(0.0)
}

/// RMS energy per 50 ms frame of 16 kHz samples.
fn audio_energy(samples: &[f32]) -> Vec<f64> {
    samples
        .chunks(800)
        .map(|c| (c.iter().map(|v| (v * v) as f64).sum::<f64>() / c.len() as f64).sqrt())
        .collect()
}

/// Speed of the arm joints (elbows, wrists, hands) per frame of body features.
fn arm_energy(body: &[f32], arm_pos: &[usize]) -> Vec<f64> {
    let frames = body.len() / BODY_DIM;
    (0..frames)
        .map(|f| {
            let g = f.saturating_sub(1);
            arm_pos
                .iter()
                .map(|&k| (body[f * BODY_DIM + k] - body[g * BODY_DIM + k]).powi(2) as f64)
                .sum::<f64>()
                .sqrt()
        })
        .collect()
}

/// Centred moving average over `w` frames: the energy envelope, since gestures follow
/// speech phrase by phrase rather than 50 ms frame by frame.
fn envelope(x: &[f64], w: usize) -> Vec<f64> {
    let h = w / 2;
    (0..x.len())
        .map(|i| {
            let (a, b) = (i.saturating_sub(h), (i + h + 1).min(x.len()));
            x[a..b].iter().sum::<f64>() / (b - a) as f64
        })
        .collect()
}

/// Frames of the 0.5 s energy envelope.
const ENVELOPE_FRAMES: usize = 11;

/// The real speaker's arm energy against his voice in the BEAT2 recording we have (the
/// reference for `eval_compose`), raw and as envelopes: over the whole recording and
/// over its held-out last 10 s.
fn real_speaker_reference(arm_pos: &[usize]) -> Option<Value> {
    use crate::motion::features::{encode_body, FEATURE_FPS};
    let npz = Path::new("../shared/data/beat2/2_scott_0_1_1.npz");
    let skeleton = crate::body::Skeleton::rest();
    let motion = crate::motion::npz::load_beat2(npz, &skeleton)
        .ok()?
        .resampled(FEATURE_FPS);
    let clip = load_audio(&npz.with_extension("wav")).ok()?;
    let n = motion.frame_count().min(clip.samples.len() / 800);
    let row = |range: std::ops::Range<usize>, what: &str| {
        let (body, _) = encode_body(&motion.slice(range.clone()), &skeleton);
        let energy = audio_energy(&clip.samples[range.start * 800..range.end * 800]);
        let arms = arm_energy(&body, arm_pos);
        json!({
            "span": what,
            "arm_energy_audio_corr": correlation(&arms, &energy),
            "arm_envelope_audio_corr": correlation(&envelope(&arms, ENVELOPE_FRAMES), &envelope(&energy, ENVELOPE_FRAMES)),
        })
    };
    Some(json!({
        "recording": "2_scott_0_1_1",
        "rows": [row(0..n, "whole recording"), row(n.checked_sub(200)?..n, "last 10 s (held out from training)")],
    }))
}

/// Text + speech: lower body near text-only, arms following the speech energy.
pub fn eval_compose(models: &Path, audio: &Path, secs: f32, steps: usize, seeds: u64) -> Result<Value> {
    let m = Models::load(models);
    let cancel = AtomicBool::new(false);
    let clip = load_audio(audio)?;
    let frames = (secs * 20.0) as usize;
    let energy = audio_energy(&clip.samples[..(frames * 800).min(clip.samples.len())]);
    let energy_env = envelope(&energy, ENVELOPE_FRAMES);
    let legs = body_part_dims(BodyPart::Legs);
    // Arm joint positions: elbows, wrists and hands in the position block.
    let arm_pos: Vec<usize> = body_part_dims(BodyPart::LeftArm)
        .into_iter()
        .chain(body_part_dims(BodyPart::RightArm))
        .filter(|&d| d >= 136)
        .collect();
    let mut out = Vec::new();
    let (mut to_text, mut to_audio, mut corr_moco, mut corr_text) = (0.0, 0.0, 0.0, 0.0);
    let (mut env_moco, mut env_text) = (0.0, 0.0);
    for seed in 0..seeds {
        let mut s = Scene::with_sampler(secs, Sampler::Full, steps);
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
        let (dt, da) = (dist(&moco, &text), dist(&moco, &speech));
        let (arms_moco, arms_text) = (arm_energy(&moco, &arm_pos), arm_energy(&text, &arm_pos));
        let (cm, ct) = (correlation(&arms_moco, &energy), correlation(&arms_text, &energy));
        let (em, et) = (
            correlation(&envelope(&arms_moco, ENVELOPE_FRAMES), &energy_env),
            correlation(&envelope(&arms_text, ENVELOPE_FRAMES), &energy_env),
        );
        to_text += dt;
        to_audio += da;
        corr_moco += cm;
        corr_text += ct;
        env_moco += em;
        env_text += et;
        out.push(json!({"seed": seed, "legs_l1_to_text_only": dt, "legs_l1_to_audio_only": da, "arm_energy_audio_corr_moco": cm, "arm_energy_audio_corr_text_only": ct, "arm_envelope_audio_corr_moco": em, "arm_envelope_audio_corr_text_only": et}));
    }
    let k = seeds.max(1) as f64;
    Ok(json!({
        "eval": "compose",
        "scene": format!("{secs} s: text 'a person walks forward' + {} from its start, both over the whole span", crate::eval::record::recorded_path(audio)),
        "steps": steps,
        "mean": {
            "legs_l1_to_text_only": to_text / k,
            "legs_l1_to_audio_only": to_audio / k,
            "arm_energy_audio_corr_moco": corr_moco / k,
            "arm_energy_audio_corr_text_only": corr_text / k,
            "arm_envelope_audio_corr_moco": env_moco / k,
            "arm_envelope_audio_corr_text_only": env_text / k,
        },
        "note": "arm energy: speed of elbows, wrists and hands per frame; audio energy: RMS per 50 ms; envelope: both averaged over 0.5 s (centred)",
        "reference_real_speaker": real_speaker_reference(&arm_pos),
        "runs": out,
    }))
}

/// For issue #6: each bundled denoiser's validation loss (the training run's measure,
/// recomputed on the same held-out windows) next to that of a freshly initialised model
/// of the same size (candle's default initialisation, so it varies a little per run).
pub fn eval_val_loss(models: &Path, data: Option<std::path::PathBuf>) -> Result<Value> {
    use candle_core::{DType, Device};
    use candle_nn::{VarBuilder, VarMap};
    let data = data.unwrap_or_else(crate::motion::dataset::default_shards);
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
        "data": crate::eval::record::recorded_path(&data),
        "note": "x0-prediction MSE on normalised features over up to 256 held-out windows (fixed noise levels and noise, seed 1234)",
        "rows": rows,
    }))
}
