//! Editing the timeline from the editor: adding clips and tracks, pinning poses and
//! constraints from the take, selection, copy / paste / duplicate / split.

use std::collections::BTreeSet;
use std::path::Path;

use super::editor::{Copied, Editor, DEFAULT_PROMPT};
use crate::project::file::absolute;
use crate::project::{Clip, ClipContent, ClipId, Command, TrackId, TrackKind};

impl Editor {
    /// A clip of the track's kind at `secs` (audio asks for a file).
    pub fn add_clip_on(&mut self, track: TrackId, secs: f32) {
        let Some(t) = self.doc.track(track) else { return };
        match t.kind {
            TrackKind::Text => self.add_text_clip(track, secs, 3.0, DEFAULT_PROMPT),
            TrackKind::Audio => {
                if let Some(path) = rfd::FileDialog::new()
                    .add_filter("Speech audio", &["wav", "mp3", "flac", "ogg"])
                    .pick_file()
                {
                    self.add_audio_clip(&path, Some(track), secs);
                }
            }
            TrackKind::Trajectory => {
                // A straight 3 m walk forward; redraw it in the viewport.
                let points = vec![[0.0, 0.0], [0.0, 1.5], [0.0, 3.0]];
                self.add_trajectory_clip(Some(track), points, secs, secs + 3.0);
            }
            TrackKind::Waypoint => {
                // Where the take's root is then (the origin without a take); edit it in
                // the inspector.
                let root = self.take_root_at(secs).unwrap_or([0.0, 0.0, 0.0]);
                let content = ClipContent::Waypoint {
                    position: [root[0], root[1]],
                    heading_deg: None,
                };
                self.add_constraint_clip(Some(track), content, secs, vec![]);
            }
            TrackKind::Keyframe => self.pin_pose_at(secs, Some(track)),
            TrackKind::Effector => {
                let joint = crate::moco::scene::Effector::RightWrist;
                let position = self.take_joint_at(secs, joint.joint()).unwrap_or([0.3, -0.3, 1.2]);
                self.add_constraint_clip(Some(track), ClipContent::Effector { joint, position }, secs, vec![]);
            }
        }
    }

    /// The active take's frame at `secs` (clamped to it).
    pub(super) fn take_frame_at(&self, secs: f32) -> Option<(std::sync::Arc<crate::motion::Motion>, usize)> {
        let take = self.doc.active_take()?;
        let n = take.motion.frame_count();
        if n == 0 {
            return None;
        }
        let f = ((secs * take.motion.fps).round().max(0.0) as usize).min(n - 1);
        Some((take.motion.clone(), f))
    }

    pub(super) fn take_root_at(&self, secs: f32) -> Option<[f32; 3]> {
        let (m, f) = self.take_frame_at(secs)?;
        Some(m.root_translation[f].to_array())
    }

    pub(super) fn take_joint_at(&self, secs: f32, joint: usize) -> Option<[f32; 3]> {
        let (m, f) = self.take_frame_at(secs)?;
        let pose = crate::motion::ik::frame_pose(&m, &crate::body::Skeleton::rest(), f);
        Some(pose.positions[joint].to_array())
    }

    /// "Pin pose at playhead": the active take's pose at `secs` as a key (all parts; tick
    /// parts in the inspector to key fewer).
    pub fn pin_pose_at(&mut self, secs: f32, track: Option<TrackId>) {
        let Some((m, f)) = self.take_frame_at(secs) else {
            return self.error("Pin pose needs a take: generate one first, then pin a frame of it.".to_string());
        };
        let (rotations, root) = crate::moco::keys::pose_of_frame(&m, f);
        let positions = crate::moco::keys::positions_of_frame(&m, &crate::body::Skeleton::rest(), f);
        let at = f as f32 / m.fps;
        self.add_constraint_clip(
            track,
            ClipContent::Pose {
                rotations,
                root: Some(root),
                positions,
                pin: Default::default(),
            },
            at,
            vec![],
        );
    }

    /// Adds a waypoint, key or target at `secs` (one frame long) and selects it.
    pub fn add_constraint_clip(
        &mut self,
        track: Option<TrackId>,
        content: ClipContent,
        secs: f32,
        parts: Vec<crate::body::BodyPart>,
    ) {
        let kind = content.track_kind();
        let track = match track.or_else(|| self.first_track(kind)) {
            Some(t) => t,
            None => {
                self.add_track(kind);
                match self.first_track(kind) {
                    Some(t) => t,
                    None => return,
                }
            }
        };
        let id = ClipId(self.doc.fresh_id());
        let start = secs.clamp(0.0, self.doc.settings.duration_secs);
        let clip = Clip {
            id,
            start_secs: start,
            end_secs: start,
            parts,
            cfg: None,
            content,
        };
        if self.apply(Command::AddClips(vec![(track, clip)]), None) {
            self.selection = [id].into();
        }
    }

    pub(super) fn first_track(&self, kind: TrackKind) -> Option<TrackId> {
        self.doc.tracks.iter().find(|t| t.kind == kind).map(|t| t.id)
    }

    pub(super) fn fit_end(&self, start: f32, want: f32) -> f32 {
        let end = (start + want).min(self.doc.settings.duration_secs);
        if end - start < 0.5 {
            start + want
        } else {
            end
        }
    }

    /// Adds a text clip and selects it.
    pub fn add_text_clip(&mut self, track: TrackId, start_secs: f32, duration_secs: f32, prompt: &str) {
        let id = ClipId(self.doc.fresh_id());
        let clip = Clip {
            id,
            start_secs,
            end_secs: self.fit_end(start_secs, duration_secs),
            parts: vec![],
            cfg: None,
            content: ClipContent::Text { prompt: prompt.into() },
        };
        if self.apply(Command::AddClips(vec![(track, clip)]), None) {
            self.selection = [id].into();
        }
    }

