//! Conditions: what a scene is sampled from, encoded once before the pass is planned
//! ([`super::plan`]): each condition's inputs (text embeddings and their retrieval
//! queries, speech features, resampled paths).

use std::collections::HashMap;
use std::path::PathBuf;

use glam::Vec2;

use super::models::Models;
use super::scene::{ConditionKind, Scene};
use super::timeline::frame_span;
use super::trajectory::resample_path;
use super::MocoError;
use crate::encode::audio::{analyze, load_audio_kept, AudioClip};
use crate::encode::AUDIO_FEATURE_DIM;
use crate::motion::features::FEATURE_FPS;

/// Per-condition inputs, encoded once for the whole pass.
pub(super) struct Conditions {
    pub(super) text: HashMap<usize, Vec<f32>>,
    /// Text conditions' prompts as the motion library matches them: the embeddings of
    /// their [`super::library::query_variants`] (only with a library and retrieval on).
    pub(super) retrieval: HashMap<usize, Vec<Vec<f32>>>,
    /// Audio features over each audio condition's span.
    pub(super) audio: HashMap<usize, Vec<f32>>,
    /// Trajectory conditions: frame span and the path resampled over it (world metres).
    pub(super) paths: Vec<(usize, usize, Vec<Vec2>)>,
}

/// Conditions: each condition's inputs encoded (prompts embedded, speech analysed,
/// paths resampled). The only stage before the step loop that runs models (the
/// encoders, not the denoisers).
pub(super) fn prepare(scene: &Scene, models: &Models, frames: usize) -> Result<Conditions, MocoError> {
    let mut p = Conditions {
        text: HashMap::new(),
        retrieval: HashMap::new(),
        audio: HashMap::new(),
        paths: Vec::new(),
    };
    let mut clips: HashMap<PathBuf, std::sync::Arc<AudioClip>> = HashMap::new();
    for (i, c) in scene.conditions.iter().enumerate() {
        let (a, b) = frame_span(c.start_secs, c.end_secs, frames);
        match &c.kind {
            ConditionKind::Text { prompt } => {
                let enc = models
                    .text
                    .as_ref()
                    .map_err(|e| MocoError::Scene(format!("{}: the text encoder cannot be loaded: {e}", c.label(i))))?;
                p.text.insert(i, enc.embed(prompt)?);
                if models.library.is_some() && scene.retrieval > 0.0 {
                    p.retrieval.insert(i, super::library::query_embeddings(enc, prompt)?);
                }
            }
            ConditionKind::Audio {
                file,
                offset_secs,
                gain,
            } => {
                if !clips.contains_key(file) {
                    let clip = load_audio_kept(file).map_err(|e| MocoError::Scene(format!("{}: {e}", c.label(i))))?;
                    clips.insert(file.clone(), clip);
                }
                let seg = condition_segment(&clips[file], *offset_secs, *gain, b - a);
                let mut f = analyze(&seg, models.vad.as_ref())?.features;
                f.resize((b - a) * AUDIO_FEATURE_DIM, 0.0);
                p.audio.insert(i, f);
            }
            ConditionKind::Trajectory { points } => p.paths.push((a, b, resample_path(points, b - a))),
            // Constraints act on x̂0 and the result (`control`), not through a denoiser.
            ConditionKind::Waypoint { .. } | ConditionKind::Pose { .. } | ConditionKind::Effector { .. } => {}
        }
    }
    Ok(p)
}

/// The samples an audio condition plays over `frames` feature frames: from its in
/// point, with its gain, padded with silence.
pub(crate) fn condition_segment(clip: &AudioClip, offset_secs: f32, gain: f32, frames: usize) -> AudioClip {
    let spf = (16_000.0 / FEATURE_FPS) as usize;
    let start = (offset_secs * 16_000.0) as usize;
    let mut samples: Vec<f32> = clip
        .samples
        .iter()
        .skip(start)
        .take(frames * spf)
        .map(|s| s * gain)
        .collect();
    samples.resize(frames * spf, 0.0);
    AudioClip {
        path: clip.path.clone(),
        samples,
        source_rate: 16_000,
        source_channels: 1,
    }
}
