//! A user's rig checked before it is used: every problem that would turn into a broken
//! or NaN export is named here (the node, skin or accessor, and what is wrong), instead
//! of surfacing as a glTF validator's hundred errors in our output.

use glam::Mat4;

use crate::export::ExportError;

/// A rig's error, naming the file or take (`what`). Here, not in mod.rs, so the checks
/// need nothing of the loader that calls them.
pub(super) fn rig_err(what: &str, message: impl Into<String>) -> ExportError {
    ExportError::Rig {
        path: what.to_string(),
        message: message.into(),
    }
}

/// Largest translation a node may have, in the rig's units (100 km in metres, 1 km in
/// centimetres: far beyond any character, far below where f32 products overflow).
pub(super) const MAX_TRANSLATION: f32 = 1.0e5;
/// A node's scale per axis must lie within these (a zero scale collapses its subtree;
/// a huge one overflows the bone chain's products).
pub(super) const MIN_SCALE: f32 = 1.0e-4;
pub(super) const MAX_SCALE: f32 = 1.0e4;
/// A stored rotation further than this from unit length is normalised with a warning.
const ROTATION_TOLERANCE: f32 = 1.0e-3;

fn node_name(doc: &gltf::Gltf, i: usize) -> String {
    match doc.nodes().nth(i).and_then(|n| n.name().map(str::to_string)) {
        Some(name) if !name.is_empty() => format!("node {i} `{name}`"),
        _ => format!("node {i}"),
    }
}

/// Checks the node transforms, the hierarchy, the skins and the skinned meshes of `doc`
/// (with `bin`, the GLB's binary chunk). Returns each node's parent, and what the rig
/// can live with (rotations normalised) as warnings.
pub(super) fn check_rig(
    doc: &gltf::Gltf,
    bin: &[u8],
    what: &str,
) -> Result<(Vec<Option<usize>>, Vec<String>), ExportError> {
    let mut warnings = Vec::new();
    for node in doc.nodes() {
        warnings.extend(check_transform(doc, &node, what)?);
    }
    let parent = node_parents(doc, what)?;
    check_buffers(doc, bin, what)?;
    for skin in doc.skins() {
        check_skin(doc, &skin, bin, what)?;
    }
    check_skinned_joints(doc, bin, what)?;
    Ok((parent, warnings))
}

/// The binary chunk as a reader's buffer source (a rig's buffers are all in it: see
/// [`check_buffers`]).
fn chunk_of<'s>(bin: &'s [u8]) -> impl Clone + Fn(gltf::Buffer) -> Option<&'s [u8]> + 's {
    move |b: gltf::Buffer| match b.source() {
        gltf::buffer::Source::Bin => Some(bin),
        gltf::buffer::Source::Uri(_) => None,
    }
}

/// A node's transform within the limits; a warning when its rotation was not unit length.
fn check_transform(doc: &gltf::Gltf, node: &gltf::Node, what: &str) -> Result<Option<String>, ExportError> {
    let name = |i: usize| node_name(doc, i);
    let i = node.index();
    match node.transform() {
        gltf::scene::Transform::Matrix { matrix } => {
            if matrix.iter().flatten().any(|v| !v.is_finite()) {
                return Err(rig_err(
                    what,
                    format!("{}: its `matrix` holds non-finite numbers", name(i)),
                ));
            }
            let m = Mat4::from_cols_array_2d(&matrix);
            // Held to the limits of a TRS node (the export turns an animated bone's
            // matrix into its TRS).
            let (s, _, t) = m.to_scale_rotation_translation();
            if !t.is_finite() || t.abs().max_element() > MAX_TRANSLATION {
                return Err(rig_err(
                    what,
                    format!(
                        "{}: its `matrix` translates by {t:?}, not a finite number within ±{MAX_TRANSLATION}",
                        name(i)
                    ),
                ));
            }
            if !s.is_finite() || s.abs().max_element() > MAX_SCALE {
                return Err(rig_err(
                    what,
                    format!(
                        "{}: its `matrix` scales by {s:?}, outside {MIN_SCALE}–{MAX_SCALE} per axis; apply the scale in your tool (Blender: Apply → Scale)",
                        name(i)
                    ),
                ));
            }
            if m.determinant().abs() < MIN_SCALE.powi(3) {
                return Err(rig_err(
                    what,
                    format!(
                        "{}: its `matrix` is singular (a zero scale); fix the bone's scale in your tool",
                        name(i)
                    ),
                ));
            }
            Ok(None)
        }
        gltf::scene::Transform::Decomposed {
            translation,
            rotation,
            scale,
        } => {
            if translation.iter().any(|v| !v.is_finite() || v.abs() > MAX_TRANSLATION) {
                return Err(rig_err(
                    what,
                    format!(
                        "{}: `translation` {translation:?} is not a finite number within ±{MAX_TRANSLATION}",
                        name(i)
                    ),
                ));
            }
            if scale
                .iter()
                .any(|v| !v.is_finite() || v.abs() < MIN_SCALE || v.abs() > MAX_SCALE)
            {
                return Err(rig_err(
                    what,
                    format!(
                        "{}: `scale` {scale:?} is outside {MIN_SCALE}–{MAX_SCALE} per axis; apply the scale in your tool (Blender: Apply → Scale)",
                        name(i)
                    ),
                ));
            }
            let len = rotation.iter().map(|v| v * v).sum::<f32>().sqrt();
            if !len.is_finite() || len < 1e-6 {
                return Err(rig_err(
                    what,
                    format!(
                        "{}: `rotation` {rotation:?} is not a rotation (zero or non-finite quaternion)",
                        name(i)
                    ),
                ));
            }
            Ok(((len - 1.0).abs() > ROTATION_TOLERANCE).then(|| {
                format!(
                    "{}: `rotation` has length {len:.4}, normalised to a unit quaternion",
                    name(i)
                )
            }))
        }
    }
}

