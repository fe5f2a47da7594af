//! A user-supplied SMPL-X body model (`SMPLX_NEUTRAL.npz`, `_MALE`, `_FEMALE`; never
//! shipped — its licence forbids redistribution) as a [`Character`]: the template mesh,
//! its joints from `J_regressor`, its skin weights and its expression blend shapes (so
//! S2D's expression coefficients animate the face).
//!
//! SMPL-X is Y-up and faces +Z; we are Z-up facing −Y: positions and offsets go through
//! [`z_up_from_y_up`], the same change of axes BEAT2 motions get, and the mesh is moved
//! so the pelvis joint is at the origin. SMPL-X's rest joint frames are world-aligned like
//! ours, so our local rotations pose it unchanged (on its own skeleton, which differs a
//! little from [`crate::body::Skeleton::rest`]). Shape coefficients are left at zero (the
//! template body); pose correctives (`posedirs`) are not applied.

use std::path::Path;

use glam::Vec3;

use super::character::{
    top_influences, vertex_normals, BlendShapes, Character, CharacterError, Submesh, Surface, MAX_INFLUENCES,
};
use super::npy::{read_npz, z_up_from_y_up, NpyArray};
use super::skeleton::{Skeleton, JOINT_COUNT, PARENTS};

/// The expression coefficients S2D drives (FLAME/SMPL-X: 100, older files 10).
const MAX_EXPRESSIONS: usize = 100;

impl Character {
    /// A user's SMPL-X model file (`SMPLX_NEUTRAL.npz` etc.), see [`load_smplx_npz`].
    pub fn from_smplx_npz(path: &Path) -> Result<Character, CharacterError> {
        load_smplx_npz(path)
    }
}

