//! The editor (egui): a multi-track timeline, an inspector, a view of the take, a
//! background MOCO worker and playback with sound. The UI turns input into commands of
//! `project`; nothing here edits the document directly.

pub mod clip_edit;
pub mod commands;
pub mod editor;
pub mod export_ui;
pub mod export_window;
pub mod face;
pub mod files;
pub mod generation;
pub mod inspector_ui;
pub mod live;
pub mod live_state;
pub mod menu_ui;
pub mod panels;
pub mod playback;
pub mod plots;
pub mod preview;
pub mod relink;
pub mod status_ui;
pub mod timeline;
pub mod toolbar_ui;
pub mod viewport;
pub mod worker;

use std::path::PathBuf;

use anyhow::{anyhow, Result};

pub use editor::{Editor, EditorOptions};

/// Frame-time measurement of a running editor (`moco bench editor`).
pub struct FrameBench {
    /// Frames to measure idle, then while generating.
    pub frames: usize,
    /// Wall seconds between frames and UI seconds per frame, idle and generating.
    pub idle: Vec<(f64, f64)>,
    pub generating: Vec<(f64, f64)>,
    last: Option<std::time::Instant>,
    /// When Generate was pressed, and seconds from then to the first frame that showed
    /// the forming take.
    generate_pressed: Option<std::time::Instant>,
    first_preview_shown_secs: Option<f64>,
    /// 3D renders (not reused frames) at the start of each phase.
    renders_at: [usize; 2],
    /// The process's CPU seconds (all its threads: UI, rasteriser, worker) when idle
    /// timing began, when it ended, and when the generating frames ended.
    cpu_secs_at: [Option<f64>; 3],
    /// After the timed frames: the measurement so far, the job being cancelled, then a
    /// whole generation at the editor's own pace (no repaint forced).
    result: Option<serde_json::Value>,
    unforced: Option<(std::time::Instant, Option<f64>)>,
    /// After the whole take: it plays, then its playhead is scrubbed, `frames` each.
    motion: Option<MotionBench>,
    /// Last: live edits of different kinds on the default sampler's take.
    live: Option<live::LiveBench>,
    pub out: PathBuf,
}

/// The playing and scrubbing phases: the 3D view shows a new pose every frame.
struct MotionBench {
    playing: Vec<(f64, f64)>,
    scrubbing: Vec<(f64, f64)>,
    /// 3D renders and the process's CPU seconds when playing began, when it ended
    /// (scrubbing began), and when scrubbing ended.
    renders_at: [usize; 3],
    cpu_secs_at: [Option<f64>; 3],
}

/// Where the scrubbed playhead is at scrubbing frame `k`: dragged back and forth over
/// 10-30 s at 6 s a second of 30 fps frames, as a hand drags it (each frame a new pose).
fn scrub_secs(k: usize) -> f32 {
    let phase = (k as f32 * 0.2) % 40.0;
    10.0 + if phase < 20.0 { phase } else { 40.0 - phase }
}

/// CPU seconds this process has used so far, all threads (Linux: /proc/self/stat).
fn process_cpu_secs() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised name: state is field 3, utime 14, stime 15.
    let rest = stat.get(stat.rfind(')')? + 2..)?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    #[cfg(target_os = "linux")]
    // SAFETY: sysconf reads a constant of the C library.
    let per_sec = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    #[cfg(not(target_os = "linux"))]
    let per_sec = 100.0;
    (per_sec > 0.0).then(|| ticks / per_sec)
}

impl FrameBench {
    pub fn new(frames: usize, out: PathBuf) -> FrameBench {
        FrameBench {
            frames,
            idle: Vec::new(),
            generating: Vec::new(),
            last: None,
            generate_pressed: None,
            first_preview_shown_secs: None,
            renders_at: [0; 2],
            cpu_secs_at: [None; 3],
            result: None,
            unforced: None,
            motion: None,
            live: None,
            out,
        }
    }
}

/// Screenshots to take once generation is done (`moco edit --shot SECS=PNG`), then quit.
#[derive(Default)]
pub struct Shots {
    pub pending: Vec<(f32, PathBuf)>,
    /// `moco edit --regenerate A B`: once the shots above are taken, regenerate A–B s of
    /// the take as "Regenerate selection" does, then take `after`.
    pub regenerate: Option<(f32, f32)>,
    pub after: Vec<(f32, PathBuf)>,
    /// `moco edit --close-up M`: the camera follows the character from M metres.
    pub close_up_m: Option<f32>,
    /// `moco edit --shot-forming STEP=PNG`: while generating, once STEP steps are done.
    pub forming: Vec<(usize, PathBuf)>,
    /// Frames to let pass at the current shot's playhead before capturing.
    wait_frames: usize,
    in_flight: Option<std::sync::mpsc::Receiver<()>>,
}

