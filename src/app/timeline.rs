//! The multi-track timeline: ruler, tracks of clips (move, trim, select, add), the
//! playhead and loop region, waveforms with onset ticks, and the strip that shows which
//! condition drives which body part at every frame.
//!
//! It only reads the document and emits [`Action`]s; the editor applies them.
//!
//! Over 600 lines on purpose, one role: the timeline widget; `timeline_ui` is one
//! immediate-mode pass over ruler, tracks, clips and strip, in steps sharing one drag
//! state.

use std::collections::BTreeSet;

use egui::{Align2, Color32, CornerRadius, CursorIcon, FontId, Pos2, Rect, Sense, Stroke, StrokeKind, Vec2};

use super::playback::AudioCache;
use crate::moco::timeline::{Assignment, Owner, BODY_PARTS};
use crate::motion::features::FEATURE_FPS;
use crate::project::{Clip, ClipContent, ClipId, Command, Edge, MergeKey, Project, Track, TrackId, TrackKind};

/// Left column with the track names.
pub const HEADER_WIDTH: f32 = 110.0;
pub const RULER_HEIGHT: f32 = 22.0;
pub const TRACK_HEIGHT: f32 = 42.0;
pub const STRIP_ROW_HEIGHT: f32 = 11.0;
/// Grab zone of a clip edge, pixels.
const EDGE_GRAB: f32 = 6.0;
/// How close, in pixels, a clip edge or the playhead pulls a dragged edge.
const SNAP_PIXELS: f32 = 8.0;

/// What the user asked for this frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    /// An edit; the same merge key in a row is one undo step.
    Command(Command, Option<MergeKey>),
    /// A drag ended.
    Seal,
    Select(ClipId, SelectMode),
    ClearSelection,
    SetPlayhead(f32),
    /// Double-click on an empty stretch of a track.
    AddClipAt(TrackId, f32),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SelectMode {
    /// Only this clip.
    Replace,
    /// Shift or Ctrl: add or remove it.
    Toggle,
    /// Keep the selection if the clip is in it (the start of a group drag).
    Keep,
}

#[derive(Clone, Debug)]
enum Drag {
    Move {
        primary: ClipId,
        /// Seconds from the primary clip's start to the pointer when the drag began.
        grab_offset_secs: f32,
        ids: Vec<ClipId>,
        merge: MergeKey,
    },
    Trim {
        id: ClipId,
        edge: Edge,
        merge: MergeKey,
    },
    Scrub,
    Loop {
        from_secs: f32,
        merge: MergeKey,
    },
}

/// The timeline's view state (not part of the document).
pub struct TimelineState {
    /// Time at the left edge of the clip area.
    pub view_start_secs: f32,
    pub px_per_sec: f32,
    pub snap: bool,
    drag: Option<Drag>,
    next_merge: u64,
    /// The view has been fitted to the scene once.
    fitted: bool,
    /// Where the timeline was drawn last frame (tests aim the pointer with it).
    pub last_rect: Option<Rect>,
}

impl Default for TimelineState {
    fn default() -> Self {
        TimelineState {
            view_start_secs: 0.0,
            px_per_sec: 40.0,
            snap: true,
            drag: None,
            next_merge: 1,
            fitted: false,
            last_rect: None,
        }
    }
}

/// Per-clip tint, stable across sessions (from the id), shared by clips and the strip.
pub fn clip_color(id: ClipId, kind: TrackKind) -> Color32 {
    let base: [f32; 3] = match kind {
        TrackKind::Text => [0.30, 0.48, 0.85],
        TrackKind::Audio => [0.25, 0.68, 0.42],
        TrackKind::Trajectory => [0.88, 0.58, 0.20],
        TrackKind::Waypoint => [0.80, 0.35, 0.55],
        TrackKind::Keyframe => [0.62, 0.45, 0.90],
        TrackKind::Effector => [0.85, 0.30, 0.30],
    };
    // A small lightness change per clip keeps neighbouring clips apart.
    let k = ((id.0.wrapping_mul(2654435761) >> 8) % 5) as f32 / 4.0 - 0.5;
    let c = |x: f32| ((x + 0.12 * k).clamp(0.0, 1.0) * 255.0) as u8;
    Color32::from_rgb(c(base[0]), c(base[1]), c(base[2]))
}

impl TimelineState {
    pub fn x_of(&self, rect: Rect, secs: f32) -> f32 {
        rect.left() + HEADER_WIDTH + (secs - self.view_start_secs) * self.px_per_sec
    }

    pub fn secs_of(&self, rect: Rect, x: f32) -> f32 {
        self.view_start_secs + (x - rect.left() - HEADER_WIDTH) / self.px_per_sec
    }

