//! Edits of the document. The UI only ever sends a [`Command`]; [`History::apply`] is
//! the one place that changes the document, so every edit is undoable and testable.

use super::document::{
    Clip, ClipContent, ClipId, ExportSettings, Project, Settings, Take, TakeId, Track, TrackId, MIN_CLIP_SECS,
};
use super::ProjectError;

/// Which edge a trim moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Edge {
    Start,
    End,
}

/// One edit.
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    AddTrack {
        track: Track,
        index: usize,
    },
    RemoveTrack(TrackId),
    RenameTrack(TrackId, String),
    SetTrackMuted(TrackId, bool),
    /// Adds clips (a paste or duplicate is one step); each to its track.
    AddClips(Vec<(TrackId, Clip)>),
    RemoveClips(Vec<ClipId>),
    /// Moves clips in time by `delta_secs`, clamped so that none starts before 0.
    MoveClips {
        ids: Vec<ClipId>,
        delta_secs: f32,
    },
    /// Moves a clip onto another track of the same kind.
    MoveClipToTrack(ClipId, TrackId),
    /// Sets one edge of a clip; audio keeps its sound in place when its start moves.
    TrimClip {
        id: ClipId,
        edge: Edge,
        secs: f32,
    },
    /// Splits a clip at `at_secs`; the right half gets `new_id`.
    SplitClip {
        id: ClipId,
        at_secs: f32,
        new_id: ClipId,
    },
    /// Replaces a clip's fields (the inspector); id and track stay.
    SetClip(Clip),
    SetSettings(Settings),
    SetLoop(Option<(f32, f32)>),
    AddTake(Take),
    RemoveTake(TakeId),
    KeepTake(TakeId),
    SetActiveTake(Option<TakeId>),
    /// Replaces a take's motion (a live edit's regenerated span): same length, the
    /// take's name, seed and place kept.
    SetTakeMotion {
        id: TakeId,
        motion: std::sync::Arc<crate::motion::Motion>,
    },
    SetExport(ExportSettings),
    /// Points every reference to the offline file `from` (speech clips' audio, the
    /// speech model, the export rig) at `to`, which must be there: a relink.
    RelinkMedia {
        from: std::path::PathBuf,
        to: std::path::PathBuf,
    },
}

impl Command {
    /// Whether the command changes what gets saved as the scene (takes and selection of
    /// takes change the file too, but not what Generate would make).
    pub fn changes_scene(&self) -> bool {
        !matches!(
            self,
            Command::AddTake(_)
                | Command::RemoveTake(_)
                | Command::KeepTake(_)
                | Command::SetActiveTake(_)
                | Command::SetTakeMotion { .. }
                | Command::SetExport(_)
        )
    }
}

fn clip_not_found(id: ClipId) -> ProjectError {
    ProjectError::Edit(format!("clip {} is not in the project (was it deleted?)", id.0))
}

fn track_not_found(id: TrackId) -> ProjectError {
    ProjectError::Edit(format!("track {} is not in the project", id.0))
}

fn check_clip(clip: &Clip) -> Result<(), ProjectError> {
    if !(clip.start_secs.is_finite() && clip.end_secs.is_finite()) {
        return Err(ProjectError::Edit("a clip's start and end must be numbers".into()));
    }
    if clip.start_secs < 0.0 {
        return Err(ProjectError::Edit(format!(
            "a clip cannot start before 0 s ({})",
            clip.start_secs
        )));
    }
    // Waypoints, keys and targets may be one instant (start = end), as scenes have them.
    if clip.duration_secs() < -1e-6
        || (!clip.content.track_kind().is_constraint() && clip.duration_secs() < MIN_CLIP_SECS - 1e-6)
    {
        return Err(ProjectError::Edit(format!(
            "a clip must last at least one frame ({MIN_CLIP_SECS} s)"
        )));
    }
    if let ClipContent::Audio { in_secs, gain, .. } = &clip.content {
        if !(in_secs.is_finite() && *in_secs >= 0.0 && gain.is_finite() && *gain >= 0.0) {
            return Err(ProjectError::Edit(
                "audio offset and gain must be non-negative numbers".into(),
            ));
        }
    }
    if let ClipContent::Trajectory { points } = &clip.content {
        if points.iter().any(|p| !(p[0].is_finite() && p[1].is_finite())) {
            return Err(ProjectError::Edit("a path point is not a number".into()));
        }
    }
    Ok(())
}

