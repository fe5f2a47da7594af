//! `moco dataset build`: the shared archives → training shards (safetensors, read back by
//! `motion::dataset::Shard`).
//!
//! Clips are split into train/validation by clip name, never by window; the single BEAT2
//! speech clip is split by time into two non-overlapping segments. Above `encode/`, so the
//! speech is read by the same audio reader as the editor's and the sampler's.

mod args;
pub mod clips;
pub mod cmu;
pub mod labels;
mod shard;
pub mod speech;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;

use crate::body::Skeleton;
use crate::motion::dataset::{default_cache, peak_memory_mib};
use crate::motion::features::{BODY_DIM, DETAIL_DIM, FEATURE_FPS};
use crate::motion::stats::{FeatureStats, StatsAccumulator};
use crate::motion::MotionError;
use clips::{collect_files, process, unpack_once, Processed, RawClip};
use cmu::Split;
use labels::{bandai_captions, bandai_labels, cmu_captions, is_val, read_cmu_descriptions};
use shard::write_shard;

pub use args::{BuildArgs, BuildSummary};

/// Builds the dataset.
pub fn build(args: &BuildArgs) -> Result<BuildSummary, MotionError> {
    let started = Instant::now();
    let skeleton = Skeleton::rest();
    let cache = args.cache.clone().unwrap_or_else(default_cache);
    if let Some(dir) = &args.speech {
        let out_dir = args.out.clone().unwrap_or_else(|| cache.join("speech_shards"));
        return speech::build_speech(
            dir,
            &out_dir,
            &crate::resources::models_dir(),
            &args.hold_out,
            !args.no_mirror,
            args,
        );
    }
    if !args.hold_out.is_empty() {
        return Err(MotionError::invalid(
            "--hold-out",
            "only with --speech (the shared archives have their own held-out splits)",
        ));
    }
    let out_dir = args.out.clone().unwrap_or_else(|| cache.join("shards"));
    std::fs::create_dir_all(&out_dir).map_err(|e| MotionError::io(&out_dir, e))?;
    let mut summary = BuildSummary::default();
    let mirror = !args.no_mirror;

    // Bandai.
    let bandai_archive = args.data.join("bandai/bandai-namco-research-motiondataset.tar.xz");
    let mut bandai_files = Vec::new();
    if bandai_archive.exists() {
        unpack_once(&bandai_archive, &cache.join("bandai"))?;
        collect_files(&cache.join("bandai"), "bvh", &mut bandai_files);
    } else {
        summary.skipped.push(format!("{}: not found", bandai_archive.display()));
    }
    if let Some(l) = args.limit {
        bandai_files.truncate(l);
    }
    // CMU: the whole database with its text when it is there, else the 58-trial sample.
    let (cmu_clips, kit_sentences) = build_cmu(args, &cache, &skeleton, mirror, &mut summary)?;

    let results: Vec<Result<Vec<Processed>, String>> = bandai_files
        .par_iter()
        .map(|path| {
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("").to_string();
            let motion = load_long_enough(path, &skeleton, args.min_frames)?;
            let (content, style) = bandai_labels(&stem)
                .ok_or_else(|| format!("{}: file name has no content_style labels", path.display()))?;
            let val = is_val(&stem, args.val_fraction);
            let raw = RawClip {
                name: stem,
                source: "bandai",
                label: content.clone(),
                captions: bandai_captions(&content, &style),
                motion,
                audio: None,
                split: Split::train_or_val(val),
            };
            Ok(process(raw, mirror, &skeleton))
        })
        .collect();
    let mut clips: Vec<Processed> = cmu_clips;
    keep_or_skip(results, &mut clips, &mut summary.skipped);
    // BEAT2: speech + motion pairs; split by time (last 15 % held out).
    clips.extend(beat2_clips(args, &skeleton, mirror, &mut summary));

    // Stats over the training frames; windows; shards.
    // Body stats weigh each source equally: the speech clip moves joints (spine, hips)
    // that the retargeted mocap barely does, and all body models share one normalisation.
    write_stats(&clips, &out_dir)?;

    for c in &clips {
        if !c.info.mirrored {
            *summary.clips_per_source.entry(c.info.source.clone()).or_default() += 1;
            *summary.minutes_per_source.entry(c.info.source.clone()).or_default() +=
                c.info.frames as f32 / FEATURE_FPS / 60.0;
        }
    }
    write_shards(&clips, &out_dir, args, &mut summary)?;
    write_phrases(&clips, &kit_sentences, &out_dir)?;
    summary.wall_secs = started.elapsed().as_secs_f32();
    summary.peak_memory_mib = peak_memory_mib();
    let index = out_dir.join("index.json");
    let json = serde_json::to_string_pretty(&summary)
        .map_err(|e| MotionError::invalid(&index.display().to_string(), e.to_string()))?;
    crate::fsio::write_atomic(&index, json.as_bytes())
        .map_err(|e| MotionError::invalid(&index.display().to_string(), e.message))?;
    Ok(summary)
}

