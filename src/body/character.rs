//! The skinned character the viewport draws and glTF export writes: a triangle mesh in
//! our rest pose (T-pose, Z up, facing −Y, left = +X, metres, pelvis at the origin) with
//! up to four SMPL-X joint influences per vertex.
//!
//! The default human is the CC0 MakeHuman/MPFB2 base mesh (`assets/anny`, installed by
//! `scripts/setup`) with its `game_engine` skin weights. That mesh is modelled in an
//! A-pose and its own joints (the rig's vertex strategies applied to this mesh) differ a
//! little from the rig's `default_position`s, which our rest skeleton comes from. So the
//! mesh is posed once, at load time, onto [`Skeleton::rest`] by linear-blend skinning
//! with per-bone rotations that take the mesh's bone directions onto ours (the arms
//! straightened into the T-pose, each hand turned rigidly palm-down as
//! `scripts/gen_rest_skeleton.py` does). Afterwards the rest-pose joint frames are the
//! world frame translated to each rest joint, so the inverse bind matrix of joint `j` is
//! a translation by `-rest_joint_positions[j]`.
//!
//! Loading parses the OBJ and two weight JSON files directly (about 0.1 s in release,
//! `moco bench viewport` measures it), so no converted cache is needed.
//!
//! Over 600 lines on purpose, one role: the skinned character and how the default human is
//! read and bound to our skeleton; kept whole while face blendshapes are added beside it.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::{Mat4, Quat, Vec2, Vec3};

use super::face_shapes::{default_face_path, FaceShapes};
use super::fk::Pose;
use super::rotation::{rotation_between_frames, swing};
use super::skeleton::{joint_index, Skeleton, JOINT_COUNT, JOINT_NAMES};

/// Joint influences kept per vertex.
pub const MAX_INFLUENCES: usize = 4;

/// Errors loading a character; each names the file and what to do.
#[derive(Debug, thiserror::Error)]
pub enum CharacterError {
    #[error(
        "{path}: not found (the CC0 MakeHuman human, assets/anny); {}",
        crate::resources::FIX
    )]
    MissingAssets { path: String },
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}:{line}: {message}")]
    Parse { file: String, line: usize, message: String },
    #[error("{file}: {message}")]
    Invalid { file: String, message: String },
}

impl CharacterError {
    pub(crate) fn invalid(file: &Path, message: impl Into<String>) -> CharacterError {
        CharacterError::Invalid {
            file: file.display().to_string(),
            message: message.into(),
        }
    }
}

/// What a part of the mesh is made of (the renderer and exporter pick colours by it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Surface {
    Skin,
    Eye,
}

/// A run of triangles sharing one surface: `indices[first_index..first_index + index_count]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Submesh {
    pub name: String,
    pub surface: Surface,
    pub first_index: u32,
    pub index_count: u32,
}

/// Linear blend shapes on the rest mesh (SMPL-X expressions): vertex offsets per
/// coefficient, `offsets[c * vertex_count + v]`, metres.
#[derive(Clone, Debug, PartialEq)]
pub struct BlendShapes {
    pub count: usize,
    pub offsets: Vec<Vec3>,
}

/// A skinned character on the SMPL-X joint tree, in its rest pose.
#[derive(Clone, Debug, PartialEq)]
pub struct Character {
    /// Shown in the UI ("Default human", the SMPL-X file name).
    pub name: String,
    /// Rest-pose vertex positions, metres.
    pub positions: Vec<Vec3>,
    /// Rest-pose unit normals (shared across UV seams, so shading has no seams).
    pub normals: Vec<Vec3>,
    /// Texture coordinates (OBJ convention: v up), where the source has them.
    pub uvs: Option<Vec<Vec2>>,
    /// Triangles, counter-clockwise seen from outside.
    pub indices: Vec<u32>,
    /// Up to four SMPL-X joint indices per vertex (unused slots are joint 0, weight 0).
    pub joints: Vec<[u16; MAX_INFLUENCES]>,
    /// Their weights, summing to 1 per vertex, largest first.
    pub weights: Vec<[f32; MAX_INFLUENCES]>,
    /// The skeleton the mesh is bound to: `Skeleton::rest()` for the default human,
    /// the model's own joints for SMPL-X. Pose it with FK on this skeleton.
    pub skeleton: Skeleton,
    /// `skeleton.rest_positions()` (pelvis at the origin), the bind pose.
    pub rest_joint_positions: [Vec3; JOINT_COUNT],
    /// Parts of `indices` by surface.
    pub submeshes: Vec<Submesh>,
    /// Face expression blend shapes (SMPL-X only).
    pub expressions: Option<BlendShapes>,
    /// ARKit-named face shapes (the default human, [`super::face_shapes`]).
    pub face: Option<FaceShapes>,
    /// Why the default human has no face shapes (a missing or damaged face file).
    pub face_error: Option<String>,
}

