//! Retargeting BVH motion onto the SMPL-X skeleton (Bandai's 22-joint skeleton, CMU's
//! DAZ-style 43-joint one, Mixamo-like names).
//!
//! Source rest poses differ wildly (Bandai's bones all lie along their parents' X axes),
//! so rotations are not copied. Each bone of ours is instead aimed along the source's
//! bone between the same landmarks, as the smallest turn from its parent's frame
//! (`swing`), which cannot twist or flip a limb; the pelvis and chest take full frames
//! from two directions (left–right and up); wrists, head and toes keep the source's
//! rotation relative to their parent. The root is scaled by the ratio of leg lengths
//! and the clip is put on the ground.

use glam::{Quat, Vec3};

use super::bvh::{Bvh, BvhPose};
use super::{Motion, MotionError, EXPRESSION_COUNT};
use crate::body::rotation::{rotation_between_frames, swing};
use crate::body::{Skeleton, JOINT_COUNT, PARENTS};

/// A point of the source skeleton: a joint or the End Site below a joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Landmark {
    Joint(usize),
    EndSite(usize),
}

/// Source landmarks for one side's limbs.
#[derive(Clone, Copy, Debug)]
pub struct SideMap {
    pub hip: usize,
    pub knee: usize,
    pub ankle: usize,
    pub toe: Landmark,
    /// The source's toe joint, if it has one (its rotation drives our foot joint).
    pub toe_joint: Option<usize>,
    pub collar: Option<usize>,
    pub shoulder: usize,
    pub elbow: usize,
    pub wrist: usize,
}

/// Which source joints play which role.
#[derive(Clone, Copy, Debug)]
pub struct SourceMap {
    pub pelvis: usize,
    pub spine: usize,
    pub chest: usize,
    pub neck: usize,
    pub head: usize,
    pub left: SideMap,
    pub right: SideMap,
}

/// Axis pointing up in the source file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpAxis {
    Y,
    Z,
    /// Decided from the first frame (head above feet).
    Auto,
}

fn normalize_name(name: &str) -> String {
    let lower = name.to_ascii_lowercase();
    let lower = lower.rsplit(':').next().unwrap_or(&lower).to_string();
    lower
        .replace("mixamorig", "")
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .collect()
}

/// Candidate names per role; `{s}` is `l`/`r`, `{side}` is `left`/`right`.
#[rustfmt::skip]
const HIP: &[&str] = &["upperleg{s}", "{s}thigh", "{side}upleg", "thigh{s}", "{side}hip", "{side}thigh", "{s}upleg", "{side}upperleg", "{s}femur"];
#[rustfmt::skip]
const KNEE: &[&str] = &["lowerleg{s}", "{s}shin", "{side}leg", "calf{s}", "{side}knee", "{side}shin", "{s}leg", "{side}lowerleg", "{s}tibia"];
const ANKLE: &[&str] = &["foot{s}", "{s}foot", "{side}foot", "{side}ankle", "ankle{s}"];
#[rustfmt::skip]
const TOE: &[&str] = &["toes{s}", "{s}toe", "{side}toebase", "ball{s}", "{side}toe", "toebase{s}", "{s}toebase", "{side}toes", "{s}toes"];
#[rustfmt::skip]
const COLLAR: &[&str] = &["shoulder{s}", "{s}collar", "{side}shoulder", "clavicle{s}", "{side}collar", "{side}clavicle", "{s}clavicle"];
#[rustfmt::skip]
const SHOULDER: &[&str] = &["upperarm{s}", "{s}shldr", "{side}arm", "{side}upperarm", "{s}uparm", "{side}uparm", "{s}arm", "{s}humerus"];
#[rustfmt::skip]
const ELBOW: &[&str] = &["lowerarm{s}", "{s}forearm", "{side}forearm", "{side}lowerarm", "{side}elbow", "forearm{s}", "{s}radius"];
const WRIST: &[&str] = &[
    "{s}wrist",
    "hand{s}",
    "{s}hand",
    "{side}hand",
    "{side}wrist",
    "wrist{s}",
];

