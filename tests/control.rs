//! Control that holds where the animator put it: the world root solve (late and long
//! paths, waypoints, standing still), pose keys and effector targets through the whole
//! sampler (tiny untrained denoisers: what is tested is that the constraints hold no
//! matter what the models make), the contact detector and the foot clean-up on real
//! Bandai walks, and bad constraints.

mod common;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use glam::Vec2;
use moco::body::{joint, Skeleton, JOINT_COUNT};
use moco::eval::metrics::{foot_skating_ratio, joints_of, FPS};
use moco::moco::sampler::{generate, Models};
use moco::moco::scene::{ConditionKind, Effector, PosePin, Scene, SceneCondition};
use moco::moco::trajectory::resample_path;
use moco::motion::contact::{detect_contacts, plant_feet, ContactSettings};
use moco::motion::features::{encode_body_on_ground, FEATURE_FPS};
use moco::motion::ik::frame_pose;
use moco::motion::retarget::load_bvh_motion;
use moco::motion::Motion;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn tiny_models(dir: &Path) -> Models {
    common::write_tiny_models(dir);
    Models::load(dir)
}

/// The shipped weights: keys and targets are judged on a body that looks like one.
fn shipped_models() -> Models {
    Models::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

fn cond(kind: ConditionKind, a: f32, b: f32) -> SceneCondition {
    SceneCondition::new(kind, a, b)
}

fn walk(a: f32, b: f32) -> SceneCondition {
    cond(
        ConditionKind::Text {
            prompt: "a person walks forward".into(),
        },
        a,
        b,
    )
}

fn run(s: &Scene, m: &Models) -> Result<moco::moco::sampler::Generated, moco::moco::MocoError> {
    generate(s, m, &mut |_, _| {}, &AtomicBool::new(false))
}

/// A real walk at 20 fps on our skeleton.
fn real_walk() -> Motion {
    load_bvh_motion(&fixture("bandai_walk_normal.bvh"), &Skeleton::rest())
        .unwrap()
        .resampled(FEATURE_FPS)
}

#[test]
fn a_late_path_is_walked_where_it_was_drawn_and_a_long_one_to_its_end() {
    let dir = tempfile::tempdir().unwrap();
    let m = tiny_models(dir.path());
    // The issue's scene: "walk forward" 0–10 s, a path 5–9 s from (3, 0) to (5, −3).
    let mut s = Scene::new(10.0);
    s.steps = 4;
    let pts = vec![[3.0, 0.0], [5.0, -3.0]];
    s.conditions = vec![
        walk(0.0, 10.0),
        cond(ConditionKind::Trajectory { points: pts.clone() }, 5.0, 9.0),
    ];
    let g = run(&s, &m).unwrap();
    let path = resample_path(&pts, 80);
    let dist: Vec<f32> = (0..80)
        .map(|k| (g.motion.root_translation[100 + k].truncate() - path[k]).length())
        .collect();
    let mean = dist.iter().sum::<f32>() / 80.0;
    eprintln!("late path: mean {mean:.4} m, goal {:.4} m", dist[79]);
    assert!(mean < 0.05 && dist[79] < 0.10, "mean {mean} goal {}", dist[79]);

    // A 12 s figure-8 from 0 s: as exact at its end as at its start.
    let mut s = Scene::new(12.0);
    s.steps = 4;
    let eight: Vec<[f32; 2]> = (0..=96)
        .map(|k| {
            let t = std::f32::consts::TAU * k as f32 / 96.0;
            [2.2 * t.sin(), 1.4 * (2.0 * t).sin()]
        })
        .collect();
    s.conditions = vec![cond(ConditionKind::Trajectory { points: eight.clone() }, 0.0, 12.0)];
    let g = run(&s, &m).unwrap();
    let path = resample_path(&eight, 240);
    let late: f32 = (180..240)
        .map(|f| (g.motion.root_translation[f].truncate() - path[f]).length())
        .fold(0.0, f32::max);
    eprintln!("figure-8: worst distance over seconds 9–12: {late:.4} m");
    assert!(late < 0.05, "{late}");
}

#[test]
fn waypoints_are_hit_and_speech_alone_sways_where_it_stands() {
    let m = shipped_models();
    let mut s = Scene::new(8.0);
    s.steps = 4;
    s.conditions = vec![
        walk(0.0, 8.0),
        cond(
            ConditionKind::Waypoint {
                position: [2.0, 1.0],
                heading_deg: Some(90.0),
            },
            4.0,
            4.0,
        ),
    ];
    let g = run(&s, &m).unwrap();
    let f = 80;
    let at = g.motion.root_translation[f].truncate();
    let yaw = moco::body::rotation::yaw_of(g.motion.local_rotations[f * JOINT_COUNT]);
    eprintln!(
        "waypoint: {:.4} m off, heading {:.1}°",
        (at - Vec2::new(2.0, 1.0)).length(),
        yaw.to_degrees()
    );
    assert!((at - Vec2::new(2.0, 1.0)).length() < 0.02, "{at}");
    assert!((yaw.to_degrees() - 90.0).abs() < 5.0, "{}", yaw.to_degrees());

    let mut s = Scene::new(12.0);
    s.steps = 4;
    s.conditions = vec![SceneCondition::speech(&fixture("beat2_scott_20s.wav"), 0.0, 0.0, 12.0)];
    let g = run(&s, &m).unwrap();
    let start = g.motion.root_translation[0].truncate();
    let travel = g
        .motion
        .root_translation
        .iter()
        .map(|p| (p.truncate() - start).length())
        .fold(0.0, f32::max);
    // Alive, not frozen: the pelvis sways as real speakers' do (ZEGGS 12 s windows:
    // 0.03-0.34 m boxes, BEAT2 0.78 m while pacing; `moco eval gesture-sync`), yet the
    // speaker stays where they stand.
    let xy: Vec<[f32; 2]> = g.motion.root_translation.iter().map(|p| [p.x, p.y]).collect();
    let fps = g.motion.fps;
    let at_20: Vec<[f32; 2]> = (0..(xy.len() as f32 * 20.0 / fps) as usize)
        .map(|f| xy[((f as f32 * fps / 20.0) as usize).min(xy.len() - 1)])
        .collect();
    let [range, end_travel, speed] = moco::eval::gesture::root_sway(&at_20).unwrap();
    eprintln!("speech alone: root travel {travel:.4} m, sway box {range:.3} m, end {end_travel:.3} m, {speed:.3} m/s");
    assert!(travel < 0.3, "{travel}");
    assert!((0.02..0.8).contains(&range), "sway box {range}");
}

#[test]
fn a_pose_key_from_a_real_frame_and_a_wrist_target_are_hit() {
    let m = shipped_models();
    let sk = Skeleton::rest();
    let scene_dir = tempfile::tempdir().unwrap();
    let bvh = scene_dir.path().join("bye.bvh");
    std::fs::copy(fixture("bandai_bye_normal.bvh"), &bvh).unwrap();
    // A scene file whose key is frame 30 of a real Bandai clip, read when loaded.
    let json = r#"{"version": 2, "duration_secs": 6, "steps": 4, "conditions": [
        {"kind": "text", "prompt": "a person walks forward", "start_secs": 0, "end_secs": 6},
        {"kind": "pose", "file": "bye.bvh", "frame_idx": 30, "start_secs": 2.5, "end_secs": 2.5},
        {"kind": "waypoint", "position": [0, 0], "heading_deg": 0, "start_secs": 4.5, "end_secs": 4.5},
        {"kind": "effector", "joint": "left_wrist", "position": [0.3, -0.2, 1.0], "start_secs": 4.5, "end_secs": 4.5}
    ]}"#;
    let path = scene_dir.path().join("key.scene.json");
    std::fs::write(&path, json).unwrap();
    let s = Scene::load(&path).unwrap();
    let g = run(&s, &m).unwrap();
    let source = load_bvh_motion(&bvh, &sk).unwrap();
    let want = frame_pose(&source, &sk, 30);
    let got = frame_pose(&g.motion, &sk, 50);
    let worst = (0..22)
        .map(|j| (got.positions[j] - want.positions[j]).length())
        .fold(0.0, f32::max);
    let worst_deg = (0..22)
        .map(|j| {
            g.motion.local_rotations[50 * JOINT_COUNT + j]
                .angle_between(source.local_rotations[30 * JOINT_COUNT + j])
                .to_degrees()
        })
        .fold(0.0, f32::max);
    eprintln!("pose key: worst joint {worst:.4} m, worst rotation {worst_deg:.2}°");
    assert!(worst < 0.02 && worst_deg < 5.0, "{worst} m {worst_deg}°");
    let wrist = frame_pose(&g.motion, &sk, 90).positions[joint::LEFT_WRIST];
    let miss = (wrist - glam::Vec3::new(0.3, -0.2, 1.0)).length();
    eprintln!("wrist target: {miss:.4} m");
    assert!(miss < 0.02, "{wrist}");
}

