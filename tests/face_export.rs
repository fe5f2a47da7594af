//! The default human's face in exports: glTF morph targets with ARKit names and their
//! weights animation (Khronos glTF-Validator: 0 errors, 0 warnings; Blender imports the
//! shape keys animated), the curves alone as CSV/JSON, and a body without a face.

use std::path::Path;
use std::process::Command;

use moco::body::character::Character;
use moco::body::face::FACE_SHAPE_NAMES;
use moco::body::Skeleton;
use moco::encode::audio::{analyze, load_audio};
use moco::encode::face::{face_curves, FaceAudio, FaceCurves};
use moco::export::gltf::{self as gx, GltfOptions};
use moco::motion::Motion;

fn validate_clean(path: &Path) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/gltf_validate.js");
    let out = Command::new("node").arg(&script).arg(path).output().expect("node runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let issues = &report["issues"];
    let messages = issues["messages"].to_string();
    assert_eq!(issues["numErrors"], 0, "{messages}");
    assert_eq!(issues["numWarnings"], 0, "{messages}");
    eprintln!(
        "validator on {}: {} errors, {} warnings, {} infos",
        path.display(),
        issues["numErrors"],
        issues["numWarnings"],
        issues["numInfos"]
    );
}

/// 10 s at 20 fps standing, with the face curves of the BEAT2 excerpt at 30 fps.
fn speech_take() -> (Motion, FaceCurves) {
    let clip = load_audio(Path::new("assets/speech/beat2_scott_0_2_2_10s.wav")).unwrap();
    let f = analyze(&clip, None).unwrap();
    let m = Motion::rest(20.0, f.frames, &Skeleton::rest());
    let c = face_curves(&m, Some(&FaceAudio::from_features(&f)), 5, 30.0);
    (m, c)
}

#[test]
fn glb_has_arkit_morph_targets_animated_and_passes_the_validator_and_blender() {
    let dir = tempfile::tempdir().unwrap();
    let human = Character::default_human(Path::new("assets")).unwrap();
    let (m, curves) = speech_take();
    let opts = GltfOptions {
        face_curves: Some(curves.clone()),
        ..Default::default()
    };
    let path = dir.path().join("face.glb");
    gx::write_glb(&path, &m, Some(&human), &opts).unwrap();
    validate_clean(&path);
    let (doc, _, _) = gltf::import(&path).unwrap();
    let mesh = doc.meshes().next().unwrap();
    let prim = mesh.primitives().next().unwrap();
    assert_eq!(prim.morph_targets().count(), FACE_SHAPE_NAMES.len());
    let extras: serde_json::Value = serde_json::from_str(mesh.extras().as_ref().unwrap().get()).unwrap();
    assert_eq!(extras["targetNames"], serde_json::json!(FACE_SHAPE_NAMES));
    let (w, frames) = morph_weights_of(&path);
    assert_eq!(w.len(), frames * FACE_SHAPE_NAMES.len());
    // The jawOpen column is the curve written.
    let jaw: Vec<f32> = (0..frames).map(|f| w[f * FACE_SHAPE_NAMES.len()]).collect();
    let want = curves.curve(0);
    for f in 0..frames.min(want.len()) {
        assert!((jaw[f] - want[f]).abs() < 1e-6, "frame {f}");
    }
    assert!(jaw.iter().copied().fold(0.0f32, f32::max) > 0.3);
    // Blender imports the shape keys with animated values.
    if Command::new("blender").arg("--version").output().is_ok() {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/blender_face_check.py");
        let out = Command::new("blender")
            .args(["-b", "--factory-startup", "--python-exit-code", "1", "--python"])
            .arg(&script)
            .arg("--")
            .arg(&path)
            .args(["jawOpen=0.3", "eyeBlinkLeft=0.9", "eyeBlinkRight=0.9"])
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        let line = stdout.lines().find(|l| l.starts_with("BLENDER_FACE")).unwrap_or("");
        eprintln!("{line}");
        assert!(out.status.success() && line.starts_with("BLENDER_FACE {"), "{stdout}");
    }
}

#[test]
fn a_body_without_a_face_still_exports() {
    let dir = tempfile::tempdir().unwrap();
    let assets = dir.path().join("assets");
    std::fs::create_dir_all(assets.join("face")).unwrap();
    std::os::unix::fs::symlink(std::fs::canonicalize("assets/anny").unwrap(), assets.join("anny")).unwrap();
    std::fs::write(moco::body::face::default_face_path(&assets), b"MOCOFACE\x01\x00").unwrap();
    let human = Character::default_human(&assets).unwrap();
    assert!(human.face.is_none() && human.face_error.as_deref().unwrap_or("").contains("truncated"));
    let (m, _) = speech_take();
    let path = dir.path().join("body.glb");
    gx::write_glb(&path, &m, Some(&human), &GltfOptions::default()).unwrap();
    validate_clean(&path);
    let (doc, _, _) = gltf::import(&path).unwrap();
    let prim = doc.meshes().next().unwrap().primitives().next().unwrap();
    assert_eq!(prim.morph_targets().count(), 0);
    assert!(prim.get(&gltf::Semantic::Positions).unwrap().count() > 10_000);
}