/// `world_from_joint` matrices of a posed skeleton (rotation and position of each joint).
pub fn world_from_joint(pose: &Pose) -> [Mat4; JOINT_COUNT] {
    std::array::from_fn(|j| Mat4::from_rotation_translation(pose.rotations[j], pose.positions[j]))
}

impl Character {
    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// `joint_from_world` at rest: rest joint frames are world-aligned, so a translation.
    pub fn inverse_bind_matrices(&self) -> [Mat4; JOINT_COUNT] {
        std::array::from_fn(|j| Mat4::from_translation(-self.rest_joint_positions[j]))
    }

    /// Skinning matrices `world_from_joint · joint_from_rest` (what the GPU gets).
    pub fn skinning_matrices(&self, world_from_joint: &[Mat4; JOINT_COUNT]) -> [Mat4; JOINT_COUNT] {
        let inv = self.inverse_bind_matrices();
        std::array::from_fn(|j| world_from_joint[j] * inv[j])
    }

    /// The rest mesh with expression coefficients applied (extra coefficients beyond the
    /// character's blend shapes are ignored; a character without them returns the rest mesh).
    pub fn rest_positions_with_expressions(&self, coefficients: &[f32]) -> Vec<Vec3> {
        let mut out = self.positions.clone();
        if let Some(shapes) = &self.expressions {
            let n = self.positions.len();
            for (c, &k) in coefficients.iter().take(shapes.count).enumerate() {
                if k == 0.0 {
                    continue;
                }
                for (p, d) in out.iter_mut().zip(&shapes.offsets[c * n..(c + 1) * n]) {
                    *p += k * *d;
                }
            }
        }
        out
    }

    /// The rest mesh with SMPL-X expression coefficients and ARKit face weights
    /// (`face_weights[k]` for `face.shapes[k]`) applied; what the viewport uploads.
    pub fn rest_positions_morphed(&self, coefficients: &[f32], face_weights: &[f32]) -> Vec<Vec3> {
        let mut out = self.rest_positions_with_expressions(coefficients);
        if let Some(face) = &self.face {
            face.apply(&mut out, face_weights);
        }
        out
    }

    /// Linear-blend skinning on the CPU: world vertex positions for joint transforms
    /// `world_from_joint` (e.g. [`world_from_joint`] of an FK pose).
    pub fn skin(&self, world_from_joint: &[Mat4; JOINT_COUNT]) -> Vec<Vec3> {
        self.skin_positions(&self.positions, world_from_joint)
    }

    /// Skins `rest_positions` (this character's rest mesh, possibly with expressions).
    pub fn skin_positions(&self, rest_positions: &[Vec3], world_from_joint: &[Mat4; JOINT_COUNT]) -> Vec<Vec3> {
        let m = self.skinning_matrices(world_from_joint);
        rest_positions
            .iter()
            .zip(self.joints.iter().zip(&self.weights))
            .map(|(p, (js, ws))| {
                let mut out = Vec3::ZERO;
                for k in 0..MAX_INFLUENCES {
                    if ws[k] > 0.0 {
                        out += ws[k] * m[js[k] as usize].transform_point3(*p);
                    }
                }
                out
            })
            .collect()
    }

    /// Axis-aligned bounds of the rest mesh.
    pub fn rest_bounds(&self) -> (Vec3, Vec3) {
        bounds(&self.positions)
    }

    /// The CC0 MakeHuman default human from `assets_dir/anny` (installed by scripts/setup),
    /// with its face shapes from `assets_dir/face` (without them, and saying why in
    /// `face_error`, when that file is missing or damaged).
    pub fn default_human(assets_dir: &Path) -> Result<Character, CharacterError> {
        let (mut c, _, _) = Self::default_human_sources(assets_dir)?;
        let path = default_face_path(assets_dir);
        match FaceShapes::load(&path, c.vertex_count()) {
            Ok(f) => c.face = Some(f),
            Err(e) => c.face_error = Some(e.to_string()),
        }
        Ok(c)
    }

    /// The default human without face shapes, the OBJ vertex of each of its vertices
    /// and the default rig's weights. (`from_smplx_npz` and `generate_default_face` are
    /// in smplx.rs and face.rs, which build on this file.)
    pub(super) fn default_human_sources(
        assets_dir: &Path,
    ) -> Result<(Character, Vec<u32>, WeightsFile), CharacterError> {
        let anny = assets_dir.join("anny");
        let obj_path = anny.join("3dobjs/base.obj");
        let rig_path = anny.join("rigs/standard/rig.game_engine.json");
        let weights_path = anny.join("rigs/standard/weights.game_engine.json");
        let jaw_weights_path = anny.join("rigs/standard/weights.default.json");
        for p in [&obj_path, &rig_path, &weights_path, &jaw_weights_path] {
            if !p.is_file() {
                return Err(CharacterError::MissingAssets {
                    path: p.display().to_string(),
                });
            }
        }
        let obj = parse_obj(&obj_path, &read_text(&obj_path)?)?;
        let rig: HashMap<String, RigBone> = parse_json(&rig_path)?;
        let weights: WeightsFile = parse_json(&weights_path)?;
        let jaw_weights: WeightsFile = parse_json(&jaw_weights_path)?;
        let (c, src) = build_default_human(&obj, &obj_path, &rig, &rig_path, &weights, &jaw_weights)?;
        Ok((c, src, jaw_weights))
    }
}

