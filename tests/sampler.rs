//! The MOCO sampler end to end with tiny untrained denoisers (real encoders, real
//! speech): determinism, every condition kind, cancellation, long timelines, bad scenes,
//! and the L-BFGS trajectory guidance.

mod common;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use moco::moco::sampler::{generate, root_path, Models};
use moco::moco::scene::{ConditionKind, Sampler, Scene, SceneCondition, Variant};
use moco::moco::MocoError;

fn tiny_models(dir: &Path) -> Models {
    common::write_tiny_models(dir);
    Models::load(dir)
}

fn speech() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/beat2_scott_20s.wav")
}

fn cond(kind: ConditionKind, a: f32, b: f32) -> SceneCondition {
    SceneCondition::new(kind, a, b)
}

fn mixed_scene() -> Scene {
    let mut s = Scene::new(12.0);
    // The reference sampler unless a test switches it (new scenes default to the fast one).
    s.sampler = Sampler::Full;
    s.steps = 4;
    s.seed = 11;
    s.conditions = vec![
        cond(
            ConditionKind::Text {
                prompt: "a person walks forward".into(),
            },
            0.0,
            8.0,
        ),
        cond(
            ConditionKind::Audio {
                file: speech(),
                offset_secs: 1.0,
                gain: 1.0,
            },
            2.0,
            10.0,
        ),
        cond(
            ConditionKind::Text {
                prompt: "a person waves".into(),
            },
            8.0,
            12.0,
        ),
        cond(
            ConditionKind::Trajectory {
                points: vec![[0.0, 0.0], [0.0, -3.0], [2.0, -4.0]],
            },
            0.0,
            6.0,
        ),
    ];
    s
}

#[test]
fn same_scene_and_seed_give_the_same_bytes_for_every_variant() {
    let dir = tempfile::tempdir().unwrap();
    let m = tiny_models(dir.path());
    let never = AtomicBool::new(false);
    for v in [
        Variant::Moco,
        Variant::TextOnly,
        Variant::AudioOnly,
        Variant::WeightedAverage,
        Variant::CombineLast,
    ] {
        let mut s = mixed_scene();
        s.variant = v;
        let mut calls = 0;
        let a = generate(&s, &m, &mut |_, _| calls += 1, &never).unwrap();
        let b = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
        assert_eq!(a.motion.frame_count(), 240);
        assert_eq!(a.body, b.body, "{v:?}");
        assert_eq!(a.motion, b.motion, "{v:?}");
        assert!(calls >= s.steps, "{v:?}: {calls} progress calls");
        assert!(a.body.iter().all(|x| x.is_finite()));
        let out = dir.path().join(format!("{v:?}.npz"));
        moco::export::npz::write_npz(&a.motion, None, false, &out).unwrap();
        let out2 = dir.path().join(format!("{v:?}-2.npz"));
        moco::export::npz::write_npz(&b.motion, None, false, &out2).unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&out2).unwrap());
    }
    // The few-step sampler: the same bytes for the same scene and seed, and not the
    // full sampler's motion.
    for sampler in [Sampler::Dpmpp, Sampler::Full] {
        let mut s = mixed_scene();
        s.sampler = sampler;
        let mut calls = 0;
        let a = generate(&s, &m, &mut |_, _| calls += 1, &never).unwrap();
        let b = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
        assert_eq!(calls, s.steps, "{sampler:?}");
        let (pa, pb) = (dir.path().join("a.npz"), dir.path().join("b.npz"));
        moco::export::npz::write_npz(&a.motion, None, false, &pa).unwrap();
        moco::export::npz::write_npz(&b.motion, None, false, &pb).unwrap();
        assert_eq!(std::fs::read(&pa).unwrap(), std::fs::read(&pb).unwrap(), "{sampler:?}");
        assert!(a.body.iter().all(|x| x.is_finite()));
    }
    let mut s = mixed_scene();
    let full = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
    s.sampler = Sampler::Dpmpp;
    let fast = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
    assert_ne!(full.body, fast.body);
    // A different seed gives a different motion.
    let mut s = mixed_scene();
    let a = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
    s.seed = 12;
    let b = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
    assert_ne!(a.body, b.body);
}

