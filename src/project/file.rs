//! Project files: one JSON file with a schema version (audio paths relative to it, takes
//! embedded), saved atomically; the autosave recovery file; the recent-files list.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

use super::document::{
    relative_path, ClipContent, ExportSettings, Project, Settings, Take, TakeId, Track, PROJECT_VERSION,
};
use super::ProjectError;
use crate::body::JOINT_COUNT;
use crate::moco::scene::Variant;
use crate::motion::{Motion, EXPRESSION_COUNT};

/// What the first field of every project file says.
pub const FORMAT: &str = "moco-studio-project";
/// The file name extension of projects.
pub const EXTENSION: &str = "moco";

#[derive(Serialize, Deserialize)]
struct FileTake {
    id: TakeId,
    name: String,
    seed: u64,
    steps: usize,
    variant: Variant,
    kept: bool,
    fps: f32,
    frames: usize,
    has_details: bool,
    /// Little-endian f32, base64: frames × 55 × (x, y, z, w).
    rotations: String,
    /// frames × 3.
    root_translation: String,
    /// frames × 100, only when the take has details.
    #[serde(default)]
    expressions: String,
}

#[derive(Serialize, Deserialize)]
struct FileProject {
    format: String,
    version: u32,
    settings: Settings,
    tracks: Vec<Track>,
    #[serde(default)]
    takes: Vec<FileTake>,
    #[serde(default)]
    active_take: Option<TakeId>,
    #[serde(default)]
    loop_region: Option<(f32, f32)>,
    next_id: u64,
    #[serde(default)]
    export: ExportSettings,
    /// Only in recovery files: the project they autosaved.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    recovery_of: Option<PathBuf>,
}

/// Serialises the project as written to `path` (audio paths made relative to its folder).
pub fn to_json(project: &Project, path: &Path, recovery_of: Option<&Path>) -> Result<String, ProjectError> {
    let base = absolute(path).parent().map(Path::to_path_buf).unwrap_or_default();
    let mut tracks = project.tracks.clone();
    for c in tracks.iter_mut().flat_map(|t| t.clips.iter_mut()) {
        if let ClipContent::Audio { file, .. } = &mut c.content {
            // A recovery file lives elsewhere: keep its paths absolute.
            if recovery_of.is_none() {
                *file = relative_path(file, &base);
            }
        }
    }
    let mut export = project.export.clone();
    if let (Some(rig), None) = (&mut export.rig, recovery_of) {
        *rig = relative_path(rig, &base);
    }
    let takes = project
        .takes
        .iter()
        .map(|t| {
            let m = &t.motion;
            let rot: Vec<f32> = m.local_rotations.iter().flat_map(|q| q.to_array()).collect();
            let root: Vec<f32> = m.root_translation.iter().flat_map(|v| v.to_array()).collect();
            FileTake {
                id: t.id,
                name: t.name.clone(),
                seed: t.seed,
                steps: t.steps,
                variant: t.variant,
                kept: t.kept,
                fps: m.fps,
                frames: m.frame_count(),
                has_details: m.has_details,
                rotations: base64_encode(&f32_bytes(&rot)),
                root_translation: base64_encode(&f32_bytes(&root)),
                expressions: if m.has_details {
                    base64_encode(&f32_bytes(&m.expressions))
                } else {
                    String::new()
                },
            }
        })
        .collect();
    let mut settings = project.settings.clone();
    if let (Some(dir), None) = (&mut settings.speech_model, recovery_of) {
        *dir = relative_path(dir, &base);
    }
    let file = FileProject {
        format: FORMAT.into(),
        version: PROJECT_VERSION,
        settings,
        tracks,
        takes,
        active_take: project.active_take,
        loop_region: project.loop_region,
        next_id: project.next_id,
        export,
        recovery_of: recovery_of.map(Path::to_path_buf),
    };
    serde_json::to_string_pretty(&file).map_err(|e| ProjectError::Format {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Writes the project to `path` atomically: a temporary file in the same folder, synced,
/// then renamed over the old one, so a crash mid-save never leaves half a file.
pub fn save(project: &Project, path: &Path) -> Result<(), ProjectError> {
    let json = to_json(project, path, None)?;
    write_atomic(path, json.as_bytes())
}

/// [`crate::fsio::write_atomic`], creating the folder first (the state folder may not
/// exist yet at the first autosave).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ProjectError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| ProjectError::Io {
            path: path.display().to_string(),
            message: format!("cannot create its folder {}: {e}", dir.display()),
        })?;
    }
    Ok(crate::fsio::write_atomic(path, bytes)?)
}