    /// Adds a speech clip of the whole file (to the scene's end) at `start_secs`.
    pub fn add_audio_clip(&mut self, path: &Path, track: Option<TrackId>, start_secs: f32) {
        let data = match self.audio.get(path) {
            Ok(d) => d,
            Err(e) => return self.error(format!("cannot add the audio clip: {e}")),
        };
        let Some(track) = track.or_else(|| self.first_track(TrackKind::Audio)) else {
            return;
        };
        let id = ClipId(self.doc.fresh_id());
        let clip = Clip {
            id,
            start_secs,
            end_secs: self.fit_end(start_secs, data.duration_secs()),
            parts: vec![],
            cfg: None,
            content: ClipContent::Audio {
                file: absolute(path),
                in_secs: 0.0,
                gain: 1.0,
            },
        };
        if self.apply(Command::AddClips(vec![(track, clip)]), None) {
            self.selection = [id].into();
        }
    }

    /// Adds a trajectory clip (from a drawn path).
    pub fn add_trajectory_clip(&mut self, track: Option<TrackId>, points: Vec<[f32; 2]>, start: f32, end: f32) {
        let Some(track) = track.or_else(|| self.first_track(TrackKind::Trajectory)) else {
            return;
        };
        let id = ClipId(self.doc.fresh_id());
        let clip = Clip {
            id,
            start_secs: start,
            end_secs: end,
            parts: vec![],
            cfg: None,
            content: ClipContent::Trajectory { points },
        };
        if self.apply(Command::AddClips(vec![(track, clip)]), None) {
            self.selection = [id].into();
        }
    }

    pub fn add_track(&mut self, kind: TrackKind) {
        let n = self.doc.tracks.iter().filter(|t| t.kind == kind).count();
        let id = TrackId(self.doc.fresh_id());
        let index = self
            .doc
            .tracks
            .iter()
            .rposition(|t| t.kind == kind)
            .map(|i| i + 1)
            .unwrap_or(self.doc.tracks.len());
        let track = crate::project::Track {
            id,
            name: if n == 0 {
                kind.name().to_string()
            } else {
                format!("{} {}", kind.name(), n + 1)
            },
            kind,
            muted: false,
            clips: vec![],
        };
        self.apply(Command::AddTrack { track, index }, None);
    }

    pub fn delete_selection(&mut self) {
        if self.selection.is_empty() {
            return;
        }
        let ids: Vec<ClipId> = self.selection.iter().copied().collect();
        self.apply(Command::RemoveClips(ids), None);
        self.selection.clear();
    }

    pub fn select_all(&mut self) {
        self.selection = self
            .doc
            .tracks
            .iter()
            .flat_map(|t| t.clips.iter().map(|c| c.id))
            .collect();
    }

    pub fn copy_selection(&mut self) {
        let mut items: Vec<Copied> = self
            .selection
            .iter()
            .filter_map(|id| self.doc.clip(*id))
            .map(|(t, c)| Copied {
                kind: t.kind,
                track: t.id,
                clip: c.clone(),
            })
            .collect();
        let start = items.iter().map(|c| c.clip.start_secs).fold(f32::INFINITY, f32::min);
        for c in &mut items {
            c.clip.start_secs -= start;
            c.clip.end_secs -= start;
        }
        if !items.is_empty() {
            self.clipboard = items;
        }
    }

    /// Pastes the clipboard with its earliest clip at `at_secs`, on the same tracks (or
    /// the first of their kind if those are gone); the pasted clips become the selection.
    pub fn paste_at(&mut self, at_secs: f32) {
        if self.clipboard.is_empty() {
            return;
        }
        let mut items = Vec::new();
        let mut ids = BTreeSet::new();
        for c in self.clipboard.clone() {
            let track = if self.doc.track(c.track).is_some() {
                Some(c.track)
            } else {
                self.first_track(c.kind)
            };
            let Some(track) = track else { continue };
            let mut clip = c.clip.clone();
            clip.id = ClipId(self.doc.fresh_id());
            clip.start_secs += at_secs;
            clip.end_secs += at_secs;
            ids.insert(clip.id);
            items.push((track, clip));
        }
        if self.apply(Command::AddClips(items), None) {
            self.selection = ids;
        }
    }

    /// Duplicates the selection right after itself.
    pub fn duplicate_selection(&mut self) {
        let end = self
            .selection
            .iter()
            .filter_map(|id| self.doc.clip(*id))
            .map(|(_, c)| c.end_secs)
            .fold(f32::NEG_INFINITY, f32::max);
        if end.is_finite() {
            let saved = std::mem::take(&mut self.clipboard);
            self.copy_selection();
            self.paste_at(end);
            self.clipboard = saved;
        }
    }

    /// Splits the selected clips (or every clip) under the playhead.
    pub fn split_at_playhead(&mut self) {
        let t = self.playhead_secs;
        let under: Vec<ClipId> = self
            .doc
            .tracks
            .iter()
            .flat_map(|tr| tr.clips.iter())
            .filter(|c| c.start_secs < t && c.end_secs > t)
            .filter(|c| self.selection.is_empty() || self.selection.contains(&c.id))
            .map(|c| c.id)
            .collect();
        if under.is_empty() {
            return self.info("no clip under the playhead to split");
        }
        let merge = crate::project::MergeKey::Split {
            revision: self.history.revision,
        };
        for id in under {
            let new_id = ClipId(self.doc.fresh_id());
            self.apply(Command::SplitClip { id, at_secs: t, new_id }, Some(merge));
        }
        self.history.seal();
    }
}
