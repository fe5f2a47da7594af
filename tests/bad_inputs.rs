//! The malformed-input corpus (tests/fixtures/bad/, expected errors in its
//! expected.json): every file gives its error naming the file and what is wrong, with
//! no panic, hang or oversized allocation; special files (pipes, folders) are refused
//! before reading by every reader of user files; a failed re-export leaves the previous
//! file byte-identical; a glTF and its buffer always match.

use std::path::{Path, PathBuf};
use std::time::Duration;

use moco::body::Skeleton;

fn bad_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bad")
}

/// The reader a user file of this name goes to.
fn load(path: &Path) -> Result<(), String> {
    let name = path.file_name().unwrap().to_string_lossy().into_owned();
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_default();
    let s = Skeleton::rest();
    match ext.as_str() {
        "bvh" => moco::motion::retarget::load_bvh_motion(path, &s)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "npz" => moco::motion::npz::load_beat2(path, &s)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "wav" | "mp3" | "flac" | "ogg" => moco::encode::audio::load_audio(path)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "moco" => moco::project::file::load(path).map(|_| ()).map_err(|e| e.to_string()),
        "json" if name.ends_with(".scene.json") => moco::moco::scene::Scene::load(path)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "json" if name.contains("bone_map") => moco::export::rig::BoneMap::load(path)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "glb" => moco::export::rig::Rig::load(path)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        _ => panic!("{name}: no reader for this kind of file"),
    }
}

/// `load` on a thread, so a reader that hangs fails the test instead of blocking it.
fn load_within(path: &Path, limit: Duration) -> Result<(), String> {
    let (tx, rx) = std::sync::mpsc::channel();
    let p = path.to_path_buf();
    std::thread::spawn(move || {
        let _ = tx.send(load(&p));
    });
    rx.recv_timeout(limit)
        .unwrap_or_else(|_| panic!("{}: the reader did not return within {limit:?}", path.display()))
}

fn expected() -> Vec<(String, Vec<String>)> {
    let text = std::fs::read_to_string(bad_dir().join("expected.json")).unwrap();
    let v: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text).unwrap();
    v.into_iter()
        .map(|(k, w)| {
            (
                k,
                w.as_array()
                    .unwrap()
                    .iter()
                    .map(|s| s.as_str().unwrap().to_string())
                    .collect(),
            )
        })
        .collect()
}

fn family(ext: &[&str]) {
    let mut seen = 0;
    for (name, want) in expected() {
        // Scenes are `.json` too; only their own family reads them.
        let scene = name.ends_with(".scene.json");
        if !ext.iter().any(|e| name.ends_with(e)) || scene != ext.contains(&".scene.json") {
            continue;
        }
        let e = load_within(&bad_dir().join(&name), Duration::from_secs(20))
            .err()
            .unwrap_or_else(|| panic!("{name}: read without an error"));
        assert!(e.contains(&name), "{name}: the error does not name the file: {e}");
        for w in &want {
            assert!(e.contains(w.as_str()), "{name}: `{e}` lacks `{w}`");
        }
        seen += 1;
    }
    assert!(seen > 0, "no fixtures for {ext:?}");
}

#[test]
fn every_bad_fixture_has_an_expected_error() {
    let listed: Vec<String> = expected().into_iter().map(|(k, _)| k).collect();
    for e in std::fs::read_dir(bad_dir()).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        if name == "expected.json" {
            continue;
        }
        assert!(listed.contains(&name), "{name} is not in bad/expected.json");
    }
    assert!(listed.len() >= 60, "{} files in the corpus", listed.len());
}

#[test]
fn bad_bvh_files_give_their_errors() {
    family(&[".bvh"]);
}

#[test]
fn bad_npz_files_give_their_errors() {
    family(&[".npz"]);
}

#[test]
fn bad_audio_files_give_their_errors() {
    family(&[".wav", ".mp3", ".flac", ".ogg"]);
}

#[test]
fn bad_project_files_give_their_errors() {
    family(&[".moco"]);
}

#[test]
fn bad_scenes_give_their_errors() {
    // Gains, guidance weights, seams and offsets are bounded before a model runs.
    family(&[".scene.json"]);
}

#[test]
fn bad_rigs_and_bone_maps_give_their_errors() {
    family(&[".glb", ".json"]);
}

#[test]
fn pipes_and_folders_are_refused_before_reading() {
    let dir = tempfile::tempdir().unwrap();
    for name in [
        "take.bvh",
        "take.npz",
        "speech.wav",
        "speech.mp3",
        "project.moco",
        "bone_map.json",
        "rig.glb",
    ] {
        let fifo = dir.path().join(format!("pipe {name}"));
        assert!(std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success());
        let e = load_within(&fifo, Duration::from_secs(10)).unwrap_err();
        assert!(
            e.contains(&format!("pipe {name}")) && e.contains("named pipe"),
            "{name}: {e}"
        );
        let folder = dir.path().join(format!("folder {name}"));
        std::fs::create_dir(&folder).unwrap();
        let e = load_within(&folder, Duration::from_secs(10)).unwrap_err();
        assert!(
            e.contains(&format!("folder {name}")) && e.contains("a folder"),
            "{name}: {e}"
        );
    }
}

