//! `moco eval --benchmark`: MOCO and the baselines generated on every item and scored
//! (the paper's Table 1).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use super::score::{self, method_stats, MethodStats, Scored, TextTag, Unit};
use super::{BenchItem, Manifest, PromptGroup};
use crate::encode::audio::{analyze, load_audio, AudioClip, AudioFeatures};
use crate::encode::vad::SileroVad;
use crate::eval::bootstrap::{resample_indices, DEFAULT_RESAMPLES};
use crate::eval::metrics::{
    foot_skating_ratio, grounded_share, jitter, joints_of, local_joints_of, max_transition_distance, mean_joint_speed,
    rest_foot_heights, Joints, FPS,
};
use crate::eval::table::{markdown_table, Row};
use crate::moco::sampler::{generate, Models};
use crate::moco::scene::{Sampler, Scene, Variant};
use crate::model::evaluator::{r_precision_hits, CaptionSet, Evaluator};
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
    /// Override the scenes' pull of the motion library's captures (0: the model alone).
    #[arg(long)]
    pub retrieval: Option<f32>,
    /// Seeds per item (each scene's seed, then + 1 000 003 per further seed); an
    /// item's intervals over all its seeds form one bootstrap unit.
    #[arg(long, default_value_t = 1)]
    pub seeds: usize,
    /// Bootstrap resamples of the items per statistic (FID: at most 200).
    #[arg(long, default_value_t = DEFAULT_RESAMPLES)]
    pub resamples: usize,
    /// Keep every generated take's body features here (raw little-endian f32) and reuse
    /// those already there, so changed metrics can be re-scored without regenerating.
    /// One folder per steps / sampler / models: the file names do not record them.
    #[arg(long)]
    pub takes: Option<PathBuf>,
}

/// A kept take (`--takes`): `frames × BODY_DIM` floats, or `None` if absent or of
/// another length.
fn read_take(path: &Path, frames: usize) -> Option<Vec<f32>> {
    let bytes = std::fs::read(path).ok()?;
    (bytes.len() == frames * BODY_DIM * 4).then(|| {
        bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    })
}

/// The seed of an item's `k`-th sample.
fn seed_of(scene_seed: u64, k: usize) -> u64 {
    scene_seed.wrapping_add(1_000_003 * k as u64)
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

/// The statistics' inputs shared by every method: the evaluator, the caption pool, the
/// FID reference and the old BC's speed floor.
struct Scorer<'a> {
    eval: &'a Evaluator,
    pool_embs: Vec<Vec<f32>>,
    captions: CaptionSet,
    reference: Vec<Vec<f32>>,
    bc_speed: [f32; 24],
    /// Each item prompt's place in the caption pool.
    prompt_pos: HashMap<String, usize>,
    /// Captions in the pool.
    pool_len: usize,
}

/// Every caption the scorer embeds: the val clips' (each clip's ids into `captions`, and
/// its centre crop for the FID reference), then the items' prompts not among them.
struct Captions {
    captions: Vec<String>,
    index: HashMap<String, usize>,
    clip_caps: Vec<Vec<usize>>,
    reference_crops: Vec<Vec<f32>>,
}

impl Captions {
    fn gather(shards: &HashMap<String, Shard>, items: &[&BenchItem], max_frames: usize) -> Captions {
        let mut captions: Vec<String> = Vec::new();
        let mut index: HashMap<String, usize> = HashMap::new();
        let mut clip_caps: Vec<Vec<usize>> = Vec::new();
        let mut reference_crops: Vec<Vec<f32>> = Vec::new();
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
        for it in items {
            for t in &it.texts {
                if !index.contains_key(&t.prompt) {
                    index.insert(t.prompt.clone(), captions.len());
                    captions.push(t.prompt.clone());
                }
            }
        }
        Captions {
            captions,
            index,
            clip_caps,
            reference_crops,
        }
    }
}

