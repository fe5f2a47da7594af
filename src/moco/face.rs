//! The speech under a scene's timeline for the face curves ([`crate::encode::face`]):
//! each audio condition analysed over its span as the sampler hears it, the first
//! condition owning a frame where two overlap.

use std::collections::HashMap;
use std::path::PathBuf;

use super::prepare::condition_segment;
use super::scene::{ConditionKind, Scene};
use super::timeline::frame_span;
use super::MocoError;
use crate::encode::audio::{analyze, load_audio_kept, AudioClip};
use crate::encode::face::{face_curves, FaceAudio, FaceCurves};
use crate::encode::vad::SileroVad;
use crate::motion::Motion;

/// The audio of `scene` over `frames` 20 fps frames (None: the scene has no speech).
pub fn scene_face_audio(scene: &Scene, frames: usize, vad: Option<&SileroVad>) -> Result<Option<FaceAudio>, MocoError> {
    let mut out: Option<FaceAudio> = None;
    let mut clips: HashMap<PathBuf, std::sync::Arc<AudioClip>> = HashMap::new();
    for (i, c) in scene.conditions.iter().enumerate() {
        let ConditionKind::Audio {
            file,
            offset_secs,
            gain,
        } = &c.kind
        else {
            continue;
        };
        let (a, b) = frame_span(c.start_secs, c.end_secs, frames);
        if b <= a {
            continue;
        }
        if !clips.contains_key(file) {
            let clip = load_audio_kept(file).map_err(|e| MocoError::Scene(format!("{}: {e}", c.label(i))))?;
            clips.insert(file.clone(), clip);
        }
        let seg = condition_segment(&clips[file], *offset_secs, *gain, b - a);
        let features = analyze(&seg, vad)?;
        let timeline = out.get_or_insert_with(|| FaceAudio::silent(frames));
        // Frames an earlier condition already covers stay its own.
        let mut own = FaceAudio::silent(frames);
        own.place(&features, a);
        for t in a..b {
            if own.covered[t] && !timeline.covered[t] {
                timeline.energy_db[t] = own.energy_db[t];
                timeline.voicing[t] = own.voicing[t];
                timeline.speech_prob[t] = own.speech_prob[t];
                timeline.tilt[t] = own.tilt[t];
                timeline.covered[t] = true;
            }
        }
    }
    Ok(out)
}

/// The 20 fps frames a take's speech is analysed over for its face curves.
pub fn face_audio_frames(motion: &Motion) -> usize {
    (motion.duration_secs() * 20.0).round() as usize
}

/// Face curves of a take of `scene` at `out_fps` (blinks from the scene's seed).
pub fn scene_face_curves(
    scene: &Scene,
    motion: &Motion,
    vad: Option<&SileroVad>,
    out_fps: f32,
) -> Result<FaceCurves, MocoError> {
    let audio = scene_face_audio(scene, face_audio_frames(motion), vad)?;
    Ok(face_curves(motion, audio.as_ref(), scene.seed, out_fps))
}
