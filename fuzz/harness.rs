//! Coverage-free mutational fuzzing of the readers of user files, on stable Rust (the
//! nightly toolchain here has no cargo-fuzz and building the whole dependency tree with
//! sanitizer coverage does not fit this machine). Shared by `examples/fuzz.rs` (the
//! command) and `tests/fuzz_smoke.rs` (a short run in the test suite).
//!
//! Each target takes the bytes of a file and runs the reader the program runs on it,
//! and what the program does next with what it read (retargeting, timeline, export,
//! re-parsing what it saves). An input fails when the reader panics, an invariant of the
//! result does not hold (the `invariant!` panics below), one allocation asks for more
//! than 1 GiB, or it takes more than a second. Inputs come from a seeded, deterministic
//! mutator (bit flips, interesting integers, inserts, deletes, splices between corpus
//! files, dictionary tokens, and number rewrites for text formats) over the corpus in
//! fuzz/corpus/<target>/; an input whose error message is of a kind not seen before
//! joins the live corpus, a cheap stand-in for coverage feedback.

#![allow(dead_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use moco::body::Skeleton;
use moco::motion::Motion;

/// One allocation larger than this is a finding.
pub const OVERSIZE_BYTES: usize = 1 << 30;
/// One allocation larger than this is refused outright (the process then aborts and
/// the supervisor keeps the input), so a bug cannot take the machine's memory.
pub const REFUSE_BYTES: usize = 4 << 30;
/// An input that takes longer than this is a finding (a hang).
pub const SLOW: Duration = Duration::from_secs(1);
/// An input still running after this is a hang that never returns: the process exits
/// and the supervisor keeps the input.
pub const HANG_KILL: Duration = Duration::from_secs(15);
/// Longest input the mutator makes.
pub const MAX_LEN: usize = 256 << 10;
/// Most inputs kept to mutate in one run.
pub const MAX_LIVE_CORPUS: usize = 4096;
/// Most files and bytes a corpus folder grows to, and the largest file it takes.
pub const MAX_CORPUS_FILES: usize = 120;
pub const MAX_CORPUS_BYTES: u64 = 1 << 20;
pub const MAX_CORPUS_FILE_BYTES: usize = 64 << 10;

// ---------------------------------------------------------------- allocation tracking

thread_local! {
    /// The largest single allocation asked for on this thread since the last reset.
    static BIGGEST: Cell<usize> = const { Cell::new(0) };
}

/// Print where each allocation over [`OVERSIZE_BYTES`] comes from (replays only).
pub static TRACE_OVERSIZE: AtomicBool = AtomicBool::new(false);

thread_local! {
    static IN_TRACE: Cell<bool> = const { Cell::new(false) };
}

fn note(size: usize) {
    let _ = BIGGEST.try_with(|b| {
        if size > b.get() {
            b.set(size)
        }
    });
    if size > OVERSIZE_BYTES && TRACE_OVERSIZE.load(Ordering::Relaxed) && !IN_TRACE.with(|t| t.replace(true)) {
        eprintln!(
            "allocation of {size} bytes:\n{}",
            std::backtrace::Backtrace::force_capture()
        );
        IN_TRACE.with(|t| t.set(false));
    }
}

/// The system allocator, noting the largest request per thread and refusing requests
/// over [`REFUSE_BYTES`]. Install it in a binary with `#[global_allocator]`.
pub struct CountingAlloc;

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        if layout.size() > REFUSE_BYTES {
            return std::ptr::null_mut();
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        if layout.size() > REFUSE_BYTES {
            return std::ptr::null_mut();
        }
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        if new_size > REFUSE_BYTES {
            return std::ptr::null_mut();
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn take_biggest() -> usize {
    BIGGEST.try_with(|b| b.replace(0)).unwrap_or(0)
}

// ---------------------------------------------------------------- targets

/// What the targets share, built once: the rest skeleton, a short take, the fixture rig.
pub struct Ctx {
    skeleton: Skeleton,
    take: Motion,
    rig: Option<moco::export::rig::Rig>,
}

impl Ctx {
    pub fn new() -> Ctx {
        let frames = 3;
        let take = Motion {
            fps: 30.0,
            local_rotations: vec![glam::Quat::IDENTITY; frames * moco::body::JOINT_COUNT],
            root_translation: (0..frames)
                .map(|i| glam::Vec3::new(0.0, 0.05 * i as f32, 0.9))
                .collect(),
            expressions: vec![0.0; frames * moco::motion::EXPRESSION_COUNT],
            has_details: false,
        };
        let rig = moco::export::rig::Rig::load(&repo().join("tests/fixtures/rigs/RobotExpressive.glb")).ok();
        Ctx {
            skeleton: Skeleton::rest(),
            take,
            rig,
        }
    }
}

impl Default for Ctx {
    fn default() -> Self {
        Ctx::new()
    }
}

/// The checkout (corpus and fixtures are found from it).
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A reader under test: `run` returns the reader's error for inputs it refuses and
/// panics (through `invariant!`) where a result breaks a promise.
pub struct Target {
    pub name: &'static str,
    /// Extension of corpus and crash files.
    pub ext: &'static str,
    /// Text formats get line and number mutations.
    pub text: bool,
    pub dict: &'static [&'static str],
    pub run: fn(&Ctx, &[u8]) -> Result<(), String>,
    /// A mutator that knows the format (`rig_mutate`); `None` when it cannot mutate an
    /// input, and for the other targets, which get the byte mutator.
    pub structured: Option<Mutator>,
}

/// A target's own mutator: a mutant of the first input (the second is another corpus
/// input to graft from), or `None` when it cannot read the first.
pub type Mutator = fn(&[u8], &[u8], &mut Rng) -> Option<Vec<u8>>;

macro_rules! invariant {
    ($cond:expr, $($msg:tt)*) => {
        let holds: bool = $cond;
        if !holds {
            panic!("invariant: {}", format!($($msg)*));
        }
    };
}

fn text_of(data: &[u8]) -> std::borrow::Cow<'_, str> {
    String::from_utf8_lossy(data)
}

