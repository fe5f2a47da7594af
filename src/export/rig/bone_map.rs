//! Which rig bone drives each of our joints: matched by name patterns across naming
//! conventions (Mixamo, Unreal, Blender, Biped, VRM), checked, saved as JSON.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use super::{rig_err, Rig};
use crate::body::joint::*;
use crate::body::skeleton::joint_index;
use crate::body::JOINT_NAMES;
use crate::export::gltf::write_file;
use crate::export::ExportError;

/// Which rig bone drives each of our joints: editable, saved with the project as JSON.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BoneMap {
    /// Format version (1).
    pub version: u32,
    /// Our SMPL-X joint name (`pelvis`, `left_hip`, …) → the rig's bone name.
    #[serde(deserialize_with = "unique_keys")]
    pub bones: BTreeMap<String, String>,
}

const TWICE: &str = "is mapped twice";

/// A JSON object into a map, refusing a key given twice: serde's maps keep the last one,
/// which would silently drop what the user wrote first. serde_json adds the line.
fn unique_keys<'de, D: serde::Deserializer<'de>>(d: D) -> Result<BTreeMap<String, String>, D::Error> {
    struct Unique;
    impl<'de> serde::de::Visitor<'de> for Unique {
        type Value = BTreeMap<String, String>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("an object of joint name → bone name")
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(self, mut access: A) -> Result<Self::Value, A::Error> {
            let mut out = BTreeMap::new();
            while let Some((joint, bone)) = access.next_entry::<String, String>()? {
                if let Some(first) = out.get(&joint) {
                    return Err(serde::de::Error::custom(format!(
                        "joint `{joint}` {TWICE} (to `{first}` and to `{bone}`); keep one"
                    )));
                }
                out.insert(joint, bone);
            }
            Ok(out)
        }
    }
    d.deserialize_map(Unique)
}

impl BoneMap {
    /// Maps the rig's bones by name patterns. Fails only when no bone looks like the hips;
    /// joints with no matching bone stay unmapped (and their rig bones keep the rest pose).
    /// Each step takes only bones the earlier ones left free, so the order is the priority.
    pub fn auto(rig: &Rig) -> Result<BoneMap, ExportError> {
        let mut m = AutoMap::new(rig);
        let pelvis = m.find(Side::Center, &["hips", "hip", "pelvis"]).ok_or_else(|| {
            rig_err(
                &rig.path,
                format!(
                    "no bone looks like the hips (Hips, Pelvis, mixamorig:Hips …), so the rig cannot be driven; \
                     write a bone map naming its hips bone as `pelvis` (bones: {})",
                    rig.bone_names().join(", ")
                ),
            )
        })?;
        m.assign(PELVIS, Some(pelvis));
        let neck = m.find(Side::Center, &["neck"]);
        m.assign(NECK, neck);
        let head = m.find(Side::Center, &["head"]);
        m.assign(HEAD, head);
        let jaw = m.find(Side::Center, &["jaw"]);
        m.assign(JAW, jaw);
        m.map_limbs();
        m.map_spine(pelvis, neck);
        m.map_fingers();
        Ok(m.into_bone_map())
    }

