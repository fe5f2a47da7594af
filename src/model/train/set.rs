//! The windows one denoiser trains on, with their conditions (text embeddings, audio
//! features, root paths), and the examples drawn from them.

use std::path::Path;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::encode::audio::{analyze, AudioClip};
use crate::encode::text::{TextEncoder, TEXT_DIM};
use crate::encode::vad::SileroVad;
use crate::encode::AUDIO_FEATURE_DIM;
use crate::model::checkpoint::TRAJECTORY_SCALE;
use crate::model::denoiser::ModelKind;
use crate::model::ModelError;
use crate::motion::dataset::{split_shards, CaptionIndex, Shard};
use crate::motion::features::{body_layout, BODY_DIM};
use crate::motion::stats::FeatureStats;

/// One training example: normalised target frames and its condition.
pub(super) struct Example {
    pub(super) x0: Vec<f32>,
    pub(super) cond: Vec<f32>,
    pub(super) len: usize,
    /// Weights over the input dims when the source drives only some of them.
    pub(super) dims: Option<Vec<f32>>,
}

/// Mean planar speed of the root over raw body features (`frames × 205`), in m/s.
pub(super) fn mean_root_speed(body: &[f32]) -> f32 {
    let frames = body.len() / BODY_DIM;
    let total: f32 = body
        .chunks_exact(BODY_DIM)
        .map(|f| f[1].hypot(f[2]) * crate::motion::features::FEATURE_FPS)
        .sum();
    total / frames.max(1) as f32
}

/// Mean planar root speed below which an S2G window of a speechless source counts as
/// standing (an upper-body action), in m/s.
pub const STANDING_SPEED: f32 = 0.25;

/// Windows and conditions for one model kind.
pub struct TrainSet {
    pub(super) kind: ModelKind,
    pub(super) input_dim: usize,
    pub(super) cond_dim: usize,
    pub(super) windows: Vec<(usize, usize, usize)>,
    /// Normalised target features per shard frame (concatenated shards).
    pub(super) targets: Vec<f32>,
    /// Per-frame condition (sequence kinds) or per-clip text embeddings.
    pub(super) seq_cond: Vec<f32>,
    pub(super) clip_captions: Vec<Vec<usize>>,
    /// Per clip: 0/1 weights over the input dims when its source drives only some of
    /// them (`ClipInfo::body_dims`), else None.
    pub(super) clip_dims: Vec<Option<Vec<f32>>>,
    pub(super) caption_embs: Vec<Vec<f32>>,
    pub(super) traj: Vec<f32>,
    /// Indices into `windows` of speechless S2G windows (standing upper-body actions of
    /// mocap without audio): trained with the null condition only, so they widen the
    /// unconditional gesture prior that guidance starts from.
    pub(super) silent: Vec<usize>,
    /// The other windows.
    pub(super) voiced: Vec<usize>,
}

impl TrainSet {
    pub(super) fn empty(kind: ModelKind) -> TrainSet {
        let (input_dim, cond_dim) = dims_of(kind);
        TrainSet {
            kind,
            input_dim,
            cond_dim,
            windows: Vec::new(),
            targets: Vec::new(),
            seq_cond: Vec::new(),
            clip_captions: Vec::new(),
            clip_dims: Vec::new(),
            caption_embs: Vec::new(),
            traj: Vec::new(),
            silent: Vec::new(),
            voiced: Vec::new(),
        }
    }

