//! Offline media in the editor: which clips are offline, the message on opening such a
//! scene, Relink (a file dialog or a search of the scene's folder, both one undoable
//! [`Command::RelinkMedia`]) and the inspector's row for it. What is offline and the
//! search are `project::media`'s; this file only asks and shows.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use super::editor::Editor;
use crate::project::media::{self, MediaUse, OfflineMedia};
use crate::project::{ClipId, Command};

/// What the inspector's offline row asked for.
enum RelinkAsk {
    Dialog,
    Search,
}

impl Editor {
    /// The document's offline media (speech clips, speech model, export rig), looked at
    /// again whenever the document changed.
    pub fn offline_media(&mut self) -> &[OfflineMedia] {
        let rev = self.history.revision;
        if self.offline.as_ref().is_none_or(|(r, _)| *r != rev) {
            self.offline = Some((rev, media::offline_media(&self.doc)));
        }
        self.offline.as_ref().map(|(_, m)| m.as_slice()).unwrap_or_default()
    }

    /// The clips whose media is offline.
    pub fn offline_clip_ids(&mut self) -> BTreeSet<ClipId> {
        media::offline_clips(self.offline_media())
    }

    /// Where Relink searches: the opened scene's or project's folder, else the project
    /// file's.
    pub fn relink_search_root(&self) -> Option<PathBuf> {
        self.media_root
            .clone()
            .or_else(|| self.path.as_ref().and_then(|p| p.parent().map(Path::to_path_buf)))
    }

    /// After opening: says which files are offline and selects the first offline clip,
    /// so the inspector shows its Relink row.
    pub(super) fn announce_offline(&mut self) {
        let offline = self.offline_media().to_vec();
        if offline.is_empty() {
            return;
        }
        let first_clip = offline.iter().find_map(|m| match m.used_by {
            MediaUse::Clip(id) => Some(id),
            _ => None,
        });
        if let Some(id) = first_clip {
            self.selection = [id].into_iter().collect();
        }
        let names: Vec<String> = offline.iter().map(OfflineMedia::describe).collect();
        self.info(format!(
            "offline (file missing): {}. Every clip is kept; generating leaves these out until you relink them (select the clip, then Relink… or Find in folder in the inspector)",
            names.join("; ")
        ));
    }

    /// Points every reference to `from` at `to`: one undoable step.
    pub fn relink(&mut self, from: &Path, to: &Path) -> bool {
        let ok = self.apply(
            Command::RelinkMedia {
                from: from.to_path_buf(),
                to: to.to_path_buf(),
            },
            None,
        );
        if ok {
            self.info(format!("relinked {} to {}", from.display(), to.display()));
        }
        ok
    }

    /// Searches the scene's folder and its subfolders for a file named as `from` and
    /// relinks to it; the found file, or None with a message saying where it looked.
    pub fn relink_by_search(&mut self, from: &Path) -> Option<PathBuf> {
        let Some(root) = self.relink_search_root() else {
            self.error(format!(
                "{}: the project has no folder to search yet; use Relink… to pick the file",
                from.display()
            ));
            return None;
        };
        match media::find_moved(&root, from) {
            Some(found) => self.relink(from, &found).then_some(found),
            None => {
                self.error(format!(
                    "no file named {} in {} or its subfolders ({} deep at most): use Relink… to pick it",
                    from.file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default(),
                    root.display(),
                    media::SEARCH_MAX_DEPTH
                ));
                None
            }
        }
    }

    /// The inspector's row for an offline file (its path is on the line above): "Relink…"
    /// (a file dialog) and "Find in folder" (the search). Does nothing when `path` is
    /// there.
    pub(super) fn offline_media_ui(&mut self, ui: &mut egui::Ui, path: &Path, filter: (&str, &[&str])) {
        if media::is_present(path) {
            return;
        }
        ui.colored_label(super::timeline::OFFLINE_TEXT_COLOR, "Offline: file not found");
        let mut ask = None;
        ui.horizontal(|ui| {
            if ui
                .button("Relink…")
                .on_hover_text("Pick the file where it is now; every clip that used the old path follows")
                .clicked()
            {
                ask = Some(RelinkAsk::Dialog);
            }
            let hover = match self.relink_search_root() {
                Some(root) => format!(
                    "Look for a file of the same name in {} and its subfolders",
                    root.display()
                ),
                None => "Save the project first, or use Relink…".to_string(),
            };
            if ui.button("Find in folder").on_hover_text(hover).clicked() {
                ask = Some(RelinkAsk::Search);
            }
        });
        match ask {
            Some(RelinkAsk::Dialog) => {
                let mut dialog = rfd::FileDialog::new()
                    .set_title(format!("Relink {}", path.display()))
                    .add_filter(filter.0, filter.1);
                if let Some(dir) = self.relink_search_root() {
                    dialog = dialog.set_directory(dir);
                }
                if let Some(to) = dialog.pick_file() {
                    self.relink(path, &to);
                }
            }
            Some(RelinkAsk::Search) => {
                self.relink_by_search(path);
            }
            None => {}
        }
    }
}