/// What a frame of the live phase leaves to do.
enum LiveStep {
    /// A repaint forced for the next frame.
    Repaint,
    /// None forced: the editor's own pace.
    Wait,
    /// The bench's figures, to be written.
    End(serde_json::Value),
}

impl FrameBench {
    /// A frame of the live phase (None before it): a round at the editor's own pace,
    /// then one with a repaint forced every frame.
    fn live_frame(&mut self, editor: &mut Editor, now: std::time::Instant) -> Option<LiveStep> {
        let l = self.live.as_mut()?;
        if live::live_bench_frame(editor, l, now, process_cpu_secs()) {
            let json = self.result.get_or_insert_with(Default::default);
            if l.forced {
                json["live_edit_pointer_moving"] = live::live_bench_json(l);
                return Some(LiveStep::End(self.result.take().unwrap_or_default()));
            }
            json["live_edit"] = live::live_bench_json(l);
            self.live = Some(live::LiveBench::forced_after());
        } else if !l.forced && (l.waits_since_before(now) || editor.worker.is_busy()) {
            // The editor's own pace: a frame comes on an event (the edit is one, which
            // is why the frame that made it asks for the next), its polls of the
            // worker and the worker's wake-up.
            return Some(LiveStep::Wait);
        }
        Some(LiveStep::Repaint)
    }
}

/// The eframe application around [`Editor`].
pub struct EditorApp {
    pub editor: Editor,
    title: String,
    bench: Option<FrameBench>,
    shots: Shots,
}

impl Shots {
    /// `shots`, then optionally a regeneration of a span and the `after` shots.
    pub fn new(shots: Vec<(f32, PathBuf)>, regenerate: Option<(f32, f32)>, after: Vec<(f32, PathBuf)>) -> Shots {
        Shots {
            pending: shots,
            regenerate,
            after,
            ..Default::default()
        }
    }
}

impl EditorApp {
    pub fn new(editor: Editor, bench: Option<FrameBench>) -> EditorApp {
        EditorApp {
            editor,
            title: String::new(),
            bench,
            shots: Shots::default(),
        }
    }

    /// Whether the 3D view was last drawn at reduced resolution (a moving picture on a
    /// software adapter): then the next frame is held sharp and the screenshot waits for
    /// it. Otherwise the next frame is held sharp too: eframe captures the frame painted
    /// after the one that asked.
    fn sharpen_first(&mut self) -> bool {
        let Some(v) = self.editor.viewport.as_mut() else {
            return false;
        };
        let reduced = v.reduced();
        v.hold_sharp();
        reduced
    }

    fn shots_frame(&mut self, ui: &egui::Ui) {
        if self.shots.pending.is_empty() && self.shots.in_flight.is_none() && self.shots.forming.is_empty() {
            return;
        }
        if self.editor.worker.is_busy() {
            // No forced repaints while the take forms: the editor's own polling paces
            // the frames, as it does for a user, so the worker (below the window's
            // priority) is not starved of CPU when another process holds a core.
            let step = self.editor.worker.progress().map_or(0, |p| p.step);
            let due = self.shots.forming.first().is_some_and(|(s, _)| step >= *s);
            if due && self.editor.worker.preview().is_some() {
                ui.ctx().request_repaint();
                if self.sharpen_first() {
                    return;
                }
                let (_, path) = self.shots.forming.remove(0);
                ui.ctx()
                    .request_screenshot(move |img: std::sync::Arc<egui::ColorImage>| save_png(&img, &path));
            }
            return;
        }
        ui.ctx().request_repaint();
        if let Some(rx) = &self.shots.in_flight {
            if rx.try_recv().is_err() {
                return;
            }
            self.shots.in_flight = None;
            self.shots.pending.remove(0);
            if self.shots.pending.is_empty() {
                if let Some((start_secs, end_secs)) = self.shots.regenerate.take() {
                    self.editor
                        .apply(crate::project::Command::SetLoop(Some((start_secs, end_secs))), None);
                    self.editor.regenerate_selection();
                    self.shots.pending = std::mem::take(&mut self.shots.after);
                    return;
                }
                self.editor.quit_confirmed = true;
                ui.ctx().send_viewport_cmd(egui::ViewportCommand::Close);
                return;
            }
        }
        let (secs, path) = self.shots.pending[0].clone();
        if (self.editor.playhead_secs - secs).abs() > 1e-4 {
            self.editor.seek(secs);
            self.shots.wait_frames = 3;
            return;
        }
        if self.shots.wait_frames > 0 {
            self.shots.wait_frames -= 1;
            return;
        }
        if self.sharpen_first() {
            return;
        }
        let (tx, rx) = std::sync::mpsc::channel();
        self.shots.in_flight = Some(rx);
        ui.ctx()
            .request_screenshot(move |img: std::sync::Arc<egui::ColorImage>| {
                save_png(&img, &path);
                let _ = tx.send(());
            });
    }

