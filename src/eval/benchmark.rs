//! The multi-modal benchmark (paper appendix F, after STMC's construction) built from
//! our held-out split, and `moco eval --benchmark` that scores MOCO and the baselines
//! on it (the paper's Table 1).
//!
//! An item is a scene of 6–10 s with two text prompts and two speech segments. Each
//! prompt is the caption of a held-out Bandai/CMU clip with a lower-body action (walk,
//! run, turn, jump, kick, bow…, as the paper's 40 texts focus on lower-body movement);
//! its interval is that clip's length (2–6 s, at most half the item), and the clip's
//! centre is the ground truth for retrieval and FID. The speech segments are two
//! neighbouring VAD segments (Silero, our gated rules) of held-out speech: the BEAT2
//! recordings no model trained on and the held-out last 15 % of the one we did. Text
//! and speech blocks start at random times (either may come first); the seed fixes
//! everything. Each item is written as `item_NN.scene.json` with its speech cut into
//! `audio/`, and `benchmark.json` records where every piece came from.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::metrics::{
    beat_consistency, foot_skating_ratio, frechet_distance, jitter, joints_of, l1_diversity, local_joints_of,
    max_transition_distance, mean_joint_speed, BcSettings, Joints, FPS,
};
use super::table::{markdown_table, Row};
use crate::encode::audio::{analyze, load_audio, AudioClip};
use crate::encode::vad::SileroVad;
use crate::moco::sampler::{generate, Models};
use crate::moco::scene::{ConditionKind, Scene, SceneCondition, Variant};
use crate::model::evaluator::{r_precision, CaptionSet, Evaluator};
use crate::motion::dataset::{Shard, AUDIO_RATE, SAMPLES_PER_FRAME};
use crate::motion::features::BODY_DIM;

#[derive(clap::Args, Debug, Clone)]
pub struct BuildBenchmarkArgs {
    /// Folder to write the scenes, audio and benchmark.json into.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 24)]
    pub items: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Shortest and longest item, seconds.
    #[arg(long, default_value_t = 6.0)]
    pub min_secs: f32,
    #[arg(long, default_value_t = 10.0)]
    pub max_secs: f32,
    /// Shards from `moco dataset build` (default ~/.cache/moco-studio/shards).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// The BEAT2 folder: its recordings without motion are held-out speech.
    #[arg(long, default_value = "../shared/data/beat2")]
    pub beat2: PathBuf,
}

/// Where a prompt's ground truth lives: frames of a clip in a val shard.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TextGt {
    pub shard: String,
    pub clip: String,
    /// First frame within the clip and frame count (20 fps).
    pub clip_frame: usize,
    pub frames: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BenchText {
    pub prompt: String,
    pub start_secs: f32,
    pub end_secs: f32,
    pub gt: TextGt,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BenchSpeech {
    /// The cut, relative to the benchmark folder.
    pub file: PathBuf,
    /// Where it was cut from and the span in that recording.
    pub source: String,
    pub source_start_secs: f32,
    pub source_end_secs: f32,
    pub start_secs: f32,
    pub end_secs: f32,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BenchItem {
    pub scene: PathBuf,
    pub duration_secs: f32,
    pub texts: Vec<BenchText>,
    pub speech: Vec<BenchSpeech>,
}

/// `benchmark.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Manifest {
    pub version: u32,
    pub seed: u64,
    pub vad: String,
    pub data: PathBuf,
    /// The held-out speech clip with motion (its shard name) and its VAD segments
    /// (seconds from the clip's start): the ground truth of BC and L1div.
    pub gt_speech_clip: String,
    pub gt_speech_segments: Vec<(f32, f32)>,
    pub items: Vec<BenchItem>,
}

/// Bandai contents / CMU descriptions with a lower-body action.
fn lower_body_label(label: &str) -> bool {
    [
        "walk", "run", "dash", "jog", "jump", "kick", "bow", "turn", "step", "stride",
    ]
    .iter()
    .any(|k| label.contains(k))
}

fn write_wav16(path: &Path, samples: &[f32]) -> Result<()> {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: AUDIO_RATE,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).with_context(|| format!("writing {}", path.display()))?;
    for s in samples {
        w.write_sample((s.clamp(-1.0, 1.0) * 32767.0).round() as i16)?;
    }
    w.finalize()?;
    Ok(())
}

fn shards_dir(data: &Option<PathBuf>) -> PathBuf {
    data.clone()
        .unwrap_or_else(|| crate::motion::dataset::default_cache().join("shards"))
}

/// A held-out recording: samples, where from, and its speech segments.
struct Recording {
    source: String,
    samples: Vec<f32>,
    segments: Vec<(f32, f32)>,
}

