//! `moco eval trajectory --suites …`: does the take do what the animator pinned? Paths
//! of 6, 12 and 30 s from the start, paths starting late after a text clip, a loop and a
//! figure-8, waypoints, pose keys and effector targets, speech alone; world-space
//! errors, the legs' pace, and foot skating and jitter before and after the clean-up
//! (the same sample, cleaned or not).

use std::path::Path;
use std::sync::atomic::AtomicBool;

use anyhow::{bail, Result};
use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

use super::metrics::{foot_skating_ratio, grounded_share, jitter, joints_of, rest_foot_heights};
use crate::body::Skeleton;
use crate::moco::keys::{pose_of_frame, positions_of_frame};
use crate::moco::sampler::{generate, generate_observed, Generated, LastEstimate, Models};
use crate::moco::scene::{ConditionKind, Effector, PosePin, Sampler, Scene, SceneCondition};
use crate::motion::contact::{plant_feet, ContactSettings};
use crate::motion::features::{encode_body_on_ground, FEATURE_FPS};
use crate::motion::ik::frame_pose;
use crate::motion::path::{heading_of, resample_path};
use crate::motion::Motion;

/// The suites, in the order they run.
pub const SUITES: [&str; 9] = [
    "paths6",
    "paths12",
    "paths30",
    "late",
    "loop",
    "figure8",
    "waypoints",
    "keys",
    "speech",
];

/// A smooth random walk path of `secs` at 0.8–1.6 m/s with gentle turns, from `start`.
pub fn random_path(rng: &mut ChaCha8Rng, secs: f32, start: [f32; 2]) -> Vec<[f32; 2]> {
    let speed = rng.random_range(0.8..1.6f32);
    let mut heading = rng.random_range(-3.1..3.1f32);
    let mut turn = rng.random_range(-0.4..0.4f32);
    let [mut x, mut y] = start;
    let mut pts = vec![[x, y]];
    let n = (secs * 4.0) as usize;
    for _ in 0..n {
        turn = (turn + rng.random_range(-0.15..0.15f32)).clamp(-0.6, 0.6);
        heading += turn * 0.25;
        x += heading.sin() * speed * 0.25;
        y -= heading.cos() * speed * 0.25;
        pts.push([x, y]);
    }
    pts
}

fn path_condition(points: Vec<[f32; 2]>, start_secs: f32, end_secs: f32) -> SceneCondition {
    SceneCondition {
        kind: ConditionKind::Trajectory { points },
        start_secs,
        end_secs,
        parts: vec![],
        cfg: None,
    }
}

/// Foot skating and jitter of a motion's FK (as exported), floor at z = 0.
fn feet_and_jitter(motion: &Motion, skeleton: &Skeleton) -> (f64, f64) {
    let body = encode_body_on_ground(motion, skeleton, Some(0.0)).0;
    let joints = joints_of(&body);
    (
        foot_skating_ratio(&joints, FEATURE_FPS).unwrap_or(0.0),
        jitter(&joints, FEATURE_FPS).unwrap_or(0.0),
    )
}

/// Share of frames with a foot on the floor ([`grounded_share`]) of a motion's FK.
fn grounded_of(motion: &Motion, skeleton: &Skeleton) -> f64 {
    let body = encode_body_on_ground(motion, skeleton, Some(0.0)).0;
    grounded_share(&joints_of(&body), rest_foot_heights(skeleton)).unwrap_or(0.0)
}

/// Generates with the clean-up off, then cleans the same sample: (raw, cleaned).
fn generate_both(scene: &Scene, models: &Models) -> Result<(Generated, Motion)> {
    let cancel = AtomicBool::new(false);
    let mut s = scene.clone();
    s.foot_cleanup = false;
    let g = generate(&s, models, &mut |_, _| {}, &cancel)?;
    let mut cleaned = g.motion.clone();
    plant_feet(&mut cleaned, &Skeleton::rest(), &ContactSettings::default());
    // Keys and targets are hit after the feet, as the sampler does.
    let (keys, targets) = crate::moco::keys::collect(scene);
    for k in &keys {
        k.apply_exact(&mut cleaned, &Skeleton::rest(), "key")?;
    }
    for t in &targets {
        t.apply_exact(&mut cleaned, &Skeleton::rest(), "target")?;
    }
    Ok((g, cleaned))
}

