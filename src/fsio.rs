//! File input and output every layer shares: one atomic writer (temporary file in the
//! same folder, fsync, rename, fsync of the folder) and a reader for user files that
//! refuses pipes, devices and folders before reading and caps how much it reads. The
//! lowest layer: it imports nothing of the crate.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// An I/O failure naming the file.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", path.display())]
pub struct FsError {
    pub path: PathBuf,
    pub message: String,
}

impl FsError {
    pub fn new(path: &Path, message: impl std::fmt::Display) -> FsError {
        FsError {
            path: path.to_path_buf(),
            message: message.to_string(),
        }
    }
}

/// Distinguishes the temporary files of several writers in one process.
static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Process id, call counter and clock: a crashed process's leftover temporary cannot
/// collide with a later one that got the same process id.
fn unique() -> String {
    let n = TMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("{}-{n}-{nanos:08x}", std::process::id())
}

/// Writes `bytes` to `path` atomically: a reader sees the old file or the new one, never
/// a part; a failed write (disk full, killed) leaves the old file as it was. The folder
/// must exist (an export into a mistyped folder is an error, not a new folder).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FsError> {
    write_atomic_with(path, |f| f.write_all(bytes))
}

/// [`write_atomic`] with the content streamed by `write`; an error from it (or from
/// the disk) removes the temporary file and leaves `path` untouched.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut std::fs::File) -> std::io::Result<()>,
) -> Result<(), FsError> {
    let out = resolve_output(path)?;
    // Hidden and unique per process and call, so concurrent writers never share one.
    let tmp = out.dir.join(temp_name("", &out.name, ".tmp"));
    let result = (|| {
        let mut f = std::fs::OpenOptions::new().write(true).create_new(true).open(&tmp)?;
        write(&mut f)?;
        f.flush()?;
        f.sync_all()
    })()
    .map_err(|e| e.to_string());
    finish_temp(&tmp, &out, result)
}

/// The end of an atomic write whose temp file `tmp` was filled and synced (`filled`):
/// renamed over the target, the folder's entry synced (the rename is durable only once
/// it is on disk) and stale temps of earlier writes removed; on any error the temp file
/// is removed and the target left as it was.
fn finish_temp(tmp: &Path, out: &Output, filled: Result<(), String>) -> Result<(), FsError> {
    let path = out.target.as_path();
    if let Err(e) = filled.and_then(|()| std::fs::rename(tmp, path).map_err(|e| e.to_string())) {
        let _ = std::fs::remove_file(tmp);
        return Err(FsError::new(
            path,
            format!("cannot write the file ({e}); any previous file there is unchanged"),
        ));
    }
    if let Ok(d) = std::fs::File::open(&out.dir) {
        let _ = d.sync_all();
    }
    remove_stale_temps(&out.dir);
    Ok(())
}

/// Removes the temp files of our own naming in `dir` that a killed write left behind
/// (kill -9 mid-write left four 59 MB files in one folder for good): those whose
/// process is gone and that are over a minute old. Returns how many; says so.
pub fn remove_stale_temps(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = temp_owner(&name) else { continue };
        let gone = !Path::new(&format!("/proc/{pid}")).exists();
        let old = e
            .metadata()
            .ok()
            .and_then(|m| m.modified().ok())
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age.as_secs() > 60);
        if gone && old && e.file_type().is_ok_and(|t| t.is_file()) && std::fs::remove_file(e.path()).is_ok() {
            removed += 1;
        }
    }
    if removed > 0 {
        tracing::warn!(
            "removed {removed} temporary file(s) that interrupted writes left in {}",
            dir.display()
        );
    }
    removed
}

/// The process id in one of our temp names (`.NAME.PID-N-NANOS.tmp` or
/// `.tmp.NAME.PID-N-NANOS.EXT`, [`unique`]), if it is one.
fn temp_owner(name: &str) -> Option<u32> {
    if !name.starts_with('.') || !(name.ends_with(".tmp") || name.starts_with(".tmp.")) {
        return None;
    }
    name.split('.').find_map(|part| {
        let mut it = part.split('-');
        let pid = it.next()?.parse::<u32>().ok()?;
        let n = it.next()?;
        let nanos = it.next()?;
        let ok = !n.is_empty()
            && n.bytes().all(|b| b.is_ascii_digit())
            && nanos.len() == 8
            && nanos.bytes().all(|b| b.is_ascii_hexdigit())
            && it.next().is_none();
        ok.then_some(pid)
    })
}

