//! The vocabulary benchmark's kinematic tests on real capture, and the CMU dataset build
//! (captions, split, damaged files) on a small archive of real cuts.

use std::io::Write;
use std::path::Path;

use moco::eval::vocabulary::{check_real, judge, prompts, real_checks, Test};

const FIXTURES: &str = "tests/fixtures/cmu_vocab";

#[test]
fn every_kinematic_test_passes_on_its_real_trial_and_fails_on_the_other() {
    let report = check_real(Path::new(FIXTURES)).unwrap();
    let rows = report["checks"].as_array().unwrap();
    let failing: Vec<String> = rows
        .iter()
        .filter(|r| !r["holds"].as_bool().unwrap_or(false))
        .map(|r| r.to_string())
        .collect();
    assert!(
        failing.is_empty(),
        "tests that do not hold on real capture: {failing:#?}"
    );
    assert_eq!(rows.len(), real_checks().len());
}

#[test]
fn the_benchmark_has_forty_prompts_and_each_test_is_checked_on_real_capture() {
    let ps = prompts();
    assert!(ps.len() >= 40, "{} prompts", ps.len());
    let checked: Vec<&str> = real_checks().iter().map(|c| c.action).collect();
    for p in &ps {
        assert!(
            checked.contains(&p.action),
            "prompt {:?}: no real check of `{}`",
            p.prompt,
            p.action
        );
    }
    // The verbs the issue names are all there.
    for verb in [
        "sit",
        "stand_up",
        "squat",
        "kneel",
        "lie_down",
        "get_up",
        "crawl",
        "jump",
        "hop",
        "jumping_jacks",
        "kick",
        "punch",
        "throw",
        "pick_up",
        "push",
        "climb",
        "step_over",
        "balance",
        "fall",
        "turn_around",
        "sidestep_left",
        "walk_back",
        "dance",
        "stretch",
    ] {
        assert!(ps.iter().any(|p| p.action == verb), "no prompt for {verb}");
    }
}

#[test]
fn broken_takes_fail_their_test_without_a_panic() {
    let nan = vec![[glam::Vec3::splat(f32::NAN); 24]; 40];
    assert!(!judge(Test::Kneel, nan).pass);
    assert!(!judge(Test::Crawl, vec![[glam::Vec3::ZERO; 24]; 3]).pass);
    assert!(!judge(Test::Speed { min_mps: 1.0 }, Vec::new()).pass);
}

/// A `.tar.xz` of `cmu_bvh24/SS/ID.bvh` entries.
fn write_archive(path: &Path, files: &[(&str, Vec<u8>)]) {
    let f = std::fs::File::create(path).unwrap();
    let mut tar = tar::Builder::new(xz2::write::XzEncoder::new(f, 6));
    for (name, data) in files {
        let mut h = tar::Header::new_gnu();
        h.set_size(data.len() as u64);
        h.set_mode(0o644);
        h.set_cksum();
        tar.append_data(&mut h, name, data.as_slice()).unwrap();
    }
    tar.into_inner().unwrap().finish().unwrap().flush().unwrap();
}

