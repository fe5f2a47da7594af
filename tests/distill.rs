//! `moco train --distill`: a few-step student of a (tiny) T2M teacher on shards cut
//! from real Bandai and CMU clips (tests/fixtures): its validation loss against the
//! teacher's targets falls, a second run resumes from the saved step, and the sampler
//! takes the student in place of the teacher.

mod common;

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::AtomicBool;

use moco::moco::sampler::{generate, Models};
use moco::moco::scene::{Sampler, Scene, SceneCondition};
use moco::model::checkpoint::Checkpoint;
use moco::motion::dataset::ClipInfo;
use moco::motion::features::{FEATURE_FPS, FEATURE_LAYOUT_VERSION};
use safetensors::tensor::{Dtype, TensorView};

/// A shard of three real clips (40-frame windows every 20 frames) as `moco dataset
/// build` writes it.
fn write_shard(path: &Path) {
    let skeleton = moco::body::Skeleton::rest();
    let clips = [
        ("bandai_walk_normal.bvh", "a person walks forward"),
        ("bandai_bye_normal.bvh", "a person waves goodbye"),
        ("cmu_07_01_walk.bvh", "someone walks"),
    ];
    let (mut body, mut infos, mut windows) = (Vec::new(), Vec::new(), Vec::<i32>::new());
    for (ci, (file, caption)) in clips.iter().enumerate() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(file);
        let m = moco::motion::retarget::load_bvh_motion(&p, &skeleton)
            .unwrap()
            .resampled(FEATURE_FPS);
        let b = moco::motion::features::encode_body(&m, &skeleton).0;
        let frames = b.len() / moco::motion::features::BODY_DIM;
        let offset = body.len() / moco::motion::features::BODY_DIM;
        for (s, len) in moco::motion::dataset::window_starts(frames, 40, 20) {
            windows.extend([(offset + s) as i32, len as i32, ci as i32]);
        }
        infos.push(ClipInfo {
            name: file.to_string(),
            source: "bandai".into(),
            label: "test".into(),
            mirrored: false,
            captions: vec![caption.to_string()],
            frame_offset: offset,
            frames,
            body_dims: None,
        });
        body.extend(b);
    }
    let frames = body.len() / moco::motion::features::BODY_DIM;
    let bytes = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let (body_b, traj_b) = (bytes(&body), bytes(&vec![0.0; frames * 3]));
    let win_b: Vec<u8> = windows.iter().flat_map(|v| v.to_le_bytes()).collect();
    let views = vec![
        (
            "body",
            TensorView::new(Dtype::F32, vec![frames, moco::motion::features::BODY_DIM], &body_b).unwrap(),
        ),
        (
            "trajectory",
            TensorView::new(Dtype::F32, vec![frames, 3], &traj_b).unwrap(),
        ),
        (
            "windows",
            TensorView::new(Dtype::I32, vec![windows.len() / 3, 3], &win_b).unwrap(),
        ),
    ];
    let meta = HashMap::from([
        ("layout_version".to_string(), FEATURE_LAYOUT_VERSION.to_string()),
        ("clips".to_string(), serde_json::to_string(&infos).unwrap()),
    ]);
    std::fs::write(path, safetensors::serialize(views, Some(meta)).unwrap()).unwrap();
}