/// BEAT2's speech + motion pairs, each split by time.
fn beat2_clips(args: &BuildArgs, skeleton: &Skeleton, mirror: bool, summary: &mut BuildSummary) -> Vec<Processed> {
    let mut clips = Vec::new();
    let mut npz = Vec::new();
    collect_files(&args.data.join("beat2"), "npz", &mut npz);
    for path in npz {
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("").to_string();
        let wav_path = path.with_extension("wav");
        let motion = match crate::motion::npz::load_beat2(&path, skeleton) {
            Ok(m) => m,
            Err(e) => {
                summary.skipped.push(e.to_string());
                continue;
            }
        };
        let audio = match crate::encode::audio::load_audio(&wav_path) {
            Ok(a) => a.samples,
            Err(e) => {
                summary.skipped.push(e.to_string());
                continue;
            }
        };
        let loaded = speech::LoadedPair {
            motion,
            audio,
            body_dims: None,
        };
        clips.extend(speech::pair_clips(&stem, "beat2", loaded, false, mirror, skeleton));
    }
    clips
}

/// The normalisation stats of the training frames, each body source weighed equally.
fn write_stats(clips: &[Processed], out_dir: &Path) -> Result<(), MotionError> {
    let mut body_accs: BTreeMap<String, StatsAccumulator> = BTreeMap::new();
    let mut detail_acc = StatsAccumulator::new(DETAIL_DIM);
    for c in clips.iter().filter(|c| c.split == Split::Train) {
        body_accs
            .entry(c.info.source.clone())
            .or_insert_with(|| StatsAccumulator::new(BODY_DIM))
            .add(&c.body);
        if let Some(d) = &c.details {
            detail_acc.add(d);
        }
    }
    let body_stats = StatsAccumulator::balanced(&body_accs.values().collect::<Vec<_>>());
    let detail_stats = detail_acc.finish();
    FeatureStats::save_many(
        &[("body_", &body_stats), ("details_", &detail_stats)],
        &out_dir.join("stats.safetensors"),
    )?;
    Ok(())
}

