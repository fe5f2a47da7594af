//! Retargeting a take onto a user's own skinned humanoid (a `.glb`), and exporting that
//! rig animated: its own meshes, skins, materials, textures and extras are kept byte for
//! byte; its animations are replaced by the take.
//!
//! Bones are mapped onto our joints by name patterns ([`BoneMap::auto`]: Hips, Spine,
//! UpperLeg/UpLeg/Thigh, Mixamo's `mixamorig:` names, Unreal's `thigh_l`, Left/Right,
//! L/R, `.L`, `_l` …), into an editable map saved as JSON. The transfer works on world
//! rotations: each mapped rig bone first turns from its own rest pose onto ours (the bone
//! aimed along our bone; pelvis and chest also matched left–right), then takes our joint's
//! world rotation relative to our rest pose (a T-pose with world-aligned frames). Bones
//! left unmapped keep their rest rotation relative to their parent. The pelvis's travel is
//! scaled by the ratio of leg lengths, over the rig's floor, and moves the lowest node
//! above all mapped bones.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use glam::{Mat4, Quat, Vec3};
use serde_json::Value;

use super::gltf::{continuous, gltf_from_moco, key_times, prepared_take, write_file, GltfOptions};
use super::ExportError;
use crate::body::fk::fk_frame;
use crate::body::joint::*;
use crate::body::rotation::{rotation_between_frames, swing};
use crate::body::skeleton::{joint_index, FINGER_JOINTS};
use crate::body::{Skeleton, JOINT_COUNT, JOINT_NAMES, PARENTS};
use crate::motion::Motion;

/// One node of a rig, at rest.
#[derive(Clone, Debug)]
pub struct RigNode {
    pub name: String,
    pub parent: Option<usize>,
    pub translation: Vec3,
    pub rotation: Quat,
    pub scale: Vec3,
    /// Whether some skin uses it as a joint (only joints can be mapped).
    pub is_joint: bool,
}

/// A user's skinned rig, read from a `.glb`.
#[derive(Clone, Debug)]
pub struct Rig {
    /// Where it came from, for messages.
    pub path: String,
    pub nodes: Vec<RigNode>,
    /// Node indices parents-first.
    order: Vec<usize>,
    /// The glTF JSON as read (kept whole so the export loses nothing).
    json: Value,
    /// The GLB's binary chunk.
    bin: Vec<u8>,
}

impl Rig {
    /// Reads a skinned `.glb`.
    pub fn load(path: &Path) -> Result<Rig, ExportError> {
        let bytes = crate::fsio::read_limited(path, crate::limits::MAX_RIG_BYTES)
            .map_err(|e| rig_err(&path.display().to_string(), e.message))?;
        Rig::from_glb_bytes(&bytes, &path.display().to_string())
    }

    /// Parses GLB bytes; `what` names them in errors.
    pub fn from_glb_bytes(bytes: &[u8], what: &str) -> Result<Rig, ExportError> {
        // gltf 1.4 panics on some malformed files (an accessor index out of range in
        // its validation, found by fuzzing): that is an error about the file, not a crash.
        std::panic::catch_unwind(|| Rig::parse_glb(bytes, what)).unwrap_or_else(|_| {
            Err(rig_err(
                what,
                "the glTF reader failed on malformed data; re-export the rig from your tool as .glb",
            ))
        })
    }

    fn parse_glb(bytes: &[u8], what: &str) -> Result<Rig, ExportError> {
        let glb = gltf::binary::Glb::from_slice(bytes).map_err(|e| {
            rig_err(
                what,
                format!("not a binary glTF (.glb) file ({e}); export the rig from your tool as .glb"),
            )
        })?;
        let doc = gltf::Gltf::from_slice(bytes).map_err(|e| rig_err(what, format!("invalid glTF: {e}")))?;
        let json: Value =
            serde_json::from_slice(&glb.json).map_err(|e| rig_err(what, format!("invalid glTF JSON: {e}")))?;
        let bin = glb.bin.map(|b| b.into_owned()).unwrap_or_default();
        let mut nodes: Vec<RigNode> = doc
            .nodes()
            .map(|n| {
                let (t, r, s) = n.transform().decomposed();
                RigNode {
                    name: n.name().unwrap_or("").to_string(),
                    parent: None,
                    translation: Vec3::from(t),
                    rotation: Quat::from_array(r).normalize(),
                    scale: Vec3::from(s),
                    is_joint: false,
                }
            })
            .collect();
        for n in doc.nodes() {
            for c in n.children() {
                nodes[c.index()].parent = Some(n.index());
            }
        }
        if doc.skins().len() == 0 {
            return Err(rig_err(
                what,
                "the file has no skin (no bones bound to a mesh); export a skinned humanoid",
            ));
        }
        for s in doc.skins() {
            for j in s.joints() {
                nodes[j.index()].is_joint = true;
            }
        }
        // Parents first: breadth first from the nodes without a parent.
        let mut order: Vec<usize> = (0..nodes.len()).filter(|&i| nodes[i].parent.is_none()).collect();
        let mut k = 0;
        while k < order.len() {
            let n = order[k];
            order.extend((0..nodes.len()).filter(|&c| nodes[c].parent == Some(n)));
            k += 1;
        }
        if order.len() != nodes.len() {
            return Err(rig_err(what, "the node hierarchy has a cycle"));
        }
        Ok(Rig {
            path: what.to_string(),
            nodes,
            order,
            json,
            bin,
        })
    }

    /// Names of the bones (skin joints), in file order, for a bone-map editor.
    pub fn bone_names(&self) -> Vec<&str> {
        self.nodes
            .iter()
            .filter(|n| n.is_joint)
            .map(|n| n.name.as_str())
            .collect()
    }

    /// The joint node named `name`; an error if none or several are.
    fn bone(&self, name: &str, what: &str) -> Result<usize, ExportError> {
        let found: Vec<usize> = (0..self.nodes.len())
            .filter(|&i| self.nodes[i].is_joint && self.nodes[i].name == name)
            .collect();
        match found.as_slice() {
            [one] => Ok(*one),
            [] => Err(rig_err(
                what,
                format!(
                    "no bone of {} is named `{name}` (bones: {})",
                    self.path,
                    self.bone_names().join(", ")
                ),
            )),
            _ => Err(rig_err(
                what,
                format!(
                    "{} bones are named `{name}` in {}; rename them apart",
                    found.len(),
                    self.path
                ),
            )),
        }
    }