fn loaded_motion_is_valid(m: &Motion, what: &str) {
    let v = m.validate(what);
    invariant!(v.is_ok(), "{what} loaded a take that fails its own check: {v:?}");
    invariant!(
        m.frame_count() <= moco::limits::MAX_FRAMES,
        "{what} loaded {} frames",
        m.frame_count()
    );
}

fn bvh(cx: &Ctx, data: &[u8]) -> Result<(), String> {
    use moco::motion::retarget::{retarget_bvh, SourceMap, UpAxis};
    let b = moco::motion::bvh::Bvh::parse(&text_of(data), "fuzz.bvh").map_err(|e| e.to_string())?;
    let map = SourceMap::from_names(&b).map_err(|e| e.to_string())?;
    let m = retarget_bvh(&b, &map, &cx.skeleton, UpAxis::Auto).map_err(|e| e.to_string())?;
    loaded_motion_is_valid(&m, "bvh");
    Ok(())
}

fn npz(cx: &Ctx, data: &[u8]) -> Result<(), String> {
    use moco::motion::npz::{take_from_arrays, TAKE_ARRAYS};
    let arrays =
        moco::body::npy::read_npz_from(Cursor::new(data), "fuzz.npz", &TAKE_ARRAYS).map_err(|e| e.to_string())?;
    let m = take_from_arrays(&arrays, "fuzz.npz").map_err(|e| e.to_string())?;
    loaded_motion_is_valid(&m, "npz");
    let g = m.grounded(&cx.skeleton);
    invariant!(
        g.root_translation.iter().all(|t| t.is_finite()),
        "grounding made a root translation non-finite"
    );
    Ok(())
}

/// Separates the `.npy` entries of an `npy` input, in [`moco::motion::npz::TAKE_ARRAYS`]
/// order: the entries without the zip around them, so mutations reach the array
/// headers and data instead of failing the archive's checksums.
pub const NPY_SEPARATOR: &[u8] = b"\n=NPY=\n";

fn npy(cx: &Ctx, data: &[u8]) -> Result<(), String> {
    use moco::motion::npz::{parse_npy, take_from_arrays, TAKE_ARRAYS};
    let mut arrays = Vec::new();
    let mut rest = data;
    for name in TAKE_ARRAYS {
        if rest.is_empty() {
            break;
        }
        let (part, next) = match find(rest, NPY_SEPARATOR) {
            Some(i) => (&rest[..i], &rest[i + NPY_SEPARATOR.len()..]),
            None => (rest, &rest[rest.len()..]),
        };
        rest = next;
        if !part.is_empty() {
            arrays.push((name.to_string(), parse_npy(part, name).map_err(|e| e.to_string())?));
        }
    }
    let m = take_from_arrays(&arrays, "fuzz.npz").map_err(|e| e.to_string())?;
    loaded_motion_is_valid(&m, "npy");
    let _ = m.grounded(&cx.skeleton);
    Ok(())
}

/// The extension the audio reader would see: by magic number, as a file would be named.
fn audio_ext(data: &[u8]) -> &'static str {
    match data.get(..4) {
        Some(b"RIFF") => "wav",
        Some(b"fLaC") => "flac",
        Some(b"OggS") => "ogg",
        _ => "mp3",
    }
}

fn audio(_: &Ctx, data: &[u8]) -> Result<(), String> {
    let ext = audio_ext(data);
    let path = PathBuf::from(format!("fuzz.{ext}"));
    let clip = moco::encode::audio::decode_audio_bytes(data.to_vec(), ext, &path).map_err(|e| e.to_string())?;
    invariant!(!clip.samples.is_empty(), "{ext}: an empty clip was accepted");
    invariant!(
        clip.samples.iter().all(|s| s.is_finite()),
        "{ext}: decoded samples are not finite"
    );
    invariant!(
        clip.duration_secs() <= moco::limits::MAX_DURATION_SECS + 1.0,
        "{ext}: {} s of audio accepted",
        clip.duration_secs()
    );
    Ok(())
}

