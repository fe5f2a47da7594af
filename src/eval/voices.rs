//! `moco eval voices`: speech with voices not in the data (synthetic, e.g. espeak-ng).
//! Each recording drives a speech-only scene; the same scene with the speech at gain 0
//! (silence) is the control. Do the arms follow the speech more than with silence?
//! Measured by [`arm_speech_correlation`] of each take against the *speech's* envelope,
//! with 95 % bootstrap intervals over the (voice, seed) takes and the paired
//! speech − silence difference; plus wrist speed and how far the root travels.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use super::bootstrap::{self, paired_difference, percentile_interval, pooled_mean, resample_indices};
use super::metrics::{arm_speech_correlation, gesture_speeds, joints_of, local_joints_of, BcSettings, FPS, WRISTS};
use crate::encode::audio::{analyze, load_audio};
use crate::moco::sampler::{generate, Models};
use crate::moco::scene::{ConditionKind, Sampler, Scene, SceneCondition};

/// One take's measures.
struct Take {
    arm_r: f64,
    wrist_speed_mps: f64,
    root_travel_m: f64,
}

fn measure(body: &[f32], energy_db: &[f32]) -> Option<Take> {
    let local = local_joints_of(body);
    let world = joints_of(body);
    let arm_r = arm_speech_correlation(&local, energy_db, FPS, super::benchmark::ARM_LAG_SECS)?;
    let speeds = gesture_speeds(&local, FPS, BcSettings::default().smoothing_hz);
    let wrist_speed_mps = speeds
        .iter()
        .map(|s| WRISTS.iter().map(|&j| s[j] as f64).sum::<f64>() / 2.0)
        .sum::<f64>()
        / speeds.len().max(1) as f64;
    let (a, b) = (world.first()?[0], world.last()?[0]);
    Some(Take {
        arm_r,
        wrist_speed_mps,
        root_travel_m: (b - a).truncate().length() as f64,
    })
}

/// `moco eval voices`: every recording × seed, speech vs silence.
pub fn eval_voices(
    models: &Path,
    audio: &[PathBuf],
    max_secs: f32,
    steps: usize,
    seeds: u64,
    resamples: usize,
) -> Result<Value> {
    if audio.is_empty() || seeds == 0 {
        bail!("--audio needs at least one file and --seeds at least 1");
    }
    let m = Models::load(models);
    let cancel = AtomicBool::new(false);
    let (mut speech, mut silence, mut runs) = (Vec::new(), Vec::new(), Vec::new());
    for path in audio {
        let clip = load_audio(path)?;
        let energy = analyze(&clip, None)?.energy_db;
        let secs =
            ((clip.samples.len() as f32 / crate::motion::dataset::AUDIO_RATE as f32).min(max_secs) * FPS).floor() / FPS;
        if secs < 1.0 {
            bail!("{}: shorter than a second", path.display());
        }
        for seed in 0..seeds {
            let take = |gain: f32| -> Result<Take> {
                let mut s = Scene::with_sampler(secs, Sampler::Full, steps);
                s.seed = seed;
                let mut c = SceneCondition::speech(path, 0.0, 0.0, secs);
                if let ConditionKind::Audio { gain: g, .. } = &mut c.kind {
                    *g = gain;
                }
                s.conditions = vec![c];
                let body = generate(&s, &m, &mut |_, _| {}, &cancel)
                    .with_context(|| format!("{}: seed {seed}", path.display()))?
                    .body;
                measure(&body, &energy).with_context(|| format!("{}: a take too short or constant", path.display()))
            };
            let (a, b) = (take(1.0)?, take(0.0)?);
            runs.push(json!({
                "audio": crate::eval::record::recorded_path(path),
                "secs": secs,
                "seed": seed,
                "speech": {"arm_r": a.arm_r, "wrist_speed_mps": a.wrist_speed_mps, "root_travel_m": a.root_travel_m},
                "silence": {"arm_r": b.arm_r, "wrist_speed_mps": b.wrist_speed_mps, "root_travel_m": b.root_travel_m},
            }));
            speech.push(a);
            silence.push(b);
        }
    }
    let n = speech.len();
    let r = resample_indices(n, resamples, 19);
    let all: Vec<usize> = (0..n).collect();
    let mut summary = serde_json::Map::new();
    for (key, f) in [
        ("arm_r", (|t: &Take| t.arm_r) as fn(&Take) -> f64),
        ("wrist_speed_mps", |t: &Take| t.wrist_speed_mps),
        ("root_travel_m", |t: &Take| t.root_travel_m),
    ] {
        let vs: Vec<Vec<f64>> = speech.iter().map(|t| vec![f(t)]).collect();
        let vq: Vec<Vec<f64>> = silence.iter().map(|t| vec![f(t)]).collect();
        let ss = |u: &[usize]| pooled_mean(u, &|i| vs[i].as_slice());
        let sq = |u: &[usize]| pooled_mean(u, &|i| vq[i].as_slice());
        let (ds, dq) = (bootstrap::draws(&r, &ss), bootstrap::draws(&r, &sq));
        summary.insert(
            key.to_string(),
            json!({
                "speech": percentile_interval(ss(&all), &ds),
                "silence": percentile_interval(sq(&all), &dq),
                "speech_minus_silence": paired_difference(ss(&all), &ds, sq(&all), &dq),
            }),
        );
    }
    Ok(json!({
        "eval": "voices",
        "what": "speech-only scenes on each recording vs the same scene with the speech at gain 0 (silence); arm_r: wrist speed vs the speech's energy envelope (arms lagging 0–0.3 s, max over lags) for both",
        "steps": steps,
        "sampler": "full",
        "takes": n,
        "bootstrap": {"unit": "take (recording × seed)", "resamples": resamples, "level": bootstrap::LEVEL},
        "summary": summary,
        "runs": runs,
    }))
}