/// Where an atomic write goes: the file a symbolic link points to (written through,
/// not replaced by a plain file), its folder and its name.
struct Output {
    target: PathBuf,
    dir: PathBuf,
    name: String,
}

/// Resolves `path` for an atomic write, refusing what a rename would destroy: a folder,
/// a named pipe, a device or a socket (also behind a link). Renaming a temp file over
/// `/dev/full` through a link replaced the device with a take.
fn resolve_output(path: &Path) -> Result<Output, FsError> {
    let target = through_link(path);
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| FsError::new(path, "not a file name"))?;
    match std::fs::metadata(&target) {
        Ok(m) if m.is_dir() => return Err(FsError::new(path, "is a folder; give a file name")),
        Ok(m) if !m.is_file() => {
            let what = kind_of(&m);
            let shown = match target.as_path() == path {
                true => String::new(),
                false => format!(" (through the link, {})", target.display()),
            };
            return Err(FsError::new(
                path,
                format!("is {what}{shown}, not a regular file: nothing was written; give a file path"),
            ));
        }
        _ => {}
    }
    let dir = target
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    Ok(Output { target, dir, name })
}

/// Longest file name most file systems take (bytes).
const NAME_MAX: usize = 255;

/// A hidden temp name `.{prefix}{name}.{unique}{suffix}`-like, within [`NAME_MAX`]
/// bytes: a legal 250-byte output name used to fail because its temp name did not fit.
/// The name is shortened at a character boundary when needed.
fn temp_name(prefix: &str, name: &str, suffix: &str) -> String {
    let tag = unique();
    let fixed = 1 + prefix.len() + 1 + tag.len() + suffix.len();
    let mut keep = name.len().min(NAME_MAX.saturating_sub(fixed));
    while !name.is_char_boundary(keep) {
        keep -= 1;
    }
    format!(".{prefix}{}.{tag}{suffix}", &name[..keep])
}

/// [`write_atomic`] for writers that take a path (safetensors, PNG encoders): `write`
/// fills a temporary path in the same folder, which is then synced and renamed over
/// `path`; its error (a message) is reported with `path`.
pub fn write_atomic_via(path: &Path, write: impl FnOnce(&Path) -> Result<(), String>) -> Result<(), FsError> {
    let out = resolve_output(path)?;
    // Keeps the extension last: some writers pick the format by it.
    let ext = match Path::new(&out.name).extension() {
        Some(e) => format!(".{}", e.to_string_lossy()),
        None => String::new(),
    };
    let tmp = out.dir.join(temp_name("tmp.", &out.name, &ext));
    let filled = write(&tmp).and_then(|()| {
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&tmp)
            .map_err(|e| e.to_string())?;
        f.sync_all().map_err(|e| e.to_string())
    });
    finish_temp(&tmp, &out, filled)
}

/// The file a path names, for telling whether two paths are one file: the canonical
/// path of an existing file, else its canonical folder joined with its name.
fn identity(path: &Path) -> PathBuf {
    if let Ok(p) = std::fs::canonicalize(path) {
        return p;
    }
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    match (std::fs::canonicalize(dir), path.file_name()) {
        (Ok(d), Some(n)) => d.join(n),
        _ => path.to_path_buf(),
    }
}

/// Refuses a command whose outputs would overwrite one of its inputs or each other
/// (`--save-bone-map` naming the `--rig` turned a user's rig into a bone map), before
/// any work: `outputs` and `inputs` as (flag, path).
pub fn check_distinct(outputs: &[(&str, &Path)], inputs: &[(&str, &Path)]) -> Result<(), FsError> {
    for (i, (flag, out)) in outputs.iter().enumerate() {
        let id = identity(out);
        let clash = inputs
            .iter()
            .map(|(f, p)| (f, p, "read"))
            .chain(outputs[..i].iter().map(|(f, p)| (f, p, "written")))
            .find(|(_, p, _)| identity(p) == id);
        if let Some((other, p, how)) = clash {
            return Err(FsError::new(
                out,
                format!(
                    "{flag} is the file {other} {} names, which this command also {how}s; nothing was written: give {flag} another file name",
                    p.display()
                ),
            ));
        }
    }
    Ok(())
}