    fn depth(&self, mut n: usize) -> usize {
        let mut d = 0;
        while let Some(p) = self.nodes[n].parent {
            d += 1;
            n = p;
        }
        d
    }

    fn is_ancestor(&self, a: usize, mut n: usize) -> bool {
        while let Some(p) = self.nodes[n].parent {
            if p == a {
                return true;
            }
            n = p;
        }
        false
    }

    /// World matrices with some local rotations and translations replaced.
    pub fn world(&self, rotations: &BTreeMap<usize, Quat>, translations: &BTreeMap<usize, Vec3>) -> Vec<Mat4> {
        let mut w = vec![Mat4::IDENTITY; self.nodes.len()];
        for &i in &self.order {
            let n = &self.nodes[i];
            let r = rotations.get(&i).copied().unwrap_or(n.rotation);
            let t = translations.get(&i).copied().unwrap_or(n.translation);
            let local = Mat4::from_scale_rotation_translation(n.scale, r, t);
            w[i] = match n.parent {
                Some(p) => w[p] * local,
                None => local,
            };
        }
        w
    }
}

fn rig_err(what: &str, message: impl Into<String>) -> ExportError {
    ExportError::Rig {
        path: what.to_string(),
        message: message.into(),
    }
}

/// Which rig bone drives each of our joints: editable, saved with the project as JSON.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BoneMap {
    /// Format version (1).
    pub version: u32,
    /// Our SMPL-X joint name (`pelvis`, `left_hip`, …) → the rig's bone name.
    pub bones: BTreeMap<String, String>,
}

impl BoneMap {
    /// Maps the rig's bones by name patterns. Fails only when no bone looks like the hips;
    /// joints with no matching bone stay unmapped (and their rig bones keep the rest pose).
    pub fn auto(rig: &Rig) -> Result<BoneMap, ExportError> {
        let parsed: Vec<Option<(Side, String)>> = rig
            .nodes
            .iter()
            .map(|n| n.is_joint.then(|| parse_bone_name(&n.name)))
            .collect();
        let mut taken = BTreeSet::new();
        let mut map: BTreeMap<usize, usize> = BTreeMap::new();
        // The shallowest free bone on `side` whose stem is one of `stems` (tried in order),
        // a stem followed by digits counting too (`spine01`, `neck1`).
        let find = |side: Side, stems: &[&str], taken: &BTreeSet<usize>| -> Option<usize> {
            for stem in stems {
                let best = (0..rig.nodes.len())
                    .filter(|i| !taken.contains(i))
                    .filter(|&i| match &parsed[i] {
                        Some((s, st)) => *s == side && stem_matches(st, stem),
                        None => false,
                    })
                    .min_by_key(|&i| (rig.depth(i), i));
                if best.is_some() {
                    return best;
                }
            }
            None
        };
        let assign =
            |joint: usize, bone: Option<usize>, map: &mut BTreeMap<usize, usize>, taken: &mut BTreeSet<usize>| {
                if let Some(b) = bone {
                    map.insert(joint, b);
                    taken.insert(b);
                }
            };
        let pelvis = find(Side::Center, &["hips", "hip", "pelvis"], &taken).ok_or_else(|| {
            rig_err(
                &rig.path,
                format!(
                    "no bone looks like the hips (Hips, Pelvis, mixamorig:Hips …), so the rig cannot be driven; \
                     write a bone map naming its hips bone as `pelvis` (bones: {})",
                    rig.bone_names().join(", ")
                ),
            )
        })?;
        assign(PELVIS, Some(pelvis), &mut map, &mut taken);
        let neck = find(Side::Center, &["neck"], &taken);
        assign(NECK, neck, &mut map, &mut taken);
        let head = find(Side::Center, &["head"], &taken);
        assign(HEAD, head, &mut map, &mut taken);
        assign(JAW, find(Side::Center, &["jaw"], &taken), &mut map, &mut taken);
        // Left joints; each right one is the next index.
        #[rustfmt::skip]
        let sided: [(usize, &[&str]); 9] = [
            (LEFT_HIP, &["upleg", "upperleg", "thigh", "femur", "hip"]),
            (LEFT_KNEE, &["leg", "lowerleg", "knee", "shin", "calf", "tibia"]),
            (LEFT_ANKLE, &["foot", "ankle"]),
            (LEFT_FOOT, &["toebase", "toe", "toes", "ball"]),
            (LEFT_COLLAR, &["shoulder", "clavicle", "collar", "clav"]),
            (LEFT_SHOULDER, &["arm", "upperarm", "uparm", "shldr", "humerus"]),
            (LEFT_ELBOW, &["forearm", "lowerarm", "elbow", "radius"]),
            (LEFT_WRIST, &["hand", "wrist"]),
            (LEFT_EYE, &["eye"]),
        ];
        for (side, offset) in [(Side::Left, 0usize), (Side::Right, 1usize)] {
            for (joint, stems) in sided.iter() {
                let b = find(side, stems, &taken);
                assign(joint + offset, b, &mut map, &mut taken);
            }
        }
        // The spine: the bones between the hips and the neck (or the collar's parent).
        let top = neck.or_else(|| map.get(&LEFT_COLLAR).and_then(|&c| rig.nodes[c].parent));
        if let Some(top) = top {
            let mut chain = Vec::new();
            let mut n = rig.nodes[top].parent;
            while let Some(b) = n {
                if b == pelvis {
                    break;
                }
                chain.push(b);
                n = rig.nodes[b].parent;
            }
            if n == Some(pelvis) {
                chain.reverse();
                let chain: Vec<usize> = chain.into_iter().filter(|b| !taken.contains(b)).collect();
                let k = chain.len();
                let picks: Vec<(usize, usize)> = match k {
                    0 => vec![],
                    1 => vec![(SPINE3, chain[0])],
                    2 => vec![(SPINE1, chain[0]), (SPINE3, chain[1])],
                    _ => vec![(SPINE1, chain[0]), (SPINE2, chain[k / 2]), (SPINE3, chain[k - 1])],
                };
                for (j, b) in picks {
                    assign(j, Some(b), &mut map, &mut taken);
                }
            }
        }
        // Fingers: on each side, each finger's bones ordered from the hand outwards.
        // Index, middle, pinky, ring, thumb: the SMPL-X order from each hand's first finger joint.
        for (side, base) in [(Side::Left, LEFT_INDEX1), (Side::Right, RIGHT_INDEX1)] {
            for (f, names) in [
                (0usize, &["index"][..]),
                (1, &["middle"]),
                (2, &["pinky", "little", "pinkie"]),
                (3, &["ring"]),
                (4, &["thumb"]),
            ] {
                let mut bones: Vec<usize> = (0..rig.nodes.len())
                    .filter(|i| !taken.contains(i))
                    .filter(|&i| match &parsed[i] {
                        Some((s, st)) => *s == side && names.iter().any(|w| is_finger_stem(st, w)),
                        None => false,
                    })
                    .collect();
                bones.sort_by_key(|&i| (rig.depth(i), i));
                for (k, &b) in bones.iter().take(3).enumerate() {
                    assign(base + 3 * f + k, Some(b), &mut map, &mut taken);
                }
            }
        }
        Ok(BoneMap {
            version: 1,
            bones: map
                .into_iter()
                .map(|(j, b)| (JOINT_NAMES[j].to_string(), rig.nodes[b].name.clone()))
                .collect(),
        })
    }