impl SourceMap {
    /// Maps a BVH skeleton's joints by name patterns; the error lists what is missing.
    pub fn from_names(bvh: &Bvh) -> Result<SourceMap, MotionError> {
        let names: Vec<String> = bvh.joints.iter().map(|j| normalize_name(&j.name)).collect();
        let mut missing = Vec::new();
        let find = |patterns: &[&str], side: Option<(&str, &str)>| -> Option<usize> {
            for p in patterns {
                let want = match side {
                    Some((s, full)) => p.replace("{side}", full).replace("{s}", s),
                    None => p.to_string(),
                };
                if let Some(i) = names.iter().position(|n| *n == want) {
                    return Some(i);
                }
            }
            None
        };
        let mut need = |role: &str, found: Option<usize>| -> usize {
            found.unwrap_or_else(|| {
                missing.push(role.to_string());
                0
            })
        };
        let pelvis = need("pelvis/hips", find(&["hips", "hip", "pelvis"], None));
        let spine = need(
            "spine",
            find(&["spine", "abdomen", "spine01", "lowerback", "spine1"], None),
        );
        let neck = need("neck", find(&["neck", "neck01", "neck1", "lowerneck"], None));
        let head = need("head", find(&["head"], None));
        let side = |s: &str, full: &str, missing: &mut Vec<String>| -> SideMap {
            let sd = Some((s, full));
            let mut need = |role: &str, found: Option<usize>| -> usize {
                found.unwrap_or_else(|| {
                    missing.push(format!("{full} {role}"));
                    0
                })
            };
            // SMPL(-X) names, as our own BVH export writes them, mean other bones by
            // the same words: `shoulder` is the upper arm (Mixamo's is the collar)
            // and `foot` the toes (elsewhere the ankle).
            let smpl = find(&["{side}collar"], sd).is_some() && find(&["{side}ankle"], sd).is_some();
            let pick = |smpl_name: &str, others: &[&str]| match smpl {
                true => find(&[smpl_name], sd).or_else(|| find(others, sd)),
                false => find(others, sd),
            };
            let hip = need("hip/thigh", find(HIP, sd));
            let knee = need("knee/shin", find(KNEE, sd));
            let ankle = need("ankle/foot", pick("{side}ankle", ANKLE));
            let shoulder = need("upper arm", pick("{side}shoulder", SHOULDER));
            let elbow = need("forearm", find(ELBOW, sd));
            let wrist = need("hand/wrist", find(WRIST, sd));
            let toe_joint = pick("{side}foot", TOE).filter(|t| *t != ankle);
            let toe = match toe_joint {
                Some(t) => Landmark::Joint(t),
                None => Landmark::EndSite(ankle),
            };
            let collar = pick("{side}collar", COLLAR).filter(|c| *c != shoulder);
            SideMap {
                hip,
                knee,
                ankle,
                toe,
                toe_joint,
                collar,
                shoulder,
                elbow,
                wrist,
            }
        };
        let left = side("l", "left", &mut missing);
        let right = side("r", "right", &mut missing);
        if !missing.is_empty() {
            return Err(MotionError::invalid(
                &bvh.file,
                format!(
                    "cannot map the skeleton onto SMPL-X: no joint found for {} (joints: {})",
                    missing.join(", "),
                    bvh.joints
                        .iter()
                        .map(|j| j.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        // The chest is where the arms hang: the collar's parent (or the upper arm's).
        let arm_root = left.collar.unwrap_or(left.shoulder);
        let chest = bvh.joints[arm_root].parent.unwrap_or(spine);
        if let Landmark::EndSite(a) = left.toe {
            if bvh.joints[a].end_site.is_none() {
                return Err(MotionError::invalid(
                    &bvh.file,
                    "the left foot has neither a toe joint nor an End Site",
                ));
            }
        }
        if let Landmark::EndSite(a) = right.toe {
            if bvh.joints[a].end_site.is_none() {
                return Err(MotionError::invalid(
                    &bvh.file,
                    "the right foot has neither a toe joint nor an End Site",
                ));
            }
        }
        Ok(SourceMap {
            pelvis,
            spine,
            chest,
            neck,
            head,
            left,
            right,
        })
    }
}

fn landmark(pose: &BvhPose, l: Landmark) -> Vec3 {
    match l {
        Landmark::Joint(j) => pose.positions[j],
        Landmark::EndSite(j) => pose.end_sites[j].unwrap_or(pose.positions[j]),
    }
}

/// Retargets a whole BVH clip onto `skeleton` at the file's frame rate.
pub fn retarget_bvh(bvh: &Bvh, map: &SourceMap, skeleton: &Skeleton, up: UpAxis) -> Result<Motion, MotionError> {
    let frames = bvh.frame_count();
    if frames == 0 {
        return Err(MotionError::invalid(&bvh.file, "the clip has no frames"));
    }
    let first = bvh.pose(0);
    let up = match up {
        UpAxis::Auto => {
            let d =
                first.positions[map.head] - 0.5 * (first.positions[map.left.ankle] + first.positions[map.right.ankle]);
            if d.z.abs() > d.y.abs() {
                UpAxis::Z
            } else {
                UpAxis::Y
            }
        }
        u => u,
    };
    let to_ours = match up {
        UpAxis::Y => Quat::from_rotation_x(std::f32::consts::FRAC_PI_2),
        _ => Quat::IDENTITY,
    };
    let src_leg = 0.5
        * ((first.positions[map.left.knee] - first.positions[map.left.hip]).length()
            + (first.positions[map.left.ankle] - first.positions[map.left.knee]).length()
            + (first.positions[map.right.knee] - first.positions[map.right.hip]).length()
            + (first.positions[map.right.ankle] - first.positions[map.right.knee]).length());
    if !(src_leg.is_finite() && src_leg > 0.0) {
        return Err(MotionError::invalid(
            &bvh.file,
            "the legs have zero length; cannot scale the motion",
        ));
    }
    let scale = skeleton.leg_length() / src_leg;
    let rest = skeleton.rest_positions();
    let mut local_rotations = Vec::with_capacity(frames * JOINT_COUNT);
    let mut root_translation = Vec::with_capacity(frames);
    for f in 0..frames {
        let mut pose = bvh.pose(f);
        for p in pose.positions.iter_mut() {
            *p = to_ours * *p;
        }
        for e in pose.end_sites.iter_mut().flatten() {
            *e = to_ours * *e;
        }
        for r in pose.rotations.iter_mut() {
            *r = to_ours * *r;
        }
        push_local_rotations(&retarget_pose(&pose, map, &rest), &mut local_rotations);
        root_translation.push(pose.positions[map.pelvis] * scale);
    }
    let motion = Motion {
        fps: bvh.fps(),
        local_rotations,
        root_translation,
        expressions: vec![0.0; frames * EXPRESSION_COUNT],
        has_details: false,
    };
    motion.validate(&bvh.file)?;
    // Leading T-pose frames are a calibration pose (CMU's conversions start with one),
    // not motion.
    let tpose = (0..frames)
        .take_while(|&f| is_t_pose(motion.frame_rotations(f)))
        .count();
    let motion = if tpose > 0 && tpose < frames {
        motion.slice(tpose..frames)
    } else {
        motion
    };
    Ok(motion.grounded(skeleton))
}

/// Aims joint `j` of world rotations `g` (child `c` in our tree) along `dir`, as the
/// smallest turn from its parent's frame.
pub(super) fn aim_joint(g: &mut [Quat; JOINT_COUNT], rest: &[Vec3; JOINT_COUNT], j: usize, c: usize, dir: Vec3) {
    let parent = g[PARENTS[j] as usize];
    let current = parent * (rest[c] - rest[j]);
    g[j] = (swing(current, dir) * parent).normalize();
}

/// Appends the parent-relative rotations of one pose's world rotations.
pub(super) fn push_local_rotations(global: &[Quat; JOINT_COUNT], out: &mut Vec<Quat>) {
    for j in 0..JOINT_COUNT {
        let q = match PARENTS[j] {
            -1 => global[0],
            p => global[p as usize].conjugate() * global[j],
        };
        out.push(q.normalize());
    }
}

/// Arms straight out sideways and legs straight: our rest pose, give or take 25°.
fn is_t_pose(local: &[Quat]) -> bool {
    [1, 2, 4, 5, 16, 17, 18, 19]
        .iter()
        .all(|&j| local[j].angle_between(Quat::IDENTITY) < 25f32.to_radians())
}

/// Our world rotations for one source pose (already in our axes).
fn retarget_pose(pose: &BvhPose, map: &SourceMap, rest: &[Vec3; JOINT_COUNT]) -> [Quat; JOINT_COUNT] {
    let p = |j: usize| pose.positions[j];
    let mut g = [Quat::IDENTITY; JOINT_COUNT];
    let aim = |g: &mut [Quat; JOINT_COUNT], j: usize, c: usize, dir: Vec3| aim_joint(g, rest, j, c, dir);
    // Keeps the source's rotation of `src` relative to `src_parent`, on our `parent`.
    let relative = |g: &mut [Quat; JOINT_COUNT], j: usize, src: usize, src_parent: usize| {
        let delta = pose.rotations[src] * pose.rotations[src_parent].conjugate();
        g[j] = (delta * g[PARENTS[j] as usize]).normalize();
    };
    let (l, r) = (&map.left, &map.right);
    let hips_mid = 0.5 * (p(l.hip) + p(r.hip));
    let rest_hips_mid = 0.5 * (rest[1] + rest[2]);
    g[0] = rotation_between_frames(
        rest[1] - rest[2],
        rest[9] - rest_hips_mid,
        p(l.hip) - p(r.hip),
        p(map.chest) - hips_mid,
    )
    .unwrap_or(Quat::IDENTITY);
    let spine_dir = p(map.chest) - p(map.spine);
    aim(&mut g, 3, 6, spine_dir);
    aim(&mut g, 6, 9, spine_dir);
    let (lc, rc) = (l.collar.unwrap_or(l.shoulder), r.collar.unwrap_or(r.shoulder));
    let (rest_lc, rest_rc) = if l.collar.is_some() {
        (rest[13], rest[14])
    } else {
        (rest[16], rest[17])
    };
    g[9] = rotation_between_frames(
        rest_lc - rest_rc,
        rest[12] - rest[9],
        p(lc) - p(rc),
        p(map.neck) - p(map.chest),
    )
    .unwrap_or(g[6]);
    aim(&mut g, 12, 15, p(map.head) - p(map.neck));
    relative(&mut g, 15, map.head, map.neck);
    for (s, side) in [(0usize, l), (1usize, r)] {
        let (hip, knee, ankle, foot) = (1 + s, 4 + s, 7 + s, 10 + s);
        let (collar, shoulder, elbow, wrist) = (13 + s, 16 + s, 18 + s, 20 + s);
        aim(&mut g, hip, knee, p(side.knee) - p(side.hip));
        aim(&mut g, knee, ankle, p(side.ankle) - p(side.knee));
        aim(&mut g, ankle, foot, landmark(pose, side.toe) - p(side.ankle));
        match side.toe_joint {
            Some(t) => relative(&mut g, foot, t, side.ankle),
            None => g[foot] = g[ankle],
        }
        match side.collar {
            Some(c) => aim(&mut g, collar, shoulder, p(side.shoulder) - p(c)),
            None => g[collar] = g[9],
        }
        aim(&mut g, shoulder, elbow, p(side.elbow) - p(side.shoulder));
        aim(&mut g, elbow, wrist, p(side.wrist) - p(side.elbow));
        relative(&mut g, wrist, side.wrist, side.elbow);
    }
    // Everything else (jaw, eyes, fingers) rests on its parent.
    for j in 22..JOINT_COUNT {
        g[j] = g[PARENTS[j] as usize];
    }
    g
}

/// Loads a BVH file and retargets it onto `skeleton`.
pub fn load_bvh_motion(path: &std::path::Path, skeleton: &Skeleton) -> Result<Motion, MotionError> {
    let bvh = Bvh::load(path)?;
    let map = SourceMap::from_names(&bvh)?;
    retarget_bvh(&bvh, &map, skeleton, UpAxis::Auto)
}
