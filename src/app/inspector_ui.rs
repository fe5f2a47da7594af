//! The inspector: the selected clip's fields, else the scene's settings.

use super::editor::Editor;
use crate::body::BodyPart;
use crate::moco::scene::{Sampler, StepRule, Transition, Variant};
use crate::project::{ClipContent, Command, TrackKind};

/// What the text model knows near `prompt`: a quiet hint when a word of it is rare in
/// the training text, and phrases it knows well, one click each to use. Returns whether
/// a suggestion replaced the prompt (an edit to commit).
fn prompt_advice_ui(ui: &mut egui::Ui, book: &crate::encode::phrases::PhraseBook, prompt: &mut String) -> bool {
    let advice = book.advise(prompt, 4);
    if advice.few_examples {
        if let Some((word, n)) = &advice.rarest_word {
            ui.weak(format!(
                "Few examples like this: \"{word}\" is in {n} training clip{}; the motion may not follow it.",
                if *n == 1 { "" } else { "s" }
            ));
        }
    }
    let mut picked = false;
    if !advice.suggestions.is_empty() {
        ui.weak(if prompt.trim().is_empty() {
            "Phrases the model knows well:"
        } else {
            "Close phrases it knows well:"
        });
        ui.horizontal_wrapped(|ui| {
            for s in &advice.suggestions {
                if ui.small_button(s).on_hover_text("Use this prompt").clicked() {
                    *prompt = s.clone();
                    picked = true;
                }
            }
        });
    }
    picked
}