    /// Shows the whole scene.
    pub fn fit(&mut self, width_px: f32, duration_secs: f32) {
        let w = (width_px - HEADER_WIDTH - 16.0).max(50.0);
        self.px_per_sec = (w / duration_secs.max(1.0)).clamp(2.0, 2000.0);
        self.view_start_secs = 0.0;
        self.fitted = true;
    }

    /// Zooms by `factor` keeping the time under `x` in place.
    pub fn zoom_at(&mut self, rect: Rect, x: f32, factor: f32) {
        let t = self.secs_of(rect, x);
        self.px_per_sec = (self.px_per_sec * factor).clamp(2.0, 2000.0);
        self.view_start_secs = t - (x - rect.left() - HEADER_WIDTH) / self.px_per_sec;
    }

    pub fn is_dragging(&self) -> bool {
        self.drag.is_some()
    }

    fn merge_key(&mut self) -> MergeKey {
        self.next_merge += 1;
        MergeKey::Gesture(self.next_merge)
    }

    /// Snaps `secs` to clip edges and the playhead (within a few pixels), else to whole
    /// seconds (nearby), else to frames; with snapping off it is left as it is.
    fn snap(&self, project: &Project, secs: f32, playhead: f32, exclude: &[ClipId]) -> f32 {
        if !self.snap {
            return secs;
        }
        let reach = SNAP_PIXELS / self.px_per_sec;
        let mut best: Option<(f32, f32)> = None;
        let edges = project
            .clip_edges()
            .into_iter()
            .filter(|(id, _)| !exclude.contains(id))
            .map(|(_, t)| t)
            .chain([playhead, 0.0, project.settings.duration_secs]);
        for t in edges {
            let d = (t - secs).abs();
            if d <= reach && best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, t));
            }
        }
        if let Some((_, t)) = best {
            return t;
        }
        let whole = secs.round();
        if (whole - secs).abs() <= reach * 0.75 {
            return whole;
        }
        (secs * FEATURE_FPS).round() / FEATURE_FPS
    }
}

/// What the timeline needs besides the document.
pub struct TimelineInput<'a> {
    pub project: &'a Project,
    pub selection: &'a BTreeSet<ClipId>,
    pub playhead_secs: f32,
    /// Which condition drives which part per frame, with the clip behind each condition.
    pub assignment: Option<(&'a Assignment, &'a [ClipId])>,
    /// A generation in progress: a fill sweeps across every clip it generates.
    pub generating: Option<GenerationFill>,
    /// Clips whose media file is not there (drawn hatched red, labelled "offline").
    pub offline: &'a BTreeSet<ClipId>,
}

/// How far a running generation is, as the timeline shows it on the clips.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GenerationFill {
    /// Steps done over all steps, 0–1 (every clip is denoised at every step).
    pub fraction: f32,
    /// The span regenerated (seconds); None: the whole take.
    pub region_secs: Option<(f32, f32)>,
}

/// One pass's geometry and look, shared by the timeline's steps.
struct Pass<'p> {
    /// The whole timeline (header column, ruler, tracks, strip).
    rect: Rect,
    /// Left edge of the clip area, right of the header column.
    clip_left: f32,
    painter: &'p egui::Painter,
    visuals: &'p egui::Visuals,
}

impl<'p> Pass<'p> {
    fn parts(&self) -> (Rect, f32, &'p egui::Painter, &'p egui::Visuals) {
        (self.rect, self.clip_left, self.painter, self.visuals)
    }
}

/// Draws the timeline and collects what the user did.
pub fn timeline_ui(
    ui: &mut egui::Ui,
    state: &mut TimelineState,
    input: &TimelineInput,
    audio: &mut AudioCache,
    actions: &mut Vec<Action>,
) {
    let project = input.project;
    let tracks = &project.tracks;
    let strip_rows = BODY_PARTS.len() + 1;
    let height = RULER_HEIGHT + TRACK_HEIGHT * tracks.len() as f32 + 6.0 + STRIP_ROW_HEIGHT * strip_rows as f32 + 4.0;
    let width = ui.available_width().max(HEADER_WIDTH + 100.0);
    let (rect, bg) = ui.allocate_exact_size(Vec2::new(width, height), Sense::click_and_drag());
    if !state.fitted {
        state.fit(width, project.settings.duration_secs);
    }
    state.last_rect = Some(rect);
    let painter = ui.painter_at(rect);
    let visuals = ui.visuals().clone();
    painter.rect_filled(rect, 0.0, visuals.extreme_bg_color);
    zoom_pan_ui(ui, state, rect);

    let clip_left = rect.left() + HEADER_WIDTH;
    let area = Rect::from_min_max(Pos2::new(clip_left, rect.top()), rect.max);
    let ruler = Rect::from_min_size(rect.min, Vec2::new(width, RULER_HEIGHT));
    let track_rect = |i: usize| {
        Rect::from_min_size(
            Pos2::new(rect.left(), rect.top() + RULER_HEIGHT + i as f32 * TRACK_HEIGHT),
            Vec2::new(width, TRACK_HEIGHT),
        )
    };
    let pass = Pass {
        rect,
        clip_left,
        painter: &painter,
        visuals: &visuals,
    };
    draw_ruler(&pass, state, ruler, project);
    ruler_ui(ui, &pass, state, ruler, project, actions);

    // Tracks.
    let pointer = ui.ctx().pointer_interact_pos();
    for (ti, track) in tracks.iter().enumerate() {
        let tr = track_rect(ti);
        track_header_ui(ui, &pass, track, tr, actions);
        lane_ui(ui, &pass, state, input, track, tr, actions);
        for clip in &track.clips {
            clip_ui(ui, &pass, state, input, audio, track, clip, tr, actions);
        }
    }

    drag_ui(ui, state, input, rect, pointer, actions);
    let _ = bg;
    draw_strip(&pass, state, input);
    draw_playhead(&pass, state, input.playhead_secs);
    let _ = area;
}

