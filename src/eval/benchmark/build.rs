//! `moco eval build-benchmark`: the items cut from the held-out split.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{BenchItem, BenchSpeech, BenchText, Manifest, PromptGroup, TextGt};
use crate::encode::audio::{analyze, load_audio, AudioClip};
use crate::encode::vad::SileroVad;
use crate::eval::metrics::FPS;
use crate::moco::scene::{ConditionKind, Scene, SceneCondition};
use crate::motion::dataset::{Shard, AUDIO_RATE, SAMPLES_PER_FRAME};

#[derive(clap::Args, Debug, Clone)]
pub struct BuildBenchmarkArgs {
    /// Folder to write the scenes, audio and benchmark.json into.
    #[arg(long)]
    pub out: PathBuf,
    /// Items (the paper: 1000; ≥ 120 for intervals that decide).
    #[arg(long, default_value_t = 120)]
    pub items: usize,
    /// Share of prompts drawn from arm actions (wave, raise a hand…) instead of
    /// lower-body ones, 0–1.
    #[arg(long, default_value_t = 0.25)]
    pub arm_prompt_share: f32,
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
    data.clone().unwrap_or_else(crate::motion::dataset::default_shards)
}

/// A held-out recording: samples, where from, and its speech segments.
struct Recording {
    source: String,
    samples: Vec<f32>,
    segments: Vec<(f32, f32)>,
}