/// Axis-aligned bounds of points (zeros for none).
pub fn bounds(points: &[Vec3]) -> (Vec3, Vec3) {
    if points.is_empty() {
        return (Vec3::ZERO, Vec3::ZERO);
    }
    points.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    )
}

/// Area-weighted vertex normals of a triangle mesh; `weld[v]` maps each vertex to the
/// position it shares (so UV seams do not split the shading).
pub(crate) fn vertex_normals(positions: &[Vec3], indices: &[u32], weld: &[u32]) -> Vec<Vec3> {
    let mut acc = vec![Vec3::ZERO; positions.len()];
    for t in indices.chunks_exact(3) {
        let (a, b, c) = (
            positions[t[0] as usize],
            positions[t[1] as usize],
            positions[t[2] as usize],
        );
        let n = (b - a).cross(c - a);
        for &i in t {
            acc[weld[i as usize] as usize] += n;
        }
    }
    (0..positions.len())
        .map(|v| acc[weld[v] as usize].try_normalize().unwrap_or(Vec3::Z))
        .collect()
}

/// Keeps the `MAX_INFLUENCES` largest weights of a vertex, normalised; None if all are zero.
pub(crate) fn top_influences(weights: &[(usize, f32)]) -> Option<([u16; MAX_INFLUENCES], [f32; MAX_INFLUENCES])> {
    let mut w: Vec<(usize, f32)> = weights.iter().copied().filter(|(_, x)| *x > 0.0).collect();
    // Ties broken by joint index so the output does not depend on input order.
    w.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    w.truncate(MAX_INFLUENCES);
    let total: f32 = w.iter().map(|x| x.1).sum();
    if total.is_nan() || total <= 0.0 {
        return None;
    }
    let mut js = [0u16; MAX_INFLUENCES];
    let mut ws = [0f32; MAX_INFLUENCES];
    for (k, (j, x)) in w.iter().enumerate() {
        js[k] = *j as u16;
        ws[k] = x / total;
    }
    Some((js, ws))
}

// ---------------------------------------------------------------------------------------
// The MakeHuman sources.

/// MakeHuman OBJ units are decimetres, Y up, facing +Z; the rig JSON (and we) use metres,
/// Z up, facing −Y: (x, y, z) → (x, −z, y) / 10. The rig's `Root` bone, placed by the
/// mean of two vertices, lands on its `default_position` under this map (tested).
pub(crate) fn rig_from_obj(p: [f32; 3]) -> Vec3 {
    Vec3::new(p[0], -p[2], p[1]) * 0.1
}

/// The OBJ groups that are real surface: the body skin and the two eyeballs. The other
/// `helper-*` groups are fitting proxies (tights, skirt, hair, teeth, lashes) and the
/// `joint-*` groups are cubes marking joints.
const KEPT_GROUPS: [(&str, Surface); 3] = [
    ("body", Surface::Skin),
    ("helper-l-eye", Surface::Eye),
    ("helper-r-eye", Surface::Eye),
];

/// An OBJ face: (position index, uv index or u32::MAX) per corner, 0-based.
pub(crate) type Polygon = Vec<(u32, u32)>;
/// Joint weights of one vertex.
type Influences = Vec<(usize, f32)>;

#[derive(Debug)]
pub(crate) struct Obj {
    pub positions: Vec<[f32; 3]>,
    pub uvs: Vec<[f32; 2]>,
    /// Faces per group: polygons of (position index, uv index or u32::MAX), 0-based.
    pub groups: Vec<(String, Vec<Polygon>)>,
}

fn read_text(path: &Path) -> Result<String, CharacterError> {
    std::fs::read_to_string(path).map_err(|source| CharacterError::Io {
        file: path.display().to_string(),
        source,
    })
}

fn parse_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, CharacterError> {
    let text = read_text(path)?;
    serde_json::from_str(&text).map_err(|e| CharacterError::Parse {
        file: path.display().to_string(),
        line: e.line(),
        message: e.to_string(),
    })
}