fn distill(teacher: &Path, data: &Path, out: &Path, steps: usize, extra: &[&str]) {
    let status = Command::new(env!("CARGO_BIN_EXE_moco"))
        .args(["train", "--model", "t2m", "--quiet", "--threads", "2"])
        .args(extra)
        .arg("--distill")
        .arg(teacher)
        .arg("--data")
        .arg(data)
        .arg("--out")
        .arg(out)
        .args([
            "--sources",
            "bandai",
            "--batch",
            "6",
            "--max-frames",
            "40",
            "--lr",
            "2e-3",
        ])
        .args(["--warmup", "1", "--val-every", "10", "--checkpoint-every", "10"])
        .args(["--steps", &steps.to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

/// (step, validation loss with the condition, without) of every validation row.
fn val_rows(out: &Path) -> Vec<(usize, f64, f64)> {
    std::fs::read_to_string(out.join("loss.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f[0].parse().ok()?, f[4].parse().ok()?, f[6].parse().ok()?))
        })
        .collect()
}

#[test]
fn distillation_lowers_its_loss_resumes_from_its_step_and_samples_in_place_of_the_teacher() {
    let dir = tempfile::tempdir().unwrap();
    let (models, data, out) = (
        dir.path().join("models"),
        dir.path().join("shards"),
        dir.path().join("student"),
    );
    common::write_tiny_models(&models);
    std::fs::create_dir_all(&data).unwrap();
    write_shard(&data.join("bandai-train.safetensors"));
    write_shard(&data.join("bandai-val.safetensors"));

    distill(&models.join("t2m"), &data, &out, 20, &[]);
    let rows = val_rows(&out);
    assert_eq!(rows.iter().map(|r| r.0).collect::<Vec<_>>(), vec![10, 20]);

    // Resume: the next run continues at step 20 and appends 30 and 40.
    distill(&models.join("t2m"), &data, &out, 40, &[]);
    let rows = val_rows(&out);
    assert_eq!(rows.iter().map(|r| r.0).collect::<Vec<_>>(), vec![10, 20, 30, 40]);
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("train_state.json")).unwrap()).unwrap();
    assert_eq!(state["step"], 40);
    // Against the fixed validation targets, with and without the condition, over the
    // two runs: 30 steps of a tiny model move them by 5–25 %, while from one step to the
    // next they wobble, and the losses differ from run to run of the same commit (0.73
    // and 0.81 at step 20), so the claim is made across the resume, not at every step.
    let (first, last) = (rows[0], rows[3]);
    assert!(last.1 < first.1 && last.2 < first.2, "{rows:?}");
    // Resumed again with the root-motion dims weighted: it runs on to 50 and the card
    // says so (at this weight the root term dominates, so no loss claim is made here).
    distill(&models.join("t2m"), &data, &out, 50, &["--distill-root-weight", "8"]);
    assert_eq!(val_rows(&out).last().map(|r| r.0), Some(50));

    // The model card, and the student sampling in the teacher's slot.
    let student = Checkpoint::load(&out, &candle_core::Device::Cpu).unwrap();
    let card = student.meta.distilled.clone().unwrap();
    assert_eq!((card.sampler_steps, card.teacher_steps), (5, 20));
    assert_eq!(card.guidance_folded, Some(2.5));
    assert!(card.method.contains("root-motion error weighted 8"), "{}", card.method);
    assert_eq!(student.meta.trained_steps, 50);
    assert_eq!(
        student.model.config,
        Checkpoint::load(&models.join("t2m"), &candle_core::Device::Cpu)
            .unwrap()
            .model
            .config
    );
    let fast = dir.path().join("fast");
    std::fs::create_dir_all(&fast).unwrap();
    std::fs::create_dir_all(fast.join("t2m")).unwrap();
    for f in ["config.json", "model.safetensors", "stats.safetensors"] {
        std::fs::copy(out.join(f), fast.join("t2m").join(f)).unwrap();
    }
    let mut scene = Scene::new(4.0);
    scene.sampler = Sampler::Dpmpp;
    scene.steps = 5;
    scene.conditions = vec![SceneCondition::text("a person walks forward", 0.0, 4.0)];
    let never = AtomicBool::new(false);
    let (m_fast, m_teacher) = (Models::load(&fast), Models::load(&models));
    let mut calls = 0;
    let a = generate(&scene, &m_fast, &mut |_, _| calls += 1, &never).unwrap();
    let b = generate(&scene, &m_fast, &mut |_, _| {}, &never).unwrap();
    let t = generate(&scene, &m_teacher, &mut |_, _| {}, &never).unwrap();
    assert_eq!(calls, 5);
    assert_eq!(a.body, b.body);
    assert!(a.body.iter().all(|x| x.is_finite()));
    assert_ne!(a.body, t.body);

    // Packed for shipping (`moco pack`): f16 weights, half the bytes, its card kept, and
    // in the fast slot beside the teacher it samples the same motion to f16 precision.
    let packed = models.join("t2m_fast");
    let status = Command::new(env!("CARGO_BIN_EXE_moco"))
        .arg("pack")
        .arg(&out)
        .arg("--out")
        .arg(&packed)
        .status()
        .unwrap();
    assert!(status.success());
    let size = |p: &Path| std::fs::metadata(p.join("model.safetensors")).unwrap().len() as f64;
    let ratio = size(&packed) / size(&out);
    assert!((0.45..0.55).contains(&ratio), "{ratio}");
    assert!(!packed.join("train_state.safetensors").exists());
    let m_packed = Models::load(&models);
    let card_back = m_packed.t2m_fast.get().unwrap().meta.distilled.clone().unwrap();
    assert_eq!(card_back, card);
    let p = generate(&scene, &m_packed, &mut |_, _| {}, &never).unwrap();
    let n = a.body.len() as f32;
    let mean_diff = p.body.iter().zip(&a.body).map(|(x, y)| (x - y).abs()).sum::<f32>() / n;
    let mean_abs = a.body.iter().map(|x| x.abs()).sum::<f32>() / n;
    assert!(
        mean_diff > 0.0 && mean_diff < 0.01 * mean_abs,
        "mean |difference| {mean_diff} of {mean_abs}"
    );
    // The root weight is refused out of range and for a model without root motion.
    for (model, w) in [("t2m", "nan"), ("t2m", "1e9"), ("s2d", "4")] {
        let out = Command::new(env!("CARGO_BIN_EXE_moco"))
            .args([
                "train",
                "--model",
                model,
                "--quiet",
                "--steps",
                "1",
                "--distill-root-weight",
                w,
            ])
            .arg("--distill")
            .arg(models.join(model))
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(dir.path().join("refused"))
            .output()
            .unwrap();
        assert!(!out.status.success(), "{model} {w}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("--distill-root-weight"),
            "{model} {w}"
        );
    }
    // A folder that is not a checkpoint: an error naming it, nothing written.
    let bad = Command::new(env!("CARGO_BIN_EXE_moco"))
        .arg("pack")
        .arg(dir.path())
        .arg("--out")
        .arg(dir.path().join("nowhere"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("config.json"));
    assert!(!dir.path().join("nowhere").exists());
}
