//! The editor driven through its real UI with egui_kittest: clips added, dragged and
//! trimmed with the pointer, undo/redo by keyboard, save and reopen, a speech clip from
//! the fixtures, Generate with tiny models (and Cancel), bad project files, and the
//! autosave recovery after a kill.

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use egui::{Event, Modifiers, PointerButton, Pos2};
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;
use moco::app::playback::Playback;
use moco::app::timeline::{RULER_HEIGHT, TRACK_HEIGHT};
use moco::app::{Editor, EditorOptions};
use moco::moco::scene::Sampler;
use moco::project::{ClipContent, Command, TrackKind};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn options(dir: &Path) -> EditorOptions {
    EditorOptions {
        models_dir: dir.join("models"),
        state_dir: dir.join("state"),
        open: None,
        default_scene: None,
        autosave_every: Duration::from_secs(30),
    }
}

fn harness(editor: Editor) -> Harness<'static, Editor> {
    Harness::builder()
        .with_size([1400.0, 900.0])
        .with_step_dt(1.0 / 60.0)
        .build_ui_state(|ui, ed: &mut Editor| ed.ui(ui), editor)
}

/// Screen position of `secs` on track `row` of the timeline drawn last frame.
fn at(h: &Harness<Editor>, row: usize, secs: f32) -> Pos2 {
    let ed = h.state();
    let rect = ed.timeline.last_rect.expect("the timeline was drawn");
    let x = ed.timeline.x_of(rect, secs);
    Pos2::new(x, rect.top() + RULER_HEIGHT + (row as f32 + 0.5) * TRACK_HEIGHT)
}

fn press(h: &mut Harness<Editor>, pos: Pos2, pressed: bool) {
    h.event(Event::PointerMoved(pos));
    h.event(Event::PointerButton {
        pos,
        button: PointerButton::Primary,
        pressed,
        modifiers: Modifiers::NONE,
    });
}

/// A pointer drag in small moves over several frames, as a hand does.
fn drag(h: &mut Harness<Editor>, from: Pos2, to: Pos2) {
    press(h, from, true);
    h.step();
    for k in 1..=8 {
        let p = from + (to - from) * (k as f32 / 8.0);
        h.event(Event::PointerMoved(p));
        h.step();
    }
    press(h, to, false);
    h.step();
    h.step();
}

fn text_row(ed: &Editor) -> usize {
    ed.doc.tracks.iter().position(|t| t.kind == TrackKind::Text).unwrap()
}

#[test]
fn add_drag_trim_undo_redo_save_and_reopen() {
    let dir = tempfile::tempdir().unwrap();
    let ed = Editor::new(options(dir.path()), Playback::silent());
    let mut h = harness(ed);
    h.run_steps(3);
    let row = text_row(h.state());

    // Double-click an empty stretch of the text track: a text clip at 2 s.
    let p = at(&h, row, 2.0);
    for _ in 0..2 {
        press(&mut h, p, true);
        h.step();
        press(&mut h, p, false);
        h.step();
    }
    h.step();
    let clip = {
        let ed = h.state();
        let clips = &ed.doc.tracks[row].clips;
        assert_eq!(clips.len(), 1, "double-click added a clip");
        clips[0].clone()
    };
    assert!((clip.start_secs - 2.0).abs() < 0.051, "{}", clip.start_secs);
    assert!(matches!(&clip.content, ClipContent::Text { prompt } if prompt == "a person walks forward"));
    assert!(h.state().selection.contains(&clip.id));

    // Drag its body 3 s to the right: one undo step however many frames it took.
    let from = at(&h, row, clip.start_secs + 1.0);
    let to = at(&h, row, clip.start_secs + 4.0);
    drag(&mut h, from, to);
    let moved = h.state().doc.clip(clip.id).unwrap().1.clone();
    assert!(
        (moved.start_secs - (clip.start_secs + 3.0)).abs() < 0.11,
        "moved to {}",
        moved.start_secs
    );
    assert!((moved.duration_secs() - clip.duration_secs()).abs() < 1e-4);

    // Trim its right edge 1 s shorter.
    let from = at(&h, row, moved.end_secs - 0.02);
    let to = at(&h, row, moved.end_secs - 1.0);
    drag(&mut h, from, to);
    let trimmed = h.state().doc.clip(clip.id).unwrap().1.clone();
    assert!((trimmed.start_secs - moved.start_secs).abs() < 1e-5);
    assert!(
        (trimmed.end_secs - (moved.end_secs - 1.0)).abs() < 0.11,
        "end {} → {}",
        moved.end_secs,
        trimmed.end_secs
    );

    // Ctrl+Z twice: trim, then move, undone; Ctrl+Shift+Z redoes both.
    h.key_press_modifiers(Modifiers::COMMAND, egui::Key::Z);
    h.step();
    assert_eq!(h.state().doc.clip(clip.id).unwrap().1, &moved);
    h.key_press_modifiers(Modifiers::COMMAND, egui::Key::Z);
    h.step();
    assert_eq!(h.state().doc.clip(clip.id).unwrap().1, &clip);
    h.key_press_modifiers(Modifiers::COMMAND | Modifiers::SHIFT, egui::Key::Z);
    h.key_press_modifiers(Modifiers::COMMAND | Modifiers::SHIFT, egui::Key::Z);
    h.step();
    assert_eq!(h.state().doc.clip(clip.id).unwrap().1, &trimmed);

    // Save, reopen in a new editor, and compare.
    let path = dir.path().join("scene.moco");
    assert!(h.state_mut().save_as(&path));
    assert!(!h.state().is_dirty());
    let saved = h.state().doc.clone();
    let mut other = Editor::new(options(dir.path()), Playback::silent());
    other.open_path(&path);
    assert_eq!(other.doc, saved);
    assert_eq!(other.path.as_deref(), Some(path.as_path()));
}

#[test]
fn a_speech_clip_from_the_fixtures_plays_in_the_mix() {
    let dir = tempfile::tempdir().unwrap();
    let ed = Editor::new(options(dir.path()), Playback::silent());
    let mut h = harness(ed);
    h.step();
    let wav = fixture("beat2_scott_20s.wav");
    h.state_mut().seek(1.5);
    h.state_mut().add_audio_clip(&wav, None, 1.5);
    h.run_steps(2);
    let ed = h.state_mut();
    let (track, clip) = ed.doc.clip(*ed.selection.iter().next().unwrap()).unwrap();
    let clip = clip.clone();
    assert_eq!(track.kind, TrackKind::Audio);
    assert_eq!(clip.start_secs, 1.5);
    // The 20 s recording fills the 20 s scene from 1.5 s on.
    assert!((clip.end_secs - 20.0).abs() < 1e-4, "{}", clip.end_secs);
    let ClipContent::Audio { file, .. } = &clip.content else {
        panic!()
    };
    let data = ed.audio.get(file).unwrap();
    assert!(data.features.onsets_secs.len() > 10, "speech has onsets");
    let mix = moco::app::playback::Mix::of_project(&ed.doc, &mut ed.audio, 16_000);
    assert_eq!(mix.segments.len(), 1);
    assert_eq!(mix.segments[0].start, 24_000);
    // The mix at 2.5 s is the recording at 1.0 s.
    let mut out = vec![0.0; 160];
    mix.render(40_000, &mut out);
    assert_eq!(out[..], data.samples[16_000..16_160]);
    // A corrupt WAV is a message naming the file; the document is unchanged.
    let before = h.state().doc.clone();
    h.state_mut().add_audio_clip(&fixture("bad/truncated.wav"), None, 0.0);
    assert_eq!(h.state().doc, before);
    let msg = &h.state().messages.last().unwrap().text;
    assert!(msg.contains("truncated.wav"), "{msg}");
}

