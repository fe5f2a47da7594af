//! Editing a take without starting over: a region (and body parts) regenerated on the
//! shipped weights leaves everything outside it as it was and joins it as smoothly as
//! the take's own motion; loops end on their first pose; bad inputs name the fault.

mod common;

use std::path::Path;
use std::sync::atomic::AtomicBool;

use moco::body::skeleton::{BodyPart, SMPL24_JOINTS};
use moco::body::{Skeleton, JOINT_COUNT};
use moco::eval::metrics::{jitter, local_joints_of, max_transition_distance, Joints};
use moco::moco::inpaint::Inpaint;
use moco::moco::sampler::{generate, generate_inpainted, Models};
use moco::moco::scene::{Scene, SceneCondition};
use moco::motion::features::{encode_body_on_ground, BODY_DIM};
use moco::motion::Motion;

fn real_models() -> Models {
    Models::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

fn tiny_models(dir: &Path) -> Models {
    common::write_tiny_models(dir);
    Models::load(dir)
}

fn walk_then_wave(steps: usize) -> Scene {
    let mut s = Scene::new(12.0);
    s.steps = steps;
    s.seed = 3;
    s.conditions = vec![
        SceneCondition::text("a person walks forward", 0.0, 7.0),
        SceneCondition::text("a person waves the right hand", 7.0, 12.0),
    ];
    s
}

fn world_joints(m: &Motion) -> Vec<Joints> {
    m.poses(&Skeleton::rest())
        .iter()
        .map(|p| {
            let mut j = [glam::Vec3::ZERO; 24];
            for (k, &s) in SMPL24_JOINTS.iter().enumerate() {
                j[k] = p.positions[s];
            }
            j
        })
        .collect()
}

/// Largest difference of rotations (quaternion components), translations and
/// expressions between two takes over `frames`.
fn max_diff(a: &Motion, b: &Motion, frames: impl Iterator<Item = usize>) -> f32 {
    let mut d = 0.0f32;
    for f in frames {
        for j in 0..JOINT_COUNT {
            let (p, q) = (
                a.local_rotations[f * JOINT_COUNT + j],
                b.local_rotations[f * JOINT_COUNT + j],
            );
            d = d.max(glam::Vec4::from(p - q).abs().max_element());
        }
        d = d.max((a.root_translation[f] - b.root_translation[f]).abs().max_element());
        for e in 0..100 {
            d = d.max((a.expressions[f * 100 + e] - b.expressions[f * 100 + e]).abs());
        }
    }
    d
}

/// Jitter (m/s³) of world joints and MTD (cm) of local poses over ±10 frames of each seam.
fn join_metrics(m: &Motion, seams: &[usize]) -> (f64, f64) {
    let w = world_joints(m);
    let mut jit: f64 = 0.0;
    for &s in seams {
        let (a, b) = (s.saturating_sub(10), (s + 10).min(w.len()));
        jit = jit.max(jitter(&w[a..b], m.fps).unwrap_or(0.0));
    }
    let (body, _) = encode_body_on_ground(m, &Skeleton::rest(), Some(0.0));
    let mtd = max_transition_distance(&local_joints_of(&body), seams, 3).unwrap_or(0.0);
    (jit, mtd)
}

#[test]
fn regenerated_region_leaves_the_rest_identical_and_joins_smoothly_on_the_shipped_weights() {
    let models = real_models();
    let cancel = AtomicBool::new(false);
    let scene = walk_then_wave(20);
    let kept = generate(&scene, &models, &mut |_, _| {}, &cancel).unwrap().motion;
    let mut again = scene.clone();
    again.seed = 99;
    let inpaint = Inpaint::region_secs(kept.clone(), 4.0, 8.0, vec![]).unwrap();
    let (ra, rb) = inpaint.region_frames;
    assert_eq!((ra, rb), (80, 160));
    let g = generate_inpainted(&again, &models, &inpaint, &mut |_, _| {}, &cancel).unwrap();
    let n = kept.frame_count();
    assert_eq!(g.motion.frame_count(), n);
    let outside = max_diff(&g.motion, &kept, (0..ra).chain(rb..n));
    println!("outside the region: max difference {outside:e}");
    assert!(outside <= 1e-6, "{outside}");
    let inside = max_diff(&g.motion, &kept, ra + 8..rb - 8);
    assert!(inside > 1e-2, "the region did not change: {inside}");
    // The seams of the edit against the same stretches of the take generated whole.
    let (jit, mtd) = join_metrics(&g.motion, &[ra, rb]);
    let (jit0, mtd0) = join_metrics(&kept, &[ra, rb]);
    println!("join: jitter {jit:.1} m/s³ vs whole {jit0:.1}; MTD {mtd:.2} cm vs whole {mtd0:.2}");
    // And a seam inside the take: the worst of its other frames.
    let inner: Vec<usize> = (20..n - 20).step_by(10).collect();
    let (jit_inner, mtd_inner) = join_metrics(&kept, &inner);
    println!("worst anywhere in the whole take: jitter {jit_inner:.1} m/s³, MTD {mtd_inner:.2} cm");
    // Against the same stretches of the whole take, or its roughest stretch where a
    // drawn capture made those two smoother than the rest (real capture is smooth).
    assert!(
        jit <= 1.5 * jit0.max(jit_inner) + 5.0,
        "join jitter {jit} vs whole {jit0}/{jit_inner}"
    );
    assert!(
        mtd <= mtd_inner.max(mtd0) * 1.25 + 0.5,
        "join MTD {mtd} vs {mtd0}/{mtd_inner}"
    );
    // The root arrives where the kept take goes on: no jump at the region's end.
    let step_in = (g.motion.root_translation[rb] - g.motion.root_translation[rb - 1]).length();
    let step_kept = (kept.root_translation[rb + 1] - kept.root_translation[rb]).length();
    println!("root step into the kept part: {step_in:.4} m (kept steps {step_kept:.4} m)");
    assert!(step_in < step_kept + 0.03, "root jumps {step_in} m at the region's end");
}

#[test]
fn a_walk_loop_ends_on_its_first_pose_on_the_shipped_weights() {
    let models = real_models();
    let cancel = AtomicBool::new(false);
    let mut scene = Scene::new(4.0);
    scene.steps = 20;
    scene.looped = true;
    scene.conditions = vec![SceneCondition::text("a person walks forward", 0.0, 4.0)];
    let g = generate(&scene, &models, &mut |_, _| {}, &cancel).unwrap();
    let m = &g.motion;
    let n = m.frame_count();
    // One period of 4 s: 80 frames and the first one again at 4 s.
    assert_eq!(n, 81);
    // Same pose: the local joints (heading frame, relative to the floor point) of the
    // last frame are the first frame's.
    let local = local_joints_of(&g.body);
    let gap = (0..24)
        .map(|j| (local[n - 1][j] - local[0][j]).length())
        .fold(0.0f32, f32::max);
    println!("loop gap: {:.3} cm", gap * 100.0);
    assert!(gap < 0.01, "{gap} m");
    // Identical keys apart from the root's offset.
    for j in 1..JOINT_COUNT {
        assert_eq!(m.local_rotations[(n - 1) * JOINT_COUNT + j], m.local_rotations[j]);
    }
    // Root speed across the wrap is the speed at the start (heading-frame velocities).
    let v = |f: usize| glam::Vec2::new(g.body[f * BODY_DIM + 1], g.body[f * BODY_DIM + 2]);
    let (v_wrap, v_start) = (v(n - 2), v(0));
    let dv_max = (0..n - 2).map(|f| (v(f + 1) - v(f)).length()).fold(0.0f32, f32::max);
    println!("root velocity before the wrap {v_wrap:?}, at the start {v_start:?} (m/frame); largest change between frames {dv_max}");
    assert!((v_wrap - v_start).length() <= dv_max * 1.5, "{v_wrap:?} vs {v_start:?}");
    // Exported at 30 fps the first and last keys are the same pose too.
    let at30 = m.resampled(30.0);
    let k = at30.frame_count();
    assert_eq!(k, 121);
    for j in 1..JOINT_COUNT {
        let (a, b) = (at30.local_rotations[j], at30.local_rotations[(k - 1) * JOINT_COUNT + j]);
        assert!(a.dot(b).abs() > 1.0 - 1e-6, "joint {j}");
    }
    let (jit, mtd) = join_metrics(m, &[n - 1]);
    let (jit_in, mtd_in) = join_metrics(m, &[n / 2]);
    // From the start on: across the wrap the end must move as fast as the start does.
    let inner: Vec<usize> = (3..n - 25).collect();
    let (_, mtd_any) = join_metrics(m, &inner);
    println!(
        "wrap: jitter {jit:.1} vs mid-take {jit_in:.1} m/s³; MTD {mtd:.2} vs mid-take {mtd_in:.2}, worst before the bridge {mtd_any:.2} cm"
    );
    // The wrap is no rougher than the take's own motion.
    assert!(jit <= 1.5 * jit_in + 5.0, "wrap jitter {jit} vs {jit_in}");
    // Chained: the next cycle is this one moved on the floor so that its first frame
    // is the last one; across the wrap no joint changes speed more than inside a cycle.
    let w = world_joints(m);
    let (c0, c1) = (w[0][0], w[n - 1][0]);
    let (mut dot, mut cross) = (0.0f32, 0.0f32);
    for (p, q) in w[0].iter().zip(&w[n - 1]) {
        let (a, b) = ((*p - c0).truncate(), (*q - c1).truncate());
        dot += a.dot(b);
        cross += a.perp_dot(b);
    }
    let turn = glam::Quat::from_rotation_z(cross.atan2(dot));
    let next = |f: usize, j: usize| turn * (w[f][j] - c0) + c1;
    let accel = |a: glam::Vec3, b: glam::Vec3, c: glam::Vec3| (a - 2.0 * b + c).length();
    // A pop is a spike: the acceleration at the wrap frame well above both its
    // neighbours'. (The take's own first frames can be fast: a generated start often
    // settles within its first 0.15 s, and the wrap must lead into that.)
    #[allow(clippy::needless_range_loop)] // j picks the same joint in five frames
    for j in 0..24 {
        let wrap = accel(w[n - 2][j], w[n - 1][j], next(1, j));
        let before = accel(w[n - 3][j], w[n - 2][j], w[n - 1][j]);
        let after = accel(next(0, j), next(1, j), next(2, j));
        println!("joint {j}: acceleration {before:.3} | wrap {wrap:.3} | {after:.3} m/frame²");
        assert!(
            wrap <= 1.5 * before.max(after) + 0.02,
            "pop at the wrap, joint {j}: {wrap} vs {before} before and {after} after"
        );
    }
    assert!(mtd <= 1.25 * mtd_any.max(mtd_in) + 0.5, "wrap MTD {mtd} vs {mtd_any}");
}

#[test]
fn regenerating_one_arm_keeps_every_other_joint_and_the_root() {
    let dir = std::env::temp_dir().join(format!("moco-inpaint-arm-{}", std::process::id()));
    let models = tiny_models(&dir);
    let cancel = AtomicBool::new(false);
    let mut scene = walk_then_wave(4);
    scene.duration_secs = 6.0;
    scene.conditions.truncate(1);
    scene.conditions[0].end_secs = 6.0;
    let kept = generate(&scene, &models, &mut |_, _| {}, &cancel).unwrap().motion;
    scene.seed = 5;
    let inpaint = Inpaint::region_secs(kept.clone(), 2.0, 4.0, vec![BodyPart::RightArm]).unwrap();
    let g = generate_inpainted(&scene, &models, &inpaint, &mut |_, _| {}, &cancel).unwrap();
    let arm = BodyPart::RightArm.joints();
    let mut arm_changed = 0.0f32;
    for f in 0..kept.frame_count() {
        assert_eq!(g.motion.root_translation[f], kept.root_translation[f]);
        for j in 0..JOINT_COUNT {
            let (a, b) = (
                g.motion.local_rotations[f * JOINT_COUNT + j],
                kept.local_rotations[f * JOINT_COUNT + j],
            );
            if arm.contains(&j) && j < 22 {
                arm_changed = arm_changed.max(glam::Vec4::from(a - b).abs().max_element());
            } else {
                assert_eq!(a, b, "frame {f} joint {j}");
            }
        }
    }
    assert!(arm_changed > 1e-3);
    // Deterministic: the same scene, seed and kept take give the same take.
    let again = generate_inpainted(&scene, &models, &inpaint, &mut |_, _| {}, &cancel).unwrap();
    assert_eq!(again.motion, g.motion);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_regions_takes_and_loops_are_named() {
    let dir = std::env::temp_dir().join(format!("moco-inpaint-bad-{}", std::process::id()));
    let models = tiny_models(&dir);
    let cancel = AtomicBool::new(false);
    let mut scene = walk_then_wave(2);
    scene.duration_secs = 4.0;
    scene.conditions.truncate(1);
    scene.conditions[0].end_secs = 4.0;
    let kept = Motion::rest(20.0, 80, &Skeleton::rest());
    let err = |r: Result<Inpaint, moco::moco::MocoError>| r.err().map(|e| e.to_string()).unwrap_or_default();
    let e = err(Inpaint::region_secs(kept.clone(), 3.0, 6.0, vec![]));
    assert!(e.contains("region 3–6 s") && e.contains("0–4.00 s"), "{e}");
    let e = err(Inpaint::region_secs(kept.clone(), 2.0, 1.0, vec![]));
    assert!(e.contains("START < END"), "{e}");
    // A 3 s scene exported at 30 fps is 89 frames: `--region 0 3` is all of it.
    let at30 = Motion::rest(30.0, 89, &Skeleton::rest());
    let whole = Inpaint::region_secs(at30.clone(), 0.0, 3.0, vec![]).unwrap();
    assert_eq!(whole.region_frames, (0, 59));
    assert!(err(Inpaint::region_secs(at30, 0.0, 3.1, vec![])).contains("0–2.97 s"));
    let run = |scene: &Scene, kept: Motion| {
        let ip = Inpaint::region_secs(kept, 1.0, 2.0, vec![]).unwrap();
        generate_inpainted(scene, &models, &ip, &mut |_, _| {}, &cancel)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
    };
    // Another rate is resampled, but the length must still be the scene's.
    let e = run(&scene, Motion::rest(30.0, 150, &Skeleton::rest()));
    assert!(
        e.contains("150 frames at 30 fps (5.00 s)") && e.contains("80 at 20 fps (4.00 s)"),
        "{e}"
    );
    let e = run(&scene, Motion::rest(20.0, 100, &Skeleton::rest()));
    assert!(e.contains("100 frames") && e.contains("80"), "{e}");
    let mut short = scene.clone();
    short.duration_secs = 0.8;
    short.conditions[0].end_secs = 0.8;
    short.looped = true;
    let e = generate(&short, &models, &mut |_, _| {}, &cancel)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("loop") && e.contains("at least 1 s"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn cli_regenerates_a_region_of_an_npz_take_and_names_bad_flags() {
    use moco::motion::npz::read_npz;
    let dir = std::env::temp_dir().join(format!("moco-inpaint-cli-{}", std::process::id()));
    let models = dir.join("models");
    common::write_tiny_models(&models);
    let scene = dir.join("scene.json");
    std::fs::write(
        &scene,
        r#"{"version": 2, "duration_secs": 5, "steps": 2, "seed": 4,
            "conditions": [{"kind": "text", "prompt": "a person walks forward", "start_secs": 0, "end_secs": 5}]}"#,
    )
    .unwrap();
    let (take, new) = (dir.join("take.npz"), dir.join("new.npz"));
    let p = |x: &Path| x.to_str().unwrap().to_string();
    let run = |extra: &[&str]| -> (bool, String) {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_moco"))
            .arg("generate")
            .arg(&scene)
            .arg("--models")
            .arg(&models)
            .args(extra)
            .output()
            .unwrap();
        (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (ok, err) = run(&["--out", &p(&take)]);
    assert!(ok, "{err}");
    let (ok, err) = run(&[
        "--from",
        &p(&take),
        "--region",
        "1.5",
        "3",
        "--parts",
        "legs,right_arm",
        "--seed",
        "9",
        "--out",
        &p(&new),
    ]);
    assert!(ok, "{err}");
    let a = read_npz(&take, &["poses", "trans"]).unwrap();
    let b = read_npz(&new, &["poses", "trans"]).unwrap();
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert_eq!(x.shape, y.shape);
        let width = x.shape[1];
        let mut inside = 0.0f64;
        for f in 0..x.shape[0] {
            let d = (0..width)
                .map(|k| (x.data[f * width + k] - y.data[f * width + k]).abs())
                .fold(0.0f64, |m, v| m.max(v));
            // `moco generate` wrote the take at 30 fps; the region is 20 fps frames 30–59.
            let s = f as f64 * 20.0 / 30.0;
            if (30.0..=59.0).contains(&s) {
                inside = inside.max(d);
            } else {
                let k = (0..width)
                    .max_by(|&i, &j| {
                        let di = (x.data[f * width + i] - y.data[f * width + i]).abs();
                        let dj = (x.data[f * width + j] - y.data[f * width + j]).abs();
                        di.total_cmp(&dj)
                    })
                    .unwrap_or(0);
                assert!(
                    d <= 1e-6,
                    "{name} frame {f} value {k} differs by {d}: {} vs {}",
                    x.data[f * width + k],
                    y.data[f * width + k]
                );
            }
        }
        assert!(inside > 1e-4, "nothing changed in the region");
    }
    let (ok, err) = run(&["--from", &p(&take), "--region", "4", "9", "--out", &p(&new)]);
    assert!(!ok && err.contains("--region 4 9") && err.contains("0–4.97 s"), "{err}");
    let (ok, err) = run(&[
        "--from",
        &p(&take),
        "--region",
        "1",
        "2",
        "--parts",
        "tail",
        "--out",
        &p(&new),
    ]);
    assert!(!ok && err.contains("--parts") && err.contains("right_arm"), "{err}");
    let (ok, err) = run(&["--region", "1", "2", "--out", &p(&new)]);
    assert!(!ok && err.contains("--from"), "{err}");
    let bvh = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bandai_walk_normal.bvh");
    let (ok, err) = run(&["--from", &p(&bvh), "--region", "1", "2", "--out", &p(&new)]);
    assert!(!ok && err.contains("--from") && err.contains("skeleton"), "{err}");
    // A take of another length than the scene.
    let mut short = moco::motion::npz::load_take(&take).unwrap().slice(0..60);
    short.fps = 20.0;
    let short_path = dir.join("short.npz");
    moco::export::npz::write_npz(&short, None, false, &short_path).unwrap();
    let (ok, err) = run(&["--from", &p(&short_path), "--region", "1", "2", "--out", &p(&new)]);
    assert!(!ok && err.contains("60 frames") && err.contains("100"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