/// Each node's parent: one per node, and no node its own child.
fn node_parents(doc: &gltf::Gltf, what: &str) -> Result<Vec<Option<usize>>, ExportError> {
    let name = |i: usize| node_name(doc, i);
    let mut parent: Vec<Option<usize>> = vec![None; doc.nodes().len()];
    for node in doc.nodes() {
        for c in node.children() {
            let (p, c) = (node.index(), c.index());
            if p == c {
                return Err(rig_err(what, format!("{} lists itself as its own child", name(p))));
            }
            if let Some(other) = parent[c] {
                return Err(rig_err(
                    what,
                    format!(
                        "{} is a child of both {} and {}; a node has one parent",
                        name(c),
                        name(other),
                        name(p)
                    ),
                ));
            }
            parent[c] = Some(p);
        }
    }
    Ok(parent)
}

/// Every buffer is the file's binary chunk, and no longer than it.
fn check_buffers(doc: &gltf::Gltf, bin: &[u8], what: &str) -> Result<(), ExportError> {
    for buf in doc.buffers() {
        if let gltf::buffer::Source::Uri(uri) = buf.source() {
            return Err(rig_err(
                what,
                format!(
                    "buffer {} is the external file `{uri}`, which a .glb rig cannot carry; export the rig as one self-contained .glb",
                    buf.index()
                ),
            ));
        }
        if buf.length() > bin.len() {
            return Err(rig_err(
                what,
                format!(
                    "buffer {} declares {} bytes but the file's binary chunk holds {}; the file is truncated — export it again",
                    buf.index(),
                    buf.length(),
                    bin.len()
                ),
            ));
        }
    }
    Ok(())
}

/// A skin's joints exist, once each; its inverse binds match them and invert.
fn check_skin(doc: &gltf::Gltf, skin: &gltf::Skin, bin: &[u8], what: &str) -> Result<(), ExportError> {
    let name = |i: usize| node_name(doc, i);
    let s = skin.index();
    let joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
    if joints.is_empty() {
        return Err(rig_err(what, format!("skin {s} has no joints")));
    }
    let mut seen = std::collections::HashSet::new();
    for &j in &joints {
        if !seen.insert(j) {
            return Err(rig_err(
                what,
                format!("skin {s} lists {} twice among its joints", name(j)),
            ));
        }
    }
    let Some(acc) = skin.inverse_bind_matrices() else {
        return Ok(());
    };
    if acc.count() != joints.len() {
        return Err(rig_err(
            what,
            format!(
                "skin {s}: its inverseBindMatrices (accessor {}) has {} matrices for {} joints",
                acc.index(),
                acc.count(),
                joints.len()
            ),
        ));
    }
    let ibms: Vec<Mat4> = skin
        .reader(chunk_of(bin))
        .read_inverse_bind_matrices()
        .map(|it| it.map(|m| Mat4::from_cols_array_2d(&m)).collect())
        .ok_or_else(|| {
            rig_err(
                what,
                format!(
                    "skin {s}: its inverseBindMatrices (accessor {}) cannot be read",
                    acc.index()
                ),
            )
        })?;
    for (k, m) in ibms.iter().enumerate() {
        if !m.is_finite() || m.determinant().abs() < 1e-12 {
            return Err(rig_err(
                what,
                format!(
                    "skin {s}: the inverse bind matrix of joint {k} ({}) is {} (accessor {})",
                    name(joints[k]),
                    if m.is_finite() { "singular" } else { "not finite" },
                    acc.index()
                ),
            ));
        }
    }
    Ok(())
}

/// Skinned meshes: every vertex's joint indices within its skin.
fn check_skinned_joints(doc: &gltf::Gltf, bin: &[u8], what: &str) -> Result<(), ExportError> {
    for node in doc.nodes() {
        let (Some(mesh), Some(skin)) = (node.mesh(), node.skin()) else {
            continue;
        };
        let count = skin.joints().len();
        for prim in mesh.primitives() {
            let reader = prim.reader(chunk_of(bin));
            let mut set = 0;
            while let Some(joints) = reader.read_joints(set) {
                if let Some(bad) = joints.into_u16().flatten().find(|&j| j as usize >= count) {
                    return Err(rig_err(
                        what,
                        format!(
                            "mesh {} `{}` (primitive {}): JOINTS_{set} names joint {bad}, but skin {} has {count} joints",
                            mesh.index(),
                            mesh.name().unwrap_or(""),
                            prim.index(),
                            skin.index()
                        ),
                    ));
                }
                set += 1;
            }
        }
    }
    Ok(())
}

/// Nodes parents-first (breadth first from the roots), in time linear in the nodes;
/// `None` when some node is its own ancestor.
pub(super) fn parents_first(parent: &[Option<usize>]) -> Option<Vec<usize>> {
    let n = parent.len();
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (c, p) in parent.iter().enumerate() {
        if let Some(p) = *p {
            children[p].push(c);
        }
    }
    let mut order: Vec<usize> = (0..n).filter(|&i| parent[i].is_none()).collect();
    let mut k = 0;
    while k < order.len() {
        let node = order[k];
        order.extend_from_slice(&children[node]);
        k += 1;
    }
    (order.len() == n).then_some(order)
}