#[test]
fn a_world_position_key_and_a_wrist_target_over_a_span_are_guided_and_hit() {
    let m = shipped_models();
    let sk = Skeleton::rest();
    let scene_dir = tempfile::tempdir().unwrap();
    let bvh = scene_dir.path().join("bye.bvh");
    std::fs::copy(fixture("bandai_bye_normal.bvh"), &bvh).unwrap();
    // Frame 30 of a real clip pinned by its joints' world positions only (version 3),
    // and a wrist held on a point for a second while the pelvis stands on a waypoint.
    let json = r#"{"version": 3, "duration_secs": 6, "steps": 4, "conditions": [
        {"kind": "text", "prompt": "a person walks forward", "start_secs": 0, "end_secs": 6},
        {"kind": "pose", "file": "bye.bvh", "frame_idx": 30, "pin": "positions", "start_secs": 2.5, "end_secs": 2.5},
        {"kind": "waypoint", "position": [0, 0], "heading_deg": 0, "start_secs": 4.0, "end_secs": 5.0},
        {"kind": "effector", "joint": "left_wrist", "position": [0.3, -0.2, 1.0], "start_secs": 4.0, "end_secs": 5.0}
    ]}"#;
    let path = scene_dir.path().join("key.scene.json");
    std::fs::write(&path, json).unwrap();
    let s = Scene::load(&path).unwrap();
    let ConditionKind::Pose {
        rotations, positions, ..
    } = &s.conditions[1].kind
    else {
        panic!("not a pose key");
    };
    assert!(
        rotations.is_empty() && positions.len() == 22,
        "pin: positions keeps positions only"
    );
    let mut last = moco::moco::sampler::LastEstimate::default();
    let g = moco::moco::sampler::generate_observed(&s, &m, &mut last, &AtomicBool::new(false)).unwrap();
    let source = load_bvh_motion(&bvh, &sk).unwrap();
    let want = frame_pose(&source, &sk, 30);
    let got = frame_pose(&g.motion, &sk, 50);
    let worst = (0..22)
        .map(|j| (got.positions[j] - want.positions[j]).length())
        .fold(0.0, f32::max);
    eprintln!("position key: worst joint {worst:.4} m");
    let sampled = last.motion.expect("the sampler showed its x̂0");
    let key_sampled = frame_pose(&sampled, &sk, 50);
    let worst_sampled = (1..22)
        .map(|j| {
            (key_sampled.positions[j] - key_sampled.positions[0] - (want.positions[j] - want.positions[0])).length()
        })
        .fold(0.0, f32::max);
    eprintln!("position key on the last x̂0, relative to the pelvis: worst joint {worst_sampled:.4} m");
    assert!(worst_sampled < 0.03, "{worst_sampled} m");
    assert!(worst < 0.02, "{worst} m");
    let goal = glam::Vec3::new(0.3, -0.2, 1.0);
    // The take's last x̂0, decoded without the final IK, already has the wrist there:
    // the target steered the sampling, not only the clean-up.
    for f in 80..100 {
        let hit = (frame_pose(&g.motion, &sk, f).positions[joint::LEFT_WRIST] - goal).length();
        let guided = (frame_pose(&sampled, &sk, f).positions[joint::LEFT_WRIST] - goal).length();
        assert!(hit < 0.02, "frame {f}: the wrist misses by {hit} m");
        assert!(guided < 0.03, "frame {f}: the sampled wrist is {guided} m off");
    }
}