impl Project {
    /// Applies one command; on error the document is unchanged.
    pub fn apply(&mut self, cmd: &Command) -> Result<(), ProjectError> {
        match cmd {
            Command::AddTrack { track, index } => {
                if self.track(track.id).is_some() {
                    return Err(ProjectError::Edit(format!("track {} exists already", track.id.0)));
                }
                self.next_id = self.next_id.max(track.id.0 + 1);
                let i = (*index).min(self.tracks.len());
                self.tracks.insert(i, track.clone());
            }
            Command::RemoveTrack(id) => {
                let i = self
                    .tracks
                    .iter()
                    .position(|t| t.id == *id)
                    .ok_or_else(|| track_not_found(*id))?;
                self.tracks.remove(i);
            }
            Command::RenameTrack(id, name) => {
                self.track_mut(*id).ok_or_else(|| track_not_found(*id))?.name = name.clone();
            }
            Command::SetTrackMuted(id, muted) => {
                self.track_mut(*id).ok_or_else(|| track_not_found(*id))?.muted = *muted;
            }
            Command::AddClips(items) => self.add_clips(items)?,
            Command::RemoveClips(ids) => {
                for id in ids {
                    self.clip(*id).ok_or_else(|| clip_not_found(*id))?;
                }
                for t in &mut self.tracks {
                    t.clips.retain(|c| !ids.contains(&c.id));
                }
            }
            Command::MoveClips { ids, delta_secs } => self.move_clips(ids, delta_secs)?,
            Command::MoveClipToTrack(id, tid) => self.move_clip_to_track(id, tid)?,
            Command::TrimClip { id, edge, secs } => self.trim_clip(id, edge, secs)?,
            Command::SplitClip { id, at_secs, new_id } => self.split_clip(id, at_secs, new_id)?,
            Command::SetClip(clip) => self.set_clip(clip)?,
            Command::SetSettings(s) => self.set_settings(s)?,
            Command::SetLoop(region) => {
                if let Some((a, b)) = region {
                    if !(a.is_finite() && b.is_finite() && b > a) {
                        return Err(ProjectError::Edit("a loop must end after it starts".into()));
                    }
                }
                self.loop_region = *region;
            }
            Command::AddTake(take) => {
                if self.take(take.id).is_some() {
                    return Err(ProjectError::Edit(format!("take {} exists already", take.id.0)));
                }
                self.next_id = self.next_id.max(take.id.0 + 1);
                self.takes.push(take.clone());
                self.active_take = Some(take.id);
            }
            Command::RemoveTake(id) => {
                let i = self
                    .takes
                    .iter()
                    .position(|t| t.id == *id)
                    .ok_or_else(|| ProjectError::Edit(format!("take {} is not in the project", id.0)))?;
                self.takes.remove(i);
                if self.active_take == Some(*id) {
                    self.active_take = self.takes.last().map(|t| t.id);
                }
            }
            Command::KeepTake(id) => {
                self.takes
                    .iter_mut()
                    .find(|t| t.id == *id)
                    .ok_or_else(|| ProjectError::Edit(format!("take {} is not in the project", id.0)))?
                    .kept = true;
            }
            Command::SetTakeMotion { id, motion } => {
                let take = self
                    .takes
                    .iter_mut()
                    .find(|t| t.id == *id)
                    .ok_or_else(|| ProjectError::Edit(format!("take {} is not in the project", id.0)))?;
                if motion.frame_count() != take.motion.frame_count() {
                    return Err(ProjectError::Edit(format!(
                        "{}: the new motion has {} frames, the take {}",
                        take.name,
                        motion.frame_count(),
                        take.motion.frame_count()
                    )));
                }
                take.motion = motion.clone();
            }
            Command::SetActiveTake(id) => {
                if let Some(id) = id {
                    self.take(*id)
                        .ok_or_else(|| ProjectError::Edit(format!("take {} is not in the project", id.0)))?;
                }
                self.active_take = *id;
            }
            Command::RelinkMedia { from, to } => self.relink_media(from, to)?,
            Command::SetExport(e) => {
                if !(e.fps.is_finite() && (1.0..=240.0).contains(&e.fps)) {
                    return Err(ProjectError::Edit(format!(
                        "export fps {} must be between 1 and 240",
                        e.fps
                    )));
                }
                self.export = e.clone();
            }
        }
        Ok(())
    }
}

