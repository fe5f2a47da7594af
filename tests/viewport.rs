//! The 3D viewport rendered offscreen with wgpu (lavapipe on a machine without a GPU;
//! no window or Xvfb needed): the default human at rest and at three frames of a real
//! walk, ghosts and floor paths, and pointer strokes picked onto the floor.
//! The images go to `target/tmp/test-images/` (look at them there); with
//! `MOCO_UPDATE_DOCS=1` they refresh `docs/images/viewport_*.png` instead.

use std::path::{Path, PathBuf};

/// Where an image of this test goes (see the file's comment).
fn image_path(name: &str) -> String {
    let dir = if std::env::var_os("MOCO_UPDATE_DOCS").is_some() {
        PathBuf::from("docs/images")
    } else {
        Path::new(env!("CARGO_TARGET_TMPDIR")).join("test-images")
    };
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name).display().to_string()
}

use glam::{Mat4, Vec2, Vec3};
use moco::body::character::{world_from_joint, Character};
use moco::body::JOINT_COUNT;
use moco::motion::retarget::load_bvh_motion;
use moco::render::camera::Camera;
use moco::render::scene::{headless_device, FloorPath, Ghost, SceneFrame, SceneRenderer};
use moco::render::stroke::{floor_path_from_stroke, PATH_SPACING_M};

const SIZE: [u32; 2] = [960, 600];

fn size_v() -> Vec2 {
    Vec2::new(SIZE[0] as f32, SIZE[1] as f32)
}

/// Pixels where two renders differ (the character's silhouette when `b` omits it).
fn diff_mask(a: &image::RgbaImage, b: &image::RgbaImage) -> Vec<bool> {
    a.pixels()
        .zip(b.pixels())
        .map(|(p, q)| (0..3).map(|c| (p[c] as i32 - q[c] as i32).abs()).max().unwrap_or(0) > 6)
        .collect()
}

/// (pixel count, min corner, max corner) of a mask.
fn mask_box(mask: &[bool]) -> (usize, Vec2, Vec2) {
    let mut lo = Vec2::splat(f32::INFINITY);
    let mut hi = Vec2::splat(f32::NEG_INFINITY);
    let mut n = 0;
    for (i, &m) in mask.iter().enumerate() {
        if m {
            n += 1;
            let p = Vec2::new((i as u32 % SIZE[0]) as f32, (i as u32 / SIZE[0]) as f32);
            lo = lo.min(p);
            hi = hi.max(p);
        }
    }
    (n, lo, hi)
}

/// A camera looking at the character's pelvis from the front-left, 4 m away.
fn camera_at(pelvis: Vec3) -> Camera {
    Camera {
        target: Vec3::new(pelvis.x, pelvis.y, 0.85),
        ..Camera::default()
    }
}

fn rest_world(c: &Character) -> [Mat4; JOINT_COUNT] {
    let lift = Vec3::new(0.0, 0.0, c.skeleton.rest_pelvis_height());
    std::array::from_fn(|j| Mat4::from_translation(c.rest_joint_positions[j] + lift))
}