    /// Writes the bench's figures and closes the window.
    fn end_bench(&mut self, ui: &egui::Ui, out: &std::path::Path, json: &serde_json::Value) {
        let text = serde_json::to_string_pretty(json).unwrap_or_default();
        if let Err(e) = crate::fsio::write_atomic(out, text.as_bytes()) {
            eprintln!("{e}");
        }
        self.editor.quit_confirmed = true;
        ui.ctx().send_viewport_cmd(egui::ViewportCommand::Close);
        // Frames still come until the window closes: they must not write again.
        self.bench = None;
    }

    /// Every frame is forced (a repaint requested each frame) and timed from the last
    /// one: the UI, egui's tessellation, the window's paint and present. Idle frames
    /// reuse the 3D view's texture where nothing in it changed, as the editor does.
    fn bench_frame(&mut self, ui: &egui::Ui) {
        let Some(b) = &mut self.bench else { return };
        let now = std::time::Instant::now();
        let ui_secs = self.editor.frame_secs.last().copied().unwrap_or(0.0);
        let renders = self.editor.viewport.as_ref().map_or(0, |v| v.renders());
        if let Some(step) = b.live_frame(&mut self.editor, now) {
            let out = b.out.clone();
            match step {
                LiveStep::End(json) => return self.end_bench(ui, &out, &json),
                LiveStep::Wait => return,
                LiveStep::Repaint => {}
            }
        } else if let Some(last) = b.last {
            let sample = ((now - last).as_secs_f64(), ui_secs);
            if b.idle.len() < b.frames {
                if b.idle.is_empty() {
                    b.cpu_secs_at[0] = process_cpu_secs();
                }
                b.idle.push(sample);
                if b.idle.len() == b.frames {
                    b.cpu_secs_at[1] = process_cpu_secs();
                    b.renders_at = [renders, renders];
                    self.editor.generate();
                    b.generate_pressed = Some(now);
                }
            } else if self.editor.worker.is_busy() && b.generating.len() < b.frames {
                if b.generating.is_empty() {
                    b.renders_at[1] = renders;
                }
                b.generating.push(sample);
                if b.first_preview_shown_secs.is_none() && self.editor.worker.preview().is_some() {
                    b.first_preview_shown_secs = b.generate_pressed.map(|t| (now - t).as_secs_f64());
                }
            } else if b.result.is_none() {
                b.cpu_secs_at[2] = process_cpu_secs();
                let per_frame_ms =
                    |a: Option<f64>, z: Option<f64>, n: usize| a.zip(z).map(|(a, z)| (z - a) * 1e3 / n.max(1) as f64);
                let mut idle = stats(&b.idle);
                idle["cpu_ms_per_frame"] =
                    serde_json::json!(per_frame_ms(b.cpu_secs_at[0], b.cpu_secs_at[1], b.idle.len()));
                let mut generating = stats(&b.generating);
                generating["cpu_ms_per_frame"] =
                    serde_json::json!(per_frame_ms(b.cpu_secs_at[1], b.cpu_secs_at[2], b.generating.len()));
                let progress = self.editor.worker.progress();
                b.result = Some(serde_json::json!({
                    "idle": idle,
                    "generating": generating,
                    "frames_each": b.frames,
                    "renders_3d_idle": b.renders_at[0],
                    "renders_3d_generating": renders - b.renders_at[1],
                    "first_preview_shown_secs": b.first_preview_shown_secs,
                    "previews_while_measured": progress.as_ref().map(|p| p.previews),
                    "steps_done_while_measured": progress.as_ref().map(|p| p.step),
                    "steps": progress.as_ref().map(|p| p.total),
                    "software_adapter_reduced_scale": viewport::SOFTWARE_MOVING_SCALE,
                    "character_triangles_full_moving": self.editor.viewport.as_ref().map(|v| v.triangle_counts()),
                    "cpu_skinning": self.editor.viewport.as_ref().map(|v| v.cpu_skinning()),
                    "scene_secs": self.editor.doc.settings.duration_secs,
                    "clips": self.editor.doc.tracks.iter().map(|t| t.clips.len()).sum::<usize>(),
                }));
                self.editor.cancel_generation();
            } else if let Some(m) = &mut b.motion {
                if m.playing.len() < b.frames {
                    m.playing.push(sample);
                    if m.playing.len() == b.frames {
                        self.editor.toggle_play();
                        m.renders_at[1] = renders;
                        m.cpu_secs_at[1] = process_cpu_secs();
                        self.editor.seek(scrub_secs(0));
                    }
                } else if m.scrubbing.len() < b.frames {
                    m.scrubbing.push(sample);
                    self.editor.seek(scrub_secs(m.scrubbing.len()));
                } else {
                    m.renders_at[2] = renders;
                    m.cpu_secs_at[2] = process_cpu_secs();
                    let mut json = b.result.take().unwrap_or_default();
                    add_motion_phases(m, &mut json);
                    b.result = Some(json);
                    if self.editor.playback.is_playing() {
                        self.editor.toggle_play();
                    }
                    b.live = Some(live::LiveBench::default());
                }
            } else if let Some((started, cpu_at_start)) = b.unforced {
                // The editor paints at its own pace now (it polls the worker).
                if self.editor.worker.is_busy() {
                    return;
                }
                let json = b.result.get_or_insert_with(Default::default);
                json["generate_unforced"] = serde_json::json!({
                    "wall_secs": (now - started).as_secs_f64(),
                    "cpu_secs": cpu_at_start.zip(process_cpu_secs()).map(|(a, z)| z - a),
                    "takes": self.editor.doc.takes.len(),
                    "what": "the same scene generated whole with the editor open at its own repaint pace (no repaint forced): seconds from Generate to the frame that showed the take, and this process's CPU seconds over it",
                });
                b.unforced = None;
                // The take plays from its start, a repaint forced every frame again; the
                // first sample is timed from this frame.
                self.editor.seek(0.0);
                if !self.editor.playback.is_playing() {
                    self.editor.toggle_play();
                }
                b.motion = Some(MotionBench {
                    playing: Vec::new(),
                    scrubbing: Vec::new(),
                    renders_at: [renders; 3],
                    cpu_secs_at: [process_cpu_secs(), None, None],
                });
            } else if !self.editor.worker.is_busy() {
                // The timed job is cancelled: now a whole one, unforced.
                self.editor.generate();
                b.unforced = Some((now, process_cpu_secs()));
                return;
            }
        }
        b.last = Some(now);
        ui.ctx().request_repaint();
    }
}