#[test]
fn cancelling_stops_and_a_three_minute_timeline_works() {
    let dir = tempfile::tempdir().unwrap();
    let m = tiny_models(dir.path());
    let cancel = AtomicBool::new(false);
    let mut s = mixed_scene();
    s.steps = 10;
    let e = generate(
        &s,
        &m,
        &mut |k, _| {
            if k == 2 {
                cancel.store(true, Ordering::Relaxed)
            }
        },
        &cancel,
    )
    .err()
    .unwrap();
    assert!(matches!(e, MocoError::Cancelled));
    let mut long = Scene::new(180.0);
    long.steps = 2;
    long.conditions = (0..9)
        .map(|i| {
            cond(
                ConditionKind::Text {
                    prompt: format!("step {i}"),
                },
                i as f32 * 20.0,
                i as f32 * 20.0 + 18.0,
            )
        })
        .collect();
    let never = AtomicBool::new(false);
    let g = generate(&long, &m, &mut |_, _| {}, &never).unwrap();
    assert_eq!(g.motion.frame_count(), 3600);
    // Every frame is there and finite: features, joint rotations (unit) and root.
    assert_eq!(g.body.len(), 3600 * moco::motion::features::BODY_DIM);
    assert!(g.body.iter().all(|v| v.is_finite()));
    assert_eq!(g.motion.local_rotations.len(), 3600 * moco::body::JOINT_COUNT);
    assert!(g
        .motion
        .local_rotations
        .iter()
        .all(|q| q.is_finite() && (q.length() - 1.0).abs() < 1e-3));
    assert_eq!(g.motion.root_translation.len(), 3600);
    assert!(g.motion.root_translation.iter().all(|p| p.is_finite()));
    // Every 20 s block of the timeline is assigned its own text clip, so no frame is left
    // to the unconditional prior by accident.
    for (i, c) in long.conditions.iter().enumerate() {
        let mid = ((c.start_secs + c.end_secs) * 0.5 * 20.0) as usize;
        assert!(
            g.assignment.body[mid].contains(&moco::moco::timeline::Owner::Condition(i)),
            "condition {i} drives nothing at frame {mid}"
        );
    }
}

#[test]
fn bad_scenes_name_the_condition() {
    let dir = tempfile::tempdir().unwrap();
    let m = tiny_models(dir.path());
    let never = AtomicBool::new(false);
    let mut s = mixed_scene();
    s.conditions[1].kind = ConditionKind::Audio {
        file: "/nowhere/speech.wav".into(),
        offset_secs: 0.0,
        gain: 1.0,
    };
    let e = generate(&s, &m, &mut |_, _| {}, &never).err().unwrap().to_string();
    assert!(e.contains("condition 1 (audio /nowhere/speech.wav)"), "{e}");
    let mut s = mixed_scene();
    s.conditions[0].end_secs = -1.0;
    let e = generate(&s, &m, &mut |_, _| {}, &never).err().unwrap().to_string();
    assert!(e.contains("condition 0 (text \"a person walks forward\")"), "{e}");
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, r#"{"version": 1, "duration_secs": 4, "conditions": [{"kind": "text", "prompt": "x", "start_secs": 0, "end_secs": 2, "parts": ["wings"]}]}"#).unwrap();
    let e = Scene::load(&bad).err().unwrap().to_string();
    assert!(e.contains("bad.json") && e.contains("wings"), "{e}");
    std::fs::write(&bad, r#"{"version": 9, "duration_secs": 4, "conditions": []}"#).unwrap();
    assert!(Scene::load(&bad).err().unwrap().to_string().contains("newer"));
    // A missing model names itself and says how to make it.
    let empty = tempfile::tempdir().unwrap();
    let none = Models::load(empty.path());
    let e = generate(&mixed_scene(), &none, &mut |_, _| {}, &never)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("T2M") && e.contains("moco train --model t2m"), "{e}");
}