/// Checks one rendered pose against the CPU skinning of the same pose: the GPU
/// silhouette covers the projected CPU vertices' box, and the feet touch the floor.
fn check_pose(
    renderer: &mut SceneRenderer,
    device: &eframe::wgpu::Device,
    queue: &eframe::wgpu::Queue,
    c: &Character,
    world: [Mat4; JOINT_COUNT],
    out: &str,
) -> Vec<bool> {
    let pelvis = world[0].w_axis.truncate();
    let mut frame = SceneFrame::new(camera_at(pelvis));
    frame.pose = Some(world);
    let img = renderer.render_to_image(device, queue, &frame, SIZE).unwrap();
    img.save(out).unwrap();
    frame.show_character = false;
    let empty = renderer.render_to_image(device, queue, &frame, SIZE).unwrap();
    let mask = diff_mask(&img, &empty);
    let (n, lo, hi) = mask_box(&mask);
    assert!(n > 15_000, "{out}: silhouette of only {n} pixels");

    let mesh = c.skin(&world);
    let mut plo = Vec2::splat(f32::INFINITY);
    let mut phi = Vec2::splat(f32::NEG_INFINITY);
    for p in &mesh {
        let px = frame.camera.project(*p, size_v()).unwrap();
        plo = plo.min(px);
        phi = phi.max(px);
    }
    // The silhouette (which also includes the contact shadow near the feet) spans the
    // projected skinned mesh: GPU and CPU skinning agree to a few pixels.
    assert!((lo.y - plo.y).abs() < 4.0, "{out}: top {lo} vs projected {plo}");
    assert!(
        (lo.x - plo.x).abs() < 25.0 && (hi.x - phi.x).abs() < 25.0,
        "{out}: {lo}..{hi} vs {plo}..{phi}"
    );
    assert!(hi.y >= phi.y - 3.0, "{out}: bottom {hi} vs projected {phi}");
    // Feet on the floor: the lowest skinned vertex is within 3 cm of z = 0, and it is
    // drawn where the floor point under it projects.
    let (low_idx, low) = mesh.iter().enumerate().min_by(|a, b| a.1.z.total_cmp(&b.1.z)).unwrap();
    assert!(low.z.abs() < 0.03, "{out}: lowest vertex {low_idx} at z = {}", low.z);
    let foot_px = frame.camera.project(low.with_z(0.0), size_v()).unwrap();
    let (fx, fy) = (foot_px.x.round() as i64, foot_px.y.round() as i64);
    let near_foot = (-3..=3)
        .flat_map(|dy| (-3..=3).map(move |dx| (fx + dx, fy + dy)))
        .filter(|&(x, y)| x >= 0 && y >= 0 && (x as u32) < SIZE[0] && (y as u32) < SIZE[1])
        .any(|(x, y)| mask[(y as u32 * SIZE[0] + x as u32) as usize]);
    assert!(near_foot, "{out}: nothing drawn at the foot's floor point {foot_px}");
    mask
}

#[test]
fn default_human_at_rest_and_walking() {
    let (device, queue, adapter) = headless_device().expect("a wgpu adapter (lavapipe)");
    eprintln!("adapter: {adapter}");
    let c = Character::default_human(Path::new("assets")).unwrap();
    let mut renderer = SceneRenderer::new(&device, &c, 4);
    let rest = check_pose(
        &mut renderer,
        &device,
        &queue,
        &c,
        rest_world(&c),
        &image_path("viewport_rest.png"),
    );

    // Bandai Namco walk, retargeted: three frames half a second apart.
    let walk = load_bvh_motion(Path::new("tests/fixtures/bandai_walk_normal.bvh"), &c.skeleton).unwrap();
    let poses = walk.poses(&c.skeleton);
    let mut masks = vec![rest];
    for f in [20, 35, 50] {
        let out = image_path(&format!("viewport_walk_{f:02}.png"));
        masks.push(check_pose(
            &mut renderer,
            &device,
            &queue,
            &c,
            world_from_joint(&poses[f]),
            &out,
        ));
    }
    // The body moves between frames (the camera follows the pelvis, so this is the pose).
    for w in masks.windows(2) {
        let changed = w[0].iter().zip(&w[1]).filter(|(a, b)| a != b).count();
        assert!(
            changed > 3_000,
            "only {changed} silhouette pixels changed between frames"
        );
    }
}

