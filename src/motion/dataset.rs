//! `moco dataset build`: the shared archives → training shards (safetensors).
//!
//! Each shard holds the frames of whole clips at 20 fps (body features, details where
//! the source has them, the root trajectory, audio for speech clips) and a window index
//! into them, so training can crop windows without storing overlapping copies. Clips
//! are split into train/validation by clip name, never by window; the single BEAT2
//! speech clip is split by time into two non-overlapping segments.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};

use super::features::{encode_body, encode_details, BODY_DIM, DETAIL_DIM, FEATURE_FPS, FEATURE_LAYOUT_VERSION};
use super::stats::{f32_bytes, FeatureStats, StatsAccumulator};
use super::{Motion, MotionError};
use crate::body::rotation::wrap_angle;
use crate::body::Skeleton;

/// Audio sample rate stored with speech clips.
pub const AUDIO_RATE: u32 = 16_000;
/// Audio samples per motion frame.
pub const SAMPLES_PER_FRAME: usize = (AUDIO_RATE as f32 / FEATURE_FPS) as usize;

#[derive(clap::Args, Debug, Clone)]
pub struct BuildArgs {
    /// The shared data folder (with bandai/, cmu/, beat2/).
    #[arg(long, default_value = "../shared/data")]
    pub data: PathBuf,
    /// Where the archives are unpacked (default: ~/.cache/moco-studio).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Output folder for the shards (default: CACHE/shards).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Longest training window, in frames at 20 fps.
    #[arg(long, default_value_t = 120)]
    pub window_frames: usize,
    /// Step between windows of clips longer than a window.
    #[arg(long, default_value_t = 40)]
    pub stride_frames: usize,
    /// Shortest clip kept, in frames.
    #[arg(long, default_value_t = 20)]
    pub min_frames: usize,
    /// Share of clips held out for validation.
    #[arg(long, default_value_t = 0.1)]
    pub val_fraction: f32,
    /// Do not add left/right mirrored copies.
    #[arg(long)]
    pub no_mirror: bool,
    /// Use at most this many clips per source (quick runs).
    #[arg(long)]
    pub limit: Option<usize>,
}

/// One clip in a shard.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ClipInfo {
    pub name: String,
    pub source: String,
    pub label: String,
    pub mirrored: bool,
    pub captions: Vec<String>,
    pub frame_offset: usize,
    pub frames: usize,
}

/// What `moco dataset build` did.
#[derive(Clone, Debug, Serialize, Deserialize, Default)]
pub struct BuildSummary {
    pub clips_per_source: BTreeMap<String, usize>,
    pub minutes_per_source: BTreeMap<String, f32>,
    pub windows_per_label: BTreeMap<String, usize>,
    pub train_windows: usize,
    pub val_windows: usize,
    pub skipped: Vec<String>,
    pub shards: Vec<String>,
    pub wall_secs: f32,
    pub peak_memory_mib: f32,
}

impl BuildSummary {
    pub fn report(&self) -> String {
        let mut s = String::from("dataset built\n");
        for (src, n) in &self.clips_per_source {
            s += &format!(
                "  {src}: {n} clips, {:.1} min\n",
                self.minutes_per_source.get(src).copied().unwrap_or(0.0)
            );
        }
        s += &format!(
            "  windows: {} train, {} validation\n",
            self.train_windows, self.val_windows
        );
        s += "  windows per label (mirrored included):\n";
        for (l, n) in &self.windows_per_label {
            s += &format!("    {l}: {n}\n");
        }
        if !self.skipped.is_empty() {
            s += &format!("  skipped {} files:\n", self.skipped.len());
            for k in &self.skipped {
                s += &format!("    {k}\n");
            }
        }
        s += &format!("  shards: {}\n", self.shards.join(", "));
        s += &format!(
            "  wall time {:.1} s, peak memory {:.0} MiB",
            self.wall_secs, self.peak_memory_mib
        );
        s
    }
}