#[test]
fn curves_alone_as_csv_and_json() {
    let (_, c) = speech_take();
    let csv = c.to_csv();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    assert_eq!(&header[2..], &FACE_SHAPE_NAMES[..]);
    assert_eq!(csv.lines().count(), c.frame_count() + 1);
    assert_eq!(c.frame_count(), 300);
    let row: Vec<f32> = csv
        .lines()
        .nth(100)
        .unwrap()
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect();
    assert_eq!(row.len(), 12);
    assert!((row[1] - 99.0 / 30.0).abs() < 1e-3);
    let j = c.to_json();
    assert_eq!(j["fps"], 30.0);
    assert_eq!(j["frames"].as_array().unwrap().len(), 300);
}

/// A GLB's morph-target weights animation: the weights (frames × targets) and frames.
fn morph_weights_of(path: &Path) -> (Vec<f32>, usize) {
    let (doc, buffers, _) = gltf::import(path).unwrap();
    let anim = doc.animations().next().unwrap();
    let ch = anim
        .channels()
        .find(|c| c.target().property() == gltf::animation::Property::MorphTargetWeights)
        .expect("a weights channel");
    let reader = ch.reader(|b| Some(&buffers[b.index()]));
    let gltf::animation::util::ReadOutputs::MorphTargetWeights(w) = reader.read_outputs().unwrap() else {
        panic!("weights output")
    };
    (w.into_f32().collect(), reader.read_inputs().unwrap().count())
}

/// The jawOpen weights of a GLB's animation, frame by frame.
fn jaw_open_of(path: &Path) -> Vec<f32> {
    let (w, _) = morph_weights_of(path);
    w.chunks(FACE_SHAPE_NAMES.len()).map(|r| r[0]).collect()
}

#[test]
fn a_take_saved_as_npz_keeps_its_lip_sync_through_moco_export() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scene = dir.path().join("speech.scene.json");
    let wav = root.join("assets/speech/beat2_scott_0_2_2_10s.wav");
    std::fs::write(
        &scene,
        serde_json::json!({
            "version": 4, "duration_secs": 4, "seed": 3,
            "conditions": [
                {"kind": "text", "prompt": "a person stands still", "start_secs": 0, "end_secs": 4},
                {"kind": "audio", "file": wav, "offset_secs": 1, "start_secs": 0, "end_secs": 4}
            ]
        })
        .to_string(),
    )
    .unwrap();
    let moco = |args: &[&std::ffi::OsStr]| {
        let out = Command::new(env!("CARGO_BIN_EXE_moco")).args(args).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let (npz, direct, via) = (
        dir.path().join("take.npz"),
        dir.path().join("direct.glb"),
        dir.path().join("via.glb"),
    );
    moco(&[
        "generate".as_ref(),
        scene.as_os_str(),
        "--out".as_ref(),
        npz.as_os_str(),
    ]);
    moco(&[
        "generate".as_ref(),
        scene.as_os_str(),
        "--out".as_ref(),
        direct.as_os_str(),
    ]);
    let said = moco(&["export".as_ref(), npz.as_os_str(), "--out".as_ref(), via.as_os_str()]);
    assert!(!said.contains("no face curves"), "{said}");
    let (a, b) = (jaw_open_of(&direct), jaw_open_of(&via));
    assert_eq!(a.len(), b.len());
    let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 0.01, "jawOpen differs by up to {worst}");
    // The mouth moves with the speech, not stuck shut.
    let peak = b.iter().copied().fold(0.0f32, f32::max);
    assert!(peak > 0.2, "jawOpen peaks at {peak}");
    validate_clean(&via);

    // A take without face curves (another tool's npz) exports, and says so.
    let plain = dir.path().join("plain.npz");
    let m = moco::motion::npz::load_take(&npz).unwrap();
    moco::export::npz::write_npz(&m, None, false, &plain).unwrap();
    let said = moco(&[
        "export".as_ref(),
        plain.as_os_str(),
        "--out".as_ref(),
        dir.path().join("plain.glb").as_os_str(),
    ]);
    assert!(said.contains("no face curves"), "{said}");
}
