//! Media a project refers to outside itself (speech clips' audio, the speech model
//! folder, the export rig): which are offline (not there), the scene generation runs
//! without them, and a bounded search of a folder for a moved file of the same name.
//! Plain functions over the document and the file system; no UI.

use std::collections::BTreeSet;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};

use super::document::{ClipContent, ClipId, Project};
use crate::moco::scene::Scene;

/// Deepest subfolder [`find_by_name`] looks in below its root (the root is depth 0).
pub const SEARCH_MAX_DEPTH: usize = 6;
/// Most folder entries [`find_by_name`] reads before it gives up (a home folder or a
/// network drive must not hang the editor).
pub const SEARCH_MAX_ENTRIES: usize = 50_000;

/// What refers to an offline file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum MediaUse {
    /// A speech clip's audio.
    Clip(ClipId),
    /// The scene settings' speech model folder.
    SpeechModel,
    /// The export settings' rig (.glb).
    ExportRig,
}

impl MediaUse {
    /// A few words for messages: "speech clip", "speech model", "export rig".
    pub fn describe(&self) -> &'static str {
        match self {
            MediaUse::Clip(_) => "speech clip",
            MediaUse::SpeechModel => "speech model",
            MediaUse::ExportRig => "export rig",
        }
    }
}

/// A file the project refers to that is not there.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OfflineMedia {
    pub used_by: MediaUse,
    pub path: PathBuf,
}

impl OfflineMedia {
    /// "speech clip beat2.wav (/old/speech/beat2.wav)".
    pub fn describe(&self) -> String {
        let name = self
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| self.path.display().to_string());
        format!("{} {name} ({})", self.used_by.describe(), self.path.display())
    }
}

/// Whether a file (or folder) the project refers to is there and can be looked at.
pub fn is_present(path: &Path) -> bool {
    std::fs::metadata(path).is_ok()
}

/// Every offline reference of the project: speech clips in track order, then the
/// speech model, then the export rig.
pub fn offline_media(project: &Project) -> Vec<OfflineMedia> {
    let mut out = Vec::new();
    for c in project.tracks.iter().flat_map(|t| t.clips.iter()) {
        if let ClipContent::Audio { file, .. } = &c.content {
            if !is_present(file) {
                out.push(OfflineMedia {
                    used_by: MediaUse::Clip(c.id),
                    path: file.clone(),
                });
            }
        }
    }
    if let Some(dir) = project.settings.speech_model.as_ref().filter(|d| !is_present(d)) {
        out.push(OfflineMedia {
            used_by: MediaUse::SpeechModel,
            path: dir.clone(),
        });
    }
    if let Some(rig) = project.export.rig.as_ref().filter(|r| !is_present(r)) {
        out.push(OfflineMedia {
            used_by: MediaUse::ExportRig,
            path: rig.clone(),
        });
    }
    out
}

/// The clips of `offline` (from [`offline_media`]).
pub fn offline_clips(offline: &[OfflineMedia]) -> BTreeSet<ClipId> {
    offline
        .iter()
        .filter_map(|m| match m.used_by {
            MediaUse::Clip(id) => Some(id),
            _ => None,
        })
        .collect()
}

/// The scene the editor generates: [`Project::to_scene`] without the offline speech
/// clips and, when its folder is offline, with the shipped speech model. Also returns
/// what was left out (the export rig is not: generating does not read it).
pub fn scene_without_offline(project: &Project) -> (Scene, Vec<ClipId>, Vec<OfflineMedia>) {
    let (mut scene, ids) = project.to_scene();
    let left_out: Vec<OfflineMedia> = offline_media(project)
        .into_iter()
        .filter(|m| m.used_by != MediaUse::ExportRig)
        .filter(|m| match m.used_by {
            // A clip on a muted track is not in the scene anyway.
            MediaUse::Clip(id) => ids.contains(&id),
            _ => true,
        })
        .collect();
    let drop = offline_clips(&left_out);
    if left_out.iter().any(|m| m.used_by == MediaUse::SpeechModel) {
        scene.speech_model = None;
    }
    let (conditions, ids): (Vec<_>, Vec<_>) = scene
        .conditions
        .into_iter()
        .zip(ids)
        .filter(|(_, id)| !drop.contains(id))
        .unzip();
    scene.conditions = conditions;
    (scene, ids, left_out)
}

/// The file named `name` in `root` or its subfolders, at most `max_depth` folders down
/// and after reading at most `max_entries` entries: the shallowest match, by name
/// within a folder. Symbolic links to folders are not entered (no loops); a link to a
/// file counts when it leads to one. Unreadable folders are skipped. None when none.
pub fn find_by_name(root: &Path, name: &OsStr, max_depth: usize, max_entries: usize) -> Option<PathBuf> {
    let mut level = vec![root.to_path_buf()];
    let mut read = 0usize;
    for _depth in 0..=max_depth {
        let mut next = Vec::new();
        for dir in &level {
            let Ok(entries) = std::fs::read_dir(dir) else { continue };
            let mut here: Vec<(PathBuf, std::fs::FileType)> = Vec::new();
            for e in entries.flatten() {
                read += 1;
                if read > max_entries {
                    return None;
                }
                if let Ok(t) = e.file_type() {
                    here.push((e.path(), t));
                }
            }
            here.sort_by(|a, b| a.0.cmp(&b.0));
            for (path, t) in &here {
                if path.file_name() == Some(name) && (t.is_file() || (t.is_symlink() && path.is_file())) {
                    return Some(path.clone());
                }
            }
            next.extend(here.into_iter().filter(|(_, t)| t.is_dir()).map(|(p, _)| p));
        }
        if next.is_empty() {
            break;
        }
        level = next;
    }
    None
}