/// The CPU skinning of software adapters matches the character's own skinning
/// (`Character::skin`, the reference the GPU shader is checked against) on a posed
/// default human, normals turned with the body.
#[test]
fn cpu_skinning_matches_the_characters_skin() {
    use moco::render::skinning::skin_into;
    let c = Character::default_human(std::path::Path::new("assets")).unwrap();
    let lift = Vec3::new(0.3, -0.2, c.skeleton.rest_pelvis_height());
    let world: [Mat4; JOINT_COUNT] = std::array::from_fn(|j| {
        let turn = glam::Quat::from_rotation_z(0.05 * j as f32) * glam::Quat::from_rotation_x(0.03 * j as f32);
        Mat4::from_rotation_translation(turn, c.rest_joint_positions[j] + lift)
    });
    let reference = c.skin(&world);
    let mut out = Vec::new();
    skin_into(
        &c.positions,
        &c.normals,
        &c.joints,
        &c.weights,
        &c.skinning_matrices(&world),
        &mut out,
    );
    assert_eq!(out.len(), reference.len());
    let worst = out
        .iter()
        .zip(&reference)
        .map(|(v, r)| Vec3::from(v.position).distance(*r))
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "{worst} m from the reference");
    // Normals turn with the body: a rest normal rotated by its vertex's main joint.
    let v = (0..c.vertex_count())
        .find(|&v| c.weights[v][0] > 0.999)
        .expect("a vertex bound to one joint");
    let j = usize::from(c.joints[v][0]);
    let n = Vec3::from(out[v].normal).normalize();
    let expected = world[j].transform_vector3(c.normals[v]).normalize();
    assert!(n.distance(expected) < 1e-4, "{n} vs {expected}");
    assert!(n.distance(c.normals[v]) > 1e-3, "the pose turned it");
}

/// Software adapters skin the character on the CPU (the editor's view on lavapipe): the
/// walking body draws as the shader-skinned one, pixel for pixel up to rounding.
#[test]
fn the_cpu_skinned_character_draws_as_the_shader_skinned_one() {
    let (device, queue, _) = headless_device().expect("a wgpu adapter (lavapipe)");
    let c = Character::default_human(Path::new("assets")).unwrap();
    let walk = load_bvh_motion(Path::new("tests/fixtures/bandai_walk_normal.bvh"), &c.skeleton).unwrap();
    let pose = &walk.poses(&c.skeleton)[35];
    let mut frame = SceneFrame::new(camera_at(pose.positions[0]));
    frame.pose = Some(world_from_joint(pose));
    let mut renderer = SceneRenderer::new(&device, &c, 1);
    let shader = renderer.render_to_image(&device, &queue, &frame, SIZE).unwrap();
    renderer.set_cpu_skinning(&device, true);
    assert!(renderer.cpu_skinning());
    let cpu = renderer.render_to_image(&device, &queue, &frame, SIZE).unwrap();
    cpu.save(image_path("viewport_walk_cpu_skinned.png")).unwrap();
    let mut floor_only = frame.clone();
    floor_only.show_character = false;
    let empty = renderer.render_to_image(&device, &queue, &floor_only, SIZE).unwrap();
    let body = diff_mask(&shader, &empty).iter().filter(|m| **m).count();
    let cpu_body = diff_mask(&cpu, &empty).iter().filter(|m| **m).count();
    let differ = diff_mask(&shader, &cpu).iter().filter(|m| **m).count();
    assert!(body > 10_000, "the body covers {body} pixels");
    assert!(
        cpu_body.abs_diff(body) * 100 < body,
        "silhouettes {cpu_body} vs {body} pixels"
    );
    assert!(differ * 100 < body, "{differ} of {body} body pixels differ");
}

/// A moving picture on a software adapter draws a coarser mesh at half resolution: it
/// has far fewer triangles, and at that resolution the body looks the same.
#[test]
fn the_moving_pictures_coarse_mesh_keeps_the_silhouette_at_half_resolution() {
    let (device, queue, _) = headless_device().expect("a wgpu adapter (lavapipe)");
    let c = Character::default_human(Path::new("assets")).unwrap();
    let walk = load_bvh_motion(Path::new("tests/fixtures/bandai_walk_normal.bvh"), &c.skeleton).unwrap();
    let pose = &walk.poses(&c.skeleton)[20];
    let mut renderer = SceneRenderer::new(&device, &c, 1);
    renderer.set_cpu_skinning(&device, true);
    let [full, coarse] = renderer.triangle_counts();
    assert!(coarse * 2 < full && coarse > 1_000, "{coarse} of {full} triangles");
    let half = [SIZE[0] / 2, SIZE[1] / 2];
    let mut frame = SceneFrame::new(camera_at(pose.positions[0]));
    frame.pose = Some(world_from_joint(pose));
    let sharp = renderer.render_to_image(&device, &queue, &frame, half).unwrap();
    frame.coarse = true;
    let moving = renderer.render_to_image(&device, &queue, &frame, half).unwrap();
    moving.save(image_path("viewport_walk_moving_coarse.png")).unwrap();
    frame.show_character = false;
    let empty = renderer.render_to_image(&device, &queue, &frame, half).unwrap();
    let mask = |a: &image::RgbaImage| -> Vec<bool> {
        a.pixels()
            .zip(empty.pixels())
            .map(|(p, q)| (0..3).any(|k| p[k].abs_diff(q[k]) > 6))
            .collect()
    };
    let (a, b) = (mask(&sharp), mask(&moving));
    let body = a.iter().filter(|m| **m).count();
    let moved = a.iter().zip(&b).filter(|(x, y)| x != y).count();
    assert!(body > 2_000, "the body covers {body} pixels");
    assert!(moved * 20 < body, "{moved} of {body} silhouette pixels changed");
}