fn scene(_: &Ctx, data: &[u8]) -> Result<(), String> {
    let path = repo().join("fuzz/corpus/scene/fuzz.scene.json");
    let s = moco::moco::scene::Scene::parse(&text_of(data), &path).map_err(|e| e.to_string())?;
    timeline_covers(&s);
    // A scene opened in the editor becomes a project, which must save and read back.
    let p = moco::project::Project::from_scene(&s);
    let v = p.validate();
    invariant!(v.is_ok(), "a valid scene makes an invalid project: {v:?}");
    round_trip(&p, "scene");
    Ok(())
}

/// The timeline assigns every frame of the scene.
fn timeline_covers(s: &moco::moco::scene::Scene) {
    let a = moco::moco::timeline::resolve(s, moco::moco::timeline::Modalities::All);
    let frames = s.frames();
    invariant!(
        a.body.len() == frames,
        "timeline of {} frames for {frames}",
        a.body.len()
    );
}

fn round_trip(p: &moco::project::Project, what: &str) {
    let path = repo().join("fuzz/corpus/project/fuzz.moco");
    let json = moco::project::file::to_json(p, &path, None);
    invariant!(json.is_ok(), "{what}: the project does not serialise: {json:?}");
    if let Ok(json) = json {
        let back = moco::project::file::parse(&json, &path);
        invariant!(
            back.is_ok(),
            "{what}: the saved project does not read back: {:?}",
            back.err()
        );
    }
}

fn project(_: &Ctx, data: &[u8]) -> Result<(), String> {
    let path = repo().join("fuzz/corpus/project/fuzz.moco");
    let (p, _) = moco::project::file::parse(&text_of(data), &path).map_err(|e| e.to_string())?;
    let (s, _) = p.to_scene();
    let v = s.validate();
    // Audio files named in the project need not exist, and a clip may run past the
    // scene's end (shortening the scene in the editor leaves it there; generating then
    // says so); everything else the scene check refuses, the project check must refuse.
    invariant!(
        v.is_ok()
            || v.as_ref()
                .is_err_and(|e| e.contains("audio file not found") || e.contains("lies outside the scene")),
        "a valid project makes an invalid scene: {v:?}"
    );
    timeline_covers(&s);
    round_trip(&p, "project");
    Ok(())
}

fn rig(cx: &Ctx, data: &[u8]) -> Result<(), String> {
    use moco::export::rig::{retargeted_glb_bytes, BoneMap, Rig};
    let r = Rig::from_glb_bytes(data, "fuzz.glb").map_err(|e| e.to_string())?;
    let _ = r.bone_names();
    let map = BoneMap::auto(&r).map_err(|e| e.to_string())?;
    let options = moco::export::gltf::GltfOptions::default();
    let glb = retargeted_glb_bytes(&r, &map, &cx.take, &options).map_err(|e| e.to_string())?;
    // What the export wrote must read back as a rig.
    let back = Rig::from_glb_bytes(&glb, "exported.glb");
    invariant!(back.is_ok(), "the exported rig does not read back: {:?}", back.err());
    Ok(())
}

#[path = "rig_mutate.rs"]
pub mod rig_mutate;

/// The structured mutator of `rig_mutate` (a panic in it is the harness's, not the
/// program's: such an input falls back to the byte mutator).
fn rig_structured(base: &[u8], other: &[u8], rng: &mut Rng) -> Option<Vec<u8>> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        rig_mutate::mutate_rig(base, other, rng)
    }))
    .ok()
    .flatten()
}

/// A rig after semantic mutations (see rig_mutate.rs), through what the program runs on
/// it: load, automatic bone map, the retargeted export, and the export read back. A rig
/// that was accepted must export to a GLB that passes the export's final check (finite
/// accessor floats, indices in bounds, one parent per node), which the export runs on its
/// own bytes, and that reads back as a rig with its nodes; the export refusing its own output (`CHECK_FAILED`) or making
/// invalid glTF means the rig's checks let something through.
fn rig_mutate(cx: &Ctx, data: &[u8]) -> Result<(), String> {
    use moco::export::glb_check::CHECK_FAILED;
    use moco::export::rig::{retargeted_glb_bytes, BoneMap, Rig};
    let r = Rig::from_glb_bytes(data, "fuzz.glb").map_err(|e| e.to_string())?;
    let _ = r.bone_names();
    let map = BoneMap::auto(&r).map_err(|e| e.to_string())?;
    let options = moco::export::gltf::GltfOptions::default();
    let glb = match retargeted_glb_bytes(&r, &map, &cx.take, &options) {
        Ok(g) => g,
        Err(e) => {
            let e = e.to_string();
            invariant!(
                !e.contains(CHECK_FAILED) && !e.contains("is not valid glTF"),
                "an accepted rig exported to a broken GLB: {e}"
            );
            return Err(e);
        }
    };
    // The export ran `check_glb` on these very bytes (finite floats, indices in bounds)
    // and would have refused them with `CHECK_FAILED` (above) instead of returning them.
    let back = Rig::from_glb_bytes(&glb, "exported.glb");
    invariant!(back.is_ok(), "the exported rig does not read back: {:?}", back.err());
    if let Ok(back) = back {
        invariant!(
            back.nodes.len() == r.nodes.len(),
            "the export has {} nodes, the rig {}",
            back.nodes.len(),
            r.nodes.len()
        );
    }
    Ok(())
}