pub(crate) fn parse_obj(path: &Path, text: &str) -> Result<Obj, CharacterError> {
    let mut obj = Obj {
        positions: Vec::new(),
        uvs: Vec::new(),
        groups: Vec::new(),
    };
    let mut current: Option<usize> = None;
    for (line_idx, line) in text.lines().enumerate() {
        let err = |message: String| CharacterError::Parse {
            file: path.display().to_string(),
            line: line_idx + 1,
            message,
        };
        let mut it = line.split_ascii_whitespace();
        let Some(tag) = it.next() else { continue };
        let mut floats = |n: usize| -> Result<Vec<f32>, CharacterError> {
            let v: Vec<f32> = it
                .by_ref()
                .take(n)
                .map(|s| s.parse::<f32>())
                .collect::<Result<_, _>>()
                .map_err(|e| err(format!("bad number in `{tag}` line: {e}")))?;
            if v.len() < n || v.iter().any(|x| !x.is_finite()) {
                return Err(err(format!("`{tag}` needs {n} finite numbers")));
            }
            Ok(v)
        };
        match tag {
            "v" => {
                let v = floats(3)?;
                obj.positions.push([v[0], v[1], v[2]]);
            }
            "vt" => {
                let v = floats(2)?;
                obj.uvs.push([v[0], v[1]]);
            }
            "g" | "o" => {
                let name = line[tag.len()..].trim().to_string();
                current = Some(match obj.groups.iter().position(|(n, _)| *n == name) {
                    Some(i) => i,
                    None => {
                        obj.groups.push((name, Vec::new()));
                        obj.groups.len() - 1
                    }
                });
            }
            "f" => {
                let mut poly = Vec::new();
                for corner in it {
                    let mut parts = corner.split('/');
                    let index = |s: Option<&str>, count: usize, what: &str| -> Result<u32, CharacterError> {
                        match s {
                            None | Some("") => Ok(u32::MAX),
                            Some(s) => {
                                let i: i64 = s.parse().map_err(|_| err(format!("bad {what} index `{s}`")))?;
                                // OBJ indices are 1-based; negative ones count from the end.
                                let i = if i < 0 { count as i64 + i } else { i - 1 };
                                if i < 0 || i as usize >= count {
                                    return Err(err(format!("{what} index {s} out of range (1..={count})")));
                                }
                                Ok(i as u32)
                            }
                        }
                    };
                    let v = index(parts.next(), obj.positions.len(), "vertex")?;
                    if v == u32::MAX {
                        return Err(err("face corner without a vertex index".into()));
                    }
                    let t = index(parts.next(), obj.uvs.len(), "texture")?;
                    poly.push((v, t));
                }
                if poly.len() < 3 {
                    return Err(err(format!("face with {} corners", poly.len())));
                }
                let g = match current {
                    Some(g) => g,
                    None => {
                        obj.groups.push((String::new(), Vec::new()));
                        current = Some(obj.groups.len() - 1);
                        obj.groups.len() - 1
                    }
                };
                obj.groups[g].1.push(poly);
            }
            _ => {}
        }
    }
    Ok(obj)
}

#[derive(serde::Deserialize)]
pub(crate) struct RigPoint {
    pub strategy: String,
    pub default_position: [f32; 3],
    #[serde(default)]
    pub vertex_indices: Vec<u32>,
    #[serde(default)]
    pub cube_name: Option<String>,
}

#[derive(serde::Deserialize)]
pub(crate) struct RigBone {
    pub head: RigPoint,
    pub tail: RigPoint,
    pub parent: String,
}

#[derive(serde::Deserialize)]
pub(crate) struct WeightsFile {
    pub weights: HashMap<String, Vec<(u32, f32)>>,
}

/// The game_engine bone that carries each SMPL-X joint (as scripts/gen_rest_skeleton.py).
fn game_engine_bone(joint: usize) -> Option<String> {
    let name = JOINT_NAMES[joint];
    let fixed = [
        ("pelvis", "pelvis"),
        ("left_hip", "thigh_l"),
        ("right_hip", "thigh_r"),
        ("spine1", "spine_01"),
        ("left_knee", "calf_l"),
        ("right_knee", "calf_r"),
        ("spine2", "spine_02"),
        ("left_ankle", "foot_l"),
        ("right_ankle", "foot_r"),
        ("spine3", "spine_03"),
        ("left_foot", "ball_l"),
        ("right_foot", "ball_r"),
        ("neck", "neck_01"),
        ("left_collar", "clavicle_l"),
        ("right_collar", "clavicle_r"),
        ("head", "head"),
        ("left_shoulder", "upperarm_l"),
        ("right_shoulder", "upperarm_r"),
        ("left_elbow", "lowerarm_l"),
        ("right_elbow", "lowerarm_r"),
        ("left_wrist", "hand_l"),
        ("right_wrist", "hand_r"),
    ];
    if let Some((_, b)) = fixed.iter().find(|(j, _)| *j == name) {
        return Some(b.to_string());
    }
    // Fingers: left_index1 → index_01_l.
    let (side, rest) = if let Some(r) = name.strip_prefix("left_") {
        ("l", r)
    } else if let Some(r) = name.strip_prefix("right_") {
        ("r", r)
    } else {
        return None;
    };
    let k = rest.chars().last().filter(|c| c.is_ascii_digit())?;
    let finger = &rest[..rest.len() - 1];
    if ["index", "middle", "pinky", "ring", "thumb"].contains(&finger) {
        Some(format!("{finger}_0{k}_{side}"))
    } else {
        None
    }
}