#[test]
fn ghosts_and_paths_are_drawn() {
    let (device, queue, _) = headless_device().expect("a wgpu adapter (lavapipe)");
    let c = Character::default_human(Path::new("assets")).unwrap();
    let mut renderer = SceneRenderer::new(&device, &c, 4);
    let walk = load_bvh_motion(Path::new("tests/fixtures/bandai_walk_normal.bvh"), &c.skeleton).unwrap();
    let poses = walk.poses(&c.skeleton);
    let now = 45;
    let root: Vec<Vec2> = poses.iter().map(|p| p.positions[0].truncate()).collect();
    // A drawn path with handles, curving off to the side from the walk's end.
    let start = root[root.len() - 1];
    let drawn: Vec<Vec2> = (0..8)
        .map(|k| start + Vec2::new(0.3 * k as f32, -0.25 * k as f32 + 0.02 * (k * k) as f32))
        .collect();
    let mut camera = Camera {
        yaw_rad: -1.1,
        pitch_rad: 0.45,
        ..Camera::default()
    };
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for p in root.iter().chain(&drawn) {
        lo = lo.min(p.extend(0.0));
        hi = hi.max(p.extend(1.7));
    }
    camera.frame_bounds(lo, hi, size_v().x / size_v().y);
    let mut frame = SceneFrame::new(camera);
    frame.pose = Some(world_from_joint(&poses[now]));
    frame.paths.push(FloorPath {
        points: root.clone(),
        color: [0.95, 0.75, 0.2, 0.9],
        width_m: 0.03,
        handles: false,
        highlighted_handle: None,
    });
    frame.paths.push(FloorPath {
        points: drawn.clone(),
        color: [0.3, 0.7, 1.0, 0.95],
        width_m: 0.05,
        handles: true,
        highlighted_handle: Some(3),
    });
    let plain = renderer.render_to_image(&device, &queue, &frame, SIZE).unwrap();
    for f in (0..poses.len()).step_by(15).filter(|&f| f != now) {
        frame.ghosts.push(Ghost {
            world_from_joint: world_from_joint(&poses[f]),
            opacity: 0.3,
        });
    }
    let with_ghosts = renderer.render_to_image(&device, &queue, &frame, SIZE).unwrap();
    with_ghosts.save(image_path("viewport_ghosts_paths.png")).unwrap();
    let ghost_pixels = diff_mask(&plain, &with_ghosts).iter().filter(|m| **m).count();
    assert!(ghost_pixels > 10_000, "ghosts changed only {ghost_pixels} pixels");
    // Each path shows in its colour where its points project.
    let at = |img: &image::RgbaImage, p: Vec2| {
        let px = frame.camera.project(p.extend(0.0), size_v()).unwrap();
        *img.get_pixel(px.x as u32, px.y as u32)
    };
    let mid_drawn = at(&plain, drawn[5]);
    assert!(
        mid_drawn[2] > mid_drawn[0] + 60,
        "drawn path pixel {mid_drawn:?} is not blue"
    );
    let root_px = at(&plain, root[5]);
    assert!(root_px[0] > root_px[2] + 60, "root path pixel {root_px:?} is not amber");
}

