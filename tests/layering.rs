//! The layers of src/lib.rs run one way: every `crate::` path in a folder (or top-level
//! file) of src/ names a layer at or below its own, and nothing below `app` knows egui.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Lowest first; modules of one layer may use each other.
const LAYERS: &[&[&str]] = &[
    &["fsio", "limits", "resources"],
    &["body"],
    &["motion"],
    &["encode"],
    &["dataset"],
    &["model"],
    &["moco"],
    &["project"],
    &["app", "render", "export", "eval", "cli"],
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The code of a line, without its `//` comment (doc comments included).
fn code(line: &str) -> &str {
    line.find("//").map_or(line, |i| &line[..i])
}

/// The top-level modules a file's code names through `crate::` (`crate::a::…`,
/// `crate::{a::…, b}`).
fn crate_modules(text: &str) -> BTreeSet<String> {
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    let mut found = BTreeSet::new();
    // Braced groups may span lines: scan the file's code as one string.
    let src: String = text.lines().map(code).collect::<Vec<_>>().join("\n");
    let mut rest = src.as_str();
    while let Some(i) = rest.find("crate::") {
        let after = &rest[i + "crate::".len()..];
        if let Some(group) = after.strip_prefix('{') {
            // Only the group's top-level names: `a::{x, y}` inside it names `a`.
            let mut depth = 0;
            let mut start = true;
            for (k, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => start = true,
                    c if start && !c.is_whitespace() => {
                        found.insert(ident(&group[k..]));
                        start = false;
                    }
                    _ => {}
                }
            }
        } else {
            found.insert(ident(after));
        }
        rest = after;
    }
    found.remove("");
    found
}

#[test]
fn every_use_crate_points_down_the_layers() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut wrong = Vec::new();
    let mut egui_below_app = Vec::new();
    let mut checked = 0;
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap();
        let first = rel.components().next().unwrap().as_os_str().to_str().unwrap();
        let module = first.strip_suffix(".rs").unwrap_or(first);
        if module == "lib" || module == "main" {
            continue;
        }
        let own =
            layer_of(module).unwrap_or_else(|| panic!("src/{module} is in no layer: add it to LAYERS and src/lib.rs"));
        let text = std::fs::read_to_string(f).unwrap();
        for m in crate_modules(&text) {
            checked += 1;
            match layer_of(&m) {
                Some(l) if l <= own => {}
                Some(_) => wrong.push(format!("src/{} uses crate::{m} (a higher layer)", rel.display())),
                None => wrong.push(format!("src/{} uses crate::{m}, which is in no layer", rel.display())),
            }
        }
        if module != "app" && text.lines().map(code).any(|l| l.contains("egui")) {
            egui_below_app.push(format!("src/{}", rel.display()));
        }
    }
    assert!(checked > 100, "only {checked} crate:: paths found: is the scan broken?");
    assert!(wrong.is_empty(), "layering broken:\n{}", wrong.join("\n"));
    assert!(egui_below_app.is_empty(), "egui outside src/app: {egui_below_app:?}");
}

#[test]
fn the_scan_sees_groups_and_ignores_comments() {
    let m = crate_modules(
        "use crate::{body::{joint, Skeleton}, motion::Motion};\n// crate::app\nlet x = crate::fsio::f();",
    );
    assert_eq!(m.into_iter().collect::<Vec<_>>(), ["body", "fsio", "motion"]);
}
