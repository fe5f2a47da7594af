//! Paths as the benchmark and eval records write them: relative to the data root, the
//! cache or the working folder, so that a record committed from one machine names the
//! same things on another and carries none of its absolute paths.

use std::path::{Component, Path, PathBuf};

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
