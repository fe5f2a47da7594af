//! `moco bench …`: speed and memory, printed as JSON.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{Context, Result};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use serde_json::{json, Value};

use crate::encode::audio::{analyze, load_audio, AudioClip};
use crate::encode::text::TextEncoder;
use crate::encode::vad::{default_weights, SileroVad};
use crate::moco::sampler::{generate, Models};
use crate::moco::scene::{CfgWeights, ConditionKind, Sampler, Scene, SceneCondition};
use crate::model::checkpoint::{save_checkpoint, CheckpointMeta};
use crate::model::denoiser::{CondKind, Config, Denoiser, ModelKind};
use crate::model::train::dims_of;
use crate::motion::dataset::peak_memory_mib;
use crate::motion::stats::FeatureStats;

/// Measured f32 matmul throughput of this machine (GFLOP/s): the best of ten 1024³
/// products (a shared machine only ever adds time).
pub fn matmul_gflops() -> Result<f64> {
    let dev = Device::Cpu;
    let a = Tensor::randn(0f32, 1.0, (1024, 1024), &dev)?;
    let b = Tensor::randn(0f32, 1.0, (1024, 1024), &dev)?;
    let _ = a.matmul(&b)?;
    let mut best = f64::INFINITY;
    for _ in 0..10 {
        let t = Instant::now();
        let _ = a.matmul(&b)?;
        best = best.min(t.elapsed().as_secs_f64());
    }
    Ok(2.0 * 1024f64.powi(3) / best / 1e9)
}

/// Seconds to encode one minute of audio and one prompt.
pub fn bench_encode(audio: &Path) -> Result<Value> {
    let t = Instant::now();
    let text = TextEncoder::load_default()?;
    let text_load = t.elapsed().as_secs_f64();
    let prompts = [
        "walk forwards",
        "a person waves the right hand",
        "run in a circle",
        "sit down slowly",
        "jump twice",
        "bow politely",
    ];
    let _ = text.embed("warm up")?;
    let t = Instant::now();
    for p in prompts {
        let _ = text.embed(p)?;
    }
    let per_prompt = t.elapsed().as_secs_f64() / prompts.len() as f64;
    let t = Instant::now();
    let vad = SileroVad::load(&default_weights())?;
    let vad_load = t.elapsed().as_secs_f64();
    let clip = load_audio(audio)?;
    let minute = AudioClip {
        samples: clip.samples.iter().copied().cycle().take(60 * 16_000).collect(),
        ..clip
    };
    let t = Instant::now();
    let feats = analyze(&minute, Some(&vad))?;
    let audio_secs = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let _ = analyze(&minute, None)?;
    let audio_energy_secs = t.elapsed().as_secs_f64();
    Ok(json!({
        "benchmark": "encode",
        "text_model_load_secs": text_load,
        "text_secs_per_prompt": per_prompt,
        "vad_model_load_secs": vad_load,
        "audio_minute_secs_with_silero": audio_secs,
        "audio_minute_secs_energy_vad": audio_energy_secs,
        "audio_frames": feats.frames,
        "audio_source": crate::eval::record::recorded_path(audio),
        "threads": candle_core::utils::get_num_threads(),
    }))
}

fn config_for(models: &Path, kind: ModelKind) -> (Config, bool) {
    let p = models.join(kind.name()).join("config.json");
    match std::fs::read_to_string(&p)
        .ok()
        .and_then(|t| serde_json::from_str::<CheckpointMeta>(&t).ok())
    {
        Some(m) => (m.model, true),
        None => {
            let (input, cond) = dims_of(kind);
            let mut c = Config::default_for(kind, cond);
            c.input_dim = input;
            (c, false)
        }
    }
}