impl<'a> Scorer<'a> {
    /// Embeds the captions, the pool (captions[0] of every val clip, so retrieval
    /// competes against real labels, and every prompt) and the FID reference; reads the
    /// old BC's speed floor from the BEAT2 training motion.
    fn new(
        eval: &'a Evaluator,
        text_enc: &crate::encode::text::TextEncoder,
        caps: &Captions,
        items: &[&BenchItem],
        shards: &HashMap<String, Shard>,
        data: &Path,
    ) -> Result<Scorer<'a>> {
        let refs: Vec<&str> = caps.captions.iter().map(String::as_str).collect();
        let sentence = text_enc.embed_batch(&refs)?;
        let mut pool: Vec<usize> = caps.clip_caps.iter().map(|c| c[0]).collect();
        for it in items {
            for t in &it.texts {
                pool.push(caps.index[&t.prompt]);
            }
        }
        pool.sort_unstable();
        pool.dedup();
        let pool_pos: HashMap<usize, usize> = pool.iter().enumerate().map(|(i, &c)| (c, i)).collect();
        let pool_sentence: Vec<Vec<f32>> = pool.iter().map(|&c| sentence[c].clone()).collect();
        let pool_embs = eval.embed_texts(&pool_sentence)?;
        let pool_set = CaptionSet::new(
            pool.iter().map(|&c| caps.captions[c].clone()).collect(),
            pool_sentence,
            &caps
                .clip_caps
                .iter()
                .map(|ids| ids.iter().filter_map(|i| pool_pos.get(i).copied()).collect())
                .collect::<Vec<Vec<usize>>>(),
            eval.net.config.duplicate_threshold,
        );
        let ref_slices: Vec<&[f32]> = caps.reference_crops.iter().map(|v| v.as_slice()).collect();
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
            None => bail!("beat2-train shard missing in {}", data.display()),
        };
        let prompt_pos = items
            .iter()
            .flat_map(|it| it.texts.iter())
            .map(|t| (t.prompt.clone(), pool_pos[&caps.index[&t.prompt]]))
            .collect();
        Ok(Scorer {
            eval,
            pool_embs,
            captions: pool_set,
            reference,
            bc_speed,
            prompt_pos,
            pool_len: pool.len(),
        })
    }

    /// Embeds every unit's text crops and scores retrieval (the same seeded distractor
    /// pools for every method: queries come in the same order) and the speech side.
    fn score(&self, units: &[Unit]) -> Result<Vec<Scored>> {
        let crops: Vec<&[f32]> = units
            .iter()
            .flat_map(|u| u.text_crops.iter().map(|v| v.as_slice()))
            .collect();
        let gt: Vec<usize> = units.iter().flat_map(|u| u.text_caption.iter().copied()).collect();
        let embs = self.eval.embed_motions(&crops)?;
        let hits = r_precision_hits(
            &embs,
            &gt,
            &self.pool_embs,
            &|x, y| self.captions.duplicate(x, y),
            32,
            11,
        );
        let mut k = 0;
        let mut out = Vec::with_capacity(units.len());
        for u in units {
            let mut s = Scored::speech_of(u, &self.bc_speed);
            for tag in &u.text_tags {
                s.embs.push(embs[k].clone());
                if let Some((a, b)) = hits[k] {
                    s.top1.push(a as u8 as f64);
                    s.top3.push(b as u8 as f64);
                    s.tags.push(*tag);
                }
                k += 1;
            }
            out.push(s);
        }
        Ok(out)
    }
}

/// Onsets and energy envelope of an audio cut (seconds / 20 fps frames from its start).
fn audio_of(path: &Path, vad: Option<&SileroVad>) -> Result<AudioFeatures> {
    let clip = load_audio(path)?;
    Ok(analyze(&clip, vad)?)
}

/// The tag of each text interval of an item: its prompt group (the manifest's, else
/// the ground-truth clip's label) and whether speech covers at least half of it.
fn text_tags(it: &BenchItem, shards: &HashMap<String, Shard>) -> Vec<TextTag> {
    it.texts
        .iter()
        .map(|t| {
            let group = t
                .group
                .or_else(|| {
                    let clip = shards.get(&t.gt.shard)?.clips.iter().find(|c| c.name == t.gt.clip)?;
                    PromptGroup::of_label(&clip.label)
                })
                .unwrap_or(PromptGroup::Locomotion);
            let covered: f32 = it
                .speech
                .iter()
                .map(|s| (t.end_secs.min(s.end_secs) - t.start_secs.max(s.start_secs)).max(0.0))
                .sum();
            TextTag {
                group,
                with_speech: covered >= 0.5 * (t.end_secs - t.start_secs),
            }
        })
        .collect()
}

