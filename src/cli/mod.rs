//! The `moco` command line: what each command does (flags in args.rs).

mod args;

pub use args::{AssetsCommand, BenchCommand, Cli, Command, DatasetCommand, EncodeCommand, EvalCommand};

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::body::Skeleton;
use crate::motion::Motion;

/// The animation name in the CLI's glTF files (the clip name game engines show).
const ANIMATION_NAME: &str = "take";

/// Loads a motion file onto our skeleton, by extension.
pub fn load_motion(path: &Path, skeleton: &Skeleton) -> Result<Motion> {
    Ok(crate::motion::load_motion_file(path, skeleton)?)
}

/// `--window-secs` of the speech evaluations: the windows their takes are cut into.
fn check_window_secs(window_secs: f32) -> Result<()> {
    crate::limits::check_range("--window-secs", window_secs, 2.0, 60.0, "s").map_err(|e| anyhow::anyhow!("{e}"))
}

/// `--parts legs,right_arm`: body part names, each checked.
fn parse_parts(names: &[String]) -> Result<Vec<crate::body::BodyPart>> {
    names
        .iter()
        .map(|n| {
            crate::body::BodyPart::from_name(n.trim()).ok_or_else(|| {
                let all: Vec<&str> = crate::body::BodyPart::ALL.iter().map(|p| p.name()).collect();
                anyhow::anyhow!("--parts: unknown body part {n:?}; allowed: {}", all.join(", "))
            })
        })
        .collect()
}

/// The take `--from` names, with `--region` (seconds) and `--parts`, checked against
/// the scene before any denoising.
fn kept_take(
    path: &Path,
    region: &[f32],
    parts: Vec<crate::body::BodyPart>,
    scene: &crate::moco::scene::Scene,
) -> Result<crate::moco::inpaint::Inpaint> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ext != "npz" {
        bail!(
            "--from {}: a take to regenerate must be an .npz on our SMPL-X skeleton (as `moco generate --out take.npz` writes); a .{ext} would be retargeted from another skeleton",
            path.display()
        );
    }
    let kept = crate::motion::npz::load_take(path).map_err(|e| anyhow::anyhow!("--from {e}"))?;
    if let Err(e) = crate::moco::inpaint::check_take_length(&kept, scene) {
        bail!("--from {}: {e}", path.display());
    }
    let [start, end] = region else {
        bail!("--region: give START_SECS END_SECS");
    };
    crate::moco::inpaint::Inpaint::region_secs(kept, *start, *end, parts)
        .map_err(|e| anyhow::anyhow!("--region {start} {end}: {e}"))
}

/// `--steps` (and the like) within the sampler's bounds, the flag named.
fn check_steps(flag: &str, steps: usize) -> Result<()> {
    use crate::limits::{MAX_STEPS, MIN_STEPS};
    if !(MIN_STEPS..=MAX_STEPS).contains(&steps) {
        bail!("{flag} {steps}: allowed: {MIN_STEPS} to {MAX_STEPS} diffusion steps");
    }
    Ok(())
}

/// An output path checked before the work that fills it, the flag named.
fn check_out(flag: &str, path: &Path) -> Result<()> {
    crate::fsio::check_output_path(path).map_err(|e| anyhow::anyhow!("{flag} {e}"))
}

