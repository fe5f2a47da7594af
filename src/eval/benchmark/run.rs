//! `moco eval --benchmark`: MOCO and the baselines generated on every item and scored
//! (the paper's Table 1).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use super::{BenchItem, Manifest};
use crate::encode::audio::{analyze, load_audio, AudioClip};
use crate::encode::vad::SileroVad;
use crate::eval::metrics::{
    beat_consistency, beat_consistency_emage, foot_skating_ratio, frechet_distance, jitter, joints_of, l1_diversity,
    local_joints_of, max_transition_distance, mean_joint_speed, BcSettings, EmageBcSettings, Joints, FPS,
};
use crate::eval::table::{markdown_table, Row};
use crate::moco::sampler::{generate, Models};
use crate::moco::scene::{Sampler, Scene, Variant};
use crate::model::evaluator::{r_precision, CaptionSet, Evaluator};
use crate::motion::dataset::{Shard, AUDIO_RATE, SAMPLES_PER_FRAME};
use crate::motion::features::BODY_DIM;

#[derive(clap::Args, Debug, Clone)]
pub struct RunBenchmarkArgs {
    /// A folder from `moco eval build-benchmark`.
    #[arg(long)]
    pub benchmark: Option<PathBuf>,
    #[arg(long, value_delimiter = ',', value_enum, default_values_t = vec![Variant::Moco, Variant::TextOnly, Variant::AudioOnly, Variant::WeightedAverage, Variant::CombineLast])]
    pub variants: Vec<Variant>,
    /// Denoising steps per scene (default: 20).
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// `full` (the reference ancestral sampler) or `dpmpp` (DPM-Solver++(2M)).
    #[arg(long, value_enum, default_value_t = Sampler::Full)]
    pub sampler: Sampler,
    /// Folder with t2m/, s2g/, t2v/, s2d/ (default: the data root's models/).
    #[arg(long)]
    pub models: Option<PathBuf>,
    /// The text–motion evaluator (default: the data root's models/evaluator).
    #[arg(long)]
    pub evaluator: Option<PathBuf>,
    /// Write PREFIX.json and PREFIX.md (default: BENCHMARK/table1).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Score only the first N items (quick runs).
    #[arg(long)]
    pub limit: Option<usize>,
    /// CPU threads for candle (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Override the scenes' low-pass cut-off (0: score the raw samples).
    #[arg(long)]
    pub smoothing_hz: Option<f32>,
    /// Score the samples without planted feet (the clean-up is on by default).
    #[arg(long)]
    pub no_foot_cleanup: bool,
}

/// Frames `[a, b)` of body features (`frames × 205`).
fn frames_of(body: &[f32], a: usize, b: usize) -> Vec<f32> {
    let n = body.len() / BODY_DIM;
    let (a, b) = (a.min(n), b.min(n));
    body[a * BODY_DIM..b * BODY_DIM].to_vec()
}

fn span(a: f32, b: f32, frames: usize) -> (usize, usize) {
    crate::moco::timeline::frame_span(a, b, frames)
}