/// Zoom (Ctrl + scroll) at the pointer, pan (scroll, middle drag).
fn zoom_pan_ui(ui: &egui::Ui, state: &mut TimelineState, rect: Rect) {
    if let Some(pos) = ui.ctx().pointer_hover_pos().filter(|p| rect.contains(*p)) {
        let (scroll, zoom, ctrl) = ui.input(|i| (i.smooth_scroll_delta, i.zoom_delta(), i.modifiers.command));
        if zoom != 1.0 {
            state.zoom_at(rect, pos.x, zoom);
        } else if ctrl && scroll.y != 0.0 {
            state.zoom_at(rect, pos.x, (scroll.y * 0.005).exp());
        } else {
            let d = if scroll.x != 0.0 { scroll.x } else { scroll.y };
            state.view_start_secs -= d / state.px_per_sec;
        }
        if ui.input(|i| i.pointer.middle_down()) {
            state.view_start_secs -= ui.input(|i| i.pointer.delta().x) / state.px_per_sec;
        }
    }
}

/// The ruler: seconds with frame ticks when zoomed in, the scene's end and the loop
/// region.
fn draw_ruler(pass: &Pass, state: &TimelineState, ruler: Rect, project: &Project) {
    let (rect, clip_left, painter, visuals) = pass.parts();
    painter.rect_filled(ruler, 0.0, visuals.faint_bg_color);
    let step_secs = [0.05f32, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0, 60.0]
        .into_iter()
        .find(|s| s * state.px_per_sec >= 60.0)
        .unwrap_or(120.0);
    let t0 = (state.view_start_secs / step_secs).floor() * step_secs;
    let t_end = state.secs_of(rect, rect.right());
    let mut t = t0.max(0.0);
    let text_color = visuals.text_color();
    while t <= t_end {
        let x = state.x_of(rect, t);
        if x >= clip_left {
            painter.line_segment(
                [Pos2::new(x, ruler.bottom() - 8.0), Pos2::new(x, ruler.bottom())],
                Stroke::new(1.0, text_color),
            );
            let frame = (t * FEATURE_FPS).round() as i64;
            let label = if step_secs < 1.0 {
                format!("{t:.2}s·f{frame}")
            } else {
                format!("{t:.0}s")
            };
            painter.text(
                Pos2::new(x + 2.0, ruler.top() + 2.0),
                Align2::LEFT_TOP,
                label,
                FontId::proportional(10.0),
                text_color,
            );
            painter.line_segment(
                [Pos2::new(x, ruler.bottom()), Pos2::new(x, rect.bottom())],
                Stroke::new(1.0, visuals.faint_bg_color),
            );
        }
        t += step_secs;
    }
    if state.px_per_sec >= 100.0 {
        let mut f = (state.view_start_secs.max(0.0) * FEATURE_FPS).floor();
        while f / FEATURE_FPS <= t_end {
            let x = state.x_of(rect, f / FEATURE_FPS);
            if x >= clip_left {
                painter.line_segment(
                    [Pos2::new(x, ruler.bottom() - 3.0), Pos2::new(x, ruler.bottom())],
                    Stroke::new(1.0, visuals.weak_text_color()),
                );
            }
            f += 1.0;
        }
    }
    // The end of the scene.
    let end_x = state.x_of(rect, project.settings.duration_secs);
    if end_x < rect.right() {
        painter.rect_filled(
            Rect::from_min_max(Pos2::new(end_x.max(clip_left), ruler.bottom()), rect.max),
            0.0,
            Color32::from_black_alpha(60),
        );
    }
    if let Some((a, b)) = project.loop_region {
        let (xa, xb) = (state.x_of(rect, a).max(clip_left), state.x_of(rect, b).max(clip_left));
        painter.rect_filled(
            Rect::from_min_max(Pos2::new(xa, ruler.bottom() - 6.0), Pos2::new(xb, ruler.bottom())),
            0.0,
            Color32::from_rgb(230, 190, 60),
        );
    }
}

