//! Paths as the benchmark and eval records write them: relative to the data root, the
//! cache or the working folder, so that a record committed from one machine names the
//! same things on another and carries none of its absolute paths.

use std::path::{Component, Path, PathBuf};

use serde_json::Value;

use crate::motion::dataset::default_cache;

/// Where a recorded path may lie, most specific first.
pub struct Places<'a> {
    pub data_root: &'a Path,
    pub cache: &'a Path,
    pub cwd: Option<&'a Path>,
    pub home: Option<&'a Path>,
}

/// `path` as a record writes it, against this process's data root, cache, working
/// folder and home.
pub fn recorded_path(path: &Path) -> String {
    let cwd = std::env::current_dir().ok();
    let home = std::env::var_os("HOME").map(PathBuf::from);
    recorded_path_in(
        path,
        &Places {
            data_root: &crate::resources::data_root().root,
            cache: &default_cache(),
            cwd: cwd.as_deref(),
            home: home.as_deref(),
        },
    )
}

/// A relative path as given; an absolute one as `$CACHE/…` under the cache, relative
/// under the data root or the working folder, `~/…` under home, else `…/NAME` (its own
/// name only: a scratch folder elsewhere means nothing on another machine).
pub fn recorded_path_in(path: &Path, places: &Places) -> String {
    if !path.is_absolute() {
        return path.display().to_string();
    }
    let under = |base: &Path| -> Option<String> {
        let rest = path.strip_prefix(base).ok()?;
        Some(if rest.as_os_str().is_empty() {
            ".".to_string()
        } else {
            rest.display().to_string()
        })
    };
    if let Some(rest) = under(places.cache) {
        return if rest == "." {
            "$CACHE".into()
        } else {
            format!("$CACHE/{rest}")
        };
    }
    if let Some(rest) = under(places.data_root) {
        return rest;
    }
    if let Some(rest) = places.cwd.and_then(under) {
        return rest;
    }
    if let Some(rest) = places.home.and_then(under) {
        return if rest == "." { "~".into() } else { format!("~/{rest}") };
    }
    match path.components().next_back() {
        Some(Component::Normal(name)) => format!("…/{}", name.to_string_lossy()),
        _ => "…".to_string(),
    }
}

/// `YYYYmmdd-HHMMSS` as `YYYY-mm-dd HH:MM:SS UTC`.
pub fn iso_utc(stamp: &str) -> String {
    match (
        stamp.get(0..4),
        stamp.get(4..6),
        stamp.get(6..8),
        stamp.get(9..11),
        stamp.get(11..13),
        stamp.get(13..15),
    ) {
        (Some(y), Some(mo), Some(d), Some(h), Some(mi), Some(s)) => format!("{y}-{mo}-{d} {h}:{mi}:{s} UTC"),
        _ => stamp.to_string(),
    }
}

/// This process's command line as a record writes it: `moco` and its arguments, each
/// absolute path among them written as [`recorded_path`] writes it.
pub fn command_line() -> String {
    let mut words = vec!["moco".to_string()];
    words.extend(std::env::args_os().skip(1).map(|a| {
        let p = Path::new(&a);
        if p.is_absolute() {
            recorded_path(p)
        } else {
            a.to_string_lossy().into_owned()
        }
    }));
    words.join(" ")
}

/// Gives a record its `date` (UTC, now) and `command` (this process's), where it has
/// none, so that every file it ends up in says when and how it was made.
pub fn stamp(record: &mut Value) {
    if let Value::Object(map) = record {
        map.entry("date")
            .or_insert_with(|| Value::from(iso_utc(&crate::project::file::utc_stamp(std::time::SystemTime::now()))));
        map.entry("command").or_insert_with(|| Value::from(command_line()));
    }
}