/// Where a rig point lies on this mesh (its strategy applied to the OBJ), rig coordinates.
fn mesh_point(
    point: &RigPoint,
    obj: &Obj,
    cubes: &HashMap<&str, Vec<u32>>,
    rig_path: &Path,
    bone: &str,
) -> Result<Vec3, CharacterError> {
    let indices: &[u32] = match point.strategy.as_str() {
        "MEAN" => &point.vertex_indices,
        "CUBE" => {
            let name = point.cube_name.as_deref().unwrap_or("");
            cubes.get(name).map(|v| v.as_slice()).ok_or_else(|| {
                CharacterError::invalid(
                    rig_path,
                    format!("bone `{bone}`: cube `{name}` is not a group of base.obj"),
                )
            })?
        }
        // VERTEX and others: fall back to the rig's position (none in the game_engine rig).
        _ => return Ok(Vec3::from(point.default_position)),
    };
    if indices.is_empty() {
        return Ok(Vec3::from(point.default_position));
    }
    let mut sum = Vec3::ZERO;
    for &i in indices {
        let p = obj.positions.get(i as usize).ok_or_else(|| {
            CharacterError::invalid(rig_path, format!("bone `{bone}`: vertex {i} is not in base.obj"))
        })?;
        sum += rig_from_obj(*p);
    }
    Ok(sum / indices.len() as f32)
}

/// World rotations taking the A-posed mesh's bones onto the rest skeleton's (see the
/// module comment). `a` are the mesh's joints, `t` ours; both rig axes.
fn posing_rotations(
    a: &[Vec3; JOINT_COUNT],
    t: &[Vec3; JOINT_COUNT],
    a_head_top: Vec3,
    t_head_top: Vec3,
) -> [Quat; JOINT_COUNT] {
    let j = |name: &str| joint_index(name).unwrap_or(0);
    let mut r = [Quat::IDENTITY; JOINT_COUNT];
    let bone = |from: usize, to: usize| swing(a[to] - a[from], t[to] - t[from]);
    for (joint, child) in [
        ("spine1", "spine2"),
        ("spine2", "spine3"),
        ("spine3", "neck"),
        ("neck", "head"),
        ("left_hip", "left_knee"),
        ("right_hip", "right_knee"),
        ("left_knee", "left_ankle"),
        ("right_knee", "right_ankle"),
        ("left_ankle", "left_foot"),
        ("right_ankle", "right_foot"),
        ("left_collar", "left_shoulder"),
        ("right_collar", "right_shoulder"),
    ] {
        r[j(joint)] = bone(j(joint), j(child));
    }
    r[j("head")] = swing(a_head_top - a[j("head")], t_head_top - t[j("head")]);
    for side in ["left", "right"] {
        let sj = |n: &str| j(&format!("{side}_{n}"));
        // Toes move with the ankle (our skeleton has no toe tip to aim at).
        r[sj("foot")] = r[sj("ankle")];
        // Upper arm: the smallest turn onto the T-pose direction; the forearm is then
        // straightened about the elbow's hinge axis (both directions are ⟂ to it).
        let (sh, el, wr) = (sj("shoulder"), sj("elbow"), sj("wrist"));
        r[sh] = swing(a[el] - a[sh], t[el] - t[sh]);
        r[el] = swing(r[sh] * (a[wr] - a[el]), t[wr] - t[el]) * r[sh];
        // The hand turned rigidly, fingers with it: middle-finger base along the arm,
        // index-to-pinky across, as the rest skeleton's generator does.
        let (m1, i1, p1) = (sj("middle1"), sj("index1"), sj("pinky1"));
        let hand = rotation_between_frames(a[m1] - a[wr], a[i1] - a[p1], t[m1] - t[wr], t[i1] - t[p1]).unwrap_or(r[el]);
        r[wr] = hand;
        for f in ["index", "middle", "pinky", "ring", "thumb"] {
            for k in 1..=3 {
                r[sj(&format!("{f}{k}"))] = hand;
            }
        }
    }
    for name in ["jaw", "left_eye", "right_eye"] {
        r[j(name)] = r[j("head")];
    }
    r
}

