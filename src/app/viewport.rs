//! The 3D viewport panel: the take on a skinned character, the floor, the take's root
//! path, trajectory clips' paths (drawable and editable), onion-skin ghosts.
//!
//! # API (the editor calls it once per frame)
//!
//! ```text
//! // once, with eframe's CreationContext::wgpu_render_state:
//! let character = Character::default_human(&moco::resources::assets_dir())?;
//! let mut viewport = ViewportPanel::new(render_state, character)?;
//!
//! // every frame, inside the panel's area:
//! let paths: Vec<ViewportPath> = …;               // the trajectory clips' paths
//! let events = viewport.ui(ui, &ViewportInput { take, time_secs, paths: &paths, markers: &markers, face: None, forming: None });
//! for e in events {
//!     match e {
//!         ViewportEvent::PathDrawn { points, start_secs, end_secs } => …, // a new trajectory clip
//!         ViewportEvent::PathEdited { clip, points } => …,               // replace that clip's points
//!         ViewportEvent::CharacterChanged { name } => …,                  // status line
//!     }
//! }
//! ```
//!
//! `take` is the motion to show (None: the character stands at rest), posed at
//! `time_secs` (rotations slerped, root lerped between frames). Points are metres on the
//! floor (x, y), the scene file's trajectory format.
//!
//! # Controls
//!
//! Orbit: left-drag (right-drag in draw mode) · pan: middle-drag or shift+left-drag ·
//! zoom: scroll · F: frame all (and stop following) · L: follow the character · D: draw
//! mode. A new take (generated or loaded) is shown close and followed. In draw mode a
//! left-drag on the floor draws a path (smoothed, resampled every 25 cm) that becomes a
//! trajectory clip starting at the playhead and lasting its length at the chosen walk
//! speed; path handles can be dragged to edit a path.
//!
//! # How it draws
//!
//! egui's custom 3D pattern: the [`SceneRenderer`] lives in the egui renderer's
//! `callback_resources`; a paint callback's `prepare` renders the frame offscreen (own
//! colour + depth + MSAA targets, so it does not depend on the window's depth or MSAA
//! settings) when its picture changed, and its `paint` copies that image into egui's
//! pass with an opaque blit ([`ViewBlit`]), not through egui's blended image pipeline.
//!
//! Over 600 lines on purpose, one role: the viewport panel (its input, camera, drawing
//! tools and what it hands the renderer); the GPU side is in render/.

use std::path::Path;

use eframe::egui_wgpu;
use eframe::wgpu;
use egui::{Color32, PointerButton, Rect, Sense};
use glam::{Mat4, Vec2, Vec3};

use crate::body::character::{world_from_joint, Character};
use crate::body::{Skeleton, JOINT_COUNT};
use crate::motion::{Motion, EXPRESSION_COUNT};
use crate::project::ClipId;
use crate::render::blit::{PassFormat, ViewBlit};
use crate::render::camera::Camera;
use crate::render::scene::{FloorPath, Ghost, SceneFrame, SceneRenderer, MAX_GHOSTS};
use crate::render::stroke::{floor_path_from_stroke, path_length, PATH_SPACING_M};

/// A trajectory clip's path, as the viewport shows it.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewportPath {
    pub clip: ClipId,
    /// Metres on the floor.
    pub points: Vec<[f32; 2]>,
    /// Drawn brighter and with handles.
    pub selected: bool,
}

/// A waypoint, key or target drawn in the view, with how far the take is from it.
#[derive(Clone, Debug)]
pub struct ViewportMarker {
    pub clip: ClipId,
    /// World position (metres, Z up).
    pub position: [f32; 3],
    pub label: String,
    /// How far the take is from it at its time ("0.4 cm", "1.2°"), when there is a take.
    pub error: Option<String>,
    /// The playhead is on it.
    pub current: bool,
    pub color: Color32,
}

/// What the viewport shows this frame.
#[derive(Clone, Copy, Debug)]
pub struct ViewportInput<'a> {
    pub take: Option<&'a Motion>,
    /// The playhead, seconds from the take's first frame.
    pub time_secs: f32,
    pub paths: &'a [ViewportPath],
    pub markers: &'a [ViewportMarker],
    /// The take's face curves for the default human (None: a neutral face).
    pub face: Option<&'a crate::encode::face::FaceCurves>,
    /// `take` is a generation forming (steps done, of): the view is not re-framed on
    /// every step, and says so.
    pub forming: Option<(usize, usize)>,
}

/// What the user did in the viewport.
#[derive(Clone, Debug, PartialEq)]
pub enum ViewportEvent {
    /// A new path was drawn: make it a trajectory clip over `start_secs..end_secs`.
    PathDrawn {
        points: Vec<[f32; 2]>,
        start_secs: f32,
        end_secs: f32,
    },
    /// The user moved a point of `clip`'s path (sent when the drag ends).
    PathEdited { clip: ClipId, points: Vec<[f32; 2]> },
    /// The shown character changed (default human or an SMPL-X file).
    CharacterChanged { name: String },
    /// A waypoint or target was dragged across the floor to `xy` (sent when it ends).
    MarkerMoved { clip: ClipId, xy: [f32; 2] },
}

/// Errors creating the viewport.
#[derive(Debug, thiserror::Error)]
pub enum ViewportError {
    #[error("the GPU's uniform buffers are too small for 55 joint matrices ({0} bytes)")]
    Unsupported(u64),
}