    /// Parses a bone map from JSON; `what` names the source in errors.
    pub fn from_json(text: &str, what: &str) -> Result<BoneMap, ExportError> {
        let map: BoneMap = serde_json::from_str(text).map_err(|e| {
            rig_err(
                what,
                format!("not a bone map ({e}); expected {{\"version\": 1, \"bones\": {{\"pelvis\": \"Hips\", …}}}}"),
            )
        })?;
        if map.version != 1 {
            return Err(rig_err(what, format!("bone map version {} is not 1", map.version)));
        }
        Ok(map)
    }

    /// Reads a bone map file.
    pub fn load(path: &Path) -> Result<BoneMap, ExportError> {
        let what = path.display().to_string();
        let text = crate::fsio::read_text_limited(path, crate::limits::MAX_BONE_MAP_BYTES)
            .map_err(|e| rig_err(&what, e.message))?;
        BoneMap::from_json(&text, &what)
    }

    /// Pretty JSON (keys sorted, so the same map gives the same bytes).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Writes the map as JSON.
    pub fn save(&self, path: &Path) -> Result<(), ExportError> {
        write_file(path, self.to_json().as_bytes())
    }

    /// Our joints that drive no bone.
    pub fn unmapped(&self) -> Vec<&'static str> {
        JOINT_NAMES
            .iter()
            .copied()
            .filter(|n| !self.bones.contains_key(*n))
            .collect()
    }

    /// Checks the map against `rig`: known joint names, existing and unique bones, each
    /// bone used once, the hips mapped. `what` names the map's source in errors.
    pub fn check(&self, rig: &Rig, what: &str) -> Result<(), ExportError> {
        self.resolve(rig, what).map(|_| ())
    }

    /// Our joint index → rig node, checked against the rig.
    fn resolve(&self, rig: &Rig, what: &str) -> Result<BTreeMap<usize, usize>, ExportError> {
        let mut out = BTreeMap::new();
        let mut used: BTreeMap<usize, &str> = BTreeMap::new();
        for (joint, bone) in &self.bones {
            let j = joint_index(joint).ok_or_else(|| {
                rig_err(
                    what,
                    format!("bone map key `{joint}` is not an SMPL-X joint name (pelvis, left_hip, …, right_thumb3)"),
                )
            })?;
            let b = rig.bone(bone, what)?;
            if let Some(other) = used.insert(b, joint) {
                return Err(rig_err(
                    what,
                    format!("bone `{bone}` is mapped twice, to `{other}` and `{joint}`"),
                ));
            }
            out.insert(j, b);
        }
        if !out.contains_key(&0) {
            return Err(rig_err(
                what,
                "the bone map does not name the rig's hips (key `pelvis`)",
            ));
        }
        Ok(out)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Side {
    Left,
    Right,
    Center,
}

/// Splits a bone name into its side and a lowercase stem without separators, filler
/// prefixes (Mixamo's namespace, `Bip01`, `J_Bip`, `DEF-`) or side marks: `mixamorig:LeftUpLeg`
/// → (left, `upleg`), `UpperArm.L`/`UpperArmL`/`upperarm_l` → (left, `upperarm`).
fn parse_bone_name(name: &str) -> (Side, String) {
    let name = name.rsplit(':').next().unwrap_or(name);
    // Tokens: split at separators and at camel-case humps (`UpperArmL` → Upper, Arm, L).
    let chars: Vec<char> = name.chars().collect();
    let mut tokens: Vec<String> = Vec::new();
    let mut cur = String::new();
    for (i, &ch) in chars.iter().enumerate() {
        if !ch.is_ascii_alphanumeric() {
            if !cur.is_empty() {
                tokens.push(std::mem::take(&mut cur));
            }
            continue;
        }
        let prev = if i > 0 { Some(chars[i - 1]) } else { None };
        let next = chars.get(i + 1).copied();
        let hump = ch.is_ascii_uppercase()
            && match prev {
                Some(p) if p.is_ascii_lowercase() || p.is_ascii_digit() => true,
                Some(p) if p.is_ascii_uppercase() => next.is_some_and(|n| n.is_ascii_lowercase()),
                _ => false,
            };
        if hump && !cur.is_empty() {
            tokens.push(std::mem::take(&mut cur));
        }
        cur.push(ch.to_ascii_lowercase());
    }
    if !cur.is_empty() {
        tokens.push(cur);
    }
    let mut side = Side::Center;
    let mut stem = String::new();
    for t in tokens {
        let t = t.strip_prefix("mixamorig").map(str::to_string).unwrap_or(t);
        match t.as_str() {
            "l" | "left" | "lf" if side == Side::Center => side = Side::Left,
            "r" | "right" | "rt" if side == Side::Center => side = Side::Right,
            "" | "bip" | "bip01" | "bip001" | "j" | "def" | "jnt" | "b" => {}
            _ => stem.push_str(&t),
        }
    }
    (side, stem)
}

/// `stem` is `want`, optionally followed by digits.
fn stem_matches(stem: &str, want: &str) -> bool {
    stem.strip_prefix(want)
        .is_some_and(|rest| rest.chars().all(|c| c.is_ascii_digit()))
}

/// A finger bone (`index1`, `handindex2`, `index_01`, `indexproximal`), not a
/// metacarpal, tip or end marker.
fn is_finger_stem(stem: &str, finger: &str) -> bool {
    let s = stem.strip_prefix("hand").unwrap_or(stem);
    let Some(rest) = s.strip_prefix(finger) else {
        return false;
    };
    let rest = rest.strip_prefix("finger").unwrap_or(rest);
    let rest = rest.trim_start_matches(|c: char| c.is_ascii_digit());
    rest.is_empty() || ["proximal", "intermediate", "distal"].contains(&rest)
}

/// Where each of our joints aims when its rig bone is turned onto our rest pose: the
/// first of these joints that is mapped (none: it keeps its parent's correction).
fn aim_targets(j: usize) -> Vec<usize> {
    // Left and right joints alternate (hip, knee, ankle, foot; collar, shoulder, elbow,
    // wrist), so a joint's child on the same side is a fixed step on.
    match j {
        SPINE1 => vec![SPINE2, SPINE3, NECK],
        SPINE2 => vec![SPINE3, NECK],
        NECK => vec![HEAD],
        LEFT_HIP | RIGHT_HIP => vec![j + (LEFT_KNEE - LEFT_HIP)],
        LEFT_KNEE | RIGHT_KNEE => vec![j + (LEFT_ANKLE - LEFT_KNEE)],
        LEFT_ANKLE | RIGHT_ANKLE => vec![j + (LEFT_FOOT - LEFT_ANKLE)],
        LEFT_COLLAR | RIGHT_COLLAR => vec![j + (LEFT_SHOULDER - LEFT_COLLAR)],
        LEFT_SHOULDER | RIGHT_SHOULDER => vec![j + (LEFT_ELBOW - LEFT_SHOULDER)],
        LEFT_ELBOW | RIGHT_ELBOW => vec![j + (LEFT_WRIST - LEFT_ELBOW)],
        LEFT_WRIST => vec![LEFT_MIDDLE1, LEFT_INDEX1, LEFT_RING1],
        RIGHT_WRIST => vec![RIGHT_MIDDLE1, RIGHT_INDEX1, RIGHT_RING1],
        // Finger bases and middles aim at the next bone of their finger.
        _ if FINGER_JOINTS.contains(&j) && (j - FINGER_JOINTS.start) % 3 != 2 => vec![j + 1],
        _ => vec![],
    }
}

/// The take on the rig: per-node local rotations and translations per frame.
#[derive(Clone, Debug)]
pub struct RigAnimation {
    pub fps: f32,
    /// (rig node, local rotation per frame), for every mapped bone.
    pub rotations: Vec<(usize, Vec<Quat>)>,
    /// (rig node, local translation per frame): first the node that carries the pelvis's
    /// travel, then any mapped bone that hangs outside its limb (an IK-style foot under
    /// the armature root), kept at its rest offset from the bone above it in our tree.
    pub translations: Vec<(usize, Vec<Vec3>)>,
    /// Rig world from our world (a rotation): our axes as the rig's rest pose has them.
    pub rig_from_moco: Quat,
    /// Rig units per metre of our skeleton (ratio of leg lengths).
    pub scale: f32,
    /// Height of the rig's floor along its up axis (`rig_from_moco · Z`).
    pub floor: f32,
    /// Our joint → the rig node that follows it.
    pub bones: BTreeMap<usize, usize>,
}

/// Transfers `motion` onto `rig` through `map`, resampled to `options.fps`. World
/// rotations are composed without scale, which is exact for the uniform scales rigs use.
pub fn retarget(rig: &Rig, map: &BoneMap, motion: &Motion, options: &GltfOptions) -> Result<RigAnimation, ExportError> {
    let what = rig.path.clone();
    let bones = map.resolve(rig, &what)?;
    let take = prepared_take(motion, options.fps, options.in_place, &what)?;
    let skeleton = Skeleton::rest();
    let rest = skeleton.rest_positions();
    let rest_world = rig.world(&BTreeMap::new(), &BTreeMap::new());
    let pos = |j: usize| bones.get(&j).map(|&b| rest_world[b].w_axis.truncate());

    // Our axes in the rig's world: up from the hips towards the neck, left across the hips.
    let pelvis_pos = rest_world[bones[&PELVIS]].w_axis.truncate();
    let up_rig = [NECK, SPINE3, HEAD, SPINE2]
        .iter()
        .find_map(|&j| pos(j))
        .map(|p| p - pelvis_pos)
        .filter(|d| d.length() > 1e-6);
    let left_rig = [
        (LEFT_HIP, RIGHT_HIP),
        (LEFT_SHOULDER, RIGHT_SHOULDER),
        (LEFT_COLLAR, RIGHT_COLLAR),
    ]
    .iter()
    .find_map(|&(l, r)| Some(pos(l)? - pos(r)?))
    .filter(|d| d.length() > 1e-6);
    let rig_from_moco = match (up_rig, left_rig) {
        (Some(u), Some(l)) => rotation_between_frames(Vec3::Z, Vec3::X, u, l).unwrap_or_else(gltf_from_moco),
        (Some(u), None) => Quat::from_rotation_arc(Vec3::Z, u.normalize()),
        _ => gltf_from_moco(),
    };
    let b = rig_from_moco;

    // Per joint, the world turn taking the rig bone's rest onto our rest pose.
    let mut correction = [Quat::IDENTITY; JOINT_COUNT];
    for j in 0..JOINT_COUNT {
        let inherited = if j == PELVIS {
            Quat::IDENTITY
        } else {
            correction[PARENTS[j] as usize]
        };
        let Some(pj) = pos(j) else {
            correction[j] = inherited;
            continue;
        };
        let frame = |up: &[usize], pairs: &[(usize, usize)]| -> Option<Quat> {
            let a = up.iter().copied().find(|&a| pos(a).is_some())?;
            let (l, r) = pairs
                .iter()
                .copied()
                .find(|&(l, r)| pos(l).is_some() && pos(r).is_some())?;
            rotation_between_frames(
                pos(a)? - pj,
                pos(l)? - pos(r)?,
                b * (rest[a] - rest[j]),
                b * (rest[l] - rest[r]),
            )
        };
        let aimed = || -> Option<Quat> {
            let a = aim_targets(j).into_iter().find(|&a| pos(a).is_some())?;
            Some(swing(pos(a)? - pj, b * (rest[a] - rest[j])))
        };
        // With nothing to aim at, feet and head keep their rest orientation in the world
        // (a rig stands with feet flat and looks ahead, as ours does; inheriting the shin's
        // straightening would point the toes down); other bones keep it relative to their
        // parent (a hand stays in line with a straightened forearm).
        let unaimed = if matches!(j, LEFT_ANKLE | RIGHT_ANKLE | HEAD) {
            Quat::IDENTITY
        } else {
            inherited
        };
        correction[j] = match j {
            PELVIS => frame(
                &[SPINE1, SPINE2, SPINE3, NECK],
                &[(LEFT_HIP, RIGHT_HIP), (LEFT_SHOULDER, RIGHT_SHOULDER)],
            ),
            SPINE3 => frame(
                &[NECK, HEAD],
                &[(LEFT_COLLAR, RIGHT_COLLAR), (LEFT_SHOULDER, RIGHT_SHOULDER)],
            ),
            _ => None,
        }
        .or_else(aimed)
        .unwrap_or(unaimed);
    }

    // A bone aimed past unmapped joints of ours (the rig's spine has two bones where ours
    // has three) is re-aimed every frame at where that joint is, so it follows the bend.
    let reaim: BTreeMap<usize, usize> = bones
        .keys()
        .filter(|&&j| j != PELVIS && j != SPINE3)
        .filter_map(|&j| {
            let a = aim_targets(j).into_iter().find(|a| bones.contains_key(a))?;
            (PARENTS[a] as usize != j).then_some((j, a))
        })
        .collect();

    // The travel scales by the ratio of leg lengths (the legs are straightened onto ours,
    // so bone lengths, not the rest pose's hip height, say how high the hips ride). It is
    // measured at the leg roots (between the hip joints; the pelvis where they are not
    // mapped), since rigs place their hips bone anywhere above them, and vertically from
    // the ankles: at rest the rig's ankles stand where our scaled ankles stand.
    let up_unit = b * Vec3::Z;
    let rig_leg = |hip: usize, knee: usize, ankle: usize| {
        Some((pos(knee)? - pos(hip)?).length() + (pos(ankle)? - pos(knee)?).length())
    };
    let scale = match (
        rig_leg(LEFT_HIP, LEFT_KNEE, LEFT_ANKLE),
        rig_leg(RIGHT_HIP, RIGHT_KNEE, RIGHT_ANKLE),
    ) {
        (Some(l), Some(r)) => 0.5 * (l + r) / skeleton.leg_length(),
        _ => pelvis_pos.dot(up_unit) / skeleton.rest_pelvis_height(),
    };
    let scale = if scale.is_finite() && scale > 1e-6 { scale } else { 1.0 };
    let standing = Vec3::new(0.0, 0.0, skeleton.rest_pelvis_height());
    let legs_mapped = pos(LEFT_HIP).is_some() && pos(RIGHT_HIP).is_some();
    // Our reference point in a pose, and the rig's in a world.
    let our_ref = |p: &crate::body::Pose| {
        if legs_mapped {
            0.5 * (p.positions[LEFT_HIP] + p.positions[RIGHT_HIP])
        } else {
            p.positions[PELVIS]
        }
    };
    let rig_ref = |w: &[Mat4]| {
        let at = |j: usize| w[bones[&j]].w_axis.truncate();
        if legs_mapped {
            0.5 * (at(LEFT_HIP) + at(RIGHT_HIP))
        } else {
            at(PELVIS)
        }
    };
    let rest_ref_ours = if legs_mapped {
        0.5 * (rest[LEFT_HIP] + rest[RIGHT_HIP]) + standing
    } else {
        standing
    };
    let rest_ref_rig = rig_ref(&rest_world);
    let floor = match (pos(LEFT_ANKLE), pos(RIGHT_ANKLE)) {
        (Some(l), Some(r)) => {
            0.5 * (l + r).dot(up_unit) - scale * (0.5 * (rest[LEFT_ANKLE].z + rest[RIGHT_ANKLE].z) + standing.z)
        }
        _ => rest_ref_rig.dot(up_unit) - scale * rest_ref_ours.z,
    };
    // Where the rig's reference point goes for ours at `p`: its rest spot plus the scaled
    // travel across the floor, at the scaled height above its floor.
    let ref_target = |p: Vec3| {
        let across = rest_ref_rig + scale * (b * (p - rest_ref_ours));
        across + up_unit * (floor + scale * p.z - across.dot(up_unit))
    };

    // The carrier of the travel: the lowest node above (or at) every mapped bone.
    let mut carrier = bones[&PELVIS];
    while !bones.values().all(|&m| m == carrier || rig.is_ancestor(carrier, m)) {
        match rig.nodes[carrier].parent {
            Some(p) => carrier = p,
            None => break,
        }
    }
    let carrier_parent_inv = match rig.nodes[carrier].parent {
        Some(p) => rest_world[p].inverse(),
        None => Mat4::IDENTITY,
    };
    // Mapped bones outside the rig chain of the joint above them in our tree.
    let detached: Vec<(usize, usize)> = bones
        .iter()
        .filter(|(&j, _)| j != PELVIS)
        .filter_map(|(&j, &n)| {
            let mut a = PARENTS[j] as usize;
            while !bones.contains_key(&a) {
                a = PARENTS[a] as usize;
            }
            let above = bones[&a];
            (!rig.is_ancestor(above, n)).then_some((n, above))
        })
        .collect();

    let frames = take.frame_count();
    let mut tracks: BTreeMap<usize, Vec<Quat>> = bones.values().map(|&n| (n, Vec::with_capacity(frames))).collect();
    let mut moves: BTreeMap<usize, Vec<Vec3>> = std::iter::once(carrier)
        .chain(detached.iter().map(|d| d.0))
        .map(|n| (n, Vec::with_capacity(frames)))
        .collect();
    let node_joint: BTreeMap<usize, usize> = bones.iter().map(|(&j, &n)| (n, j)).collect();
    let rest_rot: Vec<Quat> = rest_world
        .iter()
        .map(|w| w.to_scale_rotation_translation().1.normalize())
        .collect();
    for f in 0..frames {
        let pose = fk_frame(&skeleton, take.frame_rotations(f), take.root_translation[f]);
        // World rotations top-down: mapped bones take our joint's; others follow their parent.
        let mut world_rot = vec![Quat::IDENTITY; rig.nodes.len()];
        let mut locals = BTreeMap::new();
        for &n in &rig.order {
            let parent_rot = rig.nodes[n].parent.map(|p| world_rot[p]).unwrap_or(Quat::IDENTITY);
            world_rot[n] = match node_joint.get(&n) {
                Some(&j) => {
                    let ours = match reaim.get(&j) {
                        Some(&a) => {
                            let now = pose.rotations[j] * (rest[a] - rest[j]);
                            swing(now, pose.positions[a] - pose.positions[j]) * pose.rotations[j]
                        }
                        None => pose.rotations[j],
                    };
                    let w = (b * ours * b.conjugate() * correction[j] * rest_rot[n]).normalize();
                    locals.insert(n, (parent_rot.conjugate() * w).normalize());
                    w
                }
                None => (parent_rot * rig.nodes[n].rotation).normalize(),
            };
        }
        // Bones hanging outside their limb, in our tree's order (parents first), each
        // seeing the ones placed before it; the carrier moves them all alike.
        let mut trans = BTreeMap::new();
        for &(n, above) in &detached {
            let world = rig.world(&locals, &trans);
            let want = (world[above] * rest_world[above].inverse()).transform_point3(rest_world[n].w_axis.truncate());
            let parent = rig.nodes[n].parent.map(|p| world[p]).unwrap_or(Mat4::IDENTITY);
            trans.insert(n, parent.inverse().transform_point3(want));
        }
        // Where the reference point lands with the carrier at rest, and where it must be.
        let world = rig.world(&locals, &trans);
        let delta = carrier_parent_inv.transform_vector3(ref_target(our_ref(&pose)) - rig_ref(&world));
        trans.insert(carrier, rig.nodes[carrier].translation + delta);
        for (n, q) in locals {
            if let Some(t) = tracks.get_mut(&n) {
                t.push(q);
            }
        }
        for (n, t) in trans {
            if let Some(m) = moves.get_mut(&n) {
                m.push(t);
            }
        }
    }
    let mut rotations: Vec<(usize, Vec<Quat>)> = tracks.into_iter().collect();
    for (_, t) in rotations.iter_mut() {
        continuous(t);
    }
    let mut translations = vec![(carrier, moves.remove(&carrier).unwrap_or_default())];
    translations.extend(moves);
    Ok(RigAnimation {
        fps: options.fps,
        rotations,
        translations,
        rig_from_moco,
        scale,
        floor,
        bones,
    })
}

/// The GLB of `rig` animated by `motion` through `map` (its own animations replaced).
pub fn retargeted_glb_bytes(
    rig: &Rig,
    map: &BoneMap,
    motion: &Motion,
    options: &GltfOptions,
) -> Result<Vec<u8>, ExportError> {
    let anim = retarget(rig, map, motion, options)?;
    let mut json = rig.json.clone();
    let mut bin = rig.bin.clone();
    strip_animations(&mut json, &mut bin);
    skinned_meshes_to_root(&mut json);
    for n in anim
        .rotations
        .iter()
        .map(|r| r.0)
        .chain(anim.translations.iter().map(|t| t.0))
    {
        trs_instead_of_matrix(&mut json, n);
    }
    append_animation(&mut json, &mut bin, &anim, &options.animation_name);
    // Serialised as read (not through gltf-json's types), so extras and extensions survive.
    let text =
        serde_json::to_vec(&json).map_err(|e| rig_err(&rig.path, format!("cannot serialise the glTF JSON: {e}")))?;
    let bytes = super::gltf::glb_from_json(text, bin, &rig.path)?;
    // What a reader sees must be valid glTF.
    gltf::Gltf::from_slice(&bytes)
        .map_err(|e| rig_err(&rig.path, format!("the animated rig is not valid glTF: {e}")))?;
    Ok(bytes)
}

/// Writes `rig` animated by `motion` as a GLB.
pub fn write_retargeted_glb(
    path: &Path,
    rig: &Rig,
    map: &BoneMap,
    motion: &Motion,
    options: &GltfOptions,
) -> Result<(), ExportError> {
    let bytes = retargeted_glb_bytes(rig, map, motion, options)?;
    write_file(path, &bytes)
}

fn as_index(v: &Value) -> Option<usize> {
    v.as_u64().map(|i| i as usize)
}

/// The elements of array `key` of an object (none when it is absent: indexing a
/// `Value` mutably would insert a `null` there).
fn items_mut<'a>(v: &'a mut Value, key: &str) -> std::slice::IterMut<'a, Value> {
    match v.get_mut(key).and_then(|a| a.as_array_mut()) {
        Some(a) => a.iter_mut(),
        None => [].iter_mut(),
    }
}