impl Editor {
    pub(super) fn inspector_ui(&mut self, ui: &mut egui::Ui) {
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
                        if let Some(book) = &self.phrases {
                            finished |= prompt_advice_ui(ui, book, prompt);
                        }
                        if let Some(d) = self.drawn.get(&selected[0]) {
                            ui.weak(format!(
                                "Last take drew on a real capture: \"{}\" (trial {}{}, similarity {:.2})",
                                d.caption,
                                d.clip,
                                if d.mirrored { ", mirrored" } else { "" },
                                d.similarity
                            ))
                            .on_hover_text("The motion library's nearest capture shaped this clip's early denoising steps; set Captures to 0 in the scene settings to leave the prompt to the model alone");
                        }
                    }
                    ClipContent::Audio { file, in_secs, gain } => {
                        ui.label(format!("File: {}", file.display()));
                        let path = file.clone();
                        self.offline_media_ui(ui, &path, ("Audio", &["wav", "mp3", "flac", "ogg"]));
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
                    ClipContent::Pose {
                        root, positions, pin, ..
                    } => {
                        ui.label(match root {
                            Some(r) => format!("Pinned pose, pelvis at ({:.2}, {:.2}, {:.2}) m", r[0], r[1], r[2]),
                            None => "Pinned pose (keeps the take's placement)".into(),
                        });
                        use crate::moco::scene::PosePin;
                        ui.add_enabled_ui(positions.len() == crate::body::BODY_JOINT_COUNT, |ui| {
                            egui::ComboBox::from_label("Pins")
                                .selected_text(match pin {
                                    PosePin::Rotations => "joint rotations",
                                    PosePin::Positions => "world positions",
                                    PosePin::Both => "rotations and positions",
                                })
                                .show_ui(ui, |ui| {
                                    for (p, name) in [
                                        (PosePin::Rotations, "joint rotations"),
                                        (PosePin::Positions, "world positions"),
                                        (PosePin::Both, "rotations and positions"),
                                    ] {
                                        finished |= ui.selectable_value(pin, p, name).changed();
                                    }
                                });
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

    pub(super) fn settings_ui(&mut self, ui: &mut egui::Ui) {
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
            let l = ui.label("Sampler");
            egui::ComboBox::from_id_salt("sampler")
                .selected_text(sampler_name(s.sampler))
                .show_ui(ui, |ui| {
                    for v in [Sampler::Dpmpp, Sampler::Full] {
                        ui.selectable_value(&mut s.sampler, v, sampler_name(v));
                    }
                })
                .response
                .on_hover_text(
                    "fast: DPM-Solver++ with the distilled students at 5 steps (the default); \
                     full: the reference sampler, 50 steps. Switching sets the sampler's own steps",
                )
                .labelled_by(l.id);
            // One switch each way: the students run only at the steps they were
            // distilled for, and the full sampler at 5 steps is not the reference.
            if s.sampler != before.sampler {
                s.steps = s.sampler.default_steps();
                finished = true;
            }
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
            let l = ui.label("Captures");
            let r = ui
                .add(egui::Slider::new(&mut s.retrieval, 0.0..=1.0))
                .on_hover_text(
                    "How closely text clips follow the nearest real capture of their prompt (the motion library): 1 follows it, 0 leaves the prompt to the model alone",
                )
                .labelled_by(l.id);
            finished |= r.drag_stopped() || r.lost_focus();
            ui.end_row();
            let l = ui.label("Speech model");
            ui.horizontal(|ui| {
                let shown = match &s.speech_model {
                    Some(dir) => dir
                        .file_name()
                        .map(|n| n.to_string_lossy().to_string())
                        .unwrap_or_else(|| dir.display().to_string()),
                    None => "shipped".to_string(),
                };
                let hover = match &s.speech_model {
                    Some(dir) => format!("Speech drives the body with {} (trained with `moco train --model s2g`)", dir.display()),
                    None => "Speech drives the body with the shipped speech model; choose a folder from `moco train --model s2g --out DIR` to use your own".to_string(),
                };
                let r = ui.button(shown).on_hover_text(hover).labelled_by(l.id);
                if r.clicked() {
                    if let Some(dir) = rfd::FileDialog::new().set_title("Speech model folder").pick_folder() {
                        s.speech_model = Some(dir);
                        finished = true;
                    }
                }
                if s.speech_model.as_deref().is_some_and(|d| !crate::project::media::is_present(d)) {
                    ui.colored_label(super::timeline::OFFLINE_TEXT_COLOR, "offline")
                        .on_hover_text("This folder is not there: generating uses the shipped speech model until you choose it again");
                }
                if s.speech_model.is_some() && ui.small_button("Shipped").on_hover_text("Back to the shipped speech model").clicked() {
                    s.speech_model = None;
                    finished = true;
                }
            });
            ui.end_row();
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
                let sampler_hz = s.sampler.default_smoothing_hz();
                let mut hz = s.smoothing_hz();
                let mut on = hz > 0.0;
                if ui.checkbox(&mut on, "").labelled_by(l.id).changed() {
                    // On again: the sampler's cut-off, following it from then on.
                    s.smoothing_hz = if on { None } else { Some(0.0) };
                    finished = true;
                }
                if on {
                    let r = ui
                        .add(egui::DragValue::new(&mut hz).speed(0.05).range(1.0..=9.5).suffix(" Hz"))
                        .on_hover_text(format!(
                            "Zero-lag low-pass of the body and fingers at every denoising step ({sampler_hz} Hz unless set: the {} sampler's)",
                            sampler_name(s.sampler)
                        ));
                    if r.changed() {
                        s.smoothing_hz = Some(hz);
                    }
                    finished |= r.drag_stopped() || r.lost_focus();
                    if s.smoothing_hz.is_some() && ui.small_button("Auto").on_hover_text("Follow the sampler's cut-off").clicked() {
                        s.smoothing_hz = None;
                        finished = true;
                    }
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
}

pub fn sampler_name(s: Sampler) -> &'static str {
    match s {
        Sampler::Dpmpp => "fast (DPM-Solver++)",
        Sampler::Full => "full (reference)",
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

/// A metres field; true when an edit finished.
pub(super) fn metres_ui(ui: &mut egui::Ui, label: &str, v: &mut f32) -> bool {
    ui.horizontal(|ui| {
        let l = ui.label(label);
        let r = ui
            .add(egui::DragValue::new(v).speed(0.01).range(-100.0..=100.0).suffix(" m"))
            .labelled_by(l.id);
        r.drag_stopped() || r.lost_focus()
    })
    .inner
}
