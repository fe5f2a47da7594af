//! The `moco` command line's commands and flags (clap); `--help` text comes from the
//! doc comments here.

use std::path::PathBuf;

use clap::{Parser, Subcommand};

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
        /// After the `--shot`s, regenerate START–END s of the take ("Regenerate selection"
        /// over that loop region), then take the `--shot-after`s.
        #[arg(long, num_args = 2, value_names = ["START_SECS", "END_SECS"], requires = "generate")]
        regenerate: Option<Vec<f32>>,
        /// Screenshots after `--regenerate` (as `--shot`).
        #[arg(long, value_parser = parse_shot, requires = "regenerate")]
        shot_after: Vec<(f32, PathBuf)>,
        /// While generating, screenshot the window once STEP denoising steps are done
        /// (the take forming, the clips' progress) into PNG (repeatable).
        #[arg(long, value_parser = parse_shot, value_name = "STEP=FILE.png", requires = "generate")]
        shot_forming: Vec<(f32, PathBuf)>,
        /// For the shots: the camera follows the character from this many metres.
        #[arg(long, value_name = "METRES")]
        close_up: Option<f32>,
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
    /// Copy a trained checkpoint for shipping (e.g. a distilled student into
    /// models/t2m_fast): weights as f16, half the size, read back as f32; config,
    /// normalisation and loss curve; no optimiser state.
    Pack {
        /// The checkpoint folder (config.json, model.safetensors, stats.safetensors).
        checkpoint: PathBuf,
        /// The folder to write.
        #[arg(long)]
        out: PathBuf,
    },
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
        /// Denoising steps of the chosen sampler (default: the scene's, or with
        /// --sampler naming another, that sampler's own: 5 dpmpp, 50 full).
        #[arg(long)]
        steps: Option<usize>,
        /// `full` (the reference ancestral sampler) or `dpmpp` (DPM-Solver++(2M) with
        /// the distilled students at 5 steps); default: the scene's `sampler`.
        #[arg(long, value_enum)]
        sampler: Option<crate::moco::scene::Sampler>,
        #[arg(long, value_enum)]
        variant: Option<crate::moco::scene::Variant>,
        /// Cut-off of the low-pass run over x̂0 (body and fingers) at every step, in Hz (0: off; default: the
        /// scene's, else its sampler's: 6 full, 4 dpmpp).
        #[arg(long)]
        smoothing_hz: Option<f32>,
        /// Leave the feet as sampled (the scene's `foot_cleanup: false`).
        #[arg(long)]
        no_foot_cleanup: bool,
        /// A speech-to-gesture model of your own (a `moco train --model s2g --out DIR`
        /// folder) to drive the speech instead of the shipped one (the scene's
        /// `speech_model`).
        #[arg(long, value_name = "DIR")]
        speech_model: Option<PathBuf>,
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
        /// Write the take on the spot (glTF, BVH, npz): the pelvis's travel removed, and
        /// a loop's turn per cycle too, for engines whose character controller moves the
        /// character (default: root motion).
        #[arg(long)]
        in_place: bool,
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
    /// Text-only takes of 46 action prompts, each judged by a kinematic test (pelvis
    /// height, hands on the floor, flight, heading, travel, …) that `--check-real` shows
    /// to pass on a real CMU trial of the action and fail on a walk.
    Vocabulary {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "dpmpp")]
        sampler: crate::moco::scene::Sampler,
        /// Default: the sampler's own (5 for dpmpp, 50 for full).
        #[arg(long)]
        steps: Option<usize>,
        #[arg(long, default_value_t = 2)]
        seeds: u64,
        /// Text guidance weight of every take (default: a scene's, 2.5).
        #[arg(long)]
        cfg_text: Option<f32>,
        /// Pull of the motion library's captures on every take, 0–1 (default: a
        /// scene's, 1; 0: the model alone).
        #[arg(long)]
        retrieval: Option<f32>,
        /// Instead: the motion library without the model: per prompt, the captures its
        /// draw weighs, each judged by the prompt's test on the window drawn and on its
        /// other windows (what the library can give, what the draw picks).
        #[arg(long)]
        library_only: bool,
        /// Only the prompts containing this text (or of this action).
        #[arg(long)]
        only: Option<String>,
        /// Other prompts to judge instead of the built-in 46: one per line, `action<TAB>prompt`,
        /// each judged by the built-in test of its action (`#` starts a comment).
        #[arg(long)]
        prompts: Option<PathBuf>,
        /// Run the tests on real CMU trials instead (committed cuts, else the unpacked
        /// database of `moco dataset build`).
        #[arg(long)]
        check_real: bool,
        /// Instead: how well the segmented CMU labels line up with their trials (each
        /// phrase's segment judged by its action's test, against equal parts).
        #[arg(long)]
        captions: bool,
        #[arg(long, default_value = "../shared/data")]
        data: PathBuf,
        /// With --check-real: print, per check, the first span of at most this many
        /// seconds of its trial that passes (how the committed cuts were chosen).
        #[arg(long)]
        find_spans: Option<f32>,
        #[arg(long, default_value = "tests/fixtures/cmu_vocab")]
        fixtures: PathBuf,
    },
    /// Gesture measures proven on real capture: real speech + mocap takes (every motion
    /// file with a .wav of the same name in each folder) scored against their own audio,
    /// the audio shifted by 10 s or more, and other takes' audio, with bootstrap intervals.
    GestureSync {
        #[arg(long, value_delimiter = ',', default_values = ["../shared/data/speech_motion/zeggs", "../shared/data/beat2"])]
        speech: Vec<PathBuf>,
        /// Length of the windows the takes are cut into (the bootstrap units).
        #[arg(long, default_value_t = 10.0)]
        window_secs: f32,
        /// Circular shifts of the audio per window (spread over 10 s … length − 10 s).
        #[arg(long, default_value_t = 8)]
        shifts: usize,
        #[arg(long, default_value_t = 1000)]
        resamples: usize,
    },
    /// Speech models on one held-out recording: a speech-only scene per model against a
    /// text-only scene and the recording's own capture (arm–speech r, gated BC, L1div in
    /// windows, paired intervals against text-only).
    SpeechModels {
        /// Default: the data root's models/ (T2M, T2V, S2D and the shipped S2G).
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, default_value = "../shared/data/speech_motion/zeggs/067_Speech_2_x_1_0.wav")]
        audio: PathBuf,
        /// The recording's own capture (any motion file `moco stick` reads), scored as
        /// the reference row.
        #[arg(long)]
        motion: Option<PathBuf>,
        /// Speech models to compare: `shipped`, a checkpoint folder, or `label=DIR`.
        #[arg(long = "speech-model", default_value = "shipped")]
        speech_models: Vec<String>,
        #[arg(long, default_value_t = 60.0)]
        secs: f32,
        #[arg(long, default_value_t = 10.0)]
        window_secs: f32,
        #[arg(long, default_value_t = 2)]
        seeds: u64,
        #[arg(long, value_enum, default_value = "full")]
        sampler: crate::moco::scene::Sampler,
        #[arg(long, default_value_t = 20)]
        steps: usize,
        #[arg(long, default_value_t = 1000)]
        resamples: usize,
        /// Speech guidance weight of the speech scenes (default: a scene's, 2.5).
        #[arg(long)]
        cfg_audio: Option<f32>,
    },
    /// Speech-only scenes on voices not in the data vs the same scenes with silence:
    /// arm speed vs speech envelope, with bootstrap intervals.
    Voices {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, value_delimiter = ',', default_values = ["tests/fixtures/espeak_en_us_150wpm.wav", "tests/fixtures/espeak_en_gb_f3_122wpm.wav", "tests/fixtures/espeak_en_scotland_m3_165wpm.wav"])]
        audio: Vec<PathBuf>,
        /// Longest scene (from the start of each recording).
        #[arg(long, default_value_t = 12.0)]
        secs: f32,
        #[arg(long, default_value_t = 10)]
        steps: usize,
        #[arg(long, default_value_t = 4)]
        seeds: u64,
        #[arg(long, default_value_t = 1000)]
        resamples: usize,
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
    /// Editor frame time (p50/p95) on a 60 s, 12-clip scene, idle, while generating, and
    /// with the take playing and scrubbed; opens a window (run under `xvfb-run` on a
    /// headless machine).
    Editor {
        #[arg(long, default_value = "../shared/data/beat2/2_scott_0_1_1.wav")]
        audio: PathBuf,
        /// Frames measured in each phase: idle, generating, playing, scrubbing.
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
    /// A training step's seconds per stage (forward and loss, backward, AdamW, EMA),
    /// steps per second, GFLOP/s and share of the matmul peak, for T2M's shape (the
    /// shipped config) unless `--model`.
    Train {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "t2m")]
        model: crate::model::train::TrainTarget,
        #[arg(long, default_value_t = 32)]
        batch: usize,
        #[arg(long, default_value_t = 120)]
        frames: usize,
        #[arg(long, default_value_t = 5)]
        steps: usize,
    },
    /// Regenerating 5 s of a 60 s take vs generating the whole take.
    Regenerate {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, default_value_t = 20)]
        steps: usize,
    },
    /// The longest scenes: an hour (by default) of text clips, optionally with a drawn
    /// path and a speech clip, generated and exported (npz, glb); seconds per minute of
    /// motion and peak resident memory per stage.
    Long {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, default_value_t = crate::limits::MAX_DURATION_SECS)]
        duration_secs: f32,
        /// Text clips, back to back, cycling through 8 prompts.
        #[arg(long, default_value_t = 40)]
        clips: usize,
        /// A drawn path over the first this many seconds (0: none).
        #[arg(long, default_value_t = 0.0)]
        path_secs: f32,
        /// A speech clip over the first `--speech-secs` seconds.
        #[arg(long)]
        speech: Option<PathBuf>,
        #[arg(long, default_value_t = 600.0)]
        speech_secs: f32,
    },
    /// Whole-scene generation of a 54 s, 9-clip scene: the full sampler at 20 steps and
    /// DPM-Solver++ at 5, in the same run.
    Generate {
        /// Default: the data root's models/.
        #[arg(long)]
        models: Option<PathBuf>,
        #[arg(long, default_value = "../shared/data/beat2/2_scott_0_1_1.wav")]
        audio: PathBuf,
        /// Step counts of the full (reference) sampler.
        #[arg(long, value_delimiter = ',', default_values_t = vec![20usize])]
        steps: Vec<usize>,
        /// Step counts of the DPM-Solver++ sampler.
        #[arg(long, value_delimiter = ',', default_values_t = vec![5usize])]
        fast_steps: Vec<usize>,
        /// One guidance weight for every kind of condition (default: the scene's own,
        /// 2.5 and 2; at 1 no unconditional rows are run).
        #[arg(long)]
        cfg: Option<f32>,
    },
}

#[derive(Subcommand, Debug)]
pub enum DatasetCommand {
    /// Read the shared archives and write training shards.
    Build(crate::dataset::BuildArgs),
    /// Build the motion library text clips draw on (`models/library`): the captured
    /// clips of one source's train split, their captions embedded.
    Library(crate::moco::library::LibraryArgs),
}

/// `--shot SECS=FILE.png`.
fn parse_shot(s: &str) -> Result<(f32, PathBuf), String> {
    let (secs, path) = s.split_once('=').ok_or("expected SECS=FILE.png, e.g. 3.5=shot.png")?;
    let secs: f32 = secs
        .parse()
        .map_err(|_| format!("{secs:?} is not a number of seconds"))?;
    Ok((secs, PathBuf::from(path)))
}