fn build_default_human(
    obj: &Obj,
    obj_path: &Path,
    rig: &HashMap<String, RigBone>,
    rig_path: &Path,
    weights: &WeightsFile,
    jaw_weights: &WeightsFile,
) -> Result<(Character, Vec<u32>), CharacterError> {
    let skeleton = Skeleton::rest();
    let head = joint_index("head").unwrap_or(15);
    let jaw = joint_index("jaw").unwrap_or(22);
    let (posing, mapped) = mesh_posing(obj, rig, rig_path, &skeleton, head)?;
    let mut per_vertex = bone_weights_per_vertex(obj.positions.len(), rig, rig_path, &mapped, weights)?;
    move_jaw_share(&mut per_vertex, jaw_weights, head, jaw);
    let split = split_kept_groups(obj, obj_path)?;
    let (positions, joints, ws) = bind_vertices(obj, rig_path, &split, &per_vertex, &posing, [head, jaw])?;
    let n = split.src_vertex.len();
    let weld: Vec<u32> = {
        // The first split vertex of each OBJ position stands for all of them.
        let mut first: HashMap<u32, u32> = HashMap::new();
        (0..n)
            .map(|k| *first.entry(split.src_vertex[k]).or_insert(k as u32))
            .collect()
    };
    let normals = vertex_normals(&positions, &split.indices, &weld);
    let uvs = if split.src_uv.iter().all(|&t| t != u32::MAX) {
        Some(split.src_uv.iter().map(|&t| Vec2::from(obj.uvs[t as usize])).collect())
    } else {
        None
    };
    Ok((
        Character {
            name: "Default human".to_string(),
            positions,
            normals,
            uvs,
            indices: split.indices,
            joints,
            weights: ws,
            rest_joint_positions: posing.rest,
            skeleton,
            submeshes: split.submeshes,
            expressions: None,
            face: None,
            face_error: None,
        },
        split.src_vertex,
    ))
}

/// How the A-posed mesh is posed onto our rest skeleton.
struct Posing {
    /// The mesh's own joints (A-pose), rig axes.
    a_pose: [Vec3; JOINT_COUNT],
    /// Our rest joints (pelvis at the origin).
    rest: [Vec3; JOINT_COUNT],
    /// World rotations taking the mesh's bones onto ours ([`posing_rotations`]).
    rotations: [Quat; JOINT_COUNT],
}

/// The mesh's own joints (the rig's strategies applied to it) and their posing onto
/// `skeleton`'s rest, with the joint each mapped rig bone carries.
fn mesh_posing(
    obj: &Obj,
    rig: &HashMap<String, RigBone>,
    rig_path: &Path,
    skeleton: &Skeleton,
    head: usize,
) -> Result<(Posing, HashMap<String, usize>), CharacterError> {
    let rest = skeleton.rest_positions();
    // Vertices of each joint-marking cube group.
    let mut cubes: HashMap<&str, Vec<u32>> = HashMap::new();
    for (name, faces) in &obj.groups {
        if name.starts_with("joint-") {
            let mut v: Vec<u32> = faces.iter().flatten().map(|c| c.0).collect();
            v.sort_unstable();
            v.dedup();
            cubes.insert(name.as_str(), v);
        }
    }
    // The mesh's own joints (A-pose), from the rig's strategies.
    let mut a = [Vec3::ZERO; JOINT_COUNT];
    let mut mapped: HashMap<String, usize> = HashMap::new();
    for j in 0..JOINT_COUNT {
        let Some(b) = game_engine_bone(j) else { continue };
        let bone = rig.get(&b).ok_or_else(|| {
            CharacterError::invalid(rig_path, format!("no bone `{b}` (for joint {})", JOINT_NAMES[j]))
        })?;
        a[j] = mesh_point(&bone.head, obj, &cubes, rig_path, &b)?;
        mapped.insert(b, j);
    }
    let head_bone = rig
        .get("head")
        .ok_or_else(|| CharacterError::invalid(rig_path, "no bone `head`"))?;
    let a_head_top = mesh_point(&head_bone.tail, obj, &cubes, rig_path, "head")?;
    // Joints the game_engine rig lacks (jaw, eyes) sit rigidly in the head.
    for name in ["jaw", "left_eye", "right_eye"] {
        let jj = joint_index(name).unwrap_or(head);
        a[jj] = a[head] + (rest[jj] - rest[head]);
    }
    let t_head_top = rest[head] + skeleton.head_top_offset();
    let rotations = posing_rotations(&a, &rest, a_head_top, t_head_top);
    Ok((
        Posing {
            a_pose: a,
            rest,
            rotations,
        },
        mapped,
    ))
}