/// A clip ready to be written: features at 20 fps.
struct Processed {
    info: ClipInfo,
    body: Vec<f32>,
    details: Option<Vec<f32>>,
    trajectory: Vec<f32>,
    audio: Option<Vec<f32>>,
    val: bool,
}

/// The default cache folder for unpacked archives.
pub fn default_cache() -> PathBuf {
    if let Some(x) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(x).join("moco-studio");
    }
    match std::env::var_os("HOME") {
        Some(h) => PathBuf::from(h).join(".cache").join("moco-studio"),
        None => std::env::temp_dir().join("moco-studio"),
    }
}

/// Unpacks a `.tar.xz` into `dest` once; a marker records which archive it came from.
pub fn unpack_once(archive: &Path, dest: &Path) -> Result<(), MotionError> {
    let meta = std::fs::metadata(archive).map_err(|e| MotionError::io(archive, e))?;
    let stamp = format!("{} {}", archive.display(), meta.len());
    let marker = dest.join(".unpacked");
    if std::fs::read_to_string(&marker).ok().as_deref() == Some(stamp.as_str()) {
        return Ok(());
    }
    std::fs::create_dir_all(dest).map_err(|e| MotionError::io(dest, e))?;
    let f = std::fs::File::open(archive).map_err(|e| MotionError::io(archive, e))?;
    let mut tar = tar::Archive::new(xz2::read::XzDecoder::new(std::io::BufReader::new(f)));
    tar.unpack(dest)
        .map_err(|e| MotionError::invalid(&archive.display().to_string(), format!("cannot unpack: {e}")))?;
    crate::fsio::write_atomic(&marker, stamp.as_bytes())
        .map_err(|e| MotionError::invalid(&marker.display().to_string(), e.message))
}

fn collect_files(dir: &Path, ext: &str, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    let mut entries: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            collect_files(&p, ext, out);
        } else if p.extension().and_then(|e| e.to_str()) == Some(ext) {
            out.push(p);
        }
    }
}

/// FNV-1a, for a split that is stable across runs and machines.
fn stable_hash(s: &str) -> u64 {
    s.bytes()
        .fold(0xcbf29ce484222325u64, |h, b| (h ^ b as u64).wrapping_mul(0x100000001b3))
}

fn is_val(name: &str, fraction: f32) -> bool {
    (stable_hash(name) % 10_000) as f32 / 10_000.0 < fraction
}

/// Verb phrases (third person, gerund) for Bandai's content labels.
fn bandai_action(content: &str) -> (String, String) {
    let (verb, gerund) = match content {
        "walk" => ("walks forward", "walking forward"),
        "run" => ("runs forward", "running forward"),
        "dash" => ("dashes forward at full speed", "sprinting forward"),
        "walk-back" => ("walks backwards", "walking backwards"),
        "walk-left" => ("walks sideways to the left", "stepping sideways to the left"),
        "walk-right" => ("walks sideways to the right", "stepping sideways to the right"),
        "walk-turn-left" => ("walks while turning left", "walking and turning left"),
        "walk-turn-right" => ("walks while turning right", "walking and turning right"),
        "bow" => ("bows", "bowing"),
        "bye" => ("waves goodbye", "waving goodbye"),
        "byebye" => ("waves goodbye with both hands", "waving goodbye with both hands"),
        "guide" => (
            "guides someone, showing the way with the arm",
            "showing the way with a gesture",
        ),
        "respond" => ("responds with a gesture", "responding with a gesture"),
        "call" => ("calls someone over with a beckoning gesture", "beckoning someone over"),
        "kick" => ("kicks", "kicking"),
        "punch" => ("punches", "punching"),
        "slash" => ("slashes with a sword", "slashing with a sword"),
        "dance" | "dance-short" | "dance-long" => ("dances", "dancing"),
        "wave-both-hands" => ("waves both hands", "waving both hands"),
        "wave-left-hand" => ("waves the left hand", "waving the left hand"),
        "wave-right-hand" => ("waves the right hand", "waving the right hand"),
        "raise-up-both-hands" => ("raises both hands", "raising both hands"),
        "raise-up-left-hand" => ("raises the left hand", "raising the left hand"),
        "raise-up-right-hand" => ("raises the right hand", "raising the right hand"),
        other => {
            let words = other.replace('-', " ");
            return (format!("performs {words}"), format!("performing {words}"));
        }
    };
    (verb.to_string(), gerund.to_string())
}