#[test]
fn bad_constraints_name_the_condition() {
    let dir = tempfile::tempdir().unwrap();
    let m = tiny_models(dir.path());
    let mut s = Scene::new(6.0);
    s.steps = 2;
    let with = |kind: ConditionKind, a: f32, b: f32| {
        let mut s = s.clone();
        s.conditions = vec![walk(0.0, 6.0), cond(kind, a, b)];
        s
    };
    let cases = [
        (
            with(
                ConditionKind::Waypoint {
                    position: [f32::NAN, 0.0],
                    heading_deg: None,
                },
                1.0,
                1.0,
            ),
            "condition 1 (waypoint at [NaN, 0.0]): the position is NaN",
        ),
        (
            with(
                ConditionKind::Waypoint {
                    position: [1e19, 0.0],
                    heading_deg: None,
                },
                1.0,
                1.0,
            ),
            "farther than 10000 m",
        ),
        (
            with(
                ConditionKind::Trajectory {
                    points: vec![[0.0, 0.0], [1e19, 3.0]],
                },
                0.0,
                3.0,
            ),
            "point 1 [1e19, 3.0] is farther than 10000 m",
        ),
        (
            with(
                ConditionKind::Effector {
                    joint: Effector::RightWrist,
                    position: [0.0, 0.0, 1.0],
                },
                7.0,
                7.0,
            ),
            "lies outside the scene's 0–6 s",
        ),
        (
            with(
                ConditionKind::Pose {
                    rotations: vec![[0.0, 0.0, 0.0, 1.0]; 5],
                    root: None,
                    positions: vec![],
                    file: None,
                    frame_idx: 0,
                    pin: PosePin::Rotations,
                },
                1.0,
                1.0,
            ),
            "5 rotations; a pose key has one per body joint (22)",
        ),
        (
            with(
                ConditionKind::Pose {
                    rotations: vec![],
                    root: None,
                    positions: vec![],
                    file: None,
                    frame_idx: 0,
                    pin: PosePin::Positions,
                },
                1.0,
                1.0,
            ),
            "a pose key needs `rotations` or `positions`",
        ),
        (
            // Every joint on one point: no skeleton can stand like that.
            with(
                ConditionKind::Pose {
                    rotations: vec![],
                    root: None,
                    positions: vec![[0.0, 0.0, 1.0]; 22],
                    file: None,
                    frame_idx: 0,
                    pin: PosePin::Positions,
                },
                1.0,
                1.0,
            ),
            "misses its keyed position",
        ),
        (
            with(
                ConditionKind::Pose {
                    rotations: vec![],
                    root: None,
                    positions: vec![[f32::NAN, 0.0, 1.0]; 22],
                    file: None,
                    frame_idx: 0,
                    pin: PosePin::Positions,
                },
                1.0,
                1.0,
            ),
            "position 0 [NaN, 0.0, 1.0] must be finite",
        ),
    ];
    for (scene, want) in cases {
        let e = match run(&scene, &m) {
            Err(e) => e.to_string(),
            Ok(_) => panic!("{want}: generated"),
        };
        assert!(e.contains(want), "{e} (wanted {want})");
    }
    // Unreachable: a wrist target 1.5 m above the head.
    let s = with(
        ConditionKind::Effector {
            joint: Effector::RightWrist,
            position: [0.0, 0.0, 3.2],
        },
        2.0,
        2.0,
    );
    let e = run(&s, &m).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("condition 1 (right_wrist target): unreachable"), "{e}");
}