/// Accessor indices used by meshes, skins and instancing (everything but animations).
fn accessors_in_use(json: &Value) -> BTreeSet<usize> {
    let mut used = BTreeSet::new();
    let add_map = |m: &Value, used: &mut BTreeSet<usize>| {
        if let Some(o) = m.as_object() {
            used.extend(o.values().filter_map(as_index));
        }
    };
    for mesh in json["meshes"].as_array().into_iter().flatten() {
        for p in mesh["primitives"].as_array().into_iter().flatten() {
            add_map(&p["attributes"], &mut used);
            used.extend(as_index(&p["indices"]));
            for t in p["targets"].as_array().into_iter().flatten() {
                add_map(t, &mut used);
            }
        }
    }
    for s in json["skins"].as_array().into_iter().flatten() {
        used.extend(as_index(&s["inverseBindMatrices"]));
    }
    for n in json["nodes"].as_array().into_iter().flatten() {
        add_map(&n["extensions"]["EXT_mesh_gpu_instancing"]["attributes"], &mut used);
    }
    used
}

/// Extensions whose accessor references [`accessors_in_use`] knows (or that have none).
fn extension_is_understood(name: &str) -> bool {
    name.starts_with("KHR_materials_")
        || name.starts_with("KHR_texture_")
        || name.starts_with("EXT_texture_")
        || [
            "KHR_mesh_quantization",
            "KHR_lights_punctual",
            "KHR_draco_mesh_compression",
            "EXT_mesh_gpu_instancing",
        ]
        .contains(&name)
}

