//! The active take's face curves in the editor, made again only when the take or the
//! speech under it changes (the energy VAD, as the timeline draws the audio).

use crate::encode::face::FaceCurves;
use crate::motion::Motion;
use crate::project::Project;

/// Face curves of the last take shown, keyed by what they were made from.
#[derive(Default)]
pub struct FaceCache {
    key: Option<u64>,
    curves: Option<FaceCurves>,
}

impl FaceCache {
    /// The curves of `take` in `doc` (None when they cannot be made: the message is
    /// the generator's problem, e.g. an unreadable audio file, already shown elsewhere).
    pub fn get(&mut self, doc: &Project, take: &Motion) -> Option<&FaceCurves> {
        let (scene, _) = doc.to_scene();
        let mut bytes = format!("{:?}|{}|{}", scene.conditions, scene.seed, take.frame_count()).into_bytes();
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
            self.curves = crate::moco::face::scene_face_curves(&scene, take, None, take.fps).ok();
        }
        self.curves.as_ref()
    }
}