/// Onion-skin settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GhostSettings {
    pub enabled: bool,
    /// Frames between ghosts.
    pub every_frames: usize,
    /// Ghosts on each side of the playhead.
    pub count_each_side: usize,
}

impl Default for GhostSettings {
    fn default() -> Self {
        GhostSettings {
            enabled: false,
            every_frames: 10,
            count_each_side: 3,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mode {
    View,
    Draw,
}

/// A path handle being dragged.
struct HandleDrag {
    clip: ClipId,
    index: usize,
    points: Vec<Vec2>,
}

/// The renderer, kept in egui_wgpu's callback resources.
struct ViewportResources {
    renderer: SceneRenderer,
    /// What the offscreen texture holds now: a frame that shows the same is not drawn
    /// again (an idle editor repaints its panels, not the 3D view).
    shown: Option<SceneFrame>,
    /// 3D frames rendered (not reused) so far.
    renders: usize,
    /// Copies the offscreen image into egui's pass.
    blit: ViewBlit,
}

/// The per-frame paint callback: renders `frame` into the viewport texture in `prepare`
/// (unless it shows what the texture holds), blits the texture in `paint`.
struct ViewportCallback {
    frame: SceneFrame,
    /// The texture is smaller than the view: filter it up.
    reduced: bool,
}

impl egui_wgpu::CallbackTrait for ViewportCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _screen: &egui_wgpu::ScreenDescriptor,
        encoder: &mut wgpu::CommandEncoder,
        resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        if let Some(r) = resources.get_mut::<ViewportResources>() {
            if r.shown.as_ref() != Some(&self.frame) {
                r.renderer.render(device, queue, encoder, &self.frame);
                r.shown = Some(self.frame.clone());
                r.renders += 1;
            }
        }
        Vec::new()
    }

    fn paint(
        &self,
        _info: egui::PaintCallbackInfo,
        pass: &mut wgpu::RenderPass<'static>,
        resources: &egui_wgpu::CallbackResources,
    ) {
        if let Some(r) = resources.get::<ViewportResources>() {
            r.blit.draw(pass, self.reduced);
        }
    }
}

/// Scale of the 3D view's pixels on a software adapter while the picture moves
/// (playing, dragging, a take forming): a quarter of the pixels to rasterise; sharp
/// again once still.
pub const SOFTWARE_MOVING_SCALE: f32 = 0.5;

/// A new take's close frame: the camera this far from the character, aimed at this
/// height (its chest, a little below the middle of a standing body, so feet and head
/// both show), which makes a standing character about half the view's height.
const CLOSE_DISTANCE_M: f32 = 4.5;
const CLOSE_TARGET_HEIGHT_M: f32 = 0.9;
/// Height of a standing character, for how large it shows.
const CHARACTER_HEIGHT_M: f32 = 1.75;
/// The close frame backs off to show drawn paths at most until the character is this
/// fraction of the view's height.
pub const CLOSE_MIN_HEIGHT_FRACTION: f32 = 0.3;

/// Default walking speed that turns a drawn path's length into a clip duration.
const DEFAULT_WALK_SPEED_MPS: f32 = 1.2;
/// Pointer distance (points) within which a handle is grabbed.
const HANDLE_GRAB_PX: f32 = 10.0;

/// The viewport panel's state (camera, modes, the path being drawn or edited).
pub struct ViewportPanel {
    render_state: egui_wgpu::RenderState,
    default_character: Character,
    character_name: String,
    /// The shown character's skeleton and its standing pelvis height relative to ours
    /// (takes are grounded for our skeleton; an SMPL-X body's legs differ a little).
    skeleton: Skeleton,
    pelvis_lift_m: f32,
    has_expressions: bool,
    camera: Camera,
    follow: bool,
    mode: Mode,
    ghosts: GhostSettings,
    show_root_path: bool,
    walk_speed_mps: f32,
    stroke_px: Vec<Vec2>,
    handle_drag: Option<HandleDrag>,
    /// A marker being dragged over the floor: its clip and where it is now.
    marker_drag: Option<(ClipId, Vec2)>,
    message: Option<String>,
    framed_once: bool,
    /// Set by [`Self::close_up`]: the distance kept whenever a take is framed.
    close_up_m: Option<f32>,
    /// The take the camera last framed (its address): a new take is framed close once
    /// and followed, so a generated walk is seen large without touching the camera.
    framed_take: Option<usize>,
    last_rect: Option<Rect>,
    /// Whether the face shapes play (off: the face muted, neutral).
    pub face_shown: bool,
    /// The close-up face camera, following the head.
    pub face_cam: bool,
    face_cam_was: bool,
    /// The adapter rasterises on the CPU (lavapipe, llvmpipe).
    software: bool,
    /// The playhead last frame, to tell a playing (moving) picture from a still one.
    last_time_secs: Option<f32>,
    /// Whether the last frame was drawn at reduced resolution.
    reduced: bool,
    /// The next frame is drawn sharp even if its picture moves ([`Self::hold_sharp`]).
    sharp_next: bool,
}

impl ViewportPanel {
    /// Creates the panel and its GPU resources.
    pub fn new(render_state: &egui_wgpu::RenderState, character: Character) -> Result<ViewportPanel, ViewportError> {
        let limit = render_state.device.limits().max_uniform_buffer_binding_size;
        if limit < JOINT_COUNT as u64 * 64 + 16 {
            return Err(ViewportError::Unsupported(limit));
        }
        // 4× MSAA on GPUs; software rasterisers (lavapipe, llvmpipe) would spend ~25 ms a
        // frame more at 1280×800 on it (`moco bench viewport`).
        let cpu = render_state.adapter.get_info().device_type == wgpu::DeviceType::Cpu;
        // Skinning stays in the shader on software adapters too: the renderer's CPU path
        // (`SceneRenderer::set_cpu_skinning`) measured no gain there (`moco bench editor`,
        // playing: 30.2 ms CPU a frame in the shader vs 30.7 on the CPU, load 9-11).
        let renderer = SceneRenderer::new(&render_state.device, &character, if cpu { 1 } else { 4 });
        let mut egui_renderer = render_state.renderer.write();
        let options = *egui_renderer.options();
        let blit = ViewBlit::new(
            &render_state.device,
            PassFormat {
                color: render_state.target_format,
                sample_count: options.msaa_samples,
                depth: options.depth_stencil_format,
            },
        );
        egui_renderer.callback_resources.insert(ViewportResources {
            renderer,
            shown: None,
            renders: 0,
            blit,
        });
        drop(egui_renderer);
        let mut panel = ViewportPanel {
            render_state: render_state.clone(),
            character_name: character.name.clone(),
            skeleton: character.skeleton.clone(),
            pelvis_lift_m: 0.0,
            has_expressions: character.expressions.is_some(),
            default_character: character,
            camera: Camera::default(),
            follow: false,
            mode: Mode::View,
            ghosts: GhostSettings::default(),
            show_root_path: true,
            walk_speed_mps: DEFAULT_WALK_SPEED_MPS,
            stroke_px: Vec::new(),
            handle_drag: None,
            marker_drag: None,
            message: None,
            framed_once: false,
            close_up_m: None,
            framed_take: None,
            last_rect: None,
            face_shown: true,
            face_cam: false,
            face_cam_was: false,
            software: cpu,
            last_time_secs: None,
            reduced: false,
            sharp_next: false,
        };
        panel.pelvis_lift_m = panel.skeleton.rest_pelvis_height() - Skeleton::rest().rest_pelvis_height();
        Ok(panel)
    }