/// Reads a project file; a corrupt or newer file is an error that says so and is never
/// written to.
pub fn load(path: &Path) -> Result<Project, ProjectError> {
    let text = crate::fsio::read_text_limited(path, crate::limits::MAX_PROJECT_BYTES)?;
    let (project, _) = parse(&text, path)?;
    Ok(project)
}

/// Parses a project file's text; also returns the project a recovery file stands for.
pub fn parse(text: &str, path: &Path) -> Result<(Project, Option<PathBuf>), ProjectError> {
    let p = path.display().to_string();
    // Look at the version before the rest, so a newer file says "newer", not "corrupt".
    let value: serde_json::Value = serde_json::from_str(text).map_err(|e| ProjectError::Parse {
        path: p.clone(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })?;
    if value.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
        return Err(ProjectError::Format {
            path: p,
            message: format!(
                "not a MOCO Studio project (no \"format\": \"{FORMAT}\"); scenes open with File → Import scene"
            ),
        });
    }
    let version = value.get("version").and_then(|v| v.as_u64()).unwrap_or(0);
    if version > PROJECT_VERSION as u64 {
        return Err(ProjectError::Version {
            path: p,
            found: version,
            supported: PROJECT_VERSION,
        });
    }
    let file: FileProject = serde_json::from_str(text).map_err(|e| ProjectError::Parse {
        path: p.clone(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })?;
    // Numbers first: the editor sizes timelines, plots and buffers by them.
    let out_of_range = |message: String| ProjectError::OutOfRange {
        path: p.clone(),
        message,
    };
    file.settings.validate().map_err(out_of_range)?;
    for t in &file.takes {
        if t.frames > crate::limits::MAX_FRAMES {
            return Err(out_of_range(format!(
                "take \"{}\": frames is {}; allowed: at most {}",
                t.name,
                t.frames,
                crate::limits::MAX_FRAMES
            )));
        }
        crate::limits::check_range(
            &format!("take \"{}\": fps", t.name),
            t.fps,
            crate::limits::MIN_FPS,
            crate::limits::MAX_FPS,
            "fps",
        )
        .map_err(out_of_range)?;
    }
    let mut takes = Vec::with_capacity(file.takes.len());
    for t in &file.takes {
        takes.push(decode_take(t, &p)?);
    }
    let mut project = Project {
        settings: file.settings,
        tracks: file.tracks,
        takes,
        active_take: file.active_take,
        loop_region: file.loop_region,
        next_id: file.next_id,
        export: file.export,
    };
    // Ids must stay unique even if someone edited the file by hand.
    let max_id = project
        .tracks
        .iter()
        .map(|t| t.id.0)
        .chain(project.tracks.iter().flat_map(|t| t.clips.iter().map(|c| c.id.0)))
        .chain(project.takes.iter().map(|t| t.id.0))
        .max()
        .unwrap_or(0);
    project.next_id = project.next_id.max(max_id + 1);
    if project.active_take.is_some_and(|id| project.take(id).is_none()) {
        project.active_take = None;
    }
    project.validate().map_err(out_of_range)?;
    let base = absolute(path).parent().map(Path::to_path_buf).unwrap_or_default();
    project.absolutize_paths(&base);
    Ok((project, file.recovery_of))
}

/// One take of a project file: its base64 fields decoded and checked against its frame
/// count (`p`: the file, for the errors).
fn decode_take(t: &FileTake, p: &str) -> Result<Take, ProjectError> {
    let field = |name: &str, s: &str, want: usize| -> Result<Vec<f32>, ProjectError> {
        let v = base64_decode(s)
            .and_then(|b| bytes_f32(&b))
            .ok_or_else(|| ProjectError::Format {
                path: p.to_string(),
                message: format!("take \"{}\": field {name} is not base64 f32 data", t.name),
            })?;
        if v.len() != want {
            return Err(ProjectError::Format {
                path: p.to_string(),
                message: format!(
                    "take \"{}\": field {name} holds {} numbers, {} frames need {want}",
                    t.name,
                    v.len(),
                    t.frames
                ),
            });
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(ProjectError::Format {
                path: p.to_string(),
                message: format!("take \"{}\": field {name} holds NaN or infinite numbers", t.name),
            });
        }
        Ok(v)
    };
    let rot = field("rotations", &t.rotations, t.frames * JOINT_COUNT * 4)?;
    let root = field("root_translation", &t.root_translation, t.frames * 3)?;
    let expressions = if t.has_details {
        field("expressions", &t.expressions, t.frames * EXPRESSION_COUNT)?
    } else {
        vec![0.0; t.frames * EXPRESSION_COUNT]
    };
    if !(t.fps.is_finite() && t.fps > 0.0) {
        return Err(ProjectError::Format {
            path: p.to_string(),
            message: format!("take \"{}\": fps {} must be positive", t.name, t.fps),
        });
    }
    let motion = Motion {
        fps: t.fps,
        local_rotations: rot
            .chunks_exact(4)
            .map(|q| Quat::from_xyzw(q[0], q[1], q[2], q[3]))
            .collect(),
        root_translation: root.chunks_exact(3).map(|v| Vec3::new(v[0], v[1], v[2])).collect(),
        expressions,
        has_details: t.has_details,
    };
    Ok(Take {
        id: t.id,
        name: t.name.clone(),
        seed: t.seed,
        steps: t.steps,
        variant: t.variant,
        kept: t.kept,
        motion: Arc::new(motion),
    })
}

/// `path` made absolute against the current folder (not canonicalised: links stay).
pub fn absolute(path: &Path) -> PathBuf {
    if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir()
            .map(|d| d.join(path))
            .unwrap_or_else(|_| path.to_path_buf())
    }
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn bytes_f32(b: &[u8]) -> Option<Vec<f32>> {
    if !b.len().is_multiple_of(4) {
        return None;
    }
    Some(
        b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
    )
}

const B64: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

fn base64_encode(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(B64[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

fn base64_decode(s: &str) -> Option<Vec<u8>> {
    let s = s.trim_end_matches('=');
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let mut acc = 0u32;
    let mut bits = 0;
    for c in s.bytes() {
        let v = B64.iter().position(|&x| x == c)? as u32;
        acc = acc << 6 | v;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits & 0xff) as u8);
        }
    }
    Some(out)
}

/// Where MOCO Studio keeps its own files: `$MOCO_STUDIO_HOME`, else
/// `$XDG_STATE_HOME/moco-studio`, else `~/.local/state/moco-studio`.
pub fn state_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("MOCO_STUDIO_HOME") {
        return PathBuf::from(d);
    }
    if let Some(d) = std::env::var_os("XDG_STATE_HOME") {
        return PathBuf::from(d).join("moco-studio");
    }
    let home = std::env::var_os("HOME")
        .map(PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    home.join(".local/state/moco-studio")
}

/// Refuses a state folder that exists but is not a folder (`MOCO_STUDIO_HOME` set to a
/// file, say): reading or writing the autosave inside it would fail with messages about
/// an autosave that does not exist.
pub fn check_state_dir(state_dir: &Path) -> Result<(), ProjectError> {
    match std::fs::metadata(state_dir) {
        Ok(m) if !m.is_dir() => {
            let from_env = std::env::var_os("MOCO_STUDIO_HOME").is_some_and(|d| Path::new(&d) == state_dir);
            Err(ProjectError::Io {
                path: state_dir.display().to_string(),
                message: format!(
                    "{} is a file, not a folder: autosave and recent files are off until it names a folder",
                    if from_env {
                        "MOCO_STUDIO_HOME"
                    } else {
                        "the state folder"
                    }
                ),
            })
        }
        _ => Ok(()),
    }
}

/// The autosave file of the running editor.
pub fn recovery_path(state_dir: &Path) -> PathBuf {
    state_dir.join("recovery.moco")
}

/// Autosaves to the recovery file (atomically); `of` is the project file it stands for.
pub fn write_recovery(project: &Project, state_dir: &Path, of: Option<&Path>) -> Result<(), ProjectError> {
    check_state_dir(state_dir)?;
    let path = recovery_path(state_dir);
    let marker = of.map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from(""));
    let json = to_json(project, &path, Some(&marker))?;
    write_atomic(&path, json.as_bytes())
}