#[test]
fn the_cmu_build_captions_each_segment_and_names_damaged_files() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let cmu = data.join("text_motion/cmu");
    std::fs::create_dir_all(&cmu).unwrap();
    let read = |f: &str| std::fs::read(Path::new(FIXTURES).join(f)).unwrap();
    let sit = read("143_18_0_80.bvh");
    // 8 s of crawling then 8 s of jumping in one trial, with a label listing both in order.
    let crawl = read("111_03_0_80.bvh");
    let jumps = read("49_02_0_80.bvh");
    let mut two = String::from_utf8(crawl).unwrap();
    let jump_frames: Vec<&str> = std::str::from_utf8(&jumps)
        .unwrap()
        .lines()
        .skip_while(|l| !l.starts_with("Frame Time"))
        .skip(2)
        .collect();
    let n_crawl = two.lines().skip_while(|l| !l.starts_with("Frame Time")).skip(1).count();
    two = two.replace(
        &format!("Frames: {n_crawl}"),
        &format!("Frames: {}", n_crawl + jump_frames.len()),
    );
    for l in &jump_frames {
        two.push_str(l);
        two.push('\n');
    }
    write_archive(
        &cmu.join("cmu_bvh24.tar.xz"),
        &[
            ("cmu_bvh24/143/143_18.bvh", sit),
            ("cmu_bvh24/13/13_29.bvh", two.into_bytes()),
            (
                "cmu_bvh24/13/13_30.bvh",
                b"HIERARCHY\nROOT hip\n{ OFFSET 0 0 0\n".to_vec(),
            ),
            ("cmu_bvh24/13/13_31.bvh", read("07_01_0_0.bvh")),
        ],
    );
    let index = serde_json::json!({
        "143_18": {"bvh": "cmu_bvh24/143/143_18.bvh", "bvh_fps": 12.0, "cmu_description": "Sit Down And Get Up",
                   "kitml": [{"annotations": [{"text": "A person sits back in a chair, stands up, sits back again and stands up again."}]}]},
        "13_29": {"bvh": "cmu_bvh24/13/13_29.bvh", "bvh_fps": 24.0, "cmu_description": "crawl, jump up and down"},
        "13_30": {"bvh": "cmu_bvh24/13/13_30.bvh", "bvh_fps": 24.0, "cmu_description": "walk"},
        "13_31": {"bvh": "cmu_bvh24/13/13_31.bvh", "bvh_fps": 24.0, "cmu_description": "Unknown"},
    });
    std::fs::write(cmu.join("cmu_text_annotations.json"), index.to_string()).unwrap();
    let args = moco::dataset::BuildArgs {
        data: data.clone(),
        cache: Some(dir.path().join("cache")),
        out: Some(dir.path().join("shards")),
        window_frames: 120,
        stride_frames: 40,
        min_frames: 20,
        // Everything held out would leave no training frames for the stats.
        val_fraction: 0.0,
        no_mirror: true,
        limit: None,
        speech: None,
        hold_out: Vec::new(),
    };
    let summary = moco::dataset::build(&args).unwrap();
    assert_eq!(summary.cmu_trials_by_text.get("kitml"), Some(&1), "{summary:?}");
    assert_eq!(
        summary.cmu_trials_by_text.get("label_segmented"),
        Some(&1),
        "{summary:?}"
    );
    assert_eq!(summary.cmu_trials_by_text.get("no_text"), Some(&1), "{summary:?}");
    assert_eq!(
        summary.cmu_trials_by_text.get("damaged_or_skipped"),
        Some(&1),
        "{summary:?}"
    );
    assert!(
        summary.skipped.iter().any(|s| s.contains("13_30.bvh")),
        "{:?}",
        summary.skipped
    );
    let shard = moco::motion::dataset::Shard::load(&dir.path().join("shards/cmu-train.safetensors")).unwrap();
    let caps = |name: &str| shard.clips.iter().find(|c| c.name == name).map(|c| c.captions.clone());
    assert_eq!(caps("13_29@0").unwrap()[0], "a person crawls");
    assert_eq!(caps("13_29@1").unwrap()[0], "a person jumps up and down");
    assert!(caps("143_18").unwrap()[0].starts_with("A person sits back in a chair"));
    // The cut between the crawl and the jumps lands where they meet, at 8 s.
    let seg0 = shard.clips.iter().find(|c| c.name == "13_29@0").unwrap();
    let secs = seg0.frames as f32 / 20.0;
    let all: Vec<(String, usize)> = shard.clips.iter().map(|c| (c.name.clone(), c.frames)).collect();
    assert!(
        (7.0..=9.0).contains(&secs),
        "crawling segment {secs} s of the 8 s: {all:?}"
    );
}

/// `moco eval vocabulary --library-only` on the shipped library: the sidestep's draw
/// weighs real sidestep captures, at least one of whose windows passes the test by
/// itself, and each seed's drawn window is judged.
#[test]
fn the_library_alone_is_judged_capture_by_capture() {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let list: Vec<_> = prompts()
        .into_iter()
        .filter(|p| p.prompt == "sidesteps to the left")
        .collect();
    assert_eq!(list.len(), 1);
    let report = moco::eval::vocabulary::eval_library_only(&models, 2, &list, None).unwrap();
    assert_eq!(report["prompts"], 1);
    let row = &report["results"][0];
    let cands = row["candidates"].as_array().unwrap();
    assert!(cands.len() >= 2, "{} candidates", cands.len());
    assert!(
        cands
            .iter()
            .all(|c| c["caption"].as_str().unwrap().to_lowercase().contains("step")),
        "a candidate is not a step: {cands:#?}"
    );
    assert!(
        cands.iter().any(|c| c["window_passes"] == true),
        "no sidestep window passes"
    );
    assert_eq!(row["drawn"].as_array().unwrap().len(), 2);
    assert!(row["some_window_passes"] == true);
}