fn bone_map(cx: &Ctx, data: &[u8]) -> Result<(), String> {
    use moco::export::rig::{retarget, BoneMap};
    let map = BoneMap::from_json(&text_of(data), "fuzz.bone_map.json").map_err(|e| e.to_string())?;
    let _ = map.unmapped();
    let _ = map.to_json();
    let Some(rig) = &cx.rig else {
        return Err("no fixture rig".into());
    };
    map.check(rig, "fuzz.bone_map.json").map_err(|e| e.to_string())?;
    let options = moco::export::gltf::GltfOptions::default();
    retarget(rig, &map, &cx.take, &options).map_err(|e| e.to_string())?;
    Ok(())
}

const BVH_DICT: &[&str] = &[
    "HIERARCHY",
    "ROOT",
    "JOINT",
    "End Site",
    "{",
    "}",
    "OFFSET",
    "CHANNELS",
    "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    "CHANNELS 3 Zrotation Xrotation Yrotation",
    "Xrotation",
    "Yposition",
    "MOTION",
    "Frames:",
    "Frame Time:",
    "\n",
    " ",
    "Hips",
    "LeftUpLeg",
    "Spine",
    "Head",
];
const JSON_DICT: &[&str] = &[
    "{", "}", "[", "]", ",", ":", "\"", "null", "true", "false", "{}", "[]", "\"\"", "\\u0000", "\\\"",
];
const SCENE_DICT: &[&str] = &[
    "\"version\":",
    "\"duration_secs\":",
    "\"steps\":",
    "\"cfg\":",
    "\"gain\":",
    "\"offset_secs\":",
    "\"transition_secs\":",
    "\"gamma\":",
    "\"smoothing_hz\":",
    "\"loop\": true",
    "\"start_secs\":",
    "\"end_secs\":",
    "\"points\": [[0,0],[1e19,0]]",
    "\"parts\": [\"left_arm\"]",
    "\"kind\":",
    "\"text\"",
    "\"trajectory\"",
    "\"waypoint\"",
    "\"pose\"",
    "\"effector\"",
    "\"audio\"",
    "\"heading_deg\":",
    "\"frame_idx\":",
    "\"variant\": \"combine-last\"",
];
const PROJECT_DICT: &[&str] = &[
    "\"settings\":",
    "\"tracks\":",
    "\"takes\":",
    "\"clips\":",
    "\"muted\": true",
    "\"id\":",
    "\"fps\":",
    "\"frames\":",
    "\"duration_secs\":",
    "\"steps\":",
    "\"cfg\":",
    "\"gain\":",
    "\"start_secs\":",
    "\"end_secs\":",
    "\"version\":",
    "\"recovery_of\":",
    "\"active_take\":",
];
const BONE_MAP_DICT: &[&str] = &[
    "\"version\": 1",
    "\"bones\":",
    "\"pelvis\": \"Hips\"",
    "\"left_wrist\":",
    "\"right_thumb3\":",
    "\"Hips\"",
    "\"Head\"",
    "\"ShoulderL\"",
    "\"Torso\"",
];
const BIN_DICT: &[&str] = &[
    "\u{93}NUMPY",
    "'descr': '<f4'",
    "'descr': '<f8'",
    "'shape': (",
    "'fortran_order': True",
    "PK\u{3}\u{4}",
    "PK\u{1}\u{2}",
    "PK\u{5}\u{6}",
    "poses.npy",
    "RIFF",
    "WAVE",
    "fmt ",
    "data",
    "fLaC",
    "OggS",
    "ID3",
    "Xing",
    "LAME",
    "glTF",
    "JSON",
    "BIN\u{0}",
    "\"nodes\":",
    "\"children\":",
    "\"skins\":",
    "\"joints\":",
    "\"accessors\":",
    "\"bufferViews\":",
    "\"inverseBindMatrices\":",
];

pub fn targets() -> Vec<Target> {
    vec![
        Target {
            name: "bvh",
            ext: "bvh",
            text: true,
            dict: BVH_DICT,
            run: bvh,
            structured: None,
        },
        Target {
            name: "npz",
            ext: "npz",
            text: false,
            dict: BIN_DICT,
            run: npz,
            structured: None,
        },
        Target {
            name: "npy",
            ext: "npy",
            text: false,
            dict: BIN_DICT,
            run: npy,
            structured: None,
        },
        Target {
            name: "audio",
            ext: "audio",
            text: false,
            dict: BIN_DICT,
            run: audio,
            structured: None,
        },
        Target {
            name: "scene",
            ext: "json",
            text: true,
            dict: SCENE_DICT,
            run: scene,
            structured: None,
        },
        Target {
            name: "project",
            ext: "moco",
            text: true,
            dict: PROJECT_DICT,
            run: project,
            structured: None,
        },
        Target {
            name: "rig",
            ext: "glb",
            text: false,
            dict: BIN_DICT,
            run: rig,
            structured: None,
        },
        Target {
            name: "bone_map",
            ext: "json",
            text: true,
            dict: BONE_MAP_DICT,
            run: bone_map,
            structured: None,
        },
        Target {
            name: "rig_mutate",
            ext: "glb",
            text: false,
            dict: BIN_DICT,
            run: rig_mutate,
            structured: Some(rig_structured),
        },
    ]
}