/// The longer edits of [`Project::apply`], one per command; each checks everything
/// before it changes anything, as `apply` promises.
impl Project {
    fn set_clip(&mut self, clip: &Clip) -> Result<(), ProjectError> {
        check_clip(clip)?;
        let (_, old) = self.clip(clip.id).ok_or_else(|| clip_not_found(clip.id))?;
        if old.content.track_kind() != clip.content.track_kind() {
            return Err(ProjectError::Edit("a clip cannot change its kind".into()));
        }
        if let Some(slot) = self.clip_mut(clip.id) {
            *slot = clip.clone();
        }
        for t in &mut self.tracks {
            t.clips.sort_by(|a, b| a.start_secs.total_cmp(&b.start_secs));
        }
        Ok(())
    }

    fn set_settings(&mut self, s: &Settings) -> Result<(), ProjectError> {
        if !(s.duration_secs.is_finite() && s.duration_secs >= 1.0 && s.duration_secs <= 3600.0) {
            return Err(ProjectError::Edit(format!(
                "the scene length {} s must be between 1 and 3600 s",
                s.duration_secs
            )));
        }
        if s.steps == 0 || s.steps > 1000 {
            return Err(ProjectError::Edit(format!(
                "steps {} must be between 1 and 1000",
                s.steps
            )));
        }
        s.validate().map_err(ProjectError::Edit)?;
        self.settings = s.clone();
        Ok(())
    }

    fn add_clips(&mut self, items: &[(TrackId, Clip)]) -> Result<(), ProjectError> {
        for (tid, clip) in items {
            check_clip(clip)?;
            let track = self.track(*tid).ok_or_else(|| track_not_found(*tid))?;
            if track.kind != clip.content.track_kind() {
                return Err(ProjectError::Edit(format!(
                    "a {} clip cannot go on the {} track \"{}\"",
                    clip.content.track_kind().name(),
                    track.kind.name(),
                    track.name
                )));
            }
            if self.clip(clip.id).is_some() {
                return Err(ProjectError::Edit(format!("clip {} exists already", clip.id.0)));
            }
        }
        for (tid, clip) in items {
            self.next_id = self.next_id.max(clip.id.0 + 1);
            if let Some(t) = self.track_mut(*tid) {
                t.clips.push(clip.clone());
                t.clips.sort_by(|a, b| a.start_secs.total_cmp(&b.start_secs));
            }
        }
        Ok(())
    }

    fn move_clips(&mut self, ids: &[ClipId], delta_secs: &f32) -> Result<(), ProjectError> {
        if !delta_secs.is_finite() {
            return Err(ProjectError::Edit("a move must be a number of seconds".into()));
        }
        let mut earliest = f32::INFINITY;
        for id in ids {
            let (_, c) = self.clip(*id).ok_or_else(|| clip_not_found(*id))?;
            earliest = earliest.min(c.start_secs);
        }
        // Clamp the group so its earliest clip stops at 0 instead of refusing.
        let delta = delta_secs.max(-earliest);
        for id in ids {
            if let Some(c) = self.clip_mut(*id) {
                c.start_secs += delta;
                c.end_secs += delta;
            }
        }
        for t in &mut self.tracks {
            t.clips.sort_by(|a, b| a.start_secs.total_cmp(&b.start_secs));
        }
        Ok(())
    }

    fn move_clip_to_track(&mut self, id: &ClipId, tid: &TrackId) -> Result<(), ProjectError> {
        let (from, clip) = self.clip(*id).ok_or_else(|| clip_not_found(*id))?;
        let (from, clip) = (from.id, clip.clone());
        let to = self.track(*tid).ok_or_else(|| track_not_found(*tid))?;
        if to.kind != clip.content.track_kind() {
            return Err(ProjectError::Edit(format!(
                "a {} clip cannot go on the {} track \"{}\"",
                clip.content.track_kind().name(),
                to.kind.name(),
                to.name
            )));
        }
        if from != *tid {
            if let Some(t) = self.track_mut(from) {
                t.clips.retain(|c| c.id != *id);
            }
            if let Some(t) = self.track_mut(*tid) {
                t.clips.push(clip);
                t.clips.sort_by(|a, b| a.start_secs.total_cmp(&b.start_secs));
            }
        }
        Ok(())
    }