    /// Loads the shards of `split` for `kind`.
    pub fn load(
        kind: ModelKind,
        dir: &Path,
        sources: &[String],
        split: &str,
        stats: &FeatureStats,
        text: Option<&TextEncoder>,
        vad: Option<&SileroVad>,
    ) -> Result<TrainSet, ModelError> {
        let mut set = TrainSet::empty(kind);
        let (input_dim, cond_dim) = (set.input_dim, set.cond_dim);
        let mut caption_index = CaptionIndex::default();
        for shard in split_shards(dir, sources, split) {
            let shard = shard?;
            let path = &shard.path;
            let frame0 = set.targets.len() / input_dim;
            let clip0 = set.clip_captions.len();
            let frames = shard.body.len() / BODY_DIM;
            let mut windows = shard.windows.clone();
            let mut silent = false;
            match kind {
                ModelKind::T2m => {
                    let mut b = shard.body.clone();
                    stats.normalize(&mut b);
                    set.targets.extend(b);
                }
                ModelKind::T2v => {
                    let mut v: Vec<f32> = (0..frames)
                        .flat_map(|f| shard.body[f * BODY_DIM..(f + 1) * BODY_DIM][body_layout::ROOT_MOTION].to_vec())
                        .collect();
                    stats.normalize(&mut v);
                    set.targets.extend(v);
                    set.traj.extend_from_slice(&shard.trajectory);
                }
                ModelKind::S2g if shard.audio.is_none() => {
                    // Only as extra training data: validation stays on speech.
                    if split != "train" {
                        continue;
                    }
                    silent = true;
                    windows.retain(|&(s, l, _)| {
                        mean_root_speed(&shard.body[s * BODY_DIM..(s + l) * BODY_DIM]) < STANDING_SPEED
                    });
                    let mut t = shard.body.clone();
                    stats.normalize(&mut t);
                    set.targets.extend(t);
                    set.seq_cond.extend(std::iter::repeat_n(0.0, frames * cond_dim));
                }
                ModelKind::S2g | ModelKind::S2d => {
                    let audio = shard.audio.as_ref().ok_or_else(|| {
                        ModelError::Invalid(format!(
                            "{}: no audio; {} trains on speech shards",
                            path.display(),
                            kind.name()
                        ))
                    })?;
                    let mut t = if kind == ModelKind::S2g {
                        shard.body.clone()
                    } else {
                        shard
                            .details
                            .clone()
                            .ok_or_else(|| ModelError::Invalid(format!("{}: no details", path.display())))?
                    };
                    stats.normalize(&mut t);
                    set.targets.extend(t);
                    set.seq_cond.extend(clip_audio_features(&shard, audio, vad)?);
                }
            }
            for clip in &shard.clips {
                set.clip_captions
                    .push(clip.captions.iter().map(|c| caption_index.id(c)).collect());
                set.clip_dims
                    .push(clip.body_dims.as_deref().and_then(|d| input_dim_weights(kind, d)));
            }
            let first = set.windows.len();
            set.windows
                .extend(windows.iter().map(|&(s, l, c)| (s + frame0, l, c + clip0)));
            let added = first..set.windows.len();
            if silent {
                set.silent.extend(added);
            } else {
                set.voiced.extend(added);
            }
        }
        if set.windows.is_empty() {
            return Err(ModelError::Invalid(format!(
                "no {split} windows for {} in {} (sources {sources:?}): run `moco dataset build` first",
                kind.name(),
                dir.display()
            )));
        }
        if kind == ModelKind::T2m {
            let enc = text.ok_or_else(|| ModelError::Invalid("T2M needs the text encoder".into()))?;
            let refs: Vec<&str> = caption_index.captions.iter().map(String::as_str).collect();
            set.caption_embs = enc.embed_batch(&refs)?;
        }
        Ok(set)
    }

    pub fn len(&self) -> usize {
        self.windows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.windows.is_empty()
    }

    /// The body parts every clip drives, when some clip drives only some (None: all).
    pub fn body_parts(&self) -> Option<Vec<crate::body::BodyPart>> {
        if !matches!(self.kind, ModelKind::T2m | ModelKind::S2g) || self.clip_dims.iter().any(Option::is_none) {
            return None;
        }
        let mut covered = vec![false; BODY_DIM];
        for w in self.clip_dims.iter().flatten() {
            for (c, &x) in covered.iter_mut().zip(w) {
                *c |= x > 0.0;
            }
        }
        Some(
            crate::body::BodyPart::ALL
                .iter()
                .copied()
                .filter(|&p| !crate::motion::features::body_part_dims(p).is_empty())
                .filter(|&p| crate::motion::features::body_part_dims(p).iter().all(|&d| covered[d]))
                .collect(),
        )
    }