    /// The shown character's name.
    pub fn character_name(&self) -> &str {
        &self.character_name
    }

    /// The last error shown to the user (a broken SMPL-X file), if any.
    pub fn message(&self) -> Option<&str> {
        self.message.as_deref()
    }

    /// The camera (for saving views or tests).
    pub fn camera_mut(&mut self) -> &mut Camera {
        &mut self.camera
    }

    /// The camera as last drawn.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Where the 3D view was last drawn (screen points); camera pixels are relative to
    /// its top-left corner.
    pub fn view_rect(&self) -> Option<Rect> {
        self.last_rect
    }

    /// Whether the last frame drew the 3D view at reduced resolution (a software
    /// adapter while the picture moves).
    pub fn reduced(&self) -> bool {
        self.reduced
    }

    /// The next frame draws the 3D view at full resolution whatever moves (a screenshot
    /// is taken of it: reduced resolution is never what a screenshot shows).
    pub fn hold_sharp(&mut self) {
        self.sharp_next = true;
    }

    /// Whether the adapter rasterises on the CPU (the view then drops resolution while
    /// its picture moves).
    pub fn software(&self) -> bool {
        self.software
    }

    /// The character's triangles: its full mesh and the coarser one of a moving
    /// picture at reduced resolution.
    pub fn triangle_counts(&self) -> [u32; 2] {
        self.render_state
            .renderer
            .read()
            .callback_resources
            .get::<ViewportResources>()
            .map_or([0; 2], |r| r.renderer.triangle_counts())
    }

    /// Whether the character is skinned on the CPU.
    pub fn cpu_skinning(&self) -> bool {
        self.render_state
            .renderer
            .read()
            .callback_resources
            .get::<ViewportResources>()
            .is_some_and(|r| r.renderer.cpu_skinning())
    }

    /// How many frames the 3D view was rendered in (a frame showing the same as the last
    /// reuses its texture).
    pub fn renders(&self) -> usize {
        self.render_state
            .renderer
            .read()
            .callback_resources
            .get::<ViewportResources>()
            .map_or(0, |r| r.renders)
    }

    /// Whether draw mode is on.
    pub fn drawing(&self) -> bool {
        self.mode == Mode::Draw
    }

    /// Onion-skin settings.
    /// The camera follows the character from `distance_m`, looking at its chest
    /// (`moco edit --close-up`, for screenshots of one moment of a long take).
    pub fn close_up(&mut self, distance_m: f32) {
        self.follow = true;
        self.close_up_m = Some(distance_m);
    }

    pub fn ghosts_mut(&mut self) -> &mut GhostSettings {
        &mut self.ghosts
    }

