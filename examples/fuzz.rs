//! Fuzzes the readers of user files (see fuzz/harness.rs and docs/fuzz.md):
//!
//!     cargo run --release --example fuzz -- TARGET|all [--execs N] [--seed S] [--grow]
//!     cargo run --release --example fuzz -- TARGET --replay FILE...
//!
//! Targets: bvh, npz, npy, audio, scene, project, rig, bone_map. The corpus is
//! fuzz/corpus/TARGET/, failing inputs go to fuzz/crashes/TARGET/. Each target runs in a
//! child process, so an input that aborts the process (out of memory, stack overflow)
//! or never returns is still kept. Prints one JSON line per target; exits 1 when
//! anything failed.

#[path = "../fuzz/harness.rs"]
mod harness;

use std::path::PathBuf;
use std::process::ExitCode;

#[global_allocator]
static ALLOC: harness::CountingAlloc = harness::CountingAlloc;

struct Args {
    targets: Vec<String>,
    execs: u64,
    seed: u64,
    grow: bool,
    child: bool,
    replay: Vec<PathBuf>,
    make_seeds: bool,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        targets: Vec::new(),
        execs: 100_000,
        seed: 1,
        grow: false,
        child: false,
        replay: Vec::new(),
        make_seeds: false,
    };
    let mut it = std::env::args().skip(1);
    let number = |flag: &str, v: Option<String>| -> Result<u64, String> {
        v.and_then(|v| v.replace('_', "").parse().ok())
            .ok_or_else(|| format!("{flag} needs a whole number"))
    };
    while let Some(arg) = it.next() {
        match arg.as_str() {
            "--execs" => a.execs = number("--execs", it.next())?,
            "--seed" => a.seed = number("--seed", it.next())?,
            "--grow" => a.grow = true,
            "--child" => a.child = true,
            "--make-seeds" => a.make_seeds = true,
            "--replay" => a.replay.extend(it.by_ref().map(PathBuf::from)),
            "all" => a.targets.extend(harness::targets().iter().map(|t| t.name.to_string())),
            t if harness::target(t).is_some() => a.targets.push(t.to_string()),
            other => {
                let names: Vec<&str> = harness::targets().iter().map(|t| t.name).collect();
                return Err(format!(
                    "unknown argument `{other}`; targets: {}, all",
                    names.join(", ")
                ));
            }
        }
    }
    if a.targets.is_empty() && !a.make_seeds {
        return Err("give a target (or all)".into());
    }
    Ok(a)
}

fn dirs(target: &str) -> (PathBuf, PathBuf, PathBuf) {
    let root = harness::repo().join("fuzz");
    (
        root.join("corpus").join(target),
        root.join("crashes").join(target),
        root.join("crashes").join(target).join(".current"),
    )
}

