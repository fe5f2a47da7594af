//! The default human's ARKit-named face blend shapes and their file: what
//! [`Character::default_human`](super::character::Character::default_human) reads from
//! `assets/face/default_human_face.bin` (a small sparse binary, [`FaceShapes::to_bytes`]);
//! [`super::face`] makes them from the mesh. A missing or damaged file leaves the body
//! without a face and says why ([`super::character::Character::face_error`]).
//!
//! Deltas are in the character's rest frame (metres, Z up, facing −Y, left = +X) and
//! indexed by the character's own vertices, so the file checks the vertex count.
//! Below [`super::character`], whose `Character` holds them.

use std::path::{Path, PathBuf};

use glam::Vec3;

/// The shapes the default human has, in file and export order (ARKit blendshape names).
pub const FACE_SHAPE_NAMES: [&str; 10] = [
    "jawOpen",
    "mouthClose",
    "mouthFunnel",
    "mouthPucker",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthPressLeft",
    "mouthPressRight",
    "eyeBlinkLeft",
    "eyeBlinkRight",
];

/// Index of a shape in [`FACE_SHAPE_NAMES`].
pub mod shape {
    pub const JAW_OPEN: usize = 0;
    pub const MOUTH_CLOSE: usize = 1;
    pub const MOUTH_FUNNEL: usize = 2;
    pub const MOUTH_PUCKER: usize = 3;
    pub const MOUTH_SMILE_LEFT: usize = 4;
    pub const MOUTH_SMILE_RIGHT: usize = 5;
    pub const MOUTH_PRESS_LEFT: usize = 6;
    pub const MOUTH_PRESS_RIGHT: usize = 7;
    pub const EYE_BLINK_LEFT: usize = 8;
    pub const EYE_BLINK_RIGHT: usize = 9;
}

/// Where `moco assets face` writes the shapes and the default human reads them.
pub fn default_face_path(assets_dir: &Path) -> PathBuf {
    assets_dir.join("face/default_human_face.bin")
}

const MAGIC: &[u8; 8] = b"MOCOFACE";
const VERSION: u32 = 1;
/// Largest offset a face shape may move a vertex (a jaw opening moves the chin ~2 cm).
const MAX_DELTA_M: f32 = 0.1;
/// Shapes a file may hold.
const MAX_SHAPES: usize = 64;
/// Largest face file accepted (the shipped one is ~100 KB).
pub const MAX_FACE_FILE_BYTES: u64 = 16 << 20;

/// One blend shape: a sparse list of vertex offsets.
#[derive(Clone, Debug, PartialEq)]
pub struct FaceShape {
    pub name: String,
    /// (vertex index, offset in metres), vertex indices strictly increasing.
    pub deltas: Vec<(u32, Vec3)>,
}

/// The face blend shapes of one mesh.
#[derive(Clone, Debug, PartialEq)]
pub struct FaceShapes {
    /// Vertices of the mesh they belong to.
    pub vertex_count: usize,
    pub shapes: Vec<FaceShape>,
}

/// Why a face file cannot be used; names the file and what to do.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {message} — the body is shown without face shapes; regenerate the file with `moco assets face`")]
pub struct FaceError {
    pub file: String,
    pub message: String,
}