/// Ruler: click or drag scrubs; Shift + drag sets the loop region.
fn ruler_ui(
    ui: &egui::Ui,
    pass: &Pass,
    state: &mut TimelineState,
    ruler: Rect,
    project: &Project,
    actions: &mut Vec<Action>,
) {
    let (rect, clip_left) = (pass.rect, pass.clip_left);
    let ruler_resp = ui.interact(
        Rect::from_min_max(Pos2::new(clip_left, ruler.top()), ruler.max),
        ui.scope_id().with("ruler"),
        Sense::click_and_drag(),
    );
    if let Some(pos) = ruler_resp.interact_pointer_pos() {
        let secs = state.secs_of(rect, pos.x).clamp(0.0, project.settings.duration_secs);
        if ruler_resp.drag_started() && ui.input(|i| i.modifiers.shift) {
            let merge = state.merge_key();
            state.drag = Some(Drag::Loop { from_secs: secs, merge });
        } else if (ruler_resp.drag_started() || ruler_resp.clicked()) && !matches!(state.drag, Some(Drag::Loop { .. }))
        {
            state.drag = Some(Drag::Scrub);
        }
        match state.drag {
            Some(Drag::Loop { from_secs, merge }) => {
                let (a, b) = (from_secs.min(secs), from_secs.max(secs));
                if b - a >= 0.05 {
                    actions.push(Action::Command(Command::SetLoop(Some((a, b))), Some(merge)));
                }
            }
            _ => actions.push(Action::SetPlayhead(state.snap(project, secs, f32::NAN, &[]))),
        }
    }
    if ruler_resp.secondary_clicked() && project.loop_region.is_some() {
        actions.push(Action::Command(Command::SetLoop(None), None));
    }
    ruler_resp.on_hover_text("Click or drag: move the playhead. Shift+drag: loop region. Right-click: clear the loop.");
}

/// A track's header: name, kind and the mute toggle.
fn track_header_ui(ui: &egui::Ui, pass: &Pass, track: &Track, tr: Rect, actions: &mut Vec<Action>) {
    let (painter, visuals) = (pass.painter, pass.visuals);
    let text_color = visuals.text_color();
    let header = Rect::from_min_size(tr.min, Vec2::new(HEADER_WIDTH, TRACK_HEIGHT));
    painter.rect_filled(header.shrink(1.0), 2.0, visuals.widgets.noninteractive.bg_fill);
    painter.text(
        header.left_center() + Vec2::new(6.0, -7.0),
        Align2::LEFT_CENTER,
        &track.name,
        FontId::proportional(13.0),
        if track.muted {
            visuals.weak_text_color()
        } else {
            text_color
        },
    );
    painter.text(
        header.left_center() + Vec2::new(6.0, 9.0),
        Align2::LEFT_CENTER,
        track.kind.name(),
        FontId::proportional(10.0),
        visuals.weak_text_color(),
    );
    let mute = ui.interact(
        Rect::from_center_size(header.right_center() - Vec2::new(18.0, 0.0), Vec2::new(32.0, 16.0)),
        ui.scope_id().with(("mute", track.id)),
        Sense::click(),
    );
    painter.text(
        mute.rect.center(),
        Align2::CENTER_CENTER,
        if track.muted { "muted" } else { "mute" },
        FontId::proportional(9.0),
        text_color,
    );
    if mute.clicked() {
        actions.push(Action::Command(Command::SetTrackMuted(track.id, !track.muted), None));
    }
    let mute = mute.on_hover_text("Mute: leave this track's clips out of Generate and playback");
    let _ = mute;
    painter.line_segment(
        [tr.left_bottom(), tr.right_bottom()],
        Stroke::new(1.0, visuals.widgets.noninteractive.bg_stroke.color),
    );
}

/// Empty stretches of a track: double-click adds a clip there, a click clears the
/// selection and moves the playhead.
fn lane_ui(
    ui: &egui::Ui,
    pass: &Pass,
    state: &TimelineState,
    input: &TimelineInput,
    track: &Track,
    tr: Rect,
    actions: &mut Vec<Action>,
) {
    let (rect, clip_left, project) = (pass.rect, pass.clip_left, input.project);
    let lane = Rect::from_min_max(Pos2::new(clip_left, tr.top()), tr.max);
    let lane_resp = ui.interact(lane, ui.scope_id().with(("lane", track.id)), Sense::click());
    if lane_resp.double_clicked() {
        if let Some(p) = lane_resp.interact_pointer_pos() {
            let secs = state.snap(project, state.secs_of(rect, p.x).max(0.0), input.playhead_secs, &[]);
            actions.push(Action::AddClipAt(track.id, secs));
        }
    } else if lane_resp.clicked() {
        actions.push(Action::ClearSelection);
        if let Some(p) = lane_resp.interact_pointer_pos() {
            actions.push(Action::SetPlayhead(
                state.secs_of(rect, p.x).clamp(0.0, project.settings.duration_secs),
            ));
        }
    }
}