fn wait_for_worker(h: &mut Harness<Editor>, limit: Duration) {
    let start = Instant::now();
    while h.state().worker.is_busy() {
        assert!(start.elapsed() < limit, "the worker did not finish in {limit:?}");
        std::thread::sleep(Duration::from_millis(20));
        h.step();
    }
    h.step();
}

/// An editor on tiny models with one text clip over 0–4 s of a `duration_secs` scene.
fn one_clip_editor(dir: &Path, duration_secs: f32, steps: usize) -> Editor {
    common::write_tiny_models(&dir.join("models"));
    let mut ed = Editor::new(options(dir), Playback::silent());
    let text = ed.doc.tracks.iter().find(|t| t.kind == TrackKind::Text).unwrap().id;
    ed.add_text_clip(text, 0.0, 4.0, "a person walks forward");
    let mut s = ed.doc.settings.clone();
    s.duration_secs = duration_secs;
    s.steps = steps;
    ed.apply(Command::SetSettings(s), None);
    ed
}

#[test]
fn generate_with_tiny_models_keep_the_take_and_cancel_a_long_run() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(one_clip_editor(dir.path(), 6.0, 4));
    h.step();
    h.get_by_label("Generate").click();
    h.step();
    assert!(h.state().worker.is_busy());
    wait_for_worker(&mut h, Duration::from_secs(120));
    let take = h.state().doc.active_take().expect("a take arrived").clone();
    assert_eq!(take.motion.frame_count(), 120);
    assert!(!take.kept);
    h.get_by_label("Keep").click();
    h.step();
    assert!(h.state().doc.active_take().unwrap().kept);
    // The take survives save and reopen bit for bit.
    let path = dir.path().join("take.moco");
    assert!(h.state_mut().save_as(&path));
    let reopened = moco::project::file::load(&path).unwrap();
    assert_eq!(reopened.takes, h.state().doc.takes);

    // File → Export with the project's settings: GLB on the default human, then BVH.
    let glb = dir.path().join("take.glb");
    assert!(h.state_mut().export_to(&glb), "{:?}", h.state().messages.last());
    let doc = gltf::Gltf::from_slice(&std::fs::read(&glb).unwrap()).unwrap();
    assert_eq!(doc.animations().count(), 1);
    assert_eq!(doc.skins().count(), 1);
    assert!(doc.meshes().count() >= 1, "the default human's mesh is in the file");
    let mut e = h.state().doc.export.clone();
    e.format = moco::project::ExportFormat::Bvh;
    h.state_mut().apply(Command::SetExport(e), None);
    let bvh = dir.path().join("take.bvh");
    assert!(h.state_mut().export_to(&bvh));
    let text = std::fs::read_to_string(&bvh).unwrap();
    let frames: usize = text
        .split("Frames:")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!((179..=180).contains(&frames), "6 s at 30 fps, got {frames}");

    // A long run, cancelled mid-way: no take, a message, the UI alive.
    let mut s = h.state().doc.settings.clone();
    s.steps = 1000;
    s.duration_secs = 60.0;
    h.state_mut().apply(Command::SetSettings(s), None);
    h.step();
    h.get_by_label("Generate").click();
    let start = Instant::now();
    while h.state().worker.progress().is_none_or(|p| p.step < 2) {
        assert!(start.elapsed() < Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(20));
        h.step();
    }
    h.get_by_label("Cancel").click();
    wait_for_worker(&mut h, Duration::from_secs(30));
    assert_eq!(h.state().doc.takes.len(), 1);
    assert!(h.state().messages.iter().any(|m| m.text.contains("cancelled")));
}

/// Repaint only when something changes: idle, the editor asks for a frame only when
/// something is due (the autosave of unsaved changes, an information line to take
/// down) and never when nothing is; generating, at the worker's polling rate (egui
/// settles between polls instead of painting every frame); playing, every frame.
#[test]
fn the_editor_repaints_only_when_something_changes() {
    use moco::app::editor::{INFO_SHOWN_FOR, NOTHING_DUE, WORKER_POLL_EVERY};
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(one_clip_editor(dir.path(), 60.0, 1000));
    let autosave_every = h.state().options.autosave_every;
    let delay = |h: &Harness<Editor>| h.output().viewport_output[&egui::ViewportId::ROOT].repaint_delay;
    // Idle with changes the recovery file lacks: the next frame is the autosave's.
    // `run` settles (it panics when every frame asks for the next at once).
    h.state_mut().messages.clear();
    h.run();
    assert!(h.state().is_dirty());
    let due = h.state().repaint_after();
    assert!(
        due <= autosave_every && due > autosave_every - Duration::from_secs(10),
        "{due:?}"
    );
    assert!(delay(&h) <= autosave_every && delay(&h) > autosave_every - Duration::from_secs(10));
    // Autosaved: nothing is due, no frame is asked for until input comes.
    h.state_mut().autosave(true);
    h.run();
    assert_eq!(h.state().repaint_after(), NOTHING_DUE);
    assert_eq!(delay(&h), NOTHING_DUE);
    // An information line: a frame when it is to go, and it goes.
    h.state_mut().info("hello");
    h.run();
    let due = h.state().repaint_after();
    assert!(due <= INFO_SHOWN_FOR && due > Duration::ZERO, "{due:?}");
    assert!(delay(&h) <= INFO_SHOWN_FOR);
    for m in &mut h.state_mut().messages {
        m.at -= INFO_SHOWN_FOR;
    }
    assert_eq!(h.state().repaint_after(), Duration::ZERO);
    h.step();
    assert!(h.state().messages.is_empty());
    assert_eq!(h.state().repaint_after(), NOTHING_DUE);
    h.get_by_label("Generate").click();
    h.step();
    assert!(h.state().worker.is_busy());
    h.run();
    assert!(h.state().worker.is_busy());
    assert_eq!(h.state().repaint_after(), WORKER_POLL_EVERY);
    assert_eq!(
        h.output().viewport_output[&egui::ViewportId::ROOT].repaint_delay,
        WORKER_POLL_EVERY
    );
    // A step done: the take as it stands is on show.
    let start = Instant::now();
    while h.state().worker.progress().is_none_or(|p| p.step < 1) {
        assert!(start.elapsed() < Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(20));
        h.step();
    }
    assert!(h.state().worker.preview().is_some(), "a step done, its take on show");
    h.state_mut().cancel_generation();
    wait_for_worker(&mut h, Duration::from_secs(30));
    // Playing: a frame at once, every frame.
    h.state_mut().toggle_play();
    assert_eq!(h.state().repaint_after(), Duration::ZERO);
    h.state_mut().toggle_play();
    h.state_mut().messages.clear();
    assert_eq!(h.state().repaint_after(), NOTHING_DUE);
}

/// Nice values of this process's threads whose name starts with `prefix` (Linux).
#[cfg(target_os = "linux")]
fn thread_nices(prefix: &str) -> Vec<i32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        let comm = std::fs::read_to_string(e.path().join("comm")).unwrap_or_default();
        if !comm.starts_with(prefix) {
            continue;
        }
        let stat = std::fs::read_to_string(e.path().join("stat")).unwrap();
        // After the parenthesised name: state is field 3, nice field 19.
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        out.push(rest.split_whitespace().nth(16).unwrap().parse().unwrap());
    }
    out
}