#[test]
fn bvh_joints_are_parsed_in_linear_time_and_capped() {
    let many = |n: usize| {
        let joints: String = (0..n)
            .map(|i| format!(" JOINT j{i}\n {{\n  OFFSET 1 0 0\n  CHANNELS 0\n }}\n"))
            .collect();
        format!("HIERARCHY\nROOT hips\n{{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n{joints}}}\nMOTION\nFrames: 1\nFrame Time: 0.1\n0 0 0\n")
    };
    let t = std::time::Instant::now();
    let b = moco::motion::bvh::Bvh::parse(&many(1023), "wide.bvh").unwrap();
    assert_eq!(b.joints.len(), 1024);
    let e = moco::motion::bvh::Bvh::parse(&many(100_000), "huge.bvh")
        .unwrap_err()
        .to_string();
    assert!(e.contains("huge.bvh:") && e.contains("at most 1024"), "{e}");
    // 10⁵ joints took 18.6 s when every name was compared with every other.
    assert!(t.elapsed() < Duration::from_secs(2), "{:?}", t.elapsed());
}

fn rest_take(frames: usize, fps: f32) -> moco::motion::Motion {
    moco::motion::Motion {
        fps,
        local_rotations: vec![glam::Quat::IDENTITY; frames * 55],
        root_translation: vec![glam::Vec3::ZERO; frames],
        expressions: vec![0.0; frames * 100],
        has_details: false,
    }
}

#[test]
fn exports_that_would_grow_past_the_limits_are_refused_before_resampling() {
    let dir = tempfile::tempdir().unwrap();
    let skeleton_only = moco::export::gltf::GltfOptions {
        skeleton_only: true,
        ..Default::default()
    };
    // Two frames 10⁴ s apart: 300,001 frames at 30 fps from a take of a few bytes.
    for (take, fps, out) in [
        (rest_take(2, 1e-4), 30.0, "slow.glb"),
        (rest_take(2, 1e-4), 30.0, "slow.npz"),
        (rest_take(2, 1e-4), 30.0, "slow.bvh"),
        (rest_take(3000 * 20, 20.0), 1000.0, "fast.glb"),
    ] {
        let path = dir.path().join(out);
        let opts = moco::export::gltf::GltfOptions {
            fps,
            ..skeleton_only.clone()
        };
        let e = moco::export::take::write_take(&path, &take, None, &opts)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(out) && e.contains("allowed: at most 3600 s and 432000 frames"),
            "{e}"
        );
        assert!(!path.exists());
    }
}

#[test]
fn a_gltf_always_names_its_own_buffer() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("walk take.gltf");
    let bins = || -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".bin"))
            .collect();
        v.sort();
        v
    };
    for (frames, fps) in [(40, 20.0), (60, 30.0), (40, 20.0)] {
        let opts = moco::export::gltf::GltfOptions {
            fps,
            skeleton_only: true,
            ..Default::default()
        };
        moco::export::take::write_take(&path, &rest_take(frames, 20.0), None, &opts).unwrap();
        let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        let uri = json["buffers"][0]["uri"].as_str().unwrap().replace("%20", " ");
        let len = json["buffers"][0]["byteLength"].as_u64().unwrap();
        assert_eq!(bins(), vec![uri.clone()], "one buffer, the one the .gltf names");
        assert!(
            uri.starts_with("walk take.") && uri.len() == "walk take.".len() + 16 + 4,
            "{uri}"
        );
        assert_eq!(std::fs::metadata(dir.path().join(&uri)).unwrap().len(), len);
    }
}

/// Runs `moco ARGS` with writes capped at `limit_blocks` × 512 bytes (`ulimit -f`), the
/// file-size signal ignored so the write fails with EFBIG as on a full disk.
fn moco_with_write_limit(args: &[&str], limit_blocks: Option<u32>) -> std::process::Output {
    let exe = env!("CARGO_BIN_EXE_moco");
    let limit = limit_blocks.map(|b| format!("ulimit -f {b}; ")).unwrap_or_default();
    std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("trap '' XFSZ; {limit}exec \"$0\" \"$@\""))
        .arg(exe)
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

