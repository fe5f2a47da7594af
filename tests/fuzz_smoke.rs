//! A short fuzz run of every reader of user files (fuzz/harness.rs; the long runs and
//! their figures are in docs/fuzz.md): 2,000 mutants of the committed corpus each (the rig
//! also mutated through its glTF structure, `rig_mutate`), with
//! no panic, broken invariant, allocation over 1 GiB or input over a second. Also that
//! the harness finds what it is meant to find, and mutates deterministically.

#[path = "../fuzz/harness.rs"]
mod harness;

use std::path::PathBuf;

#[global_allocator]
static ALLOC: harness::CountingAlloc = harness::CountingAlloc;

const EXECS: u64 = 2_000;

fn smoke(name: &str) {
    harness::quiet_panics();
    let t = harness::target(name).unwrap();
    let corpus = harness::repo().join("fuzz/corpus").join(name);
    let seeds = harness::load_corpus(&corpus);
    assert!(!seeds.is_empty(), "{}: no corpus", corpus.display());
    let crashes = tempfile::tempdir().unwrap();
    let cx = harness::Ctx::new();
    let report = harness::run(
        &t,
        &cx,
        &harness::Config {
            execs: EXECS,
            seed: 7,
            corpus,
            crashes: crashes.path().to_path_buf(),
            grow: false,
            current: None,
            verbose: false,
        },
    );
    assert_eq!(report.execs, EXECS);
    assert!(report.findings.is_empty(), "{name}: {:#?}", report.findings);
    // The corpus reaches past the first check: more than one kind of result.
    assert!(report.classes > 1, "{name}: every input failed the same way");
}

#[test]
fn bvh_reader_survives_mutants() {
    smoke("bvh");
}

#[test]
fn npz_reader_survives_mutants() {
    smoke("npz");
}

#[test]
fn npy_reader_survives_mutants() {
    smoke("npy");
}

#[test]
fn audio_reader_survives_mutants() {
    smoke("audio");
}

#[test]
fn scene_reader_survives_mutants() {
    smoke("scene");
}

#[test]
fn project_reader_survives_mutants() {
    smoke("project");
}

#[test]
fn rig_reader_survives_mutants() {
    smoke("rig");
}

#[test]
fn bone_map_reader_survives_mutants() {
    smoke("bone_map");
}

#[test]
fn rigs_mutated_through_their_gltf_structure_load_or_are_refused_and_export_clean_glbs() {
    smoke("rig_mutate");
}

#[test]
fn every_seed_of_the_corpus_is_read_by_its_reader() {
    // The valid seeds load: a corpus of files every reader refuses would fuzz only
    // the first check.
    harness::quiet_panics();
    let cx = harness::Ctx::new();
    for t in harness::targets() {
        let dir = harness::repo().join("fuzz/corpus").join(t.name);
        let mut ok = 0;
        for (p, bytes) in harness::load_corpus(&dir) {
            let (result, finding, _, _) = harness::exec(&t, &cx, &bytes);
            assert!(finding.is_none(), "{}: {finding:?}", p.display());
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if name.starts_with("seed-") {
                assert!(result.is_ok(), "{}: {result:?}", p.display());
                ok += 1;
            }
        }
        assert!(ok > 0, "{}: no seed loads", t.name);
    }
}

/// A reader with a planted bug: panics on `BUG`, allocates 2 GiB on `BIG`.
fn planted(_: &harness::Ctx, data: &[u8]) -> Result<(), String> {
    let text = String::from_utf8_lossy(data);
    if text.contains("BUG") {
        panic!("planted");
    }
    if text.contains("BIG") {
        let v: Vec<u8> = Vec::with_capacity(2 << 30);
        return Err(format!("{}", v.capacity()));
    }
    Err(format!("refused `{text}`"))
}

#[test]
fn the_harness_finds_planted_panics_and_oversized_allocations() {
    harness::quiet_panics();
    let dir = tempfile::tempdir().unwrap();
    let corpus = dir.path().join("corpus");
    std::fs::create_dir(&corpus).unwrap();
    // One mutation away from each bug.
    std::fs::write(corpus.join("a"), b"BUf").unwrap();
    std::fs::write(corpus.join("b"), b"BIf").unwrap();
    let t = harness::Target {
        name: "planted",
        ext: "txt",
        text: true,
        dict: &["BUG", "BIG"],
        run: planted,
        structured: None,
    };
    let crashes: PathBuf = dir.path().join("crashes");
    let report = harness::run(
        &t,
        &harness::Ctx::new(),
        &harness::Config {
            execs: 5_000,
            seed: 1,
            corpus,
            crashes: crashes.clone(),
            grow: false,
            current: None,
            verbose: false,
        },
    );
    let kinds: Vec<&str> = report.findings.iter().map(|f| f.kind).collect();
    assert!(kinds.contains(&"panic"), "{:?}", report.findings);
    assert!(kinds.contains(&"oversize"), "{:?}", report.findings);
    for f in &report.findings {
        let saved = std::fs::read(f.file.as_ref().unwrap()).unwrap();
        let (_, again, _, _) = harness::exec(&t, &harness::Ctx::new(), &saved);
        assert_eq!(again.map(|g| g.kind), Some(f.kind), "{f:?} does not reproduce");
    }
}

#[test]
fn mutants_are_the_same_for_the_same_seed() {
    let t = harness::target("bvh").unwrap();
    let base = b"HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n}\nMOTION\nFrames: 1\nFrame Time: 0.033\n0 0 0\n";
    let run = |seed| {
        let mut rng = harness::Rng::new(seed);
        (0..200)
            .map(|_| harness::mutate(base, base, &t, &mut rng))
            .collect::<Vec<_>>()
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
    // The rig mutator too, and its mutants are GLBs.
    let t = harness::target("rig_mutate").unwrap();
    let seed = std::fs::read(harness::repo().join("fuzz/corpus/rig_mutate/seed-robot_skeleton.glb")).unwrap();
    let run = |seed_n| {
        let mut rng = harness::Rng::new(seed_n);
        (0..50)
            .map(|_| harness::mutate(&seed, &seed, &t, &mut rng))
            .collect::<Vec<_>>()
    };
    let a = run(3);
    assert_eq!(a, run(3));
    assert_ne!(a, run(4));
    assert!(a.iter().all(|m| m.starts_with(b"glTF") && m != &seed));
}