/// The editor's generation runs below the window: its compute threads (the worker's
/// rayon pool, where the denoiser's work lands) are niced under the process's own
/// priority while a take forms, so the UI and the rasteriser are served first.
#[cfg(target_os = "linux")]
#[test]
fn the_editor_generates_below_the_window_priority() {
    use moco::app::worker::BACKGROUND_NICE_STEPS;
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(one_clip_editor(dir.path(), 60.0, 1000));
    h.get_by_label("Generate").click();
    h.step();
    let start = Instant::now();
    while h.state().worker.progress().is_none_or(|p| p.step < 1) {
        assert!(start.elapsed() < Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(20));
        h.step();
    }
    // SAFETY: getpriority reads this process's nice value.
    let own = unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
    let expected = (own + BACKGROUND_NICE_STEPS).min(19);
    assert!(expected > own || own == 19);
    let pool = thread_nices("moco-gen");
    assert_eq!(pool.len(), candle_core::utils::get_num_threads(), "{pool:?}");
    assert!(pool.iter().all(|&n| n == expected), "{pool:?} not at {expected}");
    assert!(thread_nices("candle-bp").iter().all(|&n| n == expected));
    h.state_mut().cancel_generation();
    wait_for_worker(&mut h, Duration::from_secs(30));
}

/// The Smoothing switch in the scene inspector: clicking it turns the low-pass off in
/// the scene the worker gets, Ctrl+Z turns it back on at the sampler's cut-off (which
/// follows the sampler: 4 Hz few-step), and a project saved before the setting existed
/// opens with it on.
/// Saves the open project, edits its `settings` as an older build would have written
/// them, and opens the result in a fresh editor (which must take it).
fn reopened_as_an_older_build_wrote_it(
    h: &mut Harness<Editor>,
    dir: &Path,
    edit: impl FnOnce(&mut serde_json::Value),
) -> Editor {
    let path = dir.join("old.moco");
    assert!(h.state_mut().save_as(&path));
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut json["settings"]);
    std::fs::write(&path, serde_json::to_string(&json).unwrap()).unwrap();
    let mut other = Editor::new(options(dir), Playback::silent());
    other.open_path(&path);
    assert_eq!(
        other.path.as_deref(),
        Some(path.as_path()),
        "{:?}",
        other.messages.last()
    );
    other
}

#[test]
fn the_smoothing_switch_reaches_the_scene_and_undoes() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(Editor::new(options(dir.path()), Playback::silent()));
    h.run_steps(3);
    let sampler = h.state().doc.settings.sampler;
    assert_eq!(
        h.state().doc.to_scene().0.smoothing_hz(),
        sampler.default_smoothing_hz()
    );
    h.get_by_label("Smoothing").click();
    h.run_steps(2);
    assert_eq!(h.state().doc.settings.smoothing_hz, Some(0.0));
    assert_eq!(h.state().doc.to_scene().0.smoothing_hz(), 0.0);
    h.key_press_modifiers(Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(2);
    assert_eq!(h.state().doc.settings.smoothing_hz, None);
    for (s, hz) in [(Sampler::Full, 6.0), (Sampler::Dpmpp, 4.0)] {
        h.state_mut().doc.settings.sampler = s;
        assert_eq!(h.state().doc.to_scene().0.smoothing_hz(), hz);
    }
    h.state_mut().doc.settings.sampler = sampler;

    // The same project written without the field, as an older build did.
    let other = reopened_as_an_older_build_wrote_it(&mut h, dir.path(), |settings| {
        settings.as_object_mut().unwrap().remove("smoothing_hz");
    });
    assert_eq!(other.doc.settings.smoothing_hz, None);
    assert_eq!(other.doc.to_scene().0.smoothing_hz(), sampler.default_smoothing_hz());
}

/// New projects sample fast (the distilled students' DPM-Solver++ at 5 steps); the full
/// sampler is one switch away, with its own 50 steps, and the switch undoes. A project
/// saved before the sampler existed opens on the full sampler it was made with.
#[test]
fn new_projects_sample_fast_and_the_full_sampler_is_one_switch_away() {
    use moco::moco::scene::{FAST_STEPS, FULL_STEPS};
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(Editor::new(options(dir.path()), Playback::silent()));
    h.run_steps(3);
    let fast = (Sampler::Dpmpp, FAST_STEPS);
    let now = |h: &Harness<Editor>| (h.state().doc.settings.sampler, h.state().doc.settings.steps);
    assert_eq!(now(&h), fast);
    h.get_by_label("Sampler").click();
    h.run_steps(2);
    h.get_by_label("full (reference)").click();
    h.run_steps(3);
    assert_eq!(now(&h), (Sampler::Full, FULL_STEPS));
    h.key_press_modifiers(Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(2);
    assert_eq!(now(&h), fast);

    let other = reopened_as_an_older_build_wrote_it(&mut h, dir.path(), |settings| {
        settings.as_object_mut().unwrap().remove("sampler");
        settings["steps"] = serde_json::json!(50);
    });
    assert_eq!(
        (other.doc.settings.sampler, other.doc.settings.steps),
        (Sampler::Full, 50)
    );
}

#[test]
fn corrupt_and_newer_project_files_are_reported_and_left_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let mut ed = Editor::new(options(dir.path()), Playback::silent());
    let text = ed.doc.tracks[0].id;
    ed.add_text_clip(text, 0.0, 2.0, "a person jumps");
    let before = ed.doc.clone();
    let corrupt = dir.path().join("corrupt.moco");
    let bytes =
        b"{\"format\": \"moco-studio-project\", \"version\": 1,\n  \"settings\": {\"duration_secs\": 20,\n   oops";
    std::fs::write(&corrupt, bytes).unwrap();
    ed.open_path(&corrupt);
    let msg = ed.messages.last().unwrap().text.clone();
    assert!(msg.contains("corrupt.moco:3:"), "{msg}");
    assert!(msg.contains("untouched"), "{msg}");
    assert_eq!(std::fs::read(&corrupt).unwrap(), bytes);
    assert_eq!(ed.doc, before, "the open document stays");

    let newer = dir.path().join("newer.moco");
    let text = r#"{"format": "moco-studio-project", "version": 99, "future_field": true}"#;
    std::fs::write(&newer, text).unwrap();
    ed.open_path(&newer);
    let msg = ed.messages.last().unwrap().text.clone();
    assert!(msg.contains("version 99 is newer"), "{msg}");
    assert_eq!(std::fs::read_to_string(&newer).unwrap(), text);
    assert_eq!(ed.doc, before);
}

#[test]
fn after_a_kill_the_autosave_is_offered_and_restores_the_work() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = options(dir.path());
    opts.autosave_every = Duration::from_millis(0);
    let ed = Editor::new(opts.clone(), Playback::silent());
    let mut h = harness(ed);
    h.step();
    let text = h.state().doc.tracks[0].id;
    h.state_mut().add_text_clip(text, 1.0, 2.0, "a person dances");
    // An ordinary frame autosaves (the interval is zero here, 30 s in the app).
    h.step();
    let recovery = moco::project::file::recovery_path(&opts.state_dir);
    assert!(recovery.exists(), "a frame wrote the recovery file");
    let edited = h.state().doc.clone();
    // "Kill": drop the editor without a clean quit.
    drop(h);

    let ed = Editor::new(opts.clone(), Playback::silent());
    let mut h = harness(ed);
    h.step();
    h.get_by_label("Recover").click();
    h.step();
    assert_eq!(h.state().doc.tracks, edited.tracks);
    assert!(h.state().is_dirty(), "recovered work is unsaved until saved");
    // Saving removes the recovery file; a clean start then offers nothing.
    let path = dir.path().join("rescued.moco");
    assert!(h.state_mut().save_as(&path));
    assert!(!recovery.exists());
    let ed = Editor::new(opts, Playback::silent());
    assert!(ed.modal.is_none());
}

