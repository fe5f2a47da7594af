//! The editor's state and every action it can take. Panels (in `panels.rs`) only read
//! this state and call these methods or queue [`Action`]s, so tests can drive the same
//! paths the mouse does.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::playback::{AudioCache, Mix, Playback};
use super::timeline::{Action, SelectMode, TimelineState};
use super::worker::{Worker, WorkerEvent};
use crate::moco::scene::Scene;
use crate::moco::scene::Variant;
use crate::moco::timeline::{resolve, Assignment, Modalities};
use crate::motion::features::FEATURE_FPS;
use crate::project::file::{self, absolute, Recovery};
use crate::project::{Clip, ClipContent, ClipId, Command, History, Project, Take, TakeId, TrackId, TrackKind};

/// How often unsaved work goes to the recovery file.
pub const AUTOSAVE_EVERY: Duration = Duration::from_secs(30);
/// The prompt a new text clip starts with.
pub const DEFAULT_PROMPT: &str = "a person walks forward";

/// Where the editor finds and keeps things.
#[derive(Clone, Debug)]
pub struct EditorOptions {
    /// Folder with t2m/, s2g/, t2v/, s2d/.
    pub models_dir: PathBuf,
    /// Recovery file and recent files.
    pub state_dir: PathBuf,
    /// A project or scene to open at start.
    pub open: Option<PathBuf>,
    /// The scene opened when nothing else is (the demo).
    pub default_scene: Option<PathBuf>,
    /// How often unsaved work goes to the recovery file.
    pub autosave_every: Duration,
}

impl EditorOptions {
    /// The bundled models and demo scene of the data root, the user's state folder.
    pub fn standard(open: Option<PathBuf>) -> EditorOptions {
        let data = crate::resources::data_root();
        EditorOptions {
            models_dir: data.models(),
            state_dir: file::state_dir(),
            open,
            default_scene: Some(data.assets().join("demo.scene.json")),
            autosave_every: AUTOSAVE_EVERY,
        }
    }
}

/// A line for the user.
#[derive(Clone, Debug)]
pub struct Message {
    pub text: String,
    pub error: bool,
    pub at: Instant,
}

/// Modal questions.
pub enum Modal {
    /// Offer the autosave of an editor that did not quit cleanly.
    Recover(Box<Recovery>),
    /// Unsaved changes when quitting (or opening/new): what to do with them.
    Unsaved(AfterUnsaved),
}

/// What was asked for when the unsaved-changes question came up.
#[derive(Clone, Debug, PartialEq)]
pub enum AfterUnsaved {
    Quit,
    New,
    Open(PathBuf),
}

/// A copied clip: its track kind and its times relative to the copied group's start.
#[derive(Clone, Debug)]
struct Copied {
    kind: TrackKind,
    track: TrackId,
    clip: Clip,
}

/// Everything the editor holds.
pub struct Editor {
    pub doc: Project,
    pub history: History,
    /// The project file, once saved or opened.
    pub path: Option<PathBuf>,
    saved_revision: u64,
    pub selection: BTreeSet<ClipId>,
    pub playhead_secs: f32,
    pub timeline: TimelineState,
    pub worker: Worker,
    pub playback: Playback,
    pub audio: AudioCache,
    mix_revision: Option<u64>,
    pub messages: Vec<Message>,
    pub options: EditorOptions,
    last_autosave: Instant,
    autosave_revision: u64,
    pub modal: Option<Modal>,
    /// Set once the user agreed to quit.
    pub quit_confirmed: bool,
    /// A previous session's recovery file waits for Recover or Discard: until then it
    /// is neither overwritten by autosaves nor removed at quit.
    pub recovery_pending: bool,
    clipboard: Vec<Copied>,
    assignment: Option<(u64, Assignment, Vec<ClipId>)>,
    /// Seconds each frame's UI took (the last few hundred), for `moco bench editor`.
    pub frame_secs: Vec<f64>,
    /// Which view fills the bottom panel.
    pub bottom_tab: BottomTab,
    pub(crate) inspector_merge: u64,
    pub export_window: super::export_ui::ExportWindow,
    /// The default human, loaded on first use.
    pub character: Option<Result<Arc<crate::body::character::Character>, String>>,
    /// The 3D viewport, when the window has a wgpu renderer (else the 2D preview shows).
    pub viewport: Option<super::viewport::ViewportPanel>,
    /// The active take's face curves (the default human's mouth and blinks).
    pub face: super::face::FaceCache,
    /// Body parts "Regenerate selection" regenerates (empty: the whole body).
    pub regen_parts: Vec<crate::body::BodyPart>,
    /// How many variations "Variations" makes of the selected clip's span.
    pub variation_count: usize,
}