impl FaceShapes {
    /// Index of the shape called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.shapes.iter().position(|s| s.name == name)
    }

    /// The names, in order.
    pub fn names(&self) -> Vec<&str> {
        self.shapes.iter().map(|s| s.name.as_str()).collect()
    }

    /// Adds `weights[k]` × shape `k` to `positions` (extra weights are ignored).
    pub fn apply(&self, positions: &mut [Vec3], weights: &[f32]) {
        for (s, &w) in self.shapes.iter().zip(weights) {
            if w == 0.0 || !w.is_finite() {
                continue;
            }
            for &(v, d) in &s.deltas {
                if let Some(p) = positions.get_mut(v as usize) {
                    *p += w * d;
                }
            }
        }
    }

    /// Dense offsets of shape `k` (for export).
    pub fn dense(&self, k: usize) -> Vec<Vec3> {
        let mut out = vec![Vec3::ZERO; self.vertex_count];
        if let Some(s) = self.shapes.get(k) {
            for &(v, d) in &s.deltas {
                if let Some(o) = out.get_mut(v as usize) {
                    *o = d;
                }
            }
        }
        out
    }

    /// The file bytes: `MOCOFACE`, u32 version, u32 vertex count, u32 shape count, then
    /// per shape u16 name length, the UTF-8 name, u32 entry count and entries of
    /// (u32 vertex, 3 × f32 offset), all little-endian.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&(self.vertex_count as u32).to_le_bytes());
        b.extend_from_slice(&(self.shapes.len() as u32).to_le_bytes());
        for s in &self.shapes {
            b.extend_from_slice(&(s.name.len() as u16).to_le_bytes());
            b.extend_from_slice(s.name.as_bytes());
            b.extend_from_slice(&(s.deltas.len() as u32).to_le_bytes());
            for (v, d) in &s.deltas {
                b.extend_from_slice(&v.to_le_bytes());
                for x in d.to_array() {
                    b.extend_from_slice(&x.to_le_bytes());
                }
            }
        }
        b
    }

    /// Parses [`FaceShapes::to_bytes`] for a mesh of `vertex_count` vertices.
    pub fn from_bytes(bytes: &[u8], vertex_count: usize, file: &Path) -> Result<FaceShapes, FaceError> {
        let bad = |m: String| FaceError {
            file: file.display().to_string(),
            message: m,
        };
        let mut at = 0usize;
        let mut take = |n: usize, what: &str| -> Result<&[u8], FaceError> {
            let s = bytes.get(at..at + n).ok_or_else(|| {
                bad(format!(
                    "truncated at byte {at} (reading {what}); {} bytes in all",
                    bytes.len()
                ))
            })?;
            at += n;
            Ok(s)
        };
        if take(8, "the magic")? != MAGIC {
            return Err(bad("not a face shape file (no MOCOFACE header)".into()));
        }
        let u32_of = |s: &[u8]| u32::from_le_bytes([s[0], s[1], s[2], s[3]]);
        let version = u32_of(take(4, "the version")?);
        if version != VERSION {
            return Err(bad(format!("version {version}; this build reads version {VERSION}")));
        }
        let n = u32_of(take(4, "the vertex count")?) as usize;
        if n != vertex_count {
            return Err(bad(format!(
                "made for a mesh of {n} vertices, the default human has {vertex_count} (the mesh changed)"
            )));
        }
        let count = u32_of(take(4, "the shape count")?) as usize;
        if count > MAX_SHAPES {
            return Err(bad(format!("{count} shapes; at most {MAX_SHAPES} are allowed")));
        }
        let mut shapes = Vec::with_capacity(count);
        for k in 0..count {
            let s = take(2, "a name length")?;
            let len = u16::from_le_bytes([s[0], s[1]]) as usize;
            let name = std::str::from_utf8(take(len, "a shape name")?)
                .map_err(|_| bad(format!("shape {k}: name is not UTF-8")))?
                .to_string();
            let entries = u32_of(take(4, "an entry count")?) as usize;
            if entries > n {
                return Err(bad(format!("shape `{name}`: {entries} entries for {n} vertices")));
            }
            let mut deltas = Vec::with_capacity(entries);
            let mut last: Option<u32> = None;
            for _ in 0..entries {
                let e = take(16, "an entry")?;
                let v = u32_of(&e[0..4]);
                let f = |o: usize| f32::from_le_bytes([e[o], e[o + 1], e[o + 2], e[o + 3]]);
                let d = Vec3::new(f(4), f(8), f(12));
                if v as usize >= n || last.is_some_and(|l| v <= l) {
                    return Err(bad(format!("shape `{name}`: vertex {v} out of order or not in 0..{n}")));
                }
                if !d.is_finite() || d.length() > MAX_DELTA_M {
                    return Err(bad(format!(
                        "shape `{name}`: vertex {v} offset {d} is not finite or over {MAX_DELTA_M} m"
                    )));
                }
                last = Some(v);
                deltas.push((v, d));
            }
            shapes.push(FaceShape { name, deltas });
        }
        if at != bytes.len() {
            return Err(bad(format!("{} bytes after the last shape", bytes.len() - at)));
        }
        Ok(FaceShapes {
            vertex_count: n,
            shapes,
        })
    }

    /// Reads the face file for `character` (see [`FaceShapes::from_bytes`]).
    pub fn load(path: &Path, vertex_count: usize) -> Result<FaceShapes, FaceError> {
        let bytes = crate::fsio::read_limited(path, MAX_FACE_FILE_BYTES).map_err(|e| FaceError {
            file: path.display().to_string(),
            message: e.message,
        })?;
        FaceShapes::from_bytes(&bytes, vertex_count, path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> FaceShapes {
        FaceShapes {
            vertex_count: 4,
            shapes: vec![
                FaceShape {
                    name: "jawOpen".into(),
                    deltas: vec![(1, Vec3::new(0.0, 0.0, -0.01)), (3, Vec3::X * 0.002)],
                },
                FaceShape {
                    name: "eyeBlinkLeft".into(),
                    deltas: vec![],
                },
            ],
        }
    }

    #[test]
    fn bytes_round_trip_and_apply() {
        let f = sample();
        let back = FaceShapes::from_bytes(&f.to_bytes(), 4, Path::new("f.bin")).unwrap();
        assert_eq!(back, f);
        let mut p = vec![Vec3::ZERO; 4];
        back.apply(&mut p, &[0.5, 1.0]);
        assert_eq!(p[1], Vec3::new(0.0, 0.0, -0.005));
        assert_eq!(p[0], Vec3::ZERO);
        assert_eq!(back.dense(0)[3], Vec3::X * 0.002);
    }

    #[test]
    fn bad_bytes_name_the_problem() {
        let b = sample().to_bytes();
        let e = FaceShapes::from_bytes(&b[..b.len() - 5], 4, Path::new("f.bin"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("f.bin") && e.contains("truncated") && e.contains("moco assets face"),
            "{e}"
        );
        let e = FaceShapes::from_bytes(&b, 5, Path::new("f.bin"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("4 vertices") && e.contains("has 5"), "{e}");
        let e = FaceShapes::from_bytes(b"hello world", 4, Path::new("f.bin"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("MOCOFACE"), "{e}");
    }
}