#[test]
fn a_re_export_onto_a_full_disk_leaves_the_previous_file_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    let input = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/beat2_scott_3s.npz");
    let input = input.to_str().unwrap();
    for name in ["take.glb", "take.gltf", "take.bvh", "take.npz"] {
        let out = dir.path().join(name);
        let out_s = out.to_str().unwrap();
        let ok = moco_with_write_limit(&["export", input, "--out", out_s, "--skeleton-only"], None);
        assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
        let snapshot = |d: &Path| -> Vec<(String, Vec<u8>)> {
            let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(d)
                .unwrap()
                .map(|e| e.unwrap().path())
                .map(|p| {
                    (
                        p.file_name().unwrap().to_string_lossy().into_owned(),
                        std::fs::read(&p).unwrap(),
                    )
                })
                .collect();
            v.sort();
            v
        };
        let before = snapshot(dir.path());
        let good_len = std::fs::metadata(&out).unwrap().len();
        assert!(
            good_len > 16 * 1024,
            "{name}: {good_len} bytes, more than the limit below"
        );
        // The same take at 60 fps onto a "disk" with 8 kB free.
        let full = moco_with_write_limit(
            &["export", input, "--out", out_s, "--skeleton-only", "--fps", "60"],
            Some(16),
        );
        let stderr = String::from_utf8_lossy(&full.stderr);
        assert!(!full.status.success(), "{name}: the re-export must fail");
        assert!(
            stderr.contains(name) && stderr.contains("unchanged"),
            "{name}: {stderr}"
        );
        assert_eq!(
            snapshot(dir.path()),
            before,
            "{name}: every file as it was, no temporary left"
        );
    }
}

/// #37: the editor opens a scene whose audio is missing (the clip offline); `moco
/// generate` still refuses it, naming the file, and writes nothing.
#[test]
fn generate_refuses_a_scene_whose_audio_is_missing_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("copied.scene.json");
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/demo.scene.json"),
        &scene,
    )
    .unwrap();
    let out = dir.path().join("take.bvh");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_moco"))
        .args(["generate", scene.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "{stderr}");
    assert!(
        stderr.contains("audio file not found") && stderr.contains("speech/beat2_scott_0_2_2_10s.wav"),
        "{stderr}"
    );
    assert!(!out.exists());
}

#[test]
fn cli_flags_and_output_folders_are_checked_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let fifo = d.join("scene pipe.json");
    assert!(std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let take = s(&d.join("take.glb"));
    let npz = "tests/fixtures/beat2_scott_3s.npz";
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (
            vec![
                "generate".into(),
                "assets/demo.scene.json".into(),
                "--out".into(),
                s(&d.join("no such folder/take.glb")),
            ],
            vec!["--out", "no such folder", "does not exist"],
        ),
        (
            vec!["generate".into(), "assets/demo.scene.json".into(), "--out".into(), s(d)],
            vec!["--out", "is a folder"],
        ),
        (
            vec![
                "generate".into(),
                "assets/demo.scene.json".into(),
                "--out".into(),
                take.clone(),
                "--steps".into(),
                "0".into(),
            ],
            vec!["--steps 0: allowed: 1 to 1000"],
        ),
        (
            vec![
                "generate".into(),
                "assets/demo.scene.json".into(),
                "--out".into(),
                take.clone(),
                "--steps".into(),
                "5000".into(),
            ],
            vec!["--steps 5000: allowed: 1 to 1000"],
        ),
        (
            vec!["generate".into(), s(&fifo), "--out".into(), take.clone()],
            vec!["scene pipe.json", "named pipe"],
        ),
        (
            vec![
                "export".into(),
                npz.into(),
                "--out".into(),
                take.clone(),
                "--fps".into(),
                "1e9".into(),
            ],
            vec!["--fps is 1e9; allowed: 1 to 1000 fps"],
        ),
        (
            vec!["export".into(), npz.into(), "--out".into(), s(&d.join("gone/take.bvh"))],
            vec!["--out", "gone", "does not exist"],
        ),
        (
            vec![
                "stick".into(),
                npz.into(),
                "--out".into(),
                s(&d.join("s.png")),
                "--frames".into(),
                "1000000000".into(),
            ],
            vec!["--frames 1000000000: allowed: 1 to 64"],
        ),
    ];
    for (args, want) in cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let t = std::time::Instant::now();
        let out = moco_with_write_limit(&args, None);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        for w in want {
            assert!(stderr.contains(w), "{args:?}: `{stderr}` lacks `{w}`");
        }
        assert!(t.elapsed() < Duration::from_secs(10), "{args:?} took {:?}", t.elapsed());
    }
    assert!(!d.join("take.glb").exists());
}

/// Byte-level mutations of a valid input: flips, cuts, repeats and digit swaps (what
/// breaks numbers and lengths), deterministic per seed.
fn mutate(valid: &[u8], rng: &mut rand_chacha::ChaCha8Rng) -> Vec<u8> {
    use rand::Rng;
    let mut b = valid.to_vec();
    for _ in 0..rng.random_range(1..6) {
        if b.is_empty() {
            break;
        }
        let i = rng.random_range(0..b.len());
        match rng.random_range(0..6) {
            0 => b[i] ^= 1 << rng.random_range(0..8),
            1 => b.truncate(i),
            2 => {
                let j = (i + rng.random_range(1..64)).min(b.len());
                let chunk = b[i..j].to_vec();
                b.splice(i..i, chunk);
            }
            3 => b[i] = b"0123456789-.eE"[rng.random_range(0..14)],
            4 => {
                let big: &[u8] = [&b"1e30"[..], b"-1", b"99999999999", b"nan", b"0"][rng.random_range(0..5)];
                b.splice(i..i, big.iter().copied());
            }
            _ => {
                b.remove(i);
            }
        }
    }
    b
}

