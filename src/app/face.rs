//! The active take's face curves in the editor, made again only when the take or the
//! speech under it changes (the energy VAD, as the timeline draws the audio).

use crate::encode::face::{face_curves, FaceAudio, FaceCurves};
use crate::moco::scene::ConditionKind;
use crate::motion::Motion;
use crate::project::Project;

/// Face curves of the last take shown, keyed by what they were made from; the speech
/// analysed for them is kept apart, keyed by the speech clips alone, so that an edit
/// of other clips (a live edit's text clip) does not analyse the speech again.
#[derive(Default)]
pub struct FaceCache {
    key: Option<u64>,
    curves: Option<FaceCurves>,
    audio_key: Option<u64>,
    /// None: the speech could not be read (the generator says why, elsewhere).
    audio: Option<Option<FaceAudio>>,
}

impl FaceCache {
    /// The curves of `take` in `doc` (None when they cannot be made: the message is
    /// the generator's problem, e.g. an unreadable audio file, already shown elsewhere).
    pub fn get(&mut self, doc: &Project, take: &Motion) -> Option<&FaceCurves> {
        let (scene, _) = doc.to_scene();
        let frames = crate::moco::face::face_audio_frames(take);
        let speech: Vec<_> = scene
            .conditions
            .iter()
            .filter(|c| matches!(c.kind, ConditionKind::Audio { .. }))
            .collect();
        let audio_key = crate::fsio::content_hash(format!("{speech:?}|{frames}").as_bytes());
        if self.audio_key != Some(audio_key) {
            self.audio_key = Some(audio_key);
            self.audio = crate::moco::face::scene_face_audio(&scene, frames, None).ok();
            self.key = None;
        }
        let mut bytes = format!("{}|{}", scene.seed, take.frame_count()).into_bytes();
        for t in &take.root_translation {
            bytes.extend_from_slice(&t.x.to_le_bytes());
            bytes.extend_from_slice(&t.y.to_le_bytes());
        }
        for f in 0..take.frame_count() {
            let q = take.frame_rotations(f)[crate::body::skeleton::JAW];
            bytes.extend_from_slice(&q.x.to_le_bytes());
        }
        let key = crate::fsio::content_hash(&bytes);
        if self.key != Some(key) {
            self.key = Some(key);
            self.curves = self
                .audio
                .as_ref()
                .map(|audio| face_curves(take, audio.as_ref(), scene.seed, take.fps));
        }
        self.curves.as_ref()
    }
}
