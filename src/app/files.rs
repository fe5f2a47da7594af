//! The editor's project files: new, open, import, save, autosave and recovery, and what
//! happens after the unsaved-changes question.

use std::path::{Path, PathBuf};
use std::time::Instant;

use super::editor::{AfterUnsaved, Editor, Modal};
use super::timeline::TimelineState;
use crate::moco::scene::Scene;
use crate::project::file::{self, absolute, Recovery};
use crate::project::Project;

impl Editor {
    /// A fresh project (the caller has dealt with unsaved changes).
    pub fn new_project(&mut self) {
        self.replace_document(Project::empty(), None);
    }

    pub(super) fn replace_document(&mut self, doc: Project, path: Option<PathBuf>) {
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
        self.offline = None;
        self.media_root = None;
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
                self.media_root = absolute(path).parent().map(Path::to_path_buf);
                if let Some(dir) = self.media_root.clone() {
                    self.sweep_temps(&dir);
                }
                let _ = file::add_recent(&self.options.state_dir, path);
                self.info(format!("opened {}", path.display()));
                self.announce_offline();
            }
            Err(e) => self.error(e.to_string()),
        }
    }

    /// Imports a scene file as a new untitled project. Audio it names that is not
    /// there does not stop it: those clips open offline, to be relinked.
    pub fn import_scene(&mut self, path: &Path) {
        // A pipe picked in the file dialog would block the window for good.
        if let Err(e) = crate::fsio::open_regular(path) {
            return self.error(e.to_string());
        }
        match Scene::load_for_editor(path) {
            Ok((scene, _missing, left_out)) => {
                let doc = Project::from_scene(&scene);
                // The scene's own check leaves some settings open (cfg, seams, gains).
                if let Err(e) = doc.validate() {
                    return self.error(format!("{}: {e}", path.display()));
                }
                self.replace_document(doc, None);
                self.media_root = absolute(path).parent().map(Path::to_path_buf);
                self.announce_offline();
                for note in left_out {
                    self.error(note);
                }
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
        if !self.autosave_due() {
            return;
        }
        // Said once at start (read_recovery); repeating it every interval would bury the
        // other messages.
        if file::check_state_dir(&self.options.state_dir).is_err() {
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
}