/// What one method produced over the benchmark, or the ground truth.
#[derive(Default)]
struct Collected {
    /// Text intervals: body features and the index of their caption in the pool.
    text_crops: Vec<Vec<f32>>,
    text_caption: Vec<usize>,
    /// Speech intervals: local joints and onsets (seconds from the interval start).
    speech: Vec<(Vec<Joints>, Vec<f32>)>,
    mtd: Vec<f64>,
    skate: Vec<f64>,
    jitter: Vec<f64>,
    wall_secs: f64,
    motion_secs: f64,
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Scores a collection: the row of the table.
fn score(
    name: &str,
    c: &Collected,
    eval: &Evaluator,
    pool_embs: &[Vec<f32>],
    captions: &CaptionSet,
    reference: &[Vec<f32>],
    bc_speed: &[f32; 24],
) -> Result<Row> {
    let (mut r1, mut r3, mut fid) = (None, None, None);
    if !c.text_crops.is_empty() {
        let refs: Vec<&[f32]> = c.text_crops.iter().map(|v| v.as_slice()).collect();
        let embs = eval.embed_motions(&refs)?;
        let (a, b, _) = r_precision(
            &embs,
            &c.text_caption,
            pool_embs,
            &|x, y| captions.duplicate(x, y),
            32,
            11,
        );
        r1 = Some(100.0 * a);
        r3 = Some(100.0 * b);
        fid = frechet_distance(&embs, reference);
    }
    let bcs: Vec<f64> = c
        .speech
        .iter()
        .filter_map(|(j, o)| beat_consistency(j, FPS, o, BcSettings::default()))
        .collect();
    let bcs_emage: Vec<f64> = c
        .speech
        .iter()
        .filter_map(|(j, o)| beat_consistency_emage(j, FPS, o, bc_speed, EmageBcSettings::default()))
        .collect();
    let clips: Vec<Vec<Joints>> = c.speech.iter().map(|(j, _)| j.clone()).collect();
    Ok(Row {
        method: name.to_string(),
        r1,
        r3,
        fid,
        bc: mean(&bcs),
        bc_emage: mean(&bcs_emage),
        l1div: l1_diversity(&clips),
        mtd: mean(&c.mtd),
        foot_skating: mean(&c.skate),
        jitter: mean(&c.jitter),
        wall_secs: (c.wall_secs > 0.0).then_some(c.wall_secs),
        secs_per_motion_sec: (c.wall_secs > 0.0).then(|| c.wall_secs / c.motion_secs.max(1e-9)),
    })
}

/// Onsets of an audio cut, seconds from its start.
fn onsets_of(path: &Path, vad: Option<&SileroVad>) -> Result<Vec<f32>> {
    let clip = load_audio(path)?;
    Ok(analyze(&clip, vad)?.onsets_secs)
}

/// `moco eval --benchmark DIR`: generates every item with every variant and scores
/// them, with ground-truth rows; writes PREFIX.json and PREFIX.md and returns the JSON.
pub fn run_benchmark(args: &RunBenchmarkArgs, dir: &Path) -> Result<Value> {
    let started = Instant::now();
    let mpath = dir.join("benchmark.json");
    let manifest: Manifest = serde_json::from_str(&std::fs::read_to_string(&mpath).with_context(|| {
        format!(
            "{}: run `moco eval build-benchmark --out {}` first",
            mpath.display(),
            dir.display()
        )
    })?)
    .with_context(|| format!("{}: not a benchmark manifest", mpath.display()))?;
    let items: Vec<&BenchItem> = manifest.items.iter().take(args.limit.unwrap_or(usize::MAX)).collect();
    let ev_dir = args
        .evaluator
        .clone()
        .unwrap_or_else(|| crate::resources::models_dir().join("evaluator"));
    let eval = Evaluator::load(&ev_dir)?;
    let models = Models::load(&args.models.clone().unwrap_or_else(crate::resources::models_dir));
    models.check_shared_stats()?;
    // The steps of the weights actually loaded (T2M may be training meanwhile).
    let model_steps: serde_json::Map<String, Value> = [
        ("t2m", &models.t2m),
        ("s2g", &models.s2g),
        ("t2v", &models.t2v),
        ("s2d", &models.s2d),
    ]
    .iter()
    .map(|(n, c)| {
        (
            n.to_string(),
            c.get().map_or(Value::Null, |c| json!(c.meta.trained_steps)),
        )
    })
    .collect();
    let text_enc = models
        .text
        .as_ref()
        .map_err(|e| anyhow::anyhow!("the text encoder cannot be loaded: {e}"))?;
    // Val shards: ground-truth clips, the caption pool and the real reference set.
    let mut shards: HashMap<String, Shard> = HashMap::new();
    for s in [
        "bandai-val.safetensors",
        "cmu-val.safetensors",
        "beat2-val.safetensors",
        "beat2-train.safetensors",
    ] {
        let p = manifest.data.join(s);
        if p.exists() {
            shards.insert(s.to_string(), Shard::load(&p)?);
        }
    }
    let mut captions: Vec<String> = Vec::new();
    let mut index: HashMap<String, usize> = HashMap::new();
    let mut clip_caps: Vec<Vec<usize>> = Vec::new();
    let mut reference_crops: Vec<Vec<f32>> = Vec::new();
    let max_frames = eval.net.config.max_frames;
    for s in ["bandai-val.safetensors", "cmu-val.safetensors"] {
        let Some(shard) = shards.get(s) else { continue };
        for c in &shard.clips {
            let ids = c
                .captions
                .iter()
                .map(|cap| {
                    let next = captions.len();
                    *index.entry(cap.clone()).or_insert_with(|| {
                        captions.push(cap.clone());
                        next
                    })
                })
                .collect();
            clip_caps.push(ids);
            let len = c.frames.min(max_frames);
            let a = c.frame_offset + (c.frames - len) / 2;
            reference_crops.push(frames_of(&shard.body, a, a + len));
        }
    }
    for it in &items {
        for t in &it.texts {
            if !index.contains_key(&t.prompt) {
                index.insert(t.prompt.clone(), captions.len());
                captions.push(t.prompt.clone());
            }
        }
    }
    let refs: Vec<&str> = captions.iter().map(String::as_str).collect();
    let sentence = text_enc.embed_batch(&refs)?;
    // The pool: captions[0] of every val clip, so retrieval competes against real labels.
    let mut pool: Vec<usize> = clip_caps.iter().map(|c| c[0]).collect();
    for it in &items {
        for t in &it.texts {
            pool.push(index[&t.prompt]);
        }
    }
    pool.sort_unstable();
    pool.dedup();
    let pool_pos: HashMap<usize, usize> = pool.iter().enumerate().map(|(i, &c)| (c, i)).collect();
    let pool_sentence: Vec<Vec<f32>> = pool.iter().map(|&c| sentence[c].clone()).collect();
    let pool_embs = eval.embed_texts(&pool_sentence)?;
    let pool_set = CaptionSet::new(
        pool.iter().map(|&c| captions[c].clone()).collect(),
        pool_sentence,
        &clip_caps
            .iter()
            .map(|ids| ids.iter().filter_map(|i| pool_pos.get(i).copied()).collect())
            .collect::<Vec<Vec<usize>>>(),
        eval.net.config.duplicate_threshold,
    );
    let ref_slices: Vec<&[f32]> = reference_crops.iter().map(|v| v.as_slice()).collect();
    let reference = eval.embed_motions(&ref_slices)?;
    // The old BC's speed floor: mean local joint speeds of the BEAT2 training motion.
    let bc_speed = match shards.get("beat2-train.safetensors") {
        Some(s) => {
            let motions: Vec<Vec<Joints>> = s
                .clips
                .iter()
                .filter(|c| !c.mirrored)
                .map(|c| local_joints_of(&frames_of(&s.body, c.frame_offset, c.frame_offset + c.frames)))
                .collect();
            mean_joint_speed(&motions, FPS)
        }
        None => bail!("beat2-train shard missing in {}", manifest.data.display()),
    };
    let vad = models.vad.as_ref();
    // Onsets of every speech cut, once.
    let mut onsets: HashMap<PathBuf, Vec<f32>> = HashMap::new();
    for it in &items {
        for s in &it.speech {
            onsets.insert(s.file.clone(), onsets_of(&dir.join(&s.file), vad)?);
        }
    }
    let seams_of = |it: &BenchItem, frames: usize| -> Vec<usize> {
        let mut v: Vec<usize> = it
            .texts
            .iter()
            .map(|t| (t.start_secs, t.end_secs))
            .chain(it.speech.iter().map(|s| (s.start_secs, s.end_secs)))
            .flat_map(|(a, b)| {
                let (a, b) = span(a, b, frames);
                [a, b]
            })
            .filter(|&f| f > 0 && f < frames)
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    let mtd_window = 5; // ±0.25 s: half the 0.5 s transition on each side of a seam.

    // Ground truth.
    let mut gt_text = Collected::default();
    for it in &items {
        for t in &it.texts {
            let shard = shards
                .get(&t.gt.shard)
                .with_context(|| format!("{} is not in {}", t.gt.shard, manifest.data.display()))?;
            let clip = shard
                .clips
                .iter()
                .find(|c| c.name == t.gt.clip)
                .with_context(|| format!("clip {} is not in {}", t.gt.clip, t.gt.shard))?;
            let a = clip.frame_offset + t.gt.clip_frame;
            let body = frames_of(&shard.body, a, a + t.gt.frames);
            let world = joints_of(&body);
            let local = local_joints_of(&body);
            gt_text.text_crops.push(body);
            gt_text.text_caption.push(pool_pos[&index[&t.prompt]]);
            // A real clip has no seams; its middle stands in for one.
            if let Some(m) = max_transition_distance(&local, &[local.len() / 2], mtd_window) {
                gt_text.mtd.push(m);
            }
            gt_text.skate.extend(foot_skating_ratio(&world, FPS));
            gt_text.jitter.extend(jitter(&world, FPS));
        }
    }
    let mut gt_speech = Collected::default();
    if let Some(s) = shards.get("beat2-val.safetensors") {
        if let (Some(c), Some(audio)) = (
            s.clips.iter().find(|c| c.name == manifest.gt_speech_clip),
            s.audio.as_ref(),
        ) {
            let body = frames_of(&s.body, c.frame_offset, c.frame_offset + c.frames);
            let local = local_joints_of(&body);
            let world = joints_of(&body);
            for &(a, b) in &manifest.gt_speech_segments {
                let (fa, fb) = span(a, b, c.frames);
                let samples = audio
                    [(c.frame_offset + fa) * SAMPLES_PER_FRAME..(c.frame_offset + fb) * SAMPLES_PER_FRAME]
                    .to_vec();
                let clip = AudioClip {
                    path: PathBuf::from(&manifest.gt_speech_clip),
                    samples,
                    source_rate: AUDIO_RATE,
                    source_channels: 1,
                };
                let o = analyze(&clip, vad)?.onsets_secs;
                gt_speech.speech.push((local[fa..fb].to_vec(), o));
            }
            gt_speech
                .mtd
                .extend(max_transition_distance(&local, &[local.len() / 2], mtd_window));
            gt_speech.skate.extend(foot_skating_ratio(&world, FPS));
            gt_speech.jitter.extend(jitter(&world, FPS));
        }
    }
    let mut rows = vec![
        score(
            "Ground truth (held-out text clips)",
            &gt_text,
            &eval,
            &pool_embs,
            &pool_set,
            &reference,
            &bc_speed,
        )?,
        score(
            "Ground truth (held-out BEAT2 speech)",
            &gt_speech,
            &eval,
            &pool_embs,
            &pool_set,
            &reference,
            &bc_speed,
        )?,
    ];

    // Each variant.
    let cancel = AtomicBool::new(false);
    for &variant in &args.variants {
        let mut col = Collected::default();
        for it in &items {
            let mut scene = Scene::load(&dir.join(&it.scene)).map_err(|e| anyhow::anyhow!("{e}"))?;
            scene.steps = args.steps;
            scene.sampler = args.sampler;
            scene.variant = variant;
            if let Some(hz) = args.smoothing_hz {
                scene.smoothing_hz = hz;
                scene.validate().map_err(|e| anyhow::anyhow!("--smoothing-hz: {e}"))?;
            }
            if args.no_foot_cleanup {
                scene.foot_cleanup = false;
            }
            let t0 = Instant::now();
            let g = generate(&scene, &models, &mut |_, _| {}, &cancel)
                .map_err(|e| anyhow::anyhow!("{}: {e}", it.scene.display()))?;
            col.wall_secs += t0.elapsed().as_secs_f64();
            let frames = scene.frames();
            col.motion_secs += frames as f64 / FPS as f64;
            let local = local_joints_of(&g.body);
            let world = joints_of(&g.body);
            for t in &it.texts {
                let (a, b) = span(t.start_secs, t.end_secs, frames);
                col.text_crops.push(frames_of(&g.body, a, b));
                col.text_caption.push(pool_pos[&index[&t.prompt]]);
            }
            for s in &it.speech {
                let (a, b) = span(s.start_secs, s.end_secs, frames);
                col.speech.push((local[a..b].to_vec(), onsets[&s.file].clone()));
            }
            col.mtd
                .extend(max_transition_distance(&local, &seams_of(it, frames), mtd_window));
            col.skate.extend(foot_skating_ratio(&world, FPS));
            col.jitter.extend(jitter(&world, FPS));
        }
        let name = match variant {
            Variant::Moco => "MOCO",
            Variant::TextOnly => "Text-only",
            Variant::AudioOnly => "Audio-only",
            Variant::WeightedAverage => "Weighted average",
            Variant::CombineLast => "Combine only at the last step",
        };
        let row = score(name, &col, &eval, &pool_embs, &pool_set, &reference, &bc_speed)?;
        eprintln!("{}", serde_json::to_string(&row)?);
        rows.push(row);
    }
    let speech_secs: f32 = items
        .iter()
        .flat_map(|i| i.speech.iter())
        .map(|s| s.end_secs - s.start_secs)
        .sum();
    let meta = json!({
        "eval": "benchmark (paper Table 1)",
        "benchmark": dir.display().to_string(),
        "items": items.len(),
        "text_intervals": items.iter().map(|i| i.texts.len()).sum::<usize>(),
        "speech_intervals": items.iter().map(|i| i.speech.len()).sum::<usize>(),
        "speech_secs": speech_secs,
        "motion_secs_per_variant": items.iter().map(|i| i.duration_secs as f64).sum::<f64>(),
        "steps": args.steps,
        "sampler": args.sampler.name(),
        "smoothing_hz": args.smoothing_hz.map_or_else(|| "each scene's (default 6)".to_string(), |hz| hz.to_string()),
        "foot_cleanup": !args.no_foot_cleanup,
        "vad": manifest.vad,
        "model_trained_steps": model_steps,
        "evaluator": {
            "dir": ev_dir.display().to_string(),
            "trained_steps": eval.meta.trained_steps,
            "val_r1": eval.meta.val_r1,
            "val_r3": eval.meta.val_r3,
            "val_queries": eval.meta.val_queries,
        },
        "caption_pool": pool.len(),
        "fid_reference_clips": reference.len(),
        "threads": candle_core::utils::get_num_threads(),
        "total_wall_secs": started.elapsed().as_secs_f64(),
    });
    let out = json!({ "meta": meta, "rows": rows });
    let prefix = args.out.clone().unwrap_or_else(|| dir.join("table1"));
    if let Some(parent) = prefix.parent() {
        if !parent.as_os_str().is_empty() {
            std::fs::create_dir_all(parent)?;
        }
    }
    let json_path = prefix.with_extension("json");
    crate::fsio::write_atomic(&json_path, serde_json::to_string_pretty(&out)?.as_bytes())
        .with_context(|| format!("writing {}", json_path.display()))?;
    let md_path = prefix.with_extension("md");
    crate::fsio::write_atomic(&md_path, markdown_table(&rows, &out["meta"]).as_bytes())
        .with_context(|| format!("writing {}", md_path.display()))?;
    Ok(out)
}