pub fn target(name: &str) -> Option<Target> {
    targets().into_iter().find(|t| t.name == name)
}

// ---------------------------------------------------------------- mutation

/// SplitMix64: small, fast and the same on every machine.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `0..n` (0 when `n` is 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
    /// Uniform below `rare` one time in `one_in`, below `usual` otherwise.
    fn below_either(&mut self, one_in: usize, rare: usize, usual: usize) -> usize {
        let n = if self.below(one_in) == 0 { rare } else { usual };
        self.below(n)
    }
    fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }
}

const INTERESTING_U64: &[u64] = &[
    0,
    1,
    2,
    3,
    7,
    8,
    16,
    55,
    64,
    100,
    127,
    128,
    255,
    256,
    1000,
    1024,
    4096,
    32767,
    32768,
    65535,
    65536,
    432_000,
    1 << 20,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    1 << 32,
    (1 << 32) + 1,
    1 << 40,
    0x7fff_ffff_ffff_ffff,
    0x8000_0000_0000_0000,
    u64::MAX,
    u64::MAX - 1,
];

const INTERESTING_NUMBERS: &[&str] = &[
    "0",
    "-0",
    "1",
    "-1",
    "2",
    "0.0",
    "0.5",
    "1.5",
    "-5",
    "20",
    "20.01",
    "16",
    "16.01",
    "0.05",
    "0.049",
    "0.001",
    "0.0009",
    "1000",
    "1001",
    "1024",
    "1025",
    "3600",
    "3600.01",
    "432000",
    "432001",
    "100000",
    "1e7",
    "1e19",
    "1e30",
    "-1e30",
    "1e38",
    "3.4e38",
    "1e39",
    "-1e39",
    "1e308",
    "1e309",
    "1e-9",
    "-1e-9",
    "1e-45",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "Infinity",
    "65535",
    "65536",
    "2147483647",
    "-2147483648",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "18446744073709551615",
    "18446744073709551616",
    "99999999999999999999999999",
];

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    if needle.is_empty() || hay.len() < needle.len() {
        return None;
    }
    hay.windows(needle.len()).position(|w| w == needle)
}

/// The span of the number nearest after `from` (digits, signs, `.`, `e`), if any.
fn number_at(d: &[u8], from: usize) -> Option<(usize, usize)> {
    let start = (from..d.len()).find(|&i| d[i].is_ascii_digit())?;
    let mut a = start;
    while a > 0 && matches!(d[a - 1], b'-' | b'+' | b'.' | b'0'..=b'9') {
        a -= 1;
    }
    let mut b = start;
    while b < d.len() && matches!(d[b], b'-' | b'+' | b'.' | b'e' | b'E' | b'0'..=b'9') {
        b += 1;
    }
    Some((a, b))
}

fn line_spans(d: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut a = 0;
    for (i, &c) in d.iter().enumerate() {
        if c == b'\n' {
            out.push((a, i + 1));
            a = i + 1;
        }
    }
    if a < d.len() {
        out.push((a, d.len()));
    }
    out
}

