//! Face blend shapes of the default human, with ARKit names, made procedurally from the
//! CC0 MakeHuman mesh: its `default` rig's face-muscle weights (oris* around the lips,
//! orbicularis03/04 on the eyelids, jaw) say which vertices belong to which region,
//! and each shape moves those vertices by a fixed rule (the jaw turned about the jaw
//! joint, the lids slid over the eyeball, the lip corners pulled up and out …).
//!
//! `moco assets face` writes them to `assets/face/default_human_face.bin` (a small
//! sparse binary, [`FaceShapes::to_bytes`]), which [`Character::default_human`] reads;
//! a missing or damaged file leaves the body without a face and says why
//! ([`Character::face_error`]), it never stops the body from loading.
//!
//! Deltas are in the character's rest frame (metres, Z up, facing −Y, left = +X) and
//! indexed by the character's own vertices, so the file checks the vertex count.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::Vec3;

use super::character::{Character, CharacterError, Surface, WeightsFile};
use super::skeleton::{joint, JAW};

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

/// Per-vertex weights of the `default` rig's face bones, on the character's vertices.
struct Regions<'a> {
    bones: HashMap<&'a str, Vec<f32>>,
}

impl Regions<'_> {
    fn w(&self, bone: &str, k: usize) -> f32 {
        self.bones.get(bone).map_or(0.0, |v| v[k])
    }
    fn sum(&self, bones: &[&str], k: usize) -> f32 {
        bones.iter().map(|b| self.w(b, k)).sum::<f32>().min(1.0)
    }
}

const UPPER_LIP: [&str; 3] = ["oris05", "oris03.L", "oris03.R"];
const LOWER_LIP: [&str; 3] = ["oris01", "oris07.L", "oris07.R"];
/// The jaw and the default rig's bones under it that carry skin.
const JAW_CHAIN: [&str; 5] = ["jaw", "special04", "oris01", "oris07.L", "oris07.R"];

