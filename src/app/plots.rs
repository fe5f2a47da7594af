//! Plots under the timeline: speech energy with onsets, the take's root speed and each
//! body part's motion energy, on one time axis with the playhead.

use egui_plot::{Legend, Line, Plot, PlotPoints, VLine};

use super::editor::Editor;
use crate::body::BodyPart;
use crate::project::ClipContent;

/// Mean angular speed (rad/s) of a part's joints per frame.
pub fn part_energy(motion: &crate::motion::Motion, part: BodyPart) -> Vec<f32> {
    let joints = part.joints();
    let n = motion.frame_count();
    (1..n)
        .map(|f| {
            let a = motion.frame_rotations(f - 1);
            let b = motion.frame_rotations(f);
            let s: f32 = joints.iter().map(|&j| a[j].angle_between(b[j])).sum();
            s / joints.len().max(1) as f32 * motion.fps
        })
        .collect()
}

pub fn plots_ui(ui: &mut egui::Ui, editor: &mut Editor) {
    let playhead = editor.playhead_secs as f64;
    let link = ui.scope_id().with("plots_x");
    let height = ((ui.available_height() - 20.0) / 3.0).max(60.0);

    // Speech: energy (dB) of each unmuted audio clip at its place on the timeline.
    let mut energy_lines = Vec::new();
    let mut onsets = Vec::new();
    for track in editor.doc.tracks.iter().filter(|t| !t.muted) {
        for clip in &track.clips {
            let ClipContent::Audio { file, in_secs, .. } = &clip.content else {
                continue;
            };
            let Ok(data) = editor.audio.get(file) else { continue };
            let fps = crate::motion::features::FEATURE_FPS;
            let pts: Vec<[f64; 2]> = data
                .features
                .energy_db
                .iter()
                .enumerate()
                .map(|(f, db)| (f as f32 / fps - in_secs + clip.start_secs, *db))
                .filter(|(t, _)| *t >= clip.start_secs && *t <= clip.end_secs)
                .map(|(t, db)| [t as f64, db as f64])
                .collect();
            energy_lines.push((clip.content.label(), pts));
            onsets.extend(
                data.features
                    .onsets_secs
                    .iter()
                    .map(|o| o - in_secs + clip.start_secs)
                    .filter(|t| *t >= clip.start_secs && *t <= clip.end_secs),
            );
        }
    }
    ui.label("Speech energy (dB) and onsets");
    Plot::new("energy")
        .height(height)
        .link_axis(link, [true, false])
        .show(ui, |p| {
            for (name, pts) in energy_lines {
                p.line(Line::new(name, PlotPoints::from(pts)));
            }
            for t in onsets {
                p.vline(
                    VLine::new("onset", t as f64)
                        .color(egui::Color32::from_rgb(230, 200, 80))
                        .width(0.5),
                );
            }
            p.vline(VLine::new("playhead", playhead).color(egui::Color32::RED));
        });

    let Some(take) = editor.doc.active_take() else {
        ui.weak("Generate a take to see its root speed and per-part motion energy.");
        return;
    };
    let m = take.motion.clone();
    let speed: Vec<[f64; 2]> = m
        .root_translation
        .windows(2)
        .enumerate()
        .map(|(f, w)| {
            let d = (w[1] - w[0]).truncate().length() * m.fps;
            [(f + 1) as f64 / m.fps as f64, d as f64]
        })
        .collect();
    ui.label("Root speed on the floor (m/s)");
    Plot::new("speed")
        .height(height)
        .link_axis(link, [true, false])
        .show(ui, |p| {
            p.line(Line::new("root speed", PlotPoints::from(speed)));
            p.vline(VLine::new("playhead", playhead).color(egui::Color32::RED));
        });
    ui.label("Motion energy per part (mean joint angular speed, rad/s)");
    Plot::new("parts")
        .height(height)
        .legend(Legend::default())
        .link_axis(link, [true, false])
        .show(ui, |p| {
            for part in [
                BodyPart::Legs,
                BodyPart::Spine,
                BodyPart::Head,
                BodyPart::LeftArm,
                BodyPart::RightArm,
            ] {
                let e = part_energy(&m, part);
                let pts: Vec<[f64; 2]> = e
                    .iter()
                    .enumerate()
                    .map(|(f, v)| [(f + 1) as f64 / m.fps as f64, *v as f64])
                    .collect();
                p.line(Line::new(part.name().replace('_', " "), PlotPoints::from(pts)));
            }
            p.vline(VLine::new("playhead", playhead).color(egui::Color32::RED));
        });
}