/// One mutation of `d` in place; `other` is another corpus input to splice from.
fn mutate_once(d: &mut Vec<u8>, other: &[u8], t: &Target, rng: &mut Rng) {
    let ops = if t.text { 16 } else { 13 };
    let len = d.len();
    match rng.below(ops) {
        0 if len > 0 => {
            let i = rng.below(len);
            d[i] ^= 1 << rng.below(8);
        }
        1 if len > 0 => {
            let i = rng.below(len);
            d[i] = rng.next() as u8;
        }
        2 if len > 0 => {
            let i = rng.below(len);
            d[i] = *rng.pick(&[
                0u8, 0xff, 0x7f, 0x80, 1, b'0', b'9', b'-', b'.', b'\n', b' ', b'"', b'{',
            ]);
        }
        3 if len > 0 => {
            // An interesting integer, 1 to 8 bytes, either endian.
            let v = *rng.pick(INTERESTING_U64);
            let v = if rng.below(4) == 0 { v.wrapping_neg() } else { v };
            let width = *rng.pick(&[1usize, 2, 4, 8]);
            let bytes = if rng.below(2) == 0 {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            };
            let bytes = if bytes[0] == 0 && width < 8 && rng.below(2) == 0 {
                &bytes[8 - width..]
            } else {
                &bytes[..width]
            };
            let i = rng.below(len);
            for (k, b) in bytes.iter().enumerate() {
                if i + k < len {
                    d[i + k] = *b;
                }
            }
        }
        4 if len > 0 => {
            let i = rng.below(len);
            let delta = 1 + rng.below(35) as u8;
            d[i] = if rng.below(2) == 0 {
                d[i].wrapping_add(delta)
            } else {
                d[i].wrapping_sub(delta)
            };
        }
        5 if len > 0 => {
            let n = 1 + rng.below_either(8, len, len.min(64));
            let i = rng.below(len - n.min(len) + 1);
            d.drain(i..(i + n).min(len));
        }
        6 => {
            let n = 1 + rng.below(32);
            let i = rng.below(len + 1);
            let fill: Vec<u8> = if rng.below(2) == 0 {
                vec![rng.next() as u8; n]
            } else {
                (0..n).map(|_| rng.next() as u8).collect()
            };
            d.splice(i..i, fill);
        }
        7 if len > 0 => {
            // Repeat a chunk (grows counts of joints, frames, entries).
            let n = 1 + rng.below(len.min(512));
            let a = rng.below(len - n + 1);
            let chunk = d[a..a + n].to_vec();
            let times = 1 + rng.below_either(8, 64, 3);
            let at = rng.below(len + 1);
            for _ in 0..times {
                d.splice(at..at, chunk.iter().copied());
            }
        }
        8 if !other.is_empty() => {
            // Splice: our head, the other input's tail.
            let i = rng.below(len + 1);
            let j = rng.below(other.len());
            d.truncate(i);
            d.extend_from_slice(&other[j..]);
        }
        9 if !other.is_empty() && len > 0 => {
            let n = 1 + rng.below(other.len().min(256));
            let j = rng.below(other.len() - n + 1);
            let i = rng.below(len);
            let end = (i + n).min(len);
            d.splice(i..end, other[j..j + n].iter().copied());
        }
        10 => {
            let tok = if rng.below(3) == 0 {
                *rng.pick(JSON_DICT)
            } else {
                *rng.pick(t.dict)
            };
            let i = rng.below(len + 1);
            d.splice(i..i, tok.bytes());
        }
        11 | 12 if len > 0 => {
            // Overwrite with a dictionary token (keeps the length, for offsets).
            let tok = rng.pick(t.dict).as_bytes();
            let i = rng.below(len);
            for (k, b) in tok.iter().enumerate() {
                if i + k < len {
                    d[i + k] = *b;
                }
            }
        }
        13 | 14 => {
            // Rewrite a number of a text format.
            let from = rng.below(len + 1);
            let Some((a, b)) = number_at(d, from).or_else(|| number_at(d, 0)) else {
                return;
            };
            let new = match rng.below(4) {
                0 => {
                    let s = String::from_utf8_lossy(&d[a..b]).into_owned();
                    match s.parse::<f64>() {
                        Ok(v) => {
                            let k = *rng.pick(&[-1.0, 2.0, 10.0, 1000.0, 1e-3, 1e10, 0.5]);
                            format!("{}", v * k)
                        }
                        Err(_) => rng.pick(INTERESTING_NUMBERS).to_string(),
                    }
                }
                1 => {
                    let s = String::from_utf8_lossy(&d[a..b]).into_owned();
                    match s.parse::<i64>() {
                        Ok(v) => format!("{}", v.wrapping_add(*rng.pick(&[-1i64, 1, -2, 2, 1000]))),
                        Err(_) => rng.pick(INTERESTING_NUMBERS).to_string(),
                    }
                }
                _ => rng.pick(INTERESTING_NUMBERS).to_string(),
            };
            d.splice(a..b, new.bytes());
        }
        15 => {
            let lines = line_spans(d);
            if lines.is_empty() {
                return;
            }
            let (a, b) = *rng.pick(&lines);
            match rng.below(3) {
                0 => {
                    d.drain(a..b);
                }
                1 => {
                    let line = d[a..b].to_vec();
                    let times = 1 + rng.below_either(4, 100, 2);
                    for _ in 0..times {
                        d.splice(b..b, line.iter().copied());
                    }
                }
                _ => {
                    let (c, e) = *rng.pick(&lines);
                    if e <= a {
                        let first = d[c..e].to_vec();
                        let second = d[a..b].to_vec();
                        d.splice(a..b, first);
                        d.splice(c..e, second);
                    }
                }
            }
        }
        _ => {
            if len > 0 {
                let i = rng.below(len);
                d[i] ^= 0xff;
            }
        }
    }
}

/// A mutant of `base`: one to sixteen stacked mutations (or the target's own mutator's).
pub fn mutate(base: &[u8], other: &[u8], t: &Target, rng: &mut Rng) -> Vec<u8> {
    if let Some(m) = t.structured {
        if let Some(d) = m(base, other, rng) {
            return d;
        }
    }
    let mut d = base.to_vec();
    let n = 1 + rng.below_either(4, 16, 3);
    for _ in 0..n {
        mutate_once(&mut d, other, t, rng);
        if d.len() > MAX_LEN {
            d.truncate(MAX_LEN);
        }
    }
    d
}

// ---------------------------------------------------------------- running

/// A failing input.
#[derive(Debug, Clone)]
pub struct Finding {
    /// `panic`, `oversize` or `slow`.
    pub kind: &'static str,
    pub message: String,
    pub file: Option<PathBuf>,
}