/// A symbolic link is written through (the file it points to is replaced), not
/// replaced by a plain file.
fn through_link(path: &Path) -> PathBuf {
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf()),
        _ => path.to_path_buf(),
    }
}

/// Writes an RGB image as PNG through [`write_atomic`] (plots, stick figures).
pub fn save_png_atomic(img: &image::RgbImage, path: &Path) -> Result<(), image::ImageError> {
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)?;
    write_atomic(path, bytes.get_ref()).map_err(|e| image::ImageError::IoError(std::io::Error::other(e.to_string())))
}

/// Checks, before any long work, that `path` can be written: not a folder, its folder
/// exists and takes a new file (tried with a probe file, so read-only mounts and
/// permissions both show).
pub fn check_output_path(path: &Path) -> Result<(), FsError> {
    let out = resolve_output(path)?;
    let dir = out.dir.as_path();
    match std::fs::metadata(dir) {
        Err(_) => {
            return Err(FsError::new(
                path,
                format!("its folder {} does not exist; create it first", dir.display()),
            ))
        }
        Ok(m) if !m.is_dir() => {
            return Err(FsError::new(path, format!("{} is not a folder", dir.display())));
        }
        Ok(_) => {}
    }
    let probe = dir.join(format!(".moco-write-probe-{}.tmp", unique()));
    match std::fs::OpenOptions::new().write(true).create_new(true).open(&probe) {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => Err(FsError::new(
            path,
            format!("its folder {} is not writable ({e})", dir.display()),
        )),
    }
}

/// Opens a user's file for reading after checking it is a regular file: a named pipe
/// would block forever, a device could read without end.
pub fn open_regular(path: &Path) -> Result<std::fs::File, FsError> {
    let meta = std::fs::metadata(path).map_err(|e| FsError::new(path, format!("cannot read: {e}")))?;
    if !meta.is_file() {
        return Err(FsError::new(path, format!("is {}, not a regular file", kind_of(&meta))));
    }
    let f = std::fs::File::open(path).map_err(|e| FsError::new(path, format!("cannot read: {e}")))?;
    // Checked again on the open file, in case the name was swapped in between.
    match f.metadata() {
        Ok(m) if m.is_file() => Ok(f),
        Ok(m) => Err(FsError::new(path, format!("is {}, not a regular file", kind_of(&m)))),
        Err(e) => Err(FsError::new(path, format!("cannot read: {e}"))),
    }
}

