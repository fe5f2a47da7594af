//! `moco dataset build --speech DIR`: any folder of paired speech audio and motion
//! capture (ZEGGS BVH or its 9-joint `.npy`, BEAT2/BEATX `.npz`, BEAT v1 BVH; a `.wav`
//! beside each motion file with the same stem) → S2G shards `speech-{train,val,test}`.
//!
//! A pair that cannot be trusted (audio missing or shorter than the motion, a frame rate
//! that makes the two disagree, a skeleton we cannot read) is named in the summary and
//! skipped. Upper-body-only sources carry the dims they drive (`ClipInfo::body_dims`), so
//! training scores only those. The shards take the normalisation of the shipped speech
//! models, so what is trained on them composes with the shipped T2M and T2V.

use std::path::{Path, PathBuf};

use super::clips::{collect_files, process, Processed, RawClip};
use super::cmu::Split;
use super::BuildSummary;
use crate::body::Skeleton;
use crate::motion::dataset::{AUDIO_RATE, SAMPLES_PER_FRAME};
use crate::motion::features::{BODY_DIM, DETAIL_DIM, FEATURE_FPS};
use crate::motion::stats::FeatureStats;
use crate::motion::{Motion, MotionError};

/// Audio may end this much before its motion (file ends are cut by hand)...
const MAX_AUDIO_SHORTFALL_SECS: f32 = 0.25;
/// ...and run on after it by this much, or this share of the take if more (BEAT2's
/// recordings run on for about half a second after the capture).
const MAX_AUDIO_OVERRUN_SECS: f32 = 1.0;
const MAX_AUDIO_OVERRUN_SHARE: f32 = 0.02;
/// Frame rates a speech capture can plausibly have.
const FPS_RANGE: std::ops::RangeInclusive<f32> = 10.0..=240.0;
/// Share of each take (its end) kept for validation when it is not held out whole.
const VAL_SHARE: f32 = 0.15;

/// The captions every speech window trains with (S2G ignores them; they name the clip).
fn speech_captions() -> Vec<String> {
    vec![
        "a person talks, gesturing with the hands".into(),
        "someone speaks and gestures".into(),
    ]
}

/// One motion file and its audio.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SpeechPair {
    pub motion: PathBuf,
    pub audio: PathBuf,
}

/// The motion files of `dir` (recursively) with the `.wav` of the same stem, and the
/// reasons for the files that have none.
pub fn find_pairs(dir: &Path) -> (Vec<SpeechPair>, Vec<String>) {
    let mut motions = Vec::new();
    for ext in ["bvh", "npy", "npz"] {
        collect_files(dir, ext, &mut motions);
    }
    motions.sort();
    let mut pairs = Vec::new();
    let mut skipped = Vec::new();
    for motion in motions {
        let audio = motion.with_extension("wav");
        if audio.is_file() {
            pairs.push(SpeechPair { motion, audio });
        } else {
            skipped.push(format!(
                "{}: no speech beside it (expected {}); skipped",
                motion.display(),
                audio.display()
            ));
        }
    }
    (pairs, skipped)
}

/// A pair loaded and checked: the motion on our skeleton, the audio at 16 kHz, and the
/// body dims the source really drives (None: all of them).
pub struct LoadedPair {
    pub motion: Motion,
    pub audio: Vec<f32>,
    pub body_dims: Option<Vec<usize>>,
}

/// Loads one pair, or says in one line why it cannot be trained on.
pub fn load_pair(pair: &SpeechPair, skeleton: &Skeleton) -> Result<LoadedPair, String> {
    let name = pair.motion.display().to_string();
    let motion = crate::motion::load_motion_file(&pair.motion, skeleton).map_err(|e| format!("{e}; skipped"))?;
    if !FPS_RANGE.contains(&motion.fps) {
        return Err(format!(
            "{name}: {:.2} fps is not a capture rate (expected {}–{} fps); check the file's Frame Time; skipped",
            motion.fps,
            FPS_RANGE.start(),
            FPS_RANGE.end()
        ));
    }
    let audio = crate::encode::audio::load_audio(&pair.audio).map_err(|e| format!("{e}; skipped"))?;
    let (motion_secs, audio_secs) = (motion.duration_secs(), audio.duration_secs());
    let overrun = MAX_AUDIO_OVERRUN_SECS.max(MAX_AUDIO_OVERRUN_SHARE * motion_secs);
    if audio_secs < motion_secs - MAX_AUDIO_SHORTFALL_SECS || audio_secs > motion_secs + overrun {
        let what = if audio_secs < motion_secs {
            "is shorter than"
        } else {
            "runs far past"
        };
        return Err(format!(
            "{name}: the motion lasts {motion_secs:.2} s at {:.2} fps but {} lasts {audio_secs:.2} s: the audio {what} the motion, so they are not one take (or the frame rate is wrong); skipped",
            motion.fps,
            pair.audio.display()
        ));
    }
    let body_dims = (pair.motion.extension().and_then(|e| e.to_str()) == Some("npy"))
        .then(crate::motion::upper_npy::upper_body_dims);
    Ok(LoadedPair {
        motion,
        audio: audio.samples,
        body_dims,
    })
}