fn bandai_style(style: &str) -> &'static str {
    match style {
        "happy" => " happily",
        "sad" => " sadly",
        "angry" => " angrily",
        "proud" => " proudly",
        "not-confident" => " without confidence",
        "masculine" | "masculinity" => " in a masculine way",
        "feminine" => " in a feminine way",
        "children" | "childish" => " like a child",
        "old" | "elderly" => " like an elderly person",
        "tired" | "exhausted" => " in an exhausted way",
        "active" => " energetically",
        "youthful" => " in a youthful way",
        "musical" => " like in a musical",
        "giant" => " like a giant",
        "chimpira" => " like a swaggering thug",
        _ => "",
    }
}

/// Swaps the words left and right (for mirrored copies).
fn swap_sides(s: &str) -> String {
    s.replace("left", "\u{1}")
        .replace("right", "left")
        .replace('\u{1}', "right")
}

/// Content and style from a Bandai file name (`dataset-1_walk-turn-left_tired_001.bvh`).
pub fn bandai_labels(file_stem: &str) -> Option<(String, String)> {
    let mut parts = file_stem.split('_');
    let _dataset = parts.next()?;
    let content = parts.next()?.to_string();
    let style = parts.next()?.to_string();
    Some((content, style))
}

/// Several phrasings of a Bandai clip's labels.
pub fn bandai_captions(content: &str, style: &str) -> Vec<String> {
    let (verb, gerund) = bandai_action(content);
    let adv = bandai_style(style);
    vec![
        format!("a person {verb}{adv}"),
        format!("{gerund}{adv}"),
        format!("someone {verb}{adv}"),
    ]
}

fn cmu_captions(desc: &str) -> Vec<String> {
    let d = desc.trim().to_lowercase();
    vec![
        d.clone(),
        format!("a person: {d}"),
        format!("motion of someone doing {d}"),
    ]
}

fn read_cmu_descriptions(csv: &Path) -> HashMap<String, String> {
    let mut out = HashMap::new();
    let Ok(text) = std::fs::read_to_string(csv) else {
        return out;
    };
    for line in text.lines().skip(1) {
        // "Subject","Trial #","Motion Description",…: split on commas outside quotes.
        let mut fields = Vec::new();
        let (mut cur, mut quoted) = (String::new(), false);
        for c in line.chars() {
            match c {
                '"' => quoted = !quoted,
                ',' if !quoted => fields.push(std::mem::take(&mut cur)),
                c => cur.push(c),
            }
        }
        fields.push(cur);
        if fields.len() >= 3 {
            if let (Ok(s), Ok(t)) = (fields[0].trim().parse::<u32>(), fields[1].trim().parse::<u32>()) {
                out.insert(format!("{s:02}_{t:02}"), fields[2].clone());
            }
        }
    }
    out
}

/// Root trajectory per frame (x, y, yaw) from body features, starting at 0.
fn trajectory_of(body: &[f32]) -> Vec<f32> {
    let n = body.len() / BODY_DIM;
    let mut out = Vec::with_capacity(n * 3);
    let (mut x, mut y, mut yaw) = (0.0f32, 0.0f32, 0.0f32);
    for t in 0..n {
        let f = &body[t * BODY_DIM..(t + 1) * BODY_DIM];
        out.extend([x, y, yaw]);
        let (s, c) = yaw.sin_cos();
        x += c * f[1] - s * f[2];
        y += s * f[1] + c * f[2];
        yaw = wrap_angle(yaw + f[3]);
    }
    out
}