/// Reads a whole user file of at most `max_bytes` (regular files only).
pub fn read_limited(path: &Path, max_bytes: u64) -> Result<Vec<u8>, FsError> {
    let f = open_regular(path)?;
    let len = f.metadata().map(|m| m.len()).unwrap_or(0);
    if len > max_bytes {
        return Err(FsError::new(
            path,
            format!(
                "is {len} bytes, over the {} limit for this kind of file",
                human_bytes(max_bytes)
            ),
        ));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    f.take(max_bytes + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| FsError::new(path, format!("cannot read: {e}")))?;
    if bytes.len() as u64 > max_bytes {
        return Err(FsError::new(
            path,
            format!("grew past the {} limit while being read", human_bytes(max_bytes)),
        ));
    }
    Ok(bytes)
}

/// [`read_limited`] as text: UTF-8 (a byte-order mark dropped), or UTF-16 with its
/// mark, as Windows Notepad saves a scene or project file.
pub fn read_text_limited(path: &Path, max_bytes: u64) -> Result<String, FsError> {
    let bytes = read_limited(path, max_bytes)?;
    decode_text(&bytes, "the file", false).map_err(|m| FsError::new(path, m))
}

/// Text in UTF-8 (a leading byte-order mark dropped) or UTF-16 with its mark; `what`
/// names it in the advice of an error. `lossy` replaces bytes that are not UTF-8
/// instead of refusing them.
pub fn decode_text(bytes: &[u8], what: &str, lossy: bool) -> Result<String, String> {
    let utf16 = |be: bool| -> Result<String, String> {
        let body = &bytes[2..];
        if !body.len().is_multiple_of(2) {
            return Err("UTF-16 text with an odd number of bytes: the file is truncated".into());
        }
        let units = body.chunks_exact(2).map(|c| match be {
            true => u16::from_be_bytes([c[0], c[1]]),
            false => u16::from_le_bytes([c[0], c[1]]),
        });
        char::decode_utf16(units)
            .collect::<Result<String, _>>()
            .map_err(|e| format!("UTF-16 text with a broken character ({e}): save {what} as UTF-8"))
    };
    let utf8 = |b: &[u8]| -> Result<String, String> {
        if lossy {
            return Ok(String::from_utf8_lossy(b).into_owned());
        }
        String::from_utf8(b.to_vec()).map_err(|e| {
            format!(
                "is not UTF-8 text (byte {}): save {what} as UTF-8",
                e.utf8_error().valid_up_to()
            )
        })
    };
    match bytes {
        [0xEF, 0xBB, 0xBF, rest @ ..] => utf8(rest),
        [0xFF, 0xFE, ..] => utf16(false),
        [0xFE, 0xFF, ..] => utf16(true),
        // UTF-16 without a mark: every other byte of ASCII text is zero.
        [a, 0, b, 0, ..] | [0, a, 0, b, ..] if a.is_ascii() && b.is_ascii() => Err(format!(
            "looks like UTF-16 text without a byte-order mark: save {what} as UTF-8 (or UTF-16 with its mark)"
        )),
        _ => utf8(bytes),
    }
}

fn kind_of(meta: &std::fs::Metadata) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    let t = meta.file_type();
    if t.is_dir() {
        "a folder"
    } else if t.is_fifo() {
        "a named pipe"
    } else if t.is_char_device() || t.is_block_device() {
        "a device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "a special file"
    }
}

/// "512 MiB" and the like, for limits in messages.
pub fn human_bytes(n: u64) -> String {
    if n >= 1 << 30 && n.is_multiple_of(1 << 30) {
        format!("{} GiB", n >> 30)
    } else if n >= 1 << 20 {
        format!("{} MiB", n >> 20)
    } else {
        format!("{n} bytes")
    }
}

