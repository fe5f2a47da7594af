//! Face blend shapes of the default human, with ARKit names, made procedurally from the
//! CC0 MakeHuman mesh: its `default` rig's face-muscle weights (oris* around the lips,
//! orbicularis03/04 on the eyelids, jaw) say which vertices belong to which region,
//! and each shape moves those vertices by a fixed rule (the jaw turned about the jaw
//! joint, the lids slid over the eyeball, the lip corners pulled up and out …).
//!
//! `moco assets face` writes them to `assets/face/default_human_face.bin`
//! ([`Character::generate_default_face`]); the shapes and that file's format are in
//! [`super::face_shapes`], below the character that holds them.

use std::collections::HashMap;
use std::path::Path;

use glam::Vec3;

use super::character::{Character, CharacterError, Surface, WeightsFile};
// The shapes and their file live below the character, which holds them; named here too
// so `body::face::…` paths keep working.
pub use super::face_shapes::{
    default_face_path, shape, FaceError, FaceShape, FaceShapes, FACE_SHAPE_NAMES, MAX_FACE_FILE_BYTES,
};
use super::skeleton::{joint, JAW};

impl Character {
    /// Generates the default human's face shapes from its mesh and the default rig's
    /// face weights (what `moco assets face` writes), with what it found.
    pub fn generate_default_face(assets_dir: &Path) -> Result<(FaceShapes, FaceLandmarks), CharacterError> {
        let (c, src, jaw_weights) = Self::default_human_sources(assets_dir)?;
        let path = assets_dir.join("anny/rigs/standard/weights.default.json");
        generate(&c, &src, &jaw_weights, &path)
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
    /// Weight on either lip.
    fn lip(&self, k: usize) -> f32 {
        (self.sum(&UPPER_LIP, k) + self.sum(&LOWER_LIP, k)).min(1.0)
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
    let r = face_regions(n, source_vertex, face_weights, weights_path)?;
    let skin = skin_vertices(character);
    let upper = centroid(&r, p, &UPPER_LIP, weights_path)?;
    let lower = centroid(&r, p, &LOWER_LIP, weights_path)?;
    let mouth = 0.5 * (upper + lower);
    // Mouth corners: the widest lip vertices (weight > 0.3) on each side.
    let half_width = (0..n)
        .filter(|&k| skin[k] && r.lip(k) > 0.3)
        .map(|k| (p[k].x - mouth.x).abs())
        .fold(0.0f32, f32::max)
        .max(0.015);

    let mut shapes: Vec<Vec<Vec3>> = vec![vec![Vec3::ZERO; n]; FACE_SHAPE_NAMES.len()];
    jaw_open_shape(character, &r, &skin, &mut shapes[shape::JAW_OPEN]);
    lip_shapes(p, &r, &skin, mouth, half_width, &mut shapes);
    smile_shapes(character, &skin, mouth, half_width, &mut shapes);
    // Eyes: the eyeball spheres from the eye submeshes (left = +X).
    let mut eyes = [(Vec3::ZERO, 0.0f32); 2];
    let mut openings = [0.0f32; 2];
    let eye_verts: Vec<usize> = (0..n).filter(|&k| !skin[k]).collect();
    for (e, side) in [(0usize, 1.0f32), (1, -1.0)] {
        let (c, radius) = eyeball(p, &eye_verts, side)
            .ok_or_else(|| CharacterError::invalid(weights_path, "the mesh has no eyeballs"))?;
        eyes[e] = (c, radius);
        let (upper_bone, lower_bone, idx) = if e == 0 {
            ("orbicularis03.L", "orbicularis04.L", shape::EYE_BLINK_LEFT)
        } else {
            ("orbicularis03.R", "orbicularis04.R", shape::EYE_BLINK_RIGHT)
        };
        let opening = lid_opening(p, &skin, c, radius);
        openings[e] = opening;
        blink_shape(
            p,
            &r,
            &skin,
            [upper_bone, lower_bone],
            (c, radius),
            opening,
            &mut shapes[idx],
        );
    }
    Ok((
        FaceShapes {
            vertex_count: n,
            shapes: sparse_shapes(shapes),
        },
        FaceLandmarks {
            mouth_centre: mouth,
            mouth_half_width_m: half_width,
            eyes,
            eye_opening_m: openings,
        },
    ))
}

/// The face bones' weights of the default rig on the character's `n` vertices (an OBJ
/// vertex's weight on every character vertex split from it).
fn face_regions(
    n: usize,
    source_vertex: &[u32],
    face_weights: &WeightsFile,
    weights_path: &Path,
) -> Result<Regions<'static>, CharacterError> {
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
    Ok(Regions { bones })
}

/// Which vertices are skin (the rest are the eyes).
fn skin_vertices(character: &Character) -> Vec<bool> {
    let mut s = vec![false; character.vertex_count()];
    for sm in &character.submeshes {
        if sm.surface == Surface::Skin {
            for &i in &character.indices[sm.first_index as usize..(sm.first_index + sm.index_count) as usize] {
                s[i as usize] = true;
            }
        }
    }
    s
}

/// The weighted centre of the vertices of `bones`.
fn centroid(r: &Regions, p: &[Vec3], bones: &[&str], weights_path: &Path) -> Result<Vec3, CharacterError> {
    let (mut acc, mut total) = (Vec3::ZERO, 0.0f32);
    for (k, &q) in p.iter().enumerate() {
        let w = r.sum(bones, k);
        acc += w * q;
        total += w;
    }
    if total <= 0.0 {
        return Err(CharacterError::invalid(
            weights_path,
            format!("bones {bones:?} weigh no vertex"),
        ));
    }
    Ok(acc / total)
}

/// jawOpen: the jaw-weighted skin turned 0.26 rad (15°) down about the jaw joint's X
/// axis. In the default rig the lower lip's bones (oris01, oris07, via special04) are
/// the jaw's children, so their weight moves with it.
fn jaw_open_shape(character: &Character, r: &Regions, skin: &[bool], out: &mut [Vec3]) {
    let p = &character.positions;
    let pivot = character.rest_joint_positions[JAW];
    let jaw_turn = glam::Quat::from_rotation_x(0.26);
    let n = p.len();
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
            out[k] = wj * (jaw_turn * (p[k] - pivot) + pivot - p[k]);
        }
    }
}