/// Renumbers every `"bufferView": n` in the document.
fn remap_buffer_views(v: &mut Value, map: &BTreeMap<usize, usize>) {
    match v {
        Value::Object(o) => {
            for (k, x) in o.iter_mut() {
                if k == "bufferView" {
                    if let Some(new) = as_index(x).and_then(|i| map.get(&i)) {
                        *x = Value::from(*new);
                    }
                } else {
                    remap_buffer_views(x, map);
                }
            }
        }
        Value::Array(a) => a.iter_mut().for_each(|x| remap_buffer_views(x, map)),
        _ => {}
    }
}

/// Drops the rig's animations and, when every extension it uses is understood, the
/// accessors, buffer views and bytes only they used.
fn strip_animations(json: &mut Value, bin: &mut Vec<u8>) {
    let Some(anims) = json.as_object_mut().and_then(|o| o.remove("animations")) else {
        return;
    };
    let understood = json["extensionsUsed"]
        .as_array()
        .into_iter()
        .flatten()
        .all(|e| e.as_str().is_some_and(extension_is_understood));
    if !understood {
        return;
    }
    let mut candidates = BTreeSet::new();
    for a in anims.as_array().into_iter().flatten() {
        for s in a["samplers"].as_array().into_iter().flatten() {
            candidates.extend(as_index(&s["input"]));
            candidates.extend(as_index(&s["output"]));
        }
    }
    let in_use = accessors_in_use(json);
    let removed: BTreeSet<usize> = candidates.difference(&in_use).copied().collect();
    let accessors = json["accessors"].as_array().cloned().unwrap_or_default();
    let mut accessor_map = BTreeMap::new();
    let mut kept_accessors = Vec::new();
    for (i, a) in accessors.into_iter().enumerate() {
        if !removed.contains(&i) {
            accessor_map.insert(i, kept_accessors.len());
            kept_accessors.push(a);
        }
    }
    // Views still referenced by anything left (accessors, images, extensions).
    json["accessors"] = Value::Array(kept_accessors);
    let mut referenced = BTreeSet::new();
    fn collect(v: &Value, out: &mut BTreeSet<usize>) {
        match v {
            Value::Object(o) => {
                for (k, x) in o {
                    if k == "bufferView" {
                        out.extend(as_index(x));
                    } else {
                        collect(x, out);
                    }
                }
            }
            Value::Array(a) => a.iter().for_each(|x| collect(x, out)),
            _ => {}
        }
    }
    collect(json, &mut referenced);
    let views = json["bufferViews"].as_array().cloned().unwrap_or_default();
    let mut view_map = BTreeMap::new();
    let mut kept_views = Vec::new();
    let mut new_bin = Vec::with_capacity(bin.len());
    for (i, mut v) in views.into_iter().enumerate() {
        if !referenced.contains(&i) {
            continue;
        }
        if as_index(&v["buffer"]) == Some(0) {
            let off = as_index(&v["byteOffset"]).unwrap_or(0);
            let len = as_index(&v["byteLength"]).unwrap_or(0);
            let Some(bytes) = bin.get(off..off + len) else {
                // A view past the buffer: leave everything as it was.
                return;
            };
            while !new_bin.len().is_multiple_of(4) {
                new_bin.push(0);
            }
            v["byteOffset"] = Value::from(new_bin.len());
            new_bin.extend_from_slice(bytes);
        }
        view_map.insert(i, kept_views.len());
        kept_views.push(v);
    }
    json["bufferViews"] = Value::Array(kept_views);
    remap_buffer_views(json, &view_map);
    // Accessor references of meshes, skins and instancing.
    let remap = |x: &mut Value| {
        if let Some(new) = as_index(x).and_then(|i| accessor_map.get(&i)) {
            *x = Value::from(*new);
        }
    };
    let remap_map = |m: &mut Value| {
        if let Some(o) = m.as_object_mut() {
            o.values_mut().for_each(remap);
        }
    };
    for mesh in items_mut(json, "meshes") {
        for p in items_mut(mesh, "primitives") {
            if let Some(a) = p.get_mut("attributes") {
                remap_map(a);
            }
            if let Some(i) = p.get_mut("indices") {
                remap(i);
            }
            for t in items_mut(p, "targets") {
                remap_map(t);
            }
        }
    }
    for s in items_mut(json, "skins") {
        if let Some(i) = s.get_mut("inverseBindMatrices") {
            remap(i);
        }
    }
    for n in items_mut(json, "nodes") {
        if let Some(a) = n.pointer_mut("/extensions/EXT_mesh_gpu_instancing/attributes") {
            remap_map(a);
        }
    }
    *bin = new_bin;
    if let Some(b) = json.pointer_mut("/buffers/0") {
        b["byteLength"] = Value::from(bin.len());
    }
}