    /// Shows `character` from now on.
    pub fn set_character(&mut self, character: &Character) {
        if let Some(r) = self
            .render_state
            .renderer
            .write()
            .callback_resources
            .get_mut::<ViewportResources>()
        {
            r.renderer.set_character(&self.render_state.device, character);
            r.shown = None;
        }
        self.character_name = character.name.clone();
        self.skeleton = character.skeleton.clone();
        self.pelvis_lift_m = self.skeleton.rest_pelvis_height() - Skeleton::rest().rest_pelvis_height();
        self.has_expressions = character.expressions.is_some();
    }

    /// Loads a user's SMPL-X model and shows it; on failure the current character stays
    /// and the error is shown in the panel (and returned).
    pub fn load_smplx(&mut self, path: &Path) -> Result<String, String> {
        match Character::from_smplx_npz(path) {
            Ok(c) => {
                self.set_character(&c);
                self.message = None;
                Ok(c.name)
            }
            Err(e) => {
                let m = format!("{e} — keeping {}", self.character_name);
                self.message = Some(m.clone());
                Err(m)
            }
        }
    }

    /// Draws the toolbar and the 3D view; returns what the user did.
    pub fn ui(&mut self, ui: &mut egui::Ui, input: &ViewportInput) -> Vec<ViewportEvent> {
        let mut events = Vec::new();
        self.toolbar_ui(ui, input, &mut events);
        let size = ui.available_size().max(egui::vec2(64.0, 64.0));
        let (rect, response) = ui.allocate_exact_size(size, Sense::click_and_drag());
        self.last_rect = Some(rect);
        let view_size = Vec2::new(rect.width(), rect.height());
        let to_view = |p: egui::Pos2| Vec2::new(p.x - rect.min.x, p.y - rect.min.y);

        // The pose at the playhead, which the camera may follow.
        let world = input
            .take
            .filter(|m| m.frame_count() > 0)
            .map(|m| self.world_at(m, input.time_secs));
        self.aim_camera(input, world.as_ref(), view_size);
        self.keys_ui(ui, &response, input, view_size);

        // Pointer: handles first, then drawing, orbit and pan.
        let shift = ui.input(|i| i.modifiers.shift);
        let pointer = response.interact_pointer_pos().or(response.hover_pos()).map(to_view);
        if response.drag_started_by(PointerButton::Primary) && !shift {
            if let Some(at) = pointer {
                self.grab(input, at, view_size);
            }
        }
        if self.marker_drag.is_some() {
            self.drag_marker(&response, pointer, view_size, &mut events);
        } else if self.handle_drag.is_some() {
            self.drag_handle(&response, pointer, view_size, &mut events);
        } else if !self.stroke_px.is_empty() {
            self.drag_stroke(&response, input, pointer, view_size, &mut events);
        } else {
            self.orbit_or_pan(&response, shift, view_size);
        }

        self.paint_view_ui(ui, rect, &response, input, world, pointer);
        events
    }

    /// Where the camera looks this frame: a new take framed (close and followed), the
    /// face camera on the head, or the followed pelvis.
    fn aim_camera(&mut self, input: &ViewportInput, world: Option<&[Mat4; JOINT_COUNT]>, view_size: Vec2) {
        let pelvis = world.map(|w| w[0].w_axis.truncate());
        let take_id = input.take.map(|m| m as *const Motion as usize);
        // A forming take is a new motion every step, and its early steps wander far: the
        // camera stays as it was until the take is done (F frames it by hand).
        let new_take = take_id.is_some() && take_id != self.framed_take && input.forming.is_none();
        if !self.framed_once || new_take {
            match pelvis.filter(|_| new_take) {
                // A whole take framed is a few dozen pixels of character on a long walk:
                // a new take is shown close and followed, F still frames it all.
                Some(p) => self.frame_close(input, p, view_size),
                None => self.frame_all(input, view_size),
            }
            self.framed_once = true;
            self.framed_take = take_id;
            if let Some(d) = self.close_up_m {
                self.camera.distance_m = d;
                self.camera.target.z = 1.1;
            }
            // A new take re-aims the face camera too.
            self.face_cam_was = false;
        }
        if self.face_cam {
            self.aim_face_cam(world);
        }
        self.face_cam_was = self.face_cam;
        if self.follow && !self.face_cam {
            if let Some(p) = pelvis {
                self.camera.target.x = p.x;
                self.camera.target.y = p.y;
            }
        }
    }

    /// The face camera in front of the head of `world` (None: the rest pose), keeping
    /// the user's zoom once it is on.
    fn aim_face_cam(&mut self, world: Option<&[Mat4; JOINT_COUNT]>) {
        let w = world
            .copied()
            .unwrap_or_else(|| crate::render::morph::rest_standing(&self.default_character).0);
        let head = w[crate::body::skeleton::joint::HEAD];
        let target = head.w_axis.truncate();
        // In front of the face wherever the head turns (the head's −Y); zoom kept.
        let f = head.transform_vector3(-Vec3::Y).normalize_or(-Vec3::Y);
        let distance = self.camera.distance_m;
        self.camera = Camera::face_close_up(target, f.x.atan2(-f.y));
        self.camera.pitch_rad = f.z.clamp(-0.6, 0.6).asin() + 0.06;
        if self.face_cam_was {
            self.camera.distance_m = distance;
        }
    }