/// A recovery file left by an editor that did not quit cleanly.
pub struct Recovery {
    pub project: Project,
    /// The project file it autosaved, if it had one.
    pub of: Option<PathBuf>,
    pub modified: std::time::SystemTime,
}

/// Reads the recovery file if there is one. A damaged one is moved aside (see
/// [`set_aside_recovery`]), never deleted, and reported.
pub fn read_recovery(state_dir: &Path) -> Result<Option<Recovery>, ProjectError> {
    check_state_dir(state_dir)?;
    let path = recovery_path(state_dir);
    match std::fs::symlink_metadata(&path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        _ => {}
    }
    let parsed = crate::fsio::read_text_limited(&path, crate::limits::MAX_PROJECT_BYTES)
        .map_err(|e| e.message)
        .and_then(|text| parse(&text, &path).map_err(|e| e.to_string()));
    let (project, of) = match parsed {
        Ok(p) => p,
        Err(reason) => {
            let moved_to = set_aside_recovery(state_dir)?;
            return Err(ProjectError::CorruptRecovery {
                path: path.display().to_string(),
                moved_to: moved_to.display().to_string(),
                reason,
            });
        }
    };
    let modified = std::fs::metadata(&path)
        .and_then(|m| m.modified())
        .unwrap_or(std::time::SystemTime::UNIX_EPOCH);
    Ok(Some(Recovery {
        project,
        of: of.filter(|p| !p.as_os_str().is_empty()),
        modified,
    }))
}