/// The playing and scrubbing phases of `moco bench editor`, each with its CPU time and
/// 3D redraws per frame.
fn add_motion_phases(m: &MotionBench, json: &mut serde_json::Value) {
    for (name, samples, k) in [("playing", &m.playing, 0), ("scrubbing", &m.scrubbing, 1)] {
        let n = samples.len().max(1) as f64;
        let mut phase = stats(samples);
        phase["cpu_ms_per_frame"] = serde_json::json!(m.cpu_secs_at[k]
            .zip(m.cpu_secs_at[k + 1])
            .map(|(a, z)| (z - a) * 1e3 / n));
        phase["redraws_3d_per_frame"] = serde_json::json!((m.renders_at[k + 1] - m.renders_at[k]) as f64 / n);
        json[name] = phase;
    }
}

/// A window screenshot as PNG, encoded in memory and written through the atomic writer.
fn save_png(img: &egui::ColorImage, path: &std::path::Path) {
    let [w, h] = img.size;
    let bytes: Vec<u8> = img.pixels.iter().flat_map(|c| c.to_array()).collect();
    let png = image::RgbaImage::from_raw(w as u32, h as u32, bytes).and_then(|i| {
        let mut out = std::io::Cursor::new(Vec::new());
        i.write_to(&mut out, image::ImageFormat::Png).ok()?;
        crate::fsio::write_atomic(path, out.get_ref()).ok()
    });
    match png {
        Some(()) => eprintln!("wrote {}", path.display()),
        _ => eprintln!("{}: could not write the screenshot", path.display()),
    }
}

