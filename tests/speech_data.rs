//! Real speech + gesture capture: the gesture measures proven on ZEGGS (own audio above
//! shifted and other takes' audio), and `moco dataset build --speech` on ZEGGS and
//! BEAT2 folders with damaged pairs beside them.
//!
//! ZEGGS is CC BY-NC-ND: nothing of it is committed; these tests read
//! `../shared/data/speech_motion/zeggs` directly and make any damaged copies in a
//! temporary folder.

use std::path::{Path, PathBuf};

use moco::motion::dataset::Shard;

fn shared(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data").join(rel)
}

fn interval(v: &serde_json::Value) -> (f64, f64, f64) {
    let f = |k: &str| v[k].as_f64().unwrap();
    (f("value"), f("lo"), f("hi"))
}

#[test]
fn on_real_zeggs_takes_own_audio_beats_shifted_and_other_take_audio() {
    let out = moco::eval::gesture::eval_gesture_sync(&[shared("speech_motion/zeggs")], 10.0, 8, 400).unwrap();
    assert_eq!(out["takes"].as_array().unwrap().len(), 3, "{}", out["skipped"]);
    let pooled = &out["pooled"]["scores"];
    for key in ["bc", "arm_r"] {
        for diff in ["own_minus_shifted", "own_minus_other_take"] {
            let (v, lo, hi) = interval(&pooled[key][diff]);
            assert!(lo > 0.0, "{key} {diff}: {v:.3} [{lo:.3}, {hi:.3}] does not exclude 0");
        }
    }
    // The sync the data README measured (r 0.49-0.59 at 2 Hz over whole takes) shows
    // in 10 s windows too, and the shifted null stays near 0.
    let (own, _, _) = interval(&pooled["arm_r"]["own"]);
    let (shifted, _, _) = interval(&pooled["arm_r"]["shifted"]);
    assert!(
        own > 0.3 && shifted.abs() < 0.1,
        "arm r own {own:.3}, shifted {shifted:.3}"
    );
}

/// A BVH that names no joint we know.
const UNKNOWN_SKELETON_BVH: &str = "HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n JOINT B\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Zrotation Yrotation Xrotation\n  End Site\n  {\n   OFFSET 0 10 0\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.033333\n0 0 0 0 0 0 0 0 0\n0 0 0 0 0 0 0 0 0\n";

#[test]
fn dataset_build_speech_reads_zeggs_and_beat2_and_skips_bad_pairs_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("takes");
    std::fs::create_dir_all(&data).unwrap();
    let link = |src: &str, dst: &str| std::os::unix::fs::symlink(shared(src), data.join(dst)).unwrap();
    // Good pairs: ZEGGS 9-joint npy and 75-joint BVH, BEAT2 npz.
    link("speech_motion/zeggs/001_Neutral_0_x_1_0.npy", "001_Neutral_0_x_1_0.npy");
    link("speech_motion/zeggs/001_Neutral_0_x_1_0.wav", "001_Neutral_0_x_1_0.wav");
    link("speech_motion/zeggs/067_Speech_2_x_1_0.bvh", "067_Speech_2_x_1_0.bvh");
    link("speech_motion/zeggs/067_Speech_2_x_1_0.wav", "067_Speech_2_x_1_0.wav");
    link("beat2/2_scott_0_1_1.npz", "2_scott_0_1_1.npz");
    link("beat2/2_scott_0_1_1.wav", "2_scott_0_1_1.wav");
    // Damaged: 130 s of motion with 69 s of another take's audio; the BVH claiming
    // twice its frame rate (its motion then lasts half its audio); a skeleton we cannot
    // read; a motion with no audio.
    link("speech_motion/zeggs/003_Neutral_2_x_1_0.npy", "short_audio.npy");
    link("speech_motion/zeggs/067_Speech_2_x_1_0.wav", "short_audio.wav");
    let bvh = std::fs::read_to_string(shared("speech_motion/zeggs/067_Speech_2_x_1_0.bvh")).unwrap();
    let frame_time = bvh.lines().find(|l| l.starts_with("Frame Time")).unwrap().to_string();
    let fast = bvh.replacen(&frame_time, "Frame Time: 0.0166667", 1);
    std::fs::write(data.join("wrong_fps.bvh"), fast).unwrap();
    link("speech_motion/zeggs/067_Speech_2_x_1_0.wav", "wrong_fps.wav");
    std::fs::write(data.join("unknown.bvh"), UNKNOWN_SKELETON_BVH).unwrap();
    link("speech_motion/zeggs/067_Speech_2_x_1_0.wav", "unknown.wav");
    link("speech_motion/zeggs/003_Neutral_2_x_1_0.npy", "silent.npy");

    let out = dir.path().join("shards");
    let args = moco::dataset::BuildArgs {
        data: shared(""),
        cache: Some(dir.path().join("cache")),
        out: Some(out.clone()),
        window_frames: 120,
        stride_frames: 40,
        min_frames: 20,
        val_fraction: 0.1,
        no_mirror: true,
        limit: None,
        speech: Some(data.clone()),
        hold_out: vec!["067_Speech_2_x_1_0".into()],
    };
    let summary = moco::dataset::build(&args).unwrap();
    let skipped = summary.skipped.join("\n");
    for (name, why) in [
        ("short_audio.npy", "shorter than the motion"),
        ("wrong_fps.bvh", "runs far past"),
        ("unknown.bvh", "unknown.bvh"),
        ("silent.npy", "no speech beside it"),
    ] {
        assert!(
            summary.skipped.iter().any(|s| s.contains(name) && s.contains(why)),
            "{name} ({why}) not named in:\n{skipped}"
        );
    }
    assert_eq!(summary.skipped.len(), 4, "{skipped}");
    assert_eq!(
        summary.clips_per_source["speech"], 5,
        "two takes split in two, one held out"
    );

    let train = Shard::load(&out.join("speech-train.safetensors")).unwrap();
    let test = Shard::load(&out.join("speech-test.safetensors")).unwrap();
    assert!(test.clips.iter().all(|c| c.name.starts_with("067_Speech_2_x_1_0")));
    assert!(train.audio.is_some() && train.clips.len() == 2);
    let upper = moco::motion::upper_npy::upper_body_dims();
    for c in &train.clips {
        // The 9-joint capture trains its spine and arms only; the full-body BEAT2 take all dims.
        let expect = c.name.starts_with("001_").then(|| upper.clone());
        assert_eq!(c.body_dims, expect, "{}", c.name);
    }
    // The shards carry the shipped speech model's normalisation, so what is trained on
    // them composes with the shipped text and trajectory models.
    let stats = moco::motion::stats::FeatureStats::load(&out.join("stats.safetensors"), "body_", 205).unwrap();
    let shipped = moco::motion::stats::FeatureStats::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("models/s2g/stats.safetensors"),
        "",
        205,
    )
    .unwrap();
    assert_eq!(stats.mean, shipped.mean);
}
