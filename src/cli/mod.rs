//! The `moco` command line.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use crate::body::Skeleton;
use crate::motion::Motion;

#[derive(Parser, Debug)]
#[command(
    name = "moco",
    version,
    about = "MOCO Studio: multi-modal controlled coherent motion synthesis"
)]
pub struct Cli {
    /// Folder holding models/ and assets/ (default: $MOCO_STUDIO_DATA, else
    /// ../share/moco-studio beside the executable, else the source checkout).
    #[arg(long, global = true, value_name = "DIR")]
    pub data_dir: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Open the editor on a project (.moco) or scene (.json); plain `moco` opens the demo.
    Edit {
        file: Option<PathBuf>,
        /// Start generating as soon as the window opens.
        #[arg(long)]
        generate: bool,
        /// After generating, screenshot the window at SECS into PNG, then quit
        /// (repeatable: `--shot 3=a.png --shot 9=b.png`).
        #[arg(long, value_parser = parse_shot)]
        shot: Vec<(f32, PathBuf)>,
        /// Start with the close-up face camera (the viewport's "Face cam").
        #[arg(long)]
        face_cam: bool,
    },
    /// Build training datasets from the shared mocap archives.
    Dataset {
        #[command(subcommand)]
        command: DatasetCommand,
    },
    /// Train a denoiser on dataset shards (resumes an existing --out).
    Train(crate::model::train::TrainArgs),
    /// Run a condition encoder on an input and print what it made.
    Encode {
        #[command(subcommand)]
        command: EncodeCommand,
    },
    /// Generate a scene's motion with MOCO and write it (.glb, .gltf, .bvh or .npz).
    Generate {
        /// A scene file (JSON, schema in README.md).
        scene: PathBuf,
        /// Output file: take.glb / take.gltf (skinned default human, 30 fps), take.bvh
        /// (30 fps) or take.npz (SMPL-X).
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long)]
        steps: Option<usize>,
        #[arg(long, value_enum)]
        variant: Option<crate::moco::scene::Variant>,
        /// Cut-off of the low-pass run over x̂0 (body and fingers) at every step, in Hz (0: off; default: the
        /// scene's, 6 unless it says otherwise).
        #[arg(long)]
        smoothing_hz: Option<f32>,
        /// Leave the feet as sampled (the scene's `foot_cleanup: false`).
        #[arg(long)]
        no_foot_cleanup: bool,
        /// Folder with t2m/, s2g/, t2v/, s2d/ checkpoints (default: the data root's models/).
        #[arg(long)]
        models: Option<PathBuf>,
        /// Also draw stick figures of the result into this PNG.
        #[arg(long)]
        stick: Option<PathBuf>,
        /// Also write the default human's ARKit face curves (jawOpen, mouthFunnel,
        /// eyeBlinkLeft, …) per frame at 30 fps: .csv or .json.
        #[arg(long)]
        face_curves: Option<PathBuf>,
        /// Regenerate only part of this take (.npz of this scene, as `moco generate`
        /// writes it); everything outside --region stays as it is.
        #[arg(long, requires = "region")]
        from: Option<PathBuf>,
        /// The span of --from to regenerate, in seconds.
        #[arg(long, num_args = 2, value_names = ["START_SECS", "END_SECS"], requires = "from")]
        region: Option<Vec<f32>>,
        /// Body parts regenerated in --region (comma-separated: legs, spine, head,
        /// left_arm, right_arm, hands, face); default: the whole body.
        #[arg(long, value_delimiter = ',', requires = "from")]
        parts: Vec<String>,
    },
    /// Export a take file as glTF with the skinned character, BVH or SMPL-X npz, or
    /// retargeted onto your own skinned rig (--rig).
    Export {
        /// A take: .npz (SMPL-X, as `moco generate` writes) or .bvh.
        input: PathBuf,
        /// Output: .glb, .gltf (+ NAME.<content hash>.bin beside it), .bvh or .npz; .glb with --rig.
        #[arg(long)]
        out: PathBuf,
        /// Frame rate of the written keys (the take is resampled).
        #[arg(long, default_value_t = 30.0)]
        fps: f32,
        /// glTF of the skeleton and its animation, without the character's mesh.
        #[arg(long)]
        skeleton_only: bool,
        /// Remove the root's horizontal motion (the take plays on the spot).
        #[arg(long)]
        in_place: bool,
        /// Retarget onto this skinned humanoid (.glb) and write it animated.
        #[arg(long)]
        rig: Option<PathBuf>,
        /// Bone map (JSON) for --rig; default: bones matched by name.
        #[arg(long, requires = "rig")]
        bone_map: Option<PathBuf>,
        /// Also write the bone map used for --rig here, to edit and pass to --bone-map.
        #[arg(long, requires = "rig")]
        save_bone_map: Option<PathBuf>,
    },
    /// Measure speed and memory; prints JSON.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Evaluate the bundled models; prints JSON. `moco eval --benchmark DIR` scores MOCO
    /// and the baselines on a benchmark from `moco eval build-benchmark` (Table 1).
    #[command(args_conflicts_with_subcommands = true)]
    Eval {
        #[command(subcommand)]
        what: Option<EvalCommand>,
        #[command(flatten)]
        benchmark: crate::eval::benchmark::RunBenchmarkArgs,
    },
    /// Print where the models and assets are read from, and why there.
    Paths,
    /// Make the assets generated from the default human's mesh.
    Assets {
        #[command(subcommand)]
        command: AssetsCommand,
    },
    /// Render a motion file (BVH or BEAT2 .npz) as stick-figure PNGs, retargeted onto the
    /// SMPL-X skeleton, for checking by eye.
    Stick {
        /// A .bvh or .npz file.
        input: PathBuf,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Number of frames to draw.
        #[arg(long, default_value_t = 6)]
        frames: usize,
        /// First and last second to draw (default: the whole clip).
        #[arg(long, num_args = 2, value_names = ["START_SECS", "END_SECS"])]
        span: Option<Vec<f32>>,
        /// Mirror left/right before drawing.
        #[arg(long)]
        mirror: bool,
    },
}