    /// Keys (F, L, D), when the pointer is over the view and no text field has focus,
    /// and the scroll wheel's zoom.
    fn keys_ui(&mut self, ui: &egui::Ui, response: &egui::Response, input: &ViewportInput, view_size: Vec2) {
        let keys_free = response.hovered() && ui.ctx().memory(|m| m.focused().is_none());
        if keys_free {
            let (f, l, d) = ui.input(|i| {
                (
                    i.key_pressed(egui::Key::F),
                    i.key_pressed(egui::Key::L),
                    i.key_pressed(egui::Key::D),
                )
            });
            if f {
                self.frame_all_ui(input, view_size);
            }
            if l {
                self.follow = !self.follow;
            }
            if d {
                self.mode = if self.mode == Mode::Draw {
                    Mode::View
                } else {
                    Mode::Draw
                };
            }
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                self.camera.zoom(scroll / 50.0);
            }
        }
    }

    /// A left-drag starting at `at` grabs a marker, else a path handle, else (in draw
    /// mode) starts a stroke.
    fn grab(&mut self, input: &ViewportInput, at: Vec2, view_size: Vec2) {
        let handles_shown = |p: &ViewportPath| self.mode == Mode::Draw || p.selected;
        if let Some(m) = self.marker_under(input.markers, at, view_size) {
            self.marker_drag = Some((m.clip, Vec2::new(m.position[0], m.position[1])));
        } else if let Some((clip, index, points)) = self.handle_under(input.paths, at, view_size, &handles_shown) {
            self.handle_drag = Some(HandleDrag { clip, index, points });
        } else if self.mode == Mode::Draw {
            self.stroke_px = vec![at];
        }
    }

    /// The dragged marker follows the pointer over the floor; sent when the drag ends.
    fn drag_marker(
        &mut self,
        response: &egui::Response,
        pointer: Option<Vec2>,
        view_size: Vec2,
        events: &mut Vec<ViewportEvent>,
    ) {
        let Some((clip, xy)) = &mut self.marker_drag else {
            return;
        };
        if let Some(q) = pointer.and_then(|p| self.camera.pick_floor(p, view_size)) {
            *xy = q;
        }
        if response.drag_stopped() || !response.dragged() {
            events.push(ViewportEvent::MarkerMoved {
                clip: *clip,
                xy: xy.to_array(),
            });
            self.marker_drag = None;
        }
    }

    /// The dragged path handle follows the pointer over the floor; the path is sent when
    /// the drag ends.
    fn drag_handle(
        &mut self,
        response: &egui::Response,
        pointer: Option<Vec2>,
        view_size: Vec2,
        events: &mut Vec<ViewportEvent>,
    ) {
        let Some(drag) = &mut self.handle_drag else {
            return;
        };
        if let Some(q) = pointer.and_then(|p| self.camera.pick_floor(p, view_size)) {
            drag.points[drag.index] = q;
        }
        if response.drag_stopped() || !response.dragged() {
            if let Some(d) = self.handle_drag.take() {
                events.push(ViewportEvent::PathEdited {
                    clip: d.clip,
                    points: d.points.iter().map(|p| p.to_array()).collect(),
                });
            }
        }
    }

    /// The stroke being drawn grows with the pointer; when the drag ends it becomes a
    /// floor path lasting its length at the walk speed, from the playhead.
    fn drag_stroke(
        &mut self,
        response: &egui::Response,
        input: &ViewportInput,
        pointer: Option<Vec2>,
        view_size: Vec2,
        events: &mut Vec<ViewportEvent>,
    ) {
        if let Some(p) = pointer {
            if self.stroke_px.last().is_none_or(|l| l.distance(p) >= 2.0) {
                self.stroke_px.push(p);
            }
        }
        if response.drag_stopped() || !response.dragged() {
            let path = floor_path_from_stroke(&self.camera, &self.stroke_px, view_size, PATH_SPACING_M);
            self.stroke_px.clear();
            if path.len() >= 2 {
                let start = input.time_secs.max(0.0);
                let secs = (path_length(&path) / self.walk_speed_mps.max(0.1)).max(0.5);
                events.push(ViewportEvent::PathDrawn {
                    points: path.iter().map(|p| p.to_array()).collect(),
                    start_secs: start,
                    end_secs: start + secs,
                });
            }
        }
    }

    /// A drag that grabbed nothing: pan (middle, or shift+left) or orbit.
    fn orbit_or_pan(&mut self, response: &egui::Response, shift: bool, view_size: Vec2) {
        let delta = Vec2::new(response.drag_delta().x, response.drag_delta().y);
        let orbit_button = if self.mode == Mode::Draw {
            PointerButton::Secondary
        } else {
            PointerButton::Primary
        };
        if response.dragged_by(PointerButton::Middle) || (response.dragged_by(PointerButton::Primary) && shift) {
            self.camera.pan(delta, view_size.y);
        } else if response.dragged_by(orbit_button) || response.dragged_by(PointerButton::Secondary) {
            self.camera.orbit(delta);
        }
    }