    fn trim_clip(&mut self, id: &ClipId, edge: &Edge, secs: &f32) -> Result<(), ProjectError> {
        let (_, c) = self.clip(*id).ok_or_else(|| clip_not_found(*id))?;
        let mut c = c.clone();
        if !secs.is_finite() {
            return Err(ProjectError::Edit("a trim must be a number of seconds".into()));
        }
        match edge {
            Edge::Start => {
                let new_start = secs.clamp(0.0, c.end_secs - MIN_CLIP_SECS);
                if let ClipContent::Audio { in_secs, .. } = &mut c.content {
                    // The sound stays where it is on the timeline.
                    *in_secs = (*in_secs + new_start - c.start_secs).max(0.0);
                }
                c.start_secs = new_start;
            }
            Edge::End => c.end_secs = secs.max(c.start_secs + MIN_CLIP_SECS),
        }
        check_clip(&c)?;
        if let Some(slot) = self.clip_mut(*id) {
            *slot = c;
        }
        Ok(())
    }

    fn split_clip(&mut self, id: &ClipId, at_secs: &f32, new_id: &ClipId) -> Result<(), ProjectError> {
        let (track, c) = self.clip(*id).ok_or_else(|| clip_not_found(*id))?;
        let (tid, c) = (track.id, c.clone());
        if !(*at_secs >= c.start_secs + MIN_CLIP_SECS && *at_secs <= c.end_secs - MIN_CLIP_SECS) {
            return Err(ProjectError::Edit(format!(
                "the playhead ({at_secs:.2} s) is not inside the clip ({:.2}–{:.2} s)",
                c.start_secs, c.end_secs
            )));
        }
        if self.clip(*new_id).is_some() {
            return Err(ProjectError::Edit(format!("clip {} exists already", new_id.0)));
        }
        let mut right = c.clone();
        right.id = *new_id;
        right.start_secs = *at_secs;
        match &mut right.content {
            ClipContent::Audio { in_secs, .. } => *in_secs += at_secs - c.start_secs,
            ClipContent::Trajectory { points } => {
                // Split the path where the walk is at that moment (arc length
                // proportional to time), so each half keeps its own stretch.
                let f = (at_secs - c.start_secs) / c.duration_secs();
                let (left_pts, right_pts) = split_path(points, f);
                *points = right_pts;
                if let Some(ClipContent::Trajectory { points }) = self.clip_mut(*id).map(|l| &mut l.content) {
                    *points = left_pts;
                }
            }
            ClipContent::Text { .. }
            | ClipContent::Waypoint { .. }
            | ClipContent::Pose { .. }
            | ClipContent::Effector { .. } => {}
        }
        self.next_id = self.next_id.max(new_id.0 + 1);
        if let Some(left) = self.clip_mut(*id) {
            left.end_secs = *at_secs;
        }
        if let Some(t) = self.track_mut(tid) {
            t.clips.push(right);
            t.clips.sort_by(|a, b| a.start_secs.total_cmp(&b.start_secs));
        }
        Ok(())
    }

    fn relink_media(&mut self, from: &std::path::Path, to: &std::path::Path) -> Result<(), ProjectError> {
        if !super::media::is_present(to) {
            return Err(ProjectError::Edit(format!(
                "cannot relink {} to {}: that file is not there either; pick an existing file",
                from.display(),
                to.display()
            )));
        }
        let mut relinked = 0usize;
        for c in self.tracks.iter_mut().flat_map(|t| t.clips.iter_mut()) {
            if let ClipContent::Audio { file, .. } = &mut c.content {
                if file == from {
                    *file = to.to_path_buf();
                    relinked += 1;
                }
            }
        }
        for slot in [&mut self.settings.speech_model, &mut self.export.rig] {
            if let Some(p) = slot.as_mut().filter(|p| p.as_path() == from) {
                *p = to.to_path_buf();
                relinked += 1;
            }
        }
        if relinked == 0 {
            return Err(ProjectError::Edit(format!(
                "nothing in the project refers to {} (was the clip deleted?)",
                from.display()
            )));
        }
        Ok(())
    }
}