#[test]
fn lbfgs_guidance_brings_the_root_onto_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let m = tiny_models(dir.path());
    let never = AtomicBool::new(false);
    let mut s = Scene::new(6.0);
    s.steps = 5;
    let pts = vec![[0.0, 0.0], [0.0, -3.0], [2.0, -5.0]];
    s.conditions = vec![cond(ConditionKind::Trajectory { points: pts.clone() }, 0.0, 6.0)];
    let error = |s: &Scene| -> f64 {
        let g = generate(s, &m, &mut |_, _| {}, &never).unwrap();
        let path = moco::moco::trajectory::resample_path(&pts, 120);
        let (canon, _, _) = moco::moco::trajectory::canonical_path(&path);
        let ours = root_path(&g.body);
        ours.iter()
            .zip(&canon)
            .map(|(a, b)| ((a[0] - b.x as f64).powi(2) + (a[1] - b.y as f64).powi(2)).sqrt())
            .sum::<f64>()
            / 120.0
    };
    let with = error(&s);
    s.trajectory_guidance = false;
    let without = error(&s);
    eprintln!("mean distance to the path: guided {with:.2e} m, unguided {without:.2} m");
    assert!(
        with < 0.1 && with < 0.25 * without,
        "guided {with} m vs unguided {without} m"
    );
}

/// `smoothing_hz` low-passes x̂0 at every step: on the same scene and seed, the tiny
/// untrained models' noise-like motion loses most of its jerk (white noise keeps ≈ 0.4
/// of it below 6 Hz at 20 fps), and the sample still covers the whole timeline.
#[test]
fn smoothing_takes_the_jerk_out_of_every_step() {
    use moco::eval::metrics::{jitter, joints_of, FPS};
    let dir = tempfile::tempdir().unwrap();
    let m = tiny_models(dir.path());
    let never = AtomicBool::new(false);
    let mut s = mixed_scene();
    // Without the path: L-BFGS has the last word on the root velocities under a path
    // (see the guidance test), and this is about what the denoisers make.
    s.conditions
        .retain(|c| !matches!(c.kind, ConditionKind::Trajectory { .. }));
    s.smoothing_hz = Some(0.0);
    let raw = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
    s.smoothing_hz = Some(6.0);
    let smooth = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
    assert_eq!(raw.body.len(), smooth.body.len());
    assert_eq!(smooth.motion.frame_count(), s.frames());
    let (a, b) = (
        jitter(&joints_of(&raw.body), FPS).unwrap(),
        jitter(&joints_of(&smooth.body), FPS).unwrap(),
    );
    eprintln!("jitter raw {a:.0} m/s³, smoothed {b:.0}");
    assert!(b < 0.5 * a, "raw {a} smoothed {b}");
    s.smoothing_hz = Some(12.0);
    let e = s.validate().unwrap_err();
    assert!(e.contains("smoothing_hz 12"), "{e}");
}

