//! `moco eval speech-models`: speech-to-gesture models on one held-out recording.
//!
//! Each speech model (the shipped one, one trained on the user's data, ...) drives a
//! speech-only scene of the recording; a text-only scene ("a person talks, gesturing
//! with the hands", no speech) is the baseline; the recording's own capture, when
//! given, is the reference. Each take is cut into windows (the bootstrap units, pooled
//! over seeds) and scored against the recording's audio: arm–speech r, gated BC and
//! L1div, with paired differences of every model against text-only on the same windows.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use super::bootstrap::{self, paired_difference, percentile_interval, pooled_mean, resample_indices};
use super::gesture::{audio_signals, window_energy, window_onsets, window_scores, windows_l1};
use super::metrics::{local_joints_of, Joints, FPS};
use crate::body::Skeleton;
use crate::encode::audio::load_audio;
use crate::moco::sampler::{generate, Models};
use crate::moco::scene::{Sampler, Scene, SceneCondition};
use crate::motion::features::encode_body;

/// The baseline's prompt: what a speaker does, in words.
pub const TALKING_PROMPT: &str = "a person talks, gesturing with the hands";

/// One method's scores per window (pooled over seeds): BC, arm r, L1div.
struct MethodScores {
    name: String,
    per_window: Vec<[Vec<f64>; 3]>,
    /// [`super::gesture::root_sway_json`] per take (seed).
    root: Vec<Value>,
}

fn score_windows(local: &[Joints], onsets: &[f32], energy: &[f32], win: usize, out: &mut [[Vec<f64>; 3]]) {
    let total = energy.len() as f32 / FPS;
    let l1 = windows_l1(local, win);
    for (wi, slot) in out.iter_mut().enumerate() {
        let from = wi * win;
        if from + win > local.len().min(energy.len()) {
            break;
        }
        let (bc, r) = window_scores(
            &local[from..from + win],
            &window_onsets(onsets, from as f32 / FPS, win as f32 / FPS, 0.0, total),
            &window_energy(energy, from, win, 0),
        );
        slot[0].extend(bc);
        slot[1].extend(r);
        slot[2].extend(l1.get(wi).copied());
    }
}

/// Settings of one comparison.
pub struct SpeechModelsRun<'a> {
    pub audio: &'a Path,
    /// The recording's own capture (the reference row), if there is one.
    pub motion: Option<&'a Path>,
    /// The data root's models (T2M, T2V, S2D, the shipped S2G).
    pub models: &'a Path,
    /// Speech models to compare, each `label=DIR` or a folder (`shipped` is the data
    /// root's own S2G).
    pub speech_models: &'a [String],
    pub secs: f32,
    pub window_secs: f32,
    pub seeds: u64,
    pub sampler: Sampler,
    pub steps: usize,
    pub resamples: usize,
    /// Speech guidance weight of every speech scene (default: a scene's).
    pub cfg_audio: Option<f32>,
}

/// Each score's value per method with its interval, and its difference from text-only
/// (paired by window).
fn score_table(methods: &[MethodScores], windows: usize, resamples: usize) -> Result<serde_json::Map<String, Value>> {
    let r = resample_indices(windows, resamples, 43);
    let all: Vec<usize> = (0..windows).collect();
    let baseline = methods
        .iter()
        .position(|m| m.name == "text-only")
        .context("no text-only row")?;
    let mut table = serde_json::Map::new();
    for (k, key) in ["bc", "arm_r", "l1div"].iter().enumerate() {
        let stat_of = |m: &MethodScores| {
            let s = |u: &[usize]| pooled_mean(u, &|i| m.per_window[i][k].as_slice());
            (s(&all), bootstrap::draws(&r, &s))
        };
        let (bv, bd) = stat_of(&methods[baseline]);
        let mut rows = serde_json::Map::new();
        for m in methods {
            let (v, d) = stat_of(m);
            rows.insert(
                m.name.clone(),
                json!({
                    "value": percentile_interval(v, &d),
                    "minus_text_only": (m.name != "text-only").then(|| paired_difference(v, &d, bv, &bd)).flatten(),
                }),
            );
        }
        table.insert(key.to_string(), Value::Object(rows));
    }
    Ok(table)
}

