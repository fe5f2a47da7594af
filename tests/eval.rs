//! The evaluation metrics (src/eval/metrics.rs) on constructed cases with known answers
//! and on real clips (tests/fixtures) against the same clips with injected defects.

use std::path::Path;

use glam::Vec3;
use moco::body::Skeleton;
use moco::encode::text::{cosine, TextEncoder};
use moco::eval::metrics::{
    beat_consistency, beat_consistency_emage, foot_skating_ratio, jitter, joints_of, l1_diversity, local_joints_of,
    max_transition_distance, mean_joint_speed, trajectory_errors, BcSettings, EmageBcSettings, Joints, FPS,
};
use moco::moco::sampler::root_path;
use moco::moco::trajectory::integrate;
use moco::model::evaluator::Evaluator;
use moco::motion::features::{encode_body, BODY_DIM, FEATURE_FPS};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// Raw body features of a fixture BVH at 20 fps.
fn fixture_body(name: &str) -> Vec<f32> {
    let s = Skeleton::rest();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name);
    let m = moco::motion::retarget::load_bvh_motion(&path, &s)
        .unwrap()
        .resampled(FEATURE_FPS);
    encode_body(&m, &s).0
}

/// Every joint moves along X with speed A·(1.5 − cos 2πft): speed minima (0.5 A, above
/// EMAGE's 0.3 × mean-speed floor) exactly at t = k / f.
fn pulsing(frames: usize, f_hz: f32) -> Vec<Joints> {
    let a = 0.4f32;
    let w = std::f32::consts::TAU * f_hz;
    (0..frames)
        .map(|i| {
            let t = i as f32 / FPS;
            let x = a * (1.5 * t - (w * t).sin() / w);
            let mut j = [Vec3::ZERO; 24];
            for (k, p) in j.iter_mut().enumerate() {
                *p = Vec3::new(x, 0.1 * k as f32, 1.0);
            }
            j
        })
        .collect()
}

#[test]
fn bc_is_one_when_speed_minima_sit_on_the_onsets() {
    let joints = pulsing(200, 1.0);
    let mean = mean_joint_speed(std::slice::from_ref(&joints), FPS);
    let onsets: Vec<f32> = (1..10).map(|k| k as f32).collect();
    let gated = |o: &[f32]| beat_consistency(&joints, FPS, o, BcSettings::default());
    let emage = |o: &[f32]| beat_consistency_emage(&joints, FPS, o, &mean, EmageBcSettings::default());
    for bc in [gated(&onsets).unwrap(), emage(&onsets).unwrap()] {
        assert!((bc - 1.0).abs() < 1e-6, "{bc}");
    }
    // Onsets half a period off: every one 0.5 s from a beat, exp(−0.25 / 0.18).
    let off: Vec<f32> = onsets.iter().map(|t| t + 0.5).collect();
    for bc_off in [gated(&off).unwrap(), emage(&off).unwrap()] {
        assert!((bc_off - (-0.25f64 / 0.18).exp()).abs() < 1e-3, "{bc_off}");
    }
    // No onsets, no score; a motion with no beats scores 0.
    assert!(gated(&[]).is_none() && emage(&[]).is_none());
    let still = vec![joints[0]; 100];
    assert_eq!(beat_consistency(&still, FPS, &onsets, BcSettings::default()), Some(0.0));
    assert_eq!(
        beat_consistency_emage(&still, FPS, &onsets, &mean, EmageBcSettings::default()),
        Some(0.0)
    );
}