/// One clip: drawn with its waveform or path, and its gestures (select, move, trim).
#[allow(clippy::too_many_arguments)]
fn clip_ui(
    ui: &egui::Ui,
    pass: &Pass,
    state: &mut TimelineState,
    input: &TimelineInput,
    audio: &mut AudioCache,
    track: &Track,
    clip: &Clip,
    tr: Rect,
    actions: &mut Vec<Action>,
) {
    let (rect, clip_left) = (pass.rect, pass.clip_left);
    let (x0, x1) = (state.x_of(rect, clip.start_secs), state.x_of(rect, clip.end_secs));
    // A key or a one-frame waypoint is a marker wide enough to grab.
    let x1 = if track.kind.is_constraint() {
        x1.max(x0 + 16.0)
    } else {
        x1
    };
    if x1 < clip_left || x0 > rect.right() {
        return;
    }
    let body = Rect::from_min_max(
        Pos2::new(x0.max(clip_left), tr.top() + 3.0),
        Pos2::new(x1, tr.bottom() - 3.0),
    );
    let selected = input.selection.contains(&clip.id);
    let offline = input.offline.contains(&clip.id);
    draw_clip(pass, state, audio, track, clip, body, selected, offline);
    if let Some(g) = input.generating.filter(|_| !track.muted) {
        draw_generation_fill(pass, state, clip, body, g);
    }
    let body_resp = ui.interact(body, ui.scope_id().with(("clip", clip.id)), Sense::click_and_drag());
    let left_edge = Rect::from_min_max(
        Pos2::new(x0 - EDGE_GRAB / 2.0, body.top()),
        Pos2::new(x0 + EDGE_GRAB, body.bottom()),
    );
    let right_edge = Rect::from_min_max(
        Pos2::new(x1 - EDGE_GRAB, body.top()),
        Pos2::new(x1 + EDGE_GRAB / 2.0, body.bottom()),
    );
    let le = ui.interact(left_edge, ui.scope_id().with(("trim-start", clip.id)), Sense::drag());
    let re = ui.interact(right_edge, ui.scope_id().with(("trim-end", clip.id)), Sense::drag());
    for (resp, edge) in [(&le, Edge::Start), (&re, Edge::End)] {
        if resp.hovered() || resp.dragged() {
            ui.ctx().set_cursor_icon(CursorIcon::ResizeHorizontal);
        }
        if resp.drag_started() {
            let merge = state.merge_key();
            state.drag = Some(Drag::Trim {
                id: clip.id,
                edge,
                merge,
            });
            actions.push(Action::Select(clip.id, SelectMode::Keep));
        }
    }
    if body_resp.clicked() {
        let toggle = ui.input(|i| i.modifiers.shift || i.modifiers.command);
        actions.push(Action::Select(
            clip.id,
            if toggle {
                SelectMode::Toggle
            } else {
                SelectMode::Replace
            },
        ));
    }
    if body_resp.drag_started() {
        // Where the button went down: the drag only starts after the pointer has
        // moved a few pixels, and the clip must not lag the pointer by that much.
        let origin = ui
            .input(|i| i.pointer.press_origin())
            .or(body_resp.interact_pointer_pos());
        if let Some(p) = origin {
            let ids: Vec<ClipId> = if selected {
                input.selection.iter().copied().collect()
            } else {
                vec![clip.id]
            };
            actions.push(Action::Select(clip.id, SelectMode::Keep));
            let merge = state.merge_key();
            state.drag = Some(Drag::Move {
                primary: clip.id,
                grab_offset_secs: state.secs_of(rect, p.x) - clip.start_secs,
                ids,
                merge,
            });
        }
    }
    if body_resp.hovered() && !le.hovered() && !re.hovered() {
        ui.ctx().set_cursor_icon(CursorIcon::Grab);
    }
    body_resp.on_hover_text(format!(
        "{}{:.2}–{:.2} s ({:.2} s). Drag to move, drag an edge to trim, double-click a track to add.",
        if offline {
            "Offline: its file is missing; select it and Relink… in the inspector. Generating leaves it out.\n"
        } else {
            ""
        },
        clip.start_secs,
        clip.end_secs,
        clip.duration_secs()
    ));
}