/// `moco bench train`: one denoiser's training step per stage, for its shipped shape.
pub fn bench_train(models: &Path, kind: ModelKind, batch: usize, frames: usize, steps: usize) -> Result<Value> {
    let peak = matmul_gflops()?;
    let (config, from_checkpoint) = config_for(models, kind);
    // Candle's autograd through every op (the path before the hand-written blocks'
    // backward, and still the one of sequence models), then the fused step, in one
    // process with `moco train`'s allocator setting.
    let autograd = crate::model::train::bench::bench_train_step(&config, batch, frames, steps, peak, true, false)?;
    let mut v = crate::model::train::bench::bench_train_step(&config, batch, frames, steps, peak, true, true)?;
    v["speedup_over_autograd"] =
        json!(autograd["step_secs"].as_f64().unwrap_or(0.0) / v["step_secs"].as_f64().unwrap_or(1.0));
    v["autograd"] = autograd;
    v["benchmark"] = json!("train");
    v["config_from"] = json!(if from_checkpoint { "checkpoint" } else { "defaults" });
    v["matmul_gflops"] = json!(peak);
    v["threads"] = json!(candle_core::utils::get_num_threads());
    Ok(v)
}

/// Denoiser speed (Table 3 style): ms per frame with CFG at batch 1 and 32, the share
/// of the matmul peak, and for T2M the same-shape PyTorch forward where torch is there.
pub fn bench_denoiser(models: &Path, frames: usize) -> Result<Value> {
    let dev = Device::Cpu;
    let peak = matmul_gflops()?;
    let mut rows = Vec::new();
    for kind in [ModelKind::T2m, ModelKind::S2g, ModelKind::T2v, ModelKind::S2d] {
        let (config, from_checkpoint) = config_for(models, kind);
        let vm = VarMap::new();
        let mut model = Denoiser::new(config.clone(), VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
        let params = Denoiser::parameter_count(&config);
        let flops = Denoiser::flops_per_frame(&config, frames);
        let mut per_batch = Vec::new();
        for batch in [1usize, 32] {
            let rows_n = 2 * batch; // conditional + unconditional (CFG)
            let x = Tensor::randn(0f32, 1.0, (rows_n, frames, config.input_dim), &dev)?;
            let mask = Tensor::ones((rows_n, frames), DType::F32, &dev)?;
            let cond = match config.cond_kind {
                CondKind::Token => Tensor::randn(0f32, 1.0, (rows_n, config.cond_dim), &dev)?,
                CondKind::Sequence => Tensor::randn(0f32, 1.0, (rows_n, frames, config.cond_dim), &dev)?,
            };
            let keep = Tensor::ones(rows_n, DType::F32, &dev)?;
            let ts = vec![50u32; rows_n];
            let reps = if batch == 1 { 10 } else { 3 };
            // The training path's candle ops (before) and the fused kernels (after),
            // alternated in the same run so a busy machine slows both alike; the best
            // of the repeats, as a shared machine only ever adds time.
            // A step's forward on a condition prepared once, as the sampler runs it
            // (`prepare` once per generation, timed on its own).
            let mut secs = [f64::INFINITY; 2];
            let mut prepare_secs = f64::INFINITY;
            let mut outs: Vec<Tensor> = Vec::new();
            let mut caches = Vec::new();
            for fused in [false, true] {
                model.set_fused(fused);
                let t = Instant::now();
                let cache = model.prepare_tensor(&cond, &mask, &keep)?;
                if fused {
                    prepare_secs = t.elapsed().as_secs_f64();
                }
                outs.push(model.forward_prepared(&x, &ts, &cache, false)?);
                caches.push(cache);
            }
            for _ in 0..reps {
                for (k, fused) in [false, true].into_iter().enumerate() {
                    model.set_fused(fused);
                    let t = Instant::now();
                    model.forward_prepared(&x, &ts, &caches[k], false)?;
                    secs[k] = secs[k].min(t.elapsed().as_secs_f64());
                }
            }
            let (unfused, fused) = (
                outs[0].flatten_all()?.to_vec1::<f32>()?,
                outs[1].flatten_all()?.to_vec1::<f32>()?,
            );
            let max_abs_diff = unfused
                .iter()
                .zip(&fused)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            let gflops = |s: f64| flops * 2.0 * (batch * frames) as f64 / s / 1e9;
            per_batch.push(json!({
                "batch": batch,
                "ms_per_frame_with_cfg": secs[1] * 1e3 / (batch * frames) as f64,
                "forward_secs": secs[1],
                "prepare_secs_once_per_generation": prepare_secs,
                "gflops": gflops(secs[1]),
                "share_of_matmul_peak": gflops(secs[1]) / peak,
                "unfused_forward_secs": secs[0],
                "unfused_gflops": gflops(secs[0]),
                "unfused_share_of_matmul_peak": gflops(secs[0]) / peak,
                "fused_max_abs_diff_from_unfused": max_abs_diff,
            }));
        }
        let torch = match kind {
            ModelKind::T2m => torch_same_shape(models, frames, &per_batch),
            _ => Value::Null,
        };
        rows.push(json!({
            "model": kind.name(),
            "pytorch_same_shape": torch,
            "config_from": if from_checkpoint { "checkpoint" } else { "defaults" },
            "latent": config.latent, "layers": config.layers, "heads": config.heads, "ff": config.ff,
            "parameters": params,
            "flops_per_frame_one_pass": flops,
            "window_frames": frames,
            "runs": per_batch,
        }));
    }
    Ok(
        json!({ "benchmark": "denoiser", "matmul_gflops": peak, "threads": candle_core::utils::get_num_threads(), "models": rows }),
    )
}

/// The interpreter for the PyTorch comparison: `MOCO_TORCH_PYTHON`, else `python3`.
pub const TORCH_PYTHON_ENV: &str = "MOCO_TORCH_PYTHON";

/// The same-shape PyTorch forward (scripts/torch_denoiser_bench.py) at the batches of
/// `ours`, in this run, with our forward seconds beside its own; a note saying why it
/// was skipped where torch or the script is not there (never an error: torch is optional).
fn torch_same_shape(models: &Path, frames: usize, ours: &[Value]) -> Value {
    let python = std::env::var(TORCH_PYTHON_ENV).unwrap_or_else(|_| "python3".into());
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/torch_denoiser_bench.py");
    let config = models.join("t2m").join("config.json");
    let skipped = |why: String| json!({ "skipped": why });
    if !script.exists() || !config.exists() {
        return skipped(format!("needs {} and {}", script.display(), config.display()));
    }
    let has_torch = std::process::Command::new(&python)
        .args(["-c", "import torch"])
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !has_torch {
        return skipped(format!(
            "`{python} -c 'import torch'` failed: install torch (CPU) or set {TORCH_PYTHON_ENV}"
        ));
    }
    let batches: Vec<String> = ours
        .iter()
        .filter_map(|r| r["batch"].as_u64())
        .map(|b| b.to_string())
        .collect();
    let threads = candle_core::utils::get_num_threads().to_string();
    let out = std::process::Command::new(&python)
        .arg(&script)
        .arg("--config")
        .arg(&config)
        .args(["--frames", &frames.to_string(), "--threads", &threads, "--batches"])
        .args(&batches)
        .output();
    let parsed = match out {
        Ok(o) if o.status.success() => serde_json::from_slice::<Value>(&o.stdout).ok(),
        _ => None,
    };
    let Some(mut t) = parsed else {
        return skipped(format!("{} {} did not print its JSON", python, script.display()));
    };
    if let Some(runs) = t["runs"].as_array_mut() {
        for r in runs {
            let ours = ours.iter().find(|o| o["batch"] == r["batch"]);
            if let (Some(o), Some(theirs)) = (ours, r["forward_secs_best"].as_f64()) {
                let mine = o["forward_secs"].as_f64().unwrap_or(f64::NAN);
                r["candle_fused_forward_secs"] = json!(mine);
                r["candle_over_torch"] = json!(mine / theirs);
            }
        }
    }
    t["python"] = json!(crate::eval::record::recorded_path(std::path::Path::new(&python)));
    t
}

/// The paper's demo size: a 54 s scene with nine clips (text, speech, a walk path).
pub fn demo_54s_scene(audio: &Path) -> Scene {
    let mut s = Scene::new(54.0);
    let text = SceneCondition::text;
    let speech = |off: f32, a: f32, b: f32| SceneCondition::speech(audio, off, a, b);
    s.conditions = vec![
        text("a person walks forward", 0.0, 8.0),
        speech(2.0, 3.0, 14.0),
        text("a person walks while turning left", 8.0, 16.0),
        text("a person waves the right hand", 16.0, 22.0),
        speech(20.0, 20.0, 34.0),
        text("a person runs forward", 24.0, 30.0),
        SceneCondition {
            kind: ConditionKind::Trajectory {
                points: vec![[0.0, 0.0], [0.0, -4.0], [3.0, -6.0], [6.0, -5.0]],
            },
            start_secs: 30.0,
            end_secs: 40.0,
            parts: vec![],
            cfg: None,
        },
        text("a person bows", 40.0, 46.0),
        speech(40.0, 44.0, 54.0),
    ];
    s
}

/// The keys of [`crate::moco::sampler::Generated::timings`] that are denoisers' own
/// time (the rest is the work around them).
const DENOISERS: [&str; 4] = ["t2m", "s2g", "t2v", "s2d"];

/// A generation's timings as JSON: the denoisers' own (`denoisers`) or the work around
/// them.
fn timings_json(g: &crate::moco::sampler::Generated, denoisers: bool) -> serde_json::Map<String, Value> {
    g.timings
        .iter()
        .filter(|(k, _)| DENOISERS.contains(k) == denoisers)
        .map(|(k, v)| (k.to_string(), json!(v)))
        .collect()
}

/// A checkpoint's three files copied into `dst` (created).
fn copy_checkpoint(src: &Path, dst: &Path) -> Result<()> {
    std::fs::create_dir_all(dst).with_context(|| format!("creating {}", dst.display()))?;
    for f in ["config.json", "model.safetensors", "stats.safetensors"] {
        std::fs::copy(src.join(f), dst.join(f)).with_context(|| format!("copying {}", src.join(f).display()))?;
    }
    Ok(())
}

/// Models for benchmarking: the trained ones where present, random weights of the
/// default sizes elsewhere (speed does not depend on the weights).
fn bench_models(models: &Path, scratch: &Path) -> Result<(Models, Vec<Value>)> {
    let dev = Device::Cpu;
    let mut notes = Vec::new();
    for kind in [ModelKind::T2m, ModelKind::S2g, ModelKind::T2v, ModelKind::S2d] {
        let src = models.join(kind.name());
        let dst = scratch.join(kind.name());
        if src.join("model.safetensors").exists() {
            copy_checkpoint(&src, &dst)?;
            notes.push(json!({"model": kind.name(), "weights": "trained"}));
            continue;
        }
        let (config, _) = config_for(models, kind);
        let vm = VarMap::new();
        Denoiser::new(config.clone(), VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
        let weights = vm
            .data()
            .lock()
            .map_err(|_| anyhow::anyhow!("poisoned"))?
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        let t2m_stats = scratch.join("t2m").join("stats.safetensors");
        let stats = match kind {
            ModelKind::T2v => FeatureStats::load(&t2m_stats, "", 205)
                .map(|s| FeatureStats {
                    mean: s.mean[crate::motion::features::body_layout::ROOT_MOTION].to_vec(),
                    std: s.std[crate::motion::features::body_layout::ROOT_MOTION].to_vec(),
                })
                .unwrap_or(FeatureStats {
                    mean: vec![0.0; 3],
                    std: vec![1.0; 3],
                }),
            _ => FeatureStats::load(&t2m_stats, "", config.input_dim).unwrap_or(FeatureStats {
                mean: vec![0.0; config.input_dim],
                std: vec![1.0; config.input_dim],
            }),
        };
        let cond = FeatureStats {
            mean: vec![0.0; config.cond_dim],
            std: vec![1.0; config.cond_dim],
        };
        let meta = CheckpointMeta::new(config, "benchmark", "random weights for timing");
        save_checkpoint(&dst, &meta, &weights, &stats, &cond)?;
        notes.push(json!({"model": kind.name(), "weights": "random (untrained), default size"}));
    }
    // The few-step students there are (the fast sampler's denoisers).
    for name in ["t2m_fast", "s2g_fast", "s2d_fast"] {
        let fast = models.join(name);
        if fast.join("model.safetensors").exists() {
            copy_checkpoint(&fast, &scratch.join(name))?;
            notes.push(json!({"model": name, "weights": "trained (distilled)"}));
        }
    }
    Ok((Models::load(scratch), notes))
}

/// Whole-scene generation time and peak memory for the 54 s, 9-clip scene.
/// `cfg`: one guidance weight for every condition instead of the scene's defaults.
pub fn bench_generate(
    models: &Path,
    audio: &Path,
    steps: &[usize],
    fast_steps: &[usize],
    cfg: Option<f32>,
) -> Result<Value> {
    let scratch = tempfile_dir()?;
    let t = Instant::now();
    let (m, notes) = bench_models(models, &scratch)?;
    let load_secs = t.elapsed().as_secs_f64();
    let mut runs = Vec::new();
    let runs_of = steps
        .iter()
        .map(|&n| (Sampler::Full, n))
        .chain(fast_steps.iter().map(|&n| (Sampler::Dpmpp, n)));
    for (sampler, n) in runs_of {
        let mut scene = demo_54s_scene(audio);
        scene.steps = n;
        scene.sampler = sampler;
        if let Some(w) = cfg {
            scene.cfg = CfgWeights {
                text: w,
                audio: w,
                trajectory: w,
                details: w,
            };
        }
        let cancel = AtomicBool::new(false);
        let t = Instant::now();
        let g = generate(&scene, &m, &mut |_, _| {}, &cancel)?;
        let secs = t.elapsed().as_secs_f64();
        let which = |slot: &crate::model::checkpoint::Slot, kind: &str| match slot
            .get()
            .and_then(|c| c.meta.distilled.as_ref())
        {
            Some(d) => format!(
                "few-step student ({kind}_fast, distilled for {} steps)",
                d.sampler_steps
            ),
            None => format!("teacher ({kind})"),
        };
        let denoisers = json!({
            "t2m": which(m.t2m_for(sampler, n), "t2m"),
            "s2g": which(m.s2g_for(sampler, n), "s2g"),
            "s2d": which(m.s2d_for(sampler, n), "s2d"),
        });
        let vs_first = runs
            .first()
            .and_then(|r: &Value| r["wall_secs"].as_f64())
            .map(|w| w / secs);
        runs.push(json!({
            "sampler": sampler.name(),
            "steps": n,
            "denoisers": denoisers,
            "wall_secs": secs,
            "speedup_vs_first_run": vs_first,
            "motion_secs": g.motion.duration_secs(),
            "secs_per_motion_second": secs / g.motion.duration_secs() as f64,
            "per_denoiser_secs": timings_json(&g, true),
            "around_denoisers_secs": timings_json(&g, false),
            "peak_memory_mib_so_far": peak_memory_mib(),
        }));
    }
    let _ = std::fs::remove_dir_all(&scratch);
    Ok(json!({
        "benchmark": "generate",
        "scene": "54 s, 9 clips (5 text, 3 speech, 1 path)",
        "paper_reference": "3.72 s on an RTX 4090 (MOCO Table 3)",
        "model_load_secs": load_secs,
        "models": notes,
        "threads": candle_core::utils::get_num_threads(),
        "cfg": cfg.map_or(json!("the scene's (text 2.5, audio 2.5, trajectory 2.5, details 2)"), |w| json!(w)),
        "runs": runs,
    }))
}

/// Regenerating 5 s (30–35 s) of a 60 s, 6-clip text take against generating the whole
/// take, both at `steps` steps, on the same models (median of 3 runs each after one
/// warm-up). In-painting denoises only the region and its context windows.
pub fn bench_regenerate(models: &Path, steps: usize) -> Result<Value> {
    use crate::moco::inpaint::{context_frames, Inpaint};
    use crate::moco::sampler::generate_inpainted;
    let scratch = tempfile_dir()?;
    let (m, notes) = bench_models(models, &scratch)?;
    let prompts = [
        "a person walks forward",
        "a person waves the right hand",
        "a person walks in a circle",
        "a person stands and talks with their hands",
        "a person jogs forward",
        "a person turns around and walks back",
    ];
    let mut scene = Scene::with_sampler(60.0, Sampler::Full, steps);
    for (k, p) in prompts.iter().enumerate() {
        scene
            .conditions
            .push(SceneCondition::text(p, k as f32 * 10.0, (k + 1) as f32 * 10.0));
    }
    let cancel = AtomicBool::new(false);
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut whole = Vec::new();
    let mut kept = None;
    let mut whole_timings = serde_json::Map::new();
    for _ in 0..4 {
        let t = Instant::now();
        let g = generate(&scene, &m, &mut |_, _| {}, &cancel)?;
        whole.push(t.elapsed().as_secs_f64());
        whole_timings = timings_json(&g, true);
        kept = Some(g.motion);
    }
    whole.remove(0);
    let kept = kept.context("no take generated")?;
    let inpaint = Inpaint::region_secs(kept, 30.0, 35.0, Vec::new())?;
    let mut again = scene.clone();
    again.seed = 1;
    let mut region = Vec::new();
    let mut region_timings = serde_json::Map::new();
    for _ in 0..4 {
        let t = Instant::now();
        let g = generate_inpainted(&again, &m, &inpaint, &mut |_, _| {}, &cancel)?;
        region.push(t.elapsed().as_secs_f64());
        region_timings = timings_json(&g, true);
    }
    region.remove(0);
    let _ = std::fs::remove_dir_all(&scratch);
    let (w, r) = (median(whole.clone()), median(region.clone()));
    Ok(json!({
        "benchmark": "regenerate",
        "scene": "60 s, 6 text clips",
        "steps": steps,
        "region_secs": [30.0, 35.0],
        "context_frames_each_side": context_frames(100),
        "whole_take_secs": w,
        "whole_take_runs_secs": whole,
        "whole_take_per_denoiser_secs": whole_timings,
        "regenerate_per_denoiser_secs": region_timings,
        "regenerate_region_secs": r,
        "regenerate_region_runs_secs": region,
        "region_over_whole": r / w,
        "target": "at most 0.25",
        "models": notes,
        "threads": candle_core::utils::get_num_threads(),
    }))
}

fn tempfile_dir() -> Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("moco-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

/// Seconds to load the bundled models: `Models::load` as a whole (the editor's and
/// `moco generate`'s start-up) and each part, median of `repeats` timed loads after a
/// first that warms the file cache (reported apart).
pub fn bench_load(models: &Path, repeats: usize) -> Result<Value> {
    let dev = Device::Cpu;
    let time = |f: &mut dyn FnMut() -> bool| -> (f64, f64, bool) {
        let t = Instant::now();
        let ok = f();
        let first = t.elapsed().as_secs_f64();
        let mut v: Vec<f64> = (0..repeats.max(1))
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect();
        v.sort_by(f64::total_cmp);
        (first, v[v.len() / 2], ok)
    };
    let mut parts = Vec::new();
    let (first, median, _) = time(&mut || {
        let m = Models::load(models);
        m.t2m.get().is_some()
    });
    parts.push(json!({"what": "Models::load (t2m, s2g, t2v, s2d, MiniLM, Silero)", "first_secs": first, "median_secs": median}));
    for name in ["t2m", "s2g", "t2v", "s2d"] {
        let dir = models.join(name);
        let (first, median, ok) = time(&mut || crate::model::checkpoint::Checkpoint::load(&dir, &dev).is_ok());
        parts.push(json!({"what": name, "loaded": ok, "first_secs": first, "median_secs": median}));
    }
    let (first, median, ok) = time(&mut || TextEncoder::load_default().is_ok());
    parts.push(json!({"what": "MiniLM text encoder", "loaded": ok, "first_secs": first, "median_secs": median}));
    let (first, median, ok) = time(&mut || SileroVad::load(&default_weights()).is_ok());
    parts.push(json!({"what": "Silero VAD", "loaded": ok, "first_secs": first, "median_secs": median}));
    let ev = models.join("evaluator");
    let (first, median, ok) = time(&mut || crate::model::evaluator::Evaluator::load(&ev).is_ok());
    parts.push(json!({"what": "evaluator", "loaded": ok, "first_secs": first, "median_secs": median}));
    Ok(json!({
        "benchmark": "load",
        "models": crate::eval::record::recorded_path(models),
        "repeats": repeats,
        "parts": parts,
        "peak_memory_mib": peak_memory_mib(),
    }))
}

/// What `moco bench long` generates: an hour-long (by default) scene of text clips,
/// optionally with a drawn path and a speech clip over long spans.
#[derive(Clone, Debug)]
pub struct LongScene {
    pub duration_secs: f32,
    pub clips: usize,
    /// A drawn path (a zigzag walk) over the first this many seconds; 0: none.
    pub path_secs: f32,
    /// A speech clip over the first `speech_secs` seconds (silence past the file's end).
    pub speech: Option<PathBuf>,
    pub speech_secs: f32,
}

/// The prompts the long scene's clips cycle through.
const LONG_PROMPTS: [&str; 8] = [
    "a person walks forward",
    "a person jogs",
    "a person waves the right hand",
    "a person sits down",
    "a person jumps",
    "a person turns around",
    "a person stretches",
    "a person dances",
];

impl LongScene {
    /// The scene: `clips` text clips of equal length back to back, then the path and
    /// the speech clip.
    pub fn scene(&self) -> Scene {
        let mut s = Scene::new(self.duration_secs);
        s.seed = 1;
        let clips = self.clips.max(1);
        let clip_secs = self.duration_secs / clips as f32;
        for k in 0..clips {
            let prompt = LONG_PROMPTS[k % LONG_PROMPTS.len()];
            s.conditions.push(SceneCondition::text(
                prompt,
                k as f32 * clip_secs,
                (k + 1) as f32 * clip_secs,
            ));
        }
        let path_secs = self.path_secs.min(self.duration_secs);
        if path_secs > 0.0 {
            // A zigzag at walking pace (1.2 m/s), a corner every 10 s.
            let legs = (path_secs / 10.0).ceil().max(1.0) as usize;
            let points = (0..=legs).map(|k| [12.0 * (k % 2) as f32, -12.0 * k as f32]).collect();
            s.conditions.push(SceneCondition {
                kind: ConditionKind::Trajectory { points },
                start_secs: 0.0,
                end_secs: path_secs,
                parts: vec![],
                cfg: None,
            });
        }
        if let Some(audio) = &self.speech {
            let secs = self.speech_secs.min(self.duration_secs);
            s.conditions.push(SceneCondition::speech(audio, 0.0, 0.0, secs));
        }
        s
    }
}

/// Resets the process's peak resident size (VmHWM) to its current size, so the next
/// stage's peak is its own; false where the kernel does not allow it.
fn reset_peak_memory() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// `moco bench long`: the longest scenes in bounded memory. Generates `long`'s scene as
/// `moco generate` does and exports it (npz, then glb), reporting seconds and peak
/// resident memory per stage and seconds per minute of motion.
pub fn bench_long(models: &Path, long: &LongScene, command: &str) -> Result<Value> {
    let scene = long.scene();
    scene.validate().map_err(|e| anyhow::anyhow!("the long scene: {e}"))?;
    let mut stages = Vec::new();
    let mut stage = |name: &str, secs: f64, per_stage_peak: bool, extra: Value| {
        let mut v = json!({
            "stage": name,
            "secs": secs,
            "peak_rss_mb": peak_memory_mib(),
            "peak_is_this_stage_own": per_stage_peak,
        });
        if let (Some(o), Value::Object(e)) = (v.as_object_mut(), extra) {
            o.extend(e);
        }
        stages.push(v);
        reset_peak_memory()
    };
    let started = Instant::now();
    let t = Instant::now();
    let m = Models::for_scene(models, &scene)?;
    let mut own = stage("load models", t.elapsed().as_secs_f64(), false, json!({}));
    let t = Instant::now();
    let passes: Vec<Value> = crate::moco::sampler::forward_passes(&scene, &m)?
        .iter()
        .map(|p| {
            json!({
                "denoiser": p.denoiser,
                "crops": p.crops,
                "rows": p.rows,
                "passes_per_step": p.passes,
                "max_crops_per_pass": p.max_crops_per_pass,
                "max_rows_per_pass": p.max_rows_per_pass,
            })
        })
        .collect();
    own = stage(
        "plan (forward passes)",
        t.elapsed().as_secs_f64(),
        own,
        json!({ "forward_passes": passes }),
    );
    let cancel = AtomicBool::new(false);
    let t = Instant::now();
    let g = generate(&scene, &m, &mut |_, _| {}, &cancel)?;
    let generate_secs = t.elapsed().as_secs_f64();
    let parts: serde_json::Map<String, Value> = g.timings.iter().map(|(k, v)| (k.to_string(), json!(v))).collect();
    own = stage("generate", generate_secs, own, json!({ "parts_secs": parts }));
    let settings = crate::project::ExportSettings::default();
    let t = Instant::now();
    let face = crate::moco::face::scene_face_curves(&scene, &g.motion, m.vad.as_ref(), settings.fps)?;
    own = stage("face curves", t.elapsed().as_secs_f64(), own, json!({}));
    let scratch = tempfile_dir()?;
    let mut sizes = serde_json::Map::new();
    for ext in ["npz", "glb"] {
        let out = scratch.join(format!("long.{ext}"));
        let loaded = crate::export::take::Loaded {
            face_curves: Some(&face),
            ..Default::default()
        };
        let t = Instant::now();
        crate::export::take::export_take(&out, &g.motion, &settings, loaded, "take")?;
        let secs = t.elapsed().as_secs_f64();
        let bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
        sizes.insert(ext.to_string(), json!(bytes));
        own = stage(&format!("export {ext}"), secs, own, json!({ "bytes": bytes }));
    }
    let _ = std::fs::remove_dir_all(&scratch);
    let wall_secs = started.elapsed().as_secs_f64();
    let motion_secs = g.motion.duration_secs() as f64;
    let peak = stages
        .iter()
        .filter_map(|s| s["peak_rss_mb"].as_f64())
        .fold(0.0f64, f64::max);
    let minutes = (motion_secs / 60.0).max(1e-9);
    Ok(json!({
        "benchmark": "long",
        "command": command,
        "date": super::record::iso_utc(&crate::project::file::utc_stamp(std::time::SystemTime::now())),
        "scene": {
            "duration_secs": long.duration_secs,
            "text_clips": long.clips,
            "prompts": LONG_PROMPTS.len(),
            "path_secs": long.path_secs,
            "speech": long.speech.as_deref().map(crate::eval::record::recorded_path),
            "speech_secs": long.speech.as_ref().map(|_| long.speech_secs),
            "sampler": scene.sampler.name(),
            "steps": scene.steps,
        },
        "frames": g.motion.frame_count(),
        "motion_secs": motion_secs,
        "wall_secs": wall_secs,
        "secs_per_motion_minute": wall_secs / minutes,
        "generate_secs_per_motion_minute": generate_secs / minutes,
        "peak_rss_mb": peak,
        "target": "peak RSS at most 1024 MB for the longest scene accepted (limits::MAX_DURATION_SECS)",
        "max_crops_per_forward": crate::moco::sampler::MAX_CROPS_PER_FORWARD,
        "stages": stages,
        "threads": candle_core::utils::get_num_threads(),
    }))
}