#[test]
fn mtd_of_a_clip_with_one_injected_jump_equals_that_jump() {
    // A real pose held still, then every joint jumps 7 cm sideways at frame 20.
    let body = fixture_body("bandai_walk_normal.bvh");
    let pose = local_joints_of(&body)[10];
    let mut clip = vec![pose; 40];
    for f in clip.iter_mut().skip(20) {
        for p in f.iter_mut() {
            *p += Vec3::new(0.07, 0.0, 0.0);
        }
    }
    let mtd = max_transition_distance(&clip, &[20], 5).unwrap();
    assert!((mtd - 7.0).abs() < 1e-4, "{mtd}");
    // A seam far from the jump sees none; no seam inside, no value.
    assert!(max_transition_distance(&clip, &[35], 3).unwrap() < 1e-6);
    assert!(max_transition_distance(&clip, &[0, 40], 5).is_none());
    // On the real walk, the same jump at a seam dominates its natural frame-to-frame motion.
    let mut walk = local_joints_of(&body);
    let natural = max_transition_distance(&walk, &[30], 5).unwrap();
    for f in walk.iter_mut().skip(30) {
        for p in f.iter_mut() {
            *p += Vec3::new(0.0, 0.3, 0.0);
        }
    }
    let jumped = max_transition_distance(&walk, &[30], 5).unwrap();
    assert!(natural < 5.0 && jumped > 25.0, "{natural} {jumped}");
}

#[test]
fn trajectory_error_is_zero_for_a_path_made_from_its_own_velocities() {
    // Forward (−Y in the heading frame) at a varying pace while turning.
    let n = 120;
    let mut body = vec![0.0f32; n * BODY_DIM];
    let mut v = Vec::new();
    for k in 0..n {
        let f = &mut body[k * BODY_DIM..(k + 1) * BODY_DIM];
        f[1] = 0.0;
        f[2] = -0.06 * (1.0 + 0.3 * (k as f32 * 0.1).sin());
        f[3] = 0.03 * (k as f32 * 0.05).cos();
        v.push([f[1] as f64, f[2] as f64, f[3] as f64]);
    }
    let target = integrate(&v);
    let e = trajectory_errors(&body, &target);
    assert!(e.average_location_m < 1e-9 && e.goal_location_m < 1e-9, "{e:?}");
    assert!(
        e.average_orientation_rad < 1e-6 && e.goal_orientation_rad < 1e-6,
        "{e:?}"
    );
    // A real walk against its own root path: no location error; moved 1 m, the goal is 1 m off.
    let walk = fixture_body("bandai_walk_normal.bvh");
    let path = root_path(&walk);
    assert!(trajectory_errors(&walk, &path).average_location_m < 1e-9);
    let shifted: Vec<[f64; 2]> = path.iter().map(|p| [p[0] + 1.0, p[1]]).collect();
    let e = trajectory_errors(&walk, &shifted);
    assert!((e.goal_location_m - 1.0).abs() < 1e-9 && (e.average_location_m - 1.0).abs() < 1e-9);
}

#[test]
fn foot_skating_flags_a_sliding_walk_but_not_the_real_one() {
    // A walk and a standing wave (the CMU fixture starts in a calibration T-pose that
    // sets its ground 5 cm below the walking feet, so it has no contacts to test).
    for clip in ["bandai_walk_normal.bvh", "bandai_bye_normal.bvh"] {
        let joints = joints_of(&fixture_body(clip));
        let real = foot_skating_ratio(&joints, FPS).unwrap();
        // The whole body slides 1 m/s sideways: planted feet now skate.
        let slid: Vec<Joints> = joints
            .iter()
            .enumerate()
            .map(|(t, f)| {
                let mut f = *f;
                for p in f.iter_mut() {
                    p.x += t as f32 / FPS;
                }
                f
            })
            .collect();
        let sliding = foot_skating_ratio(&slid, FPS).unwrap();
        eprintln!("{clip}: foot skating real {real:.3}, slid {sliding:.3}");
        // Real walks score above 0: a swing foot passing within 5 cm of the floor counts.
        assert!(real < 0.25, "{clip}: {real}");
        assert!(sliding > real + 0.3, "{clip}: {real} → {sliding}");
    }
}