fn replay(t: &harness::Target, files: &[PathBuf]) -> ExitCode {
    harness::quiet_panics();
    if std::env::var_os("FUZZ_TRACE").is_some() {
        harness::TRACE_OVERSIZE.store(true, std::sync::atomic::Ordering::Relaxed);
    }
    let cx = harness::Ctx::new();
    let mut failed = false;
    for f in files {
        let Ok(bytes) = std::fs::read(f) else {
            eprintln!("{}: cannot read", f.display());
            failed = true;
            continue;
        };
        let (result, finding, elapsed, biggest) = harness::exec(t, &cx, &bytes);
        match finding {
            Some(x) => {
                failed = true;
                println!("{}: {} {}", f.display(), x.kind, x.message);
            }
            None => println!(
                "{}: {:?} in {:.3} s, largest allocation {biggest} bytes",
                f.display(),
                result,
                elapsed.as_secs_f64()
            ),
        }
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

fn child(args: &Args) -> ExitCode {
    harness::quiet_panics();
    let cx = harness::Ctx::new();
    let mut failed = false;
    for name in &args.targets {
        let Some(t) = harness::target(name) else { continue };
        let (corpus, crashes, current) = dirs(name);
        let report = harness::run(
            &t,
            &cx,
            &harness::Config {
                execs: args.execs,
                seed: args.seed,
                corpus,
                crashes,
                grow: args.grow,
                current: Some(current),
                verbose: true,
            },
        );
        for f in &report.findings {
            eprintln!("fuzz {name}: {} {} -> {:?}", f.kind, f.message, f.file);
        }
        failed |= !report.findings.is_empty();
        println!("{}", report.json());
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

/// Runs each target in a child; keeps the input a dead child left behind.
fn supervise(args: &Args) -> ExitCode {
    let Ok(exe) = std::env::current_exe() else {
        eprintln!("fuzz: cannot find this program to run it as a child");
        return ExitCode::FAILURE;
    };
    let mut failed = false;
    for name in &args.targets {
        let mut cmd = std::process::Command::new(&exe);
        cmd.arg(name)
            .arg("--child")
            .args(["--execs", &args.execs.to_string(), "--seed", &args.seed.to_string()]);
        if args.grow {
            cmd.arg("--grow");
        }
        let status = match cmd.status() {
            Ok(s) => s,
            Err(e) => {
                eprintln!("fuzz {name}: cannot start: {e}");
                return ExitCode::FAILURE;
            }
        };
        match status.code() {
            Some(0) => {}
            Some(1) => failed = true,
            _ => {
                failed = true;
                let (_, crashes, current) = dirs(name);
                let kept = std::fs::read(&current).ok().and_then(|b| {
                    let n = u64::from_le_bytes(b.get(..8)?.try_into().ok()?) as usize;
                    b.get(8..8 + n).map(<[u8]>::to_vec)
                });
                let _ = std::fs::remove_file(&current);
                let ext = harness::target(name).map(|t| t.ext).unwrap_or("bin");
                match kept {
                    Some(input) => {
                        let p = crashes.join(format!("abort-{:016x}.{ext}", harness::hash(&input)));
                        let _ = std::fs::write(&p, &input);
                        eprintln!("fuzz {name}: the child died ({status}); its input: {}", p.display());
                    }
                    None => eprintln!("fuzz {name}: the child died ({status}) before running an input"),
                }
                println!("{{\"target\": \"{name}\", \"died\": \"{status}\"}}");
            }
        }
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("fuzz: {e}");
            return ExitCode::from(2);
        }
    };
    if args.make_seeds {
        return match make_seeds() {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("fuzz: {e}");
                ExitCode::FAILURE
            }
        };
    }
    if !args.replay.is_empty() {
        let Some(t) = harness::target(&args.targets[0]) else {
            return ExitCode::from(2);
        };
        return replay(&t, &args.replay);
    }
    if args.child {
        child(&args)
    } else {
        supervise(&args)
    }
}

/// Writes the seeds of the scene, project and bone-map targets through the program's own
/// types (the binary formats' seeds come from scripts/make_fuzz_corpus.py): the shipped
/// example scenes with their files pointed at small fixtures, each as a project, the
/// fixture rig's automatic bone map, and the small bad fixtures of each kind.
fn make_seeds() -> Result<(), String> {
    use moco::export::rig::{BoneMap, Rig};
    let root = harness::repo();
    let corpus = root.join("fuzz/corpus");
    let write = |target: &str, name: &str, bytes: &[u8]| -> Result<(), String> {
        let dir = corpus.join(target);
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        std::fs::write(dir.join(name), bytes).map_err(|e| format!("{name}: {e}"))
    };
    let mut scenes: Vec<PathBuf> = vec![root.join("assets/demo.scene.json")];
    for dir in ["docs/scenes", "docs/scenes/prompts"] {
        let mut found: Vec<PathBuf> = std::fs::read_dir(root.join(dir))
            .map_err(|e| format!("{dir}: {e}"))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.to_string_lossy().ends_with(".scene.json"))
            .collect();
        found.sort();
        scenes.extend(found);
    }
    for p in &scenes {
        let text = std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
        let mut v: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))?;
        if let Some(conds) = v.get_mut("conditions").and_then(|c| c.as_array_mut()) {
            for c in conds {
                let Some(f) = c.get("file").and_then(|f| f.as_str()).map(str::to_string) else {
                    continue;
                };
                // Relative to fuzz/corpus/scene/: a fixture that exists, a BVH that is small.
                let small = if f.ends_with(".bvh") {
                    "../bvh/seed-bandai_bye_1f.bvh"
                } else {
                    "../../../tests/fixtures/beat2_scott_20s.wav"
                };
                c["file"] = serde_json::Value::String(small.into());
                if c.get("frame_idx").is_some() {
                    c["frame_idx"] = serde_json::json!(0);
                }
            }
        }
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().replace(".scene.json", ""))
            .unwrap_or_default();
        let text = serde_json::to_string_pretty(&v).map_err(|e| e.to_string())?;
        write("scene", &format!("seed-{name}.json"), text.as_bytes())?;
        let at = corpus.join("scene/fuzz.scene.json");
        let scene = moco::moco::scene::Scene::parse(&text, &at).map_err(|e| format!("{name}: {e}"))?;
        let project = moco::project::Project::from_scene(&scene);
        let json = moco::project::file::to_json(&project, &corpus.join("project/fuzz.moco"), None)
            .map_err(|e| format!("{name}: {e}"))?;
        write("project", &format!("seed-{name}.moco"), json.as_bytes())?;
    }
    let rig = Rig::load(&root.join("tests/fixtures/rigs/RobotExpressive.glb")).map_err(|e| e.to_string())?;
    let map = BoneMap::auto(&rig).map_err(|e| e.to_string())?;
    write("bone_map", "seed-robot_auto.json", map.to_json().as_bytes())?;
    let mut few = map.clone();
    few.bones
        .retain(|k, _| ["pelvis", "spine1", "head", "left_wrist"].contains(&k.as_str()));
    write("bone_map", "seed-robot_four_bones.json", few.to_json().as_bytes())?;
    for e in std::fs::read_dir(root.join("tests/fixtures/bad"))
        .map_err(|e| e.to_string())?
        .flatten()
    {
        let p = e.path();
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let small = e.metadata().map(|m| m.len() <= 4096).unwrap_or(false);
        let target = if name.ends_with(".moco") {
            "project"
        } else if name.starts_with("bone_map") {
            "bone_map"
        } else {
            continue;
        };
        if small {
            let bytes = std::fs::read(&p).map_err(|e| e.to_string())?;
            write(target, &format!("bad-{name}"), &bytes)?;
        }
    }
    Ok(())
}