/// The clips of a loaded pair from `source`: the whole take in `Split::Test` when held
/// out, else its first 85 % for training and the rest for validation (never split by
/// window). Also the shared archives' BEAT2 pairs.
pub(super) fn pair_clips(
    stem: &str,
    source: &'static str,
    loaded: LoadedPair,
    held_out: bool,
    mirror: bool,
    skeleton: &Skeleton,
) -> Vec<Processed> {
    let LoadedPair {
        motion,
        audio,
        body_dims,
    } = loaded;
    let frames = motion.frame_count();
    let cut = ((frames as f32) * (1.0 - VAL_SHARE)) as usize;
    let parts: Vec<(&str, std::ops::Range<usize>, Split)> = if held_out {
        vec![("test", 0..frames, Split::Test)]
    } else {
        vec![("train", 0..cut, Split::Train), ("val", cut..frames, Split::Val)]
    };
    let mut out = Vec::new();
    for (part, range, split) in parts {
        if range.len() < 2 {
            continue;
        }
        let seg = motion.slice(range.clone());
        let a0 = (range.start as f32 / motion.fps * AUDIO_RATE as f32) as usize;
        let seg_frames = ((seg.frame_count() - 1) as f32 * FEATURE_FPS / seg.fps) as usize + 1;
        let mut a: Vec<f32> = audio
            .iter()
            .skip(a0)
            .take(seg_frames * SAMPLES_PER_FRAME)
            .copied()
            .collect();
        a.resize(seg_frames * SAMPLES_PER_FRAME, 0.0);
        let raw = RawClip {
            name: format!("{stem}@{part}"),
            source,
            label: "speech".into(),
            captions: speech_captions(),
            motion: seg,
            audio: Some(a),
            split,
        };
        for mut p in process(raw, mirror, skeleton) {
            p.info.body_dims = body_dims.clone();
            out.push(p);
        }
    }
    out
}

/// The shipped speech models' normalisation, written as the shards' `stats.safetensors`
/// (body from S2G, details from S2D).
fn shipped_stats(models: &Path, out: &Path) -> Result<(), MotionError> {
    let body = FeatureStats::load(&models.join("s2g/stats.safetensors"), "", BODY_DIM)?;
    let details = FeatureStats::load(&models.join("s2d/stats.safetensors"), "", DETAIL_DIM)?;
    FeatureStats::save_many(
        &[("body_", &body), ("details_", &details)],
        &out.join("stats.safetensors"),
    )
}

/// Builds speech shards from `dir` into `out`; `hold_out` names takes (file stems) kept
/// whole as the test split.
pub fn build_speech(
    dir: &Path,
    out: &Path,
    models: &Path,
    hold_out: &[String],
    mirror: bool,
    args: &super::BuildArgs,
) -> Result<BuildSummary, MotionError> {
    let started = std::time::Instant::now();
    if !dir.is_dir() {
        return Err(MotionError::invalid(
            &dir.display().to_string(),
            "not a folder; --speech takes a folder of motion files (.bvh, .npy, .npz) each with a .wav of the same name",
        ));
    }
    std::fs::create_dir_all(out).map_err(|e| MotionError::io(out, e))?;
    let skeleton = Skeleton::rest();
    let mut summary = BuildSummary::default();
    let (pairs, skipped) = find_pairs(dir);
    summary.skipped.extend(skipped);
    let mut clips: Vec<Processed> = Vec::new();
    let mut seen_held_out = Vec::new();
    for pair in &pairs {
        let stem = pair
            .motion
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("take")
            .to_string();
        match load_pair(pair, &skeleton) {
            Ok(loaded) => {
                let held = hold_out.iter().any(|h| h == &stem);
                if held {
                    seen_held_out.push(stem.clone());
                }
                clips.extend(pair_clips(&stem, "speech", loaded, held, mirror, &skeleton));
            }
            Err(e) => summary.skipped.push(e),
        }
    }
    if let Some(h) = hold_out.iter().find(|h| !seen_held_out.contains(h)) {
        return Err(MotionError::invalid(
            &dir.display().to_string(),
            format!("--hold-out {h}: no usable take of that name in the folder"),
        ));
    }
    if !clips.iter().any(|c| c.split == Split::Train) {
        return Err(MotionError::invalid(
            &dir.display().to_string(),
            format!(
                "no usable speech + motion pair to train on ({} skipped: {})",
                summary.skipped.len(),
                summary.skipped.join(" | ")
            ),
        ));
    }
    shipped_stats(models, out)?;
    for c in clips.iter().filter(|c| !c.info.mirrored) {
        *summary.clips_per_source.entry("speech".into()).or_default() += 1;
        *summary.minutes_per_source.entry("speech".into()).or_default() += c.info.frames as f32 / FEATURE_FPS / 60.0;
    }
    for split in [Split::Train, Split::Val, Split::Test] {
        let group: Vec<&Processed> = clips.iter().filter(|c| c.split == split).collect();
        if group.is_empty() {
            continue;
        }
        let name = format!("speech-{}.safetensors", split.name());
        let (n, per_label) = super::shard::write_shard(&out.join(&name), &group, args)?;
        for (label, k) in per_label {
            *summary.windows_per_label.entry(label).or_default() += k;
        }
        match split {
            Split::Train => summary.train_windows += n,
            Split::Val => summary.val_windows += n,
            Split::Test => summary.test_windows += n,
        }
        summary.shards.push(name);
    }
    summary.wall_secs = started.elapsed().as_secs_f32();
    summary.peak_memory_mib = crate::motion::dataset::peak_memory_mib();
    let index = out.join("index.json");
    let json = serde_json::to_string_pretty(&summary)
        .map_err(|e| MotionError::invalid(&index.display().to_string(), e.to_string()))?;
    crate::fsio::write_atomic(&index, json.as_bytes())
        .map_err(|e| MotionError::invalid(&index.display().to_string(), e.message))?;
    Ok(summary)
}
