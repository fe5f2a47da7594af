//! The editor's window: its panels laid out, the timeline / plots tab, the central view
//! (the take, or stick figures), and dropped files. The panels' contents are in
//! menu_ui, toolbar_ui, inspector_ui and status_ui; the keyboard in commands.

use std::time::Instant;

use super::editor::{AfterUnsaved, BottomTab, Editor};
use super::timeline::{timeline_ui, Action, TimelineInput};
use super::viewport::{ViewportEvent, ViewportInput, ViewportPath};
use crate::project::{ClipContent, Command};

impl Editor {
    /// One frame of the whole editor inside `ui` (the window's root).
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        let started = Instant::now();
        if !self.worker.has_waker() {
            // A job's end paints a frame at once (a live edit's result waits for none).
            let ctx = ui.ctx().clone();
            self.worker
                .set_waker(std::sync::Arc::new(move || ctx.request_repaint()));
        }
        self.poll_worker();
        let pointer_down = ui.input(|i| i.pointer.any_down());
        self.live_tick(pointer_down);
        self.update_playback();
        self.autosave(false);
        self.shortcuts_ui(ui);
        self.dropped_files_ui(ui);

        // No panel fills its own background: the window is cleared to the panel colour
        // (`EditorApp::clear_color`) and the panels do not overlap, so the picture is the
        // same, and a software rasteriser (llvmpipe) pays for every layer of pixels: the
        // fills were a third of each frame's fragments at 1400×900.
        let side = egui::Frame::side_top_panel(ui.style()).fill(egui::Color32::TRANSPARENT);
        egui::Panel::top("menu").frame(side).show(ui, |ui| self.menu_ui(ui));
        egui::Panel::top("toolbar")
            .frame(side)
            .show(ui, |ui| self.toolbar_ui(ui));
        egui::Panel::bottom("messages")
            .frame(side)
            .resizable(false)
            .show(ui, |ui| self.status_ui(ui));
        egui::Panel::bottom("timeline")
            .frame(side)
            .resizable(true)
            .default_size(300.0)
            .show(ui, |ui| self.bottom_ui(ui));
        egui::Panel::right("inspector")
            .frame(side)
            .resizable(true)
            .default_size(290.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.inspector_ui(ui));
            });
        let central = egui::Frame::central_panel(ui.style()).fill(egui::Color32::TRANSPARENT);
        egui::CentralPanel::default_margins()
            .frame(central)
            .show(ui, |ui| self.central_ui(ui));
        let ctx = ui.ctx().clone();
        self.export_window_ui(&ctx);
        self.modal_ui(ui);
        // An edit made in this frame (a drag released) starts its live job now, not a
        // frame later.
        self.live_tick(pointer_down);

        ui.ctx().request_repaint_after(self.repaint_after());
        self.record_frame(started.elapsed().as_secs_f64());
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
                    let generating = self.worker.progress().map(|p| super::timeline::GenerationFill {
                        fraction: if p.total > 0 {
                            p.step as f32 / p.total as f32
                        } else {
                            0.0
                        },
                        region_secs: p.region_secs,
                    });
                    let offline = self.offline_clip_ids();
                    let input = TimelineInput {
                        offline: &offline,
                        project: &self.doc,
                        selection: &self.selection,
                        playhead_secs: self.playhead_secs,
                        assignment: assignment.as_ref().map(|(a, ids)| (a, ids.as_slice())),
                        generating,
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

    fn central_ui(&mut self, ui: &mut egui::Ui) {
        let Some(mut viewport) = self.viewport.take() else {
            return super::preview::preview_ui(ui, &self.doc, self.playhead_secs);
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
        // While generating, the take as it forms (each step's x̂0); then the active take.
        let forming = self.worker.preview();
        let steps = self.worker.progress().map(|p| (p.step, p.total));
        let take = forming
            .clone()
            .or_else(|| self.doc.active_take().map(|t| t.motion.clone()));
        let markers = self.constraint_markers(take.as_deref());
        let face = match forming {
            // Face curves are made per take from the speech; a forming take has none yet.
            Some(_) => None,
            None => take.as_deref().and_then(|m| self.face.get(&self.doc, m)),
        };
        let input = ViewportInput {
            face,
            take: take.as_deref(),
            time_secs: self.playhead_secs,
            paths: &paths,
            markers: &markers,
            forming: forming.as_ref().and(steps),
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
                    ClipContent::Pose {
                        rotations,
                        root,
                        positions,
                        pin,
                    } => {
                        // The keyed joints (the clip's parts, all when none are ticked).
                        let parts: Vec<crate::body::BodyPart> = if c.parts.is_empty() {
                            crate::body::BodyPart::ALL.to_vec()
                        } else {
                            c.parts.clone()
                        };
                        let keyed: Vec<usize> = parts
                            .iter()
                            .flat_map(|p| p.joints().iter().copied())
                            .filter(|&j| j < crate::body::BODY_JOINT_COUNT && j < rotations.len().max(positions.len()))
                            .collect();
                        let whole = keyed.contains(&0);
                        let marker_at = match (root, &pose) {
                            (Some(r), _) if whole => *r,
                            (_, Some(q)) => q.positions[keyed.last().copied().unwrap_or(0)].to_array(),
                            _ => continue,
                        };
                        // Pinned positions: how far the take's keyed joints are from them.
                        // With the root keyed, how far the take's joints are from the key's;
                        // otherwise how far its keyed rotations are from the key's.
                        let e = frame.and_then(|(m, f)| {
                            let q = pose.as_ref()?;
                            if *pin != crate::moco::scene::PosePin::Rotations
                                && positions.len() == crate::body::BODY_JOINT_COUNT
                            {
                                Some(cm(keyed
                                    .iter()
                                    .map(|&j| q.positions[j].distance(glam::Vec3::from(positions[j])))
                                    .fold(0.0f32, f32::max)))
                            } else if whole {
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
}

/// Keeps the timeline handler signature in one place for tests.
pub fn apply_actions(editor: &mut Editor, actions: Vec<Action>) {
    for a in actions {
        editor.handle(a);
    }
}