/// The game_engine skin weights per OBJ vertex (of `n_obj`) on our joints: each bone's
/// weight goes to its SMPL-X joint (`mapped`), or its nearest mapped ancestor's (Root,
/// which has none, to the pelvis).
fn bone_weights_per_vertex(
    n_obj: usize,
    rig: &HashMap<String, RigBone>,
    rig_path: &Path,
    mapped: &HashMap<String, usize>,
    weights: &WeightsFile,
) -> Result<Vec<Influences>, CharacterError> {
    let joint_of_bone = |bone: &str| -> usize {
        let mut b = bone;
        for _ in 0..rig.len() + 1 {
            if let Some(&j) = mapped.get(b) {
                return j;
            }
            match rig.get(b) {
                Some(rb) if !rb.parent.is_empty() => b = &rb.parent,
                _ => break,
            }
        }
        0
    };
    let mut per_vertex: Vec<Influences> = vec![Vec::new(); n_obj];
    let mut bone_names: Vec<&String> = weights.weights.keys().collect();
    bone_names.sort(); // deterministic accumulation order
    for name in bone_names {
        let j = joint_of_bone(name);
        for &(v, w) in &weights.weights[name] {
            let v = v as usize;
            if v >= n_obj {
                return Err(CharacterError::invalid(
                    rig_path.with_file_name("weights.game_engine.json").as_path(),
                    format!("bone `{name}`: vertex {v} is not in base.obj ({n_obj} vertices)"),
                ));
            }
            if !(w.is_finite() && w >= 0.0) {
                continue;
            }
            match per_vertex[v].iter_mut().find(|(jj, _)| *jj == j) {
                Some(e) => e.1 += w,
                None => per_vertex[v].push((j, w)),
            }
        }
    }
    Ok(per_vertex)
}

/// The game_engine rig has no jaw: the default rig's jaw weights move that share of
/// each vertex's head weight onto our jaw joint, so S2D's jaw rotations open the mouth.
fn move_jaw_share(per_vertex: &mut [Influences], jaw_weights: &WeightsFile, head: usize, jaw: usize) {
    if let Some(list) = jaw_weights.weights.get("jaw") {
        for &(v, w) in list {
            let Some(vw) = per_vertex.get_mut(v as usize) else {
                continue;
            };
            if let Some(h) = vw.iter().position(|(jj, _)| *jj == head) {
                let moved = w.clamp(0.0, 1.0).min(vw[h].1);
                vw[h].1 -= moved;
                vw.push((jaw, moved));
            }
        }
    }
}

/// The kept groups' triangles over vertices split by (OBJ position, uv).
struct SplitMesh {
    /// The OBJ position of each vertex.
    src_vertex: Vec<u32>,
    /// Its OBJ uv (u32::MAX: none).
    src_uv: Vec<u32>,
    indices: Vec<u32>,
    submeshes: Vec<Submesh>,
    /// Each vertex's group, an index into [`KEPT_GROUPS`].
    surface_of_vertex: Vec<usize>,
}

/// Kept groups → vertices split by (position, uv), triangles fanned from quads.
fn split_kept_groups(obj: &Obj, obj_path: &Path) -> Result<SplitMesh, CharacterError> {
    let mut index_of: HashMap<(u32, u32), u32> = HashMap::new();
    let mut src_vertex: Vec<u32> = Vec::new();
    let mut src_uv: Vec<u32> = Vec::new();
    let mut indices: Vec<u32> = Vec::new();
    let mut submeshes = Vec::new();
    let mut surface_of_vertex: Vec<usize> = Vec::new();
    for (gi, (group, surface)) in KEPT_GROUPS.iter().enumerate() {
        let Some((_, faces)) = obj.groups.iter().find(|(n, _)| n == group) else {
            return Err(CharacterError::invalid(obj_path, format!("no group `{group}`")));
        };
        let first = indices.len() as u32;
        for poly in faces {
            let mut corner_ids = Vec::with_capacity(poly.len());
            for &(v, t) in poly {
                let id = *index_of.entry((v, t)).or_insert_with(|| {
                    src_vertex.push(v);
                    src_uv.push(t);
                    surface_of_vertex.push(gi);
                    (src_vertex.len() - 1) as u32
                });
                corner_ids.push(id);
            }
            for k in 1..corner_ids.len() - 1 {
                indices.extend([corner_ids[0], corner_ids[k], corner_ids[k + 1]]);
            }
        }
        submeshes.push(Submesh {
            name: group.to_string(),
            surface: *surface,
            first_index: first,
            index_count: indices.len() as u32 - first,
        });
    }
    Ok(SplitMesh {
        src_vertex,
        src_uv,
        indices,
        submeshes,
        surface_of_vertex,
    })
}

/// Rest positions, joint indices and weights of the bound vertices.
type BoundVertices = (Vec<Vec3>, Vec<[u16; MAX_INFLUENCES]>, Vec<[f32; MAX_INFLUENCES]>);