/// Runs `f` on mutations of `valid`; a panic fails with the seed that made it.
/// `MOCO_SMOKE_SCALE=100` runs a hundred times as many (a longer hunt by hand).
fn smoke(what: &str, valid: &[u8], runs: u64, f: impl Fn(&[u8])) {
    use rand::SeedableRng;
    let scale: u64 = std::env::var("MOCO_SMOKE_SCALE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    for seed in 0..runs * scale {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let input = mutate(valid, &mut rng);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(&input)));
        assert!(r.is_ok(), "{what}: mutation seed {seed} panicked");
    }
}

#[test]
fn mutated_inputs_never_panic_the_readers() {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    // A BVH head and a few frames keep each run short.
    let bvh = std::fs::read_to_string(fixtures.join("bandai_walk_normal.bvh")).unwrap();
    let short: String = bvh.lines().take(140).map(|l| format!("{l}\n")).collect();
    let short = short.replace("Frames:\t90", "Frames: 6");
    smoke("bvh", short.as_bytes(), 3000, |b| {
        let text = String::from_utf8_lossy(b);
        if let Ok(bvh) = moco::motion::bvh::Bvh::parse(&text, "fuzz.bvh") {
            if bvh.frame_count() > 0 {
                let _ = bvh.pose(0);
            }
            if let Ok(map) = moco::motion::retarget::SourceMap::from_names(&bvh) {
                let _ = moco::motion::retarget::retarget_bvh(
                    &bvh,
                    &map,
                    &Skeleton::rest(),
                    moco::motion::retarget::UpAxis::Auto,
                );
            }
        }
    });
    let project = std::fs::read(bad_dir().join("gain_1e38.moco")).unwrap();
    let project = String::from_utf8(project).unwrap().replace("1e+38", "1.0");
    assert!(moco::project::file::parse(&project, Path::new("ok.moco")).is_ok());
    let take_project = std::fs::read_to_string(bad_dir().join("take_fps_1e-9.moco"))
        .unwrap()
        .replace("1e-09", "20.0");
    assert!(
        moco::project::file::parse(&take_project, Path::new("ok.moco")).is_ok(),
        "{take_project}"
    );
    for valid in [project, take_project] {
        smoke("project", valid.as_bytes(), 3000, |b| {
            let _ = moco::project::file::parse(&String::from_utf8_lossy(b), Path::new("fuzz.moco"));
        });
    }
    let dir = tempfile::tempdir().unwrap();
    for (name, runs) in [("beat2_scott_3s.npz", 400), ("beat2_scott_4s_44k_stereo.wav", 150)] {
        let valid = std::fs::read(fixtures.join(name)).unwrap();
        let valid = if name.ends_with(".wav") {
            valid[..8192].to_vec()
        } else {
            valid
        };
        let path = dir.path().join(name);
        smoke(name, &valid, runs, |b| {
            std::fs::write(&path, b).unwrap();
            let _ = load(&path);
        });
    }
}

/// `--save-bone-map` naming the `--rig` (or `--out`) once turned a user's 584 KB rig into
/// a 1 KB bone map; an `--out` linked to a named pipe had its pipe replaced by a file.
/// Both are refused before any work, naming the flags, and nothing is touched.
#[test]
fn an_export_never_overwrites_its_rig_nor_replaces_a_pipe_behind_a_link() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rig = dir.path().join("rig.glb");
    std::fs::copy(root.join("tests/fixtures/rigs/RobotExpressive.glb"), &rig).unwrap();
    let before = std::fs::read(&rig).unwrap();
    let input = root.join("tests/fixtures/beat2_scott_3s.npz");
    let (input, rig_s) = (input.to_str().unwrap(), rig.to_str().unwrap());
    let out = dir.path().join("take.glb");
    let out_s = out.to_str().unwrap();
    for map in [rig_s, out_s] {
        let r = moco_with_write_limit(
            &["export", input, "--out", out_s, "--rig", rig_s, "--save-bone-map", map],
            None,
        );
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains("--save-bone-map"), "{err}");
        assert_eq!(std::fs::read(&rig).unwrap(), before);
        assert!(!out.exists());
    }
    let fifo = dir.path().join("pipe");
    assert!(std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let link = dir.path().join("linked.glb");
    std::os::unix::fs::symlink(&fifo, &link).unwrap();
    let r = moco_with_write_limit(
        &["export", input, "--out", link.to_str().unwrap(), "--skeleton-only"],
        None,
    );
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && err.contains("named pipe"), "{err}");
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo());
}