/// glTF ignores the transforms above a skinned mesh, so a childless skinned-mesh node
/// under other nodes (which the validator warns about) moves to the scene root, and its
/// own ignored transform goes: nothing changes on screen.
fn skinned_meshes_to_root(json: &mut Value) {
    let count = json["nodes"].as_array().map(|a| a.len()).unwrap_or(0);
    let mut parent = vec![None; count];
    for (i, n) in json["nodes"].as_array().into_iter().flatten().enumerate() {
        for c in n["children"].as_array().into_iter().flatten().filter_map(as_index) {
            if c < count {
                parent[c] = Some(i);
            }
        }
    }
    let top = |mut n: usize| {
        while let Some(p) = parent[n] {
            n = p;
        }
        n
    };
    // Childless nodes are nobody's ancestors, so moving them leaves `parent` right for the rest.
    for i in 0..count {
        let node = &json["nodes"][i];
        let childless = node["children"].as_array().is_none_or(|c| c.is_empty());
        let Some(p) = parent[i] else { continue };
        if node.get("skin").is_none() || node.get("mesh").is_none() || !childless {
            continue;
        }
        let root_of = top(i);
        if let Some(ch) = json["nodes"][p]["children"].as_array_mut() {
            ch.retain(|c| as_index(c) != Some(i));
            if ch.is_empty() {
                if let Some(o) = json["nodes"][p].as_object_mut() {
                    o.remove("children");
                }
            }
        }
        if let Some(o) = json["nodes"][i].as_object_mut() {
            for k in ["translation", "rotation", "scale", "matrix"] {
                o.remove(k);
            }
        }
        for scene in items_mut(json, "scenes") {
            if let Some(nodes) = scene.get_mut("nodes").and_then(|n| n.as_array_mut()) {
                if nodes.iter().any(|n| as_index(n) == Some(root_of)) {
                    nodes.push(Value::from(i));
                }
            }
        }
    }
}