#[derive(Debug, Clone)]
pub struct Report {
    pub target: String,
    pub execs: u64,
    pub wall_secs: f64,
    pub findings: Vec<Finding>,
    pub corpus_files: usize,
    pub corpus_bytes: u64,
    /// Distinct kinds of result (error messages with their numbers and names blanked).
    pub classes: usize,
    pub corpus_added: usize,
    pub biggest_alloc: usize,
    pub slowest_secs: f64,
}

impl Report {
    pub fn json(&self) -> String {
        format!(
            "{{\"target\": \"{}\", \"execs\": {}, \"wall_secs\": {:.1}, \"crashes\": {}, \"corpus_files\": {}, \"corpus_bytes\": {}, \"classes\": {}, \"corpus_added\": {}, \"biggest_alloc_bytes\": {}, \"slowest_secs\": {:.3}}}",
            self.target,
            self.execs,
            self.wall_secs,
            self.findings.len(),
            self.corpus_files,
            self.corpus_bytes,
            self.classes,
            self.corpus_added,
            self.biggest_alloc,
            self.slowest_secs
        )
    }
}

pub struct Config {
    pub execs: u64,
    pub seed: u64,
    pub corpus: PathBuf,
    pub crashes: PathBuf,
    /// Save inputs of new kinds into the corpus folder (up to [`MAX_CORPUS_FILES`] and
    /// [`MAX_CORPUS_BYTES`]).
    pub grow: bool,
    /// A file the current input is written to before it runs, so a process that dies
    /// (abort, stack overflow, a hang past [`HANG_KILL`]) leaves it behind.
    pub current: Option<PathBuf>,
    /// Progress lines on stderr.
    pub verbose: bool,
}

thread_local! {
    static PANIC_MESSAGE: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Panics are recorded, not printed (the harness reports them once, deduplicated).
pub fn quiet_panics() {
    std::panic::set_hook(Box::new(|info| {
        let payload = info.payload();
        let msg = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "panic".into());
        let at = info
            .location()
            .map(|l| format!("{}:{}", l.file(), l.line()))
            .unwrap_or_default();
        let _ = PANIC_MESSAGE.try_with(|m| *m.borrow_mut() = Some(format!("{msg} at {at}")));
    }));
}

/// An error message with its numbers, quoted names and file positions blanked: inputs
/// that fail the same way share a class.
pub fn class_of(result: &Result<(), String>) -> String {
    let Err(e) = result else {
        return "ok".into();
    };
    let mut out = String::new();
    let mut quoted = false;
    let mut last_hash = false;
    for c in e.chars().take(160) {
        if c == '`' || c == '"' {
            quoted = !quoted;
            out.push(c);
            continue;
        }
        if quoted {
            continue;
        }
        if c.is_ascii_digit() {
            if !last_hash {
                out.push('#');
            }
            last_hash = true;
            continue;
        }
        last_hash = false;
        out.push(c);
    }
    out
}

pub fn hash(bytes: &[u8]) -> u64 {
    // FNV-1a: stable across runs and platforms, for file names.
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The corpus files of a folder, smallest first (file names are their hashes, so the
/// order is the same on every machine).
pub fn load_corpus(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out: Vec<(PathBuf, Vec<u8>)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file() && !p.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.')))
        .filter_map(|p| std::fs::read(&p).ok().map(|b| (p, b)))
        .collect();
    out.sort_by(|a, b| a.1.len().cmp(&b.1.len()).then(a.0.cmp(&b.0)));
    out
}

/// Runs `data` through `t` once: the reader's result, or a finding.
pub fn exec(t: &Target, cx: &Ctx, data: &[u8]) -> (Result<(), String>, Option<Finding>, Duration, usize) {
    take_biggest();
    let started = Instant::now();
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| (t.run)(cx, data)));
    let elapsed = started.elapsed();
    let biggest = take_biggest();
    let (result, mut finding) = match r {
        Ok(res) => (res, None),
        Err(_) => {
            let msg = PANIC_MESSAGE
                .try_with(|m| m.borrow_mut().take())
                .ok()
                .flatten()
                .unwrap_or_else(|| "panic".into());
            (
                Err(format!("PANIC {msg}")),
                Some(Finding {
                    kind: "panic",
                    message: msg,
                    file: None,
                }),
            )
        }
    };
    if finding.is_none() && biggest > OVERSIZE_BYTES {
        finding = Some(Finding {
            kind: "oversize",
            message: format!("one allocation of {biggest} bytes ({})", class_of(&result)),
            file: None,
        });
    }
    if finding.is_none() && elapsed > SLOW {
        finding = Some(Finding {
            kind: "slow",
            message: format!("{:.1} s ({})", elapsed.as_secs_f64(), class_of(&result)),
            file: None,
        });
    }
    (result, finding, elapsed, biggest)
}