/// A variant's file-name key for `--takes`.
fn variant_key(variant: Variant) -> &'static str {
    match variant {
        Variant::Moco => "moco",
        Variant::TextOnly => "text-only",
        Variant::AudioOnly => "audio-only",
        Variant::WeightedAverage => "weighted-average",
        Variant::CombineLast => "combine-last",
    }
}

fn variant_name(variant: Variant) -> &'static str {
    match variant {
        Variant::Moco => "MOCO",
        Variant::TextOnly => "Text-only",
        Variant::AudioOnly => "Audio-only",
        Variant::WeightedAverage => "Weighted average",
        Variant::CombineLast => "Combine only at the last step",
    }
}

/// ±0.25 s: half the 0.5 s transition on each side of a seam.
const MTD_WINDOW_FRAMES: usize = 5;

/// `moco eval --benchmark DIR`: generates every item with every variant and scores
/// them, with ground-truth rows; writes PREFIX.json and PREFIX.md and returns the JSON.
pub fn run_benchmark(args: &RunBenchmarkArgs, dir: &Path) -> Result<Value> {
    let started = Instant::now();
    let manifest = load_manifest(dir)?;
    let items: Vec<&BenchItem> = manifest.items.iter().take(args.limit.unwrap_or(usize::MAX)).collect();
    check_args(args)?;
    let ev_dir = args
        .evaluator
        .clone()
        .unwrap_or_else(|| crate::resources::models_dir().join("evaluator"));
    let eval = Evaluator::load(&ev_dir)?;
    let models = Models::load(&args.models.clone().unwrap_or_else(crate::resources::models_dir));
    models.check_shared_stats()?;
    let model_steps = model_trained_steps(&models, args.sampler, args.steps);
    let text_enc = models
        .text
        .as_ref()
        .map_err(|e| anyhow::anyhow!("the text encoder cannot be loaded: {e}"))?;
    let shards = load_val_shards(&manifest.data)?;
    let caps = Captions::gather(&shards, &items, eval.net.config.max_frames);
    let scorer = Scorer::new(&eval, text_enc, &caps, &items, &shards, &manifest.data)?;
    let vad = models.vad.as_ref();
    // Onsets and envelopes of every speech cut, once.
    let mut cuts: HashMap<PathBuf, AudioFeatures> = HashMap::new();
    for it in &items {
        for s in &it.speech {
            cuts.insert(s.file.clone(), audio_of(&dir.join(&s.file), vad)?);
        }
    }
    let tags: Vec<Vec<TextTag>> = items.iter().map(|it| text_tags(it, &shards)).collect();
    let run = Run {
        args,
        dir,
        items,
        tags,
        models: &models,
        scorer,
        cuts,
        rest_feet: rest_foot_heights(&crate::body::Skeleton::rest()),
        cancel: AtomicBool::new(false),
    };
    let gt_text = run.ground_truth_text(&shards, &manifest.data)?;
    let gt_speech = run.ground_truth_speech(&shards, &manifest)?;
    let scorer = &run.scorer;
    // Resamples of the items (shared by every method: paired) and of the speaker's segments.
    let item_resamples = resample_indices(run.items.len(), args.resamples, manifest.seed ^ 0xb007);
    let seg_resamples = resample_indices(gt_speech.len(), args.resamples, manifest.seed ^ 0x5eed);
    let gt_text_scored = scorer.score(&gt_text)?;
    let gt_speech_scored = scorer.score(&gt_speech)?;
    let gt_text_stats = method_stats(&gt_text_scored, &item_resamples, &scorer.reference);
    let mut rows: Vec<Row> = vec![
        score::row_of("Ground truth (held-out text clips)", &gt_text_stats, 0.0, 0.0, 0),
        score::row_of(
            "Ground truth (held-out BEAT2 speech)",
            &method_stats(&gt_speech_scored, &seg_resamples, &scorer.reference),
            0.0,
            0.0,
            0,
        ),
    ];
    let gt_groups = score::group_cells(&gt_text_stats);

    // Each variant, each item, each seed: one unit per item.
    let mut done: Vec<(String, MethodStats, Vec<f64>)> = Vec::new();
    let mut meta = run.meta(&manifest, gt_speech.len(), model_steps, &ev_dir, &eval);
    crate::eval::record::stamp(&mut meta);
    let prefix = args.out.clone().unwrap_or_else(|| dir.join("table1"));
    for &variant in &args.variants {
        let generated = run.variant_units(variant)?;
        let name = variant_name(variant);
        let scored = scorer.score(&generated.units)?;
        let stats = method_stats(&scored, &item_resamples, &scorer.reference);
        let row = score::row_of(
            name,
            &stats,
            generated.wall_secs,
            generated.motion_secs,
            run.items.len(),
        );
        eprintln!("{}", serde_json::to_string(&row)?);
        rows.push(row);
        done.push((name.to_string(), stats, generated.item_secs));
        // Written after every variant, so a long run leaves its finished rows behind.
        meta["total_wall_secs"] = json!(started.elapsed().as_secs_f64());
        write_outputs(&prefix, &meta, &rows, &done, &gt_groups)?;
    }
    if args.variants.is_empty() {
        meta["total_wall_secs"] = json!(started.elapsed().as_secs_f64());
        write_outputs(&prefix, &meta, &rows, &done, &gt_groups)?;
    }
    let json_path = prefix.with_extension("json");
    let text = std::fs::read_to_string(&json_path).with_context(|| format!("reading back {}", json_path.display()))?;
    Ok(serde_json::from_str(&text)?)
}