#[test]
fn playback_on_a_null_alsa_device_follows_the_sample_clock() {
    // The ALSA null device stands in for a sound card (CI has none).
    let conf = std::env::temp_dir().join("moco-null-alsa.conf");
    std::fs::write(&conf, "pcm.!default { type null }\n").unwrap();
    std::env::set_var(
        "ALSA_CONFIG_PATH",
        format!("/usr/share/alsa/alsa.conf:{}", conf.display()),
    );
    let mut p = Playback::new();
    assert!(p.has_device(), "{:?}", p.notice);
    p.seek(2.0);
    p.play();
    let start = Instant::now();
    std::thread::sleep(Duration::from_millis(500));
    let t = p.time_secs();
    let wall = start.elapsed().as_secs_f64();
    p.pause();
    eprintln!("device clock {t:.3} s after {wall:.3} s of wall time");
    // The null device takes samples as fast as it is given them; a sound card paces
    // them. Either way the playhead is where the device is, never a wall clock.
    assert!(t > 2.0, "the device consumed samples");
    let later = p.time_secs();
    assert!(later >= t, "paused playback stands still or later: {t} → {later}");
}

/// A recovery file as a killed editor leaves it; returns its path and bytes.
fn killed_session_recovery(opts: &EditorOptions) -> (PathBuf, Vec<u8>) {
    let mut opts = opts.clone();
    opts.autosave_every = Duration::from_millis(0);
    let ed = Editor::new(opts.clone(), Playback::silent());
    let mut h = harness(ed);
    h.step();
    let text = h.state().doc.tracks[0].id;
    h.state_mut().add_text_clip(text, 1.0, 2.0, "a person dances");
    h.step();
    let recovery = moco::project::file::recovery_path(&opts.state_dir);
    let bytes = std::fs::read(&recovery).expect("a frame wrote the recovery file");
    drop(h);
    (recovery, bytes)
}

/// The window's close button, as the window system reports it.
fn close_window(h: &mut Harness<Editor>) {
    h.input_mut()
        .viewports
        .entry(egui::ViewportId::ROOT)
        .or_default()
        .events
        .push(egui::ViewportEvent::Close);
    h.step();
}

#[test]
fn closing_at_the_recovery_prompt_keeps_the_autosave_and_offers_it_again() {
    let dir = tempfile::tempdir().unwrap();
    let opts = options(dir.path());
    let (recovery, bytes) = killed_session_recovery(&opts);
    for round in 0..2 {
        let ed = Editor::new(opts.clone(), Playback::silent());
        let mut h = harness(ed);
        h.step();
        assert!(
            matches!(h.state().modal, Some(moco::app::editor::Modal::Recover(_))),
            "round {round}: the autosave is offered"
        );
        let _ = h.get_by_label("Recover");
        // An ordinary frame at the prompt must not overwrite the old session's file.
        h.state_mut().autosave(true);
        close_window(&mut h);
        assert!(h.state().quit_confirmed, "a clean document closes at once");
        // What eframe runs when the window goes.
        h.state_mut().on_quit();
        drop(h);
        assert_eq!(
            std::fs::read(&recovery).unwrap(),
            bytes,
            "round {round}: closing without a choice keeps the autosave byte for byte"
        );
    }
    // Recover, then a crash before saving: still there.
    let ed = Editor::new(opts.clone(), Playback::silent());
    let mut h = harness(ed);
    h.step();
    h.get_by_label("Recover").click();
    h.step();
    assert!(h.state().is_dirty());
    drop(h);
    assert!(recovery.exists(), "recovered but unsaved work keeps its autosave");
    // Discard is the user's choice: then it goes.
    let ed = Editor::new(opts.clone(), Playback::silent());
    let mut h = harness(ed);
    h.step();
    h.get_by_label("Discard").click();
    h.step();
    assert!(h.state().modal.is_none());
    assert!(!recovery.exists(), "Discard removes the autosave");
}

#[test]
fn a_damaged_autosave_is_moved_aside_with_a_timestamp_never_deleted() {
    let dir = tempfile::tempdir().unwrap();
    let opts = options(dir.path());
    let recovery = moco::project::file::recovery_path(&opts.state_dir);
    std::fs::create_dir_all(&opts.state_dir).unwrap();
    let damaged = b"{\"format\": \"moco-studio-project\", \"version\": 1, \"settings\": {\"dur";
    std::fs::write(&recovery, damaged).unwrap();
    let mut ed = Editor::new(opts.clone(), Playback::silent());
    let msg = ed
        .messages
        .iter()
        .map(|m| m.text.clone())
        .collect::<Vec<_>>()
        .join("\n");
    assert!(msg.contains("recovery.moco") && msg.contains("moved aside"), "{msg}");
    assert!(ed.modal.is_none());
    ed.on_quit();
    let aside: Vec<PathBuf> = std::fs::read_dir(&opts.state_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("recovery.corrupt-")
        })
        .collect();
    assert_eq!(aside.len(), 1, "{aside:?}");
    let name = aside[0].file_name().unwrap().to_string_lossy().into_owned();
    // recovery.corrupt-YYYYmmdd-HHMMSS.moco
    assert_eq!(name.len(), "recovery.corrupt-20260101-000000.moco".len(), "{name}");
    assert!(msg.contains(&name), "the message says where it went: {msg}");
    assert_eq!(std::fs::read(&aside[0]).unwrap(), damaged, "kept byte for byte");
}

#[test]
fn project_settings_out_of_range_are_reported_and_seek_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let mut ed = Editor::new(options(dir.path()), Playback::silent());
    let good = dir.path().join("good.moco");
    assert!(ed.save_as(&good));
    let value: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&good).unwrap()).unwrap();
    let before = ed.doc.clone();
    let cases: [(&str, serde_json::Value, &str); 9] = [
        (
            "duration_secs",
            serde_json::json!(1e30),
            "settings.duration_secs is 1e30; allowed: 0.05 to 3600 s",
        ),
        (
            "duration_secs",
            serde_json::json!(-5.0),
            "settings.duration_secs is -5; allowed: 0.05 to 3600 s",
        ),
        (
            "duration_secs",
            serde_json::json!(1e7),
            "settings.duration_secs is 1e7; allowed: 0.05 to 3600 s",
        ),
        // JSON has no NaN; 1e39 overflows f32 to infinity.
        (
            "duration_secs",
            serde_json::json!(1e39),
            "settings.duration_secs is not a finite number",
        ),
        (
            "steps",
            serde_json::json!(1_000_000),
            "settings.steps is 1000000; allowed: 1 to 1000",
        ),
        (
            "gamma",
            serde_json::json!(-1.0),
            "settings.gamma is -1; allowed: 0 to 1",
        ),
        (
            "transition_secs",
            serde_json::json!(1e9),
            "settings.transition_secs is 1e9",
        ),
        ("smoothing_hz", serde_json::json!(12.0), "settings.smoothing_hz is 12"),
        (
            "cfg",
            serde_json::json!({"text": -1e30, "audio": 2.5, "trajectory": 2.5, "details": 2.0}),
            "settings.cfg.text is -1e30; allowed: 0 to 20",
        ),
    ];
    for (i, (field, v, want)) in cases.iter().enumerate() {
        let mut bad = value.clone();
        bad["settings"][*field] = v.clone();
        let path = dir.path().join(format!("bad {i}.moco"));
        let text = serde_json::to_string_pretty(&bad).unwrap();
        std::fs::write(&path, &text).unwrap();
        ed.open_path(&path);
        let msg = ed.messages.last().unwrap().text.clone();
        assert!(
            msg.contains(&format!("bad {i}.moco")) && msg.contains(want) && msg.contains("untouched"),
            "{msg}"
        );
        assert_eq!(ed.doc, before, "the open document stays");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
        // Opened at start as well: a message, no panic.
        let mut opts = options(dir.path());
        opts.open = Some(path.clone());
        let mut other = Editor::new(opts, Playback::silent());
        assert!(other.messages.iter().any(|m| m.text.contains(want)));
        other.assignment();
    }
    // A clip path near 1e19 m, as a hand-edited file might hold.
    let mut bad = value.clone();
    let path_track = bad["tracks"]
        .as_array()
        .unwrap()
        .iter()
        .position(|t| t["kind"] == "trajectory")
        .unwrap();
    bad["tracks"][path_track]["clips"] = serde_json::json!([{
        "id": 999, "start_secs": 0.0, "end_secs": 2.0,
        "content": {"kind": "trajectory", "points": [[0.0, 0.0], [1e19, 0.0]]}
    }]);
    let path = dir.path().join("far path.moco");
    std::fs::write(&path, serde_json::to_string(&bad).unwrap()).unwrap();
    ed.open_path(&path);
    let msg = ed.messages.last().unwrap().text.clone();
    assert!(
        msg.contains("far path.moco") && msg.contains("points[1] is 1e19; allowed: -10000 to 10000 m"),
        "{msg}"
    );

    for d in [f32::NAN, -5.0, 0.0, 1e30, f32::INFINITY] {
        ed.doc.settings.duration_secs = d;
        for secs in [f32::NAN, -1.0, 0.0, 5.0, 1e30, f32::NEG_INFINITY] {
            ed.seek(secs);
            assert!(ed.playhead_secs.is_finite() && ed.playhead_secs >= 0.0);
        }
    }
}