    /// Hands the renderer this frame's picture (at reduced resolution while it moves on a
    /// software adapter) and draws the text over it.
    fn paint_view_ui(
        &mut self,
        ui: &egui::Ui,
        rect: Rect,
        response: &egui::Response,
        input: &ViewportInput,
        world: Option<[Mat4; JOINT_COUNT]>,
        pointer: Option<Vec2>,
    ) {
        let view_size = Vec2::new(rect.width(), rect.height());
        // Size the offscreen target to the view in physical pixels, (re)register it. A
        // software rasteriser draws a moving picture at reduced resolution, a still
        // one sharp: the frame after the last moving one asks for a repaint to sharpen.
        let moving = response.dragged() || input.forming.is_some() || self.last_time_secs != Some(input.time_secs);
        self.last_time_secs = Some(input.time_secs);
        let sharp = std::mem::take(&mut self.sharp_next);
        let scale = if self.software && moving && !sharp {
            SOFTWARE_MOVING_SCALE
        } else {
            1.0
        };
        self.reduced = scale < 1.0;
        if self.reduced {
            // Nothing else may come to draw the still picture sharp.
            ui.ctx().request_repaint_after(std::time::Duration::from_millis(150));
        }
        let ppp = ui.ctx().pixels_per_point() * scale;
        let px = [
            (rect.width() * ppp).round().max(1.0) as u32,
            (rect.height() * ppp).round().max(1.0) as u32,
        ];
        self.ensure_texture(px);
        let mut frame = self.scene_frame(input, world, pointer, view_size);
        // A picture drawn at reduced resolution takes the coarser mesh (its cells are about
        // a pixel there): a third of the triangles to set up, though the bench shows no
        // gain in frame time against egui's own pass (docs/benchmarks/editor.json).
        frame.coarse = self.reduced;
        let painter = ui.painter_at(rect);
        painter.add(egui_wgpu::Callback::new_paint_callback(
            rect,
            ViewportCallback {
                frame,
                reduced: self.reduced,
            },
        ));
        self.overlay_ui(&painter, rect, input);
    }

    fn toolbar_ui(&mut self, ui: &mut egui::Ui, input: &ViewportInput, events: &mut Vec<ViewportEvent>) {
        ui.horizontal_wrapped(|ui| {
            ui.selectable_value(&mut self.mode, Mode::View, "View")
                .on_hover_text("Orbit with the left button (D)");
            ui.selectable_value(&mut self.mode, Mode::Draw, "Draw path")
                .on_hover_text("Drag on the floor to draw a walk path (D)");
            if self.mode == Mode::Draw {
                let l = ui.label("at");
                ui.add(
                    egui::DragValue::new(&mut self.walk_speed_mps)
                        .range(0.2..=4.0)
                        .speed(0.01)
                        .suffix(" m/s"),
                )
                .labelled_by(l.id)
                .on_hover_text("A drawn path lasts its length at this speed, from the playhead");
            }
            ui.separator();
            ui.toggle_value(&mut self.follow, "Follow")
                .on_hover_text("Keep the character in view (L)");
            if ui
                .button("Frame")
                .on_hover_text("Frame the take and paths (F)")
                .clicked()
            {
                let size = ui.available_size();
                self.frame_all_ui(input, Vec2::new(size.x.max(1.0), size.y.max(1.0)));
            }
            ui.toggle_value(&mut self.show_root_path, "Root path");
            ui.toggle_value(&mut self.face_cam, "Face cam")
                .on_hover_text("Close-up of the face, following the head");
            ui.toggle_value(&mut self.face_shown, "Face")
                .on_hover_text("The face shapes (mouth with the speech, blinks); off: the face muted, neutral");
            ui.separator();
            ui.checkbox(&mut self.ghosts.enabled, "Ghosts");
            if self.ghosts.enabled {
                let l = ui.label("every");
                ui.add(
                    egui::DragValue::new(&mut self.ghosts.every_frames)
                        .range(1..=120)
                        .suffix(" fr"),
                )
                .labelled_by(l.id);
                let l = ui.label("count");
                ui.add(egui::DragValue::new(&mut self.ghosts.count_each_side).range(1..=MAX_GHOSTS / 2))
                    .labelled_by(l.id);
            }
            ui.separator();
            let mut pick_default = false;
            let mut pick_file = false;
            egui::ComboBox::from_label("Character")
                .selected_text(self.character_name.clone())
                .show_ui(ui, |ui| {
                    pick_default |= ui
                        .selectable_label(false, self.default_character.name.clone())
                        .clicked();
                    pick_file |= ui.selectable_label(false, "SMPL-X model (.npz)…").clicked();
                });
            if pick_default {
                let c = self.default_character.clone();
                self.set_character(&c);
                self.message = None;
                events.push(ViewportEvent::CharacterChanged { name: c.name });
            }
            if pick_file {
                if let Some(path) = rfd::FileDialog::new()
                    .set_title("SMPL-X model (SMPLX_NEUTRAL.npz, _MALE, _FEMALE)")
                    .add_filter("SMPL-X model", &["npz"])
                    .pick_file()
                {
                    if let Ok(name) = self.load_smplx(&path) {
                        events.push(ViewportEvent::CharacterChanged { name });
                    }
                }
            }
        });
        if let Some(m) = &self.message {
            let mut dismiss = false;
            ui.horizontal(|ui| {
                ui.colored_label(ui.visuals().error_fg_color, m);
                dismiss = ui.small_button("Dismiss").clicked();
            });
            if dismiss {
                self.message = None;
            }
        }
    }

    /// `world_from_joint` of the take at `secs` on the shown character's skeleton.
    fn world_at(&self, motion: &Motion, secs: f32) -> [Mat4; JOINT_COUNT] {
        let mut pose = super::preview::pose_at(motion, &self.skeleton, secs);
        for p in pose.positions.iter_mut() {
            p.z += self.pelvis_lift_m;
        }
        world_from_joint(&pose)
    }