#[derive(Default)]
struct Sums {
    rows: Vec<Value>,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// World-space errors of a take's root against a path over frames `a..a + path.len()`.
fn path_errors(motion: &Motion, a: usize, path: &[Vec2]) -> Value {
    let n = path.len().min(motion.frame_count().saturating_sub(a));
    let root: Vec<Vec2> = (a..a + n).map(|f| motion.root_translation[f].truncate()).collect();
    let dist: Vec<f64> = (0..n).map(|k| (root[k] - path[k]).length() as f64).collect();
    let yaw: Vec<f32> = (a..a + n)
        .map(|f| crate::body::rotation::yaw_of(motion.local_rotations[f * crate::body::JOINT_COUNT]))
        .collect();
    let heading: Vec<f64> = (0..n.saturating_sub(1))
        .filter(|&k| (path[k + 1] - path[k]).length() > 1e-3)
        .map(|k| {
            let t = heading_of(path[k + 1] - path[k]);
            crate::body::rotation::wrap_angle(yaw[k] - t).abs() as f64
        })
        .collect();
    let len = |p: &[Vec2]| p.windows(2).map(|w| (w[1] - w[0]).length() as f64).sum::<f64>();
    json!({
        "mean_distance_m": mean(&dist),
        "max_distance_m": dist.iter().copied().fold(0.0, f64::max),
        "goal_error_m": dist.last().copied().unwrap_or(0.0),
        "heading_error_rad": mean(&heading),
        "speed_ratio": len(&root) / len(path).max(1e-9),
    })
}

fn summarise(rows: &[Value], keys: &[&str]) -> Value {
    let mut out = serde_json::Map::new();
    for k in keys {
        let v: Vec<f64> = rows.iter().filter_map(|r| r[k].as_f64()).collect();
        if v.is_empty() {
            continue;
        }
        out.insert(
            k.to_string(),
            json!({ "mean": mean(&v), "max": v.iter().copied().fold(f64::MIN, f64::max), "min": v.iter().copied().fold(f64::MAX, f64::min) }),
        );
    }
    Value::Object(out)
}

/// One path scene: errors plus feet and jitter before/after the clean-up.
fn run_path_scene(scene: &Scene, models: &Models, a: usize, points: &[[f32; 2]], frames: usize) -> Result<Value> {
    let (g, cleaned) = generate_both(scene, models)?;
    let path = resample_path(points, frames);
    let sk = Skeleton::rest();
    let (skate_raw, jitter_raw) = feet_and_jitter(&g.motion, &sk);
    let (skate, jit) = feet_and_jitter(&cleaned, &sk);
    let mut row = path_errors(&cleaned, a, &path);
    row["foot_skating_raw"] = json!(skate_raw);
    row["foot_skating"] = json!(skate);
    row["jitter_raw"] = json!(jitter_raw);
    row["jitter"] = json!(jit);
    row["grounded_raw"] = json!(grounded_of(&g.motion, &sk));
    row["grounded"] = json!(grounded_of(&cleaned, &sk));
    Ok(row)
}

const PATH_KEYS: [&str; 11] = [
    "mean_distance_m",
    "max_distance_m",
    "goal_error_m",
    "heading_error_rad",
    "speed_ratio",
    "foot_skating_raw",
    "foot_skating",
    "jitter_raw",
    "jitter",
    "grounded_raw",
    "grounded",
];

/// The `waypoints` suite: three random waypoints under "walk forward", the last with a heading.
fn suite_waypoints(
    m: &Models,
    rng: &mut ChaCha8Rng,
    sums: &mut Sums,
    paths: usize,
    steps: usize,
    seed: u64,
) -> Result<()> {
    for i in 0..paths {
        let mut s = Scene::with_sampler(10.0, Sampler::Full, steps);
        s.seed = seed + i as u64;
        s.conditions = vec![SceneCondition::text("a person walks forward", 0.0, 10.0)];
        let mut wps = Vec::new();
        for (k, t) in [3.0f32, 6.0, 9.0].into_iter().enumerate() {
            let p = [rng.random_range(-4.0..4.0f32), rng.random_range(-4.0..4.0f32)];
            let heading = (k == 2).then(|| rng.random_range(-180.0..180.0f32));
            wps.push((t, p, heading));
            s.conditions.push(SceneCondition {
                kind: ConditionKind::Waypoint {
                    position: p,
                    heading_deg: heading,
                },
                start_secs: t,
                end_secs: t,
                parts: vec![],
                cfg: None,
            });
        }
        let (g, cleaned) = generate_both(&s, m)?;
        let sk = Skeleton::rest();
        let errs: Vec<f64> = wps
            .iter()
            .map(|(t, p, _)| {
                let f = (t * FEATURE_FPS).round() as usize;
                (cleaned.root_translation[f].truncate() - Vec2::from(*p)).length() as f64
            })
            .collect();
        let (t, _, h) = wps[2];
        let f = (t * FEATURE_FPS).round() as usize;
        let yaw = crate::body::rotation::yaw_of(cleaned.local_rotations[f * crate::body::JOINT_COUNT]);
        let (skate_raw, jitter_raw) = feet_and_jitter(&g.motion, &sk);
        let (skate, jit) = feet_and_jitter(&cleaned, &sk);
        sums.rows.push(json!({
            "waypoint_error_m": mean(&errs),
            "waypoint_max_error_m": errs.iter().copied().fold(0.0, f64::max),
            "heading_error_rad": crate::body::rotation::wrap_angle(yaw - h.unwrap_or(0.0).to_radians()).abs(),
            "foot_skating_raw": skate_raw, "foot_skating": skate, "jitter_raw": jitter_raw, "jitter": jit,
        }));
    }
    Ok(())
}

/// A condition at frame `f` (a key, a waypoint, a target: one instant).
fn condition_at(kind: ConditionKind, f: usize) -> SceneCondition {
    SceneCondition {
        kind,
        start_secs: f as f32 / FEATURE_FPS,
        end_secs: f as f32 / FEATURE_FPS,
        parts: vec![],
        cfg: None,
    }
}

/// `plain` with `key` at frame `kf`, and at `tf` the donor's root as a waypoint and its
/// right wrist as a target.
fn keyed_scene(
    plain: &Scene,
    key: ConditionKind,
    kf: usize,
    tf: usize,
    donor_root: Vec3,
    donor_yaw: f32,
    donor_wrist: Vec3,
) -> Scene {
    let at = condition_at;
    let mut s = plain.clone();
    s.conditions.push(at(key, kf));
    s.conditions.push(at(
        ConditionKind::Waypoint {
            position: [donor_root.x, donor_root.y],
            heading_deg: Some(donor_yaw.to_degrees()),
        },
        tf,
    ));
    s.conditions.push(at(
        ConditionKind::Effector {
            joint: Effector::RightWrist,
            position: donor_wrist.to_array(),
        },
        tf,
    ));
    s
}

/// Jitter within ±0.5 s of frame `c`.
fn jitter_near(mo: &Motion, sk: &Skeleton, c: usize) -> f64 {
    let a = c.saturating_sub(10);
    let b = (c + 11).min(mo.frame_count());
    let body = encode_body_on_ground(&mo.slice(a..b), sk, Some(0.0)).0;
    jitter(&joints_of(&body), FEATURE_FPS).unwrap_or(0.0)
}

/// The `keys` suite: a pose of one take pinned into another, by rotations and by world
/// positions, and a wrist target.
fn suite_keys(m: &Models, rng: &mut ChaCha8Rng, sums: &mut Sums, paths: usize, steps: usize, seed: u64) -> Result<()> {
    // Pin a frame of one take (seed k + 1000) into the same scene with seed k,
    // as "Pin pose at playhead" does, once by its rotations and once by its
    // joints' world positions alone; a wrist target from that take too.
    let sk = Skeleton::rest();
    for i in 0..paths {
        let mut base = Scene::with_sampler(8.0, Sampler::Full, steps);
        base.seed = seed + 1000 + i as u64;
        base.conditions = vec![SceneCondition::text("a person walks forward and waves", 0.0, 8.0)];
        let cancel = AtomicBool::new(false);
        let donor = generate(&base, m, &mut |_, _| {}, &cancel)?;
        let key_secs = rng.random_range(2.0..6.0f32);
        let kf = (key_secs * FEATURE_FPS).round() as usize;
        let (rotations, root) = pose_of_frame(&donor.motion, kf);
        let positions = positions_of_frame(&donor.motion, &sk, kf);
        let donor_pose = frame_pose(&donor.motion, &sk, kf);
        let mut plain = base.clone();
        plain.seed = seed + i as u64;
        let tf = (kf + 40).min(plain.frames() - 1);
        let donor_wrist = frame_pose(&donor.motion, &sk, tf).positions[Effector::RightWrist.joint()];
        // The body stands where the donor stood then, so the wrist can reach.
        let donor_root = donor.motion.root_translation[tf];
        let donor_yaw = crate::body::rotation::yaw_of(donor.motion.local_rotations[tf * crate::body::JOINT_COUNT]);
        let keyed_with = |key: ConditionKind| keyed_scene(&plain, key, kf, tf, donor_root, donor_yaw, donor_wrist);
        let by_rotations = keyed_with(ConditionKind::Pose {
            rotations,
            root: Some(root),
            positions: vec![],
            file: None,
            frame_idx: 0,
            pin: PosePin::Rotations,
        });
        let by_positions = keyed_with(ConditionKind::Pose {
            rotations: vec![],
            root: None,
            positions,
            file: None,
            frame_idx: 0,
            pin: PosePin::Positions,
        });
        let g_plain = generate(&plain, m, &mut |_, _| {}, &cancel)?;
        // Jitter within ±0.5 s of the key (and of the target).
        let window_at = |mo: &Motion, c: usize| jitter_near(mo, &sk, c);
        let window = |mo: &Motion| window_at(mo, kf);
        let jp = window(&g_plain.motion);
        let jtp = window_at(&g_plain.motion, tf);
        let wrist_of = |mo: &Motion| frame_pose(mo, &sk, tf).positions[Effector::RightWrist.joint()];
        let mut row = serde_json::Map::new();
        row.insert("jitter_near_key_without".into(), json!(jp));
        row.insert(
            "effector_distance_unguided_m".into(),
            json!((wrist_of(&g_plain.motion) - donor_wrist).length() as f64),
        );
        let mut ik_only = by_positions.clone();
        ik_only.reach_guidance = false;
        for (name, scene) in [
            ("rotations", &by_rotations),
            ("positions", &by_positions),
            ("positions_ik_only", &ik_only),
        ] {
            let mut last = LastEstimate::default();
            let g = generate_observed(scene, m, &mut last, &cancel)?;
            let pose = frame_pose(&g.motion, &sk, kf);
            let joint_err: Vec<f64> = (0..crate::body::BODY_JOINT_COUNT)
                .map(|j| (pose.positions[j] - donor_pose.positions[j]).length() as f64)
                .collect();
            let rot_err: Vec<f64> = (0..crate::body::BODY_JOINT_COUNT)
                .map(|j| {
                    let (a, b) = (
                        g.motion.local_rotations[kf * crate::body::JOINT_COUNT + j],
                        donor.motion.local_rotations[kf * crate::body::JOINT_COUNT + j],
                    );
                    a.angle_between(b).to_degrees() as f64
                })
                .collect();
            // The sampled take before the final IK: what guidance brought it to.
            let Some(sampled) = last.motion else {
                bail!("keys: the sampler gave no estimate to measure");
            };
            let jk = window(&g.motion);
            let mut put = |k: &str, v: f64| {
                row.insert(format!("{name}_{k}"), json!(v));
            };
            put("key_joint_error_max_m", joint_err.iter().copied().fold(0.0, f64::max));
            put("key_joint_error_mean_m", mean(&joint_err));
            put(
                "key_rotation_error_max_deg",
                rot_err.iter().copied().fold(0.0, f64::max),
            );
            put("effector_error_m", (wrist_of(&g.motion) - donor_wrist).length() as f64);
            put(
                "effector_error_sampled_m",
                (wrist_of(&sampled) - donor_wrist).length() as f64,
            );
            put(
                "key_joint_error_sampled_max_m",
                (0..crate::body::BODY_JOINT_COUNT)
                    .map(|j| (frame_pose(&sampled, &sk, kf).positions[j] - donor_pose.positions[j]).length() as f64)
                    .fold(0.0, f64::max),
            );
            put("jitter_near_key", jk);
            put("jitter_ratio", jk / jp.max(1e-9));
            put("jitter_ratio_near_target", window_at(&g.motion, tf) / jtp.max(1e-9));
        }
        sums.rows.push(Value::Object(row));
    }
    Ok(())
}

/// The `speech` suite: speech alone, how far the root travels and how the feet hold.
fn suite_speech(m: &Models, audio: &Path, sums: &mut Sums, paths: usize, steps: usize, seed: u64) -> Result<()> {
    for i in 0..paths.min(4) {
        let mut s = Scene::with_sampler(12.0, Sampler::Full, steps);
        s.seed = seed + i as u64;
        s.conditions = vec![SceneCondition::speech(audio, 0.0, 0.0, 12.0)];
        let (g, cleaned) = generate_both(&s, m)?;
        let start = cleaned.root_translation[0].truncate();
        let travel = cleaned
            .root_translation
            .iter()
            .map(|p| (p.truncate() - start).length() as f64)
            .fold(0.0, f64::max);
        let sk = Skeleton::rest();
        let (skate_raw, jitter_raw) = feet_and_jitter(&g.motion, &sk);
        let (skate, jit) = feet_and_jitter(&cleaned, &sk);
        sums.rows.push(json!({
            "root_travel_m": travel,
            "foot_skating_raw": skate_raw, "foot_skating": skate, "jitter_raw": jitter_raw, "jitter": jit,
        }));
    }
    Ok(())
}

/// Runs the chosen suites; `paths` scenes per random suite.
pub fn eval_control(
    models: &Path,
    suites: &[String],
    paths: usize,
    steps: usize,
    seed: u64,
    audio: &Path,
) -> Result<Value> {
    let m = Models::load(models);
    let mut out = serde_json::Map::new();
    for suite in suites {
        if !SUITES.contains(&suite.as_str()) {
            bail!("--suites: unknown suite `{suite}`; choose from {}", SUITES.join(", "));
        }
        let mut sums = Sums::default();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let t0 = std::time::Instant::now();
        match suite.as_str() {
            "paths6" | "paths12" | "paths30" => {
                let secs: f32 = suite[5..].parse().unwrap_or(6.0);
                for i in 0..paths {
                    let pts = random_path(&mut rng, secs, [0.0, 0.0]);
                    let mut s = Scene::with_sampler(secs, Sampler::Full, steps);
                    s.seed = seed + i as u64;
                    s.conditions = vec![path_condition(pts.clone(), 0.0, secs)];
                    sums.rows.push(run_path_scene(&s, &m, 0, &pts, s.frames())?);
                }
            }
            "late" => {
                // "walk forward" over 0–10 s, a 4 s path from 5 s that starts 3–6 m away.
                for i in 0..paths {
                    let r = rng.random_range(3.0..6.0f32);
                    let a = rng.random_range(-3.1..3.1f32);
                    let pts = random_path(&mut rng, 4.0, [r * a.cos(), r * a.sin()]);
                    let mut s = Scene::with_sampler(10.0, Sampler::Full, steps);
                    s.seed = seed + i as u64;
                    s.conditions = vec![
                        SceneCondition::text("a person walks forward", 0.0, 10.0),
                        path_condition(pts.clone(), 5.0, 9.0),
                    ];
                    let frames = (4.0 * FEATURE_FPS) as usize;
                    sums.rows.push(run_path_scene(&s, &m, 100, &pts, frames)?);
                }
            }
            "loop" | "figure8" => {
                let secs = 12.0f32;
                let pts: Vec<[f32; 2]> = (0..=96)
                    .map(|k| {
                        let t = std::f32::consts::TAU * k as f32 / 96.0;
                        if suite == "loop" {
                            [2.5 * t.sin(), 2.5 * (t.cos() - 1.0)]
                        } else {
                            [2.2 * t.sin(), 1.4 * (2.0 * t).sin()]
                        }
                    })
                    .collect();
                for i in 0..paths.min(4) {
                    let mut s = Scene::with_sampler(secs, Sampler::Full, steps);
                    s.seed = seed + i as u64;
                    s.conditions = vec![path_condition(pts.clone(), 0.0, secs)];
                    sums.rows.push(run_path_scene(&s, &m, 0, &pts, s.frames())?);
                }
            }
            "waypoints" => suite_waypoints(&m, &mut rng, &mut sums, paths, steps, seed)?,
            "keys" => suite_keys(&m, &mut rng, &mut sums, paths, steps, seed)?,
            "speech" => suite_speech(&m, audio, &mut sums, paths, steps, seed)?,
            _ => {}
        }
        let keys: Vec<String> = sums
            .rows
            .first()
            .and_then(|r| r.as_object())
            .map(|o| o.keys().cloned().collect())
            .unwrap_or_else(|| PATH_KEYS.iter().map(|s| s.to_string()).collect());
        let key_refs: Vec<&str> = keys.iter().map(String::as_str).collect();
        out.insert(
            suite.clone(),
            json!({
                "scenes": sums.rows.len(),
                "secs": t0.elapsed().as_secs_f64(),
                "summary": summarise(&sums.rows, &key_refs),
                "rows": sums.rows,
            }),
        );
    }
    Ok(json!({ "eval": "control", "steps": steps, "seed": seed, "suites": out }))
}