/// One shard per source and split, counted into the summary.
fn write_shards(
    clips: &[Processed],
    out_dir: &Path,
    args: &BuildArgs,
    summary: &mut BuildSummary,
) -> Result<(), MotionError> {
    let mut groups: BTreeMap<(String, &'static str), Vec<&Processed>> = BTreeMap::new();
    for c in clips {
        groups
            .entry((c.info.source.clone(), c.split.name()))
            .or_default()
            .push(c);
    }
    for ((source, split), group) in groups {
        let name = format!("{source}-{split}.safetensors");
        let windows = write_shard(&out_dir.join(&name), &group, args)?;
        for (label, n) in windows.1 {
            *summary.windows_per_label.entry(label).or_default() += n;
        }
        match split {
            "val" => summary.val_windows += windows.0,
            "test" => summary.test_windows += windows.0,
            _ => summary.train_windows += windows.0,
        }
        summary.shards.push(name);
    }
    Ok(())
}

/// The phrases the text model will know, for the editor's suggestions: our own
/// captions only (KIT-ML's sentences count towards the word counts, not shown).
fn write_phrases(
    clips: &[Processed],
    kit_sentences: &std::collections::HashSet<String>,
    out_dir: &Path,
) -> Result<(), MotionError> {
    let train_caps: Vec<&[String]> = clips
        .iter()
        .filter(|c| c.split == Split::Train && !c.info.mirrored && c.info.source != "beat2")
        .map(|c| c.info.captions.as_slice())
        .collect();
    let book = crate::encode::phrases::PhraseBook::from_clips(
        train_caps,
        "moco dataset build: Bandai captions and paraphrased CMU labels of the training split",
        3000,
        &|c| !kit_sentences.contains(c.trim()),
    );
    let phrases_path = out_dir.join("phrases.json");
    let json = serde_json::to_string(&book)
        .map_err(|e| MotionError::invalid(&phrases_path.display().to_string(), e.to_string()))?;
    crate::fsio::write_atomic(&phrases_path, json.as_bytes())
        .map_err(|e| MotionError::invalid(&phrases_path.display().to_string(), e.message))?;
    Ok(())
}

/// The clips of every file that loaded, and the reason for each that did not.
fn keep_or_skip(results: Vec<Result<Vec<Processed>, String>>, clips: &mut Vec<Processed>, skipped: &mut Vec<String>) {
    for r in results {
        match r {
            Ok(p) => clips.extend(p),
            Err(e) => skipped.push(e),
        }
    }
}

/// A BVH clip retargeted onto `skeleton`, or why it is skipped (damaged, unknown
/// skeleton, or under `min_frames` at 20 fps), naming the file.
fn load_long_enough(path: &Path, skeleton: &Skeleton, min_frames: usize) -> Result<crate::motion::Motion, String> {
    let motion = crate::motion::retarget::load_bvh_motion(path, skeleton).map_err(|e| e.to_string())?;
    if (motion.duration_secs() * FEATURE_FPS) < min_frames as f32 {
        return Err(format!("{}: shorter than {min_frames} frames", path.display()));
    }
    Ok(motion)
}

/// The CMU sample archive, where the full one and its annotations are absent: one clip
/// per file, captioned by the CMU description.
fn build_cmu_sample(
    args: &BuildArgs,
    cache: &Path,
    skeleton: &Skeleton,
    mirror: bool,
    summary: &mut BuildSummary,
) -> Result<Vec<Processed>, MotionError> {
    let mut out = Vec::new();
    let cmu_archive = args.data.join("cmu/cmu-bvh-sample.tar.xz");
    let mut files = Vec::new();
    if cmu_archive.exists() {
        unpack_once(&cmu_archive, &cache.join("cmu"))?;
        collect_files(&cache.join("cmu"), "bvh", &mut files);
    } else {
        summary.skipped.push(format!("{}: not found", cmu_archive.display()));
    }
    if let Some(l) = args.limit {
        files.truncate(l);
    }
    let desc = read_cmu_descriptions(&args.data.join("cmu/cmu_data.csv"));
    let results: Vec<Result<Vec<Processed>, String>> = files
        .par_iter()
        .map(|path| {
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("").to_string();
            let motion = load_long_enough(path, skeleton, args.min_frames)?;
            let d = desc.get(&stem).cloned().unwrap_or_else(|| "a motion".into());
            let val = is_val(&stem, args.val_fraction);
            let raw = RawClip {
                name: stem,
                source: "cmu",
                label: d.to_lowercase(),
                captions: cmu_captions(&d),
                motion,
                audio: None,
                split: Split::train_or_val(val),
            };
            Ok(process(raw, mirror, skeleton))
        })
        .collect();
    keep_or_skip(results, &mut out, &mut summary.skipped);
    Ok(out)
}

/// The CMU clips: the whole database (`text_motion/cmu/`) with time-matched captions
/// when it is there, else the 58-trial sample (`cmu/`) with CMU's labels.
fn build_cmu(
    args: &BuildArgs,
    cache: &Path,
    skeleton: &Skeleton,
    mirror: bool,
    summary: &mut BuildSummary,
) -> Result<(Vec<Processed>, std::collections::HashSet<String>), MotionError> {
    let full_archive = args.data.join("text_motion/cmu/cmu_bvh24.tar.xz");
    let index_path = args.data.join("text_motion/cmu/cmu_text_annotations.json");
    let mut out = Vec::new();
    if !(full_archive.exists() && index_path.exists()) {
        return Ok((
            build_cmu_sample(args, cache, skeleton, mirror, summary)?,
            Default::default(),
        ));
    }
    let root = cache.join("cmu_full");
    unpack_once(&full_archive, &root)?;
    let index =
        cmu::load_annotations(&index_path).map_err(|e| MotionError::invalid(&index_path.display().to_string(), e))?;
    let mut trials: Vec<(&String, &cmu::CmuTrial)> = index.iter().filter(|(_, t)| t.bvh.is_some()).collect();
    if let Some(l) = args.limit {
        trials.truncate(l);
    }
    // Half the held-out share each to validation and test (CMU is the vocabulary's source).
    let held = args.val_fraction / 2.0;
    let results: Vec<Result<(Vec<Processed>, &'static str), String>> = trials
        .par_iter()
        .map(|(trial, info)| {
            let rel = info.bvh.as_deref().unwrap_or_default();
            let path = root.join(rel);
            let text = cmu::trial_text(info);
            let kind = match &text {
                cmu::TrialText::None => return Ok((Vec::new(), "no_text")),
                cmu::TrialText::Whole(_) if !info.kitml.is_empty() => "kitml",
                cmu::TrialText::Whole(_) => "label",
                cmu::TrialText::Sequence(_) => "label_segmented",
            };
            let motion = load_long_enough(&path, skeleton, args.min_frames)?;
            if let Some(fps) = info.bvh_fps {
                if (motion.fps - fps).abs() > 0.5 {
                    return Err(format!(
                        "{}: Frame Time gives {:.2} fps, the annotation index {fps} fps",
                        path.display(),
                        motion.fps
                    ));
                }
            }
            let split = cmu::split_of(trial, info, held);
            let label = info.cmu_description.clone().unwrap_or_default().to_lowercase();
            let mut clips = Vec::new();
            match text {
                cmu::TrialText::None => {}
                cmu::TrialText::Whole(captions) => {
                    let raw = RawClip {
                        name: trial.to_string(),
                        source: "cmu",
                        label,
                        captions,
                        motion,
                        audio: None,
                        split,
                    };
                    clips.extend(process(raw, mirror, skeleton));
                }
                cmu::TrialText::Sequence(parts) => {
                    let at20 = motion.resampled(FEATURE_FPS);
                    let (body, _) = crate::motion::features::encode_body(&at20, skeleton);
                    let segs = cmu::change_points(&body, parts.len(), args.min_frames);
                    for (i, (seg, captions)) in segs.into_iter().zip(parts).enumerate() {
                        let scale = motion.fps / FEATURE_FPS;
                        let a = ((seg.start as f32 * scale).round() as usize).min(motion.frame_count());
                        let b = ((seg.end as f32 * scale).round() as usize).min(motion.frame_count());
                        if b <= a || ((b - a) as f32 / scale) < args.min_frames as f32 {
                            continue;
                        }
                        let raw = RawClip {
                            name: format!("{trial}@{i}"),
                            source: "cmu",
                            label: label.clone(),
                            captions,
                            motion: motion.slice(a..b),
                            audio: None,
                            split,
                        };
                        clips.extend(process(raw, mirror, skeleton));
                    }
                }
            }
            Ok((clips, kind))
        })
        .collect();
    for r in results {
        match r {
            Ok((p, kind)) => {
                *summary.cmu_trials_by_text.entry(kind.to_string()).or_default() += 1;
                out.extend(p);
            }
            Err(e) => {
                *summary
                    .cmu_trials_by_text
                    .entry("damaged_or_skipped".to_string())
                    .or_default() += 1;
                summary.skipped.push(e);
            }
        }
    }
    let kit = trials
        .iter()
        .flat_map(|(_, t)| {
            t.kitml
                .iter()
                .flat_map(|k| k.annotations.iter().map(|a| a.text.trim().to_string()))
        })
        .collect();
    Ok((out, kit))
}