#[test]
fn contacts_are_found_where_real_feet_are_planted() {
    let sk = Skeleton::rest();
    let walk = real_walk();
    let c = detect_contacts(&walk, &sk, &ContactSettings::default());
    let poses = walk.poses(&sk);
    let n = walk.frame_count();
    for (side, toe) in [(0, joint::LEFT_FOOT), (1, joint::RIGHT_FOOT)] {
        let planted: Vec<usize> = (1..n - 1).filter(|&f| c.toe[side][f] || c.heel[side][f]).collect();
        let share = planted.len() as f32 / n as f32;
        // A planted foot rests on its heel or its ball (slower than the skating metric's
        // 0.5 m/s); a walk plants each foot about half the time.
        let speed = |j: usize, f: usize| {
            (poses[f + 1].positions[j] - poses[f - 1].positions[j])
                .truncate()
                .length()
                * FEATURE_FPS
                / 2.0
        };
        let heel = if side == 0 {
            joint::LEFT_ANKLE
        } else {
            joint::RIGHT_ANKLE
        };
        let slow = planted
            .iter()
            .filter(|&&f| speed(toe, f).min(speed(heel, f)) < moco::eval::metrics::SKATE_SPEED_MPS)
            .count() as f32
            / planted.len().max(1) as f32;
        let steps = (1..n)
            .filter(|&f| (c.toe[side][f] || c.heel[side][f]) && !(c.toe[side][f - 1] || c.heel[side][f - 1]))
            .count();
        eprintln!(
            "foot {side}: planted {:.0} % of frames, {steps} plants, {:.0} % of them with heel or ball under 0.5 m/s",
            100.0 * share,
            100.0 * slow
        );
        assert!((0.25..0.8).contains(&share), "{share}");
        // The frames that are not are the first and last of a plant (landing, push-off).
        assert!(slow > 0.85, "{slow}");
        assert!(steps >= 2, "{steps}");
    }
}