/// p50 / p95 / max in milliseconds of (wall, ui) samples.
fn stats(samples: &[(f64, f64)]) -> serde_json::Value {
    let pct = |mut v: Vec<f64>, q: f64| {
        if v.is_empty() {
            return 0.0;
        }
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize] * 1e3
    };
    let wall: Vec<f64> = samples.iter().map(|s| s.0).collect();
    let ui: Vec<f64> = samples.iter().map(|s| s.1).collect();
    serde_json::json!({
        "frame_ms_p50": pct(wall.clone(), 0.5),
        "frame_ms_p95": pct(wall.clone(), 0.95),
        "frame_ms_max": pct(wall, 1.0),
        "ui_ms_p50": pct(ui.clone(), 0.5),
        "ui_ms_p95": pct(ui.clone(), 0.95),
        "ui_ms_max": pct(ui, 1.0),
        "frames": samples.len(),
    })
}

impl eframe::App for EditorApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        self.editor.ui(ui);
        let title = self.editor.title();
        if title != self.title {
            ui.ctx().send_viewport_cmd(egui::ViewportCommand::Title(title.clone()));
            self.title = title;
        }
        self.bench_frame(ui);
        self.shots_frame(ui);
    }

    fn on_exit(&mut self) {
        self.editor.on_quit();
    }

    /// The panels' colour: the central panel has no fill of its own.
    fn clear_color(&self, visuals: &egui::Visuals) -> [f32; 4] {
        visuals.panel_fill.to_normalized_gamma_f32()
    }
}

/// Opens the editor window on `open` (a project or scene), else on the demo scene.
/// `moco edit --face-cam`: the viewport starts with the close-up face camera.
pub static FACE_CAM_AT_START: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

pub fn run_editor(open: Option<PathBuf>, generate: bool, shots: Shots, bench: Option<FrameBench>) -> Result<()> {
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1400.0, 900.0])
            .with_title("MOCO Studio")
            .with_drag_and_drop(true),
        // No depth buffer for the window: the 3D view renders offscreen with its own
        // (render::targets), and egui needs none; on a software rasteriser it was one
        // more full-window attachment cleared every frame.
        depth_buffer: 0,
        ..Default::default()
    };
    let editor_options = EditorOptions::standard(open);
    eframe::run_native(
        "MOCO Studio",
        options,
        Box::new(move |cc| {
            let playback = playback::Playback::new();
            let mut editor = Editor::new(editor_options, playback);
            if let Some(rs) = &cc.wgpu_render_state {
                editor.attach_viewport(rs);
                if let Some(v) = editor.viewport.as_mut() {
                    v.face_cam = FACE_CAM_AT_START.load(std::sync::atomic::Ordering::Relaxed);
                    // A software rasteriser pays for every triangle: egui's anti-aliasing
                    // fringe (a one-pixel feathered ring around every shape) roughly
                    // doubles them. GPUs keep it.
                    let feather = !v.software();
                    cc.egui_ctx.tessellation_options_mut(|o| o.feathering = feather);
                }
            }
            if generate {
                editor.generate();
            }
            let mut app = EditorApp::new(editor, bench);
            if let (Some(d), Some(v)) = (shots.close_up_m, app.editor.viewport.as_mut()) {
                v.close_up(d);
            }
            app.shots = shots;
            Ok(Box::new(app))
        }),
    )
    .map_err(|e| anyhow!("cannot open the editor window: {e}"))
}

/// A 60 s scene of 12 clips (text, speech, a path) for the frame-time benchmark.
pub fn bench_scene(audio: &std::path::Path) -> crate::moco::scene::Scene {
    use crate::moco::scene::SceneCondition;
    let mut s = crate::eval::bench::demo_54s_scene(audio);
    s.duration_secs = 60.0;
    // The full sampler at 20 steps, as measured before fast became the default: a take
    // that forms long enough to time frames while it does.
    s.sampler = crate::moco::scene::Sampler::Full;
    s.steps = 20;
    let text = SceneCondition::text;
    s.conditions.push(text("a person jumps", 46.0, 50.0));
    s.conditions.push(text("a person walks backwards", 50.0, 56.0));
    s.conditions.push(text("a person sits down", 56.0, 60.0));
    s
}