    /// Number of speechless (null-condition only) windows.
    pub fn silent_len(&self) -> usize {
        self.silent.len()
    }

    /// A random window: a speechless one with probability `silent_share` (when there
    /// are any), otherwise one with its condition. Returns the index and whether it is
    /// speechless.
    pub(super) fn pick(&self, silent_share: f64, rng: &mut ChaCha8Rng) -> (usize, bool) {
        if !self.silent.is_empty() && (self.voiced.is_empty() || rng.random::<f64>() < silent_share) {
            return (self.silent[rng.random_range(0..self.silent.len())], true);
        }
        (self.voiced[rng.random_range(0..self.voiced.len())], false)
    }

    /// Window `idx`, cropped at random to `max_frames`, with a random caption.
    pub(super) fn example(&self, idx: usize, max_frames: usize, rng: &mut ChaCha8Rng) -> Example {
        let (start, len, clip) = self.windows[idx];
        let crop = len.min(max_frames);
        let s = start
            + if len > crop {
                rng.random_range(0..=len - crop)
            } else {
                0
            };
        let d = self.input_dim;
        let x0 = self.targets[s * d..(s + crop) * d].to_vec();
        let cond = match self.kind {
            ModelKind::T2m => {
                let caps = &self.clip_captions[clip];
                let pick = caps[rng.random_range(0..caps.len())];
                self.caption_embs[pick].clone()
            }
            ModelKind::T2v => {
                // The path from the window's first frame, in its heading frame.
                let (x0p, y0p, yaw0) = (self.traj[s * 3], self.traj[s * 3 + 1], self.traj[s * 3 + 2]);
                let (sn, cs) = (-yaw0).sin_cos();
                (s..s + crop)
                    .flat_map(|f| {
                        let (dx, dy) = (self.traj[f * 3] - x0p, self.traj[f * 3 + 1] - y0p);
                        [
                            (cs * dx - sn * dy) / TRAJECTORY_SCALE,
                            (sn * dx + cs * dy) / TRAJECTORY_SCALE,
                        ]
                    })
                    .collect()
            }
            ModelKind::S2g | ModelKind::S2d => self.seq_cond[s * self.cond_dim..(s + crop) * self.cond_dim].to_vec(),
        };
        let dims = self.clip_dims.get(clip).cloned().flatten();
        Example {
            x0,
            cond,
            len: crop,
            dims,
        }
    }
}

/// 0/1 weights over a `kind` model's input dims from the body dims a source drives
/// (None for the details model, whose inputs are not body dims).
fn input_dim_weights(kind: ModelKind, body_dims: &[usize]) -> Option<Vec<f32>> {
    let range = match kind {
        ModelKind::T2m | ModelKind::S2g => 0..BODY_DIM,
        ModelKind::T2v => body_layout::ROOT_MOTION,
        ModelKind::S2d => return None,
    };
    let mut w = vec![0.0f32; range.len()];
    for &d in body_dims.iter().filter(|d| range.contains(d)) {
        w[d - range.start] = 1.0;
    }
    Some(w)
}

/// Audio features of every clip of a speech shard, frame-aligned with its motion.
pub(super) fn clip_audio_features(
    shard: &Shard,
    audio: &[f32],
    vad: Option<&SileroVad>,
) -> Result<Vec<f32>, ModelError> {
    let spf = crate::motion::dataset::SAMPLES_PER_FRAME;
    let mut out = Vec::new();
    for clip in &shard.clips {
        let samples = audio[clip.frame_offset * spf..(clip.frame_offset + clip.frames) * spf].to_vec();
        let ac = AudioClip {
            path: shard.path.clone(),
            samples,
            source_rate: 16_000,
            source_channels: 1,
        };
        let f = analyze(&ac, vad)?;
        let mut feats = f.features;
        feats.resize(clip.frames * AUDIO_FEATURE_DIM, 0.0);
        out.extend(feats);
    }
    Ok(out)
}