/// `moco eval build-benchmark`.
pub fn build_benchmark(args: &BuildBenchmarkArgs) -> Result<Manifest> {
    check_args(args)?;
    let data = shards_dir(&args.data);
    let vad = SileroVad::load(&crate::encode::vad::default_weights()).ok();
    let vad_name = if vad.is_some() { "silero (gated)" } else { "energy" };
    let (gt_clip, recordings) = held_out_speech(&data, &args.beat2, vad.as_ref())?;
    let gt_segments = recordings[0].segments.clone();
    let pairs = segment_pairs(&recordings)?;
    let pool = TextPool::load(&data)?;
    std::fs::create_dir_all(args.out.join("audio")).with_context(|| format!("creating {}", args.out.display()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut items = Vec::new();
    for i in 0..args.items {
        // The draws come in this order (duration, texts, speech), as the benchmarks
        // already built drew them.
        let dur = (rng.random_range(args.min_secs..=args.max_secs) * 20.0).round() / 20.0;
        let texts = pool.draw_texts(&mut rng, dur, args.arm_prompt_share);
        let speech = draw_speech(&mut rng, &recordings, &pairs, dur, i, &args.out)?;
        let scene_file = write_scene(&args.out, i, dur, &texts, &speech)?;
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

fn check_args(args: &BuildBenchmarkArgs) -> Result<()> {
    if args.items == 0 || !(args.min_secs >= 4.0 && args.max_secs >= args.min_secs) {
        bail!("--items must be at least 1 and 4 ≤ --min-secs ≤ --max-secs");
    }
    if args.items > crate::limits::MAX_BENCHMARK_ITEMS {
        bail!("--items {} is above {}", args.items, crate::limits::MAX_BENCHMARK_ITEMS);
    }
    if !(0.0..=1.0).contains(&args.arm_prompt_share) {
        bail!("--arm-prompt-share must be between 0 and 1");
    }
    Ok(())
}

/// Held-out speech: BEAT2's val segment (shard), first, then the recordings of `beat2`
/// without motion, each with its speech segments. Returns the val clip too.
fn held_out_speech(
    data: &Path,
    beat2: &Path,
    vad: Option<&SileroVad>,
) -> Result<(crate::motion::dataset::ClipInfo, Vec<Recording>)> {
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
    let gt_audio = AudioClip {
        path: PathBuf::from(&gt_clip.name),
        samples: gt_samples.clone(),
        source_rate: AUDIO_RATE,
        source_channels: 1,
    };
    let mut recordings = vec![Recording {
        source: format!("beat2-val.safetensors:{}", gt_clip.name),
        segments: analyze(&gt_audio, vad)?.speech_segments,
        samples: gt_samples,
    }];
    let mut wavs: Vec<PathBuf> = std::fs::read_dir(beat2)
        .with_context(|| format!("reading {}", beat2.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("wav") && !p.with_extension("npz").exists())
        .collect();
    wavs.sort();
    for w in wavs {
        let clip = load_audio(&w)?;
        recordings.push(Recording {
            source: w.display().to_string(),
            segments: analyze(&clip, vad)?.speech_segments,
            samples: clip.samples,
        });
    }
    Ok((gt_clip, recordings))
}

/// Neighbouring segment pairs of at least a second each: (recording, first segment).
fn segment_pairs(recordings: &[Recording]) -> Result<Vec<(usize, usize)>> {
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
    Ok(pairs)
}

/// Held-out text clips with a lower-body or an arm action, grouped by label.
struct TextPool {
    /// (shard file, clip).
    clips: Vec<(String, crate::motion::dataset::ClipInfo)>,
    /// Per label (sorted), its clips.
    by_label: Vec<Vec<usize>>,
    /// Label indices per side: arms, and lower-body (locomotion, jump/kick/bow).
    arm_labels: Vec<usize>,
    lower_labels: Vec<usize>,
}

impl TextPool {
    fn load(data: &Path) -> Result<TextPool> {
        let mut clips: Vec<(String, crate::motion::dataset::ClipInfo)> = Vec::new();
        for source in ["bandai", "cmu"] {
            let name = format!("{source}-val.safetensors");
            let path = data.join(&name);
            if !path.exists() {
                continue;
            }
            let shard = Shard::load(&path)?;
            for c in shard.clips {
                if !c.mirrored && PromptGroup::of_label(&c.label).is_some() && c.frames >= 20 && !c.captions.is_empty()
                {
                    clips.push((name.clone(), c));
                }
            }
        }
        if clips.len() < 2 {
            bail!("fewer than two held-out text clips in {}", data.display());
        }
        let mut labels: Vec<&str> = clips.iter().map(|(_, c)| c.label.as_str()).collect();
        labels.sort_unstable();
        labels.dedup();
        let by_label: Vec<Vec<usize>> = labels
            .iter()
            .map(|l| (0..clips.len()).filter(|&i| clips[i].1.label == *l).collect())
            .collect();
        let group_of = |l: &str| PromptGroup::of_label(l).unwrap_or(PromptGroup::Locomotion);
        let (arm_labels, lower_labels): (Vec<usize>, Vec<usize>) =
            (0..labels.len()).partition(|&l| group_of(labels[l]) == PromptGroup::Arms);
        if lower_labels.len() < 2 {
            bail!(
                "fewer than two lower-body labels among the held-out text clips in {}",
                data.display()
            );
        }
        Ok(TextPool {
            clips,
            by_label,
            arm_labels,
            lower_labels,
        })
    }

    /// A clip: arms with `arm_share`, else lower body; each label of the side equally
    /// likely (the val clips are mostly turning walks), then a clip of it.
    fn pick(&self, rng: &mut ChaCha8Rng, arm_share: f32) -> usize {
        let arms = !self.arm_labels.is_empty() && rng.random_range(0.0f32..1.0) < arm_share;
        let side = if arms { &self.arm_labels } else { &self.lower_labels };
        let group = &self.by_label[side[rng.random_range(0..side.len())]];
        group[rng.random_range(0..group.len())]
    }

    /// Two prompts of different labels for an item of `dur` seconds, each placed at random.
    fn draw_texts(&self, rng: &mut ChaCha8Rng, dur: f32, arm_share: f32) -> Vec<BenchText> {
        let a = self.pick(rng, arm_share);
        let b = loop {
            let b = self.pick(rng, arm_share);
            if self.clips[b].1.label != self.clips[a].1.label {
                break b;
            }
        };
        // A random duration of 2 s up to the clip's length (at most 6 s and half the item).
        let max_text = (dur / 2.0).min(6.0);
        let lens: Vec<f32> = [a, b]
            .iter()
            .map(|&c| {
                let hi = (self.clips[c].1.frames as f32 / FPS).min(max_text);
                let lo = 2.0f32.min(hi);
                (rng.random_range(lo..=hi) * 20.0).floor() / 20.0
            })
            .collect();
        let t1 = rng.random_range(0.0..=(dur - lens[0] - lens[1]).max(0.0));
        let t2 = rng.random_range(t1 + lens[0]..=(dur - lens[1]).max(t1 + lens[0]));
        let mut texts = Vec::new();
        for (k, (&c, start)) in [a, b].iter().zip([t1, t2]).enumerate() {
            let (shard, clip) = &self.clips[c];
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
                group: PromptGroup::of_label(&clip.label),
            });
        }
        texts
    }
}

/// Two neighbouring speech segments for item `i` of `dur` seconds, each at most 45 % of
/// the item, their gap kept up to a second; their cuts written under `out`/audio.
fn draw_speech(
    rng: &mut ChaCha8Rng,
    recordings: &[Recording],
    pairs: &[(usize, usize)],
    dur: f32,
    i: usize,
    out: &Path,
) -> Result<Vec<BenchSpeech>> {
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
        let file = PathBuf::from("audio").join(format!("item_{i:03}_speech{}.wav", n + 1));
        write_wav16(&out.join(&file), cut)?;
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
    Ok(speech)
}

/// Item `i`'s scene (its texts, then its speech) written under `out` and loaded back to
/// check it (audio paths resolve against the folder); its file name.
fn write_scene(out: &Path, i: usize, dur: f32, texts: &[BenchText], speech: &[BenchSpeech]) -> Result<PathBuf> {
    let mut scene = Scene::new(dur);
    scene.seed = i as u64;
    for t in texts {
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
    for s in speech {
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
    let scene_file = PathBuf::from(format!("item_{i:03}.scene.json"));
    crate::fsio::write_atomic(&out.join(&scene_file), serde_json::to_string_pretty(&scene)?.as_bytes())?;
    Scene::load(&out.join(&scene_file)).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(scene_file)
}
