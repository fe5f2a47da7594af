//! The motion core on real clips cut from the shared data (see fixtures/README.md).

use std::path::{Path, PathBuf};

use moco::body::skeleton::SMPL24_JOINTS;
use moco::body::{Skeleton, JOINT_COUNT};
use moco::motion::features::{decode_body, encode_body, encode_details, FEATURE_FPS};
use moco::motion::{npz::load_beat2, retarget::load_bvh_motion, Motion};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn load(name: &str) -> Motion {
    let s = Skeleton::rest();
    let p = fixture(name);
    if name.ends_with(".npz") {
        load_beat2(&p, &s).unwrap()
    } else {
        load_bvh_motion(&p, &s).unwrap()
    }
}

const CLIPS: [&str; 4] = [
    "bandai_walk_normal.bvh",
    "bandai_bye_normal.bvh",
    "cmu_07_01_walk.bvh",
    "beat2_scott_3s.npz",
];

#[test]
fn decode_of_encode_reproduces_real_joint_positions_below_1mm() {
    let s = Skeleton::rest();
    for name in CLIPS {
        let m = load(name).resampled(FEATURE_FPS);
        assert!(m.frame_count() >= 40, "{name}");
        let (feats, placement) = encode_body(&m, &s);
        let back = decode_body(&feats, FEATURE_FPS, placement);
        let mut worst = 0.0f32;
        for (a, b) in m.poses(&s).iter().zip(back.poses(&s).iter()) {
            for &j in &SMPL24_JOINTS {
                worst = worst.max((a.positions[j] - b.positions[j]).length());
            }
        }
        assert!(worst < 1e-3, "{name}: worst joint error {worst} m");
    }
}

#[test]
fn beat2_details_survive_encoding() {
    let m = load("beat2_scott_3s.npz");
    assert!(m.has_details);
    let d = encode_details(&m);
    assert_eq!(d.len(), m.frame_count() * 286);
    // Real expressions are not all zero, and the fingers move.
    assert!(d[186..286].iter().any(|v| v.abs() > 0.05));
    let f0 = &d[0..180];
    let f_last = &d[(m.frame_count() - 1) * 286..(m.frame_count() - 1) * 286 + 180];
    assert!(f0.iter().zip(f_last).any(|(a, b)| (a - b).abs() > 0.01));
}

#[test]
fn mirroring_a_real_clip_twice_is_the_identity() {
    for name in CLIPS {
        let m = load(name);
        assert_eq!(m.mirrored().mirrored(), m, "{name}");
    }
}

/// Height above the floor of a foot's lowest joint (ankle or ball), per frame.
fn foot_heights(m: &Motion, s: &Skeleton, ankle: usize, ball: usize) -> Vec<(f32, f32)> {
    let poses = m.poses(s);
    let mut out = Vec::new();
    for w in poses.windows(2) {
        let h = w[1].positions[ankle].z.min(w[1].positions[ball].z) - Skeleton::FOOT_JOINT_HEIGHT;
        let speed = (w[1].positions[ball] - w[0].positions[ball]).truncate().length() * m.fps;
        out.push((h, speed));
    }
    out
}

#[test]
fn retargeted_feet_stay_on_the_ground_when_standing() {
    let s = Skeleton::rest();
    for name in ["bandai_walk_normal.bvh", "bandai_bye_normal.bvh", "cmu_07_01_walk.bvh"] {
        let m = load(name).resampled(FEATURE_FPS);
        let mut planted = 0;
        for (ankle, ball) in [(7, 10), (8, 11)] {
            for (h, speed) in foot_heights(&m, &s, ankle, ball) {
                // A planted foot: its ball barely moves over the floor.
                if speed < 0.15 {
                    planted += 1;
                    assert!(h.abs() < 0.03, "{name}: planted foot {h:.3} m off the ground");
                }
            }
        }
        assert!(
            planted > m.frame_count() / 4,
            "{name}: only {planted} planted foot-frames"
        );
    }
}

#[test]
fn retargeted_walks_move_forward_at_walking_speed_and_waves_stay() {
    let s = Skeleton::rest();
    for (name, lo, hi) in [
        ("bandai_walk_normal.bvh", 0.6, 2.0),
        ("cmu_07_01_walk.bvh", 0.6, 2.0),
        ("bandai_bye_normal.bvh", 0.0, 0.15),
    ] {
        let m = load(name);
        let t = &m.root_translation;
        let speed = (t[t.len() - 1] - t[0]).truncate().length() / m.duration_secs();
        assert!(speed >= lo && speed <= hi, "{name}: {speed} m/s");
        // Upright: head above pelvis above knees on every frame.
        for p in m.poses(&s) {
            assert!(
                p.positions[15].z > p.positions[0].z + 0.3 && p.positions[0].z > p.positions[4].z + 0.2,
                "{name}"
            );
        }
        // The walk faces where it goes: pelvis forward (−Y at rest) along the path.
        if lo > 0.0 {
            let fwd = m.poses(&s)[m.frame_count() / 2].rotations[0] * glam::Vec3::NEG_Y;
            let dir = (t[t.len() - 1] - t[0]).truncate().normalize();
            assert!(
                fwd.truncate().normalize().dot(dir) > 0.8,
                "{name}: not facing the walking direction"
            );
        }
    }
}

#[test]
fn bye_raises_the_right_hand_to_the_shoulder_and_leaves_the_left_down() {
    let s = Skeleton::rest();
    let m = load("bandai_bye_normal.bvh");
    let poses = m.poses(&s);
    let rise = |wrist: usize, shoulder: usize| {
        poses
            .iter()
            .map(|p| p.positions[wrist].z - p.positions[shoulder].z)
            .fold(f32::MIN, f32::max)
    };
    let (right, left) = (rise(21, 17), rise(20, 16));
    assert!(right > -0.15, "right wrist stays {right} m below the shoulder");
    assert!(left < -0.35, "left wrist rises to {left} m of the shoulder");
    assert_eq!(m.local_rotations.len(), m.frame_count() * JOINT_COUNT);
}

#[test]
fn malformed_files_give_clear_errors_naming_file_and_line() {
    let s = Skeleton::rest();
    let cases = [
        (
            "bad/truncated.bvh",
            vec!["truncated.bvh:146:", "ends in the middle of frame 11", "truncated?"],
        ),
        (
            "bad/wrong_channel_count.bvh",
            vec!["wrong_channel_count.bvh:137:", "131 values", "132 channels"],
        ),
        ("bad/nan.bvh", vec!["nan.bvh:137:", "non-finite"]),
        (
            "bad/unknown_joints.bvh",
            vec!["unknown_joints.bvh", "no joint found for pelvis/hips"],
        ),
        ("bad/truncated.npz", vec!["truncated.npz", "not an .npz"]),
        ("bad/not_an_npz.npz", vec!["not_an_npz.npz", "not an .npz"]),
        (
            "bad/nan_poses.npz",
            vec!["nan_poses.npz", "frame 3, joint 1 is not finite"],
        ),
        (
            "bad/wrong_shape.npz",
            vec!["wrong_shape.npz", "[90, 63]", "expected [frames, 165]"],
        ),
    ];
    for (name, want) in cases {
        let p = fixture(name);
        let e = if name.ends_with(".npz") {
            load_beat2(&p, &s).unwrap_err()
        } else {
            load_bvh_motion(&p, &s).unwrap_err()
        };
        let e = e.to_string();
        for w in want {
            assert!(e.contains(w), "{name}: `{e}` lacks `{w}`");
        }
    }
}