/// A scene that sets no cut-off gets its sampler's (6 Hz full, 4 Hz few-step), in
/// memory and from a file; one it sets is kept whatever the sampler, and written back.
#[test]
fn the_smoothing_default_follows_the_sampler_unless_the_scene_sets_one() {
    let mut s = Scene::new(4.0);
    assert_eq!(s.smoothing_hz(), 4.0, "a new scene samples fast");
    s.sampler = Sampler::Full;
    assert_eq!(s.smoothing_hz(), 6.0);
    s.sampler = Sampler::Dpmpp;
    assert_eq!(s.smoothing_hz(), 4.0);
    let json = serde_json::to_value(&s).unwrap();
    assert!(json.get("smoothing_hz").is_none(), "{json}");
    let back: Scene = serde_json::from_value(json).unwrap();
    assert_eq!(back.smoothing_hz(), 4.0);
    s.smoothing_hz = Some(6.0);
    let back: Scene = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
    assert_eq!((back.smoothing_hz, back.smoothing_hz()), (Some(6.0), 6.0));
    // And the cut-off changes the take: the same few-step scene at 4 Hz and at 6 Hz.
    let dir = tempfile::tempdir().unwrap();
    common::write_tiny_models(dir.path());
    let m = Models::load(dir.path());
    let never = AtomicBool::new(false);
    let mut scene = mixed_scene();
    scene.sampler = Sampler::Dpmpp;
    let auto = generate(&scene, &m, &mut |_, _| {}, &never).unwrap();
    scene.smoothing_hz = Some(4.0);
    let four = generate(&scene, &m, &mut |_, _| {}, &never).unwrap();
    scene.smoothing_hz = Some(6.0);
    let six = generate(&scene, &m, &mut |_, _| {}, &never).unwrap();
    assert_eq!(auto.body, four.body);
    assert_ne!(auto.body, six.body);
}

/// A few-step T2M in `t2m_fast/` runs DPM-Solver++ scenes at exactly the steps it was
/// distilled for (one row per crop: its guidance is folded in), every other scene runs
/// the teacher, and a student trained on another normalisation is refused by name.
#[test]
fn a_distilled_t2m_runs_the_fast_scenes_it_was_made_for_and_nothing_else() {
    use moco::motion::stats::FeatureStats;
    let dir = tempfile::tempdir().unwrap();
    common::write_tiny_models(dir.path());
    let teacher_only = Models::load(dir.path());
    let fast = make_student(dir.path(), "t2m", 4);
    let m = Models::load(dir.path());
    assert!(m.t2m_fast.get().is_some(), "{:?}", m.t2m_fast.broken());
    assert!(std::ptr::eq(m.t2m_for(Sampler::Dpmpp, 4), &m.t2m_fast));
    assert!(std::ptr::eq(m.t2m_for(Sampler::Dpmpp, 5), &m.t2m));
    assert!(std::ptr::eq(m.t2m_for(Sampler::Full, 4), &m.t2m));
    let never = AtomicBool::new(false);
    let mut s = mixed_scene();
    s.sampler = Sampler::Dpmpp;
    s.steps = 4;
    // Same weights, but folded guidance (no unconditional rows): another motion.
    let with_student = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
    let with_teacher = generate(&s, &teacher_only, &mut |_, _| {}, &never).unwrap();
    assert_ne!(with_student.body, with_teacher.body);
    assert_eq!(
        generate(&s, &m, &mut |_, _| {}, &never).unwrap().body,
        with_student.body
    );
    // At 5 steps the student is not used: the teacher's result, bit for bit.
    s.steps = 5;
    assert_eq!(
        generate(&s, &m, &mut |_, _| {}, &never).unwrap().body,
        generate(&s, &teacher_only, &mut |_, _| {}, &never).unwrap().body
    );
    // Another normalisation: refused, naming the folder.
    let path = fast.join("stats.safetensors");
    let mut stats = FeatureStats::load(&path, "", 205).unwrap();
    let cond = FeatureStats::load(&path, "cond_", 384).unwrap();
    stats.mean[0] += 1.0;
    FeatureStats::save_many(&[("", &stats), ("cond_", &cond)], &path).unwrap();
    let m = Models::load(dir.path());
    let e = m.check_shared_stats().unwrap_err().to_string();
    assert!(e.contains("t2m_fast") && e.contains("normalisation"), "{e}");
    assert!(std::ptr::eq(m.t2m_for(Sampler::Dpmpp, 4), &m.t2m));
}

