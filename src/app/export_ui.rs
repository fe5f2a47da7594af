//! File → Export: the take as GLB / glTF (default human, skeleton only, or the user's
//! own rig with an editable bone map), BVH or SMPL-X npz.

use std::path::Path;
use std::sync::Arc;

use super::editor::Editor;
use super::export_window::default_character;
use crate::body::JOINT_NAMES;
use crate::export::rig::{BoneMap, Rig};
use crate::export::take::{export_take, Loaded};
use crate::project::{Command, ExportFormat, ExportSettings};

impl Editor {
    pub fn export_window_ui(&mut self, ctx: &egui::Context) {
        if !self.export_window.open {
            return;
        }
        let mut open = true;
        let mut s = self.doc.export.clone();
        let before = s.clone();
        let mut do_export = false;
        let mut pick_rig = false;
        let mut clear_rig = false;
        let mut auto_map = false;
        let rig = self.export_window.rig.clone();
        egui::Window::new("Export take")
            .open(&mut open)
            .resizable(true)
            .show(ctx, |ui| {
                let Some(take) = self.doc.active_take() else {
                    ui.label("Generate a take first: there is nothing to export yet.");
                    return;
                };
                ui.label(format!("{} · {:.1} s", take.name, take.motion.duration_secs()));
                ui.horizontal(|ui| {
                    for f in ExportFormat::ALL {
                        ui.selectable_value(&mut s.format, f, f.extension().to_uppercase());
                    }
                });
                if s.format != ExportFormat::Npz {
                    ui.horizontal(|ui| {
                        let l = ui.label("Frame rate");
                        ui.add(egui::DragValue::new(&mut s.fps).range(1.0..=240.0).suffix(" fps"))
                            .labelled_by(l.id);
                    });
                }
                if s.format.has_mesh() {
                    ui.checkbox(&mut s.in_place, "In place (root motion removed)");
                    if s.rig.is_none() {
                        ui.checkbox(&mut s.skeleton_only, "Skeleton only (no mesh)");
                    }
                }
                if s.format == ExportFormat::Glb {
                    ui.separator();
                    ui.horizontal(|ui| {
                        match &s.rig {
                            Some(p) => {
                                ui.label(format!("Character: own rig {}", p.display()));
                                if ui.button("Default human").clicked() {
                                    clear_rig = true;
                                }
                            }
                            None => {
                                ui.label("Character: the default human");
                            }
                        }
                        if ui.button("Own rig (.glb)…").clicked() {
                            pick_rig = true;
                        }
                    });
                    if let (Some(_), Some((_, rig))) = (&s.rig, &rig) {
                        if ui.button("Map bones by name again").clicked() {
                            auto_map = true;
                        }
                        let names = rig.bone_names();
                        bone_map_ui(ui, &mut s, &names);
                    }
                }
                ui.separator();
                if ui.button("Export…").clicked() {
                    do_export = true;
                }
            });
        if !open {
            self.export_window.open = false;
        }
        if pick_rig {
            if let Some(p) = rfd::FileDialog::new().add_filter("Skinned glTF", &["glb"]).pick_file() {
                self.set_export_rig(&mut s, &p);
            }
        }
        if clear_rig {
            s.rig = None;
            s.bone_map.clear();
            self.export_window.rig = None;
        }
        if auto_map {
            if let Some((_, rig)) = &self.export_window.rig {
                match BoneMap::auto(rig) {
                    Ok(m) => s.bone_map = m.bones,
                    Err(e) => self.error(e.to_string()),
                }
            }
        }
        if s != before {
            self.apply(
                Command::SetExport(s.clone()),
                Some(crate::project::MergeKey::Export {
                    session: self.inspector_merge,
                }),
            );
        }
        if do_export {
            let ext = s.format.extension();
            if let Some(mut path) = rfd::FileDialog::new()
                .add_filter(ext.to_uppercase(), &[ext])
                .set_file_name(format!("take.{ext}"))
                .save_file()
            {
                if path.extension().is_none() {
                    path.set_extension(ext);
                }
                self.export_to(&path);
            }
        }
    }