/// What the generator found on the mesh (printed by `moco assets face`).
#[derive(Clone, Debug)]
pub struct FaceLandmarks {
    pub mouth_centre: Vec3,
    pub mouth_half_width_m: f32,
    /// Eyeball centre and radius, left then right.
    pub eyes: [(Vec3, f32); 2],
    /// Eyelid opening (upper to lower margin), left then right.
    pub eye_opening_m: [f32; 2],
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Makes the face shapes of the default human from its mesh (`character`, built from
/// the OBJ with `source_vertex[k]` the OBJ vertex of character vertex `k`) and the
/// default rig's weights (`face_weights`, weights.default.json).
pub(crate) fn generate(
    character: &Character,
    source_vertex: &[u32],
    face_weights: &WeightsFile,
    weights_path: &Path,
) -> Result<(FaceShapes, FaceLandmarks), CharacterError> {
    let n = character.vertex_count();
    let p = &character.positions;
    // OBJ vertex → character vertices.
    let mut of_source: HashMap<u32, Vec<usize>> = HashMap::new();
    for (k, &v) in source_vertex.iter().enumerate() {
        of_source.entry(v).or_default().push(k);
    }
    let wanted = [
        "jaw",
        "special04",
        "oris01",
        "oris05",
        "oris03.L",
        "oris03.R",
        "oris07.L",
        "oris07.R",
        "orbicularis03.L",
        "orbicularis03.R",
        "orbicularis04.L",
        "orbicularis04.R",
    ];
    let mut bones: HashMap<&str, Vec<f32>> = HashMap::new();
    for b in wanted {
        let list = face_weights
            .weights
            .get(b)
            .ok_or_else(|| CharacterError::invalid(weights_path, format!("no bone `{b}` (a face region)")))?;
        let mut w = vec![0.0f32; n];
        for &(v, x) in list {
            for &k in of_source.get(&v).map(|v| v.as_slice()).unwrap_or(&[]) {
                w[k] = x.clamp(0.0, 1.0);
            }
        }
        bones.insert(b, w);
    }
    let r = Regions { bones };
    let skin: Vec<bool> = {
        let mut s = vec![false; n];
        for sm in &character.submeshes {
            if sm.surface == Surface::Skin {
                for &i in &character.indices[sm.first_index as usize..(sm.first_index + sm.index_count) as usize] {
                    s[i as usize] = true;
                }
            }
        }
        s
    };
    let centroid = |bs: &[&str]| -> Result<Vec3, CharacterError> {
        let (mut acc, mut total) = (Vec3::ZERO, 0.0f32);
        for k in 0..n {
            let w = r.sum(bs, k);
            acc += w * p[k];
            total += w;
        }
        if total <= 0.0 {
            return Err(CharacterError::invalid(
                weights_path,
                format!("bones {bs:?} weigh no vertex"),
            ));
        }
        Ok(acc / total)
    };
    let upper = centroid(&UPPER_LIP)?;
    let lower = centroid(&LOWER_LIP)?;
    let mouth = 0.5 * (upper + lower);
    let lip = |k: usize| (r.sum(&UPPER_LIP, k) + r.sum(&LOWER_LIP, k)).min(1.0);
    // Mouth corners: the widest lip vertices (weight > 0.3) on each side.
    let half_width = (0..n)
        .filter(|&k| skin[k] && lip(k) > 0.3)
        .map(|k| (p[k].x - mouth.x).abs())
        .fold(0.0f32, f32::max)
        .max(0.015);
    let corner_height = mouth.z;
    let corner = |side: f32| Vec3::new(mouth.x + side * half_width, mouth.y, corner_height);

    let mut shapes: Vec<Vec<Vec3>> = vec![vec![Vec3::ZERO; n]; FACE_SHAPE_NAMES.len()];
    // jawOpen: the jaw-weighted skin turned 0.26 rad (15°) down about the jaw joint's X
    // axis. In the default rig the lower lip's bones (oris01, oris07, via special04) are
    // the jaw's children, so their weight moves with it.
    let pivot = character.rest_joint_positions[JAW];
    let jaw_turn = glam::Quat::from_rotation_x(0.26);
    for k in 0..n {
        if !skin[k] {
            continue;
        }
        // Skin skinned mostly to the neck (under the chin) moves only by its head share.
        let on_head: f32 = (0..4)
            .filter(|&i| [joint::HEAD, JAW].contains(&(character.joints[k][i] as usize)))
            .map(|i| character.weights[k][i])
            .sum();
        let wj = r.sum(&JAW_CHAIN, k).min(on_head) * smoothstep(0.05, 0.3, on_head);
        if wj > 0.0 {
            shapes[shape::JAW_OPEN][k] = wj * (jaw_turn * (p[k] - pivot) + pivot - p[k]);
        }
    }
    for k in 0..n {
        if !skin[k] {
            continue;
        }
        let (up, lo, l) = (r.sum(&UPPER_LIP, k), r.sum(&LOWER_LIP, k), lip(k));
        if l <= 0.0 {
            continue;
        }
        let dx = p[k].x - mouth.x;
        // mouthClose: the lower lip undoes the jaw's opening (lips sealed, jaw open).
        shapes[shape::MOUTH_CLOSE][k] = -lo * shapes[shape::JAW_OPEN][k];
        // mouthFunnel: lips forward (−Y) and parted, corners a little inwards.
        shapes[shape::MOUTH_FUNNEL][k] =
            l * Vec3::new(-0.15 * dx, -0.007, 0.0) + Vec3::new(0.0, 0.0, 0.0035 * up - 0.004 * lo);
        // mouthPucker: lips pushed forward and gathered to the middle, pressed together.
        shapes[shape::MOUTH_PUCKER][k] =
            l * Vec3::new(-0.35 * dx, -0.01, 0.0) + Vec3::new(0.0, 0.0, -0.001 * up + 0.001 * lo);
        // mouthPress: lips pressed together and rolled in, one side at a time.
        for (idx, side) in [(shape::MOUTH_PRESS_LEFT, 1.0f32), (shape::MOUTH_PRESS_RIGHT, -1.0)] {
            let s = smoothstep(-0.3 * half_width, 0.6 * half_width, side * dx);
            shapes[idx][k] = s * Vec3::new(0.0, 0.0015 * l, -0.0015 * up + 0.0015 * lo);
        }
    }
    // mouthSmile: skin around each corner pulled up, out and back, fading over ~2 cm.
    let head = character.rest_joint_positions[joint::HEAD];
    for (idx, side) in [(shape::MOUTH_SMILE_LEFT, 1.0f32), (shape::MOUTH_SMILE_RIGHT, -1.0)] {
        let c = corner(side);
        for k in 0..n {
            // Front of the face only (not the inside of the mouth or the cheek's back).
            if !skin[k] || p[k].y > mouth.y + 0.02 || (p[k] - head).length() > 0.25 {
                continue;
            }
            let d2 = (p[k] - c).length_squared();
            let w = (-d2 / (2.0 * 0.016f32 * 0.016)).exp();
            if w < 0.02 {
                continue;
            }
            shapes[idx][k] = w * Vec3::new(side * 0.006, 0.003, 0.007);
        }
    }
    // Eyes: the eyeball spheres from the eye submeshes (left = +X).
    let mut eyes = [(Vec3::ZERO, 0.0f32); 2];
    let mut openings = [0.0f32; 2];
    let eye_verts: Vec<usize> = (0..n).filter(|&k| !skin[k]).collect();
    for (e, side) in [(0usize, 1.0f32), (1, -1.0)] {
        let vs: Vec<usize> = eye_verts.iter().copied().filter(|&k| side * p[k].x > 0.0).collect();
        if vs.is_empty() {
            return Err(CharacterError::invalid(weights_path, "the mesh has no eyeballs"));
        }
        let c = vs.iter().map(|&k| p[k]).sum::<Vec3>() / vs.len() as f32;
        let radius = vs.iter().map(|&k| (p[k] - c).length()).sum::<f32>() / vs.len() as f32;
        eyes[e] = (c, radius);
        let (upper_bone, lower_bone, idx) = if e == 0 {
            ("orbicularis03.L", "orbicularis04.L", shape::EYE_BLINK_LEFT)
        } else {
            ("orbicularis03.R", "orbicularis04.R", shape::EYE_BLINK_RIGHT)
        };
        // Lid margins: skin touching the eyeball in front, near the eye's middle column.
        let ring: Vec<usize> = (0..n)
            .filter(|&k| {
                skin[k] && (p[k] - c).length() < radius + 0.003 && p[k].y < c.y && (p[k].x - c.x).abs() < 0.35 * radius
            })
            .collect();
        let top = ring
            .iter()
            .map(|&k| p[k].z)
            .filter(|&z| z > c.z)
            .fold(f32::INFINITY, f32::min);
        let bottom = ring
            .iter()
            .map(|&k| p[k].z)
            .filter(|&z| z < c.z)
            .fold(f32::NEG_INFINITY, f32::max);
        let opening = if top.is_finite() && bottom.is_finite() {
            top - bottom
        } else {
            0.6 * radius
        };
        openings[e] = opening;
        for k in 0..n {
            if !skin[k] {
                continue;
            }
            let (wu, wl) = (r.w(upper_bone, k), r.w(lower_bone, k));
            if wu <= 0.0 && wl <= 0.0 {
                continue;
            }
            // 15 % past closed: the margins carry a little under full weight.
            let dz = -wu * 0.8 * opening + wl * 0.35 * opening;
            let mut q = p[k] + Vec3::new(0.0, 0.0, dz);
            // Over the eyeball, not through it.
            let rel = q - c;
            if rel.length() < radius + 0.0008 && rel.y < 0.0 {
                q = c + rel.normalize_or_zero() * (radius + 0.0008);
            }
            shapes[idx][k] = q - p[k];
        }
    }
    let shapes = FACE_SHAPE_NAMES
        .iter()
        .zip(shapes)
        .map(|(name, dense)| FaceShape {
            name: name.to_string(),
            deltas: dense
                .into_iter()
                .enumerate()
                .filter(|(_, d)| d.length() > 1e-5)
                .map(|(k, d)| (k as u32, d))
                .collect(),
        })
        .collect();
    Ok((
        FaceShapes {
            vertex_count: n,
            shapes,
        },
        FaceLandmarks {
            mouth_centre: mouth,
            mouth_half_width_m: half_width,
            eyes,
            eye_opening_m: openings,
        },
    ))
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