/// Variations made at once unless changed.
pub const DEFAULT_VARIATIONS: usize = 3;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BottomTab {
    Timeline,
    Plots,
}

impl Editor {
    /// A new editor: the recovery file is offered if there is one; else `options.open`,
    /// else the default scene, else an empty project.
    pub fn new(options: EditorOptions, playback: Playback) -> Editor {
        let mut ed = Editor {
            doc: Project::empty(),
            history: History::default(),
            path: None,
            saved_revision: 0,
            selection: BTreeSet::new(),
            playhead_secs: 0.0,
            timeline: TimelineState::default(),
            worker: Worker::new(options.models_dir.clone()),
            playback,
            audio: AudioCache::default(),
            mix_revision: None,
            messages: Vec::new(),
            options: options.clone(),
            last_autosave: Instant::now(),
            autosave_revision: 0,
            modal: None,
            quit_confirmed: false,
            recovery_pending: false,
            clipboard: Vec::new(),
            assignment: None,
            frame_secs: Vec::new(),
            bottom_tab: BottomTab::Timeline,
            inspector_merge: 0,
            export_window: Default::default(),
            character: None,
            viewport: None,
            face: Default::default(),
            regen_parts: Vec::new(),
            variation_count: DEFAULT_VARIATIONS,
        };
        if let Some(n) = ed.playback.notice.clone() {
            ed.info(n);
        }
        match file::read_recovery(&options.state_dir) {
            Ok(Some(r)) => {
                ed.modal = Some(Modal::Recover(Box::new(r)));
                ed.recovery_pending = true;
            }
            Ok(None) => {}
            Err(e) => ed.error(e.to_string()),
        }
        if let Some(p) = &options.open {
            ed.open_path(p);
        } else if let Some(s) = &options.default_scene {
            if s.exists() {
                ed.import_scene(s);
                ed.path = None;
            }
        }
        ed
    }

    pub fn info(&mut self, text: impl Into<String>) {
        self.messages.push(Message {
            text: text.into(),
            error: false,
            at: Instant::now(),
        });
    }

    pub fn error(&mut self, text: impl Into<String>) {
        let text = text.into();
        tracing::warn!("{text}");
        self.messages.push(Message {
            text,
            error: true,
            at: Instant::now(),
        });
    }

    pub fn is_dirty(&self) -> bool {
        self.history.revision != self.saved_revision
    }

