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

mod build;
mod run;

pub use build::{build_benchmark, BuildBenchmarkArgs};
pub use run::{run_benchmark, RunBenchmarkArgs};

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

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
