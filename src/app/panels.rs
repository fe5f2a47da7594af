//! The editor's window: menus, toolbar, inspector, timeline / plots, the central view,
//! messages and modal questions, keyboard shortcuts and dropped files.

use std::time::Instant;

use egui::{Key, KeyboardShortcut, Modifiers, RichText};

use super::editor::{AfterUnsaved, BottomTab, Editor, Modal};
use super::timeline::{timeline_ui, Action, TimelineInput};
use super::viewport::{ViewportEvent, ViewportInput, ViewportPath};
use crate::body::BodyPart;
use crate::moco::scene::{StepRule, Transition, Variant};
use crate::project::{ClipContent, Command, TrackKind};

const PROJECT_FILTER: (&str, &[&str]) = ("MOCO Studio project", &["moco"]);

impl Editor {
    /// One frame of the whole editor inside `ui` (the window's root).
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        let started = Instant::now();
        self.poll_worker();
        self.update_playback();
        self.autosave(false);
        self.shortcuts_ui(ui);
        self.dropped_files_ui(ui);

        egui::Panel::top("menu").show(ui, |ui| self.menu_ui(ui));
        egui::Panel::top("toolbar").show(ui, |ui| self.toolbar_ui(ui));
        egui::Panel::bottom("messages")
            .resizable(false)
            .show(ui, |ui| self.status_ui(ui));
        egui::Panel::bottom("timeline")
            .resizable(true)
            .default_size(300.0)
            .show(ui, |ui| self.bottom_ui(ui));
        egui::Panel::right("inspector")
            .resizable(true)
            .default_size(290.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.inspector_ui(ui));
            });
        egui::CentralPanel::default_margins().show(ui, |ui| self.central_ui(ui));
        let ctx = ui.ctx().clone();
        self.export_window_ui(&ctx);
        self.modal_ui(ui);

        if self.worker.is_busy() || self.playback.is_playing() || self.timeline.is_dragging() {
            ui.ctx().request_repaint();
        } else {
            // Autosave and messages need a frame now and then even when idle.
            ui.ctx().request_repaint_after(std::time::Duration::from_secs(1));
        }
        self.record_frame(started.elapsed().as_secs_f64());
    }

    fn shortcuts_ui(&mut self, ui: &mut egui::Ui) {
        if ui.ctx().egui_wants_keyboard_input() || self.modal.is_some() {
            return;
        }
        let shortcut = |ui: &mut egui::Ui, m: Modifiers, k: Key| {
            ui.input_mut(|i| i.consume_shortcut(&KeyboardShortcut::new(m, k)))
        };
        let cmd_shift = Modifiers::COMMAND | Modifiers::SHIFT;
        if shortcut(ui, cmd_shift, Key::Z) || shortcut(ui, Modifiers::COMMAND, Key::Y) {
            self.redo();
        }
        if shortcut(ui, Modifiers::COMMAND, Key::Z) {
            self.undo();
        }
        if shortcut(ui, cmd_shift, Key::S) {
            self.save_as_dialog();
        }
        if shortcut(ui, Modifiers::COMMAND, Key::S) {
            self.save_or_ask();
        }
        if shortcut(ui, Modifiers::COMMAND, Key::E) {
            self.export_window.open = true;
        }
        if shortcut(ui, Modifiers::COMMAND, Key::O) {
            self.open_dialog();
        }
        if shortcut(ui, Modifiers::COMMAND, Key::N) {
            self.guard_unsaved(AfterUnsaved::New);
        }
        if shortcut(ui, Modifiers::COMMAND, Key::Enter) {
            self.generate();
        }
        if shortcut(ui, Modifiers::COMMAND, Key::D) {
            self.duplicate_selection();
        }
        if shortcut(ui, Modifiers::COMMAND, Key::K) {
            self.split_at_playhead();
        }
        if shortcut(ui, Modifiers::COMMAND, Key::A) {
            self.select_all();
        }
        // eframe turns Ctrl+C / Ctrl+V into copy and paste events.
        let (copy, cut, paste) = ui.input(|i| {
            let mut r = (false, false, false);
            for e in &i.events {
                match e {
                    egui::Event::Copy => r.0 = true,
                    egui::Event::Cut => r.1 = true,
                    egui::Event::Paste(_) => r.2 = true,
                    egui::Event::Key {
                        key: Key::C,
                        pressed: true,
                        modifiers,
                        ..
                    } if modifiers.command => r.0 = true,
                    egui::Event::Key {
                        key: Key::V,
                        pressed: true,
                        modifiers,
                        ..
                    } if modifiers.command => r.2 = true,
                    _ => {}
                }
            }
            r
        });
        if copy || cut {
            self.copy_selection();
        }
        if cut {
            self.delete_selection();
        }
        if paste {
            self.paste_at(self.playhead_secs);
        }
        let key = |ui: &mut egui::Ui, k: Key| ui.input_mut(|i| i.consume_key(Modifiers::NONE, k));
        if key(ui, Key::Space) {
            self.toggle_play();
        }
        if key(ui, Key::ArrowLeft) {
            self.step_frames(-1);
        }
        if key(ui, Key::ArrowRight) {
            self.step_frames(1);
        }
        if key(ui, Key::Home) {
            self.seek(0.0);
        }
        if key(ui, Key::End) {
            self.seek(self.doc.settings.duration_secs);
        }
        if key(ui, Key::Delete) || key(ui, Key::Backspace) {
            self.delete_selection();
        }
        if key(ui, Key::Escape) {
            if self.worker.is_busy() {
                self.cancel_generation();
            } else {
                self.selection.clear();
            }
        }
    }

    /// Audio files dropped from the file manager become speech clips at the playhead.
    fn dropped_files_ui(&mut self, ui: &mut egui::Ui) {
        let dropped: Vec<std::path::PathBuf> =
            ui.input(|i| i.raw.dropped_files.iter().map(|f| f.path().to_path_buf()).collect());
        for path in dropped {
            let ext = path
                .extension()
                .map(|e| e.to_string_lossy().to_lowercase())
                .unwrap_or_default();
            match ext.as_str() {
                "wav" | "mp3" | "flac" | "ogg" => self.add_audio_clip(&path, None, self.playhead_secs),
                "moco" | "json" => self.guard_unsaved(AfterUnsaved::Open(path)),
                _ => self.error(format!(
                    "{}: not an audio file (wav, mp3, flac, ogg) or project",
                    path.display()
                )),
            }
        }
    }

    fn save_or_ask(&mut self) {
        if !self.save() {
            self.save_as_dialog();
        }
    }

    fn save_as_dialog(&mut self) {
        if let Some(p) = rfd::FileDialog::new()
            .add_filter(PROJECT_FILTER.0, PROJECT_FILTER.1)
            .set_file_name("untitled.moco")
            .save_file()
        {
            self.save_as(&p);
        }
    }

    fn open_dialog(&mut self) {
        if let Some(p) = rfd::FileDialog::new()
            .add_filter(PROJECT_FILTER.0, PROJECT_FILTER.1)
            .add_filter("Scene", &["json"])
            .pick_file()
        {
            self.guard_unsaved(AfterUnsaved::Open(p));
        }
    }

    fn menu_ui(&mut self, ui: &mut egui::Ui) {
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button("File", |ui| {
                if ui.button("New").clicked() {
                    self.guard_unsaved(AfterUnsaved::New);
                }
                if ui.button("Open…").clicked() {
                    self.open_dialog();
                }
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
                if ui.button("Save").clicked() {
                    self.save_or_ask();
                }
                if ui.button("Save as…").clicked() {
                    self.save_as_dialog();
                }
                ui.separator();
                if ui.button("Export take…").clicked() {
                    self.export_window.open = true;
                }
                ui.separator();
                if ui.button("Quit").clicked() {
                    self.guard_unsaved(AfterUnsaved::Quit);
                }
            });
            ui.menu_button("Edit", |ui| {
                if ui
                    .add_enabled(self.history.can_undo(), egui::Button::new("Undo"))
                    .clicked()
                {
                    self.undo();
                }
                if ui
                    .add_enabled(self.history.can_redo(), egui::Button::new("Redo"))
                    .clicked()
                {
                    self.redo();
                }
                ui.separator();
                if ui.button("Copy").clicked() {
                    self.copy_selection();
                }
                if ui.button("Paste at playhead").clicked() {
                    self.paste_at(self.playhead_secs);
                }
                if ui.button("Duplicate").clicked() {
                    self.duplicate_selection();
                }
                if ui.button("Split at playhead").clicked() {
                    self.split_at_playhead();
                }
                if ui.button("Delete").clicked() {
                    self.delete_selection();
                }
                if ui.button("Select all").clicked() {
                    self.select_all();
                }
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

    fn toolbar_ui(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            if ui.button("|<").on_hover_text("Home").clicked() {
                self.seek(0.0);
            }
            if ui.button("<").on_hover_text("One frame back (Left arrow)").clicked() {
                self.step_frames(-1);
            }
            let playing = self.playback.is_playing();
            if ui
                .button(if playing { "Pause" } else { "Play" })
                .on_hover_text("Space")
                .clicked()
            {
                self.toggle_play();
            }
            if ui.button(">").on_hover_text("One frame on (Right arrow)").clicked() {
                self.step_frames(1);
            }
            if ui.button(">|").on_hover_text("End").clicked() {
                self.seek(self.doc.settings.duration_secs);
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
                    self.selection_span().or(Some((0.0, self.doc.settings.duration_secs)))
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
                    self.cancel_generation();
                }
            } else {
                if ui
                    .button(RichText::new("Generate").strong())
                    .on_hover_text("Run MOCO on this timeline (Ctrl+Enter)")
                    .clicked()
                {
                    self.generate();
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
    fn regenerate_ui(&mut self, ui: &mut egui::Ui) {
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

    fn selection_span(&self) -> Option<(f32, f32)> {
        let clips: Vec<_> = self
            .selection
            .iter()
            .filter_map(|id| self.doc.clip(*id))
            .map(|(_, c)| c)
            .collect();
        if clips.is_empty() {
            return None;
        }
        let a = clips.iter().map(|c| c.start_secs).fold(f32::INFINITY, f32::min);
        let b = clips.iter().map(|c| c.end_secs).fold(f32::NEG_INFINITY, f32::max);
        Some((a, b))
    }

    fn takes_ui(&mut self, ui: &mut egui::Ui) {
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

    fn status_ui(&mut self, ui: &mut egui::Ui) {
        // Errors stay until dismissed; information fades after six seconds.
        self.messages.retain(|m| m.error || m.at.elapsed().as_secs_f32() < 6.0);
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

    fn bottom_ui(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            ui.selectable_value(&mut self.bottom_tab, BottomTab::Timeline, "Timeline");
            ui.selectable_value(&mut self.bottom_tab, BottomTab::Plots, "Plots");
        });
        match self.bottom_tab {
            BottomTab::Timeline => {
                egui::ScrollArea::vertical().auto_shrink([false, true]).show(ui, |ui| {
                    let mut actions = Vec::new();
                    // The assignment borrows the editor; a copy for the frame is small.
                    let assignment = self.assignment().map(|(a, ids)| (a.clone(), ids.to_vec()));
                    let input = TimelineInput {
                        project: &self.doc,
                        selection: &self.selection,
                        playhead_secs: self.playhead_secs,
                        assignment: assignment.as_ref().map(|(a, ids)| (a, ids.as_slice())),
                    };
                    timeline_ui(ui, &mut self.timeline, &input, &mut self.audio, &mut actions);
                    for a in actions {
                        self.handle(a);
                    }
                });
            }
            BottomTab::Plots => super::plots::plots_ui(ui, self),
        }
    }

    fn inspector_ui(&mut self, ui: &mut egui::Ui) {
        let selected: Vec<_> = self.selection.iter().copied().collect();
        if selected.len() == 1 {
            if let Some((track, clip)) = self.doc.clip(selected[0]) {
                let (kind, mut c) = (track.kind, clip.clone());
                ui.heading(format!("{} clip", kind.name()));
                let before = c.clone();
                let mut finished = false;
                let mut field = |ui: &mut egui::Ui, label: &str, v: &mut f32, max: f32| {
                    ui.horizontal(|ui| {
                        let l = ui.label(label);
                        let r = ui
                            .add(egui::DragValue::new(v).speed(0.01).range(0.0..=max).suffix(" s"))
                            .labelled_by(l.id);
                        finished |= r.drag_stopped() || r.lost_focus();
                    });
                };
                let dur = self.doc.settings.duration_secs;
                let end_max = dur.max(c.end_secs);
                field(ui, "Start", &mut c.start_secs, dur);
                field(ui, "End  ", &mut c.end_secs, end_max);
                match &mut c.content {
                    ClipContent::Text { prompt } => {
                        ui.label("Prompt");
                        let r = ui.add(
                            egui::TextEdit::multiline(prompt)
                                .desired_rows(2)
                                .desired_width(f32::INFINITY)
                                .hint_text("what the body does, e.g. \"a person waves the right hand\""),
                        );
                        finished |= r.lost_focus();
                        if prompt.trim().is_empty() {
                            ui.colored_label(ui.visuals().warn_fg_color, "An empty prompt cannot be generated.");
                        }
                    }
                    ClipContent::Audio { file, in_secs, gain } => {
                        ui.label(format!("File: {}", file.display()));
                        ui.horizontal(|ui| {
                            let l = ui.label("In point");
                            let r = ui
                                .add(
                                    egui::DragValue::new(in_secs)
                                        .speed(0.01)
                                        .range(0.0..=3600.0)
                                        .suffix(" s"),
                                )
                                .labelled_by(l.id);
                            finished |= r.drag_stopped() || r.lost_focus();
                        });
                        ui.horizontal(|ui| {
                            let l = ui.label("Gain");
                            let r = ui.add(egui::Slider::new(gain, 0.0..=4.0)).labelled_by(l.id);
                            finished |= r.drag_stopped() || r.lost_focus();
                        });
                    }
                    ClipContent::Trajectory { points } => {
                        ui.label(format!("{} points, {}", points.len(), c.content.label()));
                        ui.weak("Draw or edit the path in the viewport.");
                    }
                    ClipContent::Waypoint { position, heading_deg } => {
                        finished |= metres_ui(ui, "x", &mut position[0]);
                        finished |= metres_ui(ui, "y", &mut position[1]);
                        ui.horizontal(|ui| {
                            let mut on = heading_deg.is_some();
                            if ui.checkbox(&mut on, "Facing").changed() {
                                *heading_deg = on.then_some(0.0);
                                finished = true;
                            }
                            if let Some(h) = heading_deg {
                                let r = ui.add(egui::DragValue::new(h).speed(1.0).range(-360.0..=360.0).suffix("°"));
                                finished |= r.drag_stopped() || r.lost_focus();
                            }
                        });
                        ui.weak("The character's pelvis passes over this floor point from Start to End.");
                    }
                    ClipContent::Pose { root, .. } => {
                        ui.label(match root {
                            Some(r) => format!("Pinned pose, pelvis at ({:.2}, {:.2}, {:.2}) m", r[0], r[1], r[2]),
                            None => "Pinned pose (keeps the take's placement)".into(),
                        });
                        ui.weak(
                            "Tick the parts to keep below (none = the whole body); the root is pinned with the legs.",
                        );
                    }
                    ClipContent::Effector { joint, position } => {
                        egui::ComboBox::from_label("Joint")
                            .selected_text(joint.name().replace('_', " "))
                            .show_ui(ui, |ui| {
                                for j in crate::moco::scene::Effector::ALL {
                                    finished |= ui.selectable_value(joint, j, j.name().replace('_', " ")).changed();
                                }
                            });
                        finished |= metres_ui(ui, "x", &mut position[0]);
                        finished |= metres_ui(ui, "y", &mut position[1]);
                        finished |= metres_ui(ui, "z", &mut position[2]);
                    }
                }
                if kind == TrackKind::Keyframe || !(kind == TrackKind::Trajectory || kind.is_constraint()) {
                    ui.separator();
                    ui.label("Drives (none ticked = the paper's defaults)");
                    ui.horizontal_wrapped(|ui| {
                        for part in BodyPart::ALL {
                            let mut on = c.parts.contains(&part);
                            if ui.checkbox(&mut on, part.name().replace('_', " ")).changed() {
                                if on {
                                    c.parts.push(part);
                                } else {
                                    c.parts.retain(|p| *p != part);
                                }
                                c.parts.sort_by_key(|p| BodyPart::ALL.iter().position(|q| q == p));
                                finished = true;
                            }
                        }
                    });
                }
                ui.horizontal(|ui| {
                    let mut own = c.cfg.is_some();
                    let cb = ui.checkbox(&mut own, "Own guidance weight");
                    if cb.changed() {
                        c.cfg = own.then_some(2.5);
                        finished = true;
                    }
                    if let Some(w) = &mut c.cfg {
                        let r = ui.add(egui::Slider::new(w, 0.0..=10.0)).labelled_by(cb.id);
                        finished |= r.drag_stopped() || r.lost_focus();
                    }
                });
                if c != before {
                    let key = crate::project::MergeKey::ClipFields {
                        clip: c.id.0,
                        session: self.inspector_merge,
                    };
                    self.apply(Command::SetClip(c), Some(key));
                }
                if finished {
                    self.history.seal();
                    self.inspector_merge = self.inspector_merge.wrapping_add(1 << 40);
                }
                ui.separator();
            }
        } else if selected.len() > 1 {
            ui.heading(format!("{} clips selected", selected.len()));
            ui.separator();
        }
        self.settings_ui(ui);
    }

    fn settings_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("Scene");
        let mut s = self.doc.settings.clone();
        let before = s.clone();
        let mut finished = false;
        egui::Grid::new("settings").num_columns(2).show(ui, |ui| {
            let l = ui.label("Length");
            let r = ui
                .add(
                    egui::DragValue::new(&mut s.duration_secs)
                        .speed(0.1)
                        .range(1.0..=3600.0)
                        .suffix(" s"),
                )
                .labelled_by(l.id);
            finished |= r.drag_stopped() || r.lost_focus();
            ui.end_row();
            let l = ui.label("Seed");
            let r = ui.add(egui::DragValue::new(&mut s.seed)).labelled_by(l.id);
            finished |= r.drag_stopped() || r.lost_focus();
            ui.end_row();
            let l = ui.label("Steps");
            let r = ui
                .add(egui::DragValue::new(&mut s.steps).range(1..=1000))
                .labelled_by(l.id);
            finished |= r.drag_stopped() || r.lost_focus();
            ui.end_row();
            let l = ui.label("Method");
            egui::ComboBox::from_id_salt("variant")
                .selected_text(variant_name(s.variant))
                .show_ui(ui, |ui| {
                    for v in [
                        Variant::Moco,
                        Variant::TextOnly,
                        Variant::AudioOnly,
                        Variant::WeightedAverage,
                        Variant::CombineLast,
                    ] {
                        ui.selectable_value(&mut s.variant, v, variant_name(v));
                    }
                })
                .response
                .labelled_by(l.id);
            ui.end_row();
            let l = ui.label("Step rule");
            egui::ComboBox::from_id_salt("step_rule")
                .selected_text(match s.step_rule {
                    StepRule::Ddpm => "DDPM posterior",
                    StepRule::Renoise => "re-noise (eq. 10)",
                })
                .show_ui(ui, |ui| {
                    ui.selectable_value(&mut s.step_rule, StepRule::Ddpm, "DDPM posterior");
                    ui.selectable_value(&mut s.step_rule, StepRule::Renoise, "re-noise (eq. 10)");
                })
                .response
                .labelled_by(l.id);
            ui.end_row();
            let l = ui.label("Seams");
            egui::ComboBox::from_id_salt("transition")
                .selected_text(match s.transition {
                    Transition::Diffcollage => "DiffCollage",
                    Transition::Average => "average",
                })
                .show_ui(ui, |ui| {
                    ui.selectable_value(&mut s.transition, Transition::Diffcollage, "DiffCollage");
                    ui.selectable_value(&mut s.transition, Transition::Average, "average");
                })
                .response
                .labelled_by(l.id);
            ui.end_row();
            let l = ui.label("Seam overlap");
            let r = ui
                .add(
                    egui::DragValue::new(&mut s.transition_secs)
                        .speed(0.01)
                        .range(0.0..=2.0)
                        .suffix(" s"),
                )
                .labelled_by(l.id);
            finished |= r.drag_stopped() || r.lost_focus();
            ui.end_row();
            if s.variant == Variant::WeightedAverage {
                let l = ui.label("γ (text share)");
                let r = ui.add(egui::Slider::new(&mut s.gamma, 0.0..=1.0)).labelled_by(l.id);
                finished |= r.drag_stopped() || r.lost_focus();
                ui.end_row();
            }
            for (label, w) in [
                ("Guidance: text", &mut s.cfg.text),
                ("Guidance: speech", &mut s.cfg.audio),
                ("Guidance: path", &mut s.cfg.trajectory),
                ("Guidance: hands+face", &mut s.cfg.details),
            ] {
                let l = ui.label(label);
                let r = ui.add(egui::Slider::new(w, 0.0..=10.0)).labelled_by(l.id);
                finished |= r.drag_stopped() || r.lost_focus();
                ui.end_row();
            }
            ui.label("Path guidance");
            ui.checkbox(&mut s.trajectory_guidance, "World root solve")
                .on_hover_text("Walk the drawn paths where they are drawn, for as long as they last");
            ui.end_row();
            ui.label("Feet");
            ui.checkbox(&mut s.foot_cleanup, "Plant feet")
                .on_hover_text("Lock each planted foot where it landed (two-bone IK), after sampling");
            ui.end_row();
            ui.label("Loop");
            ui.checkbox(&mut s.looped, "Seamless loop")
                .on_hover_text("The take ends on its first pose (root offset kept), so it chains without a pop");
            ui.end_row();
            let l = ui.label("Smoothing");
            ui.horizontal(|ui| {
                let mut on = s.smoothing_hz > 0.0;
                if ui.checkbox(&mut on, "").labelled_by(l.id).changed() {
                    s.smoothing_hz = if on {
                        crate::moco::scene::default_smoothing_hz()
                    } else {
                        0.0
                    };
                    finished = true;
                }
                if on {
                    let r = ui
                        .add(
                            egui::DragValue::new(&mut s.smoothing_hz)
                                .speed(0.05)
                                .range(1.0..=9.5)
                                .suffix(" Hz"),
                        )
                        .on_hover_text("Zero-lag low-pass of the body and fingers at every denoising step");
                    finished |= r.drag_stopped() || r.lost_focus();
                }
            });
            ui.end_row();
        });
        if s != before {
            let key = crate::project::MergeKey::Settings {
                session: self.inspector_merge,
            };
            self.apply(Command::SetSettings(s), Some(key));
        }
        if finished {
            self.history.seal();
            self.inspector_merge = self.inspector_merge.wrapping_add(1 << 40);
        }
    }

    fn central_ui(&mut self, ui: &mut egui::Ui) {
        let Some(mut viewport) = self.viewport.take() else {
            return super::preview::preview_ui(ui, self);
        };
        let paths: Vec<ViewportPath> = self
            .doc
            .tracks
            .iter()
            .filter(|t| !t.muted)
            .flat_map(|t| t.clips.iter())
            .filter_map(|c| match &c.content {
                ClipContent::Trajectory { points } => Some(ViewportPath {
                    clip: c.id,
                    points: points.clone(),
                    selected: self.selection.contains(&c.id),
                }),
                _ => None,
            })
            .collect();
        let take = self.doc.active_take().map(|t| t.motion.clone());
        let markers = self.constraint_markers(take.as_deref());
        let face = take.as_deref().and_then(|m| self.face.get(&self.doc, m));
        let input = ViewportInput {
            face,
            take: take.as_deref(),
            time_secs: self.playhead_secs,
            paths: &paths,
            markers: &markers,
        };
        let events = viewport.ui(ui, &input);
        self.viewport = Some(viewport);
        for e in events {
            match e {
                ViewportEvent::PathDrawn {
                    points,
                    start_secs,
                    end_secs,
                } => {
                    let end = end_secs.min(self.doc.settings.duration_secs).max(start_secs + 0.5);
                    self.add_trajectory_clip(None, points, start_secs, end);
                }
                ViewportEvent::PathEdited { clip, points } => {
                    if let Some((_, c)) = self.doc.clip(clip) {
                        let mut c = c.clone();
                        c.content = ClipContent::Trajectory { points };
                        self.apply(Command::SetClip(c), None);
                    }
                }
                ViewportEvent::CharacterChanged { name } => self.info(format!("character: {name}")),
                ViewportEvent::MarkerMoved { clip, xy } => {
                    if let Some((_, c)) = self.doc.clip(clip) {
                        let mut c = c.clone();
                        match &mut c.content {
                            ClipContent::Waypoint { position, .. } => *position = xy,
                            ClipContent::Effector { position, .. } => {
                                position[0] = xy[0];
                                position[1] = xy[1];
                            }
                            ClipContent::Pose { root: Some(r), .. } => {
                                r[0] = xy[0];
                                r[1] = xy[1];
                            }
                            _ => {}
                        }
                        self.apply(Command::SetClip(c), None);
                    }
                }
            }
        }
    }

    /// Markers for the unmuted waypoints, keys and targets, with the take's error at each.
    fn constraint_markers(&self, take: Option<&crate::motion::Motion>) -> Vec<super::viewport::ViewportMarker> {
        let skeleton = crate::body::Skeleton::rest();
        let mut out = Vec::new();
        for t in self.doc.tracks.iter().filter(|t| !t.muted && t.kind.is_constraint()) {
            for c in &t.clips {
                let frame = take.map(|m| {
                    let f = (c.start_secs * m.fps).round().max(0.0) as usize;
                    (m, f.min(m.frame_count().saturating_sub(1)))
                });
                let pose = frame
                    .filter(|(m, _)| m.frame_count() > 0)
                    .map(|(m, f)| crate::motion::ik::frame_pose(m, &skeleton, f));
                let cm = |e: f32| format!("{:.1} cm", e * 100.0);
                let (position, label, error) = match &c.content {
                    ClipContent::Waypoint { position, .. } => {
                        let p = [position[0], position[1], 0.0];
                        let e = pose
                            .as_ref()
                            .map(|q| cm(q.positions[0].truncate().distance(glam::Vec2::from(*position))));
                        (p, "waypoint".to_string(), e)
                    }
                    ClipContent::Effector { joint, position } => {
                        let e = pose
                            .as_ref()
                            .map(|q| cm(q.positions[joint.joint()].distance(glam::Vec3::from(*position))));
                        (*position, joint.name().replace('_', " "), e)
                    }
                    ClipContent::Pose { rotations, root } => {
                        // The keyed joints (the clip's parts, all when none are ticked).
                        let parts: Vec<crate::body::BodyPart> = if c.parts.is_empty() {
                            crate::body::BodyPart::ALL.to_vec()
                        } else {
                            c.parts.clone()
                        };
                        let keyed: Vec<usize> = parts
                            .iter()
                            .flat_map(|p| p.joints().iter().copied())
                            .filter(|&j| j < crate::body::BODY_JOINT_COUNT && j < rotations.len())
                            .collect();
                        let whole = keyed.contains(&0);
                        let marker_at = match (root, &pose) {
                            (Some(r), _) if whole => *r,
                            (_, Some(q)) => q.positions[keyed.last().copied().unwrap_or(0)].to_array(),
                            _ => continue,
                        };
                        // With the root keyed, how far the take's joints are from the key's;
                        // otherwise how far its keyed rotations are from the key's.
                        let e = frame.and_then(|(m, f)| {
                            let q = pose.as_ref()?;
                            if whole {
                                let r = (*root)?;
                                let mut local = [glam::Quat::IDENTITY; crate::body::JOINT_COUNT];
                                for (j, k) in rotations.iter().enumerate().take(crate::body::BODY_JOINT_COUNT) {
                                    local[j] = glam::Quat::from_array(*k).normalize();
                                }
                                let key = crate::body::fk::fk_frame(&skeleton, &local, glam::Vec3::from(r));
                                Some(cm((0..crate::body::BODY_JOINT_COUNT)
                                    .map(|j| q.positions[j].distance(key.positions[j]))
                                    .fold(0.0f32, f32::max)))
                            } else {
                                let worst = keyed
                                    .iter()
                                    .map(|&j| {
                                        m.local_rotations[f * crate::body::JOINT_COUNT + j]
                                            .angle_between(glam::Quat::from_array(rotations[j]).normalize())
                                    })
                                    .fold(0.0f32, f32::max);
                                Some(format!("{:.1}°", worst.to_degrees()))
                            }
                        });
                        (marker_at, "pose key".to_string(), e)
                    }
                    _ => continue,
                };
                out.push(super::viewport::ViewportMarker {
                    clip: c.id,
                    position,
                    label,
                    error,
                    current: (self.playhead_secs - c.start_secs).abs() < 0.5 / 20.0 + 1e-3,
                    color: super::timeline::clip_color(c.id, t.kind),
                });
            }
        }
        out
    }

    fn modal_ui(&mut self, ui: &mut egui::Ui) {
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

pub fn variant_name(v: Variant) -> &'static str {
    match v {
        Variant::Moco => "MOCO (per part)",
        Variant::TextOnly => "text only",
        Variant::AudioOnly => "speech only",
        Variant::WeightedAverage => "weighted average",
        Variant::CombineLast => "combine at last step",
    }
}

/// Keeps the timeline handler signature in one place for tests.
pub fn apply_actions(editor: &mut Editor, actions: Vec<Action>) {
    for a in actions {
        editor.handle(a);
    }
}

/// A metres field; true when an edit finished.
fn metres_ui(ui: &mut egui::Ui, label: &str, v: &mut f32) -> bool {
    ui.horizontal(|ui| {
        let l = ui.label(label);
        let r = ui
            .add(egui::DragValue::new(v).speed(0.01).range(-100.0..=100.0).suffix(" m"))
            .labelled_by(l.id);
        r.drag_stopped() || r.lost_focus()
    })
    .inner
}