/// Cuts a polyline at the fraction `f` of its length.
fn split_path(points: &[[f32; 2]], f: f32) -> (Vec<[f32; 2]>, Vec<[f32; 2]>) {
    let seg = |a: [f32; 2], b: [f32; 2]| ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
    let total: f32 = points.windows(2).map(|w| seg(w[0], w[1])).sum();
    if points.len() < 2 || total <= 0.0 {
        return (points.to_vec(), points.to_vec());
    }
    let target = total * f.clamp(0.0, 1.0);
    let mut acc = 0.0;
    for i in 0..points.len() - 1 {
        let l = seg(points[i], points[i + 1]);
        if acc + l >= target {
            let u = if l > 0.0 { (target - acc) / l } else { 0.0 };
            let p = [
                points[i][0] + u * (points[i + 1][0] - points[i][0]),
                points[i][1] + u * (points[i + 1][1] - points[i][1]),
            ];
            let mut left = points[..=i].to_vec();
            left.push(p);
            let mut right = vec![p];
            right.extend_from_slice(&points[i + 1..]);
            return (left, right);
        }
        acc += l;
    }
    (points.to_vec(), vec![points[points.len() - 1]; 2])
}

/// Most undo steps kept.
const MAX_UNDO: usize = 500;

/// Undo and redo by snapshots of the document (takes are shared, so a snapshot costs
/// the clips, not the motion). Commands with the same merge key in a row (one drag)
/// make one undo step.
#[derive(Default)]
pub struct History {
    undo: Vec<Project>,
    redo: Vec<Project>,
    last_merge: Option<super::MergeKey>,
    /// Bumped on every change, so views can cache what they derive.
    pub revision: u64,
}

impl History {
    /// Applies `cmd` to `doc` as a new undo step, or as part of the last one when
    /// `merge` equals the previous command's merge key.
    pub fn apply(
        &mut self,
        doc: &mut Project,
        cmd: &Command,
        merge: Option<super::MergeKey>,
    ) -> Result<(), ProjectError> {
        let before = doc.clone();
        doc.apply(cmd)?;
        if merge.is_none() || merge != self.last_merge {
            self.undo.push(before);
            if self.undo.len() > MAX_UNDO {
                self.undo.remove(0);
            }
        }
        self.redo.clear();
        self.last_merge = merge;
        self.revision += 1;
        Ok(())
    }

    /// Applies `cmd` as part of the last undo step, not a step of its own: what an edit
    /// caused (a live edit's motion) is undone with it. Redo steps are kept.
    pub fn amend(&mut self, doc: &mut Project, cmd: &Command) -> Result<(), ProjectError> {
        doc.apply(cmd)?;
        self.revision += 1;
        Ok(())
    }

    /// Ends a merge run (a drag released), so the next drag is its own step.
    pub fn seal(&mut self) {
        self.last_merge = None;
    }

    pub fn can_undo(&self) -> bool {
        !self.undo.is_empty()
    }

    pub fn can_redo(&self) -> bool {
        !self.redo.is_empty()
    }

    pub fn undo(&mut self, doc: &mut Project) -> bool {
        let Some(prev) = self.undo.pop() else { return false };
        self.redo.push(std::mem::replace(doc, prev));
        self.last_merge = None;
        self.revision += 1;
        true
    }

    pub fn redo(&mut self, doc: &mut Project) -> bool {
        let Some(next) = self.redo.pop() else { return false };
        self.undo.push(std::mem::replace(doc, next));
        self.last_merge = None;
        self.revision += 1;
        true
    }