/// The tint of an offline clip (its media file is missing).
pub const OFFLINE_COLOR: Color32 = Color32::from_rgb(150, 40, 40);
/// Text that says something is offline (the inspector's row), readable on dark panels.
pub const OFFLINE_TEXT_COLOR: Color32 = Color32::from_rgb(240, 96, 96);

/// Diagonal hatching over `body`: what marks an offline clip.
fn draw_hatching(painter: &egui::Painter, body: Rect) {
    let hatch = painter.with_clip_rect(body.intersect(painter.clip_rect()));
    let stroke = Stroke::new(2.0, Color32::from_rgba_unmultiplied(255, 120, 120, 90));
    let step = 10.0;
    let mut x = body.left() - body.height();
    while x < body.right() {
        hatch.line_segment(
            [Pos2::new(x, body.bottom()), Pos2::new(x + body.height(), body.top())],
            stroke,
        );
        x += step;
    }
}

/// A clip's body: its tint, waveform or path thumbnail, outline (white when selected)
/// and label; an offline one hatched red and labelled so instead of its waveform.
#[allow(clippy::too_many_arguments)]
fn draw_clip(
    pass: &Pass,
    state: &TimelineState,
    audio: &mut AudioCache,
    track: &Track,
    clip: &Clip,
    body: Rect,
    selected: bool,
    offline: bool,
) {
    let (rect, painter) = (pass.rect, pass.painter);
    let color = if offline {
        OFFLINE_COLOR
    } else {
        clip_color(clip.id, track.kind)
    };
    let fill = if track.muted { color.gamma_multiply(0.4) } else { color };
    painter.rect_filled(body, CornerRadius::same(4), fill.gamma_multiply(0.85));
    if offline {
        draw_hatching(painter, body);
    }
    if let (ClipContent::Audio { file, in_secs, .. }, false) = (&clip.content, offline) {
        draw_waveform(
            painter,
            state,
            rect,
            body,
            clip.start_secs,
            clip.end_secs,
            *in_secs,
            file,
            audio,
        );
    }
    if let ClipContent::Trajectory { points } = &clip.content {
        draw_path_thumbnail(painter, body, points);
    }
    painter.rect_stroke(
        body,
        CornerRadius::same(4),
        if selected {
            Stroke::new(2.0, Color32::WHITE)
        } else {
            Stroke::new(1.0, Color32::from_black_alpha(120))
        },
        StrokeKind::Inside,
    );
    let mut label = clip.content.label();
    if offline {
        label = format!("OFFLINE · {label}");
    }
    if !clip.parts.is_empty() {
        let parts: Vec<&str> = clip.parts.iter().map(|p| p.name()).collect();
        label = format!("{label}  [{}]", parts.join(", "));
    }
    let text_painter = painter.with_clip_rect(body.shrink(2.0));
    text_painter.text(
        body.left_top() + Vec2::new(5.0, 3.0),
        Align2::LEFT_TOP,
        label,
        FontId::proportional(12.0),
        Color32::WHITE,
    );
}

/// The part of a clip a running generation covers, filled as far as it has got, with a
/// bar along the clip's foot.
fn draw_generation_fill(pass: &Pass, state: &TimelineState, clip: &Clip, body: Rect, g: GenerationFill) {
    let (a, b) = g.region_secs.unwrap_or((clip.start_secs, clip.end_secs));
    let (a, b) = (a.max(clip.start_secs), b.min(clip.end_secs));
    if b <= a {
        return;
    }
    let (x0, x1) = (
        state.x_of(pass.rect, a).max(body.left()),
        state.x_of(pass.rect, b).min(body.right()),
    );
    if x1 <= x0 {
        return;
    }
    let done = x0 + (x1 - x0) * g.fraction.clamp(0.0, 1.0);
    let painter = pass.painter;
    painter.rect_filled(
        Rect::from_min_max(Pos2::new(x0, body.top()), Pos2::new(done, body.bottom())),
        CornerRadius::same(4),
        Color32::from_white_alpha(40),
    );
    let foot = body.bottom() - 4.0;
    painter.rect_filled(
        Rect::from_min_max(Pos2::new(x0, foot), Pos2::new(x1, body.bottom())),
        0.0,
        Color32::from_black_alpha(110),
    );
    painter.rect_filled(
        Rect::from_min_max(Pos2::new(x0, foot), Pos2::new(done, body.bottom())),
        0.0,
        Color32::from_rgb(255, 210, 90),
    );
}