/// A loaded clip with its labels, before features.
struct RawClip {
    name: String,
    source: &'static str,
    label: String,
    captions: Vec<String>,
    motion: Motion,
    audio: Option<Vec<f32>>,
    val: bool,
}

/// Features of a clip (and of its mirror image when `mirror`).
fn process(raw: RawClip, mirror: bool, skeleton: &Skeleton) -> Vec<Processed> {
    let RawClip {
        name,
        source,
        label,
        captions,
        motion,
        audio,
        val,
    } = raw;
    let m = motion.resampled(FEATURE_FPS);
    let mut out = Vec::new();
    let variants: Vec<(bool, Motion)> = if mirror {
        vec![(false, m.clone()), (true, m.mirrored())]
    } else {
        vec![(false, m)]
    };
    for (mirrored, m) in variants {
        let (body, _) = encode_body(&m, skeleton);
        let details = m.has_details.then(|| encode_details(&m));
        let caps = if mirrored {
            captions.iter().map(|c| swap_sides(c)).collect()
        } else {
            captions.clone()
        };
        let label = if mirrored { swap_sides(&label) } else { label.clone() };
        out.push(Processed {
            trajectory: trajectory_of(&body),
            info: ClipInfo {
                name: if mirrored {
                    format!("{name}#mirror")
                } else {
                    name.to_string()
                },
                source: source.to_string(),
                label,
                mirrored,
                captions: caps,
                frame_offset: 0,
                frames: m.frame_count(),
            },
            body,
            details,
            audio: audio.clone(),
            val,
        });
    }
    out
}

/// Loads a mono WAV as f32 at its own rate (the BEAT2 recordings are 16 kHz float).
fn load_wav_16k(path: &Path) -> Result<Vec<f32>, MotionError> {
    let file = path.display().to_string();
    let mut r =
        hound::WavReader::open(path).map_err(|e| MotionError::invalid(&file, format!("cannot read WAV: {e}")))?;
    let spec = r.spec();
    if spec.sample_rate != AUDIO_RATE {
        return Err(MotionError::invalid(
            &file,
            format!("sample rate {} Hz, expected {AUDIO_RATE}", spec.sample_rate),
        ));
    }
    let ch = spec.channels.max(1) as usize;
    let samples: Vec<f32> = match spec.sample_format {
        hound::SampleFormat::Float => r.samples::<f32>().collect::<Result<_, _>>(),
        hound::SampleFormat::Int => {
            let scale = 1.0 / (1u64 << (spec.bits_per_sample - 1)) as f32;
            r.samples::<i32>()
                .map(|s| s.map(|v| v as f32 * scale))
                .collect::<Result<_, _>>()
        }
    }
    .map_err(|e| MotionError::invalid(&file, format!("corrupt WAV data: {e}")))?;
    Ok(samples.chunks(ch).map(|c| c.iter().sum::<f32>() / ch as f32).collect())
}

/// Peak resident memory of this process (Linux), in MiB.
pub fn peak_memory_mib() -> f32 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f32>().ok())
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(0.0)
}