#[derive(Subcommand, Debug)]
pub enum AssetsCommand {
    /// Generate the default human's ARKit face shapes (jawOpen, mouthFunnel,
    /// eyeBlinkLeft, …) from its mesh and the default rig's face weights.
    Face {
        /// Output (default: the data root's assets/face/default_human_face.bin).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also render the neutral face and each shape into this folder (PNGs).
        #[arg(long)]
        preview: Option<PathBuf>,
    },
}

#[derive(Subcommand, Debug)]
pub enum EncodeCommand {
    /// Embed a prompt with the text encoder and print a summary.
    Text {
        /// The prompt.
        text: String,
    },
    /// Load an audio file and print its features, onsets and speech segments.
    Audio {
        /// A WAV, MP3, FLAC or OGG file.
        file: PathBuf,
    },
}

#[derive(Subcommand, Debug)]
pub enum EvalCommand {
    /// Build the multi-modal benchmark (paper appendix F) from the held-out split:
    /// scene files, speech cuts and benchmark.json.
    BuildBenchmark(crate::eval::benchmark::BuildBenchmarkArgs),
    /// Validation loss of each bundled denoiser vs. a freshly initialised one.
    ValLoss {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        /// Shards from `moco dataset build` (default ~/.cache/moco-studio/shards).
        #[arg(long)]
        data: Option<PathBuf>,
    },
    /// Trajectory errors (the paper's Table 4) over random paths, with and without the
    /// root solve; with `--suites`, world-space control: long and late paths, a loop and
    /// a figure-8, waypoints, pose keys and targets, speech alone, feet before/after.
    Trajectory {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, default_value_t = 20)]
        paths: usize,
        #[arg(long, default_value_t = 20)]
        steps: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Comma-separated: table4, paths6, paths12, paths30, late, loop, figure8,
        /// waypoints, keys, speech (or `all`).
        #[arg(long, default_value = "table4", value_delimiter = ',')]
        suites: Vec<String>,
        /// Speech for the `speech` suite.
        #[arg(long, default_value = "tests/fixtures/beat2_scott_20s.wav")]
        audio: PathBuf,
    },
    /// Text + speech: legs near text-only, arm energy following the speech.
    Compose {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, default_value = "../shared/data/beat2/2_scott_0_2_2.wav")]
        audio: PathBuf,
        /// Length of the scene (from the start of the audio).
        #[arg(long, default_value_t = 10.0)]
        secs: f32,
        #[arg(long, default_value_t = 20)]
        steps: usize,
        #[arg(long, default_value_t = 3)]
        seeds: u64,
    },
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Seconds to encode one minute of audio and one prompt.
    Encode {
        #[arg(long, default_value = "../shared/data/beat2/2_scott_0_1_1.wav")]
        audio: PathBuf,
    },
    /// Each denoiser's ms per frame (with CFG) at batch 1 and 32, parameters, FLOPs.
    Denoiser {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, default_value_t = 120)]
        frames: usize,
    },
    /// Seconds to load the bundled models (`Models::load`) and the evaluator.
    Load {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        /// Timed loads (the first warms the file cache).
        #[arg(long, default_value_t = 5)]
        repeats: usize,
    },
    /// Editor frame time (p50/p95) on a 60 s, 12-clip scene, idle and while generating;
    /// opens a window (run under `xvfb-run` on a headless machine).
    Editor {
        #[arg(long, default_value = "../shared/data/beat2/2_scott_0_1_1.wav")]
        audio: PathBuf,
        /// Frames measured idle, then while generating.
        #[arg(long, default_value_t = 300)]
        frames: usize,
    },
    /// 3D viewport frame time (p50/p95) offscreen with the default human on a walk, and
    /// the character's load time (wgpu; lavapipe on a machine without a GPU).
    Viewport {
        /// Default: the data root's assets/.
        #[arg(long)]
        assets: Option<PathBuf>,
        #[arg(long, default_value = "tests/fixtures/bandai_walk_normal.bvh")]
        motion: PathBuf,
        #[arg(long, default_value_t = 1280)]
        width: u32,
        #[arg(long, default_value_t = 800)]
        height: u32,
        /// Timed frames per configuration.
        #[arg(long, default_value_t = 120)]
        frames: usize,
    },
    /// Regenerating 5 s of a 60 s take vs generating the whole take.
    Regenerate {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, default_value_t = 20)]
        steps: usize,
    },
    /// Whole-scene generation of a 54 s, 9-clip scene at 100 and 20 steps.
    Generate {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, default_value = "../shared/data/beat2/2_scott_0_1_1.wav")]
        audio: PathBuf,
        #[arg(long, value_delimiter = ',', default_values_t = vec![100usize, 20])]
        steps: Vec<usize>,
    },
}

