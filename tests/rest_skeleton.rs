//! Our rest skeleton is the CC0 MakeHuman/MPFB2 game-engine rig that scripts/setup
//! fetches into assets/anny, T-posed (see scripts/gen_rest_skeleton.py).

use std::path::Path;

use glam::Vec3;
use moco::body::skeleton::joint_index;
use moco::body::Skeleton;

fn rig() -> serde_json::Value {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/anny/rigs/standard/rig.game_engine.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}; run scripts/setup", p.display()));
    serde_json::from_str(&text).unwrap()
}

fn head(rig: &serde_json::Value, bone: &str) -> Vec3 {
    let v = &rig[bone]["head"]["default_position"];
    Vec3::new(
        v[0].as_f64().unwrap() as f32,
        v[1].as_f64().unwrap() as f32,
        v[2].as_f64().unwrap() as f32,
    )
}

#[test]
fn rest_skeleton_matches_the_makehuman_rig() {
    let rig = rig();
    let rest = Skeleton::rest().rest_positions();
    let pelvis = head(&rig, "pelvis");
    // Legs, spine, neck, head, collars and shoulders sit where the rig has them.
    let same = [
        ("left_hip", "thigh_l"),
        ("right_knee", "calf_r"),
        ("left_ankle", "foot_l"),
        ("right_foot", "ball_r"),
        ("spine1", "spine_01"),
        ("spine3", "spine_03"),
        ("neck", "neck_01"),
        ("head", "head"),
        ("left_collar", "clavicle_l"),
        ("right_shoulder", "upperarm_r"),
    ];
    for (ours, bone) in same {
        let j = joint_index(ours).unwrap();
        let d = (rest[j] - (head(&rig, bone) - pelvis)).length();
        assert!(d < 2e-3, "{ours} is {d} m from {bone}");
    }
    // Arms are straightened into a T-pose with the rig's bone lengths.
    for (s, side) in [("l", "left"), ("r", "right")] {
        let len = |a: &str, b: &str| (head(&rig, &format!("{b}_{s}")) - head(&rig, &format!("{a}_{s}"))).length();
        let ours = |a: &str, b: &str| {
            (rest[joint_index(&format!("{side}_{b}")).unwrap()] - rest[joint_index(&format!("{side}_{a}")).unwrap()])
                .length()
        };
        assert!((len("upperarm", "lowerarm") - ours("shoulder", "elbow")).abs() < 2e-3);
        assert!((len("lowerarm", "hand") - ours("elbow", "wrist")).abs() < 2e-3);
        // The hand is turned rigidly: finger joints keep their distance to the wrist.
        for f in ["index_03", "pinky_01", "thumb_02"] {
            let finger = f.replace("_0", "");
            assert!((len("hand", f) - ours("wrist", &finger)).abs() < 2e-3, "{side} {f}");
        }
    }
}