#[test]
fn jitter_rises_with_noise_on_a_real_clip() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let noise = Normal::new(0.0f32, 0.01).unwrap();
    for clip in ["bandai_walk_normal.bvh", "bandai_bye_normal.bvh"] {
        let joints = joints_of(&fixture_body(clip));
        let real = jitter(&joints, FPS).unwrap();
        let noisy: Vec<Joints> = joints
            .iter()
            .map(|f| {
                let mut f = *f;
                for p in f.iter_mut() {
                    *p += Vec3::new(noise.sample(&mut rng), noise.sample(&mut rng), noise.sample(&mut rng));
                }
                f
            })
            .collect();
        let n = jitter(&noisy, FPS).unwrap();
        eprintln!("{clip}: jitter real {real:.1} m/s³, with 1 cm noise {n:.1}");
        // 1 cm white noise alone has jerk ≈ √20 · 1.6 cm · 8000 ≈ 570 m/s³.
        assert!(real < 150.0 && n > 3.0 * real, "{clip}: {real} → {n}");
    }
}

/// The sampler's 6 Hz zero-lag low-pass (moco::motion::filter) on real clips: it takes
/// 1 cm of frame noise back off and leaves the clean motion where it was.
#[test]
fn smoothing_takes_frame_noise_off_a_real_clip_and_keeps_the_clip() {
    use moco::motion::filter::lowpass_zero_lag;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let noise = Normal::new(0.0f32, 0.01).unwrap();
    for clip in ["bandai_walk_normal.bvh", "bandai_bye_normal.bvh", "cmu_07_01_walk.bvh"] {
        let clean = fixture_body(clip);
        let real = jitter(&joints_of(&clean), FPS).unwrap();
        let mut smoothed = clean.clone();
        lowpass_zero_lag(&mut smoothed, BODY_DIM, 0..BODY_DIM, 6.0, FEATURE_FPS);
        let (a, b) = (joints_of(&clean), joints_of(&smoothed));
        let moved = a
            .iter()
            .zip(&b)
            .flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (*p - *q).length()))
            .sum::<f32>()
            / (24 * a.len()) as f32;
        let mut noisy = clean.clone();
        for f in noisy.chunks_exact_mut(BODY_DIM) {
            for v in &mut f[136..205] {
                *v += noise.sample(&mut rng);
            }
        }
        let noisy_jitter = jitter(&joints_of(&noisy), FPS).unwrap();
        lowpass_zero_lag(&mut noisy, BODY_DIM, 0..BODY_DIM, 6.0, FEATURE_FPS);
        let cleaned = jitter(&joints_of(&noisy), FPS).unwrap();
        eprintln!(
            "{clip}: jitter real {real:.1}, noisy {noisy_jitter:.1}, noisy smoothed {cleaned:.1} m/s³; \
             smoothing moved the clean clip {:.2} cm",
            100.0 * moved
        );
        assert!(
            noisy_jitter > 3.0 * real,
            "{clip}: the noise must matter: {real} → {noisy_jitter}"
        );
        // White noise keeps its share below 6 Hz: ≈ 0.4 of its jerk with an ideal cut.
        assert!(
            cleaned < 0.4 * noisy_jitter,
            "{clip}: smoothed noisy jitter {cleaned} vs noisy {noisy_jitter}"
        );
        assert!(moved < 0.01, "{clip}: the clean clip moved {moved} m");
    }
}

#[test]
fn l1div_is_zero_for_a_still_pose_and_grows_with_gesturing() {
    let bye = local_joints_of(&fixture_body("bandai_bye_normal.bvh"));
    let still = vec![bye[0]; 30];
    assert!(l1_diversity(&[still]).unwrap() < 1e-6);
    let moving = l1_diversity(std::slice::from_ref(&bye)).unwrap();
    // Doubling every offset from the mean pose doubles L1div.
    let mean: Vec<Vec3> = (0..24)
        .map(|j| bye.iter().map(|f| f[j]).sum::<Vec3>() / bye.len() as f32)
        .collect();
    let doubled: Vec<Joints> = bye
        .iter()
        .map(|f| {
            let mut g = *f;
            for j in 0..24 {
                g[j] = mean[j] + 2.0 * (f[j] - mean[j]);
            }
            g
        })
        .collect();
    let twice = l1_diversity(&[doubled]).unwrap();
    assert!(moving > 0.1 && (twice / moving - 2.0).abs() < 1e-3, "{moving} {twice}");
    assert!(l1_diversity(&[]).is_none());
}