    /// Loads the user's rig for export and maps its bones by name (keeping a map the
    /// project already has for that rig).
    pub fn set_export_rig(&mut self, s: &mut ExportSettings, path: &Path) {
        match Rig::load(path) {
            Ok(rig) => {
                if s.rig.as_deref() != Some(path) || s.bone_map.is_empty() {
                    match BoneMap::auto(&rig) {
                        Ok(m) => s.bone_map = m.bones,
                        Err(e) => return self.error(e.to_string()),
                    }
                }
                s.rig = Some(path.to_path_buf());
                self.export_window.rig = Some((path.to_path_buf(), Arc::new(rig)));
            }
            Err(e) => self.error(e.to_string()),
        }
    }

    /// Exports the active take with the project's export settings.
    pub fn export_to(&mut self, path: &Path) -> bool {
        let Some(take) = self.doc.active_take() else {
            self.error("nothing to export: generate a take first");
            return false;
        };
        let motion = take.motion.clone();
        let mut s = self.doc.export.clone();
        let format = ExportFormat::of_path(path).unwrap_or(s.format);
        // The rig and the default human stay loaded between exports.
        let rig = self
            .export_window
            .rig
            .as_ref()
            .filter(|(q, _)| Some(q.as_path()) == s.rig_for(format))
            .map(|(_, r)| r.clone());
        let character = if s.uses_default_human(format) {
            match default_character(&mut self.character) {
                Ok(c) => Some(c),
                Err(e) => {
                    self.error(format!("{e} — exporting the skeleton only"));
                    s.skeleton_only = true;
                    None
                }
            }
        } else {
            None
        };
        // The face from the speech under the take (the energy VAD, as the editor draws it).
        let (scene, _) = self.doc.to_scene();
        let face = character
            .as_ref()
            .filter(|c| c.face.is_some())
            .and_then(|_| crate::moco::face::scene_face_curves(&scene, &motion, None, s.fps).ok());
        let loaded = Loaded {
            rig: rig.as_deref(),
            character: character.as_deref(),
            face_curves: face.as_ref(),
            looped: scene.looped,
        };
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "take".into());
        match export_take(path, &motion, &s, loaded, &name) {
            Ok(_) => {
                self.info(format!("exported {}", path.display()));
                true
            }
            Err(e) => {
                self.error(format!("export failed: {e}"));
                false
            }
        }
    }
}

/// The bone map of an own rig: for each SMPL-X joint, the rig's bone it drives.
fn bone_map_ui(ui: &mut egui::Ui, s: &mut ExportSettings, names: &[&str]) {
    egui::ScrollArea::vertical().max_height(260.0).show(ui, |ui| {
        egui::Grid::new("bone_map").num_columns(2).striped(true).show(ui, |ui| {
            // Body and the first finger joints; the rest follow the same rule.
            for joint in JOINT_NAMES.iter().take(25) {
                let l = ui.label(*joint);
                let current = s.bone_map.get(*joint).cloned().unwrap_or_default();
                let mut chosen = current.clone();
                egui::ComboBox::from_id_salt(("bone", *joint))
                    .selected_text(if current.is_empty() { "(none)" } else { current.as_str() })
                    .show_ui(ui, |ui| {
                        ui.selectable_value(&mut chosen, String::new(), "(none)");
                        for n in names {
                            ui.selectable_value(&mut chosen, n.to_string(), *n);
                        }
                    })
                    .response
                    .labelled_by(l.id);
                if chosen != current {
                    if chosen.is_empty() {
                        s.bone_map.remove(*joint);
                    } else {
                        s.bone_map.insert(joint.to_string(), chosen);
                    }
                }
                ui.end_row();
            }
        });
    });
}
