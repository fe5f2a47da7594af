//! A light 2D view of the take (bones as lines, the floor, the root path and the path
//! clips) drawn with egui's painter: the view when no GPU viewport is available, and
//! quick to read in tests.

use egui::{Color32, Pos2, Sense, Stroke, Vec2};
use glam::{Quat, Vec3};

use crate::body::fk::fk_frame;
use crate::body::{joint, Skeleton, JOINT_COUNT, PARENTS};
use crate::motion::Motion;
use crate::project::{ClipContent, Project};

/// The pose at `secs`: local rotations slerped and the root lerped between frames.
pub fn pose_at(motion: &Motion, skeleton: &Skeleton, secs: f32) -> crate::body::fk::Pose {
    let frames = motion.frame_count();
    let f = (secs * motion.fps).clamp(0.0, (frames.max(1) - 1) as f32);
    let (a, u) = (f.floor() as usize, f.fract());
    let b = (a + 1).min(frames.saturating_sub(1));
    let ra = motion.frame_rotations(a);
    let rb = motion.frame_rotations(b);
    let mut local = [Quat::IDENTITY; JOINT_COUNT];
    for j in 0..JOINT_COUNT {
        local[j] = ra[j].slerp(rb[j], u);
    }
    let root = motion.root_translation[a].lerp(motion.root_translation[b], u);
    fk_frame(skeleton, &local, root)
}

/// Takes the document and the playhead, not the editor: the view only reads them.
pub fn preview_ui(ui: &mut egui::Ui, doc: &Project, playhead_secs: f32) {
    let (rect, resp) = ui.allocate_exact_size(ui.available_size(), Sense::drag());
    let painter = ui.painter_at(rect);
    painter.rect_filled(rect, 0.0, Color32::from_rgb(38, 40, 46));
    // Orbit by dragging; the angle lives in egui's memory (a view setting, not the document).
    let id = ui.scope_id().with("preview_azimuth");
    let mut azimuth: f32 = ui.data(|d| d.get_temp(id)).unwrap_or(0.5);
    if resp.dragged() {
        azimuth += resp.drag_delta().x * 0.01;
        ui.data_mut(|d| d.insert_temp(id, azimuth));
    }
    let elevation: f32 = 0.35;
    let skeleton = Skeleton::rest();
    let take = doc.active_take().map(|t| t.motion.clone());
    let pose = take.as_ref().map(|m| pose_at(m, &skeleton, playhead_secs));
    let centre = pose
        .as_ref()
        .map(|p| Vec3::new(p.positions[joint::PELVIS].x, p.positions[joint::PELVIS].y, 0.0))
        .unwrap_or(Vec3::ZERO);
    let (sa, ca) = azimuth.sin_cos();
    let (se, ce) = elevation.sin_cos();
    let scale = rect.height() / 3.2;
    let origin = Pos2::new(rect.center().x, rect.bottom() - rect.height() * 0.18);
    // World (Z up, the character facing −Y) to screen, a camera in front, a bit above.
    let project = |p: Vec3| {
        let d = p - centre;
        let x = d.x * ca + d.y * sa;
        let depth = -d.x * sa + d.y * ca;
        let up = d.z * ce + depth * se;
        Pos2::new(origin.x + x * scale, origin.y - up * scale)
    };
    // Floor grid, 1 m.
    let grid = Color32::from_gray(70);
    let (cx, cy) = (centre.x.round(), centre.y.round());
    for k in -4..=4 {
        let k = k as f32;
        painter.line_segment(
            [
                project(Vec3::new(cx + k, cy - 4.0, 0.0)),
                project(Vec3::new(cx + k, cy + 4.0, 0.0)),
            ],
            Stroke::new(1.0, grid),
        );
        painter.line_segment(
            [
                project(Vec3::new(cx - 4.0, cy + k, 0.0)),
                project(Vec3::new(cx + 4.0, cy + k, 0.0)),
            ],
            Stroke::new(1.0, grid),
        );
    }
    // Path clips (where the trajectory condition wants the root), then the take's path.
    for track in &doc.tracks {
        for clip in &track.clips {
            if let ClipContent::Trajectory { points } = &clip.content {
                let line: Vec<Pos2> = points.iter().map(|p| project(Vec3::new(p[0], p[1], 0.0))).collect();
                painter.add(egui::Shape::line(
                    line,
                    Stroke::new(2.0, Color32::from_rgb(230, 150, 50)),
                ));
            }
        }
    }
    let Some(motion) = take else {
        painter.text(
            rect.center(),
            egui::Align2::CENTER_CENTER,
            "No take yet: add clips on the timeline and press Generate (Ctrl+Enter)",
            egui::FontId::proportional(15.0),
            Color32::from_gray(200),
        );
        return;
    };
    let root: Vec<Pos2> = motion
        .root_translation
        .iter()
        .map(|p| project(Vec3::new(p.x, p.y, 0.0)))
        .collect();
    painter.add(egui::Shape::line(
        root,
        Stroke::new(1.5, Color32::from_rgb(120, 200, 255)),
    ));
    if let Some(pose) = pose {
        for j in 1..JOINT_COUNT {
            // Fingers and eyes are too small to read here; the hands show as the wrists.
            if j >= 22 {
                continue;
            }
            let p = PARENTS[j] as usize;
            let name = crate::body::JOINT_NAMES[j];
            let color = if name.starts_with("left") {
                Color32::from_rgb(110, 170, 255)
            } else if name.starts_with("right") {
                Color32::from_rgb(255, 140, 110)
            } else {
                Color32::from_gray(230)
            };
            painter.line_segment(
                [project(pose.positions[p]), project(pose.positions[j])],
                Stroke::new(4.0, color),
            );
        }
        let head = pose.positions[joint::HEAD] + pose.rotations[joint::HEAD] * skeleton.head_top_offset() * 0.5;
        painter.circle_filled(project(head), scale * 0.09, Color32::from_gray(230));
    }
    painter.text(
        rect.left_top() + Vec2::new(8.0, 8.0),
        egui::Align2::LEFT_TOP,
        format!(
            "{} · {:.2} s / {:.2} s · drag to orbit",
            doc.active_take().map(|t| t.name.as_str()).unwrap_or(""),
            playhead_secs,
            motion.duration_secs()
        ),
        egui::FontId::proportional(13.0),
        Color32::from_gray(200),
    );
}