/// Each split vertex posed onto our rest skeleton (linear-blend skinning by `posing`)
/// with its top skin influences; `[head, jaw]` are those joints' indices.
fn bind_vertices(
    obj: &Obj,
    rig_path: &Path,
    split: &SplitMesh,
    per_vertex: &[Influences],
    posing: &Posing,
    [head, jaw]: [usize; 2],
) -> Result<BoundVertices, CharacterError> {
    let (a, rot, rest) = (&posing.a_pose, &posing.rotations, &posing.rest);
    let n = split.src_vertex.len();
    let mut positions = Vec::with_capacity(n);
    let mut joints = Vec::with_capacity(n);
    let mut ws = Vec::with_capacity(n);
    for k in 0..n {
        let v = split.src_vertex[k] as usize;
        let p = rig_from_obj(obj.positions[v]);
        // Eyeballs are rigid in the head: the skeleton's eye joints (from the rig's
        // default shape) sit ~3 cm behind this mesh's eyeball centres, so turning them
        // would swing the eyes out of their sockets.
        let (skin_w, pose_w): (Influences, Influences) = match KEPT_GROUPS[split.surface_of_vertex[k]].1 {
            Surface::Eye => (vec![(head, 1.0)], vec![(head, 1.0)]),
            Surface::Skin => {
                let sw = per_vertex[v].clone();
                let pw = sw.iter().map(|&(j, w)| (if j == jaw { head } else { j }, w)).collect();
                (sw, pw)
            }
        };
        let Some((js, wv)) = top_influences(&skin_w) else {
            return Err(CharacterError::invalid(
                rig_path.with_file_name("weights.game_engine.json").as_path(),
                format!("base.obj vertex {v} has no skin weight"),
            ));
        };
        let total: f32 = pose_w.iter().map(|x| x.1).sum();
        let mut q = Vec3::ZERO;
        for &(j, w) in &pose_w {
            q += w / total * (rot[j] * (p - a[j]) + rest[j]);
        }
        positions.push(q);
        joints.push(js);
        ws.push(wv);
    }
    Ok((positions, joints, ws))
}

/// The assets folder of the data root (see [`crate::resources`]).
pub fn default_assets_dir() -> PathBuf {
    crate::resources::assets_dir()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obj_parser_reads_groups_and_rejects_bad_indices() {
        let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\ng body\nf 1/1 2/1 4/1 3/1\n";
        let obj = parse_obj(Path::new("x.obj"), text).unwrap();
        assert_eq!(obj.positions.len(), 4);
        assert_eq!(obj.groups[0].0, "body");
        assert_eq!(obj.groups[0].1[0], vec![(0, 0), (1, 0), (3, 0), (2, 0)]);
        let e = parse_obj(Path::new("x.obj"), "v 0 0 0\nf 1 2 3\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.obj:2") && e.contains("out of range"), "{e}");
        let e = parse_obj(Path::new("x.obj"), "v 0 nan 0\n").unwrap_err().to_string();
        assert!(e.contains("x.obj:1"), "{e}");
    }

    #[test]
    fn obj_to_rig_axes_match_the_rig() {
        // Root's head is the MEAN of two vertices on the floor between the feet: it pins
        // the map. Every other bone head, placed by the rig on a differently shaped body,
        // lands within 8 cm (the A-posed arms differ most; a wrong axis or scale would be decimetres off).
        let obj_path = Path::new("assets/anny/3dobjs/base.obj");
        let rig_path = Path::new("assets/anny/rigs/standard/rig.game_engine.json");
        let obj = parse_obj(obj_path, &read_text(obj_path).unwrap()).unwrap();
        let rig: HashMap<String, RigBone> = parse_json(rig_path).unwrap();
        let mut cubes: HashMap<&str, Vec<u32>> = HashMap::new();
        for (name, faces) in &obj.groups {
            let mut v: Vec<u32> = faces.iter().flatten().map(|c| c.0).collect();
            v.sort_unstable();
            v.dedup();
            cubes.insert(name.as_str(), v);
        }
        let root = &rig["Root"].head;
        let m = mesh_point(root, &obj, &cubes, rig_path, "Root").unwrap();
        assert!(
            (m - Vec3::from(root.default_position)).length() < 1e-3,
            "{m} vs {:?}",
            root.default_position
        );
        for (name, bone) in &rig {
            let m = mesh_point(&bone.head, &obj, &cubes, rig_path, name).unwrap();
            let d = (m - Vec3::from(bone.head.default_position)).length();
            assert!(d < 0.08, "{name}: mesh {m} vs rig {:?}", bone.head.default_position);
        }
    }

    #[test]
    fn top_influences_keeps_four_largest_normalised() {
        let (j, w) = top_influences(&[(1, 0.1), (2, 0.4), (3, 0.2), (4, 0.2), (5, 0.1)]).unwrap();
        assert_eq!(j, [2, 3, 4, 1]);
        assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((w[0] - 0.4 / 0.9).abs() < 1e-6);
        assert!(top_influences(&[(1, 0.0)]).is_none());
    }
}