    /// Window title: file name and a star for unsaved changes.
    pub fn title(&self) -> String {
        let name = self
            .path
            .as_ref()
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "Untitled".into());
        format!("{}{name} — MOCO Studio", if self.is_dirty() { "● " } else { "" })
    }

    /// Applies an edit; an invalid one becomes a message and changes nothing.
    pub fn apply(&mut self, cmd: Command, merge: Option<crate::project::MergeKey>) -> bool {
        match self.history.apply(&mut self.doc, &cmd, merge) {
            Ok(()) => {
                let live: BTreeSet<ClipId> = self
                    .selection
                    .iter()
                    .copied()
                    .filter(|id| self.doc.clip(*id).is_some())
                    .collect();
                self.selection = live;
                true
            }
            Err(e) => {
                self.error(e.to_string());
                false
            }
        }
    }

    pub fn undo(&mut self) {
        if self.history.undo(&mut self.doc) {
            self.selection.retain(|id| self.doc.clip(*id).is_some());
        }
    }

    pub fn redo(&mut self) {
        if self.history.redo(&mut self.doc) {
            self.selection.retain(|id| self.doc.clip(*id).is_some());
        }
    }

    /// Applies what the timeline asked for.
    pub fn handle(&mut self, action: Action) {
        match action {
            Action::Command(cmd, merge) => {
                self.apply(cmd, merge);
            }
            Action::Seal => self.history.seal(),
            Action::Select(id, mode) => match mode {
                SelectMode::Replace => {
                    self.selection.clear();
                    self.selection.insert(id);
                }
                SelectMode::Toggle => {
                    if !self.selection.remove(&id) {
                        self.selection.insert(id);
                    }
                }
                SelectMode::Keep => {
                    if !self.selection.contains(&id) {
                        self.selection.clear();
                        self.selection.insert(id);
                    }
                }
            },
            Action::ClearSelection => self.selection.clear(),
            Action::SetPlayhead(secs) => self.seek(secs),
            Action::AddClipAt(track, secs) => self.add_clip_on(track, secs),
        }
    }

    pub fn seek(&mut self, secs: f32) {
        let secs = if secs.is_finite() { secs } else { 0.0 };
        // `clamp` panics on a NaN or negative bound; a project's length is validated
        // on load, but the playhead must never be what takes the editor down.
        let end = self.doc.settings.duration_secs;
        let end = if end.is_finite() && end > 0.0 { end } else { 0.0 };
        self.playhead_secs = secs.clamp(0.0, end);
        self.playback.seek(self.playhead_secs);
    }

    pub fn toggle_play(&mut self) {
        if self.playback.is_playing() {
            self.playback.pause();
        } else {
            if self.playhead_secs >= self.doc.settings.duration_secs - 1e-3 {
                self.seek(0.0);
            }
            self.playback.play();
        }
    }

    /// Steps the playhead by whole motion frames.
    pub fn step_frames(&mut self, frames: i32) {
        let f = (self.playhead_secs * FEATURE_FPS).round() as i32 + frames;
        self.seek(f.max(0) as f32 / FEATURE_FPS);
    }

    /// Keeps the playhead and the audio mix in step with the transport and the document.
    pub fn update_playback(&mut self) {
        if self.mix_revision != Some(self.history.revision) {
            let mix = Mix::of_project(&self.doc, &mut self.audio, self.playback.rate());
            self.playback.set_mix(mix);
            self.playback.set_loop(self.doc.loop_region);
            self.mix_revision = Some(self.history.revision);
        }
        if self.playback.is_playing() {
            let t = self.playback.time_secs() as f32;
            if t >= self.doc.settings.duration_secs && self.doc.loop_region.is_none() {
                self.playback.pause();
                self.seek(self.doc.settings.duration_secs);
            } else {
                self.playhead_secs = t.min(self.doc.settings.duration_secs);
            }
        }
    }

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
    fn take_frame_at(&self, secs: f32) -> Option<(std::sync::Arc<crate::motion::Motion>, usize)> {
        let take = self.doc.active_take()?;
        let n = take.motion.frame_count();
        if n == 0 {
            return None;
        }
        let f = ((secs * take.motion.fps).round().max(0.0) as usize).min(n - 1);
        Some((take.motion.clone(), f))
    }

    fn take_root_at(&self, secs: f32) -> Option<[f32; 3]> {
        let (m, f) = self.take_frame_at(secs)?;
        Some(m.root_translation[f].to_array())
    }

    fn take_joint_at(&self, secs: f32, joint: usize) -> Option<[f32; 3]> {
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
        let at = f as f32 / m.fps;
        self.add_constraint_clip(
            track,
            ClipContent::Pose {
                rotations,
                root: Some(root),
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

    fn first_track(&self, kind: TrackKind) -> Option<TrackId> {
        self.doc.tracks.iter().find(|t| t.kind == kind).map(|t| t.id)
    }

    fn fit_end(&self, start: f32, want: f32) -> f32 {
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

    /// The scene the worker would generate now, validated.
    pub fn scene(&self) -> Result<(Scene, Vec<ClipId>), String> {
        let (scene, ids) = self.doc.to_scene();
        scene.validate().map_err(|e| {
            // Name the clip, not the condition index the user never sees.
            e.to_string()
        })?;
        Ok((scene, ids))
    }

    /// Which condition drives which part per frame, cached per document revision.
    pub fn assignment(&mut self) -> Option<(&Assignment, &[ClipId])> {
        let rev = self.history.revision;
        if self.assignment.as_ref().is_none_or(|(r, _, _)| *r != rev) {
            let (scene, ids) = self.doc.to_scene();
            let modalities = match scene.variant {
                Variant::TextOnly => Modalities::TextOnly,
                Variant::AudioOnly => Modalities::AudioOnly,
                _ => Modalities::All,
            };
            let a = resolve(&scene, modalities);
            self.assignment = Some((rev, a, ids));
        }
        self.assignment.as_ref().map(|(_, a, ids)| (a, ids.as_slice()))
    }

    /// Starts generating the current scene.
    pub fn generate(&mut self) {
        match self.scene() {
            Ok((scene, _)) => {
                self.worker.start(scene);
            }
            Err(e) => self.error(format!("cannot generate: {e}")),
        }
    }

    /// The span "Regenerate selection" works on: the loop region, else the selected
    /// clips' span.
    pub fn edit_region_secs(&self) -> Option<(f32, f32)> {
        self.doc.loop_region.or_else(|| self.selected_span_secs())
    }

    fn selected_span_secs(&self) -> Option<(f32, f32)> {
        let clips: Vec<&Clip> = self
            .selection
            .iter()
            .filter_map(|id| self.doc.clip(*id))
            .map(|(_, c)| c)
            .collect();
        let a = clips.iter().map(|c| c.start_secs).reduce(f32::min)?;
        let b = clips.iter().map(|c| c.end_secs).reduce(f32::max)?;
        Some((a, b))
    }

    /// The active take as the kept take of an edit over `region` (seconds), checked
    /// against the scene it would be regenerated under.
    fn inpaint_of(
        &self,
        region: (f32, f32),
        parts: Vec<crate::body::BodyPart>,
    ) -> Result<(Scene, crate::moco::inpaint::Inpaint), String> {
        let take = self
            .doc
            .active_take()
            .ok_or("there is no take to edit: Generate one first")?;
        let (scene, _) = self.scene()?;
        if take.motion.frame_count() != scene.frames() {
            return Err(format!(
                "{} is {:.2} s but the scene is now {:.2} s: generate the whole take again",
                take.name,
                take.motion.duration_secs(),
                scene.duration_secs
            ));
        }
        let inpaint = crate::moco::inpaint::Inpaint::region_secs((*take.motion).clone(), region.0, region.1, parts)
            .map_err(|e| e.to_string())?;
        Ok((scene, inpaint))
    }

    /// A seed no take of this project used yet, after the scene's.
    fn fresh_seed(&self, from: u64) -> u64 {
        let mut s = from.wrapping_add(1);
        while self.doc.takes.iter().any(|t| t.seed == s) {
            s = s.wrapping_add(1);
        }
        s
    }

    /// "Regenerate selection": the loop region (or the selected clips' span) of the
    /// active take, the parts in `regen_parts`, with a fresh seed; the rest of the take
    /// is kept. The result arrives as a new take (Keep / Discard).
    pub fn regenerate_selection(&mut self) {
        let Some(region) = self.edit_region_secs() else {
            return self.error("Regenerate selection: Shift+drag a time range on the ruler or select clips first");
        };
        match self.inpaint_of(region, self.regen_parts.clone()) {
            Ok((scene, inpaint)) => {
                let seed = self.fresh_seed(scene.seed);
                self.worker.start_regenerate(scene, inpaint, vec![seed]);
            }
            Err(e) => self.error(format!("cannot regenerate {:.2}–{:.2} s: {e}", region.0, region.1)),
        }
    }

    /// `variation_count` variations of the selected clip's span (its parts), each with
    /// its own seed, as new takes; keep one.
    pub fn variations(&mut self) {
        let clips: Vec<&Clip> = self
            .selection
            .iter()
            .filter_map(|id| self.doc.clip(*id))
            .map(|(_, c)| c)
            .collect();
        let [clip] = clips[..] else {
            return self.error("Variations: select one clip");
        };
        let region = (clip.start_secs, clip.end_secs);
        let parts = clip.parts.clone();
        match self.inpaint_of(region, parts) {
            Ok((scene, inpaint)) => {
                let mut seeds = Vec::new();
                let mut s = scene.seed;
                for _ in 0..self.variation_count.clamp(1, 16) {
                    s = self.fresh_seed(s);
                    seeds.push(s);
                }
                self.worker.start_regenerate(scene, inpaint, seeds);
            }
            Err(e) => self.error(format!(
                "cannot make variations of {:.2}–{:.2} s: {e}",
                region.0, region.1
            )),
        }
    }

    /// A new seed, then Generate.
    pub fn regenerate_new_seed(&mut self) {
        let mut s = self.doc.settings.clone();
        s.seed = s.seed.wrapping_add(1);
        if self.apply(Command::SetSettings(s), None) {
            self.generate();
        }
    }

    pub fn cancel_generation(&mut self) {
        self.worker.cancel();
    }

    /// Takes the worker's results in.
    pub fn poll_worker(&mut self) {
        match self.worker.poll() {
            Some(WorkerEvent::Finished { motion, scene, secs }) => {
                let id = TakeId(self.doc.fresh_id());
                let n = self.doc.takes.len() + 1;
                let take = Take {
                    id,
                    name: format!("Take {n}"),
                    seed: scene.seed,
                    steps: scene.steps,
                    variant: scene.variant,
                    kept: false,
                    motion: Arc::new(motion),
                };
                if self.apply(Command::AddTake(take), None) {
                    self.info(format!("Take {n} generated in {secs:.1} s (seed {})", scene.seed));
                }
            }
            Some(WorkerEvent::Regenerated {
                takes,
                scene,
                region_secs: (a, b),
                secs,
            }) => {
                let count = takes.len();
                for (k, (seed, motion)) in takes.into_iter().enumerate() {
                    let id = TakeId(self.doc.fresh_id());
                    let n = self.doc.takes.len() + 1;
                    let what = if count == 1 {
                        format!("{a:.1}–{b:.1} s regenerated")
                    } else {
                        format!("variation {} of {a:.1}–{b:.1} s", k + 1)
                    };
                    let take = Take {
                        id,
                        name: format!("Take {n} ({what})"),
                        seed,
                        steps: scene.steps,
                        variant: scene.variant,
                        kept: false,
                        motion: Arc::new(motion),
                    };
                    self.apply(Command::AddTake(take), None);
                }
                self.info(format!(
                    "{count} take(s) of {a:.1}–{b:.1} s in {secs:.1} s; the rest of the take is unchanged"
                ));
            }
            Some(WorkerEvent::Failed(e)) => self.error(format!("generation failed: {e}")),
            Some(WorkerEvent::Cancelled) => self.info("generation cancelled"),
            None => {}
        }
    }

    pub fn keep_take(&mut self, id: TakeId) {
        self.apply(Command::KeepTake(id), None);
    }

    pub fn discard_take(&mut self, id: TakeId) {
        self.apply(Command::RemoveTake(id), None);
    }

    // ---- files ----

    /// A fresh project (the caller has dealt with unsaved changes).
    pub fn new_project(&mut self) {
        self.replace_document(Project::empty(), None);
    }

    fn replace_document(&mut self, doc: Project, path: Option<PathBuf>) {
        self.worker.cancel();
        self.playback.pause();
        self.doc = doc;
        self.history.clear();
        self.saved_revision = self.history.revision;
        self.autosave_revision = self.history.revision;
        self.path = path;
        self.selection.clear();
        self.seek(0.0);
        self.timeline = TimelineState::default();
        self.assignment = None;
    }

    /// Opens a project (`.moco`) or imports a scene (`.json`). On error the current
    /// document stays and the file is not touched.
    pub fn open_path(&mut self, path: &Path) {
        let is_scene = path
            .file_name()
            .is_some_and(|n| n.to_string_lossy().ends_with(".scene.json"))
            || path.extension().is_some_and(|e| e == "json");
        if is_scene {
            return self.import_scene(path);
        }
        match file::load(path) {
            Ok(doc) => {
                self.replace_document(doc, Some(absolute(path)));
                let _ = file::add_recent(&self.options.state_dir, path);
                self.info(format!("opened {}", path.display()));
            }
            Err(e) => self.error(e.to_string()),
        }
    }

    /// Imports a scene file as a new untitled project.
    pub fn import_scene(&mut self, path: &Path) {
        // A pipe picked in the file dialog would block the window for good.
        if let Err(e) = crate::fsio::open_regular(path) {
            return self.error(e.to_string());
        }
        match Scene::load(path) {
            Ok(scene) => {
                let doc = Project::from_scene(&scene);
                // The scene's own check leaves some settings open (cfg, seams, gains).
                if let Err(e) = doc.validate() {
                    return self.error(format!("{}: {e}", path.display()));
                }
                self.replace_document(doc, None);
            }
            Err(e) => self.error(e.to_string()),
        }
    }

    /// Saves to the project's file; false if it has none yet (ask with Save As).
    pub fn save(&mut self) -> bool {
        let Some(path) = self.path.clone() else { return false };
        self.save_as(&path)
    }

    pub fn save_as(&mut self, path: &Path) -> bool {
        let mut path = path.to_path_buf();
        if path.extension().is_none() {
            path.set_extension(file::EXTENSION);
        }
        match file::save(&self.doc, &path) {
            Ok(()) => {
                self.saved_revision = self.history.revision;
                self.autosave_revision = self.history.revision;
                self.path = Some(absolute(&path));
                file::clear_recovery(&self.options.state_dir);
                let _ = file::add_recent(&self.options.state_dir, &path);
                self.info(format!("saved {}", path.display()));
                true
            }
            Err(e) => {
                self.error(format!("not saved: {e}"));
                false
            }
        }
    }

    /// Writes the recovery file if there are changes it lacks and the interval passed
    /// (`force` skips the wait).
    pub fn autosave(&mut self, force: bool) {
        if !force && self.last_autosave.elapsed() < self.options.autosave_every {
            return;
        }
        self.last_autosave = Instant::now();
        if self.recovery_pending {
            return;
        }
        if self.autosave_revision == self.history.revision || !self.is_dirty() {
            return;
        }
        match file::write_recovery(&self.doc, &self.options.state_dir, self.path.as_deref()) {
            Ok(()) => self.autosave_revision = self.history.revision,
            Err(e) => self.error(format!("autosave failed: {e}")),
        }
    }

    /// Takes the autosaved work in (unsaved, so the user saves it where they want).
    /// The recovery file stays until that work is saved (or the user quits with
    /// "Don't save"), so a crash now still leaves it.
    pub fn recover(&mut self, r: Recovery) {
        let path = r.of.clone();
        self.replace_document(r.project, path);
        self.saved_revision = u64::MAX;
        self.recovery_pending = false;
        self.info("recovered the autosaved work; save it to keep it");
    }

    /// The user chose Discard at the recovery prompt.
    pub fn discard_recovery(&mut self) {
        self.recovery_pending = false;
        file::clear_recovery(&self.options.state_dir);
        self.info("discarded the autosaved work");
    }

    /// A quit: this session's autosave is no longer needed (the user saved or chose
    /// "Don't save"). A previous session's recovery file nobody decided about is kept,
    /// to be offered again at the next start.
    pub fn on_quit(&mut self) {
        self.worker.cancel();
        if !self.recovery_pending {
            file::clear_recovery(&self.options.state_dir);
        }
    }

    /// Asks before throwing unsaved changes away; runs `then` at once if there are none.
    pub fn guard_unsaved(&mut self, then: AfterUnsaved) {
        if self.is_dirty() {
            self.modal = Some(Modal::Unsaved(then));
        } else {
            self.run_after_unsaved(then);
        }
    }

    pub fn run_after_unsaved(&mut self, then: AfterUnsaved) {
        match then {
            AfterUnsaved::Quit => self.quit_confirmed = true,
            AfterUnsaved::New => self.new_project(),
            AfterUnsaved::Open(p) => self.open_path(&p),
        }
    }

    /// Records one frame's UI time.
    pub fn record_frame(&mut self, secs: f64) {
        if self.frame_secs.len() >= 4096 {
            self.frame_secs.drain(..2048);
        }
        self.frame_secs.push(secs);
    }
}

impl Editor {
    /// Sets up the 3D viewport on the window's wgpu renderer with the default human; on
    /// failure the 2D preview stays and the user is told why.
    pub fn attach_viewport(&mut self, render_state: &eframe::egui_wgpu::RenderState) {
        let character = match super::export_ui::default_character(&mut self.character) {
            Ok(c) => c,
            Err(e) => return self.error(format!("3D view unavailable: {e}")),
        };
        match super::viewport::ViewportPanel::new(render_state, (*character).clone()) {
            Ok(v) => self.viewport = Some(v),
            Err(e) => self.error(format!("3D view unavailable: {e}")),
        }
    }
}
