//! `.npy` / `.npz` reading (and writing `.npy`): a short header plus raw little-endian
//! data. Read by hand so errors are precise (file, entry, field) for the few dtypes
//! BEAT2 clips and SMPL-X model files use. Lives in `body/` because both the SMPL-X
//! loader here and `motion::npz` above read it.

use std::io::Read;
use std::path::Path;

use glam::Quat;

/// Errors naming the file (and entry) at fault.
#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    #[error("{file}: {message}")]
    Invalid { file: String, message: String },
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
}

impl NpyError {
    fn invalid(file: &str, message: impl Into<String>) -> NpyError {
        NpyError::Invalid {
            file: file.to_string(),
            message: message.into(),
        }
    }
}

/// A numeric array read from an `.npy` entry, converted to f64.
#[derive(Clone, Debug)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

use crate::limits::{MAX_NPZ_ENTRY_BYTES, MAX_NPZ_TOTAL_BYTES};

/// Parses one `.npy` blob; `what` names it in errors.
pub fn parse_npy(bytes: &[u8], what: &str) -> Result<NpyArray, NpyError> {
    let bad = |m: &str| NpyError::invalid(what, m.to_string());
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("not an .npy array (bad magic)"));
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(&format!("unsupported .npy version {v}"))),
    };
    let header = bytes
        .get(start..start + header_len)
        .ok_or_else(|| bad("header is truncated"))?;
    let header = String::from_utf8_lossy(header);
    let field = |key: &str| -> Option<String> {
        let i = header.find(&format!("'{key}'"))?;
        let rest = header[i + key.len() + 2..].trim_start().strip_prefix(':')?.trim_start();
        if let Some(r) = rest.strip_prefix('(') {
            return Some(r[..r.find(')')?].to_string());
        }
        let end = rest.find([',', '}']).unwrap_or(rest.len());
        Some(rest[..end].trim().trim_matches('\'').to_string())
    };
    let descr = field("descr").ok_or_else(|| bad("header has no 'descr'"))?;
    if field("fortran_order").as_deref() == Some("True") {
        return Err(bad("Fortran-ordered arrays are not supported"));
    }
    let shape_text = field("shape").ok_or_else(|| bad("header has no 'shape'"))?;
    let mut shape = Vec::new();
    for s in shape_text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        shape.push(
            s.parse::<usize>()
                .map_err(|_| bad(&format!("bad shape `{shape_text}`")))?,
        );
    }
    let count = shape
        .iter()
        .try_fold(1usize, |a, d| a.checked_mul(*d))
        .ok_or_else(|| bad(&format!("shape `{shape_text}` is too large")))?;
    let body = &bytes[start + header_len..];
    let (size, conv): (usize, fn(&[u8]) -> f64) = match descr.as_str() {
        "<f4" => (4, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64),
        "<f8" => (8, |b| {
            f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
        }),
        "<i4" => (4, |b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64),
        "<i8" => (8, |b| {
            i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f64
        }),
        // SMPL-X model files store faces and the kinematic tree unsigned.
        "<u4" => (4, |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64),
        "<u8" => (8, |b| {
            u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f64
        }),
        other => {
            return Err(bad(&format!(
                "dtype `{other}` is not numeric (expected <f4, <f8, <i4, <i8, <u4 or <u8)"
            )))
        }
    };
    let need = count.checked_mul(size).ok_or_else(|| bad("shape is too large"))?;
    if body.len() < need {
        return Err(bad(&format!("data is truncated: {} of {need} bytes", body.len())));
    }
    let data = body[..need].chunks_exact(size).map(conv).collect();
    Ok(NpyArray { shape, data })
}

/// Reads the named numeric entries of an `.npz` archive (missing names are skipped).
pub fn read_npz(path: &Path, names: &[&str]) -> Result<Vec<(String, NpyArray)>, NpyError> {
    let file = path.display().to_string();
    let f = crate::fsio::open_regular(path).map_err(|e| NpyError::invalid(&file, e.message))?;
    read_npz_from(f, &file, names)
}

/// [`read_npz`] over any seekable source (an archive in memory: the fuzz harness);
/// `file` names it in errors.
pub fn read_npz_from(
    source: impl std::io::Read + std::io::Seek,
    file: &str,
    names: &[&str],
) -> Result<Vec<(String, NpyArray)>, NpyError> {
    let file = file.to_string();
    let mut zip = zip::ZipArchive::new(source)
        .map_err(|e| NpyError::invalid(&file, format!("not an .npz (zip) archive: {e}")))?;
    // Every declared (uncompressed) size is checked before anything is inflated; a
    // zip bomb either declares its true size or is caught lying when read below.
    let mut total = 0u64;
    let mut present = Vec::new();
    for name in names {
        let entry_name = format!("{name}.npy");
        let declared = match zip.by_name(&entry_name) {
            Ok(e) => e.size(),
            Err(zip::result::ZipError::FileNotFound) => continue,
            Err(e) => return Err(NpyError::invalid(&file, format!("entry `{entry_name}`: {e}"))),
        };
        if declared > MAX_NPZ_ENTRY_BYTES {
            return Err(NpyError::invalid(
                &file,
                format!(
                    "entry `{entry_name}` is {declared} bytes uncompressed; allowed: at most {}",
                    crate::fsio::human_bytes(MAX_NPZ_ENTRY_BYTES)
                ),
            ));
        }
        total = total.saturating_add(declared);
        present.push((name, entry_name, declared));
    }
    if total > MAX_NPZ_TOTAL_BYTES {
        return Err(NpyError::invalid(
            &file,
            format!(
                "its entries come to {total} bytes uncompressed; allowed: at most {} in all",
                crate::fsio::human_bytes(MAX_NPZ_TOTAL_BYTES)
            ),
        ));
    }
    let mut out = Vec::new();
    for (name, entry_name, declared) in present {
        let mut entry = zip
            .by_name(&entry_name)
            .map_err(|e| NpyError::invalid(&file, format!("entry `{entry_name}`: {e}")))?;
        // The declared size is only a claim: memory grows with what actually inflates.
        let mut bytes = Vec::with_capacity(declared.min(1 << 20) as usize);
        (&mut entry)
            .take(declared + 1)
            .read_to_end(&mut bytes)
            .map_err(|e| NpyError::invalid(&file, format!("entry `{entry_name}` cannot be read: {e}")))?;
        if bytes.len() as u64 != declared {
            return Err(NpyError::invalid(
                &file,
                format!(
                    "entry `{entry_name}` inflates to more than the {declared} bytes its header declares: damaged or forged"
                ),
            ));
        }
        out.push((name.to_string(), parse_npy(&bytes, &format!("{file} ({entry_name})"))?));
    }
    Ok(out)
}

/// An `.npy` blob (format 1.0) of raw little-endian `data` with dtype `descr`.
pub fn write_npy(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let mut v = npy_header(descr, shape);
    v.extend(data);
    v
}

/// The header [`write_npy`] puts before the data (for writers that stream the data
/// after it rather than copy it into one blob).
pub fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let shape_text = match shape.len() {
        0 => "()".to_string(),
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")
        ),
    };
    let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}");
    // The header is padded so the data starts on a 64-byte boundary.
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut v = b"\x93NUMPY\x01\x00".to_vec();
    v.extend((h.len() as u16).to_le_bytes());
    v.extend(h.as_bytes());
    v
}

/// SMPL-X's Y-up world to ours (Z up): +90° about X, (x, y, z) → (x, −z, y).
pub fn z_up_from_y_up() -> Quat {
    Quat::from_rotation_x(std::f32::consts::FRAC_PI_2)
}
