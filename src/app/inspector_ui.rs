//! The inspector: the selected clip's fields, else the scene's settings.

use std::path::Path;

use super::editor::Editor;
use crate::body::BodyPart;
use crate::moco::scene::{Effector, PosePin, Sampler, StepRule, Transition, Variant};
use crate::project::{Clip, ClipContent, ClipId, Command, Settings, TrackKind};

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
            self.clip_inspector_ui(ui, selected[0]);
        } else if selected.len() > 1 {
            ui.heading(format!("{} clips selected", selected.len()));
            ui.separator();
        }
        self.settings_ui(ui);
    }

    /// The one selected clip's fields; its edits go through the history merged into one
    /// step until an edit finishes.
    fn clip_inspector_ui(&mut self, ui: &mut egui::Ui, id: ClipId) {
        let Some((track, clip)) = self.doc.clip(id) else {
            return;
        };
        let (kind, mut c) = (track.kind, clip.clone());
        ui.heading(format!("{} clip", kind.name()));
        let before = c.clone();
        let mut finished = clip_times_ui(ui, &mut c, self.doc.settings.duration_secs);
        finished |= self.clip_content_ui(ui, &mut c, id);
        if kind == TrackKind::Keyframe || !(kind == TrackKind::Trajectory || kind.is_constraint()) {
            ui.separator();
            finished |= clip_parts_ui(ui, &mut c.parts);
        }
        finished |= clip_guidance_ui(ui, &mut c.cfg);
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

    /// The fields of the clip's own kind; true when an edit finished.
    fn clip_content_ui(&mut self, ui: &mut egui::Ui, c: &mut Clip, id: ClipId) -> bool {
        match &mut c.content {
            ClipContent::Text { prompt } => self.text_clip_ui(ui, prompt, id),
            ClipContent::Audio { file, in_secs, gain } => self.audio_clip_ui(ui, file, in_secs, gain),
            ClipContent::Trajectory { points } => {
                ui.label(format!("{} points, {}", points.len(), c.content.label()));
                ui.weak("Draw or edit the path in the viewport.");
                false
            }
            ClipContent::Waypoint { position, heading_deg } => waypoint_clip_ui(ui, position, heading_deg),
            ClipContent::Pose {
                root, positions, pin, ..
            } => pose_clip_ui(ui, *root, positions.len(), pin),
            ClipContent::Effector { joint, position } => effector_clip_ui(ui, joint, position),
        }
    }

    /// A text clip's prompt, what the model knows near it, and the capture its last take
    /// drew on; true when an edit finished.
    fn text_clip_ui(&self, ui: &mut egui::Ui, prompt: &mut String, id: ClipId) -> bool {
        let mut finished = false;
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
        if let Some(d) = self.drawn.get(&id) {
            ui.weak(format!(
                "Last take drew on a real capture: \"{}\" (trial {}{}, similarity {:.2})",
                d.caption,
                d.clip,
                if d.mirrored { ", mirrored" } else { "" },
                d.similarity
            ))
            .on_hover_text("The motion library's nearest capture shaped this clip's early denoising steps; set Captures to 0 in the scene settings to leave the prompt to the model alone");
        }
        finished
    }

    /// An audio clip's file (relinked here when offline), in point and gain; true when
    /// an edit finished.
    fn audio_clip_ui(&mut self, ui: &mut egui::Ui, file: &Path, in_secs: &mut f32, gain: &mut f32) -> bool {
        let mut finished = false;
        ui.label(format!("File: {}", file.display()));
        self.offline_media_ui(ui, file, ("Audio", &["wav", "mp3", "flac", "ogg"]));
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
        finished
    }

    pub(super) fn settings_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("Scene");
        let mut s = self.doc.settings.clone();
        let before = s.clone();
        let mut finished = false;
        egui::Grid::new("settings").num_columns(2).show(ui, |ui| {
            finished |= sampling_settings_ui(ui, &mut s, before.sampler);
            finished |= seam_settings_ui(ui, &mut s);
            finished |= guidance_settings_ui(ui, &mut s);
            finished |= speech_model_setting_ui(ui, &mut s);
            cleanup_settings_ui(ui, &mut s);
            finished |= smoothing_setting_ui(ui, &mut s);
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

/// A clip's start and end; true when an edit finished.
fn clip_times_ui(ui: &mut egui::Ui, c: &mut Clip, duration_secs: f32) -> bool {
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
    let end_max = duration_secs.max(c.end_secs);
    field(ui, "Start", &mut c.start_secs, duration_secs);
    field(ui, "End  ", &mut c.end_secs, end_max);
    finished
}

/// A waypoint's floor point and optional facing; true when an edit finished.
fn waypoint_clip_ui(ui: &mut egui::Ui, position: &mut [f32; 2], heading_deg: &mut Option<f32>) -> bool {
    let mut finished = false;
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
    finished
}

/// A pinned pose: where its pelvis is and what it pins (world positions only when it
/// has a position per joint); true when an edit finished.
fn pose_clip_ui(ui: &mut egui::Ui, root: Option<[f32; 3]>, position_count: usize, pin: &mut PosePin) -> bool {
    let mut finished = false;
    ui.label(match root {
        Some(r) => format!("Pinned pose, pelvis at ({:.2}, {:.2}, {:.2}) m", r[0], r[1], r[2]),
        None => "Pinned pose (keeps the take's placement)".into(),
    });
    ui.add_enabled_ui(position_count == crate::body::BODY_JOINT_COUNT, |ui| {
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
    ui.weak("Tick the parts to keep below (none = the whole body); the root is pinned with the legs.");
    finished
}

/// An effector target's joint and position; true when an edit finished.
fn effector_clip_ui(ui: &mut egui::Ui, joint: &mut Effector, position: &mut [f32; 3]) -> bool {
    let mut finished = false;
    egui::ComboBox::from_label("Joint")
        .selected_text(joint.name().replace('_', " "))
        .show_ui(ui, |ui| {
            for j in Effector::ALL {
                finished |= ui.selectable_value(joint, j, j.name().replace('_', " ")).changed();
            }
        });
    finished |= metres_ui(ui, "x", &mut position[0]);
    finished |= metres_ui(ui, "y", &mut position[1]);
    finished |= metres_ui(ui, "z", &mut position[2]);
    finished
}

/// The body parts a clip drives, kept in [`BodyPart::ALL`]'s order; true when one was
/// ticked or unticked.
fn clip_parts_ui(ui: &mut egui::Ui, parts: &mut Vec<BodyPart>) -> bool {
    let mut finished = false;
    ui.label("Drives (none ticked = the paper's defaults)");
    ui.horizontal_wrapped(|ui| {
        for part in BodyPart::ALL {
            let mut on = parts.contains(&part);
            if ui.checkbox(&mut on, part.name().replace('_', " ")).changed() {
                if on {
                    parts.push(part);
                } else {
                    parts.retain(|p| *p != part);
                }
                parts.sort_by_key(|p| BodyPart::ALL.iter().position(|q| q == p));
                finished = true;
            }
        }
    });
    finished
}

/// A clip's own guidance weight (None: the scene's); true when an edit finished.
fn clip_guidance_ui(ui: &mut egui::Ui, cfg: &mut Option<f32>) -> bool {
    let mut finished = false;
    ui.horizontal(|ui| {
        let mut own = cfg.is_some();
        let cb = ui.checkbox(&mut own, "Own guidance weight");
        if cb.changed() {
            *cfg = own.then_some(2.5);
            finished = true;
        }
        if let Some(w) = cfg {
            let r = ui.add(egui::Slider::new(w, 0.0..=10.0)).labelled_by(cb.id);
            finished |= r.drag_stopped() || r.lost_focus();
        }
    });
    finished
}

/// The settings' grid rows of length, seed, steps, method, sampler and step rule; true
/// when an edit finished. `sampler_before` is the sampler when the frame began.
fn sampling_settings_ui(ui: &mut egui::Ui, s: &mut Settings, sampler_before: Sampler) -> bool {
    let mut finished = false;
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
    if s.sampler != sampler_before {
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
    finished
}

/// The settings' grid rows of the seams between clips, and γ for the weighted average;
/// true when an edit finished.
fn seam_settings_ui(ui: &mut egui::Ui, s: &mut Settings) -> bool {
    let mut finished = false;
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
    finished
}

/// The settings' grid rows of the guidance weights and how closely text clips follow
/// real captures; true when an edit finished.
fn guidance_settings_ui(ui: &mut egui::Ui, s: &mut Settings) -> bool {
    let mut finished = false;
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
    finished
}

/// The settings' grid row of the speech model folder (shipped or the user's own); true
/// when it changed.
fn speech_model_setting_ui(ui: &mut egui::Ui, s: &mut Settings) -> bool {
    let mut finished = false;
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
    finished
}

/// The settings' grid rows of the switches applied around sampling: path guidance,
/// planted feet, a seamless loop.
fn cleanup_settings_ui(ui: &mut egui::Ui, s: &mut Settings) {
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
}

/// The settings' grid row of the smoothing cut-off (off, the sampler's, or set); true
/// when an edit finished.
fn smoothing_setting_ui(ui: &mut egui::Ui, s: &mut Settings) -> bool {
    let mut finished = false;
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
    finished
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