#[test]
fn pointer_stroke_becomes_the_floor_path_under_it() {
    let cam = Camera {
        target: Vec3::new(0.5, -1.0, 0.0),
        yaw_rad: 0.4,
        pitch_rad: 0.6,
        distance_m: 7.0,
        ..Camera::default()
    };
    let size = size_v();
    // The user traces a quarter circle of radius 2 m on the floor; the pointer samples it
    // unevenly with ±1 px of hand jitter, and rests a moment at the start.
    let centre = Vec2::new(2.0, 0.0);
    let on_arc = |t: f32| centre + 2.0 * Vec2::from_angle(std::f32::consts::PI + t * std::f32::consts::FRAC_PI_2);
    let mut stroke = vec![cam.project(on_arc(0.0).extend(0.0), size).unwrap(); 5];
    for k in 0..=120 {
        let t = (k as f32 / 120.0).powf(1.3);
        let px = cam.project(on_arc(t).extend(0.0), size).unwrap();
        let jitter = Vec2::new(((k * 7) % 3) as f32 - 1.0, ((k * 5) % 3) as f32 - 1.0);
        stroke.push(px + jitter);
    }
    let path = floor_path_from_stroke(&cam, &stroke, size, PATH_SPACING_M);
    let arc_len = std::f32::consts::PI; // quarter of 2π·2
    let expected_n = (arc_len / PATH_SPACING_M).round() as usize + 1;
    assert_eq!(path.len(), expected_n, "{path:?}");
    assert!(path[0].distance(on_arc(0.0)) < 0.03, "start {}", path[0]);
    assert!(
        path[path.len() - 1].distance(on_arc(1.0)) < 0.03,
        "end {}",
        path[path.len() - 1]
    );
    for p in &path {
        let r = p.distance(centre);
        assert!((r - 2.0).abs() < 0.03, "point {p} is {r} m from the centre");
    }
    for w in path.windows(2) {
        let d = w[0].distance(w[1]);
        assert!((d - PATH_SPACING_M).abs() < 0.02, "spacing {d}");
    }
    // Above the horizon nothing lands on the floor: a stroke in the sky makes no path.
    let level = Camera { pitch_rad: 0.0, ..cam };
    let sky = [Vec2::new(10.0, 1.0), Vec2::new(500.0, 2.0), Vec2::new(900.0, 250.0)];
    assert!(sky.iter().all(|p| level.pick_floor(*p, size).is_none()));
    assert!(floor_path_from_stroke(&level, &sky, size, PATH_SPACING_M).is_empty());
}

// ---------------------------------------------------------------------------------------
// The egui panel, driven through egui_kittest with its wgpu renderer (lavapipe).

mod panel {
    use std::path::Path;

    use egui::{Event, Modifiers, PointerButton, Pos2};
    use egui_kittest::Harness;
    use glam::{Vec2, Vec3};
    use moco::app::viewport::{ViewportEvent, ViewportInput, ViewportPanel, ViewportPath};
    use moco::body::character::Character;
    use moco::motion::retarget::load_bvh_motion;
    use moco::motion::Motion;
    use moco::project::ClipId;

    pub struct App {
        pub panel: ViewportPanel,
        pub take: Motion,
        pub time_secs: f32,
        pub paths: Vec<ViewportPath>,
        pub events: Vec<ViewportEvent>,
    }