/// A "student" of `kind` in `dir/{kind}_fast`: the tiny teacher's weights with a
/// distillation card for `steps` DPM-Solver++ steps (guidance folded in).
fn make_student(dir: &std::path::Path, kind: &str, steps: usize) -> std::path::PathBuf {
    use moco::model::checkpoint::DistillCard;
    let fast = dir.join(format!("{kind}_fast"));
    std::fs::create_dir_all(&fast).unwrap();
    for f in ["model.safetensors", "stats.safetensors"] {
        std::fs::copy(dir.join(kind).join(f), fast.join(f)).unwrap();
    }
    let mut card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join(kind).join("config.json")).unwrap()).unwrap();
    card["distilled"] = serde_json::to_value(DistillCard {
        teacher: kind.into(),
        teacher_trained_steps: 0,
        method: "test".into(),
        sampler: "dpmpp".into(),
        sampler_steps: steps,
        teacher_steps: 4 * steps,
        guidance_folded: Some(2.5),
    })
    .unwrap();
    std::fs::write(fast.join("config.json"), card.to_string()).unwrap();
    fast
}

/// Few-step S2G and S2D students are chosen as the T2M's is: at their steps they change
/// the speech scene's take (deterministically), at other steps the teacher's take comes
/// back bit for bit, and an S2D student on another normalisation is refused by name.
#[test]
fn distilled_speech_models_run_the_fast_scenes_they_were_made_for() {
    use moco::motion::stats::FeatureStats;
    let dir = tempfile::tempdir().unwrap();
    common::write_tiny_models(dir.path());
    let teacher_only = Models::load(dir.path());
    make_student(dir.path(), "s2g", 4);
    let s2d_fast = make_student(dir.path(), "s2d", 4);
    let m = Models::load(dir.path());
    for (slot, name) in [(&m.s2g_fast, "s2g_fast"), (&m.s2d_fast, "s2d_fast")] {
        assert!(slot.get().is_some(), "{name}: {:?}", slot.broken());
    }
    assert!(std::ptr::eq(m.s2g_for(Sampler::Dpmpp, 4), &m.s2g_fast));
    assert!(std::ptr::eq(m.s2d_for(Sampler::Dpmpp, 4), &m.s2d_fast));
    assert!(std::ptr::eq(m.s2g_for(Sampler::Dpmpp, 5), &m.s2g));
    assert!(std::ptr::eq(m.s2d_for(Sampler::Full, 4), &m.s2d));
    let never = AtomicBool::new(false);
    let mut s = mixed_scene();
    s.sampler = Sampler::Dpmpp;
    s.steps = 4;
    let with_students = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
    let with_teachers = generate(&s, &teacher_only, &mut |_, _| {}, &never).unwrap();
    assert_ne!(with_students.body, with_teachers.body);
    assert_ne!(with_students.details, with_teachers.details);
    let again = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
    assert_eq!(
        (&again.body, &again.details),
        (&with_students.body, &with_students.details)
    );
    s.steps = 5;
    let at5 = generate(&s, &m, &mut |_, _| {}, &never).unwrap();
    let teacher5 = generate(&s, &teacher_only, &mut |_, _| {}, &never).unwrap();
    assert_eq!((&at5.body, &at5.details), (&teacher5.body, &teacher5.details));
    // S2D's student must share S2D's own normalisation.
    let path = s2d_fast.join("stats.safetensors");
    let dim = m.s2d.get().unwrap().stats.mean.len();
    let cond_dim = m.s2d.get().unwrap().model.config.cond_dim;
    let mut stats = FeatureStats::load(&path, "", dim).unwrap();
    let cond = FeatureStats::load(&path, "cond_", cond_dim).unwrap();
    stats.std[0] *= 2.0;
    FeatureStats::save_many(&[("", &stats), ("cond_", &cond)], &path).unwrap();
    let m = Models::load(dir.path());
    let e = m.check_shared_stats().unwrap_err().to_string();
    assert!(e.contains("s2d_fast") && e.contains("normalisation"), "{e}");
    assert!(std::ptr::eq(m.s2d_for(Sampler::Dpmpp, 4), &m.s2d));
}

