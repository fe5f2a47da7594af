//! Retrieval-augmented sampling: the motion library's file round trip on real CMU
//! capture, what the shipped library draws for prompts as users write them, that a
//! drawn capture changes the take the way its caption says (the shipped fast sampler),
//! determinism, and bad library files and settings.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use moco::body::Skeleton;
use moco::encode::text::TextEncoder;
use moco::eval::metrics::joints_of;
use moco::eval::vocabulary::{judge, Test};
use moco::moco::library::{library_bytes, query_embeddings, LibraryItem, MotionLibrary, LIBRARY_FILE, MIN_SIMILARITY};
use moco::moco::sampler::{generate, Models};
use moco::moco::scene::{Scene, SceneCondition};
use moco::motion::features::{encode_body, FEATURE_FPS};
use moco::motion::retarget::load_bvh_motion;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn cmu_cut(name: &str) -> Vec<f32> {
    let m = load_bvh_motion(&root().join("tests/fixtures/cmu_vocab").join(name), &Skeleton::rest()).unwrap();
    encode_body(&m.resampled(FEATURE_FPS), &Skeleton::rest()).0
}

fn shipped_library() -> MotionLibrary {
    MotionLibrary::load(&root().join("models/library"))
        .unwrap()
        .expect("models/library/library.safetensors")
}

#[test]
fn a_real_capture_comes_back_within_a_centimetre_or_two() {
    // CMU 143_18, "someone sits down and gets up", 8 s.
    let body = cmu_cut("143_18_0_80.bvh");
    let text = TextEncoder::load_default().unwrap();
    let item = || LibraryItem {
        name: "143_18".into(),
        body: body.clone(),
        captions: vec!["someone sits down and gets up".into()],
        mirrored_captions: vec!["someone sits down and gets up".into()],
    };
    let dir = tempfile::tempdir().unwrap();
    let bytes = library_bytes(&[item()], &[], &text, 10.0, "test").unwrap();
    assert_eq!(
        bytes,
        library_bytes(&[item()], &[], &text, 10.0, "test").unwrap(),
        "same captures, other bytes"
    );
    std::fs::write(dir.path().join(LIBRARY_FILE), &bytes).unwrap();
    let lib = MotionLibrary::load(dir.path()).unwrap().unwrap();
    let back = lib.body_features(0, false);
    let (a, b) = (joints_of(&body), joints_of(&back));
    // 10 fps storage: the last frame of an odd-length clip may be dropped.
    assert!(
        b.len() + 2 >= a.len() && b.len() <= a.len(),
        "{} frames back of {}",
        b.len(),
        a.len()
    );
    let mut worst = 0.0f32;
    let mut total = 0.0f32;
    let mut count = 0;
    for (fa, fb) in a.iter().zip(&b) {
        // Joint positions relative to the pelvis: the pose, not where the root drifted.
        for j in 0..fa.len() {
            let e = ((fa[j] - fa[0]) - (fb[j] - fb[0])).length();
            worst = worst.max(e);
            total += e;
            count += 1;
        }
    }
    let mean = total / count as f32;
    assert!(mean < 0.015, "mean joint error {mean:.4} m");
    assert!(worst < 0.08, "worst joint error {worst:.4} m");
    // The pelvis drop of the sit survives storage.
    let low = |j: &[[glam::Vec3; 24]]| j.iter().map(|f| f[0].z).fold(f32::INFINITY, f32::min);
    assert!(
        (low(&a) - low(&b)).abs() < 0.02,
        "lowest pelvis {} vs {}",
        low(&a),
        low(&b)
    );
    // Mirrored: the same pelvis heights, the sides swapped.
    let m = joints_of(&lib.body_features(0, true));
    assert!((low(&m) - low(&b)).abs() < 0.01);
    // Mirrored: the left hip (first position feature, heading frame, x to the side) is
    // where the plain take's right hip (second) was, reflected across the body's plane.
    let (plain, mirrored) = (lib.body_features(0, false), lib.body_features(0, true));
    let mut err = 0.0f32;
    for (p, m) in plain.chunks_exact(205).zip(mirrored.chunks_exact(205)) {
        let (right, left) = (&p[139..142], &m[136..139]);
        err += (left[0] + right[0]).abs() + (left[1] - right[1]).abs() + (left[2] - right[2]).abs();
    }
    let err = err / (plain.len() / 205) as f32;
    assert!(
        err < 0.01,
        "mirrored left hip vs reflected right hip: {err:.4} m a frame"
    );
}