/// `moco eval build-benchmark`.
pub fn build_benchmark(args: &BuildBenchmarkArgs) -> Result<Manifest> {
    if args.items == 0 || !(args.min_secs >= 4.0 && args.max_secs >= args.min_secs) {
        bail!("--items must be at least 1 and 4 ≤ --min-secs ≤ --max-secs");
    }
    let data = shards_dir(&args.data);
    let vad = SileroVad::load(&crate::encode::vad::default_weights()).ok();
    let vad_name = if vad.is_some() { "silero (gated)" } else { "energy" };
    // Held-out speech: BEAT2's val segment (shard) and the recordings without motion.
    let beat_val = Shard::load(&data.join("beat2-val.safetensors")).context("the BEAT2 val shard")?;
    let gt_clip = beat_val
        .clips
        .iter()
        .find(|c| !c.mirrored)
        .context("beat2-val has no clip")?
        .clone();
    let audio = beat_val.audio.as_ref().context("beat2-val has no audio")?;
    let gt_samples = audio
        [gt_clip.frame_offset * SAMPLES_PER_FRAME..(gt_clip.frame_offset + gt_clip.frames) * SAMPLES_PER_FRAME]
        .to_vec();
    let seg_of = |samples: &[f32], name: &str| -> Result<Vec<(f32, f32)>> {
        let clip = AudioClip {
            path: PathBuf::from(name),
            samples: samples.to_vec(),
            source_rate: AUDIO_RATE,
            source_channels: 1,
        };
        Ok(analyze(&clip, vad.as_ref())?.speech_segments)
    };
    let mut recordings = vec![Recording {
        source: format!("beat2-val.safetensors:{}", gt_clip.name),
        segments: seg_of(&gt_samples, &gt_clip.name)?,
        samples: gt_samples.clone(),
    }];
    let gt_segments = recordings[0].segments.clone();
    let mut wavs: Vec<PathBuf> = std::fs::read_dir(&args.beat2)
        .with_context(|| format!("reading {}", args.beat2.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("wav") && !p.with_extension("npz").exists())
        .collect();
    wavs.sort();
    for w in wavs {
        let clip = load_audio(&w)?;
        recordings.push(Recording {
            source: w.display().to_string(),
            segments: analyze(&clip, vad.as_ref())?.speech_segments,
            samples: clip.samples,
        });
    }
    // Neighbouring segment pairs of at least a second each.
    let mut pairs: Vec<(usize, usize)> = Vec::new();
    for (r, rec) in recordings.iter().enumerate() {
        for k in 0..rec.segments.len().saturating_sub(1) {
            let (a, b) = (rec.segments[k], rec.segments[k + 1]);
            if a.1 - a.0 >= 1.0 && b.1 - b.0 >= 1.0 {
                pairs.push((r, k));
            }
        }
    }
    if pairs.is_empty() {
        bail!("no pair of neighbouring speech segments in the held-out speech");
    }
    // Held-out text clips with lower-body actions.
    let mut text_clips: Vec<(String, crate::motion::dataset::ClipInfo)> = Vec::new();
    for source in ["bandai", "cmu"] {
        let name = format!("{source}-val.safetensors");
        let path = data.join(&name);
        if !path.exists() {
            continue;
        }
        let shard = Shard::load(&path)?;
        for c in shard.clips {
            if !c.mirrored && lower_body_label(&c.label) && c.frames >= 20 && !c.captions.is_empty() {
                text_clips.push((name.clone(), c));
            }
        }
    }
    if text_clips.len() < 2 {
        bail!("fewer than two held-out text clips in {}", data.display());
    }
    let mut labels: Vec<&str> = text_clips.iter().map(|(_, c)| c.label.as_str()).collect();
    labels.sort_unstable();
    labels.dedup();
    let by_label: Vec<Vec<usize>> = labels
        .iter()
        .map(|l| (0..text_clips.len()).filter(|&i| text_clips[i].1.label == *l).collect())
        .collect();
    std::fs::create_dir_all(args.out.join("audio")).with_context(|| format!("creating {}", args.out.display()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut items = Vec::new();
    for i in 0..args.items {
        let dur = (rng.random_range(args.min_secs..=args.max_secs) * 20.0).round() / 20.0;
        // Two prompts of different labels, each label equally likely (the val clips are
        // mostly turning walks), then a clip of it.
        let pick = |rng: &mut ChaCha8Rng| {
            let group = &by_label[rng.random_range(0..by_label.len())];
            group[rng.random_range(0..group.len())]
        };
        let a = pick(&mut rng);
        let b = loop {
            let b = pick(&mut rng);
            if text_clips[b].1.label != text_clips[a].1.label {
                break b;
            }
        };
        // A random duration of 2 s up to the clip's length (at most 6 s and half the item).
        let max_text = (dur / 2.0).min(6.0);
        let lens: Vec<f32> = [a, b]
            .iter()
            .map(|&c| {
                let hi = (text_clips[c].1.frames as f32 / FPS).min(max_text);
                let lo = 2.0f32.min(hi);
                (rng.random_range(lo..=hi) * 20.0).floor() / 20.0
            })
            .collect();
        let t1 = rng.random_range(0.0..=(dur - lens[0] - lens[1]).max(0.0));
        let t2 = rng.random_range(t1 + lens[0]..=(dur - lens[1]).max(t1 + lens[0]));
        let mut texts = Vec::new();
        for (k, (&c, start)) in [a, b].iter().zip([t1, t2]).enumerate() {
            let (shard, clip) = &text_clips[c];
            let frames = ((lens[k] * FPS).round() as usize).min(clip.frames);
            let start = (start * 20.0).round() / 20.0;
            texts.push(BenchText {
                prompt: clip.captions[0].clone(),
                start_secs: start,
                end_secs: ((start * FPS).round() as usize + frames).min((dur * FPS).round() as usize) as f32 / FPS,
                gt: TextGt {
                    shard: shard.clone(),
                    clip: clip.name.clone(),
                    clip_frame: (clip.frames - frames) / 2,
                    frames,
                },
            });
        }
        // Two neighbouring speech segments, each at most 45 % of the item, their gap kept
        // up to a second.
        let (r, k) = pairs[rng.random_range(0..pairs.len())];
        let rec = &recordings[r];
        let (s1, s2) = (rec.segments[k], rec.segments[k + 1]);
        let cap = 0.45 * dur;
        let frame_round = |x: f32| (x * 20.0).floor() / 20.0;
        let (l1, l2) = (frame_round((s1.1 - s1.0).min(cap)), frame_round((s2.1 - s2.0).min(cap)));
        let gap = frame_round((s2.0 - s1.1).clamp(0.0, 1.0));
        let block = l1 + gap + l2;
        let b0 = rng.random_range(0.0..=(dur - block).max(0.0));
        let b0 = (b0 * 20.0).round() / 20.0;
        let mut speech = Vec::new();
        for (n, (seg, len, at)) in [(s1, l1, b0), (s2, l2, b0 + l1 + gap)].into_iter().enumerate() {
            let a0 = (seg.0 * AUDIO_RATE as f32) as usize;
            let a1 = ((seg.0 + len) * AUDIO_RATE as f32) as usize;
            let cut = &rec.samples[a0.min(rec.samples.len())..a1.min(rec.samples.len())];
            let file = PathBuf::from("audio").join(format!("item_{i:02}_speech{}.wav", n + 1));
            write_wav16(&args.out.join(&file), cut)?;
            let at = (at * 20.0).round() / 20.0;
            speech.push(BenchSpeech {
                file,
                source: rec.source.clone(),
                source_start_secs: seg.0,
                source_end_secs: seg.0 + len,
                start_secs: at,
                end_secs: ((at + len) * 20.0).round().min(dur * 20.0) / 20.0,
            });
        }
        let mut scene = Scene::new(dur);
        scene.seed = i as u64;
        for t in &texts {
            scene.conditions.push(SceneCondition {
                kind: ConditionKind::Text {
                    prompt: t.prompt.clone(),
                },
                start_secs: t.start_secs,
                end_secs: t.end_secs,
                parts: vec![],
                cfg: None,
            });
        }
        for s in &speech {
            scene.conditions.push(SceneCondition {
                kind: ConditionKind::Audio {
                    file: s.file.clone(),
                    offset_secs: 0.0,
                    gain: 1.0,
                },
                start_secs: s.start_secs,
                end_secs: s.end_secs,
                parts: vec![],
                cfg: None,
            });
        }
        let scene_file = PathBuf::from(format!("item_{i:02}.scene.json"));
        crate::fsio::write_atomic(
            &args.out.join(&scene_file),
            serde_json::to_string_pretty(&scene)?.as_bytes(),
        )?;
        // Check it loads (audio paths resolve against the folder).
        Scene::load(&args.out.join(&scene_file)).map_err(|e| anyhow::anyhow!("{e}"))?;
        items.push(BenchItem {
            scene: scene_file,
            duration_secs: dur,
            texts,
            speech,
        });
    }
    let manifest = Manifest {
        version: 1,
        seed: args.seed,
        vad: vad_name.into(),
        data,
        gt_speech_clip: gt_clip.name.clone(),
        gt_speech_segments: gt_segments,
        items,
    };
    crate::fsio::write_atomic(
        &args.out.join("benchmark.json"),
        serde_json::to_string_pretty(&manifest)?.as_bytes(),
    )?;
    Ok(manifest)
}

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
        .filter_map(|(j, o)| beat_consistency(j, FPS, o, bc_speed, BcSettings::default()))
        .collect();
    let clips: Vec<Vec<Joints>> = c.speech.iter().map(|(j, _)| j.clone()).collect();
    Ok(Row {
        method: name.to_string(),
        r1,
        r3,
        fid,
        bc: mean(&bcs),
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
    // BC's speed floor: mean local joint speeds of the BEAT2 training motion.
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
