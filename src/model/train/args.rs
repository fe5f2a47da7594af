//! What a training run is asked (`moco train`'s flags, the default sources) and what it
//! reports: below the denoiser loop (mod.rs), its losses and the evaluator's own loop
//! (`model/evaluator/train.rs`), which all read them.

use std::path::PathBuf;

use crate::model::denoiser::ModelKind;

#[derive(clap::Args, Debug, Clone)]
pub struct TrainArgs {
    /// Which model: a denoiser, or the text–motion evaluator used by `moco eval`.
    #[arg(long, value_enum)]
    pub model: TrainTarget,
    /// Folder of shards from `moco dataset build` (default ~/.cache/moco-studio/shards).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Checkpoint folder; an existing one is resumed.
    #[arg(long)]
    pub out: PathBuf,
    /// Which shard sources (default: t2m bandai,cmu; t2v bandai,cmu,beat2; s2g/s2d beat2).
    #[arg(long, value_delimiter = ',')]
    pub sources: Option<Vec<String>>,
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    #[arg(long, default_value_t = 2e-4)]
    pub lr: f64,
    /// Steps of the whole schedule (warm-up + cosine decay); training may stop earlier.
    #[arg(long, default_value_t = 20_000)]
    pub steps: usize,
    #[arg(long, default_value_t = 200)]
    pub warmup: usize,
    /// Stop after this many minutes (a checkpoint is written first).
    #[arg(long)]
    pub max_minutes: Option<f64>,
    /// CPU threads for candle (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Longest training window in frames (windows are cropped at random to it).
    #[arg(long, default_value_t = 120)]
    pub max_frames: usize,
    #[arg(long)]
    pub latent: Option<usize>,
    #[arg(long)]
    pub layers: Option<usize>,
    #[arg(long)]
    pub heads: Option<usize>,
    #[arg(long)]
    pub ff: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write a checkpoint every N steps.
    #[arg(long, default_value_t = 200)]
    pub checkpoint_every: usize,
    /// Validate every N steps (default: once per epoch of training windows).
    #[arg(long)]
    pub val_every: Option<usize>,
    #[arg(long, default_value_t = 0.999)]
    pub ema: f64,
    /// Hide the progress bar (logs a line per validation instead).
    #[arg(long)]
    pub quiet: bool,
    /// Switch on the direct condition path (`cond_film`: adaLN-zero modulation by the
    /// text, or speech/trajectory added to each frame) when resuming a checkpoint that
    /// lacks it: the new tensors start at zero, so the model starts out exactly as it
    /// was, and everything else resumes with its optimiser state.
    #[arg(long)]
    pub film: bool,
    /// Weight of the velocity term (MDM's L_vel): the squared error of x̂0's
    /// frame-to-frame differences, on top of the plain x̂0 error. It penalises
    /// frame-to-frame noise twice as hard as the plain loss does, which is what makes
    /// a briefly trained model jittery. 0 trains on the plain loss alone.
    #[arg(long, default_value_t = 1.0)]
    pub velocity_loss: f64,
    /// Weight of a direction-free term for body models: the squared error of the
    /// wrists' speed (m/s) in x̂0. A gesture's direction cannot be told from speech, so
    /// pose errors alone make the still mean pose loss-optimal and speech models learn
    /// to ignore the audio; how fast the hands move follows the voice's energy.
    /// 0 (default): off.
    #[arg(long, default_value_t = 0.0)]
    pub wrist_speed_loss: f64,
    /// S2G only: share of each batch drawn from sources without speech (e.g.
    /// `--sources beat2,bandai`): their standing windows (mean root speed under 0.25 m/s,
    /// the upper-body actions) are trained with the null condition, widening the
    /// unconditional prior that speech guidance works from. Validation stays on speech.
    #[arg(long, default_value_t = 0.25)]
    pub silent_share: f64,
    /// Distil a few-step student from the trained denoiser in this folder (of the
    /// `--model` kind): initialised from it, same architecture, trained so that one
    /// step of `--sampler dpmpp --steps N` (N = `--distill-steps`) does what
    /// `--distill-substeps` of the teacher's do. `--out` resumes as ever.
    #[arg(long)]
    pub distill: Option<PathBuf>,
    /// Sampler steps the student is distilled for.
    #[arg(long, default_value_t = 5)]
    pub distill_steps: usize,
    /// Teacher DPM-Solver++ steps per student step (5 × 4: the 20-step teacher).
    #[arg(long, default_value_t = 4)]
    pub distill_substeps: usize,
    /// Guidance weight folded into the student (default: the scene's for the kind).
    #[arg(long)]
    pub distill_cfg: Option<f64>,
    /// Extra weight on the error of the root-motion dims (root velocity and turning) in
    /// a distillation's training loss, so a student that walks where its teacher stands
    /// pays for it (0: the plain loss; body models only; validation stays plain). The
    /// term is W × the mean error of those 3 dims, so each of them then weighs about
    /// 1 + 68·W times one of the 205 body dims.
    #[arg(long, default_value_t = 0.0)]
    pub distill_root_weight: f64,
    /// Backpropagate through the transformer blocks with candle's autograd, as before
    /// the hand-written backward (`src/model/fused_train.rs`; 2.6–5× slower): the
    /// reference path.
    #[arg(long)]
    pub autograd: bool,
}

/// What the run did.
pub struct TrainReport {
    pub steps: usize,
    pub train_loss: f64,
    pub val_loss: Option<f64>,
    pub out: PathBuf,
}

/// What `moco train --model` trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TrainTarget {
    T2m,
    S2g,
    T2v,
    S2d,
    /// The contrastive text–motion evaluator (src/model/evaluator/).
    Evaluator,
}

impl TrainTarget {
    /// The denoiser it names, if it names one.
    pub fn denoiser(self) -> Option<ModelKind> {
        match self {
            TrainTarget::T2m => Some(ModelKind::T2m),
            TrainTarget::S2g => Some(ModelKind::S2g),
            TrainTarget::T2v => Some(ModelKind::T2v),
            TrainTarget::S2d => Some(ModelKind::S2d),
            TrainTarget::Evaluator => None,
        }
    }
}

/// The shard sources a denoiser trains on by default.
pub fn default_sources(kind: ModelKind) -> Vec<String> {
    match kind {
        ModelKind::T2m => vec!["bandai", "cmu"],
        ModelKind::T2v => vec!["bandai", "cmu", "beat2"],
        ModelKind::S2g | ModelKind::S2d => vec!["beat2"],
    }
    .into_iter()
    .map(String::from)
    .collect()
}