pub fn eval_speech_models(run: &SpeechModelsRun) -> Result<Value> {
    let clip = load_audio(run.audio)?;
    let secs = (clip.duration_secs().min(run.secs) * FPS).floor() / FPS;
    let win = (run.window_secs * FPS).round() as usize;
    let windows = (secs * FPS) as usize / win.max(1);
    if windows < 2 {
        bail!(
            "{}: {secs:.1} s holds fewer than two {:.0} s windows",
            run.audio.display(),
            run.window_secs
        );
    }
    let (onsets, energy) = audio_signals(clip.samples, run.audio)?;
    let mut methods: Vec<MethodScores> = Vec::new();
    let empty = || {
        (0..windows)
            .map(|_| [Vec::new(), Vec::new(), Vec::new()])
            .collect::<Vec<_>>()
    };
    if let Some(m) = run.motion {
        let skeleton = Skeleton::rest();
        let motion = crate::motion::load_motion_file(m, &skeleton)?.resampled(FPS);
        let (body, _) = encode_body(&motion, &skeleton);
        let mut pw = empty();
        score_windows(&local_joints_of(&body), &onsets, &energy, win, &mut pw);
        methods.push(MethodScores {
            name: "capture".into(),
            per_window: pw,
            root: vec![super::gesture::root_sway_json(&body)],
        });
    }
    let cancel = AtomicBool::new(false);
    let base = Models::load(run.models);
    let scene_of = |seed: u64, speech: bool| {
        let mut s = Scene::with_sampler(secs, run.sampler, run.steps);
        s.seed = seed;
        if let Some(w) = run.cfg_audio {
            s.cfg.audio = w;
        }
        s.conditions = vec![match speech {
            true => SceneCondition::speech(run.audio, 0.0, 0.0, secs),
            false => SceneCondition::text(TALKING_PROMPT, 0.0, secs),
        }];
        s
    };
    let mut take_of = |name: String, models: &Models, speech: bool| -> Result<()> {
        let mut pw = empty();
        let mut root = Vec::new();
        for seed in 0..run.seeds {
            let body = generate(&scene_of(seed, speech), models, &mut |_, _| {}, &cancel)
                .with_context(|| format!("{name}: seed {seed}"))?
                .body;
            score_windows(&local_joints_of(&body), &onsets, &energy, win, &mut pw);
            root.push(super::gesture::root_sway_json(&body));
        }
        methods.push(MethodScores {
            name,
            per_window: pw,
            root,
        });
        Ok(())
    };
    take_of("text-only".into(), &base, false)?;
    for spec in run.speech_models {
        let (label, dir) = match spec.split_once('=') {
            Some((l, d)) => (l.to_string(), Some(PathBuf::from(d))),
            None if spec == "shipped" => ("shipped".to_string(), None),
            None => (spec.clone(), Some(PathBuf::from(spec))),
        };
        match dir {
            None => take_of(label, &base, true)?,
            Some(d) => {
                let m = Models::load(run.models)
                    .with_speech_model(&d)
                    .with_context(|| format!("--speech-model {spec}"))?;
                take_of(label, &m, true)?
            }
        }
    }
    let table = score_table(&methods, windows, run.resamples)?;
    let sway: serde_json::Map<String, Value> = methods
        .iter()
        .map(|m| (m.name.clone(), Value::Array(m.root.clone())))
        .collect();
    Ok(json!({
        "eval": "speech-models",
        "what": "speech-only scenes of one recording with each speech model, a text-only scene (no speech) as the baseline, and the recording's own capture; every take scored against the recording's audio in windows",
        "audio": crate::eval::record::recorded_path(run.audio),
        "motion": run.motion.map(crate::eval::record::recorded_path),
        "secs": secs,
        "window_secs": run.window_secs,
        "windows": windows,
        "seeds": run.seeds,
        "sampler": format!("{:?}", run.sampler).to_lowercase(),
        "steps": run.steps,
        "cfg_audio": run.cfg_audio,
        "text_only_prompt": TALKING_PROMPT,
        "bootstrap": {"unit": "window (seeds pooled)", "resamples": run.resamples, "level": bootstrap::LEVEL},
        "scores": table,
        "root_sway": sway,
    }))
}
