//! The toolbar: transport, snap and loop, Generate with its progress, regeneration of
//! a selection and variations, and the take chooser.

use egui::RichText;

use super::commands::UiCommand;
use super::editor::Editor;
use crate::project::Command;

impl Editor {
    pub(super) fn toolbar_ui(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            if ui.button("|<").on_hover_text("Home").clicked() {
                self.run_command(UiCommand::Home);
            }
            if ui.button("<").on_hover_text("One frame back (Left arrow)").clicked() {
                self.run_command(UiCommand::FrameBack);
            }
            let playing = self.playback.is_playing();
            if ui
                .button(if playing { "Pause" } else { "Play" })
                .on_hover_text("Space")
                .clicked()
            {
                self.run_command(UiCommand::TogglePlay);
            }
            if ui.button(">").on_hover_text("One frame on (Right arrow)").clicked() {
                self.run_command(UiCommand::FrameOn);
            }
            if ui.button(">|").on_hover_text("End").clicked() {
                self.run_command(UiCommand::End);
            }
            let frame = (self.playhead_secs * crate::motion::features::FEATURE_FPS).round() as i64;
            ui.monospace(format!("{:6.2} s  f{frame:<4}", self.playhead_secs));
            ui.separator();
            ui.checkbox(&mut self.timeline.snap, "Snap");
            let mut looping = self.doc.loop_region.is_some();
            if ui
                .checkbox(&mut looping, "Loop")
                .on_hover_text("Loop the selection (or Shift+drag on the ruler)")
                .changed()
            {
                let region = if looping {
                    self.selected_span_secs()
                        .or(Some((0.0, self.doc.settings.duration_secs)))
                } else {
                    None
                };
                self.apply(Command::SetLoop(region), None);
            }
            if ui.button("Fit").on_hover_text("Show the whole scene").clicked() {
                let w = ui.ctx().content_rect().width();
                self.timeline.fit(w, self.doc.settings.duration_secs);
            }
            ui.separator();
            ui.checkbox(&mut self.live.enabled, "Live").on_hover_text(
                "Regenerate what an edit touches as soon as it is made (the rest of the take stays; Ctrl+Z undoes both)",
            );
            if let Some(why) = &self.live.waiting {
                ui.weak("live paused").on_hover_text(why.as_str());
            }
            if let Some(p) = self.worker.progress() {
                let frac = if p.total > 0 {
                    p.step as f32 / p.total as f32
                } else {
                    0.0
                };
                let text = if p.loading {
                    "loading models…".to_string()
                } else {
                    match p.eta_secs {
                        Some(eta) => format!("step {}/{} · {:.0} s left", p.step, p.total, eta),
                        None => format!("step {}/{}", p.step, p.total),
                    }
                };
                ui.add(egui::ProgressBar::new(frac).text(text).desired_width(220.0));
                if ui.button("Cancel").on_hover_text("Esc").clicked() {
                    self.run_command(UiCommand::Cancel);
                }
            } else {
                if ui
                    .button(RichText::new("Generate").strong())
                    .on_hover_text("Run MOCO on this timeline (Ctrl+Enter)")
                    .clicked()
                {
                    self.run_command(UiCommand::Generate);
                }
                if ui
                    .button("New seed")
                    .on_hover_text("Regenerate with the next seed")
                    .clicked()
                {
                    self.regenerate_new_seed();
                }
                self.regenerate_ui(ui);
            }
            ui.separator();
            self.takes_ui(ui);
        });
    }

    /// "Regenerate selection" with its parts, and "Variations" of the selected clip.
    pub(super) fn regenerate_ui(&mut self, ui: &mut egui::Ui) {
        let has_take = self.doc.active_take().is_some();
        let region = self.edit_region_secs();
        let hover = match region {
            Some((a, b)) => format!("Regenerate {a:.2}–{b:.2} s of the take, keeping the rest"),
            None => "Shift+drag a range on the ruler (or select clips) first".into(),
        };
        if ui
            .add_enabled(has_take && region.is_some(), egui::Button::new("Regenerate selection"))
            .on_hover_text(hover)
            .clicked()
        {
            self.regenerate_selection();
        }
        let label = if self.regen_parts.is_empty() {
            "whole body".to_string()
        } else {
            self.regen_parts.iter().map(|p| p.name()).collect::<Vec<_>>().join(", ")
        };
        ui.menu_button(format!("Parts: {label}"), |ui| {
            for p in crate::body::BodyPart::ALL {
                let mut on = self.regen_parts.contains(&p);
                if ui.checkbox(&mut on, p.name()).changed() {
                    self.regen_parts.retain(|q| *q != p);
                    if on {
                        self.regen_parts.push(p);
                        self.regen_parts.sort();
                    }
                }
            }
            if ui.button("Whole body").clicked() {
                self.regen_parts.clear();
            }
        });
        let one_clip = self.selection.len() == 1;
        if ui
            .add_enabled(
                has_take && one_clip,
                egui::Button::new(format!("Variations ×{}", self.variation_count)),
            )
            .on_hover_text("New takes of the selected clip's span only, each with its own seed; keep one")
            .clicked()
        {
            self.variations();
        }
    }

    pub(super) fn takes_ui(&mut self, ui: &mut egui::Ui) {
        if self.doc.takes.is_empty() {
            ui.weak("no take yet");
            return;
        }
        let current = self
            .doc
            .active_take()
            .map(|t| t.name.clone())
            .unwrap_or_else(|| "none".into());
        let mut chosen = None;
        egui::ComboBox::from_id_salt("take")
            .selected_text(current)
            .show_ui(ui, |ui| {
                for t in &self.doc.takes {
                    let label = format!(
                        "{}  (seed {}, {} steps, {:?}){}",
                        t.name,
                        t.seed,
                        t.steps,
                        t.variant,
                        if t.kept { "" } else { " — new" }
                    );
                    if ui.selectable_label(self.doc.active_take == Some(t.id), label).clicked() {
                        chosen = Some(t.id);
                    }
                }
            });
        if let Some(id) = chosen {
            self.apply(Command::SetActiveTake(Some(id)), None);
        }
        if let Some(t) = self.doc.active_take() {
            let id = t.id;
            if !t.kept {
                if ui.button("Keep").clicked() {
                    self.keep_take(id);
                }
                if ui.button("Discard").clicked() {
                    self.discard_take(id);
                }
            }
        }
    }
}