    /// Parses a bone map from JSON; `what` names the source in errors.
    pub fn from_json(text: &str, what: &str) -> Result<BoneMap, ExportError> {
        let map: BoneMap = serde_json::from_str(text).map_err(|e| match e.classify() {
            // A joint given twice is a bone map, with one wrong entry: say which, and its line.
            serde_json::error::Category::Data if e.to_string().contains(TWICE) => {
                rig_err(what, format!("bone map: {e}"))
            }
            _ => rig_err(
                what,
                format!("not a bone map ({e}); expected {{\"version\": 1, \"bones\": {{\"pelvis\": \"Hips\", …}}}}"),
            ),
        })?;
        if map.version != 1 {
            return Err(rig_err(what, format!("bone map version {} is not 1", map.version)));
        }
        // An empty map used to mean "match by name" without a word; a user who passed a
        // file meant their own mapping.
        if map.bones.is_empty() {
            return Err(rig_err(
                what,
                "the bone map's `bones` is empty: name at least the hips (\"pelvis\": \"Hips\"), \
                 or leave out --bone-map to match the rig's bones by name",
            ));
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
    pub(super) fn resolve(&self, rig: &Rig, what: &str) -> Result<BTreeMap<usize, usize>, ExportError> {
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

/// [`BoneMap::auto`] under way: each joint mapped so far and the bones it took.
struct AutoMap<'r> {
    rig: &'r Rig,
    /// Each node's side and stem; `None` for nodes that are not joints.
    parsed: Vec<Option<(Side, String)>>,
    taken: BTreeSet<usize>,
    /// Our joint index → rig node.
    map: BTreeMap<usize, usize>,
}

impl<'r> AutoMap<'r> {
    fn new(rig: &'r Rig) -> Self {
        let parsed = rig
            .nodes
            .iter()
            .map(|n| n.is_joint.then(|| parse_bone_name(&n.name)))
            .collect();
        AutoMap {
            rig,
            parsed,
            taken: BTreeSet::new(),
            map: BTreeMap::new(),
        }
    }

    /// The shallowest free bone on `side` whose stem is one of `stems` (tried in order),
    /// a stem followed by digits counting too (`spine01`, `neck1`).
    fn find(&self, side: Side, stems: &[&str]) -> Option<usize> {
        for stem in stems {
            let best = (0..self.rig.nodes.len())
                .filter(|i| !self.taken.contains(i))
                .filter(|&i| match &self.parsed[i] {
                    Some((s, st)) => *s == side && stem_matches(st, stem),
                    None => false,
                })
                .min_by_key(|&i| (self.rig.depth(i), i));
            if best.is_some() {
                return best;
            }
        }
        None
    }

    fn assign(&mut self, joint: usize, bone: Option<usize>) {
        if let Some(b) = bone {
            self.map.insert(joint, b);
            self.taken.insert(b);
        }
    }

    /// Legs, arms and eyes: every left joint, then every right one.
    fn map_limbs(&mut self) {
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
                let b = self.find(side, stems);
                self.assign(joint + offset, b);
            }
        }
    }

    /// The spine: the bones between the hips and the neck (or the collar's parent).
    fn map_spine(&mut self, pelvis: usize, neck: Option<usize>) {
        let rig = self.rig;
        let top = neck.or_else(|| self.map.get(&LEFT_COLLAR).and_then(|&c| rig.nodes[c].parent));
        let Some(top) = top else {
            return;
        };
        let mut chain = Vec::new();
        let mut n = rig.nodes[top].parent;
        while let Some(b) = n {
            if b == pelvis {
                break;
            }
            chain.push(b);
            n = rig.nodes[b].parent;
        }
        if n != Some(pelvis) {
            return;
        }
        chain.reverse();
        let chain: Vec<usize> = chain.into_iter().filter(|b| !self.taken.contains(b)).collect();
        let k = chain.len();
        let picks: Vec<(usize, usize)> = match k {
            0 => vec![],
            1 => vec![(SPINE3, chain[0])],
            2 => vec![(SPINE1, chain[0]), (SPINE3, chain[1])],
            _ => vec![(SPINE1, chain[0]), (SPINE2, chain[k / 2]), (SPINE3, chain[k - 1])],
        };
        for (j, b) in picks {
            self.assign(j, Some(b));
        }
    }

    /// Fingers: on each side, each finger's bones ordered from the hand outwards.
    fn map_fingers(&mut self) {
        // Index, middle, pinky, ring, thumb: the SMPL-X order from each hand's first finger joint.
        for (side, base) in [(Side::Left, LEFT_INDEX1), (Side::Right, RIGHT_INDEX1)] {
            for (f, names) in [
                (0usize, &["index"][..]),
                (1, &["middle"]),
                (2, &["pinky", "little", "pinkie"]),
                (3, &["ring"]),
                (4, &["thumb"]),
            ] {
                let mut bones: Vec<usize> = (0..self.rig.nodes.len())
                    .filter(|i| !self.taken.contains(i))
                    .filter(|&i| match &self.parsed[i] {
                        Some((s, st)) => *s == side && names.iter().any(|w| is_finger_stem(st, w)),
                        None => false,
                    })
                    .collect();
                bones.sort_by_key(|&i| (self.rig.depth(i), i));
                for (k, &b) in bones.iter().take(3).enumerate() {
                    self.assign(base + 3 * f + k, Some(b));
                }
            }
        }
    }

    fn into_bone_map(self) -> BoneMap {
        BoneMap {
            version: 1,
            bones: self
                .map
                .into_iter()
                .map(|(j, b)| (JOINT_NAMES[j].to_string(), self.rig.nodes[b].name.clone()))
                .collect(),
        }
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