    /// Forgets all steps (a new or opened document).
    pub fn clear(&mut self) {
        self.undo.clear();
        self.redo.clear();
        self.last_merge = None;
        self.revision += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::project::document::TrackKind;

    fn text_clip(p: &mut Project, a: f32, b: f32) -> (TrackId, Clip) {
        let tid = p.tracks.iter().find(|t| t.kind == TrackKind::Text).unwrap().id;
        let id = ClipId(p.fresh_id());
        (
            tid,
            Clip {
                id,
                start_secs: a,
                end_secs: b,
                parts: vec![],
                cfg: None,
                content: ClipContent::Text {
                    prompt: "a person walks forward".into(),
                },
            },
        )
    }

    #[test]
    fn a_drag_is_one_undo_step() {
        let mut p = Project::empty();
        let mut h = History::default();
        let (tid, clip) = text_clip(&mut p, 1.0, 3.0);
        let id = clip.id;
        h.apply(&mut p, &Command::AddClips(vec![(tid, clip)]), None).unwrap();
        for _ in 0..10 {
            h.apply(
                &mut p,
                &Command::MoveClips {
                    ids: vec![id],
                    delta_secs: 0.1,
                },
                Some(super::super::MergeKey::Gesture(7)),
            )
            .unwrap();
        }
        h.seal();
        let (_, c) = p.clip(id).unwrap();
        assert!((c.start_secs - 2.0).abs() < 1e-5);
        assert!(h.undo(&mut p));
        assert!((p.clip(id).unwrap().1.start_secs - 1.0).abs() < 1e-6);
        assert!(h.undo(&mut p));
        assert!(p.clip(id).is_none());
        assert!(!h.undo(&mut p));
        assert!(h.redo(&mut p) && h.redo(&mut p));
        assert!((p.clip(id).unwrap().1.start_secs - 2.0).abs() < 1e-5);
    }

    #[test]
    fn trims_and_splits_keep_audio_in_place() {
        let mut p = Project::empty();
        let tid = p.tracks.iter().find(|t| t.kind == TrackKind::Audio).unwrap().id;
        let clip = Clip {
            id: ClipId(p.fresh_id()),
            start_secs: 2.0,
            end_secs: 8.0,
            parts: vec![],
            cfg: None,
            content: ClipContent::Audio {
                file: "/tmp/x.wav".into(),
                in_secs: 0.0,
                gain: 1.0,
            },
        };
        let id = clip.id;
        p.apply(&Command::AddClips(vec![(tid, clip)])).unwrap();
        p.apply(&Command::TrimClip {
            id,
            edge: Edge::Start,
            secs: 3.0,
        })
        .unwrap();
        let c = p.clip(id).unwrap().1.clone();
        assert_eq!(c.start_secs, 3.0);
        assert!(matches!(c.content, ClipContent::Audio { in_secs, .. } if (in_secs - 1.0).abs() < 1e-6));
        // Trimming past the other edge leaves one frame, never a negative clip.
        p.apply(&Command::TrimClip {
            id,
            edge: Edge::End,
            secs: 1.0,
        })
        .unwrap();
        assert!((p.clip(id).unwrap().1.duration_secs() - MIN_CLIP_SECS).abs() < 1e-6);
        p.apply(&Command::TrimClip {
            id,
            edge: Edge::End,
            secs: 8.0,
        })
        .unwrap();
        let new_id = ClipId(p.fresh_id());
        p.apply(&Command::SplitClip {
            id,
            at_secs: 5.0,
            new_id,
        })
        .unwrap();
        let right = p.clip(new_id).unwrap().1.clone();
        assert_eq!((right.start_secs, right.end_secs), (5.0, 8.0));
        assert!(matches!(right.content, ClipContent::Audio { in_secs, .. } if (in_secs - 3.0).abs() < 1e-6));
        assert_eq!(p.clip(id).unwrap().1.end_secs, 5.0);
        // Outside the clip: an error, nothing changed.
        let before = p.clone();
        assert!(p
            .apply(&Command::SplitClip {
                id,
                at_secs: 9.0,
                new_id: ClipId(999)
            })
            .is_err());
        assert_eq!(p, before);
    }

    #[test]
    fn clips_only_go_on_tracks_of_their_kind() {
        let mut p = Project::empty();
        let (_, clip) = text_clip(&mut p, 0.0, 1.0);
        let audio = p.tracks.iter().find(|t| t.kind == TrackKind::Audio).unwrap().id;
        let e = p
            .apply(&Command::AddClips(vec![(audio, clip)]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot go on the Speech track"), "{e}");
    }

    #[test]
    fn splitting_a_path_keeps_both_halves_continuous() {
        let (l, r) = split_path(&[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]], 0.25);
        assert_eq!(l, vec![[0.0, 0.0], [1.0, 0.0]]);
        assert_eq!(r, vec![[1.0, 0.0], [2.0, 0.0], [2.0, 2.0]]);
    }
}