fn load_manifest(dir: &Path) -> Result<Manifest> {
    let mpath = dir.join("benchmark.json");
    let manifest: Manifest = serde_json::from_str(&std::fs::read_to_string(&mpath).with_context(|| {
        format!(
            "{}: run `moco eval build-benchmark --out {}` first",
            mpath.display(),
            dir.display()
        )
    })?)
    .with_context(|| format!("{}: not a benchmark manifest", mpath.display()))?;
    Ok(manifest)
}

fn check_args(args: &RunBenchmarkArgs) -> Result<()> {
    if args.seeds == 0 || args.seeds > crate::limits::MAX_BENCHMARK_SEEDS {
        bail!(
            "--seeds {} is outside 1–{}",
            args.seeds,
            crate::limits::MAX_BENCHMARK_SEEDS
        );
    }
    if args.resamples < 10 || args.resamples > crate::limits::MAX_BOOTSTRAP_RESAMPLES {
        bail!(
            "--resamples {} is outside 10–{}",
            args.resamples,
            crate::limits::MAX_BOOTSTRAP_RESAMPLES
        );
    }
    Ok(())
}

/// The steps of the weights actually sampled with (T2M may be training meanwhile;
/// few-step scenes may run the distilled students).
fn model_trained_steps(models: &Models, sampler: Sampler, steps: usize) -> serde_json::Map<String, Value> {
    [
        ("t2m", models.t2m_for(sampler, steps)),
        ("s2g", models.s2g_for(sampler, steps)),
        ("t2v", &models.t2v),
        ("s2d", models.s2d_for(sampler, steps)),
    ]
    .iter()
    .map(|(n, c)| {
        let v = c.get().map_or(Value::Null, |c| match c.meta.distilled {
            Some(_) => json!(format!("{} (student {n}_fast)", c.meta.trained_steps)),
            None => json!(c.meta.trained_steps),
        });
        (n.to_string(), v)
    })
    .collect()
}

/// Val shards: ground-truth clips, the caption pool and the real reference set.
fn load_val_shards(data: &Path) -> Result<HashMap<String, Shard>> {
    let mut shards: HashMap<String, Shard> = HashMap::new();
    for s in [
        "bandai-val.safetensors",
        "cmu-val.safetensors",
        "beat2-val.safetensors",
        "beat2-train.safetensors",
    ] {
        let p = data.join(s);
        if p.exists() {
            shards.insert(s.to_string(), Shard::load(&p)?);
        }
    }
    Ok(shards)
}

/// The frames where an item's intervals start or end, inside its `frames`.
fn seams_of(it: &BenchItem, frames: usize) -> Vec<usize> {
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
}

/// The motion metrics of `world` / `local` joints with seams at `seams`, added to `u`.
fn add_motion_metrics(u: &mut Unit, local: &[Joints], world: &[Joints], seams: &[usize], rest_feet: [f32; 4]) {
    u.mtd.extend(max_transition_distance(local, seams, MTD_WINDOW_FRAMES));
    u.skate.extend(foot_skating_ratio(world, FPS));
    u.grounded.extend(grounded_share(world, rest_feet));
    u.jitter.extend(jitter(world, FPS));
}

