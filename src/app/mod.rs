//! The editor (egui): a multi-track timeline, an inspector, a view of the take, a
//! background MOCO worker and playback with sound. The UI turns input into commands of
//! `project`; nothing here edits the document directly.

pub mod editor;
pub mod panels;
pub mod playback;
pub mod plots;
pub mod preview;
pub mod timeline;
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
    pub out: PathBuf,
}

impl FrameBench {
    pub fn new(frames: usize, out: PathBuf) -> FrameBench {
        FrameBench {
            frames,
            idle: Vec::new(),
            generating: Vec::new(),
            last: None,
            out,
        }
    }
}

/// The eframe application around [`Editor`].
pub struct EditorApp {
    pub editor: Editor,
    title: String,
    bench: Option<FrameBench>,
}

impl EditorApp {
    pub fn new(editor: Editor, bench: Option<FrameBench>) -> EditorApp {
        EditorApp {
            editor,
            title: String::new(),
            bench,
        }
    }

    fn bench_frame(&mut self, ui: &egui::Ui) {
        let Some(b) = &mut self.bench else { return };
        let now = std::time::Instant::now();
        let ui_secs = self.editor.frame_secs.last().copied().unwrap_or(0.0);
        if let Some(last) = b.last {
            let sample = ((now - last).as_secs_f64(), ui_secs);
            if b.idle.len() < b.frames {
                b.idle.push(sample);
                if b.idle.len() == b.frames {
                    self.editor.generate();
                }
            } else if self.editor.worker.is_busy() && b.generating.len() < b.frames {
                b.generating.push(sample);
            } else {
                let json = serde_json::json!({
                    "idle": stats(&b.idle),
                    "generating": stats(&b.generating),
                    "frames_each": b.frames,
                    "scene_secs": self.editor.doc.settings.duration_secs,
                    "clips": self.editor.doc.tracks.iter().map(|t| t.clips.len()).sum::<usize>(),
                });
                let _ = std::fs::write(&b.out, serde_json::to_string_pretty(&json).unwrap_or_default());
                self.editor.cancel_generation();
                self.editor.quit_confirmed = true;
                ui.ctx().send_viewport_cmd(egui::ViewportCommand::Close);
            }
        }
        b.last = Some(now);
        ui.ctx().request_repaint();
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
    }

    fn on_exit(&mut self) {
        self.editor.on_quit();
    }
}

/// Opens the editor window on `open` (a project or scene), else on the demo scene.
pub fn run_editor(open: Option<PathBuf>, bench: Option<FrameBench>) -> Result<()> {
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1400.0, 900.0])
            .with_title("MOCO Studio")
            .with_drag_and_drop(true),
        depth_buffer: 24,
        ..Default::default()
    };
    let editor_options = EditorOptions::standard(open);
    eframe::run_native(
        "MOCO Studio",
        options,
        Box::new(move |_cc| {
            let playback = playback::Playback::new();
            let editor = Editor::new(editor_options, playback);
            Ok(Box::new(EditorApp::new(editor, bench)))
        }),
    )
    .map_err(|e| anyhow!("cannot open the editor window: {e}"))
}