/// Drags in progress: a moved or trimmed clip follows the pointer (snapped); the
/// release seals the gesture into one undo step.
fn drag_ui(
    ui: &egui::Ui,
    state: &mut TimelineState,
    input: &TimelineInput,
    rect: Rect,
    pointer: Option<Pos2>,
    actions: &mut Vec<Action>,
) {
    let (project, tracks) = (input.project, &input.project.tracks);
    let released = ui.input(|i| i.pointer.any_released());
    if let (Some(drag), Some(p)) = (state.drag.clone(), pointer) {
        let secs = state.secs_of(rect, p.x);
        match drag {
            Drag::Move {
                primary,
                grab_offset_secs,
                ids,
                merge,
            } => {
                if let Some((track, clip)) = project.clip(primary) {
                    let len = clip.duration_secs();
                    let raw = (secs - grab_offset_secs).max(0.0);
                    // Snap whichever of its edges lands nearer something.
                    let s_start = state.snap(project, raw, input.playhead_secs, &ids);
                    let s_end = state.snap(project, raw + len, input.playhead_secs, &ids) - len;
                    let target = if (s_end - raw).abs() < (s_start - raw).abs() && state.snap {
                        s_end
                    } else {
                        s_start
                    };
                    let delta = target.max(0.0) - clip.start_secs;
                    if delta.abs() > 1e-6 {
                        actions.push(Action::Command(
                            Command::MoveClips {
                                ids: ids.clone(),
                                delta_secs: delta,
                            },
                            Some(merge),
                        ));
                    }
                    // One clip dragged over another track of its kind moves there.
                    if ids.len() == 1 {
                        let row = ((p.y - rect.top() - RULER_HEIGHT) / TRACK_HEIGHT).floor();
                        if row >= 0.0 && (row as usize) < tracks.len() {
                            let to = &tracks[row as usize];
                            if to.id != track.id && to.kind == track.kind {
                                actions.push(Action::Command(Command::MoveClipToTrack(primary, to.id), Some(merge)));
                            }
                        }
                    }
                }
                ui.ctx().set_cursor_icon(CursorIcon::Grabbing);
            }
            Drag::Trim { id, edge, merge } => {
                let target = state.snap(project, secs.max(0.0), input.playhead_secs, &[id]);
                if let Some((_, clip)) = project.clip(id) {
                    let current = match edge {
                        Edge::Start => clip.start_secs,
                        Edge::End => clip.end_secs,
                    };
                    if (target - current).abs() > 1e-6 {
                        actions.push(Action::Command(
                            Command::TrimClip { id, edge, secs: target },
                            Some(merge),
                        ));
                    }
                }
            }
            Drag::Scrub | Drag::Loop { .. } => {}
        }
    }
    if released && state.drag.is_some() {
        state.drag = None;
        actions.push(Action::Seal);
    }
}

/// The assignment strip: which condition drives each body part (and hands+face) at
/// every frame, in its clip's colour.
fn draw_strip(pass: &Pass, state: &TimelineState, input: &TimelineInput) {
    let (rect, clip_left, painter, visuals) = pass.parts();
    let (project, tracks) = (input.project, &input.project.tracks);
    let strip_top = rect.top() + RULER_HEIGHT + TRACK_HEIGHT * tracks.len() as f32 + 6.0;
    let names = ["legs", "spine", "head", "left arm", "right arm", "hands+face"];
    for (r, name) in names.iter().enumerate() {
        let y = strip_top + r as f32 * STRIP_ROW_HEIGHT;
        painter.text(
            Pos2::new(rect.left() + HEADER_WIDTH - 6.0, y + STRIP_ROW_HEIGHT / 2.0),
            Align2::RIGHT_CENTER,
            *name,
            FontId::proportional(9.5),
            visuals.weak_text_color(),
        );
    }
    if let Some((assignment, clip_ids)) = input.assignment {
        let kind_of = |id: ClipId| project.clip(id).map(|(t, _)| t.kind).unwrap_or(TrackKind::Text);
        let owner_color = |o: Owner| match o {
            Owner::Condition(i) => clip_ids
                .get(i)
                .map(|&id| clip_color(id, kind_of(id)))
                .unwrap_or(Color32::GRAY),
            Owner::Unconditional => Color32::from_gray(70),
        };
        let frames = assignment.body.len();
        for r in 0..names.len() {
            let y = strip_top + r as f32 * STRIP_ROW_HEIGHT;
            let owner_at = |f: usize| {
                if r < BODY_PARTS.len() {
                    assignment.body[f][r]
                } else {
                    assignment.details.get(f).copied().unwrap_or(Owner::Unconditional)
                }
            };
            let mut f = 0;
            while f < frames {
                let o = owner_at(f);
                let mut g = f + 1;
                while g < frames && owner_at(g) == o {
                    g += 1;
                }
                let xa = state.x_of(rect, f as f32 / FEATURE_FPS).max(clip_left);
                let xb = state.x_of(rect, g as f32 / FEATURE_FPS).min(rect.right());
                if xb > xa {
                    painter.rect_filled(
                        Rect::from_min_max(Pos2::new(xa, y + 1.0), Pos2::new(xb, y + STRIP_ROW_HEIGHT - 1.0)),
                        0.0,
                        owner_color(o),
                    );
                }
                f = g;
            }
        }
    }
}