/// One variant's samples of every item: a unit per item, and the time it took.
struct VariantUnits {
    units: Vec<Unit>,
    /// Seconds spent generating, and seconds of motion generated (takes read back count
    /// in neither).
    wall_secs: f64,
    motion_secs: f64,
    /// Wall seconds per item, takes read back included.
    item_secs: Vec<f64>,
}

/// What every stage of a benchmark run reads: its flags, items and their tags, the
/// models, the scorer and the speech cuts' features.
struct Run<'a> {
    args: &'a RunBenchmarkArgs,
    dir: &'a Path,
    items: Vec<&'a BenchItem>,
    tags: Vec<Vec<TextTag>>,
    models: &'a Models,
    scorer: Scorer<'a>,
    cuts: HashMap<PathBuf, AudioFeatures>,
    rest_feet: [f32; 4],
    cancel: AtomicBool,
}

impl Run<'_> {
    /// Ground truth: one unit per item (its two prompts' clips).
    fn ground_truth_text(&self, shards: &HashMap<String, Shard>, data: &Path) -> Result<Vec<Unit>> {
        let mut gt_text: Vec<Unit> = Vec::new();
        for (it, tags) in self.items.iter().zip(&self.tags) {
            let mut u = Unit::default();
            for (t, tag) in it.texts.iter().zip(tags) {
                let shard = shards
                    .get(&t.gt.shard)
                    .with_context(|| format!("{} is not in {}", t.gt.shard, data.display()))?;
                let clip = shard
                    .clips
                    .iter()
                    .find(|c| c.name == t.gt.clip)
                    .with_context(|| format!("clip {} is not in {}", t.gt.clip, t.gt.shard))?;
                let a = clip.frame_offset + t.gt.clip_frame;
                let body = frames_of(&shard.body, a, a + t.gt.frames);
                let world = joints_of(&body);
                let local = local_joints_of(&body);
                u.text_crops.push(body);
                u.text_caption.push(self.scorer.prompt_pos[&t.prompt]);
                u.text_tags.push(*tag);
                // A real clip has no seams; its middle stands in for one.
                add_motion_metrics(&mut u, &local, &world, &[local.len() / 2], self.rest_feet);
            }
            gt_text.push(u);
        }
        Ok(gt_text)
    }

    /// The held-out speaker: one unit per VAD segment.
    fn ground_truth_speech(&self, shards: &HashMap<String, Shard>, manifest: &Manifest) -> Result<Vec<Unit>> {
        let mut gt_speech: Vec<Unit> = Vec::new();
        let Some(s) = shards.get("beat2-val.safetensors") else {
            return Ok(gt_speech);
        };
        let (Some(c), Some(audio)) = (
            s.clips.iter().find(|c| c.name == manifest.gt_speech_clip),
            s.audio.as_ref(),
        ) else {
            return Ok(gt_speech);
        };
        let body = frames_of(&s.body, c.frame_offset, c.frame_offset + c.frames);
        let local = local_joints_of(&body);
        let world = joints_of(&body);
        for &(a, b) in &manifest.gt_speech_segments {
            let (fa, fb) = span(a, b, c.frames);
            let samples =
                audio[(c.frame_offset + fa) * SAMPLES_PER_FRAME..(c.frame_offset + fb) * SAMPLES_PER_FRAME].to_vec();
            let clip = AudioClip {
                path: PathBuf::from(&manifest.gt_speech_clip),
                samples,
                source_rate: AUDIO_RATE,
                source_channels: 1,
            };
            let f = analyze(&clip, self.models.vad.as_ref())?;
            let seg_local = local[fa..fb].to_vec();
            let seg_world = &world[fa..fb];
            let mut u = Unit::default();
            add_motion_metrics(&mut u, &seg_local, seg_world, &[seg_local.len() / 2], self.rest_feet);
            u.speech.push((seg_local, f.onsets_secs, f.energy_db));
            gt_speech.push(u);
        }
        Ok(gt_speech)
    }

    /// The run's record: what was scored, how, with which models.
    fn meta(
        &self,
        manifest: &Manifest,
        speaker_segments: usize,
        model_steps: serde_json::Map<String, Value>,
        ev_dir: &Path,
        eval: &Evaluator,
    ) -> Value {
        let (args, items, tags) = (self.args, &self.items, &self.tags);
        let speech_secs: f32 = items
            .iter()
            .flat_map(|i| i.speech.iter())
            .map(|s| s.end_secs - s.start_secs)
            .sum();
        json!({
            "eval": "benchmark (paper Table 1)",
            "benchmark": crate::eval::record::recorded_path(self.dir),
            "items": items.len(),
            "seeds": args.seeds,
            "text_intervals": items.iter().map(|i| i.texts.len()).sum::<usize>(),
            "text_intervals_with_speech": tags.iter().flatten().filter(|t| t.with_speech).count(),
            "text_intervals_per_group": PromptGroup::ALL.iter().map(|g| (g.name().to_string(), json!(tags.iter().flatten().filter(|t| t.group == *g).count()))).collect::<serde_json::Map<String, Value>>(),
            "speech_intervals": items.iter().map(|i| i.speech.len()).sum::<usize>(),
            "speaker_segments": speaker_segments,
            "speech_secs": speech_secs,
            "motion_secs_per_variant": items.iter().map(|i| i.duration_secs as f64).sum::<f64>() * args.seeds as f64,
            "steps": args.steps,
            "sampler": args.sampler.name(),
            "smoothing_hz": args.smoothing_hz.map_or_else(|| "each scene's (default: the sampler's, full 6, dpmpp 4)".to_string(), |hz| hz.to_string()),
            "foot_cleanup": !args.no_foot_cleanup,
            "retrieval": args.retrieval.map_or_else(|| "each scene's (default 1)".to_string(), |r| r.to_string()),
            "vad": manifest.vad,
            "model_trained_steps": model_steps,
            "evaluator": {
                "dir": crate::eval::record::recorded_path(ev_dir),
                "trained_steps": eval.meta.trained_steps,
                "val_r1": eval.meta.val_r1,
                "val_r3": eval.meta.val_r3,
                "val_queries": eval.meta.val_queries,
            },
            "caption_pool": self.scorer.pool_len,
            "fid_reference_clips": self.scorer.reference.len(),
            "bootstrap": {
                "unit": "benchmark item (its text and speech intervals over all seeds); ground-truth speech: VAD segment",
                "resamples": args.resamples,
                "fid_resamples": args.resamples.min(score::FID_RESAMPLES),
                "level": crate::eval::bootstrap::LEVEL,
                "interval": "percentile",
            },
            "threads": candle_core::utils::get_num_threads(),
        })
    }

    /// Every item with `variant`, every seed: one unit per item.
    fn variant_units(&self, variant: Variant) -> Result<VariantUnits> {
        let mut out = VariantUnits {
            units: Vec::with_capacity(self.items.len()),
            wall_secs: 0.0,
            motion_secs: 0.0,
            item_secs: Vec::with_capacity(self.items.len()),
        };
        for (it, tags) in self.items.iter().zip(&self.tags) {
            let mut u = Unit::default();
            let t_item = Instant::now();
            for k in 0..self.args.seeds {
                let (body, frames) = self.sample(it, variant, k, &mut out)?;
                let local = local_joints_of(&body);
                let world = joints_of(&body);
                for (t, tag) in it.texts.iter().zip(tags) {
                    let (a, b) = span(t.start_secs, t.end_secs, frames);
                    u.text_crops.push(frames_of(&body, a, b));
                    u.text_caption.push(self.scorer.prompt_pos[&t.prompt]);
                    u.text_tags.push(*tag);
                }
                for s in &it.speech {
                    let (a, b) = span(s.start_secs, s.end_secs, frames);
                    let f = &self.cuts[&s.file];
                    u.speech
                        .push((local[a..b].to_vec(), f.onsets_secs.clone(), f.energy_db.clone()));
                }
                add_motion_metrics(&mut u, &local, &world, &seams_of(it, frames), self.rest_feet);
            }
            out.item_secs.push(t_item.elapsed().as_secs_f64());
            out.units.push(u);
        }
        Ok(out)
    }

    /// Item `it`'s scene as the flags override it, with `variant` and its `k`-th seed.
    fn scene_of(&self, it: &BenchItem, variant: Variant, k: usize) -> Result<Scene> {
        let args = self.args;
        let mut scene = Scene::load(&self.dir.join(&it.scene)).map_err(|e| anyhow::anyhow!("{e}"))?;
        scene.steps = args.steps;
        scene.sampler = args.sampler;
        scene.variant = variant;
        scene.seed = seed_of(scene.seed, k);
        if let Some(hz) = args.smoothing_hz {
            scene.smoothing_hz = Some(hz);
            scene.validate().map_err(|e| anyhow::anyhow!("--smoothing-hz: {e}"))?;
        }
        if args.no_foot_cleanup {
            scene.foot_cleanup = false;
        }
        if let Some(r) = args.retrieval {
            scene.retrieval = r;
            scene.validate().map_err(|e| anyhow::anyhow!("--retrieval: {e}"))?;
        }
        Ok(scene)
    }

    /// The body features of item `it`'s `k`-th sample with `variant` and its frame count:
    /// read back from `--takes`, else generated (timed into `timing`) and kept there.
    fn sample(
        &self,
        it: &BenchItem,
        variant: Variant,
        k: usize,
        timing: &mut VariantUnits,
    ) -> Result<(Vec<f32>, usize)> {
        let scene = self.scene_of(it, variant, k)?;
        let frames = scene.frames();
        let take = self.args.takes.as_ref().map(|d| {
            let stem = it
                .scene
                .file_stem()
                .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
            d.join(format!("{}_{stem}_seed{k}.f32", variant_key(variant)))
        });
        if let Some(b) = take.as_ref().and_then(|p| read_take(p, frames)) {
            return Ok((b, frames));
        }
        let t0 = Instant::now();
        let g = generate(&scene, self.models, &mut |_, _| {}, &self.cancel)
            .map_err(|e| anyhow::anyhow!("{}: {e}", it.scene.display()))?;
        timing.wall_secs += t0.elapsed().as_secs_f64();
        timing.motion_secs += frames as f64 / FPS as f64;
        if let Some(p) = &take {
            if let Some(parent) = p.parent() {
                std::fs::create_dir_all(parent).with_context(|| format!("--takes: creating {}", parent.display()))?;
            }
            let bytes: Vec<u8> = g.body.iter().flat_map(|x| x.to_le_bytes()).collect();
            crate::fsio::write_atomic(p, &bytes).with_context(|| format!("--takes: writing {}", p.display()))?;
        }
        Ok((g.body, frames))
    }
}