#[test]
fn prompts_as_users_write_them_draw_captures_of_their_action() {
    let lib = shipped_library();
    let text = TextEncoder::load_default().unwrap();
    for (prompt, words) in [
        ("a person sits down on a chair", &["sit"][..]),
        ("crawls on hands and knees", &["crawl"]),
        ("steps backwards several paces", &["backward"]),
        ("doing jumping jacks", &["jumping jack"]),
        ("hop on the left leg", &["hop"]),
        ("climbs up a ladder", &["climb"]),
    ] {
        for seed in 0..3 {
            let r = lib
                .draw(prompt, &query_embeddings(&text, prompt).unwrap(), seed, 7, 120)
                .unwrap();
            let caption = r.caption.to_lowercase();
            assert!(
                words.iter().any(|w| caption.contains(w)),
                "{prompt:?} (seed {seed}) drew {:?} {:?}",
                r.clip,
                r.caption
            );
            assert!(r.similarity >= MIN_SIMILARITY);
            assert!(r.body.len() >= 40 * 205, "{} frames", r.body.len() / 205);
        }
    }
    // The side is kept: a left prompt never draws a right-only caption (the sentence
    // embedding puts "hopping on right foot" within 0.03 of "left").
    for p in ["hop on the left leg", "kick with the left foot"] {
        for seed in 0..6 {
            let r = lib.draw(p, &query_embeddings(&text, p).unwrap(), seed, 0, 120).unwrap();
            let c = r.caption.to_lowercase();
            assert!(!c.contains("right") || c.contains("left"), "{p:?} drew {c:?}");
        }
    }
    // Nearer a caption the shipped T2M learned (Bandai's styled actions): its own.
    for p in ["a person walks forward energetically", "a person bows like a giant"] {
        let e = query_embeddings(&text, p).unwrap();
        assert!(lib.nearest_known(p, &e).is_some());
        assert!(lib.draw(p, &e, 0, 0, 120).is_none(), "{p:?} drew a capture");
    }
    // Far from every caption: nothing drawn, the prompt is the model's.
    for p in ["🙂🙂🙂", "the quarterly tax report of a shipping company"] {
        assert!(
            lib.draw(p, &query_embeddings(&text, p).unwrap(), 0, 0, 120).is_none(),
            "{p:?} drew a capture"
        );
    }
    // Same seed and clip, same capture; the library holds no held-out trial.
    let p = "a person jumps up and down";
    let e = query_embeddings(&text, p).unwrap();
    assert_eq!(lib.draw(p, &e, 3, 1, 120), lib.draw(p, &e, 3, 1, 120));
    assert!(lib.clips.len() > 2000, "{} captures", lib.clips.len());
}

fn pelvis_low(models: &Models, prompt: &str, seed: u64, retrieval: f32) -> (bool, usize, Vec<f32>) {
    let mut s = Scene::new(6.0);
    s.seed = seed;
    s.retrieval = retrieval;
    s.conditions = vec![SceneCondition::text(prompt, 0.0, 6.0)];
    let g = generate(&s, models, &mut |_, _| {}, &AtomicBool::new(false)).unwrap();
    let joints = moco::eval::metrics::joints_of(&g.body);
    let v = judge(
        Test::PelvisLow {
            drop_m: 0.25,
            secs: 0.5,
        },
        joints,
    );
    (v.pass, g.references.len(), g.body)
}

#[test]
fn a_drawn_capture_makes_the_fast_sampler_sit_and_is_deterministic() {
    let models = Models::load(&root().join("models"));
    let (sits, drawn, body) = pelvis_low(&models, "someone sits down on a chair", 0, 1.0);
    assert_eq!(drawn, 1);
    assert!(sits, "with the library the take does not sit");
    let (_, _, again) = pelvis_low(&models, "someone sits down on a chair", 0, 1.0);
    assert_eq!(body, again, "same scene and seed, different bytes");
    let (_, none, alone) = pelvis_low(&models, "someone sits down on a chair", 0, 0.0);
    assert_eq!(none, 0, "retrieval 0 still drew a capture");
    assert_ne!(body, alone);
}