#[test]
fn regenerate_the_loop_region_keeps_the_rest_of_the_take_and_undo_restores_it() {
    let dir = tempfile::tempdir().unwrap();
    common::write_tiny_models(&dir.path().join("models"));
    let mut ed = Editor::new(options(dir.path()), Playback::silent());
    let text = ed.doc.tracks.iter().find(|t| t.kind == TrackKind::Text).unwrap().id;
    ed.add_text_clip(text, 0.0, 6.0, "a person walks forward");
    let mut s = ed.doc.settings.clone();
    s.duration_secs = 6.0;
    s.steps = 3;
    ed.apply(Command::SetSettings(s), None);
    let mut h = harness(ed);
    h.step();
    h.get_by_label("Generate").click();
    h.step();
    wait_for_worker(&mut h, Duration::from_secs(120));
    let first = h.state().doc.active_take().expect("a take").clone();
    // Shift+drag on the ruler is the loop region; regenerate 2–4 s of the take.
    h.state_mut().apply(Command::SetLoop(Some((2.0, 4.0))), None);
    h.step();
    h.get_by_label("Regenerate selection").click();
    h.step();
    assert!(h.state().worker.is_busy());
    wait_for_worker(&mut h, Duration::from_secs(120));
    let edited = h.state().doc.active_take().expect("an edited take").clone();
    assert_ne!(edited.id, first.id);
    assert!(edited.name.contains("2.0–4.0 s regenerated"), "{}", edited.name);
    assert!(!edited.kept);
    let (a, b) = (40, 80);
    let (m0, m1) = (&first.motion, &edited.motion);
    assert_eq!(m1.frame_count(), m0.frame_count());
    for f in (0..a).chain(b..m0.frame_count()) {
        assert_eq!(m1.frame_rotations(f), m0.frame_rotations(f), "frame {f}");
        assert_eq!(m1.root_translation[f], m0.root_translation[f]);
    }
    assert!((a + 4..b - 4).any(|f| m1.frame_rotations(f) != m0.frame_rotations(f)));
    // Undo brings the old take back as the active one.
    h.key_press_modifiers(Modifiers::COMMAND, egui::Key::Z);
    h.step();
    assert_eq!(h.state().doc.active_take().map(|t| t.id), Some(first.id));
    assert!(h.state().doc.take(edited.id).is_none());

    // Variations of the selected clip's span: three new takes, each its own seed.
    let clip = h.state().doc.tracks.iter().flat_map(|t| &t.clips).next().unwrap().id;
    h.state_mut().selection.insert(clip);
    h.state_mut().variation_count = 3;
    h.step();
    h.get_by_label("Variations ×3").click();
    h.step();
    wait_for_worker(&mut h, Duration::from_secs(240));
    let takes = &h.state().doc.takes;
    let variations: Vec<_> = takes.iter().filter(|t| t.name.contains("variation")).collect();
    assert_eq!(
        variations.len(),
        3,
        "{:?}",
        takes.iter().map(|t| &t.name).collect::<Vec<_>>()
    );
    let mut seeds: Vec<u64> = variations.iter().map(|t| t.seed).collect();
    seeds.dedup();
    assert_eq!(seeds.len(), 3);
    assert_ne!(variations[0].motion, variations[1].motion);
}