/// Seconds from starting a job on a fresh [`worker::Worker`] (the editor's Generate) to
/// its first streamed preview, on `scene`: the first job (models loaded by it), then a
/// second on the same worker (models kept).
pub fn first_preview_secs(models_dir: &std::path::Path, scene: &crate::moco::scene::Scene) -> Result<[f64; 2]> {
    let mut w = worker::Worker::new(models_dir.to_path_buf());
    let mut out = [0.0; 2];
    for o in out.iter_mut() {
        w.start(scene.clone());
        let started = std::time::Instant::now();
        loop {
            std::thread::sleep(std::time::Duration::from_millis(2));
            match w.poll() {
                Some(worker::WorkerEvent::Failed(e)) => return Err(anyhow!("generating the demo scene: {e}")),
                Some(_) => return Err(anyhow!("the job ended before any preview")),
                None => {}
            }
            if w.preview().is_some() {
                *o = started.elapsed().as_secs_f64();
                break;
            }
        }
        w.cancel();
        while w.is_busy() {
            std::thread::sleep(std::time::Duration::from_millis(5));
            let _ = w.poll();
        }
    }
    Ok(out)
}

/// Opens the editor on [`bench_scene`], measures frames idle and while generating, and
/// returns the JSON it wrote, with the time to the first look at the demo scene.
pub fn bench_editor(audio: &std::path::Path, frames: usize) -> Result<serde_json::Value> {
    let load_before = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let data = crate::resources::data_root();
    let demo_path = data.assets().join("demo.scene.json");
    let demo = crate::moco::scene::Scene::load(&demo_path).map_err(|e| anyhow!("{}: {e}", demo_path.display()))?;
    let [cold, warm] = first_preview_secs(&data.models(), &demo)?;
    let dir = std::env::temp_dir().join(format!("moco-bench-editor-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let scene_path = dir.join("bench.scene.json");
    let scene = bench_scene(&std::fs::canonicalize(audio).map_err(|e| anyhow!("{}: {e}", audio.display()))?);
    crate::fsio::write_atomic(&scene_path, serde_json::to_string_pretty(&scene)?.as_bytes())?;
    let out = dir.join("frames.json");
    // A state folder of its own: no recovery offer, no recent files touched.
    std::env::set_var("MOCO_STUDIO_HOME", dir.join("state"));
    run_editor(
        Some(scene_path),
        false,
        Shots::default(),
        Some(FrameBench::new(frames, out.clone())),
    )?;
    let text =
        std::fs::read_to_string(&out).map_err(|e| anyhow!("{}: the editor wrote no timings ({e})", out.display()))?;
    let _ = std::fs::remove_dir_all(&dir);
    let mut json: serde_json::Value = serde_json::from_str(&text)?;
    json["demo_scene"] = serde_json::json!({
        "scene": crate::eval::record::recorded_path(&demo_path),
        "steps": demo.steps,
        "sampler": demo.sampler.name(),
        "first_preview_secs": cold,
        "first_preview_secs_models_loaded": warm,
        "what": "seconds from starting the editor's worker on the demo scene to its first streamed x̂0 preview: a fresh worker (models loaded by the job), then a second job on it",
    });
    json["threads"] = serde_json::json!(candle_core::utils::get_num_threads());
    // The machine may be shared: how busy it was around the measurement.
    json["load_average_before_after"] = serde_json::json!([
        load_before.trim(),
        std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim()
    ]);
    json["what_is_timed"] = serde_json::json!("frame_ms_*: wall time between consecutive frames with a repaint forced every frame (the editor itself paints only when something changed): the editor's UI, egui tessellation, wgpu paint of the whole window (the 3D view's image copied in by an opaque blit) and present; the 3D view is redrawn only when its picture changed (else its texture is reused), at reduced resolution on a software adapter while it moves (a take forming); while generating, the worker's threads run background_nice_steps below the window. cpu_ms_per_frame: this process's CPU time (all threads: UI, rasteriser, and while generating the worker) over the phase, per frame; the X server's share is not in it");
    json["background_nice_steps"] = serde_json::json!(worker::BACKGROUND_NICE_STEPS);
    Ok(json)
}
