//! Committed records travel: no text file under docs/, models/ or tests/fixtures/, nor the
//! README, carries an absolute path of the machine that wrote it (#36), and the code that
//! writes records names paths relative to the places they lie in.
//!
//! The rule: `/work/`, `/root/` and `/home/` anywhere in a line (a checkout, the cache
//! under a home folder); `/tmp/` only where a path starts, right after a `"`, a backtick
//! or `(`, as a recorded value or a cited path does. A command line in a doc that writes
//! to `--out /tmp/x` is an example for the reader, not a record, and passes.

use std::path::{Path, PathBuf};

use moco::eval::record::{recorded_path_in, Places};

const TEXT: &[&str] = &["json", "md", "csv", "txt", "tsv"];

/// The tracked files under `dirs` (git's list; without git, a walk that does not follow
/// links, so linked model folders are not read).
fn tracked(root: &Path, dirs: &[&str]) -> Vec<PathBuf> {
    let listed = std::process::Command::new("git")
        .arg("-C")
        .arg(root)
        .arg("ls-files")
        .arg("--")
        .args(dirs)
        .output()
        .ok()
        .filter(|o| o.status.success());
    if let Some(o) = listed {
        return String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(|l| root.join(l))
            .collect();
    }
    let mut out = Vec::new();
    let mut todo: Vec<PathBuf> = dirs.iter().map(|d| root.join(d)).collect();
    while let Some(p) = todo.pop() {
        let Ok(meta) = std::fs::symlink_metadata(&p) else {
            continue;
        };
        if meta.is_dir() {
            for e in std::fs::read_dir(&p).unwrap().flatten() {
                todo.push(e.path());
            }
        } else if meta.is_file() {
            out.push(p);
        }
    }
    out
}

/// Where a line names an absolute machine path, by the rule above.
fn machine_path(line: &str) -> Option<&str> {
    for p in ["/work/", "/root/", "/home/"] {
        if line.contains(p) {
            return Some(p);
        }
    }
    let b = line.as_bytes();
    line.match_indices("/tmp/")
        .any(|(i, _)| i > 0 && matches!(b[i - 1], b'"' | b'`' | b'('))
        .then_some("/tmp/")
}

#[test]
fn no_committed_record_carries_an_absolute_machine_path() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = tracked(root, &["docs", "models", "tests/fixtures", "README.md"]);
    files.retain(|f| {
        f.extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| TEXT.contains(&e))
    });
    files.sort();
    assert!(
        files.len() > 50,
        "only {} text files found: is the list broken?",
        files.len()
    );
    let mut found = Vec::new();
    for f in &files {
        let Ok(text) = std::fs::read(f) else { continue };
        let text = String::from_utf8_lossy(&text);
        for (k, line) in text.lines().enumerate() {
            if let Some(p) = machine_path(line) {
                let rel = f.strip_prefix(root).unwrap_or(f);
                found.push(format!(
                    "{}:{}: {p} in {}",
                    rel.display(),
                    k + 1,
                    line.trim().chars().take(160).collect::<String>()
                ));
            }
        }
    }
    assert!(
        found.is_empty(),
        "absolute paths of the machine that wrote them (write them relative to the checkout, \
         the data root or $CACHE):\n{}",
        found.join("\n")
    );
}

#[test]
fn the_rule_flags_recorded_paths_not_command_examples() {
    assert_eq!(
        machine_path(r#"  "dir": "/work/main/models/evaluator","#),
        Some("/work/")
    );
    assert_eq!(machine_path(r#"  "benchmark": "/tmp/bench120","#), Some("/tmp/"));
    assert_eq!(machine_path("the items of `/tmp/bench24`"), Some("/tmp/"));
    assert_eq!(
        machine_path("  \"data\": \"/root/.cache/moco-studio/shards\""),
        Some("/root/")
    );
    assert_eq!(machine_path("moco export take.npz --out /tmp/x.glb"), None);
    assert_eq!(machine_path(r#"  "benchmark": "…/bench120","#), None);
}

#[test]
fn records_name_paths_from_the_places_they_lie_in() {
    let places = Places {
        data_root: Path::new("/work/main"),
        cache: Path::new("/root/.cache/moco-studio"),
        cwd: Some(Path::new("/work/wt")),
        home: Some(Path::new("/root")),
    };
    let r = |p: &str| recorded_path_in(Path::new(p), &places);
    assert_eq!(r("/work/main/models/evaluator"), "models/evaluator");
    assert_eq!(r("/root/.cache/moco-studio/shards"), "$CACHE/shards");
    assert_eq!(r("/root/.cache/moco-studio"), "$CACHE");
    assert_eq!(r("/work/wt/bench120"), "bench120");
    assert_eq!(r("/root/torchenv/bin/python"), "~/torchenv/bin/python");
    assert_eq!(r("/tmp/bench120"), "…/bench120");
    assert_eq!(r("../shared/data"), "../shared/data");
    assert_eq!(r("/work/main"), ".");
    // What a record writes passes the committed-files rule.
    for p in [
        "/work/main/models/x",
        "/root/.cache/moco-studio/s",
        "/tmp/b",
        "/home/u/y",
    ] {
        assert_eq!(machine_path(&format!("\"{}\"", r(p))), None, "{p}");
    }
}