/// Loads an SMPL-X `.npz` model as a character on its own rest skeleton.
pub fn load_smplx_npz(path: &Path) -> Result<Character, CharacterError> {
    let bad = |m: String| CharacterError::invalid(path, m);
    if !path.is_file() {
        return Err(CharacterError::Io {
            file: path.display().to_string(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    let arrays = read_npz(
        path,
        &[
            "v_template",
            "f",
            "J_regressor",
            "weights",
            "shapedirs",
            "kintree_table",
        ],
    )
    .map_err(|e| CharacterError::Invalid {
        file: path.display().to_string(),
        message: format!("cannot read the SMPL-X model: {e}"),
    })?;
    let get = |name: &str, what: &str| -> Result<&NpyArray, CharacterError> {
        arrays.iter().find(|(n, _)| n == name).map(|(_, a)| a).ok_or_else(|| {
            bad(format!(
                "no `{name}` array ({what}); is this an SMPL-X model file (SMPLX_NEUTRAL.npz)?"
            ))
        })
    };
    let v_template = get("v_template", "template vertices, V × 3")?;
    if v_template.shape.len() != 2 || v_template.shape[1] != 3 || v_template.shape[0] == 0 {
        return Err(bad(format!(
            "`v_template` has shape {:?}, expected [V, 3]",
            v_template.shape
        )));
    }
    let n = v_template.shape[0];
    let faces = get("f", "triangles, F × 3")?;
    if faces.shape.len() != 2 || faces.shape[1] != 3 || faces.shape[0] == 0 {
        return Err(bad(format!("`f` has shape {:?}, expected [F, 3]", faces.shape)));
    }
    let regressor = get("J_regressor", "joint regressor, 55 × V")?;
    if regressor.shape != [JOINT_COUNT, n] {
        return Err(bad(format!(
            "`J_regressor` has shape {:?}, expected [{JOINT_COUNT}, {n}] (SMPL-X's 55 joints)",
            regressor.shape
        )));
    }
    let weights = get("weights", "skin weights, V × 55")?;
    if weights.shape != [n, JOINT_COUNT] {
        return Err(bad(format!(
            "`weights` has shape {:?}, expected [{n}, {JOINT_COUNT}]",
            weights.shape
        )));
    }
    let kintree = get("kintree_table", "parents and joints, 2 × 55")?;
    if kintree.shape != [2, JOINT_COUNT] {
        return Err(bad(format!(
            "`kintree_table` has shape {:?}, expected [2, {JOINT_COUNT}]",
            kintree.shape
        )));
    }
    check_kintree(kintree, path)?;
    if let Some(i) = v_template.data.iter().position(|x| !x.is_finite()) {
        return Err(bad(format!("`v_template` vertex {} is not finite", i / 3)));
    }
    if let Some(i) = weights.data.iter().position(|x| !x.is_finite()) {
        return Err(bad(format!("`weights` vertex {} is not finite", i / JOINT_COUNT)));
    }

    let axes = z_up_from_y_up();
    let vec3 = |d: &[f64], i: usize| Vec3::new(d[3 * i] as f32, d[3 * i + 1] as f32, d[3 * i + 2] as f32);
    let template: Vec<Vec3> = (0..n).map(|v| axes * vec3(&v_template.data, v)).collect();
    // Joints: J = J_regressor · template.
    let joints = regress_joints(regressor, &template, path)?;
    let origin = joints[0];
    let mut offsets = [Vec3::ZERO; JOINT_COUNT];
    for j in 1..JOINT_COUNT {
        offsets[j] = joints[j] - joints[PARENTS[j] as usize];
    }
    let skeleton = Skeleton { offsets };
    let rest_joint_positions = skeleton.rest_positions();
    let positions: Vec<Vec3> = template.iter().map(|p| *p - origin).collect();

    let indices = triangle_indices(faces, n, path)?;
    let (skin_joints, skin_weights) = skin_of(weights, n, path)?;
    let expressions = match arrays.iter().find(|(name, _)| name == "shapedirs") {
        None => None,
        Some((_, dirs)) => Some(expression_shapes(dirs, n, &axes).map_err(bad)?),
    };
    let weld: Vec<u32> = (0..n as u32).collect();
    let normals = vertex_normals(&positions, &indices, &weld);
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "SMPL-X".to_string());
    Ok(Character {
        name,
        positions,
        normals,
        uvs: None,
        submeshes: vec![Submesh {
            name: "body".to_string(),
            surface: Surface::Skin,
            first_index: 0,
            index_count: indices.len() as u32,
        }],
        indices,
        joints: skin_joints,
        weights: skin_weights,
        skeleton,
        rest_joint_positions,
        expressions,
        face: None,
        face_error: None,
    })
}

/// J = J_regressor · template (in f64: rows hold thousands of small weights).
fn regress_joints(regressor: &NpyArray, template: &[Vec3], path: &Path) -> Result<[Vec3; JOINT_COUNT], CharacterError> {
    let bad = |m: String| CharacterError::invalid(path, m);
    let n = template.len();
    let mut joints = [Vec3::ZERO; JOINT_COUNT];
    for (j, joint) in joints.iter_mut().enumerate() {
        let row = &regressor.data[j * n..(j + 1) * n];
        let mut acc = [0f64; 3];
        let mut total = 0f64;
        for (v, &w) in row.iter().enumerate() {
            if w != 0.0 {
                total += w;
                let p = template[v];
                acc[0] += w * p.x as f64;
                acc[1] += w * p.y as f64;
                acc[2] += w * p.z as f64;
            }
        }
        if !(total.is_finite() && total.abs() > 1e-6) {
            return Err(bad(format!("`J_regressor` row {j} has no weight (sum {total})")));
        }
        *joint = Vec3::new(acc[0] as f32, acc[1] as f32, acc[2] as f32);
    }
    Ok(joints)
}

/// The model's joint tree is SMPL-X's: every joint's parent as in [`PARENTS`].
fn check_kintree(kintree: &NpyArray, path: &Path) -> Result<(), CharacterError> {
    let bad = |m: String| CharacterError::invalid(path, m);
    for j in 1..JOINT_COUNT {
        let parent = kintree.data[j];
        if parent != PARENTS[j] as f64 || kintree.data[JOINT_COUNT + j] != j as f64 {
            return Err(bad(format!(
                "`kintree_table` gives joint {j} the parent {parent}, SMPL-X's tree has {} (not an SMPL-X model?)",
                PARENTS[j]
            )));
        }
    }
    Ok(())
}

/// The triangles' vertex indices, each a whole number in 0..n.
fn triangle_indices(faces: &NpyArray, n: usize, path: &Path) -> Result<Vec<u32>, CharacterError> {
    let bad = |m: String| CharacterError::invalid(path, m);
    let mut indices = Vec::with_capacity(faces.data.len());
    for (i, &x) in faces.data.iter().enumerate() {
        if !(x >= 0.0 && (x as usize) < n && x.fract() == 0.0) {
            return Err(bad(format!(
                "`f` triangle {}: vertex index {x} is not in 0..{n}",
                i / 3
            )));
        }
        indices.push(x as u32);
    }
    Ok(indices)
}

/// Each vertex's strongest joint influences.
#[allow(clippy::type_complexity)]
fn skin_of(
    weights: &NpyArray,
    n: usize,
    path: &Path,
) -> Result<(Vec<[u16; MAX_INFLUENCES]>, Vec<[f32; MAX_INFLUENCES]>), CharacterError> {
    let bad = |m: String| CharacterError::invalid(path, m);
    let mut skin_joints = Vec::with_capacity(n);
    let mut skin_weights = Vec::with_capacity(n);
    for v in 0..n {
        let row: Vec<(usize, f32)> = (0..JOINT_COUNT)
            .map(|j| (j, weights.data[v * JOINT_COUNT + j] as f32))
            .collect();
        let (js, ws) = top_influences(&row).ok_or_else(|| bad(format!("`weights`: vertex {v} has no weight")))?;
        skin_joints.push(js);
        skin_weights.push(ws);
    }
    Ok((skin_joints, skin_weights))
}

/// The expression part of `shapedirs` (V × 3 × (betas + expressions)): SMPL-X 2020 files
/// have 300 shape + 100 expression directions, the older ones 10 + 10.
fn expression_shapes(dirs: &NpyArray, n: usize, axes: &glam::Quat) -> Result<BlendShapes, String> {
    if dirs.shape.len() != 3 || dirs.shape[0] != n || dirs.shape[1] != 3 {
        return Err(format!("`shapedirs` has shape {:?}, expected [{n}, 3, K]", dirs.shape));
    }
    let k = dirs.shape[2];
    let betas = match k {
        20 => 10,
        k if k > 300 => 300,
        _ => {
            return Err(format!(
                "`shapedirs` has {k} directions; expected 20 (10 shape + 10 expression) or 400 (300 + 100)"
            ))
        }
    };
    let count = (k - betas).min(MAX_EXPRESSIONS);
    let mut offsets = vec![Vec3::ZERO; count * n];
    for v in 0..n {
        for c in 0..count {
            let at = |axis: usize| dirs.data[(v * 3 + axis) * k + betas + c] as f32;
            let d = Vec3::new(at(0), at(1), at(2));
            if !d.is_finite() {
                return Err(format!("`shapedirs` vertex {v}, expression {c} is not finite"));
            }
            offsets[c * n + v] = *axes * d;
        }
    }
    Ok(BlendShapes { count, offsets })
}
