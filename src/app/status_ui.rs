//! The message line at the bottom and the modal questions (unsaved changes, recovery).

use super::editor::{AfterUnsaved, Editor, Modal};

impl Editor {
    pub(super) fn status_ui(&mut self, ui: &mut egui::Ui) {
        // Errors stay until dismissed; information fades after a few seconds.
        self.messages
            .retain(|m| m.error || m.at.elapsed() < super::editor::INFO_SHOWN_FOR);
        let mut dismiss = None;
        ui.horizontal_wrapped(|ui| {
            if self.messages.is_empty() {
                ui.weak(format!(
                    "{} tracks · {} clips · {:.1} s scene · {}",
                    self.doc.tracks.len(),
                    self.doc.tracks.iter().map(|t| t.clips.len()).sum::<usize>(),
                    self.doc.settings.duration_secs,
                    if self.is_dirty() { "unsaved changes" } else { "saved" }
                ));
            }
            for (i, m) in self.messages.iter().enumerate().rev().take(3) {
                if m.error {
                    ui.colored_label(ui.visuals().error_fg_color, &m.text);
                    if ui.small_button("x").clicked() {
                        dismiss = Some(i);
                    }
                } else {
                    ui.label(&m.text);
                }
            }
        });
        if let Some(i) = dismiss {
            self.messages.remove(i);
        }
    }

    pub(super) fn modal_ui(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        if ctx.input(|i| i.viewport().close_requested()) && !self.quit_confirmed {
            let recover_prompt = matches!(self.modal, Some(Modal::Recover(_)));
            if recover_prompt && self.is_dirty() {
                // Both questions at once would lose one; the autosave's comes first.
                ctx.send_viewport_cmd(egui::ViewportCommand::CancelClose);
                self.info("choose Recover or Discard for the autosaved work first");
            } else if self.is_dirty() {
                ctx.send_viewport_cmd(egui::ViewportCommand::CancelClose);
                self.modal = Some(Modal::Unsaved(AfterUnsaved::Quit));
            } else {
                // At the recovery prompt this keeps the file: `on_quit` leaves a
                // pending recovery alone, and the next start offers it again.
                self.quit_confirmed = true;
            }
        }
        let Some(modal) = self.modal.take() else { return };
        match modal {
            Modal::Recover(r) => {
                let when = r
                    .modified
                    .elapsed()
                    .map(|d| format!("{} min ago", d.as_secs() / 60))
                    .unwrap_or_default();
                let of =
                    r.of.as_ref()
                        .map(|p| p.display().to_string())
                        .unwrap_or_else(|| "an untitled project".into());
                let mut choice = None;
                egui::Modal::new(egui::Id::unique("recover")).show(&ctx, |ui| {
                    ui.heading("Recover unsaved work?");
                    ui.label(format!(
                        "MOCO Studio did not quit cleanly. Autosaved changes to {of} ({when}) can be restored."
                    ));
                    ui.horizontal(|ui| {
                        if ui.button("Recover").clicked() {
                            choice = Some(true);
                        }
                        if ui.button("Discard").clicked() {
                            choice = Some(false);
                        }
                    });
                });
                match choice {
                    Some(true) => self.recover(*r),
                    Some(false) => self.discard_recovery(),
                    None => self.modal = Some(Modal::Recover(r)),
                }
            }
            Modal::Unsaved(then) => {
                let mut choice = None;
                egui::Modal::new(egui::Id::unique("unsaved")).show(&ctx, |ui| {
                    ui.heading("Save changes?");
                    ui.label("This project has changes that are not saved.");
                    ui.horizontal(|ui| {
                        if ui.button("Save").clicked() {
                            choice = Some(0);
                        }
                        if ui.button("Don't save").clicked() {
                            choice = Some(1);
                        }
                        if ui.button("Cancel").clicked() {
                            choice = Some(2);
                        }
                    });
                });
                match choice {
                    Some(0) => {
                        self.save_or_ask();
                        if !self.is_dirty() {
                            self.run_after_unsaved(then);
                        }
                    }
                    Some(1) => self.run_after_unsaved(then),
                    Some(_) => {}
                    None => self.modal = Some(Modal::Unsaved(then)),
                }
            }
        }
        if self.quit_confirmed {
            self.on_quit();
            ctx.send_viewport_cmd(egui::ViewportCommand::Close);
        }
    }
}