#[test]
fn bundled_evaluator_matches_real_clips_to_their_captions() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/evaluator");
    let ev = Evaluator::load(&dir).unwrap();
    let text = TextEncoder::load_default().unwrap();
    let (walk, bye) = (
        fixture_body("bandai_walk_normal.bvh"),
        fixture_body("bandai_bye_normal.bvh"),
    );
    let m = ev.embed_motions(&[&walk, &bye]).unwrap();
    let caps = ["a person walks forward", "a person waves goodbye"];
    let t = ev.embed_texts(&text.embed_batch(&caps).unwrap()).unwrap();
    assert_eq!(
        (m[0].len(), t[0].len()),
        (ev.net.config.embed_dim, ev.net.config.embed_dim)
    );
    let s = |i: usize, j: usize| cosine(&m[i], &t[j]);
    assert!(s(0, 0) > s(0, 1) + 0.2, "walk: {} vs {}", s(0, 0), s(0, 1));
    assert!(s(1, 1) > s(1, 0) + 0.2, "bye: {} vs {}", s(1, 1), s(1, 0));
    // Embeddings are unit vectors and do not depend on the batch they are in.
    let alone = ev.embed_motions(&[&bye]).unwrap();
    assert!((cosine(&alone[0], &m[1]) - 1.0).abs() < 1e-5);
}

#[test]
fn evaluator_load_errors_name_the_file_and_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let e = Evaluator::load(dir.path()).err().unwrap().to_string();
    assert!(
        e.contains("config.json") && e.contains("moco train --model evaluator"),
        "{e}"
    );
    // A denoiser's folder is not an evaluator.
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/evaluator/config.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(src).unwrap()).unwrap();
    v["kind"] = "t2m".into();
    std::fs::write(dir.path().join("config.json"), v.to_string()).unwrap();
    let e = Evaluator::load(dir.path()).err().unwrap().to_string();
    assert!(e.contains("is not an evaluator"), "{e}");
    v["kind"] = "evaluator".into();
    std::fs::write(dir.path().join("config.json"), v.to_string()).unwrap();
    let e = Evaluator::load(dir.path()).err().unwrap().to_string();
    assert!(e.contains("model.safetensors") && e.contains("missing"), "{e}");
}

#[test]
fn grounded_share_is_high_for_real_walks_lower_for_a_run_and_low_for_a_floating_walk() {
    use moco::eval::metrics::{grounded_share, rest_foot_heights};
    let rest = rest_foot_heights(&Skeleton::rest());
    let share = |joints: &[Joints]| grounded_share(joints, rest).unwrap();
    let walk = joints_of(&fixture_body("bandai_walk_normal.bvh"));
    let run = joints_of(&fixture_body("bandai_run_normal.bvh"));
    let (w, r) = (share(&walk), share(&run));
    // The same walk 4 cm up in the air: what foot skating cannot see.
    let lifted: Vec<Joints> = walk
        .iter()
        .map(|f| {
            let mut f = *f;
            for p in f.iter_mut() {
                p.z += 0.04;
            }
            f
        })
        .collect();
    let l = share(&lifted);
    eprintln!("grounded: real walk {w:.3}, real run {r:.3}, the walk 4 cm up {l:.3}");
    assert!(w >= 0.95, "real walk {w}");
    assert!(r < w - 0.1, "a run has flight phases: {r} vs the walk's {w}");
    assert!(l < 0.2, "floating walk {l}");
}