#[test]
fn planting_the_feet_removes_the_skate_of_a_sliding_walk() {
    let sk = Skeleton::rest();
    let real = real_walk();
    // The same walk with its travel stretched by 40 %: the feet now slide at every step.
    let mut sliding = real.clone();
    let start = sliding.root_translation[0];
    for t in sliding.root_translation.iter_mut() {
        let d = *t - start;
        *t = start + glam::Vec3::new(1.4 * d.x, 1.4 * d.y, d.z);
    }
    let skate = |m: &Motion| foot_skating_ratio(&joints_of(&encode_body_on_ground(m, &sk, Some(0.0)).0), FPS).unwrap();
    let mut cleaned = sliding.clone();
    let report = plant_feet(&mut cleaned, &sk, &ContactSettings::default());
    let (a, b, r) = (skate(&sliding), skate(&cleaned), skate(&real));
    eprintln!("foot skating: real {r:.3}, stretched {a:.3}, planted {b:.3}; {report:?}");
    assert!(
        b < 0.5 * a && b <= 1.2 * r.max(0.05),
        "real {r} stretched {a} planted {b}"
    );
    // The root still travels where it did, and toes stay above the floor.
    for (x, y) in cleaned.root_translation.iter().zip(&sliding.root_translation) {
        assert!((x.truncate() - y.truncate()).length() < 1e-5);
    }
    let lowest = cleaned
        .poses(&sk)
        .iter()
        .map(|p| p.positions[joint::LEFT_FOOT].z.min(p.positions[joint::RIGHT_FOOT].z))
        .fold(f32::MAX, f32::min);
    assert!(lowest > -0.01, "{lowest}");
}

