//! The layers of src/lib.rs run one way: every `crate::` path in a folder (or top-level
//! file) of src/ names a layer at or below its own, and nothing below `app` knows egui.

use std::collections::{BTreeMap, BTreeSet};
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

// ---- No import cycles between the files of one folder (#36) ----

/// A file's code with comments removed and string and char literals emptied; line
/// breaks kept, so positions still give line numbers.
fn strip_literals(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let ident_char = |k: usize| k < c.len() && (c[k].is_ascii_alphanumeric() || c[k] == '_');
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    // Copies only the line breaks of c[from..to], so line numbers survive.
    let breaks = |out: &mut String, from: usize, to: usize| {
        for ch in &c[from..to.min(c.len())] {
            if *ch == '\n' {
                out.push('\n');
            }
        }
    };
    while i < c.len() {
        let next = c.get(i + 1).copied();
        if c[i] == '/' && next == Some('/') {
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
        } else if c[i] == '/' && next == Some('*') {
            let (start, mut depth) = (i, 0);
            while i < c.len() {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
            breaks(&mut out, start, i);
        } else if c[i] == 'r'
            && (i == 0 || !ident_char(i - 1) || (c[i - 1] == 'b' && (i < 2 || !ident_char(i - 2))))
            && matches!(next, Some('"') | Some('#'))
        {
            // A raw string r"…" or r#"…"#: no escapes, ends at a quote and as many #.
            let mut k = i + 1;
            let mut hashes = 0;
            while k < c.len() && c[k] == '#' {
                hashes += 1;
                k += 1;
            }
            if k < c.len() && c[k] == '"' {
                let start = k;
                k += 1;
                while k < c.len() && !(c[k] == '"' && (0..hashes).all(|h| c.get(k + 1 + h) == Some(&'#'))) {
                    k += 1;
                }
                breaks(&mut out, start, k);
                out.push_str("\"\"");
                i = k + 1 + hashes;
            } else {
                out.push(c[i]);
                i += 1;
            }
        } else if c[i] == '"' {
            let start = i;
            i += 1;
            while i < c.len() && c[i] != '"' {
                i += if c[i] == '\\' { 2 } else { 1 };
            }
            breaks(&mut out, start, i);
            out.push_str("\"\"");
            i += 1;
        } else if c[i] == '\'' && next == Some('\\') {
            i += 3;
            while i < c.len() && c[i] != '\'' {
                i += 1;
            }
            out.push_str("' '");
            i += 1;
        } else if c[i] == '\'' && c.get(i + 2) == Some(&'\'') {
            out.push_str("' '");
            i += 3;
        } else {
            // Anything else, a lifetime's quote included.
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

/// One path a file names: where it starts, whether it is a `pub use` (a re-export), and
/// the paths it expands to (segments as written, with the alias of a `use … as`).
struct Mention {
    line: usize,
    reexport: bool,
    paths: Vec<(Vec<String>, Option<String>)>,
    /// The module the mention is written in (the file's, or an inline `mod` inside it).
    scope: Vec<String>,
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

fn read_ident(c: &[char], i: &mut usize) -> String {
    let start = *i;
    while *i < c.len() && is_ident(c[*i]) {
        *i += 1;
    }
    c[start..*i].iter().collect()
}

fn skip_ws(c: &[char], i: &mut usize) {
    while *i < c.len() && c[*i].is_whitespace() {
        *i += 1;
    }
}

/// The paths of a use tree after `prefix` (just read): `a::b`, `a::{b, c::{d, e}}`,
/// `a::*`, `a::{self, b as c}`.
fn path_tail(c: &[char], i: &mut usize, prefix: Vec<String>) -> Vec<(Vec<String>, Option<String>)> {
    let mut path = prefix;
    loop {
        let mut k = *i;
        skip_ws(c, &mut k);
        if !(c.get(k) == Some(&':') && c.get(k + 1) == Some(&':')) {
            break;
        }
        k += 2;
        skip_ws(c, &mut k);
        match c.get(k) {
            Some('{') => {
                k += 1;
                let mut all = Vec::new();
                loop {
                    skip_ws(c, &mut k);
                    match c.get(k) {
                        None => break,
                        Some('}') => {
                            k += 1;
                            break;
                        }
                        Some(',') => k += 1,
                        Some('*') => {
                            k += 1;
                            all.push((path.clone(), None));
                        }
                        Some(ch) if is_ident(*ch) => {
                            let word = read_ident(c, &mut k);
                            let mut sub = path.clone();
                            if word != "self" {
                                sub.push(word);
                            }
                            all.extend(path_tail(c, &mut k, sub));
                        }
                        Some(_) => k += 1,
                    }
                }
                *i = k;
                return all;
            }
            Some('*') => {
                *i = k + 1;
                return vec![(path, None)];
            }
            Some(ch) if is_ident(*ch) => {
                path.push(read_ident(c, &mut k));
                *i = k;
            }
            _ => break,
        }
    }
    // `… as name`
    let mut k = *i;
    skip_ws(c, &mut k);
    if c[k.min(c.len())..].starts_with(&['a', 's']) && !c.get(k + 2).copied().is_some_and(is_ident) {
        k += 2;
        skip_ws(c, &mut k);
        let alias = read_ident(c, &mut k);
        *i = k;
        return vec![(path, Some(alias))];
    }
    vec![(path, None)]
}

/// Every module path a file's code names: through `crate::`, `super::`, `self::` or one
/// of its own child modules (`mod x;`, needed to follow a mod.rs's re-exports), in `use`
/// trees and in code alike.
fn mentions(text: &str, file_module: &[String]) -> (Vec<Mention>, Vec<String>) {
    let code = strip_literals(text);
    let c: Vec<char> = code.chars().collect();
    // Child modules first: a path may name one before its `mod` line.
    let mut children = Vec::new();
    {
        let mut i = 0;
        let mut depth = 0;
        while i < c.len() {
            match c[i] {
                '{' => depth += 1,
                '}' => depth -= 1,
                ch if is_ident(ch) && (i == 0 || !is_ident(c[i - 1])) => {
                    let word = read_ident(&c, &mut i);
                    if word == "mod" && depth == 0 {
                        let mut k = i;
                        skip_ws(&c, &mut k);
                        let name = read_ident(&c, &mut k);
                        skip_ws(&c, &mut k);
                        if c.get(k) == Some(&';') {
                            children.push(name);
                        }
                    }
                    continue;
                }
                _ => {}
            }
            i += 1;
        }
    }
    let mut found = Vec::new();
    let mut inline: Vec<(String, i32)> = Vec::new();
    let mut depth = 0;
    let mut line = 1;
    let mut i = 0;
    while i < c.len() {
        match c[i] {
            '\n' => line += 1,
            '{' => depth += 1,
            '}' => {
                depth -= 1;
                if inline.last().is_some_and(|(_, d)| depth < *d) {
                    inline.pop();
                }
            }
            ch if is_ident(ch) && (i == 0 || !is_ident(c[i - 1])) => {
                let after_colons = i >= 2 && c[i - 1] == ':' && c[i - 2] == ':';
                let start = i;
                let word = read_ident(&c, &mut i);
                if word == "mod" {
                    let mut k = i;
                    skip_ws(&c, &mut k);
                    let name = read_ident(&c, &mut k);
                    skip_ws(&c, &mut k);
                    if !name.is_empty() && c.get(k) == Some(&'{') {
                        inline.push((name, depth + 1));
                    }
                    continue;
                }
                let own_child = inline.is_empty() && children.contains(&word);
                let starts = matches!(word.as_str(), "crate" | "super" | "self") || own_child;
                if after_colons || !starts || !(c.get(i) == Some(&':') && c.get(i + 1) == Some(&':')) {
                    continue;
                }
                // The statement so far: a `pub … use` re-exports.
                let stmt_start = c[..start]
                    .iter()
                    .rposition(|ch| matches!(ch, ';' | '{' | '}'))
                    .map_or(0, |p| p + 1);
                let stmt: String = c[stmt_start..start].iter().collect();
                let words: Vec<&str> = stmt.split(|ch: char| !is_ident(ch)).filter(|w| !w.is_empty()).collect();
                let reexport = words.last() == Some(&"use") && words.contains(&"pub");
                let mut scope = file_module.to_vec();
                scope.extend(inline.iter().map(|(n, _)| n.clone()));
                let paths = path_tail(&c, &mut i, vec![word]);
                found.push(Mention {
                    line,
                    reexport,
                    paths,
                    scope,
                });
                // A use tree may span lines.
                line += c[start..i].iter().filter(|ch| **ch == '\n').count();
                continue;
            }
            _ => {}
        }
        i += 1;
    }
    (found, children)
}

/// The module a file under src/ is (`moco/sampler.rs` → moco::sampler, `model/train/mod.rs`
/// → model::train).
fn module_of(rel: &str) -> Vec<String> {
    let mut parts: Vec<String> = rel.trim_end_matches(".rs").split('/').map(String::from).collect();
    if parts.last().is_some_and(|p| p == "mod" || p == "lib") {
        parts.pop();
    }
    parts
}

/// `super::`, `self::`, `crate::` and child paths made absolute from the module they are
/// written in.
fn absolute(scope: &[String], path: &[String]) -> Vec<String> {
    let (mut at, rest) = match path.first().map(String::as_str) {
        Some("crate") => (Vec::new(), &path[1..]),
        _ => (scope.to_vec(), path),
    };
    for seg in rest {
        match seg.as_str() {
            "super" => {
                at.pop();
            }
            "self" => {}
            s => at.push(s.to_string()),
        }
    }
    at
}

/// The file-level import graph of src/: which file's code names which other file, and on
/// which lines. A name re-exported by a `pub use` leads to the file that defines it.
struct ImportGraph {
    files: Vec<String>,
    /// (from, to) → the lines of `from` that make the edge.
    edges: BTreeMap<(usize, usize), Vec<(usize, String)>>,
}

impl ImportGraph {
    /// `files`: (path under src/, text).
    fn build(files: &[(String, String)]) -> ImportGraph {
        let modules: BTreeMap<Vec<String>, usize> = files
            .iter()
            .enumerate()
            .map(|(k, (rel, _))| (module_of(rel), k))
            .collect();
        let scanned: Vec<Vec<Mention>> = files
            .iter()
            .map(|(rel, text)| mentions(text, &module_of(rel)).0)
            .collect();
        // Per file: the names its `pub use` lines re-export → the absolute path named.
        let reexports: Vec<BTreeMap<String, Vec<String>>> = scanned
            .iter()
            .map(|ms| {
                ms.iter()
                    .filter(|m| m.reexport)
                    .flat_map(|m| {
                        m.paths.iter().filter_map(|(p, alias)| {
                            let abs = absolute(&m.scope, p);
                            let name = alias.clone().or_else(|| abs.last().cloned())?;
                            Some((name, abs))
                        })
                    })
                    .collect()
            })
            .collect();
        let resolve = |path: Vec<String>| -> Option<usize> {
            let mut path = path;
            for _ in 0..8 {
                let k = (0..=path.len()).rev().find(|k| modules.contains_key(&path[..*k]))?;
                let file = modules[&path[..k]];
                match path.get(k).and_then(|name| reexports[file].get(name)) {
                    // A re-export of itself (`pub use x::y` naming the y it holds) ends here.
                    Some(target) if target[..] != path[..=k] => {
                        let mut next = target.clone();
                        next.extend(path[k + 1..].iter().cloned());
                        path = next;
                    }
                    _ => return Some(file),
                }
            }
            None
        };
        let mut edges: BTreeMap<(usize, usize), Vec<(usize, String)>> = BTreeMap::new();
        for (from, ms) in scanned.iter().enumerate() {
            let is_mod = files[from].0.ends_with("mod.rs");
            let lines: Vec<&str> = files[from].1.lines().collect();
            for m in ms {
                // A folder's mod.rs re-exporting its files is its face, not a use. A
                // mod.rs calling into its own child modules (`loss::f`) is a use like any
                // other: with the child's `super::` back to it, that is a cycle.
                if is_mod && m.reexport {
                    continue;
                }
                for (p, _) in &m.paths {
                    if let Some(to) = resolve(absolute(&m.scope, p)) {
                        if to != from {
                            let text = lines.get(m.line - 1).map_or("", |l| l.trim()).to_string();
                            let at = edges.entry((from, to)).or_default();
                            if !at.iter().any(|(l, _)| *l == m.line) {
                                at.push((m.line, text));
                            }
                        }
                    }
                }
            }
        }
        ImportGraph {
            files: files.iter().map(|(rel, _)| rel.clone()).collect(),
            edges,
        }
    }

    /// The folder a file's cycles are counted in: its top-level folder under src/.
    fn folder(&self, k: usize) -> Option<&str> {
        self.files[k].split_once('/').map(|(f, _)| f)
    }

    /// Groups of two or more files of one folder that reach each other through their
    /// imports (strongly connected components), each sorted.
    fn cycles(&self) -> Vec<Vec<usize>> {
        let n = self.files.len();
        let mut next: Vec<Vec<usize>> = vec![Vec::new(); n];
        for &(a, b) in self.edges.keys() {
            if self.folder(a).is_some() && self.folder(a) == self.folder(b) {
                next[a].push(b);
            }
        }
        let reach = |start: usize| -> BTreeSet<usize> {
            let mut seen = BTreeSet::from([start]);
            let mut todo = vec![start];
            while let Some(a) = todo.pop() {
                for &b in &next[a] {
                    if seen.insert(b) {
                        todo.push(b);
                    }
                }
            }
            seen
        };
        let reaches: Vec<BTreeSet<usize>> = (0..n).map(reach).collect();
        let mut done = vec![false; n];
        let mut out = Vec::new();
        for a in 0..n {
            if done[a] {
                continue;
            }
            let group: Vec<usize> = reaches[a]
                .iter()
                .copied()
                .filter(|&b| reaches[b].contains(&a))
                .collect();
            for &b in &group {
                done[b] = true;
            }
            if group.len() > 1 {
                out.push(group);
            }
        }
        out
    }

    /// A cycle as text: its files and the lines by which each reaches another of them.
    fn describe(&self, group: &[usize]) -> String {
        let mut s = format!(
            "import cycle in src/{}/: {}",
            self.folder(group[0]).unwrap_or(""),
            group
                .iter()
                .map(|&k| self.files[k].as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
        for (&(a, b), lines) in &self.edges {
            if group.contains(&a) && group.contains(&b) {
                for (line, text) in lines {
                    s += &format!("\n    src/{}:{line} → {}: {text}", self.files[a], self.files[b]);
                }
            }
        }
        s
    }
}

fn src_files() -> Vec<(String, String)> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut paths = Vec::new();
    rust_files(&src, &mut paths);
    paths.sort();
    paths
        .iter()
        .map(|p| {
            let rel = p.strip_prefix(&src).unwrap().to_str().unwrap().replace('\\', "/");
            (rel, std::fs::read_to_string(p).unwrap())
        })
        // main.rs is the binary crate: its `crate::` is not the library's.
        .filter(|(rel, _)| rel != "main.rs")
        .collect()
}

#[test]
fn no_import_cycle_between_the_files_of_a_folder() {
    let graph = ImportGraph::build(&src_files());
    assert!(
        graph.edges.len() > 300,
        "only {} file imports found: is the scan broken?",
        graph.edges.len()
    );
    let cycles: Vec<String> = graph.cycles().iter().map(|g| graph.describe(g)).collect();
    assert!(cycles.is_empty(), "{}", cycles.join("\n"));
}

#[test]
fn the_cycle_scan_follows_reexports_groups_and_test_modules() {
    let files = |list: &[(&str, &str)]| -> Vec<(String, String)> {
        list.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect()
    };
    // a → b through mod.rs's re-export, b → a through a braced group across lines.
    let graph = ImportGraph::build(&files(&[
        ("m/mod.rs", "mod a;\nmod b;\npub use b::B;\n"),
        ("m/a.rs", "use super::B;\n"),
        (
            "m/b.rs",
            "use crate::m::{\n    a::A, c,\n};\nfn f() { let s = \"super::c::x\"; }\n",
        ),
        ("m/c.rs", "// use super::a;\nmod tests {\n    use super::*;\n}\n"),
    ]));
    let cycles: Vec<Vec<&str>> = graph
        .cycles()
        .iter()
        .map(|g| g.iter().map(|&k| graph.files[k].as_str()).collect())
        .collect();
    assert_eq!(cycles, [["m/a.rs", "m/b.rs"]]);
    assert!(graph
        .describe(&[1, 2])
        .contains("src/m/b.rs:1 → m/a.rs: use crate::m::{"));
    // A fully qualified path in code counts; `super` in an inline module is the file.
    let graph = ImportGraph::build(&files(&[
        ("m/mod.rs", "mod a;\nmod b;\n"),
        ("m/a.rs", "fn f() { crate::m::b::g() }\n"),
        (
            "m/b.rs",
            "mod tests {\n    use super::super::a;\n}\nfn g() { let c = '{'; }\n",
        ),
    ]));
    assert_eq!(graph.cycles().len(), 1);
    // A mod.rs calling its child, which names the mod.rs's own type, is a cycle; a mod.rs
    // that only re-exports its child is not.
    let graph = ImportGraph::build(&files(&[
        ("m/mod.rs", "mod a;\npub struct S;\nfn f() { a::g() }\n"),
        ("m/a.rs", "use super::S;\npub fn g() {}\n"),
    ]));
    let cycles: Vec<Vec<&str>> = graph
        .cycles()
        .iter()
        .map(|g| g.iter().map(|&k| graph.files[k].as_str()).collect())
        .collect();
    assert_eq!(cycles, [["m/mod.rs", "m/a.rs"]]);
    let graph = ImportGraph::build(&files(&[
        ("m/mod.rs", "mod a;\nmod b;\npub use a::g;\npub struct S;\n"),
        ("m/a.rs", "use super::S;\npub fn g() {}\n"),
        ("m/b.rs", "use super::g;\n"),
    ]));
    assert!(graph.cycles().is_empty());
}

// ---- No function over 120 lines without a reason at its top (#36) ----

/// Longest a function may be, in lines from its `fn` to its closing brace.
const MAX_FN_LINES: usize = 120;

/// Long functions not cut yet: (file under src/, function). Empty since #36 cut the
/// last of them; a new long function fails the test unless it says why at its top, and
/// an entry here that is gone or no longer long fails it too.
const REMAINING_LONG: &[(&str, &str)] = &[];

/// Every function of a file: (name, first line, line count).
fn functions(text: &str) -> Vec<(String, usize, usize)> {
    let code = strip_literals(text);
    let c: Vec<char> = code.chars().collect();
    let line_at = |k: usize| c[..k].iter().filter(|ch| **ch == '\n').count() + 1;
    let mut out = Vec::new();
    let mut i = 0;
    while i < c.len() {
        if !(is_ident(c[i]) && (i == 0 || !is_ident(c[i - 1]))) {
            i += 1;
            continue;
        }
        let start = i;
        let word = read_ident(&c, &mut i);
        if word != "fn" {
            continue;
        }
        let mut k = i;
        skip_ws(&c, &mut k);
        let name = read_ident(&c, &mut k);
        if name.is_empty() {
            continue;
        }
        // The body: the first `{` outside the signature's brackets; a `;` first is a
        // declaration without one.
        let mut depth = 0i32;
        while k < c.len() {
            match c[k] {
                '(' | '[' => depth += 1,
                ')' | ']' => depth -= 1,
                ';' if depth == 0 => break,
                '{' if depth == 0 => break,
                _ => {}
            }
            k += 1;
        }
        if k >= c.len() || c[k] == ';' {
            continue;
        }
        let mut braces = 0i32;
        let mut end = k;
        while end < c.len() {
            match c[end] {
                '{' => braces += 1,
                '}' => {
                    braces -= 1;
                    if braces == 0 {
                        break;
                    }
                }
                _ => {}
            }
            end += 1;
        }
        let first = line_at(start);
        out.push((name, first, line_at(end.min(c.len() - 1)) - first + 1));
    }
    out
}

/// Whether a function says why it is one: a `// One function because …` (any case) in
/// the first lines of its body.
fn says_why(lines: &[&str], first: usize) -> bool {
    let body = lines.iter().skip(first - 1).skip_while(|l| !code(l).contains('{'));
    body.take(4)
        .any(|l| l.to_lowercase().contains("// one function because"))
}

#[test]
fn no_long_function_without_a_reason_at_its_top() {
    let mut long = Vec::new();
    // The longest function of each listed (file, name): a file may hold two of one name.
    let mut listed_lines: BTreeMap<(&str, &str), usize> = BTreeMap::new();
    let mut seen = 0;
    for (rel, text) in &src_files() {
        let lines: Vec<&str> = text.lines().collect();
        for (name, first, n) in functions(text) {
            seen += 1;
            if let Some(&(f, g)) = REMAINING_LONG.iter().find(|(f, g)| *f == rel && *g == name) {
                let at = listed_lines.entry((f, g)).or_default();
                *at = (*at).max(n);
            } else if n > MAX_FN_LINES && !says_why(&lines, first) {
                long.push(format!("src/{rel}:{first} fn {name}: {n} lines"));
            }
        }
    }
    assert!(seen > 1000, "only {seen} functions found: is the scan broken?");
    assert!(
        long.is_empty(),
        "functions over {MAX_FN_LINES} lines: cut them at their steps, or say at their top \
         `// One function because …`:\n{}",
        long.join("\n")
    );
    for (rel, name) in REMAINING_LONG {
        assert!(
            listed_lines.contains_key(&(*rel, *name)),
            "REMAINING_LONG names src/{rel} fn {name}, which is gone: remove the entry"
        );
    }
    let listed_and_short: Vec<String> = listed_lines
        .iter()
        .filter(|(_, n)| **n <= MAX_FN_LINES)
        .map(|((f, g), n)| format!("src/{f} fn {g}: {n} lines"))
        .collect();
    assert!(
        listed_and_short.is_empty(),
        "REMAINING_LONG lists functions no longer long: remove them\n{}",
        listed_and_short.join("\n")
    );
}

#[test]
fn the_function_scan_measures_bodies_not_declarations() {
    let text = "trait T {\n    fn f(&self) -> u8;\n}\nfn g(a: [u8; 2]) -> u8 {\n    let s = \"{\";\n    a[0]\n}\n";
    let fs = functions(text);
    assert_eq!(fs, [("g".to_string(), 4, 4)]);
    let lines: Vec<&str> = "fn h() {\n    // One function because it is one match.\n}\n"
        .lines()
        .collect();
    assert!(says_why(&lines, 1));
}