/// A real CMU BVH saved as UTF-16 (as Windows tools do) or with a UTF-8 mark reads as
/// the UTF-8 file does; UTF-16 without a mark is refused by name, not called truncated.
#[test]
fn a_utf16_bvh_reads_and_an_unmarked_one_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/cmu_vocab/01_02_0_80.bvh");
    let text = std::fs::read_to_string(&src).unwrap();
    let plain = moco::motion::bvh::Bvh::load(&src).unwrap();
    let utf16 = dir.path().join("utf16.bvh");
    let bytes: Vec<u8> = [0xFF, 0xFE]
        .into_iter()
        .chain(text.encode_utf16().flat_map(|u| u.to_le_bytes()))
        .collect();
    std::fs::write(&utf16, &bytes).unwrap();
    let b = moco::motion::bvh::Bvh::load(&utf16).unwrap();
    assert_eq!(b.values, plain.values);
    assert_eq!(b.joints.len(), plain.joints.len());
    let bare = dir.path().join("bare.bvh");
    std::fs::write(&bare, &bytes[2..]).unwrap();
    let e = moco::motion::bvh::Bvh::load(&bare).unwrap_err().to_string();
    assert!(
        e.contains("bare.bvh") && e.contains("UTF-16") && !e.contains("truncated"),
        "{e}"
    );
}