/// The playhead over everything.
fn draw_playhead(pass: &Pass, state: &TimelineState, playhead_secs: f32) {
    let (rect, clip_left, painter) = (pass.rect, pass.clip_left, pass.painter);
    let x = state.x_of(rect, playhead_secs);
    if x >= clip_left && x <= rect.right() {
        painter.line_segment(
            [Pos2::new(x, rect.top()), Pos2::new(x, rect.bottom())],
            Stroke::new(2.0, Color32::from_rgb(235, 70, 60)),
        );
        painter.add(egui::Shape::convex_polygon(
            vec![
                Pos2::new(x - 5.0, rect.top()),
                Pos2::new(x + 5.0, rect.top()),
                Pos2::new(x, rect.top() + 8.0),
            ],
            Color32::from_rgb(235, 70, 60),
            Stroke::NONE,
        ));
    }
}

#[allow(clippy::too_many_arguments)]
fn draw_waveform(
    painter: &egui::Painter,
    state: &TimelineState,
    rect: Rect,
    body: Rect,
    start_secs: f32,
    end_secs: f32,
    in_secs: f32,
    file: &std::path::Path,
    audio: &mut AudioCache,
) {
    let Ok(data) = audio.get(file) else {
        painter.text(
            body.left_bottom() + Vec2::new(5.0, -3.0),
            Align2::LEFT_BOTTOM,
            "file missing",
            FontId::proportional(10.0),
            Color32::from_rgb(255, 200, 200),
        );
        return;
    };
    let mid = body.center().y + 4.0;
    let half = (body.height() / 2.0 - 6.0).max(2.0);
    let x_from = body.left().max(state.x_of(rect, start_secs)) as i32;
    let x_to = body.right().min(state.x_of(rect, end_secs)) as i32;
    let env = &data.envelope;
    // One 1-point-wide bar per column of the clip (the loudest 10 ms under it), all in
    // one mesh: two triangles a column with no anti-aliasing fringe, where a stroked
    // line per column was a feathered strip of four, the most of the timeline's
    // triangles on a software rasteriser. The onset ticks go into the same mesh.
    let columns = (x_to - x_from).max(0) as usize;
    let mut mesh = egui::Mesh::default();
    mesh.reserve_vertices(4 * columns);
    mesh.reserve_triangles(2 * columns);
    let bar = Color32::from_white_alpha(110);
    for x in x_from..x_to {
        let t0 = state.secs_of(rect, x as f32) - start_secs + in_secs;
        let t1 = state.secs_of(rect, x as f32 + 1.0) - start_secs + in_secs;
        let (a, b) = (
            (t0 / super::playback::AudioData::ENVELOPE_SECS).max(0.0) as usize,
            ((t1 / super::playback::AudioData::ENVELOPE_SECS).ceil() as usize).max(1),
        );
        let peak = env
            .get(a..b.min(env.len()))
            .map(|s| s.iter().fold(0.0f32, |m, v| m.max(*v)))
            .unwrap_or(0.0);
        let h = (peak.sqrt() * half).max(0.5);
        let x = x as f32;
        mesh.add_colored_rect(
            Rect::from_min_max(Pos2::new(x, mid - h), Pos2::new(x + 1.0, mid + h)),
            bar,
        );
    }
    let tick = Color32::from_rgb(255, 240, 120);
    for &onset in &data.features.onsets_secs {
        let t = onset - in_secs + start_secs;
        if t < start_secs || t > end_secs {
            continue;
        }
        let x = state.x_of(rect, t).floor();
        if x >= body.left() && x < body.right() {
            mesh.add_colored_rect(
                Rect::from_min_max(
                    Pos2::new(x, body.bottom() - 6.0),
                    Pos2::new(x + 1.0, body.bottom() - 1.0),
                ),
                tick,
            );
        }
    }
    painter.add(egui::Shape::mesh(mesh));
}

fn draw_path_thumbnail(painter: &egui::Painter, body: Rect, points: &[[f32; 2]]) {
    if points.len() < 2 {
        return;
    }
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for p in points {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let size = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(0.5);
    let box_h = body.height() - 8.0;
    let origin = Pos2::new(body.right() - box_h - 4.0, body.top() + 4.0);
    if origin.x < body.left() + 4.0 {
        return;
    }
    // Top view, +Y (the walk's forward) up the box.
    let map = |p: &[f32; 2]| {
        Pos2::new(
            origin.x + (p[0] - lo[0]) / size * box_h,
            origin.y + box_h - (p[1] - lo[1]) / size * box_h,
        )
    };
    let line: Vec<Pos2> = points.iter().map(map).collect();
    painter.add(egui::Shape::line(line, Stroke::new(1.5, Color32::WHITE)));
}