    impl eframe::App for App {
        fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
            egui::CentralPanel::default_margins().show(ui, |ui| {
                let input = ViewportInput {
                    take: Some(&self.take),
                    time_secs: self.time_secs,
                    paths: &self.paths,
                    markers: &[],
                    face: None,
                    forming: None,
                };
                let events = self.panel.ui(ui, &input);
                self.events.extend(events);
            });
        }
    }

    fn harness() -> Harness<'static, App> {
        Harness::builder()
            .with_size([1000.0, 700.0])
            .with_step_dt(1.0 / 60.0)
            .wgpu()
            .build_eframe(|cc| {
                let rs = cc.wgpu_render_state.as_ref().expect("kittest's wgpu renderer");
                let character = Character::default_human(Path::new("assets")).unwrap();
                let take =
                    load_bvh_motion(Path::new("tests/fixtures/bandai_walk_normal.bvh"), &character.skeleton).unwrap();
                App {
                    panel: ViewportPanel::new(rs, character).unwrap(),
                    take,
                    time_secs: 1.0,
                    paths: Vec::new(),
                    events: Vec::new(),
                }
            })
    }

    /// Screen position of a floor point in the view drawn last frame.
    fn screen_of(h: &Harness<App>, p: Vec2) -> Pos2 {
        let panel = &h.state().panel;
        let rect = panel.view_rect().unwrap();
        let px = panel
            .camera()
            .project(p.extend(0.0), Vec2::new(rect.width(), rect.height()))
            .unwrap();
        Pos2::new(rect.min.x + px.x, rect.min.y + px.y)
    }

    fn button(h: &mut Harness<App>, pos: Pos2, pressed: bool) {
        h.event(Event::PointerMoved(pos));
        h.event(Event::PointerButton {
            pos,
            button: PointerButton::Primary,
            pressed,
            modifiers: Modifiers::NONE,
        });
        h.step();
    }

    /// A pointer drag through floor points, a frame per move.
    fn drag_through(h: &mut Harness<App>, floor: &[Vec2]) {
        let pts: Vec<Pos2> = floor.iter().map(|p| screen_of(h, *p)).collect();
        button(h, pts[0], true);
        for p in &pts[1..] {
            h.event(Event::PointerMoved(*p));
            h.step();
        }
        button(h, pts[pts.len() - 1], false);
    }

    /// An unchanged picture reuses the 3D view's texture (an idle editor's repaint draws
    /// panels only); a moving one is drawn again, at reduced resolution on a software
    /// adapter, and sharp once it is still.
    #[test]
    fn the_3d_view_is_drawn_again_only_when_its_picture_changes() {
        let mut h = harness();
        h.run_steps(2);
        h.render().unwrap();
        let n = h.state().panel.renders();
        assert!(n >= 1, "the first frame renders the 3D view");
        for _ in 0..3 {
            h.step();
            h.render().unwrap();
        }
        assert_eq!(h.state().panel.renders(), n, "an unchanged picture was rendered again");
        // Playing: the playhead moves.
        h.state_mut().time_secs += 0.1;
        h.step();
        h.render().unwrap();
        assert_eq!(h.state().panel.renders(), n + 1);
        assert_eq!(h.state().panel.reduced(), h.state().panel.software());
        // Still again: one sharp frame, then reuse.
        h.step();
        h.render().unwrap();
        assert!(!h.state().panel.reduced());
        let sharp = h.state().panel.renders();
        assert_eq!(sharp, n + 1 + usize::from(h.state().panel.software()));
        h.step();
        h.render().unwrap();
        assert_eq!(h.state().panel.renders(), sharp);
    }

    /// Orbiting (a left-drag in the view) is a moving picture: reduced resolution on a
    /// software adapter (lavapipe here, so this checks the reduction itself), full on a
    /// GPU; a frame held sharp for a screenshot is full resolution mid-drag; once the
    /// drag ends the still picture is sharp again.
    #[test]
    fn dragging_reduces_the_view_on_a_software_adapter_and_a_held_frame_is_sharp() {
        let mut h = harness();
        h.run_steps(2);
        let software = h.state().panel.software();
        assert!(!h.state().panel.reduced(), "a still picture is sharp");
        let rect = h.state().panel.view_rect().unwrap();
        let mut at = rect.center();
        button(&mut h, at, true);
        for _ in 0..3 {
            at.x += 15.0;
            h.event(Event::PointerMoved(at));
            h.step();
        }
        let yaw_moved = h.state().panel.camera().yaw_rad;
        assert_eq!(h.state().panel.reduced(), software, "mid-drag");
        h.state_mut().panel.hold_sharp();
        at.x += 15.0;
        h.event(Event::PointerMoved(at));
        h.step();
        assert!(!h.state().panel.reduced(), "a frame held sharp is full resolution");
        assert_ne!(h.state().panel.camera().yaw_rad, yaw_moved, "the drag still orbits");
        h.render().unwrap();
        at.x += 15.0;
        h.event(Event::PointerMoved(at));
        h.step();
        assert_eq!(h.state().panel.reduced(), software, "the hold lasts one frame");
        button(&mut h, at, false);
        h.step();
        h.step();
        assert!(!h.state().panel.reduced(), "still again after the drag");
        h.render().unwrap();
    }

    #[test]
    fn panel_draws_a_path_edits_it_and_keeps_the_character_on_a_bad_file() {
        let mut h = harness();
        h.run_steps(3);
        // The view shows the character: the image is not one flat colour.
        let img = h.render().unwrap();
        let rect = h.state().panel.view_rect().unwrap();
        let centre = img.get_pixel(rect.center().x as u32, (rect.top() + rect.height() * 0.45) as u32);
        let corner = img.get_pixel((rect.left() + 5.0) as u32, (rect.top() + 5.0) as u32);
        assert_ne!(centre, corner, "the 3D view looks empty");
        img.save(crate::image_path("viewport_panel.png")).unwrap();

        // F frames the whole walk (a new take is shown close, following the character,
        // and the line below runs past it); D (over the view) enters draw mode; a drag
        // along the floor draws a path.
        h.event(Event::PointerMoved(rect.center()));
        h.key_press(egui::Key::F);
        h.step();
        h.key_press(egui::Key::D);
        h.step();
        assert!(h.state().panel.drawing());
        let line: Vec<Vec2> = (0..=40).map(|k| Vec2::new(-1.0 + 0.05 * k as f32, 0.8)).collect();
        drag_through(&mut h, &line);
        let drawn = h.state().events.iter().find_map(|e| match e {
            ViewportEvent::PathDrawn {
                points,
                start_secs,
                end_secs,
            } => Some((points.clone(), *start_secs, *end_secs)),
            _ => None,
        });
        let (points, start, end) = drawn.expect("a PathDrawn event");
        assert_eq!(points.len(), 9, "{points:?}"); // 2 m at 25 cm
        for p in &points {
            assert!((p[1] - 0.8).abs() < 0.03 && (-1.03..=1.03).contains(&p[0]), "{p:?}");
        }
        assert!(
            (start - 1.0).abs() < 1e-6 && (end - start - 2.0 / 1.2).abs() < 0.05,
            "{start}..{end}"
        );

        // As a selected clip, its handles can be dragged: point 4 moves 0.5 m back.
        h.state_mut().paths.push(ViewportPath {
            clip: ClipId(7),
            points: points.clone(),
            selected: true,
        });
        h.state_mut().events.clear();
        h.step();
        let from = Vec2::from(points[4]);
        let to = from + Vec2::new(0.0, 0.5);
        drag_through(
            &mut h,
            &(0..=10).map(|k| from.lerp(to, k as f32 / 10.0)).collect::<Vec<_>>(),
        );
        let edited = h.state().events.iter().find_map(|e| match e {
            ViewportEvent::PathEdited { clip, points } => Some((*clip, points.clone())),
            _ => None,
        });
        let (clip, new_points) = edited.expect("a PathEdited event");
        assert_eq!(clip, ClipId(7));
        assert!(
            Vec2::from(new_points[4]).distance(to) < 0.03,
            "{:?} vs {to}",
            new_points[4]
        );
        assert_eq!(new_points[0], points[0]);
        assert!(!h
            .state()
            .events
            .iter()
            .any(|e| matches!(e, ViewportEvent::PathDrawn { .. })));

        // A broken SMPL-X file: a message naming it, the default human stays.
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("SMPLX_NEUTRAL.npz");
        std::fs::write(&bad, b"not a zip").unwrap();
        let e = h.state_mut().panel.load_smplx(&bad).unwrap_err();
        assert!(e.contains("SMPLX_NEUTRAL.npz"), "{e}");
        h.step();
        assert_eq!(h.state().panel.character_name(), "Default human");
        assert!(h.state().panel.message().unwrap().contains("SMPLX_NEUTRAL.npz"));
        let missing = h
            .state_mut()
            .panel
            .load_smplx(&dir.path().join("SMPLX_FEMALE.npz"))
            .unwrap_err();
        assert!(missing.contains("SMPLX_FEMALE.npz"), "{missing}");
        let _ = Vec3::ZERO;
    }
}