/// "Pin pose at playhead" captures rotations and world positions; the inspector's
/// *Pins* makes the key hold the positions alone (what the worker's scene gets), and
/// Ctrl+Z brings the rotations back.
#[test]
fn a_pinned_pose_can_hold_world_positions_and_undoes() {
    use moco::moco::scene::{ConditionKind, PosePin};
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(one_clip_editor(dir.path(), 4.0, 2));
    h.step();
    h.get_by_label("Generate").click();
    h.step();
    wait_for_worker(&mut h, Duration::from_secs(120));
    assert!(h.state().doc.active_take().is_some(), "{:?}", h.state().messages);
    h.state_mut().pin_pose_at(2.0, None);
    h.run_steps(2);
    assert!(!h.state().messages.iter().any(|m| m.error), "{:?}", h.state().messages);
    let key = |h: &Harness<Editor>| {
        let (scene, _) = h.state().doc.to_scene();
        scene
            .conditions
            .iter()
            .find_map(|c| match &c.kind {
                ConditionKind::Pose {
                    rotations, positions, ..
                } => Some((rotations.len(), positions.len())),
                _ => None,
            })
            .expect("a pose key in the scene")
    };
    assert_eq!(key(&h), (22, 0), "a pinned pose holds rotations by default");
    let clip = h.state().selected_clips()[0].clone();
    let ClipContent::Pose { positions, pin, .. } = &clip.content else {
        panic!("the pinned clip is selected");
    };
    assert_eq!((positions.len(), *pin), (22, PosePin::Rotations));
    h.get_by_label("Pins").click();
    h.run_steps(2);
    h.get_by_label("world positions").click();
    h.run_steps(2);
    assert_eq!(key(&h), (0, 22), "Pins: world positions");
    h.key_press_modifiers(Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(2);
    assert_eq!(key(&h), (22, 0), "undone");
}

/// The prompt field suggests phrases the text model knows, one click each (an undoable
/// edit), and says quietly when a word of the prompt is rare in its training text.
#[test]
fn the_prompt_field_suggests_known_phrases_and_hints_at_rare_words() {
    let dir = tempfile::tempdir().unwrap();
    let book_src = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/t2m/phrases.json");
    std::fs::create_dir_all(dir.path().join("models/t2m")).unwrap();
    std::fs::copy(&book_src, dir.path().join("models/t2m/phrases.json")).unwrap();
    let mut ed = Editor::new(options(dir.path()), Playback::silent());
    assert!(ed.phrases.is_some(), "the shipped phrase book loads");
    let text = ed.doc.tracks.iter().find(|t| t.kind == TrackKind::Text).unwrap().id;
    ed.add_text_clip(text, 0.0, 4.0, "a person juggles flaming torches");
    let clip = *ed.selection.iter().next().unwrap();
    let mut h = harness(ed);
    h.run_steps(3);
    assert!(
        h.query_by_label_contains("Few examples like this").is_some(),
        "a prompt with words the data lacks gets the hint"
    );
    assert!(
        h.query_by_label_contains("\"flaming\" is in").is_some(),
        "the hint names the word as written"
    );
    // The screen as a user sees it (docs/images/ with MOCO_UPDATE_DOCS=1).
    let shot = |name: &str| {
        if std::env::var_os("MOCO_UPDATE_DOCS").is_some() {
            PathBuf::from("docs/images").join(name)
        } else {
            Path::new(env!("CARGO_TARGET_TMPDIR")).join(name)
        }
    };
    h.render().unwrap().save(shot("editor_prompt_hint.png")).unwrap();
    // A prompt of known words: no hint, and its suggestions are the book's.
    let prompt = |h: &Harness<Editor>| match &h.state().doc.clip(clip).unwrap().1.content {
        ClipContent::Text { prompt } => prompt.clone(),
        _ => unreachable!(),
    };
    let mut c = h.state().doc.clip(clip).unwrap().1.clone();
    c.content = ClipContent::Text {
        prompt: "wave your right hand".into(),
    };
    h.state_mut().apply(Command::SetClip(c), None);
    h.run_steps(3);
    assert!(h.query_by_label_contains("Few examples like this").is_none());
    let advice = h.state().phrases.as_ref().unwrap().advise("wave your right hand", 4);
    assert!(!advice.suggestions.is_empty());
    assert!(advice.suggestions[0].contains("right hand"), "{:?}", advice.suggestions);
    h.render().unwrap().save(shot("editor_prompt_suggestions.png")).unwrap();
    h.get_by_label(&advice.suggestions[0]).click();
    h.run_steps(3);
    assert_eq!(prompt(&h), advice.suggestions[0]);
    h.key_press_modifiers(Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(2);
    assert_eq!(prompt(&h), "wave your right hand");
}

/// A generated text clip says which real capture it drew on (the shipped motion library
/// over tiny denoisers), and with Captures at 0 it draws on none.
#[test]
fn the_inspector_names_the_capture_a_text_clip_drew_on() {
    let dir = tempfile::tempdir().unwrap();
    common::write_tiny_models(&dir.path().join("models"));
    let lib = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/library");
    std::fs::create_dir_all(dir.path().join("models/library")).unwrap();
    for f in ["library.safetensors", "README.md"] {
        std::fs::copy(lib.join(f), dir.path().join("models/library").join(f)).unwrap();
    }
    let mut ed = Editor::new(options(dir.path()), Playback::silent());
    let text = ed.doc.tracks.iter().find(|t| t.kind == TrackKind::Text).unwrap().id;
    ed.add_text_clip(text, 0.0, 4.0, "crawls on hands and knees");
    let clip = *ed.selection.iter().next().unwrap();
    let mut s = ed.doc.settings.clone();
    s.duration_secs = 6.0;
    s.steps = 3;
    ed.apply(Command::SetSettings(s.clone()), None);
    let mut h = harness(ed);
    h.step();
    assert!(h.query_by_label_contains("drew on a real capture").is_none());
    h.get_by_label("Generate").click();
    h.step();
    wait_for_worker(&mut h, Duration::from_secs(120));
    assert!(h.state().doc.active_take().is_some());
    h.state_mut().selection = [clip].into_iter().collect();
    h.run_steps(3);
    let drawn = h.state().drawn.get(&clip).cloned().expect("the clip drew on a capture");
    assert!(drawn.caption.to_lowercase().contains("crawl"), "{drawn:?}");
    assert!(
        h.query_by_label_contains("drew on a real capture").is_some(),
        "the inspector does not say what the clip drew on"
    );
    // Captures 0: the next take is the model's alone.
    s.retrieval = 0.0;
    h.state_mut().apply(Command::SetSettings(s), None);
    h.state_mut().selection.clear();
    h.step();
    h.get_by_label("Generate").click();
    h.step();
    wait_for_worker(&mut h, Duration::from_secs(120));
    h.state_mut().selection = [clip].into_iter().collect();
    h.run_steps(3);
    assert!(h.state().drawn.is_empty());
    assert!(h.query_by_label_contains("drew on a real capture").is_none());
}

#[test]
fn a_state_folder_that_is_a_file_is_named_once_and_never_written() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = options(dir.path());
    // As with MOCO_STUDIO_HOME pointing at a file.
    opts.state_dir = dir.path().join("home-is-a-file");
    std::fs::write(&opts.state_dir, b"user's own file").unwrap();
    let mut ed = Editor::new(opts.clone(), Playback::silent());
    let errors =
        |ed: &Editor| -> Vec<String> { ed.messages.iter().filter(|m| m.error).map(|m| m.text.clone()).collect() };
    let texts = errors(&ed);
    assert_eq!(texts.len(), 1, "{texts:?}");
    assert!(
        texts[0].contains("home-is-a-file") && texts[0].contains("is a file, not a folder"),
        "{texts:?}"
    );
    assert!(
        !texts[0].contains("moved aside") && !texts[0].contains("damaged"),
        "{texts:?}"
    );
    assert!(ed.modal.is_none(), "no recovery is offered");
    let mut s = ed.doc.settings.clone();
    s.seed += 1;
    assert!(ed.apply(Command::SetSettings(s), None));
    ed.autosave(true);
    ed.autosave(true);
    assert_eq!(errors(&ed), texts, "autosave stays quiet after the first message");
    assert_eq!(std::fs::read(&opts.state_dir).unwrap(), b"user's own file");
}

#[test]
fn the_editor_removes_temp_files_of_killed_writes_at_start_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let opts = options(dir.path());
    std::fs::create_dir_all(&opts.state_dir).unwrap();
    // A process id that is not running, in our temp naming (fsio::unique).
    let pid = (4_000_000u32..)
        .find(|p| !Path::new(&format!("/proc/{p}")).exists())
        .unwrap();
    let stale = opts.state_dir.join(format!(".recovery.moco.{pid}-0-0000abcd.tmp"));
    std::fs::write(&stale, vec![0u8; 4096]).unwrap();
    let old = std::time::SystemTime::now() - Duration::from_secs(600);
    std::fs::File::options()
        .write(true)
        .open(&stale)
        .unwrap()
        .set_modified(old)
        .unwrap();
    let keep = opts.state_dir.join(".recovery.moco.notours.tmp");
    std::fs::write(&keep, b"x").unwrap();
    let ed = Editor::new(opts.clone(), Playback::silent());
    let texts: Vec<String> = ed.messages.iter().map(|m| m.text.clone()).collect();
    assert!(!stale.exists(), "the killed write's temp is gone");
    assert!(keep.exists(), "a file not of our naming stays");
    assert!(
        texts
            .iter()
            .any(|t| t.contains("removed 1 temporary file") && t.contains("state")),
        "{texts:?}"
    );
}