/// A file of the same name as the offline `missing` in `root` and below, within
/// [`SEARCH_MAX_DEPTH`] and [`SEARCH_MAX_ENTRIES`].
pub fn find_moved(root: &Path, missing: &Path) -> Option<PathBuf> {
    let name = missing.file_name()?;
    find_by_name(root, name, SEARCH_MAX_DEPTH, SEARCH_MAX_ENTRIES)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_folder_search_finds_the_shallowest_file_of_that_name_within_its_bounds() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let name = OsStr::new("take.wav");
        assert_eq!(find_by_name(root, name, 6, 1000), None, "empty folder");
        // A folder of the same name is not the file.
        std::fs::create_dir_all(root.join("a/take.wav")).unwrap();
        assert_eq!(find_by_name(root, name, 6, 1000), None);
        // Deep: found within the depth, not beyond it.
        std::fs::create_dir_all(root.join("a/b/c")).unwrap();
        std::fs::write(root.join("a/b/c/take.wav"), b"x").unwrap();
        assert_eq!(find_by_name(root, name, 3, 1000), Some(root.join("a/b/c/take.wav")));
        assert_eq!(find_by_name(root, name, 2, 1000), None, "beyond max_depth");
        // Another name is not it.
        std::fs::write(root.join("a/take.wav.bak"), b"x").unwrap();
        std::fs::write(root.join("a/Take.WAV"), b"x").unwrap();
        // A shallower match wins.
        std::fs::create_dir_all(root.join("z")).unwrap();
        std::fs::write(root.join("z/take.wav"), b"x").unwrap();
        assert_eq!(find_by_name(root, name, 6, 1000), Some(root.join("z/take.wav")));
        // A loop of folder links is not followed: the search ends, with the same answer.
        std::os::unix::fs::symlink(root, root.join("a/b/loop")).unwrap();
        std::os::unix::fs::symlink(root.join("a"), root.join("z/up")).unwrap();
        assert_eq!(find_by_name(root, name, 64, 100_000), Some(root.join("z/take.wav")));
        // The entry budget bounds the work.
        assert_eq!(find_by_name(root, name, 6, 2), None, "gives up after 2 entries");
        // A link to a file counts; a dangling one does not.
        let other = tempfile::tempdir().unwrap();
        std::fs::write(other.path().join("real.wav"), b"x").unwrap();
        std::os::unix::fs::symlink(other.path().join("real.wav"), root.join("linked.wav")).unwrap();
        std::os::unix::fs::symlink(root.join("gone.wav"), root.join("dangling.wav")).unwrap();
        assert_eq!(
            find_by_name(root, OsStr::new("linked.wav"), 6, 1000),
            Some(root.join("linked.wav"))
        );
        assert_eq!(find_by_name(root, OsStr::new("dangling.wav"), 6, 1000), None);
        assert_eq!(
            find_moved(root, Path::new("/elsewhere/speech/take.wav")),
            Some(root.join("z/take.wav"))
        );
    }

    #[test]
    fn offline_clips_are_left_out_of_the_scene_and_named() {
        let dir = tempfile::tempdir().unwrap();
        let here = dir.path().join("here.wav");
        std::fs::write(&here, b"RIFF").unwrap();
        let gone = dir.path().join("gone.wav");
        let mut scene = Scene::new(10.0);
        scene
            .conditions
            .push(crate::moco::scene::SceneCondition::text("a person walks", 0.0, 5.0));
        scene
            .conditions
            .push(crate::moco::scene::SceneCondition::speech(&gone, 0.0, 1.0, 4.0));
        scene
            .conditions
            .push(crate::moco::scene::SceneCondition::speech(&here, 0.0, 5.0, 9.0));
        let mut p = Project::from_scene(&scene);
        p.settings.speech_model = Some(dir.path().join("no_model"));
        let offline = offline_media(&p);
        assert_eq!(offline.len(), 2, "{offline:?}");
        assert_eq!(offline[0].path, gone);
        assert_eq!(offline[1].used_by, MediaUse::SpeechModel);
        let (s, ids, left_out) = scene_without_offline(&p);
        assert_eq!(s.conditions.len(), 2);
        assert_eq!(ids.len(), 2);
        assert!(s.conditions.iter().all(|c| c.kind.audio_file() != Some(gone.as_path())));
        assert_eq!(s.speech_model, None);
        assert_eq!(left_out.len(), 2);
        assert!(
            left_out[0].describe().contains("gone.wav"),
            "{}",
            left_out[0].describe()
        );
        s.validate().unwrap();
    }
}