/// Refuses a scene path that is no regular file (a pipe would block the reader).
fn check_input(path: &Path) -> Result<()> {
    crate::fsio::open_regular(path)
        .map(drop)
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// `--models DIR`, or the data root's models.
fn models_or_default(m: Option<PathBuf>) -> PathBuf {
    m.unwrap_or_else(crate::resources::models_dir)
}

/// `moco train`: a denoiser (or a student of one) from the shards.
fn run_train(mut args: crate::model::train::TrainArgs) -> Result<()> {
    if args.distill.is_some() && args.distill_cfg.is_none() {
        // A student folds in the guidance scenes sample its kind with.
        let w = crate::moco::scene::CfgWeights::default();
        args.distill_cfg = args.model.denoiser().map(|k| match k {
            crate::model::denoiser::ModelKind::T2m => w.text,
            crate::model::denoiser::ModelKind::S2g => w.audio,
            crate::model::denoiser::ModelKind::T2v => w.trajectory,
            crate::model::denoiser::ModelKind::S2d => w.details,
        } as f64);
    }
    if let Some(t) = args.threads {
        // candle's CPU kernels size their pool from this, read on first use.
        std::env::set_var("RAYON_NUM_THREADS", t.to_string());
    }
    let r = crate::model::train::train(&args)?;
    println!(
        "trained {} steps: train loss {:.4}, validation loss {}; checkpoint in {}",
        r.steps,
        r.train_loss,
        r.val_loss.map(|v| format!("{v:.4}")).unwrap_or_else(|| "n/a".into()),
        r.out.display()
    );
    Ok(())
}

/// `moco paths`: where the data root is and why.
fn print_paths() -> Result<()> {
    let d = crate::resources::data_root();
    let models = d.models();
    let assets = d.assets();
    let state = |p: &Path| if p.is_dir() { "" } else { " (missing)" };
    println!("data root: {} ({})", d.root.display(), d.source);
    println!("models: {}{}", models.display(), state(&models));
    println!("assets: {}{}", assets.display(), state(&assets));
    if !models.is_dir() || !assets.is_dir() {
        println!("to fix: {}", crate::resources::FIX);
    }
    Ok(())
}

/// Runs the command line; no subcommand opens the editor.
pub fn run(cli: Cli) -> Result<()> {
    if let Some(dir) = cli.data_dir {
        crate::resources::set_data_dir(dir);
    }
    match cli.command {
        None => crate::app::run_editor(None, false, Default::default(), None),
        Some(Command::Paths) => print_paths(),
        Some(c @ Command::Assets { .. }) => run_assets(c),
        Some(c @ Command::Edit { .. }) => run_edit(c),
        Some(Command::Dataset {
            command: DatasetCommand::Build(args),
        }) => {
            let summary = crate::dataset::build(&args)?;
            println!("{}", summary.report());
            Ok(())
        }
        Some(Command::Dataset {
            command: DatasetCommand::Library(args),
        }) => {
            let text = crate::encode::text::TextEncoder::load_default()?;
            if let Some(q) = &args.query {
                let v = crate::moco::library::query_library(&args, q, &text)?;
                println!("{}", serde_json::to_string_pretty(&v)?);
                return Ok(());
            }
            let summary = crate::moco::library::build_library(&args, &text)?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
            Ok(())
        }
        Some(Command::Pack { checkpoint, out }) => {
            let (before, after) = crate::model::checkpoint::pack_half(&checkpoint, &out)?;
            println!(
                "packed {} into {}: weights {:.1} MB -> {:.1} MB (f16)",
                checkpoint.display(),
                out.display(),
                before as f64 / 1e6,
                after as f64 / 1e6
            );
            Ok(())
        }
        Some(Command::Train(args)) => run_train(args),
        Some(Command::Encode {
            command: EncodeCommand::Text { text },
        }) => {
            let t0 = std::time::Instant::now();
            let enc = crate::encode::text::TextEncoder::load_default()?;
            let load_secs = t0.elapsed().as_secs_f32();
            let t1 = std::time::Instant::now();
            let e = enc.embed(&text)?;
            let norm: f32 = e.iter().map(|v| v * v).sum::<f32>().sqrt();
            println!("prompt: {text:?}");
            println!("tokens: {:?}", enc.token_ids(&text)?);
            println!(
                "embedding: {} dims, norm {norm:.6}, first 8 {:?}",
                e.len(),
                &e[..8.min(e.len())]
            );
            println!(
                "model load {:.3} s, encode {:.1} ms",
                load_secs,
                t1.elapsed().as_secs_f64() * 1e3
            );
            Ok(())
        }
        Some(Command::Encode {
            command: EncodeCommand::Audio { file },
        }) => {
            let t0 = std::time::Instant::now();
            let clip = crate::encode::audio::load_audio(&file)?;
            let vad = crate::encode::vad::SileroVad::load(&crate::encode::vad::default_weights());
            if let Err(e) = &vad {
                eprintln!("note: {e}; using the energy VAD");
            }
            let f = crate::encode::audio::analyze(&clip, vad.as_ref().ok())?;
            println!(
                "{}: {:.2} s (source {} Hz, {} channel(s)) → {} frames at 20 fps × {} features",
                file.display(),
                clip.duration_secs(),
                clip.source_rate,
                clip.source_channels,
                f.frames,
                crate::encode::AUDIO_FEATURE_DIM
            );
            let secs = clip.duration_secs().max(1e-3);
            println!(
                "onsets: {} ({:.1} per second), first {:?}",
                f.onsets_secs.len(),
                f.onsets_secs.len() as f32 / secs,
                &f.onsets_secs[..f.onsets_secs.len().min(8)]
            );
            let speech: f32 = f.speech_segments.iter().map(|(a, b)| b - a).sum();
            println!(
                "speech ({}): {} segments, {:.1} s of {:.1} s",
                if f.silero { "Silero VAD" } else { "energy VAD" },
                f.speech_segments.len(),
                speech,
                secs
            );
            for (a, b) in f.speech_segments.iter().take(12) {
                println!("  {a:7.2} – {b:7.2} s");
            }
            println!("took {:.2} s", t0.elapsed().as_secs_f32());
            Ok(())
        }
        Some(c @ Command::Generate { .. }) => run_generate(c),
        Some(c @ Command::Eval { .. }) => run_eval(c),
        Some(c @ Command::Bench { .. }) => run_bench(c),
        Some(c @ Command::Export { .. }) => run_export(c),
        Some(c @ Command::Stick { .. }) => run_stick(c),
    }
}

/// `moco assets face`: the default face shapes, written and previewed.
fn run_assets(command: Command) -> Result<()> {
    let Command::Assets {
        command: AssetsCommand::Face { out, preview },
    } = command
    else {
        bail!("run_assets runs Command::Assets only");
    };
    let assets = crate::resources::assets_dir();
    let (face, marks) = crate::body::character::Character::generate_default_face(&assets)?;
    let out = out.unwrap_or_else(|| crate::body::face::default_face_path(&assets));
    check_out("--out", &out)?;
    crate::fsio::write_atomic(&out, &face.to_bytes())?;
    println!(
        "mouth centre {:.3?} m, half width {:.1} mm; eyes {:.3?} (radius {:.1} mm), lid openings {:.1} / {:.1} mm",
        marks.mouth_centre.to_array(),
        marks.mouth_half_width_m * 1000.0,
        [marks.eyes[0].0.to_array(), marks.eyes[1].0.to_array()],
        marks.eyes[0].1 * 1000.0,
        marks.eye_opening_m[0] * 1000.0,
        marks.eye_opening_m[1] * 1000.0
    );
    for s in &face.shapes {
        let max = s.deltas.iter().map(|(_, d)| d.length()).fold(0.0f32, f32::max);
        println!(
            "{:16} {:5} vertices, largest offset {:.1} mm",
            s.name,
            s.deltas.len(),
            max * 1000.0
        );
    }
    println!(
        "{} shapes on {} vertices → {}",
        face.shapes.len(),
        face.vertex_count,
        out.display()
    );
    if let Some(dir) = preview {
        let mut c = crate::body::character::Character::default_human(&assets)?;
        c.face = Some(face);
        let files = crate::render::morph::render_face_previews(&c, &dir).map_err(|e| anyhow::anyhow!(e))?;
        println!("previews: {}", files.len());
    }
    Ok(())
}

/// No output of `moco generate` is one of its inputs (the scene, `--from`, an audio clip).
fn check_generate_paths(
    scene: &Path,
    out: &Path,
    stick: &Option<PathBuf>,
    face_curves: &Option<PathBuf>,
    from: &Option<PathBuf>,
    sc: &crate::moco::scene::Scene,
) -> Result<()> {
    let mut outputs = vec![("--out", out)];
    outputs.extend(stick.as_deref().map(|p| ("--stick", p)));
    outputs.extend(face_curves.as_deref().map(|p| ("--face-curves", p)));
    let mut inputs = vec![("the scene", scene)];
    inputs.extend(from.as_deref().map(|p| ("--from", p)));
    let audio: Vec<&Path> = sc.conditions.iter().filter_map(|c| c.kind.audio_file()).collect();
    inputs.extend(audio.iter().map(|p| ("an audio clip", *p)));
    crate::fsio::check_distinct(&outputs, &inputs)?;
    Ok(())
}

/// `--face-curves PATH`: the take's face curves as CSV or JSON.
fn write_face_curves(path: &Path, face: &crate::encode::face::FaceCurves) -> Result<()> {
    let bytes = match path.extension().and_then(|e| e.to_str()) {
        Some("csv") => face.to_csv().into_bytes(),
        Some("json") => serde_json::to_vec_pretty(&face.to_json())?,
        _ => bail!("--face-curves {}: write .csv or .json", path.display()),
    };
    check_out("--face-curves", path)?;
    crate::fsio::write_atomic(path, &bytes)?;
    Ok(())
}

/// What each text clip of the take drew on from the motion library.
fn print_references(sc: &crate::moco::scene::Scene, references: &[crate::moco::library::Drawn]) {
    for d in references {
        // Conditions past the scene's own are the sampler's implied walks and stances.
        let label = match sc.conditions.get(d.condition) {
            Some(c) => c.label(d.condition),
            None => "an implied walk or stance".to_string(),
        };
        println!(
            "  {} drew on capture {}{} from {:.1} s, \"{}\" (similarity {:.2})",
            label,
            d.clip,
            if d.mirrored { " (mirrored)" } else { "" },
            d.from_secs,
            d.caption,
            d.similarity
        );
    }
}

/// `moco generate`: a scene file to a take (or a region of one regenerated).
fn run_generate(command: Command) -> Result<()> {
    let Command::Generate {
        scene,
        out,
        seed,
        steps,
        sampler,
        variant,
        smoothing_hz,
        no_foot_cleanup,
        speech_model,
        models,
        stick,
        face_curves,
        in_place,
        from,
        region,
        parts,
    } = command
    else {
        bail!("run_generate runs Command::Generate only");
    };
    let skeleton = Skeleton::rest();
    if let Some(s) = steps {
        check_steps("--steps", s)?;
    }
    let parts = parse_parts(&parts)?;
    if let Some(f) = &from {
        check_input(f).map_err(|e| anyhow::anyhow!("--from: {e}"))?;
    }
    // Before the generation, not after it: a bad folder would waste the run.
    check_out("--out", &out)?;
    crate::export::take::format_of(&out)?;
    if let Some(png) = &stick {
        check_out("--stick", png)?;
    }
    check_input(&scene)?;
    let mut sc = crate::moco::scene::Scene::load(&scene)?;
    check_generate_paths(&scene, &out, &stick, &face_curves, &from, &sc)?;
    if let Some(s) = seed {
        sc.seed = s;
    }
    if let Some(s) = steps {
        sc.steps = s;
    }
    if let Some(s) = sampler {
        // Another sampler without --steps: that sampler's own step count.
        if steps.is_none() && s != sc.sampler {
            sc.steps = s.default_steps();
        }
        sc.sampler = s;
    }
    if let Some(v) = variant {
        sc.variant = v;
    }
    if let Some(hz) = smoothing_hz {
        sc.smoothing_hz = Some(hz);
        sc.validate().map_err(|e| anyhow::anyhow!("--smoothing-hz: {e}"))?;
    }
    if no_foot_cleanup {
        sc.foot_cleanup = false;
    }
    if let Some(dir) = speech_model {
        sc.speech_model = Some(dir);
    }
    let t0 = std::time::Instant::now();
    let m = crate::moco::sampler::Models::for_scene(&models_or_default(models), &sc)?;
    let bar = indicatif::ProgressBar::new(sc.steps as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} step {pos}/{len} [{elapsed_precise} < {eta_precise}]")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let cancel = std::sync::atomic::AtomicBool::new(false);
    let mut progress = |k: usize, n: usize| {
        bar.set_length(n as u64);
        bar.set_position(k as u64);
    };
    let mut g = match (from, region) {
        (Some(take), Some(region)) => {
            let inpaint = kept_take(&take, &region, parts, &sc)?;
            crate::moco::sampler::generate_inpainted(&sc, &m, &inpaint, &mut progress, &cancel)?
        }
        _ => crate::moco::sampler::generate(&sc, &m, &mut progress, &cancel)?,
    };
    bar.finish_and_clear();
    // The take's features are not exported; an hour's are ~140 MB, freed before
    // the export's own buffers.
    g.body = Vec::new();
    g.details = Vec::new();
    let settings = crate::project::ExportSettings {
        in_place,
        ..Default::default()
    };
    let face = crate::moco::face::scene_face_curves(&sc, &g.motion, m.vad.as_ref(), settings.fps)?;
    if let Some(path) = &face_curves {
        write_face_curves(path, &face)?;
    }
    let loaded = crate::export::take::Loaded {
        face_curves: Some(&face),
        looped: sc.looped,
        ..Default::default()
    };
    crate::export::take::export_take(&out, &g.motion, &settings, loaded, ANIMATION_NAME)?;
    if let Some(png) = stick {
        crate::render::stick::render_stick_png(&g.motion, &skeleton, 8, &png)
            .with_context(|| format!("writing {}", png.display()))?;
    }
    println!(
        "{}: {} frames ({:.1} s) in {:.1} s → {}",
        scene.display(),
        g.motion.frame_count(),
        g.motion.duration_secs(),
        t0.elapsed().as_secs_f32(),
        out.display()
    );
    print_references(&sc, &g.references);
    Ok(())
}

/// `moco eval`: the Table 1 benchmark, or one of the evaluations, as JSON on stdout.
fn run_eval(command: Command) -> Result<()> {
    let Command::Eval { what, benchmark } = command else {
        bail!("run_eval runs Command::Eval only");
    };
    if let Some(t) = benchmark.threads {
        // candle's CPU kernels size their pool from this, read on first use.
        std::env::set_var("RAYON_NUM_THREADS", t.to_string());
    }
    let Some(what) = what else {
        let Some(dir) = benchmark.benchmark.clone() else {
            bail!("moco eval: give --benchmark DIR (from `moco eval build-benchmark --out DIR`) or a subcommand (see --help)");
        };
        let v = crate::eval::benchmark::run_benchmark(&benchmark, &dir)?;
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    };
    let mut v = match what {
        EvalCommand::BuildBenchmark(args) => {
            let m = crate::eval::benchmark::build_benchmark(&args)?;
            serde_json::json!({
                "built": args.out.display().to_string(),
                "items": m.items.len(),
                "vad": m.vad,
                "secs": m.items.iter().map(|i| i.duration_secs).sum::<f32>(),
            })
        }
        EvalCommand::ValLoss { models, data } => crate::eval::checks::eval_val_loss(&models_or_default(models), data)?,
        c @ EvalCommand::Trajectory { .. } => eval_trajectory(c)?,
        c @ EvalCommand::Vocabulary { .. } => eval_vocabulary(c)?,
        EvalCommand::Voices {
            models,
            audio,
            secs,
            steps,
            seeds,
            resamples,
        } => {
            check_steps("--steps", steps)?;
            crate::limits::check_range("--secs", secs, 1.0, crate::limits::MAX_DURATION_SECS, "s")
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            if seeds as usize > crate::limits::MAX_BENCHMARK_SEEDS
                || !(10..=crate::limits::MAX_BOOTSTRAP_RESAMPLES).contains(&resamples)
            {
                anyhow::bail!(
                    "--seeds must be 1–{} and --resamples 10–{}",
                    crate::limits::MAX_BENCHMARK_SEEDS,
                    crate::limits::MAX_BOOTSTRAP_RESAMPLES
                );
            }
            crate::eval::voices::eval_voices(&models_or_default(models), &audio, secs, steps, seeds, resamples)?
        }
        EvalCommand::GestureSync {
            speech,
            window_secs,
            shifts,
            resamples,
        } => {
            check_window_secs(window_secs)?;
            if !(1..=64).contains(&shifts) || !(10..=crate::limits::MAX_BOOTSTRAP_RESAMPLES).contains(&resamples) {
                anyhow::bail!(
                    "--shifts must be 1–64 and --resamples 10–{}",
                    crate::limits::MAX_BOOTSTRAP_RESAMPLES
                );
            }
            crate::eval::gesture::eval_gesture_sync(&speech, window_secs, shifts, resamples)?
        }
        c @ EvalCommand::SpeechModels { .. } => eval_speech_models(c)?,
        EvalCommand::Compose {
            models,
            audio,
            secs,
            steps,
            seeds,
        } => {
            check_steps("--steps", steps)?;
            crate::eval::checks::eval_compose(&models_or_default(models), &audio, secs, steps, seeds)?
        }
    };
    crate::eval::record::stamp(&mut v);
    println!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

/// `moco bench`: one speed benchmark, as JSON on stdout.
fn run_bench(command: Command) -> Result<()> {
    let Command::Bench { what } = command else {
        bail!("run_bench runs Command::Bench only");
    };
    let mut v = match what {
        BenchCommand::Editor { audio, frames } => crate::app::bench_editor(&audio, frames)?,
        BenchCommand::Encode { audio } => crate::eval::bench::bench_encode(&audio)?,
        BenchCommand::Load { models, repeats } => crate::eval::bench::bench_load(&models_or_default(models), repeats)?,
        BenchCommand::Train {
            models,
            model,
            batch,
            frames,
            steps,
        } => {
            let kind = model
                .denoiser()
                .ok_or_else(|| anyhow::anyhow!("--model: bench train times a denoiser (t2m, s2g, t2v, s2d)"))?;
            if !(1..=256).contains(&batch) || !(2..=1200).contains(&frames) || !(1..=100).contains(&steps) {
                anyhow::bail!("--batch must be 1–256, --frames 2–1200 and --steps 1–100");
            }
            crate::eval::bench::bench_train(&models_or_default(models), kind, batch, frames, steps)?
        }
        BenchCommand::Denoiser { models, frames } => {
            crate::eval::bench::bench_denoiser(&models_or_default(models), frames)?
        }
        BenchCommand::Viewport {
            assets,
            motion,
            width,
            height,
            frames,
        } => {
            let assets = assets.unwrap_or_else(crate::resources::assets_dir);
            crate::render::bench::bench_viewport(&assets, &motion, [width, height], frames)?
        }
        BenchCommand::Regenerate { models, steps } => {
            check_steps("--steps", steps)?;
            crate::eval::bench::bench_regenerate(&models_or_default(models), steps)?
        }
        BenchCommand::Long {
            models,
            duration_secs,
            clips,
            path_secs,
            speech,
            speech_secs,
        } => {
            if !(1..=10_000).contains(&clips) {
                anyhow::bail!("--clips must be 1–10000");
            }
            if let Some(p) = &speech {
                check_input(p).map_err(|e| anyhow::anyhow!("--speech: {e}"))?;
            }
            let long = crate::eval::bench::LongScene {
                duration_secs,
                clips,
                path_secs,
                speech,
                speech_secs,
            };
            // The command as typed, without the program's own path.
            let command = std::iter::once("moco".to_string())
                .chain(std::env::args().skip(1))
                .collect::<Vec<_>>()
                .join(" ");
            crate::eval::bench::bench_long(&models_or_default(models), &long, &command)?
        }
        BenchCommand::Generate {
            models,
            audio,
            steps,
            fast_steps,
            cfg,
        } => {
            for &s in steps.iter().chain(&fast_steps) {
                check_steps("--steps/--fast-steps", s)?;
            }
            crate::eval::bench::bench_generate(&models_or_default(models), &audio, &steps, &fast_steps, cfg)?
        }
    };
    crate::eval::record::stamp(&mut v);
    println!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

/// `moco export`: a take to GLB / glTF / BVH / npz.
fn run_export(command: Command) -> Result<()> {
    let Command::Export {
        input,
        out,
        fps,
        skeleton_only,
        in_place,
        rig,
        bone_map,
        save_bone_map,
    } = command
    else {
        bail!("run_export runs Command::Export only");
    };
    let skeleton = Skeleton::rest();
    crate::limits::check_range("--fps", fps, crate::limits::MIN_FPS, crate::limits::MAX_FPS, "fps")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    check_out("--out", &out)?;
    if let Some(p) = &save_bone_map {
        check_out("--save-bone-map", p)?;
    }
    let mut outputs = vec![("--out", out.as_path())];
    outputs.extend(save_bone_map.as_deref().map(|p| ("--save-bone-map", p)));
    let mut inputs = vec![("the input", input.as_path())];
    inputs.extend(rig.as_deref().map(|p| ("--rig", p)));
    inputs.extend(bone_map.as_deref().map(|p| ("--bone-map", p)));
    crate::fsio::check_distinct(&outputs, &inputs)?;
    let m = load_motion(&input, &skeleton)?;
    let format = crate::export::take::format_of(&out)?;
    if rig.is_some() && format != crate::project::ExportFormat::Glb {
        bail!("{}: a retargeted rig is written as .glb", out.display());
    }
    let settings = crate::project::ExportSettings {
        format,
        fps,
        skeleton_only,
        in_place,
        bone_map: match &bone_map {
            Some(p) => crate::export::rig::BoneMap::load(p)?.bones,
            None => Default::default(),
        },
        rig: rig.clone(),
    };
    // A take of ours keeps its lip-sync: its npz carries the face curves.
    let is_npz = input
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("npz"));
    let extras = if is_npz {
        crate::export::npz::read_take_extras(&input)?
    } else {
        Default::default()
    };
    let face = extras.face.map(|c| {
        let frames = ((m.duration_secs() * fps).round() as usize).max(1);
        c.resampled(fps, frames)
    });
    if face.is_none() && format != crate::project::ExportFormat::Bvh && !skeleton_only {
        println!(
            "{}: no face curves in this take (another tool's file, or one written before takes carried them): the mouth follows the jaw joint only. `moco generate SCENE --out take.npz` keeps the lip-sync.",
            input.display()
        );
    }
    let loaded = crate::export::take::Loaded {
        face_curves: face.as_ref(),
        looped: extras.looped,
        ..Default::default()
    };
    let done = crate::export::take::export_take(&out, &m, &settings, loaded, ANIMATION_NAME)?;
    if let (Some(map), Some(rig_path)) = (&done.bone_map, &rig) {
        if let Some(p) = &save_bone_map {
            map.save(p)?;
        }
        println!(
            "{}: {} of 55 joints drive bones of {} (unmapped: {})",
            input.display(),
            map.bones.len(),
            rig_path.display(),
            map.unmapped().join(", ")
        );
    }
    println!(
        "{}: {} frames at {} fps → {} at {fps} fps",
        input.display(),
        m.frame_count(),
        m.fps,
        out.display()
    );
    Ok(())
}

/// `moco stick`: stick figures of a motion, as a PNG.
fn run_stick(command: Command) -> Result<()> {
    let Command::Stick {
        input,
        out,
        frames,
        span,
        mirror,
    } = command
    else {
        bail!("run_stick runs Command::Stick only");
    };
    let skeleton = Skeleton::rest();
    if !(1..=64).contains(&frames) {
        bail!("--frames {frames}: allowed: 1 to 64 stick figures");
    }
    check_out("--out", &out)?;
    crate::fsio::check_distinct(&[("--out", &out)], &[("the input", &input)])?;
    let mut m = load_motion(&input, &skeleton)?;
    if let Some(span) = span {
        let a = ((span[0] * m.fps) as usize).min(m.frame_count().saturating_sub(1));
        let b = ((span[1] * m.fps).ceil() as usize).clamp(a + 1, m.frame_count());
        m = m.slice(a..b);
    }
    if mirror {
        m = m.mirrored();
    }
    crate::render::stick::render_stick_png(&m, &skeleton, frames, &out)
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{}: {} frames at {} fps → {}",
        input.display(),
        m.frame_count(),
        m.fps,
        out.display()
    );
    Ok(())
}

/// `moco eval trajectory`: Table 4, or the world-space control suites.
fn eval_trajectory(command: EvalCommand) -> Result<serde_json::Value> {
    let EvalCommand::Trajectory {
        models,
        paths,
        steps,
        seed,
        suites,
        audio,
    } = command
    else {
        bail!("eval_trajectory runs EvalCommand::Trajectory only");
    };
    Ok({
        check_steps("--steps", steps)?;
        let models = models_or_default(models);
        let mut suites = suites;
        if suites.iter().any(|s| s == "all") {
            suites = std::iter::once("table4")
                .chain(crate::eval::control::SUITES)
                .map(String::from)
                .collect();
        }
        let mut out = serde_json::Map::new();
        if suites.iter().any(|s| s == "table4") {
            out.insert(
                "table4".into(),
                crate::eval::checks::eval_trajectory(&models, paths, steps, seed)?,
            );
        }
        let rest: Vec<String> = suites.into_iter().filter(|s| s != "table4").collect();
        if !rest.is_empty() {
            out.insert(
                "control".into(),
                crate::eval::control::eval_control(&models, &rest, paths, steps, seed, &audio)?,
            );
        }
        match out.len() {
            1 => out.into_iter().next().map(|(_, v)| v).unwrap_or_default(),
            _ => serde_json::Value::Object(out),
        }
    })
}

/// `moco eval vocabulary`: the action vocabulary, per prompt.
fn eval_vocabulary(command: EvalCommand) -> Result<serde_json::Value> {
    let EvalCommand::Vocabulary {
        models,
        sampler,
        steps,
        seeds,
        cfg_text,
        retrieval,
        library_only,
        only,
        prompts,
        check_real,
        find_spans,
        captions,
        data,
        fixtures,
    } = command
    else {
        bail!("eval_vocabulary runs EvalCommand::Vocabulary only");
    };
    Ok({
        if captions {
            crate::eval::vocabulary::eval_caption_alignment(&data)?
        } else if let Some(secs) = find_spans {
            crate::limits::check_range("--find-spans", secs, 1.0, 60.0, "s").map_err(|e| anyhow::anyhow!("{e}"))?;
            crate::eval::vocabulary::find_spans(secs)?
        } else if check_real {
            crate::eval::vocabulary::check_real(&fixtures)?
        } else {
            let steps = steps.unwrap_or(sampler.default_steps());
            check_steps("--steps", steps)?;
            if !(1..=crate::limits::MAX_BENCHMARK_SEEDS as u64).contains(&seeds) {
                anyhow::bail!("--seeds must be 1–{}", crate::limits::MAX_BENCHMARK_SEEDS);
            }
            if let Some(w) = cfg_text {
                crate::limits::check_range("--cfg-text", w, 0.0, crate::limits::MAX_CFG, "")
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
            }
            if let Some(r) = retrieval {
                crate::limits::check_range("--retrieval", r, 0.0, 1.0, "").map_err(|e| anyhow::anyhow!("{e}"))?;
            }
            let list = match &prompts {
                Some(path) => crate::eval::vocabulary::read_prompts(path)?,
                None => crate::eval::vocabulary::prompts(),
            };
            if library_only {
                crate::eval::vocabulary::eval_library_only(&models_or_default(models), seeds, &list, only.as_deref())?
            } else {
                crate::eval::vocabulary::eval_vocabulary(
                    &models_or_default(models),
                    (sampler, steps, cfg_text, retrieval),
                    seeds,
                    &list,
                    only.as_deref(),
                )?
            }
        }
    })
}

/// `moco eval speech-models`: speech models on one held-out recording.
fn eval_speech_models(command: EvalCommand) -> Result<serde_json::Value> {
    let EvalCommand::SpeechModels {
        models,
        audio,
        motion,
        speech_models,
        secs,
        window_secs,
        seeds,
        sampler,
        steps,
        resamples,
        cfg_audio,
    } = command
    else {
        bail!("eval_speech_models runs EvalCommand::SpeechModels only");
    };
    Ok({
        check_steps("--steps", steps)?;
        if let Some(w) = cfg_audio {
            crate::limits::check_range("--cfg-audio", w, 0.0, crate::limits::MAX_CFG, "")
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        crate::limits::check_range("--secs", secs, 1.0, crate::limits::MAX_DURATION_SECS, "s")
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        check_window_secs(window_secs)?;
        if !(1..=crate::limits::MAX_BENCHMARK_SEEDS as u64).contains(&seeds)
            || !(10..=crate::limits::MAX_BOOTSTRAP_RESAMPLES).contains(&resamples)
        {
            anyhow::bail!(
                "--seeds must be 1–{} and --resamples 10–{}",
                crate::limits::MAX_BENCHMARK_SEEDS,
                crate::limits::MAX_BOOTSTRAP_RESAMPLES
            );
        }
        crate::eval::speech_models::eval_speech_models(&crate::eval::speech_models::SpeechModelsRun {
            audio: &audio,
            motion: motion.as_deref(),
            models: &models_or_default(models),
            speech_models: &speech_models,
            secs,
            window_secs,
            seeds,
            sampler,
            steps,
            resamples,
            cfg_audio,
        })?
    })
}

/// `moco edit`: the editor, optionally generating, regenerating and taking screenshots.
fn run_edit(command: Command) -> Result<()> {
    let Command::Edit {
        file,
        generate,
        shot,
        face_cam,
        regenerate,
        shot_after,
        close_up,
        shot_forming,
    } = command
    else {
        bail!("run_edit runs Command::Edit only");
    };
    let regenerate = regenerate.and_then(|r| match r[..] {
        [start_secs, end_secs] => Some((start_secs, end_secs)),
        _ => None,
    });
    let mut shots = crate::app::Shots::new(shot, regenerate, shot_after);
    shots.close_up_m = close_up.filter(|d| d.is_finite() && *d > 0.1 && *d < 1e3);
    shots.forming = shot_forming
        .into_iter()
        .map(|(step, path)| (step.clamp(0.0, 1e5) as usize, path))
        .collect();
    crate::app::FACE_CAM_AT_START.store(face_cam, std::sync::atomic::Ordering::Relaxed);
    crate::app::run_editor(file, generate, shots, None)
}
