//! Each model slot keeps why it is absent or broken, and a scene that needs the model
//! reports that: the file, the reason and what to do. Tiny untrained denoisers.

mod common;

use std::path::Path;
use std::sync::atomic::AtomicBool;

use moco::moco::sampler::{generate, Models};
use moco::moco::scene::{ConditionKind, Scene, SceneCondition};
use moco::model::checkpoint::Slot;
use moco::motion::stats::FeatureStats;

fn text_scene() -> Scene {
    let mut s = Scene::new(3.0);
    s.steps = 2;
    s.conditions = vec![SceneCondition {
        kind: ConditionKind::Text {
            prompt: "a person walks forward".into(),
        },
        start_secs: 0.0,
        end_secs: 3.0,
        parts: vec![],
        cfg: None,
    }];
    s
}

fn error_of(m: &Models) -> String {
    let never = AtomicBool::new(false);
    match generate(&text_scene(), m, &mut |_, _| {}, &never) {
        Ok(_) => String::new(),
        Err(e) => e.to_string(),
    }
}

fn truncate(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    std::fs::write(path, &bytes[..bytes.len() / 3]).unwrap();
}

#[test]
fn absent_and_broken_models_say_which_file_and_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    common::write_tiny_models(dir.path());
    let m = Models::load(dir.path());
    assert!(m.t2m.get().is_some() && m.s2d.get().is_some());
    assert!(error_of(&m).is_empty(), "{}", error_of(&m));

    // Absent: the folder, and how to get it.
    std::fs::remove_dir_all(dir.path().join("t2m")).unwrap();
    let m = Models::load(dir.path());
    assert!(matches!(m.t2m, Slot::Absent(_)));
    let e = error_of(&m);
    assert!(e.contains("T2M") && e.contains("t2m/config.json"), "{e}");
    assert!(e.contains("scripts/setup") && e.contains("MOCO_STUDIO_DATA"), "{e}");
    common::write_tiny_models(dir.path());

    // Truncated weights: the file and the reason, not "absent".
    let weights = dir.path().join("t2m/model.safetensors");
    truncate(&weights);
    let m = Models::load(dir.path());
    assert!(m.t2m.broken().is_some());
    let e = error_of(&m);
    assert!(
        e.contains(&weights.display().to_string()) && e.contains("cannot be used"),
        "{e}"
    );
    assert!(e.contains("reinstall") && e.contains("moco train --model t2m"), "{e}");
    common::write_tiny_models(dir.path());

    // Weights of another shape than config.json says.
    std::fs::copy(
        dir.path().join("t2v/model.safetensors"),
        dir.path().join("s2g/model.safetensors"),
    )
    .unwrap();
    let m = Models::load(dir.path());
    let e = m.s2g.broken().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("s2g/model.safetensors"), "{e}");
    common::write_tiny_models(dir.path());

    // A broken optional S2D fails loudly rather than leaving hands and face at rest.
    truncate(&dir.path().join("s2d/model.safetensors"));
    let e = error_of(&Models::load(dir.path()));
    assert!(
        e.contains("S2D") && e.contains("s2d/model.safetensors") && e.contains("remove"),
        "{e}"
    );
    // An absent one is fine.
    std::fs::remove_dir_all(dir.path().join("s2d")).unwrap();
    assert!(error_of(&Models::load(dir.path())).is_empty());
}

#[test]
fn the_normalisation_check_runs_on_every_load() {
    let dir = tempfile::tempdir().unwrap();
    common::write_tiny_models(dir.path());
    // T2V on other root-velocity statistics than T2M's.
    let stats = dir.path().join("t2v/stats.safetensors");
    let mut s = FeatureStats::load(&stats, "", 3).unwrap();
    let cs = FeatureStats::load(&stats, "cond_", 2).unwrap();
    s.std = vec![0.5; 3];
    FeatureStats::save_many(&[("", &s), ("cond_", &cs)], &stats).unwrap();
    let m = Models::load(dir.path());
    let e = m.t2v.broken().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("t2v") && e.contains("normalisation"), "{e}");
    assert!(m.check_shared_stats().is_err());
    assert!(m.t2m.get().is_some() && m.s2g.get().is_some());
}

/// A model folder that is there without its model card, or empty, is damaged, not
/// absent: a students' folder like that fell back to the teacher without a word.
#[test]
fn a_model_folder_without_its_card_is_reported_as_damaged() {
    let dir = tempfile::tempdir().unwrap();
    common::write_tiny_models(dir.path());
    let fast = dir.path().join("t2m_fast");
    std::fs::create_dir_all(&fast).unwrap();
    let m = Models::load(dir.path());
    let e = m.t2m_fast.broken().map(|e| e.to_string()).unwrap_or_default();
    assert!(
        e.contains("t2m_fast") && e.contains("is empty") && e.contains("git checkout"),
        "{e}"
    );
    std::fs::write(fast.join("model.safetensors"), b"x").unwrap();
    let m = Models::load(dir.path());
    let e = m.t2m_fast.broken().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("has no config.json"), "{e}");
    // No folder at all is still just absent.
    std::fs::remove_dir_all(&fast).unwrap();
    assert!(matches!(Models::load(dir.path()).t2m_fast, Slot::Absent(_)));
}

/// A scene's own speech model (`speech_model`, `moco generate --speech-model`): a folder
/// that is not a speech model, or is missing, is refused by name; one that is loads and
/// drives the speech; models loaded without it refuse the scene instead of quietly
/// using the shipped S2G.
#[test]
fn a_scene_picks_its_own_speech_model_or_says_why_not() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let models = root.join("models");
    let dir = tempfile::tempdir().unwrap();
    let scene_path = dir.path().join("speech.json");
    let own = dir.path().join("my_s2g");
    std::fs::create_dir_all(&own).unwrap();
    for f in ["config.json", "model.safetensors", "stats.safetensors"] {
        std::fs::copy(models.join("s2g").join(f), own.join(f)).unwrap();
    }
    let wav = root.join("tests/fixtures/beat2_scott_20s.wav");
    let json = format!(
        r#"{{"version": 4, "duration_secs": 4, "steps": 5, "speech_model": "my_s2g",
            "conditions": [{{"kind": "audio", "file": "{}", "start_secs": 0, "end_secs": 4}}]}}"#,
        wav.display()
    );
    std::fs::write(&scene_path, json).unwrap();
    let scene = Scene::load(&scene_path).unwrap();
    // Relative to the scene file.
    assert_eq!(scene.speech_model.as_deref(), Some(own.as_path()));
    let m = Models::for_scene(&models, &scene).unwrap();
    let never = AtomicBool::new(false);
    let g = generate(&scene, &m, &mut |_, _| {}, &never).unwrap();
    assert_eq!(g.motion.frame_count(), 80);
    // The shipped models alone refuse it.
    let plain = Models::load(&models);
    let e = generate(&scene, &plain, &mut |_, _| {}, &never)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("my_s2g") && e.contains("speech_model"), "{e}");
    // Not a speech model, or no model at all.
    for (bad, why) in [
        (models.join("t2v"), "not a speech-to-gesture"),
        (dir.path().join("nothing"), "no config.json"),
    ] {
        let mut s = scene.clone();
        s.speech_model = Some(bad.clone());
        let e = Models::for_scene(&models, &s).err().expect("refused").to_string();
        assert!(e.contains(&bad.display().to_string()) && e.contains(why), "{e}");
    }
}