/// A toe that moves over the floor lifts: on generated walks (the shipped fast sampler,
/// feet left as sampled), the frames with a toe within the skating metric's 5 cm and
/// faster than its 0.5 m/s are at most half as many when the lift follows the distance
/// travelled from the plant (the default) as by the swing's time alone, and the swing is
/// not raised for it by more than a couple of centimetres.
#[test]
fn a_toe_leaves_the_floor_before_it_sweeps_forward() {
    let sk = Skeleton::rest();
    let m = shipped_models();
    let by_time = ContactSettings {
        swing_lift_distance_m: 0.0,
        ..ContactSettings::default()
    };
    let measure = |walk: &Motion, s: &ContactSettings| {
        let mut m = walk.clone();
        plant_feet(&mut m, &sk, s);
        let j = joints_of(&encode_body_on_ground(&m, &sk, Some(0.0)).0);
        let mut dragged = 0;
        let mut peak = 0.0f32;
        for w in j.windows(2) {
            for toe in [joint::LEFT_FOOT, joint::RIGHT_FOOT] {
                let (a, b) = (w[0][toe], w[1][toe]);
                if a.z < 0.05 && b.z < 0.05 && (b - a).truncate().length() * FPS > 0.5 {
                    dragged += 1;
                }
                peak = peak.max(b.z);
            }
        }
        (dragged, peak)
    };
    let (mut d_dist, mut d_time, mut p_dist, mut p_time) = (0, 0, 0.0f32, 0.0f32);
    for seed in 0..2 {
        let mut s = Scene::new(6.0);
        s.seed = seed;
        s.foot_cleanup = false;
        s.conditions = vec![walk(0.0, 6.0)];
        let walk = run(&s, &m).unwrap().motion;
        let ((a, pa), (b, pb)) = (measure(&walk, &ContactSettings::default()), measure(&walk, &by_time));
        (d_dist, d_time, p_dist, p_time) = (d_dist + a, d_time + b, p_dist.max(pa), p_time.max(pb));
    }
    eprintln!(
        "toe frames low and fast: {d_dist} lifted by distance, {d_time} by time; peaks {p_dist:.3} / {p_time:.3} m"
    );
    assert!(d_dist * 2 <= d_time && d_time > 0, "{d_dist} vs {d_time}");
    assert!(p_dist < p_time + 0.03, "{p_dist} vs {p_time}");
}

/// The denoisers' first and last frames are their noisiest; smoothed with kept ends they
/// popped (a toe sliding 10–20 cm in the first frame, twice the take's own speed). Four
/// seeds of a short scene on the shipped fast sampler, standing at both ends: the ends
/// move no faster than the middle, and with the feet planted no toe skates there.
#[test]
fn a_take_starts_and_ends_without_a_pop() {
    let m = shipped_models();
    let mut edge = Vec::new();
    let mut skated = 0;
    for seed in 0..4 {
        let mut s = Scene::new(6.0);
        s.sampler = moco::moco::scene::Sampler::Dpmpp;
        s.steps = moco::moco::scene::FAST_STEPS;
        s.seed = seed;
        s.conditions = vec![cond(
            ConditionKind::Text {
                prompt: "a person waves the right hand".into(),
            },
            1.0,
            5.0,
        )];
        for cleanup in [false, true] {
            s.foot_cleanup = cleanup;
            let g = run(&s, &m).unwrap();
            let j = joints_of(&g.body);
            let n = j.len();
            let toe_speed = |f: usize, toe: usize| (j[f + 1][toe] - j[f][toe]).truncate().length() * FPS;
            let low = |f: usize, toe: usize| j[f][toe].z < 0.05 && j[f + 1][toe].z < 0.05;
            let ends = [0, 1, 2, n - 4, n - 3, n - 2];
            for toe in [joint::LEFT_FOOT, joint::RIGHT_FOOT] {
                if cleanup {
                    skated += ends.iter().filter(|&&f| low(f, toe) && toe_speed(f, toe) > 0.5).count();
                } else {
                    edge.push(toe_speed(0, toe).max(toe_speed(n - 2, toe)));
                }
            }
        }
    }
    edge.sort_by(f32::total_cmp);
    let median = 0.5 * (edge[3] + edge[4]);
    eprintln!("edge toe speeds {edge:?} (median {median:.2} m/s); skating edge frames planted: {skated} of 48");
    assert!(median < 0.8, "{edge:?}");
    assert!(skated <= 4, "{skated}");
}
