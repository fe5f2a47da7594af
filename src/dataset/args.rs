//! `moco dataset build`'s arguments and what it reports. Apart from mod.rs so that the
//! builders (speech.rs, shard.rs) read them without importing the file that calls them.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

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
    /// Build speech shards (`speech-*.safetensors`) from this folder of paired captures
    /// instead of the shared archives: each motion file (ZEGGS or BEAT v1 BVH, ZEGGS
    /// 9-joint `.npy`, BEAT2 `.npz`) with a `.wav` of the same name. Train on them with
    /// `moco train --model s2g --data OUT --sources speech`.
    #[arg(long, value_name = "DIR")]
    pub speech: Option<PathBuf>,
    /// With --speech: a take (file stem) kept whole as the test split, never trained on.
    #[arg(long, value_name = "STEM")]
    pub hold_out: Vec<String>,
}

/// What `moco dataset build` did.
#[derive(Clone, Debug, Serialize, Deserialize, Default)]
pub struct BuildSummary {
    pub clips_per_source: BTreeMap<String, usize>,
    pub minutes_per_source: BTreeMap<String, f32>,
    pub windows_per_label: BTreeMap<String, usize>,
    pub train_windows: usize,
    pub val_windows: usize,
    /// Windows of the test split (CMU trials held out for `moco eval vocabulary`).
    #[serde(default)]
    pub test_windows: usize,
    /// CMU trials by what captions them: `kitml`, `label`, `label_segmented`, `no_text`.
    #[serde(default)]
    pub cmu_trials_by_text: BTreeMap<String, usize>,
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
            "  windows: {} train, {} validation, {} test\n",
            self.train_windows, self.val_windows, self.test_windows
        );
        if !self.cmu_trials_by_text.is_empty() {
            s += &format!("  CMU trials by text: {:?}\n", self.cmu_trials_by_text);
        }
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