/// Animated nodes may not carry a matrix: replace it by the TRS it holds.
fn trs_instead_of_matrix(json: &mut Value, n: usize) {
    let node = &mut json["nodes"][n];
    let Some(m) = node.get("matrix").and_then(|m| m.as_array()).cloned() else {
        return;
    };
    let cols: Vec<f32> = m.iter().filter_map(|x| x.as_f64()).map(|x| x as f32).collect();
    if cols.len() != 16 {
        return;
    }
    let (s, r, t) = Mat4::from_cols_slice(&cols).to_scale_rotation_translation();
    if let Some(o) = node.as_object_mut() {
        o.remove("matrix");
        o.insert("translation".into(), serde_json::json!(t.to_array()));
        o.insert("rotation".into(), serde_json::json!(r.normalize().to_array()));
        o.insert("scale".into(), serde_json::json!(s.to_array()));
    }
}

/// Appends the take's keys to the buffer and one animation to the document.
fn append_animation(json: &mut Value, bin: &mut Vec<u8>, anim: &RigAnimation, name: &str) {
    if json
        .get("buffers")
        .and_then(|b| b.as_array())
        .is_none_or(|b| b.is_empty())
    {
        json["buffers"] = serde_json::json!([{ "byteLength": 0 }]);
    }
    if json.get("bufferViews").is_none() {
        json["bufferViews"] = serde_json::json!([]);
    }
    if json.get("accessors").is_none() {
        json["accessors"] = serde_json::json!([]);
    }
    let mut add = |json: &mut Value, values: &[f32], type_: &str, width: usize, bounds: bool| -> usize {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let offset = bin.len();
        bin.extend(values.iter().flat_map(|v| v.to_le_bytes()));
        let views = json["bufferViews"].as_array_mut().map(|v| {
            v.push(serde_json::json!({ "buffer": 0, "byteOffset": offset, "byteLength": values.len() * 4 }));
            v.len() - 1
        });
        let mut acc = serde_json::json!({
            "bufferView": views.unwrap_or(0),
            "componentType": 5126,
            "count": values.len() / width,
            "type": type_,
        });
        if bounds {
            let lo = values.iter().copied().fold(f32::INFINITY, f32::min);
            let hi = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            acc["min"] = serde_json::json!([lo]);
            acc["max"] = serde_json::json!([hi]);
        }
        let accessors = json["accessors"].as_array_mut().map(|a| {
            a.push(acc);
            a.len() - 1
        });
        accessors.unwrap_or(0)
    };
    let frames = anim.translations.first().map(|t| t.1.len()).unwrap_or(0);
    let input = add(json, &key_times(frames, anim.fps), "SCALAR", 1, true);
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    for (node, track) in &anim.rotations {
        let v: Vec<f32> = track.iter().flat_map(|q| q.to_array()).collect();
        let out = add(json, &v, "VEC4", 4, false);
        channels.push(serde_json::json!({ "sampler": samplers.len(), "target": { "node": node, "path": "rotation" } }));
        samplers.push(serde_json::json!({ "input": input, "output": out, "interpolation": "LINEAR" }));
    }
    for (node, track) in &anim.translations {
        let v: Vec<f32> = track.iter().flat_map(|t| t.to_array()).collect();
        let out = add(json, &v, "VEC3", 3, false);
        channels
            .push(serde_json::json!({ "sampler": samplers.len(), "target": { "node": node, "path": "translation" } }));
        samplers.push(serde_json::json!({ "input": input, "output": out, "interpolation": "LINEAR" }));
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    json["buffers"][0]["byteLength"] = Value::from(bin.len());
    json["animations"] = serde_json::json!([{ "name": name, "channels": channels, "samplers": samplers }]);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bone_names_parse_across_conventions() {
        let cases = [
            ("mixamorig:LeftUpLeg", Side::Left, "upleg"),
            ("mixamorig:Hips", Side::Center, "hips"),
            ("mixamorig:RightHandIndex1", Side::Right, "handindex1"),
            ("UpperArm.L", Side::Left, "upperarm"),
            ("UpperArmL", Side::Left, "upperarm"),
            ("upperarm_l", Side::Left, "upperarm"),
            ("thigh_r", Side::Right, "thigh"),
            ("Bip01 L Thigh", Side::Left, "thigh"),
            ("J_Bip_R_LowerArm", Side::Right, "lowerarm"),
            ("LThigh", Side::Left, "thigh"),
            ("spine_01", Side::Center, "spine01"),
            ("Root", Side::Center, "root"),
            ("HEAD", Side::Center, "head"),
            ("DEF-forearm.L", Side::Left, "forearm"),
        ];
        for (name, side, stem) in cases {
            assert_eq!(parse_bone_name(name), (side, stem.to_string()), "{name}");
        }
        assert!(stem_matches("spine01", "spine") && !stem_matches("forearm", "arm"));
        assert!(is_finger_stem("handindex1", "index") && is_finger_stem("index", "index"));
        assert!(!is_finger_stem("indexmetacarpal", "index") && !is_finger_stem("index1end", "index"));
    }
}