/// `secs` of text clips (90 s each, eight prompts), a drawn path over the first
/// `path_secs` and speech over the first 20 s.
fn long_scene(secs: f32, path_secs: f32) -> Scene {
    let prompts = [
        "a person walks forward",
        "a person jogs",
        "a person waves",
        "a person sits down",
    ];
    let mut s = Scene::new(secs);
    s.sampler = Sampler::Full;
    s.steps = 1;
    let clips = (secs / 90.0).ceil() as usize;
    s.conditions = (0..clips)
        .map(|i| {
            let a = i as f32 * 90.0;
            cond(
                ConditionKind::Text {
                    prompt: prompts[i % prompts.len()].into(),
                },
                a,
                (a + 90.0).min(secs),
            )
        })
        .collect();
    let legs = (path_secs / 10.0).ceil() as usize;
    s.conditions.push(cond(
        ConditionKind::Trajectory {
            points: (0..=legs).map(|k| [12.0 * (k % 2) as f32, -12.0 * k as f32]).collect(),
        },
        0.0,
        path_secs,
    ));
    s.conditions.push(cond(
        ConditionKind::Audio {
            file: speech(),
            offset_secs: 0.0,
            gain: 1.0,
        },
        0.0,
        20.0,
    ));
    s
}

/// The longest timeline accepted (an hour, 72,000 frames: ~720 windows per denoiser)
/// runs every denoiser in forward passes of at most `MAX_CROPS_PER_FORWARD` crops, so a
/// pass's activations and attention are as large as for a ten-minute scene; a short
/// scene keeps its single pass.
#[test]
fn an_hours_crops_go_through_forward_passes_of_bounded_size() {
    use moco::moco::sampler::{forward_passes, MAX_CROPS_PER_FORWARD};
    let dir = tempfile::tempdir().unwrap();
    let m = tiny_models(dir.path());
    let hour = forward_passes(&long_scene(moco::limits::MAX_DURATION_SECS, 600.0), &m).unwrap();
    let ten_minutes = forward_passes(&long_scene(600.0, 600.0), &m).unwrap();
    let short = forward_passes(&mixed_scene(), &m).unwrap();
    let names = |v: &[moco::moco::sampler::ForwardPasses]| v.iter().map(|p| p.denoiser).collect::<Vec<_>>();
    assert_eq!(names(&hour), ["t2m", "s2g", "s2d", "t2v"]);
    assert_eq!(names(&short), names(&hour));
    for p in &hour {
        assert_eq!(p.passes, p.crops.div_ceil(MAX_CROPS_PER_FORWARD), "{p:?}");
        assert!(p.max_crops_per_pass <= MAX_CROPS_PER_FORWARD, "{p:?}");
        // A guided crop has two rows, nothing more.
        assert!(p.max_rows_per_pass <= 2 * p.max_crops_per_pass, "{p:?}");
        let ten = ten_minutes.iter().find(|q| q.denoiser == p.denoiser).unwrap();
        assert!(
            p.max_rows_per_pass <= ten.max_rows_per_pass.max(2 * MAX_CROPS_PER_FORWARD),
            "{p:?} vs {ten:?}"
        );
    }
    // T2M covers the whole hour (text clips, the unconditional prior between them), and
    // S2D the whole take's hands; T2V the 600 s path.
    let of = |n: &str| hour.iter().find(|p| p.denoiser == n).unwrap();
    assert!(of("t2m").crops >= 700 && of("t2m").passes >= 11, "{:?}", of("t2m"));
    assert!(of("s2d").crops >= 700 && of("s2d").passes >= 11, "{:?}", of("s2d"));
    assert!(of("t2v").crops >= 100 && of("t2v").passes >= 2, "{:?}", of("t2v"));
    assert!(of("t2m").rows > of("t2m").max_rows_per_pass * 10);
    for p in &short {
        assert_eq!(p.passes, 1, "a 12 s scene in more than one pass: {p:?}");
    }
}