/// #37: the demo scene copied to a folder without its audio opens with every clip and
/// setting, the speech clip offline (hatched on the timeline, a Relink row in the
/// inspector); generating leaves it out and says so; Find in folder relinks it to the
/// file moved into a subfolder, and Ctrl+Z (or undo of the relink command the Relink…
/// dialog sends) takes the relink back.
#[test]
fn a_scene_without_its_audio_opens_offline_and_relinks_with_undo() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("copied");
    std::fs::create_dir_all(&root).unwrap();
    let scene = root.join("copied.scene.json");
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    std::fs::copy(assets.join("demo.scene.json"), &scene).unwrap();
    let missing = root.join("speech/beat2_scott_0_2_2_10s.wav");
    let mut opts = options(dir.path());
    opts.open = Some(scene.clone());
    let mut ed = Editor::new(opts, Playback::silent());
    let count = |ed: &Editor, kind: TrackKind| -> usize {
        ed.doc
            .tracks
            .iter()
            .filter(|t| t.kind == kind)
            .map(|t| t.clips.len())
            .sum()
    };
    assert_eq!((count(&ed, TrackKind::Text), count(&ed, TrackKind::Audio)), (3, 1));
    assert_eq!(ed.doc.settings.seed, 7);
    assert_eq!(ed.doc.settings.duration_secs, 20.0);
    assert!(
        ed.messages.iter().all(|m| !m.error),
        "opening is no error: {:?}",
        ed.messages
    );
    assert!(
        ed.messages
            .iter()
            .any(|m| m.text.contains("offline") && m.text.contains("beat2_scott_0_2_2_10s.wav")),
        "{:?}",
        ed.messages
    );
    let speech = ed.doc.tracks.iter().find(|t| t.kind == TrackKind::Audio).unwrap().clips[0].id;
    let file_of = |ed: &Editor| match &ed.doc.clip(speech).unwrap().1.content {
        ClipContent::Audio { file, .. } => file.clone(),
        _ => unreachable!(),
    };
    assert_eq!(file_of(&ed), missing);
    assert_eq!(ed.offline_clip_ids(), [speech].into_iter().collect());
    assert_eq!(
        ed.selection,
        [speech].into_iter().collect(),
        "the offline clip is selected"
    );
    // Generation runs without it, and says so naming the file.
    let (gen_scene, ids, left_out) = ed.generation_scene().unwrap();
    assert_eq!((gen_scene.conditions.len(), ids.len()), (3, 3));
    assert!(!ids.contains(&speech));
    assert_eq!(left_out.len(), 1);
    assert_eq!(left_out[0].path, missing);
    let mut h = harness(ed);
    h.run_steps(2);
    // (No models in this folder: the job itself fails, after the message.)
    h.state_mut().generate();
    wait_for_worker(&mut h, Duration::from_secs(60));
    assert!(
        h.state().messages.iter().any(|m| m
            .text
            .starts_with("generating without the offline speech clip beat2_scott_0_2_2_10s.wav")),
        "{:?}",
        h.state().messages
    );
    // The screen as it opened: the opening's message only.
    h.state_mut().messages.retain(|m| m.text.starts_with("offline"));
    h.run_steps(3);
    assert!(h.query_by_label("Relink…").is_some(), "the inspector offers Relink");
    assert!(h.query_by_label_contains("Offline: file not found").is_some());
    // The screen as a user sees it (docs/images/ with MOCO_UPDATE_DOCS=1).
    let shot = if std::env::var_os("MOCO_UPDATE_DOCS").is_some() {
        PathBuf::from("docs/images/editor_offline_audio_relink.png")
    } else {
        Path::new(env!("CARGO_TARGET_TMPDIR")).join("editor_offline_audio_relink.png")
    };
    h.render().unwrap().save(shot).unwrap();
    // Nothing of that name under the folder yet: Find in folder says where it looked.
    h.get_by_label("Find in folder").click();
    h.run_steps(2);
    assert_eq!(file_of(h.state()), missing);
    let said = h.state().messages.last().cloned().unwrap();
    assert!(
        said.error && said.text.contains("no file named beat2_scott_0_2_2_10s.wav") && said.text.contains("copied"),
        "{said:?}"
    );
    // The file moved into a subfolder: the search finds it and relinks.
    let moved = root.join("media/takes/beat2_scott_0_2_2_10s.wav");
    std::fs::create_dir_all(moved.parent().unwrap()).unwrap();
    std::fs::copy(assets.join("speech/beat2_scott_0_2_2_10s.wav"), &moved).unwrap();
    assert_eq!(moco::project::media::find_moved(&root, &missing), Some(moved.clone()));
    h.get_by_label("Find in folder").click();
    h.run_steps(3);
    assert_eq!(file_of(h.state()), moved);
    assert!(h.state_mut().offline_clip_ids().is_empty());
    assert!(h.query_by_label("Relink…").is_none(), "online again: no Relink row");
    assert_eq!(
        h.state().scene().unwrap().0.conditions.len(),
        4,
        "generated with its speech"
    );
    // Ctrl+Z takes the relink back.
    h.key_press_modifiers(Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(2);
    assert_eq!(file_of(h.state()), missing);
    assert_eq!(h.state_mut().offline_clip_ids(), [speech].into_iter().collect());
    // The command the Relink… dialog sends, through the one handler, and its undo.
    let relink = Command::RelinkMedia {
        from: missing.clone(),
        to: moved.clone(),
    };
    assert!(h.state_mut().apply(relink, None));
    h.run_steps(2);
    assert_eq!(file_of(h.state()), moved);
    h.key_press_modifiers(Modifiers::COMMAND, egui::Key::Z);
    h.run_steps(2);
    assert_eq!(file_of(h.state()), missing);
    // A relink onto a file that is not there either is refused, naming both.
    let nowhere = root.join("nowhere.wav");
    assert!(!h.state_mut().apply(
        Command::RelinkMedia {
            from: missing.clone(),
            to: nowhere
        },
        None
    ));
    let said = h.state().messages.last().cloned().unwrap();
    assert!(
        said.text.contains("nowhere.wav") && said.text.contains("pick an existing file"),
        "{said:?}"
    );
    assert_eq!(file_of(h.state()), missing);
}

/// The joints of the take at `secs` on the view as drawn last frame: (their top-to-bottom
/// extent over the view's height, whether all of them are inside the view).
fn character_on_screen(h: &Harness<moco::app::EditorApp>, secs: f32) -> (f32, bool) {
    let ed = &h.state().editor;
    let take = &ed.doc.active_take().expect("a take").motion;
    let pose = moco::app::preview::pose_at(take, &moco::body::Skeleton::rest(), secs);
    let v = ed.viewport.as_ref().expect("the 3D view");
    let rect = v.view_rect().expect("the view was drawn");
    let size = glam::Vec2::new(rect.width(), rect.height());
    let px: Vec<glam::Vec2> = pose
        .positions
        .iter()
        .map(|p| v.camera().project(*p, size).expect("in front of the camera"))
        .collect();
    let (top, bottom) = px
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), p| (a.min(p.y), b.max(p.y)));
    let inside = px
        .iter()
        .all(|p| (0.0..=size.x).contains(&p.x) && (0.0..=size.y).contains(&p.y));
    ((bottom - top) / size.y, inside)
}

