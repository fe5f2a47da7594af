//! `scripts/install PREFIX` into a scratch prefix (copying this build's binary): the
//! installed `moco` finds its models and assets beside itself, from `/` with no
//! environment, gives the same bytes as the checkout, names a missing or broken model's
//! file and the fix, and its uninstall removes what it installed.

use std::path::Path;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_moco");

/// Runs `moco` from `/` with an empty environment.
fn moco_bare(moco: &Path, args: &[&str]) -> Output {
    Command::new(moco)
        .args(args)
        .current_dir("/")
        .env_clear()
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn installed_moco_runs_from_anywhere_and_names_what_is_missing() {
    let tmp = tempfile::tempdir().unwrap();
    let prefix = tmp.path().join("prefix with space");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new("bash")
        .arg(root.join("scripts/install"))
        .arg(&prefix)
        .env("MOCO_BIN", BIN)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let moco = prefix.join("bin/moco");
    let share = prefix.join("share/moco-studio");
    for f in [
        "models/t2m/model.safetensors",
        "models/minilm/model.safetensors",
        "models/silero_vad/silero_vad_16k.safetensors",
        "assets/anny/3dobjs/base.obj",
        "assets/demo.scene.json",
        "assets/speech/beat2_scott_0_2_2_10s.wav",
        "uninstall",
    ] {
        assert!(share.join(f).is_file(), "{f} not installed");
    }
    let desktop = std::fs::read_to_string(prefix.join("share/applications/moco-studio.desktop")).unwrap();
    assert!(
        desktop.contains(&format!("Exec=\"{}\" edit %f", moco.display())),
        "{desktop}"
    );
    let icon = desktop.lines().find_map(|l| l.strip_prefix("Icon=")).unwrap();
    assert!(Path::new(icon).is_file(), "{icon}");

    let o = moco_bare(&moco, &["paths"]);
    assert!(
        o.status.success() && text(&o).contains(&share.display().to_string()),
        "{}",
        text(&o)
    );

    // A small scene of the installed assets (text and speech), from `/`.
    let scene = tmp.path().join("small.scene.json");
    let speech = share.join("assets/speech/beat2_scott_0_2_2_10s.wav");
    std::fs::write(
        &scene,
        format!(
            r#"{{"version": 2, "duration_secs": 4, "seed": 3, "conditions": [
                {{"kind": "text", "prompt": "a person walks forward", "start_secs": 0, "end_secs": 4}},
                {{"kind": "audio", "file": {:?}, "start_secs": 1, "end_secs": 3}}]}}"#,
            speech.display().to_string()
        ),
    )
    .unwrap();
    let out = tmp.path().join("x.npz");
    let (scene_s, out_s) = (scene.display().to_string(), out.display().to_string());
    let o = moco_bare(&moco, &["generate", &scene_s, "--out", &out_s, "--steps", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    // The same bytes as this build with the checkout's data.
    let ours = tmp.path().join("ours.npz");
    let o = Command::new(BIN)
        .args(["--data-dir", env!("CARGO_MANIFEST_DIR"), "generate", &scene_s, "--out"])
        .arg(&ours)
        .args(["--steps", "2"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&ours).unwrap());

    // Broken: the file and the reason. Absent: where it was looked for and the fix.
    let weights = share.join("models/t2m/model.safetensors");
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
    let o = moco_bare(&moco, &["generate", &scene_s, "--out", &out_s, "--steps", "2"]);
    let e = text(&o);
    assert!(!o.status.success() && e.contains(&weights.display().to_string()), "{e}");
    assert!(e.contains("cannot be used") && e.contains("scripts/install"), "{e}");
    std::fs::remove_dir_all(share.join("models/t2m")).unwrap();
    let o = moco_bare(&moco, &["generate", &scene_s, "--out", &out_s, "--steps", "2"]);
    let e = text(&o);
    let config = share.join("models/t2m/config.json");
    assert!(!o.status.success() && e.contains(&config.display().to_string()), "{e}");
    assert!(e.contains("scripts/setup") && e.contains("MOCO_STUDIO_DATA"), "{e}");
    // Not the checkout's models behind the user's back: the installed data is the data.
    assert!(!e.contains(env!("CARGO_MANIFEST_DIR")), "{e}");

    let o = Command::new("bash").arg(share.join("uninstall")).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(!moco.exists() && !share.exists());
    assert!(!prefix.join("share/applications/moco-studio.desktop").exists());
}