/// Fuzzes `t` for `cfg.execs` inputs.
pub fn run(t: &Target, cx: &Ctx, cfg: &Config) -> Report {
    use std::os::unix::fs::FileExt;
    let started = Instant::now();
    let seeds = load_corpus(&cfg.corpus);
    let mut corpus: Vec<Vec<u8>> = seeds.iter().map(|(_, b)| b.clone()).collect();
    if corpus.is_empty() {
        corpus.push(Vec::new());
    }
    let mut on_disk = seeds.len();
    let mut on_disk_bytes: u64 = seeds.iter().map(|(_, b)| b.len() as u64).sum();
    let mut classes: HashMap<String, usize> = HashMap::new();
    let mut crash_classes: HashMap<String, usize> = HashMap::new();
    let mut findings = Vec::new();
    let mut rng = Rng::new(cfg.seed ^ hash(t.name.as_bytes()));
    let mut biggest_alloc = 0usize;
    let mut slowest = Duration::ZERO;
    let mut added = 0;
    let current = cfg.current.as_ref().and_then(|p| {
        if let Some(dir) = p.parent() {
            let _ = std::fs::create_dir_all(dir);
        }
        std::fs::File::create(p).ok()
    });
    // The watchdog: an input that never returns ends the process (its bytes are in
    // `current`); the clock is milliseconds since `started`, 0 while idle.
    let busy_since = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let watchdog = {
        let busy_since = busy_since.clone();
        let done = done.clone();
        std::thread::spawn(move || {
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(200));
                let since = busy_since.load(Ordering::Relaxed);
                let now = started.elapsed().as_millis() as u64;
                if since > 0 && now.saturating_sub(since) > HANG_KILL.as_millis() as u64 {
                    eprintln!("fuzz: an input has run for over {HANG_KILL:?}: a hang (kept as the current input)");
                    std::process::exit(75);
                }
            }
        })
    };
    // The seeds first, unmutated: a corpus file that fails is reported as such.
    let mut queue: Vec<Vec<u8>> = corpus.clone();
    queue.reverse();
    let mut execs = 0u64;
    let mut mark = Instant::now();
    while execs < cfg.execs {
        let input = match queue.pop() {
            Some(q) => q,
            None => {
                let a = rng.below(corpus.len());
                let b = rng.below(corpus.len());
                mutate(&corpus[a], &corpus[b], t, &mut rng)
            }
        };
        if let Some(f) = &current {
            let mut buf = (input.len() as u64).to_le_bytes().to_vec();
            buf.extend_from_slice(&input);
            let _ = f.write_all_at(&buf, 0);
        }
        busy_since.store(started.elapsed().as_millis().max(1) as u64, Ordering::Relaxed);
        let (result, finding, elapsed, biggest) = exec(t, cx, &input);
        biggest_alloc = biggest_alloc.max(biggest);
        busy_since.store(0, Ordering::Relaxed);
        execs += 1;
        slowest = slowest.max(elapsed);
        let class = class_of(&result);
        if let Some(mut f) = finding {
            // One file per kind of failure: messages with their numbers blanked.
            let msg = f.message.split(" at ").next().unwrap_or("").to_string();
            let key = format!("{} {}", f.kind, class_of(&Err(msg)));
            let seen = crash_classes.entry(key).or_insert(0);
            *seen += 1;
            if *seen == 1 {
                let _ = std::fs::create_dir_all(&cfg.crashes);
                let p = cfg.crashes.join(format!("{}-{:016x}.{}", f.kind, hash(&input), t.ext));
                if std::fs::write(&p, &input).is_ok() {
                    f.file = Some(p);
                }
                if cfg.verbose {
                    eprintln!("fuzz {}: {} {} ({:?})", t.name, f.kind, f.message, f.file);
                }
                findings.push(f);
            }
            continue;
        }
        let n = classes.entry(class).or_insert(0);
        *n += 1;
        if *n == 1 && execs > seeds.len() as u64 && corpus.len() < MAX_LIVE_CORPUS {
            // A new kind of result: keep the input to mutate further.
            corpus.push(input.clone());
            added += 1;
            let fits = on_disk < MAX_CORPUS_FILES
                && input.len() <= MAX_CORPUS_FILE_BYTES
                && on_disk_bytes + input.len() as u64 <= MAX_CORPUS_BYTES;
            if cfg.grow && fits {
                let p = cfg.corpus.join(format!("{:016x}.{}", hash(&input), t.ext));
                if std::fs::write(&p, &input).is_ok() {
                    on_disk += 1;
                    on_disk_bytes += input.len() as u64;
                }
            }
        }
        if cfg.verbose && mark.elapsed() > Duration::from_secs(30) {
            mark = Instant::now();
            eprintln!(
                "fuzz {}: {execs} execs, {:.0} s, {} classes, {} findings",
                t.name,
                started.elapsed().as_secs_f64(),
                classes.len(),
                findings.len()
            );
        }
    }
    done.store(true, Ordering::Relaxed);
    let _ = watchdog.join();
    if let Some(p) = &cfg.current {
        let _ = std::fs::remove_file(p);
    }
    let files = load_corpus(&cfg.corpus);
    Report {
        target: t.name.to_string(),
        execs,
        wall_secs: started.elapsed().as_secs_f64(),
        findings,
        corpus_files: files.len(),
        corpus_bytes: files.iter().map(|(_, b)| b.len() as u64).sum(),
        classes: classes.len(),
        corpus_added: added,
        biggest_alloc,
        slowest_secs: slowest.as_secs_f64(),
    }
}