/// Builds the dataset.
pub fn build(args: &BuildArgs) -> Result<BuildSummary, MotionError> {
    let started = Instant::now();
    let skeleton = Skeleton::rest();
    let cache = args.cache.clone().unwrap_or_else(default_cache);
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
    // CMU.
    let cmu_archive = args.data.join("cmu/cmu-bvh-sample.tar.xz");
    let mut cmu_files = Vec::new();
    if cmu_archive.exists() {
        unpack_once(&cmu_archive, &cache.join("cmu"))?;
        collect_files(&cache.join("cmu"), "bvh", &mut cmu_files);
    } else {
        summary.skipped.push(format!("{}: not found", cmu_archive.display()));
    }
    if let Some(l) = args.limit {
        cmu_files.truncate(l);
    }
    let cmu_desc = read_cmu_descriptions(&args.data.join("cmu/cmu_data.csv"));

    let bvh_jobs: Vec<(PathBuf, &'static str)> = bandai_files
        .iter()
        .map(|p| (p.clone(), "bandai"))
        .chain(cmu_files.iter().map(|p| (p.clone(), "cmu")))
        .collect();
    let results: Vec<Result<Vec<Processed>, String>> = bvh_jobs
        .par_iter()
        .map(|(path, source)| {
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("").to_string();
            let motion = super::retarget::load_bvh_motion(path, &skeleton).map_err(|e| e.to_string())?;
            if (motion.duration_secs() * FEATURE_FPS) < args.min_frames as f32 {
                return Err(format!("{}: shorter than {} frames", path.display(), args.min_frames));
            }
            let (label, captions) = if *source == "bandai" {
                let (content, style) = bandai_labels(&stem)
                    .ok_or_else(|| format!("{}: file name has no content_style labels", path.display()))?;
                (content.clone(), bandai_captions(&content, &style))
            } else {
                let desc = cmu_desc.get(&stem).cloned().unwrap_or_else(|| "a motion".into());
                (desc.to_lowercase(), cmu_captions(&desc))
            };
            let val = is_val(&stem, args.val_fraction);
            let raw = RawClip {
                name: stem,
                source,
                label,
                captions,
                motion,
                audio: None,
                val,
            };
            Ok(process(raw, mirror, &skeleton))
        })
        .collect();
    let mut clips: Vec<Processed> = Vec::new();
    for r in results {
        match r {
            Ok(p) => clips.extend(p),
            Err(e) => summary.skipped.push(e),
        }
    }
    // BEAT2: speech + motion pairs; split by time (last 15 % held out).
    let mut npz = Vec::new();
    collect_files(&args.data.join("beat2"), "npz", &mut npz);
    for path in npz {
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("").to_string();
        let wav_path = path.with_extension("wav");
        let motion = match super::npz::load_beat2(&path, &skeleton) {
            Ok(m) => m,
            Err(e) => {
                summary.skipped.push(e.to_string());
                continue;
            }
        };
        let audio = match load_wav_16k(&wav_path) {
            Ok(a) => a,
            Err(e) => {
                summary.skipped.push(e.to_string());
                continue;
            }
        };
        let frames = motion.frame_count();
        let cut = ((frames as f32) * 0.85) as usize;
        for (part, range, val) in [("train", 0..cut, false), ("val", cut..frames, true)] {
            let seg = motion.slice(range.clone());
            let t0 = range.start as f32 / motion.fps;
            let a0 = (t0 * AUDIO_RATE as f32) as usize;
            let seg_frames = ((seg.frame_count() - 1) as f32 * FEATURE_FPS / seg.fps) as usize + 1;
            let mut a: Vec<f32> = audio
                .iter()
                .skip(a0)
                .take(seg_frames * SAMPLES_PER_FRAME)
                .copied()
                .collect();
            a.resize(seg_frames * SAMPLES_PER_FRAME, 0.0);
            let captions = vec![
                "a person talks, gesturing with the hands".into(),
                "someone speaks and gestures".into(),
            ];
            let raw = RawClip {
                name: format!("{stem}@{part}"),
                source: "beat2",
                label: "speech".into(),
                captions,
                motion: seg,
                audio: Some(a),
                val,
            };
            clips.extend(process(raw, mirror, &skeleton));
        }
    }

    // Stats over the training frames; windows; shards.
    // Body stats weigh each source equally: the speech clip moves joints (spine, hips)
    // that the retargeted mocap barely does, and all body models share one normalisation.
    let mut body_accs: BTreeMap<String, StatsAccumulator> = BTreeMap::new();
    let mut detail_acc = StatsAccumulator::new(DETAIL_DIM);
    for c in clips.iter().filter(|c| !c.val) {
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

    for c in &clips {
        if !c.info.mirrored {
            *summary.clips_per_source.entry(c.info.source.clone()).or_default() += 1;
            *summary.minutes_per_source.entry(c.info.source.clone()).or_default() +=
                c.info.frames as f32 / FEATURE_FPS / 60.0;
        }
    }
    let mut groups: BTreeMap<(String, bool), Vec<&Processed>> = BTreeMap::new();
    for c in &clips {
        groups.entry((c.info.source.clone(), c.val)).or_default().push(c);
    }
    for ((source, val), group) in groups {
        let name = format!("{source}-{}.safetensors", if val { "val" } else { "train" });
        let windows = write_shard(&out_dir.join(&name), &group, args)?;
        for (label, n) in windows.1 {
            *summary.windows_per_label.entry(label).or_default() += n;
        }
        if val {
            summary.val_windows += windows.0;
        } else {
            summary.train_windows += windows.0;
        }
        summary.shards.push(name);
    }
    summary.wall_secs = started.elapsed().as_secs_f32();
    summary.peak_memory_mib = peak_memory_mib();
    let index = out_dir.join("index.json");
    let json = serde_json::to_string_pretty(&summary)
        .map_err(|e| MotionError::invalid(&index.display().to_string(), e.to_string()))?;
    crate::fsio::write_atomic(&index, json.as_bytes())
        .map_err(|e| MotionError::invalid(&index.display().to_string(), e.message))?;
    Ok(summary)
}

/// Window starts for a clip of `frames` frames.
pub fn window_starts(frames: usize, window: usize, stride: usize) -> Vec<(usize, usize)> {
    if frames <= window {
        return vec![(0, frames)];
    }
    let mut v: Vec<(usize, usize)> = (0..=frames - window)
        .step_by(stride.max(1))
        .map(|s| (s, window))
        .collect();
    if let Some(&(last, _)) = v.last() {
        if last + window < frames {
            v.push((frames - window, window));
        }
    }
    v
}

/// Writes one shard; returns its window count and windows per label.
fn write_shard(
    path: &Path,
    clips: &[&Processed],
    args: &BuildArgs,
) -> Result<(usize, BTreeMap<String, usize>), MotionError> {
    let file = path.display().to_string();
    let mut body = Vec::new();
    let mut details = Vec::new();
    let mut traj = Vec::new();
    let mut audio = Vec::new();
    let has_details = clips.iter().all(|c| c.details.is_some());
    let has_audio = clips.iter().all(|c| c.audio.is_some());
    let mut windows: Vec<i32> = Vec::new();
    let mut infos = Vec::new();
    let mut per_label: BTreeMap<String, usize> = BTreeMap::new();
    let mut offset = 0usize;
    for (ci, c) in clips.iter().enumerate() {
        let mut info = c.info.clone();
        info.frame_offset = offset;
        body.extend_from_slice(&c.body);
        traj.extend_from_slice(&c.trajectory);
        if has_details {
            details.extend_from_slice(c.details.as_deref().unwrap_or(&[]));
        }
        if has_audio {
            audio.extend_from_slice(c.audio.as_deref().unwrap_or(&[]));
        }
        for (s, len) in window_starts(info.frames, args.window_frames, args.stride_frames) {
            windows.extend([(offset + s) as i32, len as i32, ci as i32]);
            *per_label.entry(info.label.clone()).or_default() += 1;
        }
        offset += info.frames;
        infos.push(info);
    }
    let n_windows = windows.len() / 3;
    let windows_bytes: Vec<u8> = windows.iter().flat_map(|v| v.to_le_bytes()).collect();
    let body_bytes = f32_bytes(&body);
    let traj_bytes = f32_bytes(&traj);
    let detail_bytes = f32_bytes(&details);
    let audio_bytes = f32_bytes(&audio);
    let bad = |e: safetensors::SafeTensorError| MotionError::invalid(&file, e.to_string());
    let mut views: Vec<(String, TensorView)> = vec![
        (
            "body".into(),
            TensorView::new(Dtype::F32, vec![offset, BODY_DIM], &body_bytes).map_err(bad)?,
        ),
        (
            "trajectory".into(),
            TensorView::new(Dtype::F32, vec![offset, 3], &traj_bytes).map_err(bad)?,
        ),
        (
            "windows".into(),
            TensorView::new(Dtype::I32, vec![n_windows, 3], &windows_bytes).map_err(bad)?,
        ),
    ];
    if has_details {
        views.push((
            "details".into(),
            TensorView::new(Dtype::F32, vec![offset, DETAIL_DIM], &detail_bytes).map_err(bad)?,
        ));
    }
    if has_audio {
        views.push((
            "audio".into(),
            TensorView::new(Dtype::F32, vec![offset * SAMPLES_PER_FRAME], &audio_bytes).map_err(bad)?,
        ));
    }
    let mut meta = HashMap::new();
    meta.insert("layout_version".to_string(), FEATURE_LAYOUT_VERSION.to_string());
    meta.insert("fps".to_string(), FEATURE_FPS.to_string());
    meta.insert("window_frames".to_string(), args.window_frames.to_string());
    meta.insert("audio_rate".to_string(), AUDIO_RATE.to_string());
    meta.insert(
        "clips".to_string(),
        serde_json::to_string(&infos).map_err(|e| MotionError::invalid(&file, e.to_string()))?,
    );
    let data = safetensors::serialize(views, Some(meta)).map_err(bad)?;
    crate::fsio::write_atomic(path, &data).map_err(|e| MotionError::invalid(&path.display().to_string(), e.message))?;
    Ok((n_windows, per_label))
}

/// A shard read back for training.
pub struct Shard {
    pub path: PathBuf,
    pub clips: Vec<ClipInfo>,
    /// `frames × 205`.
    pub body: Vec<f32>,
    /// `frames × 3` (x, y, yaw from each clip's start).
    pub trajectory: Vec<f32>,
    /// `frames × 286` where the source has details.
    pub details: Option<Vec<f32>>,
    /// `frames × 800` samples at 16 kHz where the source has speech.
    pub audio: Option<Vec<f32>>,
    /// (first frame, length, clip index).
    pub windows: Vec<(usize, usize, usize)>,
}

fn f32_vec(data: &[u8]) -> Vec<f32> {
    data.chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// The shards `{source}-{split}.safetensors` of `sources` that exist in `dir`, in
/// order, read one at a time.
pub fn split_shards<'a>(
    dir: &'a Path,
    sources: &'a [String],
    split: &'a str,
) -> impl Iterator<Item = Result<Shard, MotionError>> + 'a {
    sources
        .iter()
        .map(move |source| dir.join(format!("{source}-{split}.safetensors")))
        .filter(|path| path.exists())
        .map(|path| Shard::load(&path))
}

/// Captions numbered in the order they are first seen.
#[derive(Default)]
pub struct CaptionIndex {
    pub captions: Vec<String>,
    ids: HashMap<String, usize>,
}

impl CaptionIndex {
    /// The number of `caption`, new ones getting the next.
    pub fn id(&mut self, caption: &str) -> usize {
        if let Some(&i) = self.ids.get(caption) {
            return i;
        }
        self.captions.push(caption.to_string());
        self.ids.insert(caption.to_string(), self.captions.len() - 1);
        self.captions.len() - 1
    }
}

impl Shard {
    /// Reads a shard written by `moco dataset build`, checking its layout.
    pub fn load(path: &Path) -> Result<Shard, MotionError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| MotionError::io(path, e))?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| MotionError::invalid(&file, format!("not a safetensors shard: {e}")))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| MotionError::invalid(&file, format!("not a safetensors shard: {e}")))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        let version = meta.get("layout_version").cloned().unwrap_or_default();
        if version != FEATURE_LAYOUT_VERSION.to_string() {
            return Err(MotionError::invalid(
                &file,
                format!("feature layout version {version:?}, this build reads {FEATURE_LAYOUT_VERSION}: rebuild with `moco dataset build`"),
            ));
        }
        let clips: Vec<ClipInfo> = serde_json::from_str(meta.get("clips").map(String::as_str).unwrap_or("[]"))
            .map_err(|e| MotionError::invalid(&file, format!("metadata `clips`: {e}")))?;
        let get = |name: &str, width: usize| -> Result<Option<Vec<f32>>, MotionError> {
            match st.tensor(name) {
                Ok(t) => {
                    if t.dtype() != Dtype::F32 || (width > 0 && t.shape().last() != Some(&width)) {
                        return Err(MotionError::invalid(
                            &file,
                            format!("tensor `{name}` is {:?} {:?}", t.dtype(), t.shape()),
                        ));
                    }
                    Ok(Some(f32_vec(t.data())))
                }
                Err(_) => Ok(None),
            }
        };
        let body = get("body", BODY_DIM)?.ok_or_else(|| MotionError::invalid(&file, "no `body` tensor"))?;
        let trajectory = get("trajectory", 3)?.ok_or_else(|| MotionError::invalid(&file, "no `trajectory` tensor"))?;
        let details = get("details", DETAIL_DIM)?;
        let audio = get("audio", 0)?;
        let w = st
            .tensor("windows")
            .map_err(|_| MotionError::invalid(&file, "no `windows` tensor"))?;
        let raw: Vec<i32> = w
            .data()
            .chunks_exact(4)
            .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let frames = body.len() / BODY_DIM;
        let mut windows = Vec::with_capacity(raw.len() / 3);
        for c in raw.chunks_exact(3) {
            let (s, l, k) = (c[0].max(0) as usize, c[1].max(0) as usize, c[2].max(0) as usize);
            if s + l > frames || k >= clips.len() {
                return Err(MotionError::invalid(
                    &file,
                    format!("window ({s}, {l}, {k}) is outside the shard"),
                ));
            }
            windows.push((s, l, k));
        }
        Ok(Shard {
            path: path.to_path_buf(),
            clips,
            body,
            trajectory,
            details,
            audio,
            windows,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_and_captions() {
        let (c, s) = bandai_labels("dataset-1_walk-turn-left_tired_001").unwrap();
        assert_eq!((c.as_str(), s.as_str()), ("walk-turn-left", "tired"));
        let caps = bandai_captions(&c, &s);
        assert_eq!(caps[0], "a person walks while turning left in an exhausted way");
        assert_eq!(
            swap_sides(&caps[0]),
            "a person walks while turning right in an exhausted way"
        );
        assert!(caps.len() >= 3);
    }

    #[test]
    fn windows_cover_the_clip() {
        assert_eq!(window_starts(50, 120, 40), vec![(0, 50)]);
        assert_eq!(window_starts(200, 120, 40), vec![(0, 120), (40, 120), (80, 120)]);
        assert_eq!(
            window_starts(210, 120, 40),
            vec![(0, 120), (40, 120), (80, 120), (90, 120)]
        );
    }

    #[test]
    fn split_is_by_name_and_stable() {
        let names: Vec<String> = (0..1000).map(|i| format!("clip_{i}")).collect();
        let val = names.iter().filter(|n| is_val(n, 0.1)).count();
        assert!((60..140).contains(&val), "{val}");
        assert_eq!(
            is_val("dataset-1_walk_normal_001", 0.1),
            is_val("dataset-1_walk_normal_001", 0.1)
        );
    }
}