/// PREFIX.json and PREFIX.md: the rows, MOCO − every other variant paired, and R1/R3 by
/// prompt group.
fn write_outputs(
    prefix: &Path,
    meta: &Value,
    rows: &[Row],
    done: &[(String, MethodStats, Vec<f64>)],
    gt_groups: &[score::GroupCell],
) -> Result<()> {
    let moco = done.iter().find(|(n, _, _)| n == "MOCO");
    let paired: Vec<score::Paired> = match moco {
        Some((mn, ms, _)) => done
            .iter()
            .filter(|(n, _, _)| n != mn)
            .map(|(n, s, _)| score::paired(mn, ms, n, s))
            .collect(),
        None => Vec::new(),
    };
    let mut groups: Vec<(String, Vec<score::GroupCell>)> =
        vec![("Ground truth (held-out text clips)".to_string(), gt_groups.to_vec())];
    groups.extend(done.iter().map(|(n, s, _)| (n.clone(), score::group_cells(s))));
    let item_secs: serde_json::Map<String, Value> = done.iter().map(|(n, _, t)| (n.clone(), json!(t))).collect();
    let out = json!({
        "meta": meta,
        "rows": rows,
        "paired": paired,
        "by_prompt_group": groups.iter().map(|(n, c)| json!({ "method": n, "cells": c })).collect::<Vec<_>>(),
        "secs_per_item": item_secs,
    });
    if let Some(parent) = prefix.parent() {
        if !parent.as_os_str().is_empty() {
            std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
        }
    }
    let json_path = prefix.with_extension("json");
    crate::fsio::write_atomic(&json_path, serde_json::to_string_pretty(&out)?.as_bytes())
        .with_context(|| format!("writing {}", json_path.display()))?;
    let md_path = prefix.with_extension("md");
    crate::fsio::write_atomic(&md_path, markdown_table(rows, meta, &paired, &groups).as_bytes())
        .with_context(|| format!("writing {}", md_path.display()))?;
    Ok(())
}