/// #35: after Generate on the demo scene (shipped models, a 20 s walk that turns), the 3D
/// view shows the character large and follows it while the take plays, without the
/// camera being touched; "Frame" (F) then shows the whole take's root path, and stops
/// following so it stays framed.
#[test]
fn after_generate_the_view_follows_the_character_large_and_f_frames_the_whole_take() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut opts = options(dir.path());
    opts.models_dir = root.join("models");
    opts.open = Some(root.join("assets/demo.scene.json"));
    let mut h = Harness::builder()
        .with_size([1400.0, 900.0])
        .with_step_dt(1.0 / 60.0)
        .wgpu()
        .build_eframe(|cc| {
            let mut ed = Editor::new(opts, Playback::silent());
            ed.attach_viewport(cc.wgpu_render_state.as_ref().expect("kittest's wgpu renderer"));
            moco::app::EditorApp::new(ed, None)
        });
    h.run_steps(2);
    assert!(h.state().editor.viewport.is_some(), "{:?}", h.state().editor.messages);
    h.get_by_label("Generate").click();
    h.step();
    let start = Instant::now();
    while h.state().editor.worker.is_busy() {
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "generating the demo took too long"
        );
        std::thread::sleep(Duration::from_millis(20));
        h.step();
    }
    h.run_steps(2);
    let take = h.state().editor.doc.active_take().expect("a take").motion.clone();
    let travel = take
        .root_translation
        .iter()
        .map(|t| t.truncate().distance(take.root_translation[0].truncate()))
        .fold(0.0f32, f32::max);
    assert!(travel > 3.0, "the demo walks: {travel} m");
    // Along the take, as it plays: large and whole in view.
    for secs in [0.0, 4.0, 8.0, 12.0, 16.0, 19.5] {
        h.state_mut().editor.seek(secs);
        h.run_steps(2);
        let (height, inside) = character_on_screen(&h, secs);
        assert!(
            height >= 0.25 && inside,
            "at {secs} s: {height} of the view's height, inside {inside}"
        );
    }
    // F over the view: every root position of the take in view, and it stays framed
    // while the playhead moves.
    let rect = h.state().editor.viewport.as_ref().unwrap().view_rect().unwrap();
    h.event(Event::PointerMoved(rect.center()));
    h.key_press(egui::Key::F);
    h.step();
    let framed = *h.state().editor.viewport.as_ref().unwrap().camera();
    h.state_mut().editor.seek(2.0);
    h.run_steps(2);
    let v = h.state().editor.viewport.as_ref().unwrap();
    assert_eq!(*v.camera(), framed, "F's frame is kept, not followed away");
    let size = glam::Vec2::new(rect.width(), rect.height());
    for t in &take.root_translation {
        let p = v.camera().project(*t, size).expect("in front of the camera");
        assert!(
            (0.0..=size.x).contains(&p.x) && (0.0..=size.y).contains(&p.y),
            "{t} at {p} is outside the {size} view"
        );
    }
}

/// Live editing (#35): a text clip dragged 1 s later regenerates only the span it left
/// and the span it reached, with the take's own seed, into the same take; frames
/// outside that span are identical; Ctrl+Z restores the clip and the take together and
/// starts nothing; a newer edit cancels a live job still running; a whole-take change
/// (the length) waits for Generate.
#[test]
fn a_dragged_clip_regenerates_its_span_live_and_undo_restores_clip_and_take() {
    let dir = tempfile::tempdir().unwrap();
    common::write_tiny_models(&dir.path().join("models"));
    let mut ed = Editor::new(options(dir.path()), Playback::silent());
    let text = ed.doc.tracks.iter().find(|t| t.kind == TrackKind::Text).unwrap().id;
    ed.add_text_clip(text, 0.0, 6.0, "a person walks forward");
    ed.add_text_clip(text, 8.0, 3.0, "a person waves the right hand");
    let mut s = ed.doc.settings.clone();
    s.duration_secs = 16.0;
    s.steps = 3;
    ed.apply(Command::SetSettings(s), None);
    let mut h = harness(ed);
    h.step();
    assert!(h.state().live.enabled, "live editing is on by default");
    h.get_by_label("Live");
    h.get_by_label("Generate").click();
    h.step();
    wait_for_worker(&mut h, Duration::from_secs(120));
    let first = h.state().doc.active_take().expect("a take").clone();
    assert!(!h.state().worker.is_busy(), "a fresh take started a live job");

    // Drag the wave 1 s later with the pointer.
    let row = text_row(h.state());
    let wave = |ed: &Editor| {
        ed.doc.tracks[row]
            .clips
            .iter()
            .find(|c| c.start_secs > 7.0)
            .unwrap()
            .clone()
    };
    let (from, to) = (at(&h, row, 9.5), at(&h, row, 10.5));
    drag(&mut h, from, to);
    let moved = wave(h.state());
    assert!(
        (moved.start_secs - 9.0).abs() < 0.06,
        "the clip moved to {}",
        moved.start_secs
    );
    assert!(h.state().worker.is_live(), "releasing the drag started a live job");
    wait_for_worker(&mut h, Duration::from_secs(120));
    let live = h.state().doc.active_take().unwrap().clone();
    assert_eq!(live.id, first.id, "the live result is the same take, not a new one");
    assert_eq!(h.state().doc.takes.len(), 1);
    let (a, b) = (
        (8.0 * 20.0) as usize,
        ((moved.end_secs * 20.0).round() as usize).min(320),
    );
    let (m0, m1) = (&first.motion, &live.motion);
    assert_eq!(m1.frame_count(), m0.frame_count());
    for f in (0..a).chain(b..m0.frame_count()) {
        assert_eq!(
            m1.frame_rotations(f),
            m0.frame_rotations(f),
            "frame {f} outside {a}..{b} changed"
        );
        assert_eq!(m1.root_translation[f], m0.root_translation[f], "frame {f}");
    }
    assert!(
        (a + 4..b - 4).any(|f| m1.frame_rotations(f) != m0.frame_rotations(f)),
        "nothing was regenerated"
    );
    assert!(h.state().messages.iter().any(|m| m.text.starts_with("live:")));

    // One undo step: the clip and the take come back together, and nothing restarts.
    h.key_press_modifiers(Modifiers::COMMAND, egui::Key::Z);
    h.step();
    h.step();
    assert!((wave(h.state()).start_secs - 8.0).abs() < 1e-4);
    assert!(std::sync::Arc::ptr_eq(
        &h.state().doc.active_take().unwrap().motion,
        &first.motion
    ));
    assert!(
        !h.state().worker.is_busy(),
        "undo to the take's own scene started a job"
    );
    // Redo brings the live result back with its clip.
    h.key_press_modifiers(Modifiers::COMMAND | Modifiers::SHIFT, egui::Key::Z);
    h.step();
    h.step();
    assert!(std::sync::Arc::ptr_eq(
        &h.state().doc.active_take().unwrap().motion,
        &live.motion
    ));
    assert!(!h.state().worker.is_busy());

    // Two edits in a row: the second cancels the first's job; one result, for both.
    let id = wave(h.state()).id;
    h.state_mut().apply(
        Command::MoveClips {
            ids: vec![id],
            delta_secs: 1.0,
        },
        None,
    );
    h.step();
    assert!(h.state().worker.is_live());
    let mut c = wave(h.state());
    c.content = ClipContent::Text {
        prompt: "a person jumps".into(),
    };
    h.state_mut().apply(Command::SetClip(c), None);
    h.step();
    wait_for_worker(&mut h, Duration::from_secs(120));
    let both = h.state().doc.active_take().unwrap().clone();
    for f in (0..(9.0 * 20.0) as usize).chain((13.0 * 20.0) as usize..320) {
        assert_eq!(
            both.motion.frame_rotations(f),
            live.motion.frame_rotations(f),
            "frame {f}"
        );
    }
    assert_ne!(both.motion, live.motion);
    // Undone, the prompt is back; the take is as it was before that step (made for the
    // clip at 9 s, the first move's job having been cancelled), so it is brought up to
    // date live again.
    h.key_press_modifiers(Modifiers::COMMAND, egui::Key::Z);
    h.step();
    assert!(matches!(&wave(h.state()).content, ClipContent::Text { prompt } if prompt.contains("waves")));
    wait_for_worker(&mut h, Duration::from_secs(120));

    // The length is the whole take's: the take waits for Generate, and says so.
    let before = h.state().doc.active_take().unwrap().motion.clone();
    let mut s = h.state().doc.settings.clone();
    s.duration_secs = 18.0;
    h.state_mut().apply(Command::SetSettings(s), None);
    h.step();
    h.step();
    assert!(!h.state().worker.is_busy());
    assert!(
        h.state().live.waiting.as_deref().is_some_and(|w| w.contains("length")),
        "{:?}",
        h.state().live.waiting
    );
    assert!(std::sync::Arc::ptr_eq(
        &h.state().doc.active_take().unwrap().motion,
        &before
    ));
}