/// FNV-1a 64 of `bytes`: a content stamp for file names (not a cryptographic hash).
pub fn content_hash(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// A log that grows by whole lines (a training run's `loss.csv`), kept so a crash can
/// never damage a line already written. The start is atomic: a new run replaces any old
/// file with just `header` through [`write_atomic`]; a resumed run rewrites it, also
/// atomically, keeping the rows whose first field (the step) is at most the checkpoint's
/// step (rows logged after it are logged again), dropping a torn last line and putting
/// `header` first when the old one differs (older runs logged fewer columns). After that
/// each row is appended with one write of the whole line to a file opened for append,
/// so the bytes before it are never written again; the worst a crash leaves is a torn
/// last line, which the next resume drops.
pub struct AppendLog {
    file: std::fs::File,
    path: PathBuf,
}

impl AppendLog {
    /// Starts the log at `path`: fresh with `header` when `resume_step` is `None`, else
    /// kept up to that step as described above.
    pub fn open(path: &Path, header: &str, resume_step: Option<u64>) -> Result<AppendLog, FsError> {
        let kept = match resume_step {
            None => format!("{header}\n"),
            Some(step) => {
                let old = match std::fs::read_to_string(path) {
                    Ok(t) => t,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
                    Err(e) => return Err(FsError::new(path, format!("cannot read: {e}"))),
                };
                let mut out = format!("{header}\n");
                // Only whole lines: a torn last one has no newline yet.
                let whole = old.rfind('\n').map_or("", |i| &old[..i + 1]);
                for line in whole.lines().skip(1) {
                    let row_step = line.split(',').next().and_then(|f| f.trim().parse::<u64>().ok());
                    if row_step.is_some_and(|s| s <= step) {
                        out.push_str(line);
                        out.push('\n');
                    }
                }
                out
            }
        };
        write_atomic(path, kept.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| FsError::new(path, format!("cannot append: {e}")))?;
        Ok(AppendLog {
            file,
            path: path.to_path_buf(),
        })
    }

    /// Appends one row (a newline is added).
    pub fn line(&mut self, row: &str) -> Result<(), FsError> {
        let mut bytes = Vec::with_capacity(row.len() + 1);
        bytes.extend_from_slice(row.as_bytes());
        bytes.push(b'\n');
        self.file
            .write_all(&bytes)
            .map_err(|e| FsError::new(&self.path, format!("cannot append: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_append_log_keeps_whole_rows_up_to_the_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("loss.csv");
        let mut log = AppendLog::open(&p, "step,loss", None).unwrap();
        for step in [10, 20, 30] {
            log.line(&format!("{step},0.5")).unwrap();
        }
        drop(log);
        // A crash in the middle of a row, and an old header with fewer columns.
        let mut text = std::fs::read_to_string(&p).unwrap().replace("step,loss", "step");
        text.push_str("40,0.");
        std::fs::write(&p, &text).unwrap();
        let mut log = AppendLog::open(&p, "step,loss", Some(20)).unwrap();
        log.line("30,0.25").unwrap();
        assert_eq!(
            std::fs::read_to_string(&p).unwrap(),
            "step,loss\n10,0.5\n20,0.5\n30,0.25\n"
        );
        // A new run in the same folder starts over.
        drop(AppendLog::open(&p, "step,loss", None).unwrap());
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "step,loss\n");
    }

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("take.glb");
        write_atomic(&path, b"the good take").unwrap();
        let e = write_atomic_with(&path, |f| {
            f.write_all(b"half a ta")?;
            Err(std::io::Error::other("No space left on device"))
        })
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("take.glb") && e.contains("No space left") && e.contains("unchanged"),
            "{e}"
        );
        assert_eq!(std::fs::read(&path).unwrap(), b"the good take");
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(
            names,
            vec![std::ffi::OsString::from("take.glb")],
            "no temporary left behind"
        );
        write_atomic(&path, b"a new take").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"a new take");
    }

    #[test]
    fn a_link_is_written_through_and_stays_a_link() {
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("real.bvh");
        let link = dir.path().join("link.bvh");
        std::fs::write(&real, b"old").unwrap();
        std::os::unix::fs::symlink(&real, &link).unwrap();
        write_atomic(&link, b"new").unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
        assert_eq!(std::fs::read(&real).unwrap(), b"new");
    }

    #[test]
    fn output_paths_are_checked_before_the_work() {
        let dir = tempfile::tempdir().unwrap();
        assert!(check_output_path(&dir.path().join("take.glb")).is_ok());
        let e = check_output_path(&dir.path().join("missing/take.glb"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("take.glb") && e.contains("does not exist"), "{e}");
        let e = check_output_path(dir.path()).unwrap_err().to_string();
        assert!(e.contains("is a folder"), "{e}");
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "the probe file is gone"
        );
    }

    #[test]
    fn special_files_are_refused_before_reading() {
        let dir = tempfile::tempdir().unwrap();
        let e = read_limited(dir.path(), 100).unwrap_err().to_string();
        assert!(e.contains("a folder"), "{e}");
        let fifo = dir.path().join("speech.wav");
        let ok = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success();
        assert!(ok, "mkfifo");
        // Would block forever if it were opened.
        let e = read_limited(&fifo, 100).unwrap_err().to_string();
        assert!(e.contains("speech.wav") && e.contains("named pipe"), "{e}");
        let e = read_limited(Path::new("/dev/zero"), 100).unwrap_err().to_string();
        assert!(e.contains("a device"), "{e}");
        let big = dir.path().join("big.bvh");
        std::fs::write(&big, vec![b'x'; 101]).unwrap();
        let e = read_limited(&big, 100).unwrap_err().to_string();
        assert!(e.contains("101 bytes") && e.contains("limit"), "{e}");
    }

    #[test]
    fn a_write_through_a_link_never_replaces_a_pipe_or_device_and_keeps_the_link() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("pipe");
        assert!(std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success());
        let link = dir.path().join("take.glb");
        std::os::unix::fs::symlink(&fifo, &link).unwrap();
        for e in [
            write_atomic(&link, b"x").unwrap_err().to_string(),
            write_atomic_via(&link, |p| std::fs::write(p, b"x").map_err(|e| e.to_string()))
                .unwrap_err()
                .to_string(),
            check_output_path(&link).unwrap_err().to_string(),
        ] {
            assert!(
                e.contains("take.glb") && e.contains("named pipe") && e.contains("nothing was written"),
                "{e}"
            );
        }
        use std::os::unix::fs::FileTypeExt;
        assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo());
        let dev = dir.path().join("full.glb");
        std::os::unix::fs::symlink("/dev/null", &dev).unwrap();
        let e = write_atomic(&dev, b"x").unwrap_err().to_string();
        assert!(e.contains("a device"), "{e}");
        // A link to a regular file is written through and stays a link.
        let real = dir.path().join("real.glb");
        std::fs::write(&real, b"old").unwrap();
        let to_real = dir.path().join("link.glb");
        std::os::unix::fs::symlink(&real, &to_real).unwrap();
        write_atomic(&to_real, b"new").unwrap();
        assert_eq!(std::fs::read(&real).unwrap(), b"new");
        assert!(std::fs::symlink_metadata(&to_real).unwrap().file_type().is_symlink());
        // Nothing left behind.
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(left.len(), 5, "{left:?}");
    }

    #[test]
    fn a_long_legal_name_gets_a_temp_name_that_fits() {
        let dir = tempfile::tempdir().unwrap();
        // 250 bytes, with multi-byte characters where the cut would fall.
        let name = format!("{}.glb", "é".repeat(123));
        assert_eq!(name.len(), 250);
        let path = dir.path().join(&name);
        write_atomic(&path, b"a").unwrap();
        write_atomic_via(&path, |p| std::fs::write(p, b"b").map_err(|e| e.to_string())).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"b");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        assert!(temp_name("tmp.", &name, ".glb").len() <= NAME_MAX);
    }

    #[test]
    fn an_output_that_names_an_input_or_another_output_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let rig = dir.path().join("rig.glb");
        std::fs::write(&rig, b"rig").unwrap();
        let same = dir.path().join(".").join("rig.glb");
        let out = dir.path().join("take.glb");
        let e = check_distinct(&[("--out", &out), ("--save-bone-map", &same)], &[("--rig", &rig)])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--save-bone-map") && e.contains("--rig") && e.contains("rig.glb"),
            "{e}"
        );
        let e = check_distinct(&[("--out", &out), ("--save-bone-map", &out)], &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--save-bone-map") && e.contains("--out"), "{e}");
        let map = dir.path().join("map.json");
        assert!(check_distinct(&[("--out", &out), ("--save-bone-map", &map)], &[("--rig", &rig)]).is_ok());
        assert_eq!(std::fs::read(&rig).unwrap(), b"rig");
    }

    #[test]
    fn temp_files_of_killed_writes_are_removed_on_the_next_write() {
        let dir = tempfile::tempdir().unwrap();
        // A process id that is not running: above the kernel's pid_max.
        let dead = ".take.glb.4999999-3-0000abcd.tmp";
        let dead_via = ".tmp.take.glb.4999999-4-0000abce.glb";
        let live = format!(".take.glb.{}-5-0000abcf.tmp", std::process::id());
        let user = ".take.glb.notes.tmp";
        for n in [dead, dead_via, live.as_str(), user] {
            std::fs::write(dir.path().join(n), b"partial").unwrap();
        }
        // A fresh leftover may still be written by a process we cannot see: kept.
        write_atomic(&dir.path().join("a.glb"), b"x").unwrap();
        assert!(dir.path().join(dead).exists());
        let old = std::time::SystemTime::now() - std::time::Duration::from_secs(3600);
        for n in [dead, dead_via, live.as_str(), user] {
            std::fs::File::options()
                .write(true)
                .open(dir.path().join(n))
                .unwrap()
                .set_modified(old)
                .unwrap();
        }
        write_atomic(&dir.path().join("a.glb"), b"y").unwrap();
        assert!(!dir.path().join(dead).exists() && !dir.path().join(dead_via).exists());
        // Our own process's, and a name of the user's that only looks alike, stay.
        assert!(dir.path().join(&live).exists() && dir.path().join(user).exists());
        assert_eq!(temp_owner(&temp_name("", "x.glb", ".tmp")), Some(std::process::id()));
    }
}