/// Input and condition widths per kind.
pub fn dims_of(kind: ModelKind) -> (usize, usize) {
    match kind {
        ModelKind::T2m => (BODY_DIM, TEXT_DIM),
        ModelKind::T2v => (3, 2),
        ModelKind::S2g => (BODY_DIM, AUDIO_FEATURE_DIM),
        ModelKind::S2d => (crate::motion::features::DETAIL_DIM, AUDIO_FEATURE_DIM),
    }
}

/// The normalisation of what a `kind` model denoises: the dataset's statistics in
/// `data`, restricted to its features.
pub(super) fn motion_stats(kind: ModelKind, data: &Path) -> Result<FeatureStats, ModelError> {
    let ds_stats_path = data.join("stats.safetensors");
    let body = FeatureStats::load(&ds_stats_path, "body_", BODY_DIM)?;
    Ok(match kind {
        ModelKind::T2m | ModelKind::S2g => body,
        ModelKind::T2v => FeatureStats {
            mean: body.mean[body_layout::ROOT_MOTION].to_vec(),
            std: body.std[body_layout::ROOT_MOTION].to_vec(),
        },
        ModelKind::S2d => FeatureStats::load(&ds_stats_path, "details_", crate::motion::features::DETAIL_DIM)?,
    })
}

/// The encoders a `kind` model's conditions need: MiniLM for T2M, Silero VAD (when its
/// weights load) for the speech models.
pub(super) fn condition_encoders(kind: ModelKind) -> Result<(Option<TextEncoder>, Option<SileroVad>), ModelError> {
    let text = if kind == ModelKind::T2m {
        Some(TextEncoder::load_default()?)
    } else {
        None
    };
    let vad = match kind {
        ModelKind::S2g | ModelKind::S2d => SileroVad::load(&crate::encode::vad::default_weights()).ok(),
        _ => None,
    };
    Ok((text, vad))
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    fn fixture_body(name: &str) -> Vec<f32> {
        let s = crate::body::Skeleton::rest();
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures")
            .join(name);
        let m = crate::motion::retarget::load_bvh_motion(&path, &s)
            .unwrap()
            .resampled(crate::motion::features::FEATURE_FPS);
        crate::motion::features::encode_body(&m, &s).0
    }

    /// Real Bandai clips: the wave goodbye stands (an S2G null-condition window), the
    /// walk does not.
    #[test]
    fn standing_windows_are_told_from_walking_ones() {
        let bye = mean_root_speed(&fixture_body("bandai_bye_normal.bvh"));
        let walk = mean_root_speed(&fixture_body("bandai_walk_normal.bvh"));
        assert!(
            bye < STANDING_SPEED && walk > 2.0 * STANDING_SPEED,
            "bye {bye} m/s, walk {walk} m/s"
        );
    }

    /// Batches draw speechless windows at the asked share, and a set without any
    /// draws exactly as before (window `i` for `random_range(0..len)`).
    #[test]
    fn picks_mix_speechless_windows_at_their_share() {
        let mut set = TrainSet::empty(ModelKind::S2g);
        set.windows = vec![(0, 1, 0); 10];
        set.voiced = (0..10).collect();
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(4), ChaCha8Rng::seed_from_u64(4));
        for _ in 0..50 {
            assert_eq!(set.pick(0.25, &mut a), (b.random_range(0..10), false));
        }
        set.silent = (6..10).collect();
        set.voiced = (0..6).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let draws: Vec<(usize, bool)> = (0..4000).map(|_| set.pick(0.25, &mut rng)).collect();
        let silent = draws.iter().filter(|d| d.1).count() as f64 / draws.len() as f64;
        assert!((silent - 0.25).abs() < 0.03, "{silent}");
        assert!(draws.iter().all(|&(i, s)| s == (i >= 6)));
    }
}