/// Renames a damaged recovery file to `recovery.corrupt-YYYYmmdd-HHMMSS.moco` (UTC, with
/// `-2`, `-3`, … if that exists) beside it, so the next autosave cannot overwrite what
/// may still be rescued by hand. Returns the new path.
pub fn set_aside_recovery(state_dir: &Path) -> Result<PathBuf, ProjectError> {
    let path = recovery_path(state_dir);
    let stamp = utc_stamp(std::time::SystemTime::now());
    let mut target = state_dir.join(format!("recovery.corrupt-{stamp}.{EXTENSION}"));
    let mut n = 2;
    while target.exists() {
        target = state_dir.join(format!("recovery.corrupt-{stamp}-{n}.{EXTENSION}"));
        n += 1;
    }
    std::fs::rename(&path, &target).map_err(|e| ProjectError::Io {
        path: path.display().to_string(),
        message: format!(
            "the damaged autosave cannot be moved aside to {}: {e}",
            target.display()
        ),
    })?;
    Ok(target)
}

/// `YYYYmmdd-HHMMSS` in UTC (civil date from days since 1970, H. Hinnant's algorithm).
pub fn utc_stamp(t: std::time::SystemTime) -> String {
    let secs = t
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Removes the recovery file: after the user chose Discard, after the work it holds
/// was saved, or at a quit where the user decided about this session's changes.
pub fn clear_recovery(state_dir: &Path) {
    let _ = std::fs::remove_file(recovery_path(state_dir));
}

/// Most recent files first, at most ten, only those that still exist.
pub fn recent_files(state_dir: &Path) -> Vec<PathBuf> {
    let Ok(text) = std::fs::read_to_string(state_dir.join("recent.json")) else {
        return Vec::new();
    };
    let list: Vec<PathBuf> = serde_json::from_str(&text).unwrap_or_default();
    list.into_iter().filter(|p| p.exists()).take(10).collect()
}

/// Puts `path` first in the recent-files list.
pub fn add_recent(state_dir: &Path, path: &Path) -> Result<(), ProjectError> {
    let path = absolute(path);
    let mut list = recent_files(state_dir);
    list.retain(|p| p != &path);
    list.insert(0, path);
    list.truncate(10);
    let json = serde_json::to_string_pretty(&list).unwrap_or_else(|_| "[]".into());
    write_atomic(&state_dir.join("recent.json"), json.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_round_trips_every_tail_length() {
        for n in 0..10u8 {
            let bytes: Vec<u8> = (0..n).map(|i| i.wrapping_mul(37).wrapping_add(200)).collect();
            let s = base64_encode(&bytes);
            assert_eq!(s.len() % 4, 0);
            assert_eq!(base64_decode(&s).unwrap(), bytes);
        }
        assert_eq!(base64_encode(b"Man"), "TWFu");
        assert_eq!(base64_encode(b"Ma"), "TWE=");
        assert!(base64_decode("a*b").is_none());
    }

    #[test]
    fn utc_stamps_are_calendar_dates() {
        let at = |s: u64| utc_stamp(std::time::UNIX_EPOCH + std::time::Duration::from_secs(s));
        assert_eq!(at(0), "19700101-000000");
        assert_eq!(at(951_782_400 + 3_723), "20000229-010203");
        assert_eq!(at(1_798_761_599), "20261231-235959");
    }
}