#[derive(Subcommand, Debug)]
pub enum DatasetCommand {
    /// Read the shared archives and write training shards.
    Build(crate::motion::dataset::BuildArgs),
}

/// Loads a motion file onto our skeleton, by extension.
pub fn load_motion(path: &Path, skeleton: &Skeleton) -> Result<Motion> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    Ok(match ext.as_str() {
        "bvh" => crate::motion::retarget::load_bvh_motion(path, skeleton)?,
        "npz" => crate::motion::npz::load_beat2(path, skeleton)?,
        _ => bail!("{}: unknown motion file type (expected .bvh or .npz)", path.display()),
    })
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

fn parse_shot(s: &str) -> Result<(f32, PathBuf), String> {
    let (secs, path) = s.split_once('=').ok_or("expected SECS=FILE.png, e.g. 3.5=shot.png")?;
    let secs: f32 = secs
        .parse()
        .map_err(|_| format!("{secs:?} is not a number of seconds"))?;
    Ok((secs, PathBuf::from(path)))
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

/// Runs the command line; no subcommand opens the editor.
pub fn run(cli: Cli) -> Result<()> {
    if let Some(dir) = cli.data_dir {
        crate::resources::set_data_dir(dir);
    }
    let skeleton = Skeleton::rest();
    let models_or_default = |m: Option<PathBuf>| m.unwrap_or_else(crate::resources::models_dir);
    match cli.command {
        None => crate::app::run_editor(None, false, Vec::new(), None),
        Some(Command::Paths) => {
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
        Some(Command::Assets {
            command: AssetsCommand::Face { out, preview },
        }) => {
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
        Some(Command::Edit {
            file,
            generate,
            shot,
            face_cam,
        }) => {
            crate::app::FACE_CAM_AT_START.store(face_cam, std::sync::atomic::Ordering::Relaxed);
            crate::app::run_editor(file, generate, shot, None)
        }
        Some(Command::Dataset {
            command: DatasetCommand::Build(args),
        }) => {
            let summary = crate::motion::dataset::build(&args)?;
            println!("{}", summary.report());
            Ok(())
        }
        Some(Command::Train(args)) => {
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
        Some(Command::Generate {
            scene,
            out,
            seed,
            steps,
            variant,
            smoothing_hz,
            no_foot_cleanup,
            models,
            stick,
            face_curves,
            from,
            region,
            parts,
        }) => {
            if let Some(s) = steps {
                check_steps("--steps", s)?;
            }
            let parts = parse_parts(&parts)?;
            if let Some(f) = &from {
                check_input(f).map_err(|e| anyhow::anyhow!("--from: {e}"))?;
            }
            // Before the generation, not after it: a bad folder would waste the run.
            check_out("--out", &out)?;
            crate::export::take::TakeFormat::from_path(&out)?;
            if let Some(png) = &stick {
                check_out("--stick", png)?;
            }
            check_input(&scene)?;
            let mut sc = crate::moco::scene::Scene::load(&scene)?;
            if let Some(s) = seed {
                sc.seed = s;
            }
            if let Some(s) = steps {
                sc.steps = s;
            }
            if let Some(v) = variant {
                sc.variant = v;
            }
            if let Some(hz) = smoothing_hz {
                sc.smoothing_hz = hz;
                sc.validate().map_err(|e| anyhow::anyhow!("--smoothing-hz: {e}"))?;
            }
            if no_foot_cleanup {
                sc.foot_cleanup = false;
            }
            let t0 = std::time::Instant::now();
            let m = crate::moco::sampler::Models::load(&models_or_default(models));
            let bar = indicatif::ProgressBar::new(sc.steps as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} step {pos}/{len} [{elapsed_precise} < {eta_precise}]",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            let cancel = std::sync::atomic::AtomicBool::new(false);
            let mut progress = |k: usize, n: usize| {
                bar.set_length(n as u64);
                bar.set_position(k as u64);
            };
            let g = match (from, region) {
                (Some(take), Some(region)) => {
                    let inpaint = kept_take(&take, &region, parts, &sc)?;
                    crate::moco::inpaint::generate_inpainted(&sc, &m, &inpaint, &mut progress, &cancel)?
                }
                _ => crate::moco::sampler::generate(&sc, &m, &mut progress, &cancel)?,
            };
            bar.finish_and_clear();
            let mut opts = crate::export::gltf::GltfOptions::default();
            let face = crate::moco::face::scene_face_curves(&sc, &g.motion, m.vad.as_ref(), opts.fps)?;
            if let Some(path) = &face_curves {
                let bytes = match path.extension().and_then(|e| e.to_str()) {
                    Some("csv") => face.to_csv().into_bytes(),
                    Some("json") => serde_json::to_vec_pretty(&face.to_json())?,
                    _ => bail!("--face-curves {}: write .csv or .json", path.display()),
                };
                check_out("--face-curves", path)?;
                crate::fsio::write_atomic(path, &bytes)?;
            }
            opts.face_curves = Some(face);
            crate::export::take::write_take_default_character(&out, &g.motion, &opts, &crate::resources::assets_dir())?;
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
            Ok(())
        }
        Some(Command::Eval { what, benchmark }) => {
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
            let v = match what {
                EvalCommand::BuildBenchmark(args) => {
                    let m = crate::eval::benchmark::build_benchmark(&args)?;
                    serde_json::json!({
                        "built": args.out.display().to_string(),
                        "items": m.items.len(),
                        "vad": m.vad,
                        "secs": m.items.iter().map(|i| i.duration_secs).sum::<f32>(),
                    })
                }
                EvalCommand::ValLoss { models, data } => {
                    crate::eval::checks::eval_val_loss(&models_or_default(models), data)?
                }
                EvalCommand::Trajectory {
                    models,
                    paths,
                    steps,
                    seed,
                    suites,
                    audio,
                } => {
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
                }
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
            println!("{}", serde_json::to_string_pretty(&v)?);
            Ok(())
        }
        Some(Command::Bench { what }) => {
            let v = match what {
                BenchCommand::Editor { audio, frames } => crate::app::bench_editor(&audio, frames)?,
                BenchCommand::Encode { audio } => crate::eval::bench::bench_encode(&audio)?,
                BenchCommand::Load { models, repeats } => {
                    crate::eval::bench::bench_load(&models_or_default(models), repeats)?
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
                BenchCommand::Generate { models, audio, steps } => {
                    crate::eval::bench::bench_generate(&models_or_default(models), &audio, &steps)?
                }
            };
            println!("{}", serde_json::to_string_pretty(&v)?);
            Ok(())
        }
        Some(Command::Export {
            input,
            out,
            fps,
            skeleton_only,
            in_place,
            rig,
            bone_map,
            save_bone_map,
        }) => {
            crate::limits::check_range("--fps", fps, crate::limits::MIN_FPS, crate::limits::MAX_FPS, "fps")
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            check_out("--out", &out)?;
            if let Some(p) = &save_bone_map {
                check_out("--save-bone-map", p)?;
            }
            let m = load_motion(&input, &skeleton)?;
            let opts = crate::export::gltf::GltfOptions {
                fps,
                skeleton_only,
                in_place,
                ..Default::default()
            };
            match rig {
                Some(rig_path) => {
                    use crate::export::rig::{BoneMap, Rig};
                    if !out.extension().is_some_and(|e| e.eq_ignore_ascii_case("glb")) {
                        bail!("{}: a retargeted rig is written as .glb", out.display());
                    }
                    let r = Rig::load(&rig_path)?;
                    let map = match &bone_map {
                        Some(p) => {
                            let map = BoneMap::load(p)?;
                            map.check(&r, &p.display().to_string())?;
                            map
                        }
                        None => BoneMap::auto(&r)?,
                    };
                    if let Some(p) = &save_bone_map {
                        map.save(p)?;
                    }
                    crate::export::rig::write_retargeted_glb(&out, &r, &map, &m, &opts)?;
                    println!(
                        "{}: {} of 55 joints drive bones of {} (unmapped: {})",
                        input.display(),
                        map.bones.len(),
                        rig_path.display(),
                        map.unmapped().join(", ")
                    );
                }
                None => {
                    crate::export::take::write_take_default_character(
                        &out,
                        &m,
                        &opts,
                        &crate::resources::assets_dir(),
                    )?;
                }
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
        Some(Command::Stick {
            input,
            out,
            frames,
            span,
            mirror,
        }) => {
            if !(1..=64).contains(&frames) {
                bail!("--frames {frames}: allowed: 1 to 64 stick figures");
            }
            check_out("--out", &out)?;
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
    }
}