#[test]
fn a_damaged_library_is_named_and_generation_goes_on_without_it() {
    let dir = tempfile::tempdir().unwrap();
    let lib_dir = dir.path().join("library");
    std::fs::create_dir_all(&lib_dir).unwrap();
    let good = std::fs::read(root().join("models/library").join(LIBRARY_FILE)).unwrap();
    for bad in [&good[..good.len() / 3], &b"not a library"[..], &[][..]] {
        std::fs::write(lib_dir.join(LIBRARY_FILE), bad).unwrap();
        let e = MotionLibrary::load(&lib_dir)
            .err()
            .expect("a damaged library loads")
            .to_string();
        assert!(
            e.contains("library.safetensors") && e.contains("moco dataset library"),
            "{e}"
        );
    }
    // A scene's retrieval must be 0–1.
    let mut s = Scene::new(4.0);
    for r in [f32::NAN, -0.5, 2.0, 1e30] {
        s.retrieval = r;
        let e = s.validate().unwrap_err();
        assert!(e.contains("retrieval"), "{e}");
    }
    // Absent by default in a scene file: the default pull.
    let parsed = Scene::parse(
        r#"{"version": 1, "duration_secs": 4, "conditions": []}"#,
        Path::new("s.json"),
    )
    .unwrap();
    assert_eq!(parsed.retrieval, 1.0);
}

/// Consecutive seeds (the editor's variations) draw different captures among those the
/// draw keeps, each once before any repeats.
#[test]
fn consecutive_seeds_draw_different_captures() {
    let lib = shipped_library();
    let text = TextEncoder::load_default().unwrap();
    for p in ["doing jumping jacks", "sidesteps to the left", "a person kicks"] {
        let e = query_embeddings(&text, p).unwrap();
        let kept: Vec<_> = lib
            .candidates(p, &e, 120)
            .unwrap()
            .into_iter()
            .filter(|c| c.kept)
            .map(|c| (lib.clips[c.clip].name.clone(), c.mirrored))
            .collect();
        assert!(kept.len() >= 2, "{p:?}: {} kept", kept.len());
        let drawn: std::collections::BTreeSet<_> = (0..kept.len() as u64)
            .map(|seed| {
                let r = lib.draw(p, &e, seed, 11, 120).unwrap();
                (r.clip, r.mirrored)
            })
            .collect();
        assert_eq!(
            drawn.len(),
            kept.len(),
            "{p:?}: seeds 0..{} repeat a capture",
            kept.len()
        );
        // A capture and its mirror are one action: the first seeds show every kept
        // capture once before any mirror of one already shown.
        let captures: std::collections::BTreeSet<_> = kept.iter().map(|k| k.0.clone()).collect();
        let first: Vec<String> = (0..captures.len() as u64)
            .map(|seed| lib.draw(p, &e, seed, 11, 120).unwrap().clip)
            .collect();
        let distinct: std::collections::BTreeSet<_> = first.iter().collect();
        assert_eq!(
            distinct.len(),
            captures.len(),
            "{p:?}: seeds 0..{} drew {first:?}",
            captures.len()
        );
    }
}

/// What the drawn capture shows, the take keeps, on the shipped fast sampler: a
/// sidestep shorter than its clip (held where it ended; the model's own motion after it
/// used to walk it forward), balancing on one leg (its root the capture's: half the
/// model's velocity walked it off its spot) and a fall shorter than its clip (held on
/// the floor; the model's motion after it got up). Each capture's window passes the
/// action's test by itself, and the take made from it passes too.
#[test]
fn the_take_keeps_the_action_its_capture_shows() {
    let models = Models::load(&root().join("models"));
    let lib = models.library.as_ref().expect("models/library");
    let text = TextEncoder::load_default().unwrap();
    let all = moco::eval::vocabulary::prompts();
    for (p, clip) in [
        ("sidesteps to the left", "83_19"),
        ("balances on one leg", "49_20"),
        ("trips and falls down", "90_16"),
    ] {
        let vp = all.iter().find(|v| v.prompt == p).unwrap();
        let e = query_embeddings(&text, p).unwrap();
        let salt = moco::moco::library::draw_salt(p, 0);
        let (seed, r) = (0..16)
            .find_map(|seed| {
                lib.draw(p, &e, seed, salt, 120)
                    .filter(|r| r.clip == clip)
                    .map(|r| (seed, r))
            })
            .unwrap_or_else(|| panic!("{p:?}: no seed of 16 draws {clip}"));
        let shown = judge(vp.test, joints_of(&r.body));
        assert!(shown.pass, "{p:?}: {clip}'s window itself fails: {}", shown.measured);
        let mut s = Scene::new(6.0);
        s.seed = seed;
        s.conditions = vec![SceneCondition::text(p, 0.0, 6.0)];
        let g = generate(&s, &models, &mut |_, _| {}, &AtomicBool::new(false)).unwrap();
        let v = judge(vp.test, joints_of(&g.body));
        assert!(v.pass, "{p:?} seed {seed} ({clip}): the take {}", v.measured);
    }
}