/// WAVs other players read and hound did not: an odd-sized LIST chunk before `fmt `
/// without its pad byte, and ffmpeg's streamed sizes (0xFFFFFFFF for RIFF and data).
/// Both decode to the samples of the plain file (a BEAT2 recording).
#[test]
fn a_wav_with_an_odd_chunk_or_streamed_sizes_decodes_like_the_plain_file() {
    use moco::encode::audio::decode_audio_bytes;
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/beat2_scott_4s_44k_stereo.wav");
    let plain = std::fs::read(&src).unwrap();
    let want = decode_audio_bytes(plain.clone(), "wav", &src).unwrap().samples;
    // RIFF, WAVE, then a 5-byte LIST chunk with no pad byte, then fmt and data.
    let mut odd = plain[..12].to_vec();
    odd.extend_from_slice(b"LIST\x05\x00\x00\x00INFOx");
    odd.extend_from_slice(&plain[12..]);
    let riff = (odd.len() - 8) as u32;
    odd[4..8].copy_from_slice(&riff.to_le_bytes());
    let mut streamed = plain.clone();
    streamed[4..8].copy_from_slice(&u32::MAX.to_le_bytes());
    let data_at = 12 + 8 + 16;
    assert_eq!(&streamed[data_at..data_at + 4], b"data");
    streamed[data_at + 4..data_at + 8].copy_from_slice(&u32::MAX.to_le_bytes());
    for (name, bytes) in [("odd.wav", odd), ("streamed.wav", streamed)] {
        let got = decode_audio_bytes(bytes, "wav", Path::new(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(got.samples, want, "{name}");
    }
    // Still a clear error for what is no WAV.
    let e = decode_audio_bytes(b"RIFF\x04\x00\x00\x00WAVE".to_vec(), "wav", Path::new("empty.wav"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("empty.wav"), "{e}");
}

/// A scene saved by Windows Notepad (UTF-8 with a byte-order mark, or UTF-16 with its
/// mark) reads like the plain file; UTF-16 without a mark and broken UTF-8 say how to
/// save it.
#[test]
fn scenes_with_a_byte_order_mark_or_in_utf16_load() {
    let dir = tempfile::tempdir().unwrap();
    let json = r#"{"version": 4, "duration_secs": 4, "conditions": [{"kind": "text", "prompt": "wave — hello", "start_secs": 0, "end_secs": 4}]}"#;
    let plain = dir.path().join("plain.json");
    std::fs::write(&plain, json).unwrap();
    let want = moco::moco::scene::Scene::load(&plain).unwrap();
    let utf16 = |be: bool| -> Vec<u8> {
        let mut b = if be { vec![0xFE, 0xFF] } else { vec![0xFF, 0xFE] };
        for u in json.encode_utf16() {
            b.extend(if be { u.to_be_bytes() } else { u.to_le_bytes() });
        }
        b
    };
    let bom8 = [&[0xEF, 0xBB, 0xBF][..], json.as_bytes()].concat();
    for (name, bytes) in [("bom8.json", bom8), ("le.json", utf16(false)), ("be.json", utf16(true))] {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        let got = moco::moco::scene::Scene::load(&p).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(got.conditions, want.conditions, "{name}");
    }
    let bare: Vec<u8> = json.encode_utf16().flat_map(u16::to_le_bytes).collect();
    let p = dir.path().join("bare16.json");
    std::fs::write(&p, bare).unwrap();
    let e = moco::moco::scene::Scene::load(&p).unwrap_err().to_string();
    assert!(e.contains("bare16.json") && e.contains("UTF-16"), "{e}");
    let p = dir.path().join("latin1.json");
    std::fs::write(
        &p,
        b"{\"version\": 4, \"duration_secs\": 4, \"conditions\": [], \"x\": \"caf\xe9\"}",
    )
    .unwrap();
    let e = moco::moco::scene::Scene::load(&p).unwrap_err().to_string();
    assert!(e.contains("latin1.json") && e.contains("UTF-8"), "{e}");
}

/// RobotExpressive's GLB with its JSON chunk edited by `edit` (and its binary chunk by
/// `edit_bin`): the hostile rigs users' tools write.
fn mutated_robot(
    edit: impl Fn(&mut serde_json::Value),
    edit_bin: impl Fn(&serde_json::Value, &mut Vec<u8>),
) -> Vec<u8> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let b = std::fs::read(root.join("tests/fixtures/rigs/RobotExpressive.glb")).unwrap();
    let json_len = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
    let mut json: serde_json::Value = serde_json::from_slice(&b[20..20 + json_len]).unwrap();
    let bin_at = 20 + json_len;
    let bin_len = u32::from_le_bytes(b[bin_at..bin_at + 4].try_into().unwrap()) as usize;
    let mut bin = b[bin_at + 8..bin_at + 8 + bin_len].to_vec();
    edit(&mut json);
    edit_bin(&json, &mut bin);
    let mut text = serde_json::to_vec(&json).unwrap();
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let mut out = Vec::new();
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend(((12 + 8 + text.len() + 8 + bin.len()) as u32).to_le_bytes());
    out.extend((text.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&text);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(&bin);
    out
}

#[test]
fn hostile_rigs_are_refused_by_name_and_never_become_broken_glbs() {
    use moco::export::rig::{BoneMap, Rig};
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let hips = 55usize; // RobotExpressive's Hips node
    let no_bin = |_: &serde_json::Value, _: &mut Vec<u8>| {};
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "scale 0 on Hips",
            Box::new(move |j| j["nodes"][hips]["scale"] = serde_json::json!([0.0, 0.0, 0.0])),
            "`scale`",
        ),
        (
            "scale 1e30 on Hips",
            Box::new(move |j| j["nodes"][hips]["scale"] = serde_json::json!([1e30, 1e30, 1e30])),
            "`scale`",
        ),
        (
            "translation 1e38",
            Box::new(move |j| j["nodes"][hips]["translation"] = serde_json::json!([1e38, 0.0, 0.0])),
            "`translation`",
        ),
        (
            "zero quaternion",
            Box::new(move |j| j["nodes"][hips]["rotation"] = serde_json::json!([0.0, 0.0, 0.0, 0.0])),
            "`rotation`",
        ),
        (
            "own child",
            Box::new(move |j| j["nodes"][hips]["children"] = serde_json::json!([54, hips])),
            "own child",
        ),
        (
            "two parents",
            Box::new(|j| j["nodes"][66]["children"] = serde_json::json!([54])),
            "child of both",
        ),
        (
            "a joint twice",
            Box::new(|j| {
                let first = j["skins"][0]["joints"][0].clone();
                j["skins"][0]["joints"][1] = first;
            }),
            "twice",
        ),
        (
            "external buffer",
            Box::new(|j| {
                j["buffers"]
                    .as_array_mut()
                    .unwrap()
                    .push(serde_json::json!({"byteLength": 16, "uri": "missing.bin"}))
            }),
            "missing.bin",
        ),
        (
            "inverse binds short of the joints",
            Box::new(|j| {
                let acc = j["skins"][0]["inverseBindMatrices"].as_u64().unwrap() as usize;
                j["accessors"][acc]["count"] = serde_json::json!(10);
            }),
            "inverseBindMatrices",
        ),
    ];
    for (what, edit, says) in cases {
        let bytes = mutated_robot(edit, no_bin);
        let err = Rig::from_glb_bytes(&bytes, "robot.glb")
            .err()
            .unwrap_or_else(|| panic!("{what}: loaded"));
        let msg = err.to_string();
        assert!(msg.contains("robot.glb") && msg.contains(says), "{what}: {msg}");
    }
    // Joint indices beyond the skin, written into the first skinned primitive's JOINTS_0.
    let bytes = mutated_robot(
        |_| {},
        |j, bin| {
            let acc = &j["accessors"][54];
            let view = &j["bufferViews"][acc["bufferView"].as_u64().unwrap() as usize];
            let at = view["byteOffset"].as_u64().unwrap() as usize;
            bin[at..at + 2].copy_from_slice(&500u16.to_le_bytes());
        },
    );
    let Err(e) = Rig::from_glb_bytes(&bytes, "robot.glb") else {
        panic!("JOINTS_0 500 loaded")
    };
    let msg = e.to_string();
    assert!(msg.contains("JOINTS_0") && msg.contains("500"), "{msg}");
    // An unnormalised rotation is normalised, and the export is still valid glTF.
    let bytes = mutated_robot(
        move |j| {
            let r: Vec<f64> = j["nodes"][hips]["rotation"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() * 2.0)
                .collect();
            j["nodes"][hips]["rotation"] = serde_json::json!(r);
        },
        no_bin,
    );
    let rig = Rig::from_glb_bytes(&bytes, "robot.glb").unwrap();
    let map = BoneMap::auto(&rig).unwrap();
    let take = moco::motion::retarget::load_bvh_motion(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bandai_walk_normal.bvh"),
        &moco::body::Skeleton::rest(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("robot_walk.glb");
    moco::export::rig::write_retargeted_glb(&out, &rig, &map, &take, &Default::default()).unwrap();
    let (doc, buffers, _) = gltf::import(&out).unwrap();
    let anim = doc.animations().next().unwrap();
    for ch in anim.channels() {
        let reader = ch.reader(|b| Some(&buffers[b.index()]));
        if let Some(gltf::animation::util::ReadOutputs::Rotations(r)) = reader.read_outputs() {
            assert!(r.into_f32().all(|q| q.iter().all(|v| v.is_finite())));
        }
    }
}

#[test]
fn a_rig_of_a_hundred_thousand_nodes_loads() {
    // A chain and a fan of empty nodes under RobotExpressive's scene root: the parent
    // ordering used to be quadratic in them (16–20 s for 10⁵ nodes).
    let bytes = mutated_robot(
        |j| {
            let nodes = j["nodes"].as_array_mut().unwrap();
            let first = nodes.len();
            for k in 0..100_000usize {
                let mut n = serde_json::json!({"name": format!("extra_{k}")});
                if k % 2 == 0 && k + 2 < 100_000 {
                    n["children"] = serde_json::json!([first + k + 2]);
                }
                nodes.push(n);
            }
            let scene = j["scenes"][0]["nodes"].as_array_mut().unwrap();
            scene.push(serde_json::json!(first));
            scene.push(serde_json::json!(first + 1));
        },
        |_, _| {},
    );
    let t = std::time::Instant::now();
    let rig = moco::export::rig::Rig::from_glb_bytes(&bytes, "robot.glb").unwrap();
    assert_eq!(rig.nodes.len(), 84 + 100_000);
    assert!(rig.bone_names().contains(&"Hips"));
    // The time is a benchmark's figure, not a test's: printed for the record.
    eprintln!("10⁵-node rig loaded in {:.2} s", t.elapsed().as_secs_f32());
}

#[test]
fn conditions_that_cannot_all_hold_are_named_together() {
    use moco::moco::scene::Scene;
    let scene = |conditions: serde_json::Value| -> Result<(), String> {
        let s: Scene =
            serde_json::from_value(serde_json::json!({"version": 4, "duration_secs": 4, "conditions": conditions}))
                .unwrap();
        s.validate()
    };
    let identity: Vec<[f32; 4]> = vec![[0.0, 0.0, 0.0, 1.0]; 22];
    let turned: Vec<[f32; 4]> = vec![[0.0, 0.0, 1.0, 0.0]; 22];
    let cases = [
        (
            "two waypoints 4 m apart at 1.5 s",
            serde_json::json!([
                {"kind": "waypoint", "position": [0.0, 0.0], "start_secs": 1.5, "end_secs": 1.5},
                {"kind": "waypoint", "position": [4.0, 0.0], "start_secs": 1.5, "end_secs": 1.5}
            ]),
            ["condition 0", "condition 1", "4.00 m"],
        ),
        (
            "a waypoint off a path",
            serde_json::json!([
                {"kind": "trajectory", "points": [[0.0, 0.0], [3.0, 0.0]], "start_secs": 0, "end_secs": 3},
                {"kind": "waypoint", "position": [1.5, 8.0], "start_secs": 1.5, "end_secs": 1.5}
            ]),
            ["condition 1", "condition 0", "from the waypoint"],
        ),
        (
            "an identity and a 180° key at 1.5 s",
            serde_json::json!([
                {"kind": "pose", "rotations": identity, "start_secs": 1.5, "end_secs": 1.5},
                {"kind": "pose", "rotations": turned, "start_secs": 1.5, "end_secs": 1.5}
            ]),
            ["condition 0", "condition 1", "180°"],
        ),
    ];
    for (what, conditions, says) in cases {
        let err = scene(conditions).expect_err(what);
        for s in says {
            assert!(err.contains(s), "{what}: {err}");
        }
        assert!(err.contains("conflict"), "{what}: {err}");
    }
    // What can hold is accepted: waypoints a walk apart, a waypoint on its path, the
    // same key twice, and keys of different parts.
    let fine = [
        serde_json::json!([
            {"kind": "waypoint", "position": [0.0, 0.0], "start_secs": 1.0, "end_secs": 1.0},
            {"kind": "waypoint", "position": [2.0, 0.0], "start_secs": 2.0, "end_secs": 2.0}
        ]),
        serde_json::json!([
            {"kind": "trajectory", "points": [[0.0, 0.0], [3.0, 0.0]], "start_secs": 0, "end_secs": 3},
            {"kind": "waypoint", "position": [1.5, 0.05], "start_secs": 1.5, "end_secs": 1.5}
        ]),
        serde_json::json!([
            {"kind": "pose", "rotations": identity, "start_secs": 1.5, "end_secs": 1.5},
            {"kind": "pose", "rotations": identity, "start_secs": 1.5, "end_secs": 1.5}
        ]),
        serde_json::json!([
            {"kind": "pose", "rotations": identity, "parts": ["legs"], "start_secs": 1.5, "end_secs": 1.5},
            {"kind": "pose", "rotations": turned, "parts": ["right_arm"], "start_secs": 1.5, "end_secs": 1.5}
        ]),
    ];
    for c in fine {
        scene(c.clone()).unwrap_or_else(|e| panic!("{c}: {e}"));
    }
}

#[test]
fn the_last_check_before_writing_a_glb_names_what_is_broken() {
    use moco::export::glb_check::{check_glb, CHECK_FAILED};
    let no_bin = |_: &serde_json::Value, _: &mut Vec<u8>| {};
    // The fixture rig as it ships, and the program's own exports, pass.
    check_glb(&mutated_robot(|_| {}, no_bin), "robot.glb").unwrap();
    let rig = moco::export::rig::Rig::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rigs/RobotExpressive.glb"),
    )
    .unwrap();
    let map = moco::export::rig::BoneMap::auto(&rig).unwrap();
    let glb = moco::export::rig::retargeted_glb_bytes(&rig, &map, &rest_take(3, 30.0), &Default::default()).unwrap();
    check_glb(&glb, "robot_walk.glb").unwrap();
    let take = moco::export::gltf::glb_bytes(&rest_take(3, 30.0), None, &Default::default()).unwrap();
    check_glb(&take, "take.glb").unwrap();
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    type EditBin = Box<dyn Fn(&serde_json::Value, &mut Vec<u8>)>;
    let ibm_at = |j: &serde_json::Value| {
        let acc = &j["accessors"][j["skins"][0]["inverseBindMatrices"].as_u64().unwrap() as usize];
        let view = &j["bufferViews"][acc["bufferView"].as_u64().unwrap() as usize];
        (view["byteOffset"].as_u64().unwrap_or(0) + acc["byteOffset"].as_u64().unwrap_or(0)) as usize
    };
    let none: EditBin = Box::new(no_bin);
    let cases: Vec<(&str, Edit, EditBin, &str)> = vec![
        (
            "a NaN inverse bind matrix",
            Box::new(|_| {}),
            Box::new(move |j, bin| {
                let at = ibm_at(j) + 64 * 3 + 4;
                bin[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
            }),
            "element 3, component 1 is NaN",
        ),
        (
            "JOINTS_0 of 500",
            Box::new(|_| {}),
            Box::new(|j, bin| {
                let view = &j["bufferViews"][j["accessors"][54]["bufferView"].as_u64().unwrap() as usize];
                let at = view["byteOffset"].as_u64().unwrap() as usize;
                bin[at..at + 2].copy_from_slice(&500u16.to_le_bytes());
            }),
            "names joint 500",
        ),
        (
            "a child out of range",
            Box::new(|j| j["nodes"][55]["children"] = serde_json::json!([54, 100000])),
            none,
            "node 55 `Hips`: child: 100000 is out of range",
        ),
        (
            "two parents",
            Box::new(|j| j["nodes"][66]["children"] = serde_json::json!([54])),
            Box::new(no_bin),
            "a node has one parent",
        ),
        (
            "a cycle",
            Box::new(|j| {
                // The root above Hips becomes Hips's child.
                let parent_of = |j: &serde_json::Value, n: u64| {
                    (0..j["nodes"].as_array().unwrap().len()).find(|&p| {
                        j["nodes"][p]["children"]
                            .as_array()
                            .is_some_and(|c| c.contains(&n.into()))
                    })
                };
                let mut root = 55;
                while let Some(p) = parent_of(j, root as u64) {
                    root = p;
                }
                j["nodes"][55]["children"].as_array_mut().unwrap().push(root.into());
            }),
            Box::new(no_bin),
            "its own ancestor",
        ),
        (
            "a view past the buffer",
            Box::new(|j| j["bufferViews"][0]["byteOffset"] = serde_json::json!(1u64 << 32)),
            Box::new(no_bin),
            "bufferView 0: bytes 4294967296",
        ),
        (
            "an accessor past its view",
            Box::new(|j| j["accessors"][0]["count"] = serde_json::json!(1_000_000_000)),
            Box::new(no_bin),
            "needs bytes",
        ),
        (
            "a skin joint out of range",
            Box::new(|j| j["skins"][0]["joints"][0] = serde_json::json!(5000)),
            Box::new(no_bin),
            "skin 0: joint: 5000 is out of range",
        ),
    ];
    for (what, edit, edit_bin, says) in cases {
        let bytes = mutated_robot(edit, edit_bin);
        let e = check_glb(&bytes, "robot_walk.glb")
            .err()
            .unwrap_or_else(|| panic!("{what}: passed"))
            .to_string();
        assert!(
            e.starts_with("robot_walk.glb: ")
                && e.contains(CHECK_FAILED)
                && e.contains(says)
                && e.contains("nothing was written"),
            "{what}: {e}"
        );
    }
}
