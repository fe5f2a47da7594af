//! The menu bar (File, Edit, Add) and the project file dialogs.

use super::commands::UiCommand;
use super::editor::{AfterUnsaved, Editor};
use crate::project::TrackKind;

const PROJECT_FILTER: (&str, &[&str]) = ("MOCO Studio project", &["moco"]);

impl Editor {
    pub(super) fn save_or_ask(&mut self) {
        if !self.save() {
            self.save_as_dialog();
        }
    }

    pub(super) fn save_as_dialog(&mut self) {
        if let Some(p) = rfd::FileDialog::new()
            .add_filter(PROJECT_FILTER.0, PROJECT_FILTER.1)
            .set_file_name("untitled.moco")
            .save_file()
        {
            self.save_as(&p);
        }
    }

    pub(super) fn open_dialog(&mut self) {
        if let Some(p) = rfd::FileDialog::new()
            .add_filter(PROJECT_FILTER.0, PROJECT_FILTER.1)
            .add_filter("Scene", &["json"])
            .pick_file()
        {
            self.guard_unsaved(AfterUnsaved::Open(p));
        }
    }

    pub(super) fn menu_ui(&mut self, ui: &mut egui::Ui) {
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button("File", |ui| {
                self.commands_ui(ui, &[UiCommand::New, UiCommand::Open]);
                ui.menu_button("Open recent", |ui| {
                    let recent = crate::project::file::recent_files(&self.options.state_dir);
                    if recent.is_empty() {
                        ui.label("(none)");
                    }
                    for p in recent {
                        if ui.button(p.display().to_string()).clicked() {
                            self.guard_unsaved(AfterUnsaved::Open(p));
                        }
                    }
                });
                self.commands_ui(ui, &[UiCommand::Save, UiCommand::SaveAs]);
                ui.separator();
                self.commands_ui(ui, &[UiCommand::ExportTake]);
                ui.separator();
                self.commands_ui(ui, &[UiCommand::Quit]);
            });
            ui.menu_button("Edit", |ui| {
                self.commands_ui(ui, &[UiCommand::Undo, UiCommand::Redo]);
                ui.separator();
                self.commands_ui(
                    ui,
                    &[
                        UiCommand::Copy,
                        UiCommand::Paste,
                        UiCommand::Duplicate,
                        UiCommand::Split,
                        UiCommand::Delete,
                        UiCommand::SelectAll,
                    ],
                );
            });
            ui.menu_button("Add", |ui| {
                let at = self.playhead_secs;
                if ui.button("Text clip at playhead").clicked() {
                    if let Some(t) = self.doc.tracks.iter().find(|t| t.kind == TrackKind::Text) {
                        let id = t.id;
                        self.add_text_clip(id, at, 3.0, super::editor::DEFAULT_PROMPT);
                    }
                }
                if ui.button("Speech clip from file…").clicked() {
                    if let Some(t) = self.doc.tracks.iter().find(|t| t.kind == TrackKind::Audio) {
                        let id = t.id;
                        self.add_clip_on(id, at);
                    }
                }
                if ui.button("Path clip at playhead").clicked() {
                    if let Some(t) = self.doc.tracks.iter().find(|t| t.kind == TrackKind::Trajectory) {
                        let id = t.id;
                        self.add_clip_on(id, at);
                    }
                }
                ui.separator();
                for kind in [TrackKind::Text, TrackKind::Audio, TrackKind::Trajectory] {
                    if ui.button(format!("{} track", kind.name())).clicked() {
                        self.add_track(kind);
                    }
                }
            });
        });
    }

    /// Menu entries for `commands`, each run when clicked (undo and redo only when there
    /// is something to undo or redo).
    fn commands_ui(&mut self, ui: &mut egui::Ui, commands: &[UiCommand]) {
        for &c in commands {
            let enabled = match c {
                UiCommand::Undo => self.history.can_undo(),
                UiCommand::Redo => self.history.can_redo(),
                _ => true,
            };
            if c.menu_button_ui(ui, enabled) {
                self.run_command(c);
            }
        }
    }
}