    fn frame_index(motion: &Motion, secs: f32) -> usize {
        ((secs * motion.fps).round().max(0.0) as usize).min(motion.frame_count().saturating_sub(1))
    }

    /// The user's "Frame" (F): the whole take and paths, and no following, which would
    /// pull the view back onto the character next frame.
    fn frame_all_ui(&mut self, input: &ViewportInput, view_size: Vec2) {
        self.follow = false;
        self.frame_all(input, view_size);
    }

    /// A close frame of the character at `pelvis`, followed from now on: near enough
    /// that it is about half the view's height, drawn paths around it in view as far as
    /// the character stays at least [`CLOSE_MIN_HEIGHT_FRACTION`] of the view's height.
    fn frame_close(&mut self, input: &ViewportInput, pelvis: Vec3, view_size: Vec2) {
        let aspect = view_size.x / view_size.y.max(1.0);
        let half_v = 0.5 * self.camera.fov_y_rad;
        let half = half_v.min((half_v.tan() * aspect.max(1e-3)).atan());
        let farthest = CHARACTER_HEIGHT_M / (2.0 * half_v.tan() * CLOSE_MIN_HEIGHT_FRACTION);
        let path_reach = input
            .paths
            .iter()
            .flat_map(|p| &p.points)
            .map(|q| Vec2::from(*q).distance(pelvis.truncate()))
            .fold(0.0f32, f32::max);
        self.camera.target = Vec3::new(pelvis.x, pelvis.y, CLOSE_TARGET_HEIGHT_M);
        self.camera.distance_m =
            (path_reach / half.sin() * 1.05).clamp(CLOSE_DISTANCE_M, farthest.max(CLOSE_DISTANCE_M));
        self.follow = true;
    }

    fn frame_all(&mut self, input: &ViewportInput, view_size: Vec2) {
        let mut lo = Vec3::new(-0.9, -0.4, 0.0);
        let mut hi = Vec3::new(0.9, 0.4, 1.8);
        if let Some(m) = input.take {
            if let Some(first) = m.root_translation.first() {
                lo = Vec3::new(first.x - 0.5, first.y - 0.5, 0.0);
                hi = Vec3::new(first.x + 0.5, first.y + 0.5, 1.8);
            }
            for t in &m.root_translation {
                lo = lo.min(Vec3::new(t.x - 0.5, t.y - 0.5, 0.0));
                hi = hi.max(Vec3::new(t.x + 0.5, t.y + 0.5, 1.8));
            }
        }
        for p in input.paths.iter().flat_map(|p| &p.points) {
            lo = lo.min(Vec3::new(p[0], p[1], 0.0));
            hi = hi.max(Vec3::new(p[0], p[1], 0.0));
        }
        self.camera.frame_bounds(lo, hi, view_size.x / view_size.y.max(1.0));
    }

