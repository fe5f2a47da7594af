//! Clips from the archives to features: unpacking, finding files, the features of a
//! clip and of its mirror image.

use std::path::{Path, PathBuf};

use super::labels::swap_sides;
use crate::body::rotation::wrap_angle;
use crate::body::Skeleton;
use crate::motion::dataset::ClipInfo;
use crate::motion::features::{encode_body, encode_details, BODY_DIM, FEATURE_FPS};
use crate::motion::{Motion, MotionError};

/// A clip ready to be written: features at 20 fps.
pub(super) struct Processed {
    pub(super) info: ClipInfo,
    pub(super) body: Vec<f32>,
    pub(super) details: Option<Vec<f32>>,
    pub(super) trajectory: Vec<f32>,
    pub(super) audio: Option<Vec<f32>>,
    pub(super) split: super::cmu::Split,
}

/// Unpacks a `.tar.xz` into `dest` once; a marker records which archive it came from.
pub fn unpack_once(archive: &Path, dest: &Path) -> Result<(), MotionError> {
    let meta = std::fs::metadata(archive).map_err(|e| MotionError::io(archive, e))?;
    let stamp = format!("{} {}", archive.display(), meta.len());
    let marker = dest.join(".unpacked");
    if std::fs::read_to_string(&marker).ok().as_deref() == Some(stamp.as_str()) {
        return Ok(());
    }
    std::fs::create_dir_all(dest).map_err(|e| MotionError::io(dest, e))?;
    let f = std::fs::File::open(archive).map_err(|e| MotionError::io(archive, e))?;
    let mut tar = tar::Archive::new(xz2::read::XzDecoder::new(std::io::BufReader::new(f)));
    tar.unpack(dest)
        .map_err(|e| MotionError::invalid(&archive.display().to_string(), format!("cannot unpack: {e}")))?;
    crate::fsio::write_atomic(&marker, stamp.as_bytes())
        .map_err(|e| MotionError::invalid(&marker.display().to_string(), e.message))
}

pub(super) fn collect_files(dir: &Path, ext: &str, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    let mut entries: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            collect_files(&p, ext, out);
        } else if p.extension().and_then(|e| e.to_str()) == Some(ext) {
            out.push(p);
        }
    }
}

/// Root trajectory per frame (x, y, yaw) from body features, starting at 0.
fn trajectory_of(body: &[f32]) -> Vec<f32> {
    let n = body.len() / BODY_DIM;
    let mut out = Vec::with_capacity(n * 3);
    let (mut x, mut y, mut yaw) = (0.0f32, 0.0f32, 0.0f32);
    for t in 0..n {
        let f = &body[t * BODY_DIM..(t + 1) * BODY_DIM];
        out.extend([x, y, yaw]);
        let (s, c) = yaw.sin_cos();
        x += c * f[1] - s * f[2];
        y += s * f[1] + c * f[2];
        yaw = wrap_angle(yaw + f[3]);
    }
    out
}

/// A loaded clip with its labels, before features.
pub(super) struct RawClip {
    pub(super) name: String,
    pub(super) source: &'static str,
    pub(super) label: String,
    pub(super) captions: Vec<String>,
    pub(super) motion: Motion,
    pub(super) audio: Option<Vec<f32>>,
    pub(super) split: super::cmu::Split,
}

/// Features of a clip (and of its mirror image when `mirror`).
pub(super) fn process(raw: RawClip, mirror: bool, skeleton: &Skeleton) -> Vec<Processed> {
    let RawClip {
        name,
        source,
        label,
        captions,
        motion,
        audio,
        split,
    } = raw;
    let m = motion.resampled(FEATURE_FPS);
    let mut out = Vec::new();
    let variants: Vec<(bool, Motion)> = if mirror {
        vec![(false, m.clone()), (true, m.mirrored())]
    } else {
        vec![(false, m)]
    };
    for (mirrored, m) in variants {
        let (body, _) = encode_body(&m, skeleton);
        let details = m.has_details.then(|| encode_details(&m));
        let caps = if mirrored {
            captions.iter().map(|c| swap_sides(c)).collect()
        } else {
            captions.clone()
        };
        let label = if mirrored { swap_sides(&label) } else { label.clone() };
        out.push(Processed {
            trajectory: trajectory_of(&body),
            info: ClipInfo {
                name: if mirrored {
                    format!("{name}#mirror")
                } else {
                    name.to_string()
                },
                source: source.to_string(),
                label,
                mirrored,
                captions: caps,
                frame_offset: 0,
                frames: m.frame_count(),
                body_dims: None,
            },
            body,
            details,
            audio: audio.clone(),
            split,
        });
    }
    out
}