/// The lips' shapes: mouthClose (after jawOpen, which it undoes), mouthFunnel,
/// mouthPucker and mouthPress on each side.
fn lip_shapes(p: &[Vec3], r: &Regions, skin: &[bool], mouth: Vec3, half_width: f32, shapes: &mut [Vec<Vec3>]) {
    let n = p.len();
    for k in 0..n {
        if !skin[k] {
            continue;
        }
        let (up, lo, l) = (r.sum(&UPPER_LIP, k), r.sum(&LOWER_LIP, k), r.lip(k));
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
}

/// mouthSmile: skin around each corner pulled up, out and back, fading over ~2 cm.
fn smile_shapes(character: &Character, skin: &[bool], mouth: Vec3, half_width: f32, shapes: &mut [Vec<Vec3>]) {
    let p = &character.positions;
    let n = p.len();
    let corner = |side: f32| Vec3::new(mouth.x + side * half_width, mouth.y, mouth.z);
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
}

/// The eyeball on `side` (+1 left = +X, −1 right) of the eye vertices: its centre and
/// mean radius; None when that side has none.
fn eyeball(p: &[Vec3], eye_verts: &[usize], side: f32) -> Option<(Vec3, f32)> {
    let vs: Vec<usize> = eye_verts.iter().copied().filter(|&k| side * p[k].x > 0.0).collect();
    if vs.is_empty() {
        return None;
    }
    let c = vs.iter().map(|&k| p[k]).sum::<Vec3>() / vs.len() as f32;
    let radius = vs.iter().map(|&k| (p[k] - c).length()).sum::<f32>() / vs.len() as f32;
    Some((c, radius))
}

/// The eyelids' opening (upper to lower margin) over the eyeball at `c`: the margins are
/// the skin touching it in front, near its middle column.
fn lid_opening(p: &[Vec3], skin: &[bool], c: Vec3, radius: f32) -> f32 {
    let ring: Vec<usize> = (0..p.len())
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
    if top.is_finite() && bottom.is_finite() {
        top - bottom
    } else {
        0.6 * radius
    }
}

/// eyeBlink of one eye: the skin of its upper and lower lid bones (`lid_bones`) slid
/// shut over the eyeball `(centre, radius)`.
fn blink_shape(
    p: &[Vec3],
    r: &Regions,
    skin: &[bool],
    lid_bones: [&str; 2],
    (c, radius): (Vec3, f32),
    opening: f32,
    out: &mut [Vec3],
) {
    let n = p.len();
    for k in 0..n {
        if !skin[k] {
            continue;
        }
        let (wu, wl) = (r.w(lid_bones[0], k), r.w(lid_bones[1], k));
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
        out[k] = q - p[k];
    }
}

/// Each shape's non-zero deltas (over 0.01 mm), in shape-name order.
fn sparse_shapes(shapes: Vec<Vec<Vec3>>) -> Vec<FaceShape> {
    FACE_SHAPE_NAMES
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
        .collect()
}