    /// The marker nearest the pointer, if close.
    fn marker_under<'m>(&self, markers: &'m [ViewportMarker], at: Vec2, view_size: Vec2) -> Option<&'m ViewportMarker> {
        markers
            .iter()
            .filter_map(|m| {
                let s = self.camera.project(Vec3::from(m.position), view_size)?;
                let d = s.distance(at);
                (d <= HANDLE_GRAB_PX).then_some((d, m))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, m)| m)
    }

    /// The handle (clip, point index, the path's points) nearest the pointer, if close.
    fn handle_under(
        &self,
        paths: &[ViewportPath],
        at: Vec2,
        view_size: Vec2,
        shown: &dyn Fn(&ViewportPath) -> bool,
    ) -> Option<(ClipId, usize, Vec<Vec2>)> {
        let mut best: Option<(f32, ClipId, usize, Vec<Vec2>)> = None;
        for p in paths.iter().filter(|p| shown(p)) {
            for (k, q) in p.points.iter().enumerate() {
                let Some(s) = self.camera.project(Vec3::new(q[0], q[1], 0.0), view_size) else {
                    continue;
                };
                let d = s.distance(at);
                if d <= HANDLE_GRAB_PX && best.as_ref().is_none_or(|b| d < b.0) {
                    best = Some((d, p.clip, k, p.points.iter().map(|q| Vec2::from(*q)).collect()));
                }
            }
        }
        best.map(|(_, c, k, pts)| (c, k, pts))
    }

    fn ensure_texture(&mut self, px: [u32; 2]) {
        let device = &self.render_state.device;
        let mut egui_renderer = self.render_state.renderer.write();
        let Some(res) = egui_renderer.callback_resources.get_mut::<ViewportResources>() else {
            return;
        };
        if res.renderer.ensure_size(device, px) {
            res.shown = None;
            if let Some(view) = res.renderer.output_view() {
                res.blit.set_image(device, view);
            }
        }
    }

    fn scene_frame(
        &self,
        input: &ViewportInput,
        world: Option<[Mat4; JOINT_COUNT]>,
        pointer: Option<Vec2>,
        view_size: Vec2,
    ) -> SceneFrame {
        let mut frame = SceneFrame::new(self.camera);
        frame.pose = world;
        if let Some(m) = input.take.filter(|m| m.frame_count() > 0) {
            let f = Self::frame_index(m, input.time_secs);
            if let Some(c) = input.face.filter(|_| self.face_shown) {
                frame.face_weights = c.frame((input.time_secs * c.fps).round().max(0.0) as usize).to_vec();
            }
            if self.has_expressions && self.face_shown && m.expressions.len() >= (f + 1) * EXPRESSION_COUNT {
                frame.expressions = m.expressions[f * EXPRESSION_COUNT..(f + 1) * EXPRESSION_COUNT].to_vec();
            }
            if self.ghosts.enabled {
                let step = self.ghosts.every_frames.max(1);
                for k in 1..=self.ghosts.count_each_side.min(MAX_GHOSTS / 2) {
                    let opacity = 0.32 * (1.0 - k as f32 / (self.ghosts.count_each_side + 1) as f32) + 0.06;
                    for g in [f.checked_sub(k * step), Some(f + k * step)].into_iter().flatten() {
                        if g < m.frame_count() {
                            frame.ghosts.push(Ghost {
                                world_from_joint: self.world_at(m, g as f32 / m.fps),
                                opacity,
                            });
                        }
                    }
                }
            }
            if self.show_root_path {
                let step = (m.frame_count() / 2000).max(1);
                frame.paths.push(FloorPath {
                    points: m.root_translation.iter().step_by(step).map(|t| t.truncate()).collect(),
                    color: [0.95, 0.72, 0.2, 0.85],
                    width_m: 0.025,
                    handles: false,
                    highlighted_handle: None,
                });
            }
        }
        let hover_handle = pointer.and_then(|at| {
            self.handle_under(input.paths, at, view_size, &|p| self.mode == Mode::Draw || p.selected)
                .map(|(c, k, _)| (c, k))
        });
        for p in input.paths {
            let (points, highlighted) = match &self.handle_drag {
                Some(d) if d.clip == p.clip => (d.points.clone(), Some(d.index)),
                _ => (
                    p.points.iter().map(|q| Vec2::from(*q)).collect(),
                    hover_handle.filter(|(c, _)| *c == p.clip).map(|(_, k)| k),
                ),
            };
            frame.paths.push(FloorPath {
                points,
                color: if p.selected {
                    [0.35, 0.75, 1.0, 0.95]
                } else {
                    [0.25, 0.5, 0.8, 0.75]
                },
                width_m: if p.selected { 0.05 } else { 0.035 },
                handles: self.mode == Mode::Draw || p.selected,
                highlighted_handle: highlighted,
            });
        }
        if self.stroke_px.len() >= 2 {
            let preview: Vec<Vec2> = self
                .stroke_px
                .iter()
                .filter_map(|p| self.camera.pick_floor(*p, view_size))
                .collect();
            frame.paths.push(FloorPath {
                points: preview,
                color: [1.0, 1.0, 1.0, 0.9],
                width_m: 0.03,
                handles: false,
                highlighted_handle: None,
            });
        }
        frame
    }

    /// Text over the view: the mode hint.
    fn overlay_ui(&self, painter: &egui::Painter, rect: Rect, input: &ViewportInput) {
        // Constraints: a ring on the spot, a line down to the floor, the name and the
        // take's error there.
        let size = Vec2::new(rect.width(), rect.height());
        for m in input.markers {
            let mut at = Vec3::from(m.position);
            if let Some((clip, xy)) = self.marker_drag {
                if clip == m.clip {
                    at = Vec3::new(xy.x, xy.y, at.z);
                }
            }
            let (Some(p), Some(floor)) = (
                self.camera.project(at, size),
                self.camera.project(Vec3::new(at.x, at.y, 0.0), size),
            ) else {
                continue;
            };
            let (p, floor) = (rect.min + egui::vec2(p.x, p.y), rect.min + egui::vec2(floor.x, floor.y));
            let stroke = egui::Stroke::new(if m.current { 2.5 } else { 1.5 }, m.color);
            if (p - floor).length() > 2.0 {
                painter.line_segment([floor, p], egui::Stroke::new(1.0, m.color.gamma_multiply(0.6)));
            }
            painter.circle_stroke(p, if m.current { 8.0 } else { 6.0 }, stroke);
            let text = match &m.error {
                Some(e) => format!("{} · {e}", m.label),
                None => m.label.clone(),
            };
            painter.text(
                p + egui::vec2(10.0, -10.0),
                egui::Align2::LEFT_BOTTOM,
                text,
                egui::FontId::proportional(12.0),
                if m.current {
                    Color32::WHITE
                } else {
                    Color32::from_gray(200)
                },
            );
        }
        let forming = input
            .forming
            .map(|(step, total)| format!("Generating: the take forming, step {step} of {total}"));
        let hint = match (self.mode, input.take.is_some(), &forming) {
            (Mode::Draw, _, _) => "Draw: drag on the floor · right-drag orbits · drag a handle to edit",
            (Mode::View, _, Some(f)) => f.as_str(),
            (Mode::View, false, None) => "No take yet: generate one, or draw a path (D)",
            (Mode::View, true, None) => "",
        };
        if !hint.is_empty() {
            painter.text(
                rect.left_bottom() + egui::vec2(8.0, -8.0),
                egui::Align2::LEFT_BOTTOM,
                hint,
                egui::FontId::proportional(13.0),
                Color32::from_gray(220),
            );
        }
    }
}
