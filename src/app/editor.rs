//! The editor's state, its messages, undo and playback; what else it can do is in
//! clip_edit, generation and files. Panels only read this state and call these methods
//! or queue [`Action`]s, so tests can drive the same paths the mouse does.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::playback::{AudioCache, Mix, Playback};
use super::timeline::{Action, SelectMode, TimelineState};
use super::worker::Worker;
use crate::moco::timeline::Assignment;
use crate::motion::features::FEATURE_FPS;
use crate::project::file::{self, Recovery};
use crate::project::{Clip, ClipId, Command, History, Project, TrackId, TrackKind};

/// How often unsaved work goes to the recovery file.
pub const AUTOSAVE_EVERY: Duration = Duration::from_secs(30);
/// How often a busy worker is polled for progress and the forming take.
pub const WORKER_POLL_EVERY: Duration = Duration::from_millis(100);
/// How long an information line stays on the message bar (errors stay until dismissed).
pub const INFO_SHOWN_FOR: Duration = Duration::from_secs(6);
/// What [`Editor::repaint_after`] answers when nothing is due: no frame until input
/// comes (egui's own "no repaint requested").
pub const NOTHING_DUE: Duration = Duration::MAX;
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
pub(super) struct Copied {
    pub(super) kind: TrackKind,
    pub(super) track: TrackId,
    pub(super) clip: Clip,
}

/// Everything the editor holds.
pub struct Editor {
    pub doc: Project,
    pub history: History,
    /// The project file, once saved or opened.
    pub path: Option<PathBuf>,
    pub(super) saved_revision: u64,
    pub selection: BTreeSet<ClipId>,
    pub playhead_secs: f32,
    pub timeline: TimelineState,
    pub worker: Worker,
    pub playback: Playback,
    pub audio: AudioCache,
    pub(super) mix_revision: Option<u64>,
    pub messages: Vec<Message>,
    pub options: EditorOptions,
    pub(super) last_autosave: Instant,
    pub(super) autosave_revision: u64,
    pub modal: Option<Modal>,
    /// Set once the user agreed to quit.
    pub quit_confirmed: bool,
    /// A previous session's recovery file waits for Recover or Discard: until then it
    /// is neither overwritten by autosaves nor removed at quit.
    pub recovery_pending: bool,
    pub(super) clipboard: Vec<Copied>,
    pub(super) assignment: Option<(u64, Assignment, Vec<ClipId>)>,
    /// Seconds each frame's UI took (the last few hundred), for `moco bench editor`.
    pub frame_secs: Vec<f64>,
    /// Which view fills the bottom panel.
    pub bottom_tab: BottomTab,
    pub(crate) inspector_merge: u64,
    pub export_window: super::export_window::ExportWindow,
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
    /// The phrases the text model knows (`MODELS/t2m/phrases.json`), for the prompt
    /// field's suggestions; `None` where the file is absent or unreadable (no
    /// suggestions, never an error: prompts work without it).
    pub phrases: Option<crate::encode::phrases::PhraseBook>,
    /// What each text clip drew on from the motion library in the latest generation
    /// (the clips as they were when it started).
    pub drawn: std::collections::HashMap<ClipId, crate::moco::library::Drawn>,
    /// The clip of each condition of the scene being generated.
    pub(super) generating_ids: Vec<ClipId>,
    /// The folder of the scene or project opened last: where Relink searches for
    /// moved media (else the project file's folder).
    pub media_root: Option<PathBuf>,
    /// The document's offline media at a revision (see [`Editor::offline_media`]).
    pub(super) offline: Option<(u64, Vec<crate::project::media::OfflineMedia>)>,
    /// Live editing: what an edit touched, regenerated at once.
    pub live: super::live_state::LiveState,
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
            worker: Worker::new(options.models_dir.clone()).in_background(),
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
            drawn: Default::default(),
            generating_ids: Vec::new(),
            media_root: None,
            offline: None,
            live: super::live_state::LiveState::new(),
            frame_secs: Vec::new(),
            bottom_tab: BottomTab::Timeline,
            inspector_merge: 0,
            export_window: Default::default(),
            character: None,
            viewport: None,
            face: Default::default(),
            regen_parts: Vec::new(),
            variation_count: DEFAULT_VARIATIONS,
            phrases: crate::encode::phrases::PhraseBook::load(&options.models_dir.join("t2m/phrases.json")).ok(),
        };
        if let Some(n) = ed.playback.notice.clone() {
            ed.info(n);
        }
        ed.sweep_temps(&options.state_dir);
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

    /// Removes the temp files that killed writes of ours left in `dir`, and says so.
    pub(super) fn sweep_temps(&mut self, dir: &std::path::Path) {
        let removed = crate::fsio::remove_stale_temps(dir);
        if removed > 0 {
            self.info(format!(
                "removed {removed} temporary file(s) that interrupted writes left in {}",
                dir.display()
            ));
        }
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

    /// The selected clips, in selection order.
    pub fn selected_clips(&self) -> Vec<&Clip> {
        self.selection
            .iter()
            .filter_map(|id| self.doc.clip(*id))
            .map(|(_, c)| c)
            .collect()
    }

    /// From the first selected clip's start to the last one's end.
    pub fn selected_span_secs(&self) -> Option<(f32, f32)> {
        let clips = self.selected_clips();
        let a = clips.iter().map(|c| c.start_secs).reduce(f32::min)?;
        let b = clips.iter().map(|c| c.end_secs).reduce(f32::max)?;
        Some((a, b))
    }

    /// How soon the editor wants its next frame when no input comes: at once while
    /// playing or dragging (the picture moves every frame), at the worker's polling rate
    /// while generating (a step takes far longer than a frame), else when something is
    /// due (an information line to take down, an autosave of changes the recovery file
    /// lacks), and never when nothing is.
    pub fn repaint_after(&self) -> Duration {
        if self.playback.is_playing() || self.timeline.is_dragging() {
            return Duration::ZERO;
        }
        if self.worker.is_busy() {
            return WORKER_POLL_EVERY;
        }
        let now = Instant::now();
        let until = |at: Instant, after: Duration| at.checked_add(after).map(|t| t.saturating_duration_since(now));
        let fades = self
            .messages
            .iter()
            .filter(|m| !m.error)
            .filter_map(|m| until(m.at, INFO_SHOWN_FOR));
        let autosave = self
            .autosave_due()
            .then(|| until(self.last_autosave, self.options.autosave_every))
            .flatten();
        fades.chain(autosave).min().unwrap_or(NOTHING_DUE)
    }

    /// Whether the next autosave would write: changes the recovery file lacks, and no
    /// earlier session's recovery waiting for an answer.
    pub(super) fn autosave_due(&self) -> bool {
        !self.recovery_pending && self.autosave_revision != self.history.revision && self.is_dirty()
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
        let character = match super::export_window::default_character(&mut self.character) {
            Ok(c) => c,
            Err(e) => return self.error(format!("3D view unavailable: {e}")),
        };
        match super::viewport::ViewportPanel::new(render_state, (*character).clone()) {
            Ok(v) => self.viewport = Some(v),
            Err(e) => self.error(format!("3D view unavailable: {e}")),
        }
    }
}
