//! Training shards (safetensors) as `moco dataset build` (src/dataset/) writes them.
//!
//! Each shard holds the frames of whole clips at 20 fps (body features, details where
//! the source has them, the root trajectory, audio for speech clips) and a window index
//! into them, so training can crop windows without storing overlapping copies.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::Dtype;
use serde::{Deserialize, Serialize};

use super::features::{BODY_DIM, DETAIL_DIM, FEATURE_FPS, FEATURE_LAYOUT_VERSION};
use super::MotionError;

/// Audio sample rate stored with speech clips.
pub const AUDIO_RATE: u32 = 16_000;
/// Audio samples per motion frame.
pub const SAMPLES_PER_FRAME: usize = (AUDIO_RATE as f32 / FEATURE_FPS) as usize;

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
    /// The body-feature dims this clip's source really drives (an upper-body capture's
    /// spine and arms); absent: all of them. Training scores only these.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body_dims: Option<Vec<usize>>,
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

/// Where `moco dataset build` writes its shards by default (`CACHE/shards`).
pub fn default_shards() -> PathBuf {
    default_cache().join("shards")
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

/// Little-endian f32 values of a tensor's bytes.
pub(crate) fn f32_vec(data: &[u8]) -> Vec<f32> {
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

/// A safetensors file with its JSON header's keys in sorted order, padded to the same
/// length: the crate writes the metadata from a `HashMap`, whose order changes from run
/// to run, so the same data gave different bytes. `None` if the header does not parse.
pub fn sorted_header(mut data: Vec<u8>) -> Option<Vec<u8>> {
    let len = u64::from_le_bytes(data.get(..8)?.try_into().ok()?) as usize;
    let header = data.get(8..8 + len)?;
    // serde_json's maps are ordered by key (no `preserve_order` here).
    let value: serde_json::Value = serde_json::from_slice(header).ok()?;
    let mut sorted = serde_json::to_vec(&value).ok()?;
    if sorted.len() > len {
        return None;
    }
    sorted.resize(len, b' ');
    data[8..8 + len].copy_from_slice(&sorted);
    Some(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_cover_the_clip() {
        assert_eq!(window_starts(50, 120, 40), vec![(0, 50)]);
        assert_eq!(window_starts(200, 120, 40), vec![(0, 120), (40, 120), (80, 120)]);
        assert_eq!(
            window_starts(210, 120, 40),
            vec![(0, 120), (40, 120), (80, 120), (90, 120)]
        );
    }
}
