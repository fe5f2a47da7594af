//! The transfer of a take onto a rig: each mapped bone turned from its rest pose onto ours,
//! then given our joint's world rotation; the pelvis's travel scaled by leg length, its
//! height settled so planted soles stand on the rig's own floor.

use std::collections::BTreeMap;

use glam::{Mat4, Quat, Vec3};

use super::measure::RigMeasurements;
use super::soles::{pitch_out_of_floor, Sole};
use super::{BoneMap, Rig};
use crate::body::fk::{fk_frame, Pose};
use crate::body::joint::*;
use crate::body::rotation::{rotation_between_frames, swing};
use crate::body::skeleton::FINGER_JOINTS;
use crate::body::{Skeleton, JOINT_COUNT, PARENTS};
use crate::export::gltf::{continuous, prepared_for, GltfOptions};
use crate::export::ExportError;
use crate::motion::contact::{detect_contacts, ContactSettings};
use crate::motion::ik::{frame_pose, solve_two_bone, Limb};
use crate::motion::Motion;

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
    /// Height of the rig's floor along its up axis (`rig_from_moco · Z`): its lowest
    /// vertex under the feet at rest.
    pub floor: f32,
    /// What was measured of the rig (up, unit scale, leg length, sole heights).
    pub measurements: RigMeasurements,
    /// Our joint → the rig node that follows it.
    pub bones: BTreeMap<usize, usize>,
    /// Per frame, how far the root was raised (negative: lowered) so that the planted
    /// soles stand on the rig's floor, in rig units along its up.
    pub settle: Vec<f32>,
}

/// Transfers `motion` onto `rig` through `map`, resampled to `options.fps`. World
/// rotations are composed without scale, which is exact for the uniform scales rigs use.
///
/// The rig's planted feet stand on its own floor: on every frame our contact detection
/// finds a foot planted, the root is raised or lowered until that foot's lowest vertex
/// is on the floor (the rig's feet, ankles and leg proportions are not ours), the swing
/// between plants eased from one to the next. And its feet are kept out of the floor:
/// a foot that would pass through it is first pitched about its ankle; where that is not
/// enough (the rig's thigh and shin proportions put its ankle lower than ours scaled), our
/// leg is bent by two-bone IK to lift that ankle and the take transferred again.
pub fn retarget(rig: &Rig, map: &BoneMap, motion: &Motion, options: &GltfOptions) -> Result<RigAnimation, ExportError> {
    let what = rig.path.clone();
    let bones = map.resolve(rig, &what)?;
    let mut take = prepared_for(motion, options, &what)?;
    let skeleton = Skeleton::rest();
    let fit = Fit::new(rig, &bones);
    let contacts = detect_contacts(&take, &skeleton, &ContactSettings::default());
    let planted: Vec<[bool; 2]> = (0..take.frame_count())
        .map(|f| [0, 1].map(|s| contacts.heel[s][f] || contacts.toe[s][f]))
        .collect();
    let mut settle = vec![0.0f32; take.frame_count()];
    for _ in 0..PASSES {
        let (anim, lowest) = fit.transfer(&take, &settle, options);
        let mut raise = settle_step(&lowest, &planted);
        if options.looped {
            loop_closed(&mut raise);
        }
        let moved = raise.iter().any(|r| r.abs() > SETTLE_TOLERANCE_M * anim.scale);
        for (s, r) in settle.iter_mut().zip(&raise) {
            *s += r;
        }
        let lifted = lift_out_of_floor(&mut take, &skeleton, &lowest, &raise, anim.scale);
        if !moved && !lifted {
            return Ok(anim);
        }
    }
    Ok(fit.transfer(&take, &settle, options).0)
}

/// Passes of [`retarget`] that settle planted soles and lift feet out of the rig's floor.
const PASSES: usize = 4;
/// A sole this far below the rig's floor (in our metres) is left as it is.
const LIFT_TOLERANCE: f32 = 0.002;
/// Lifted a little past the floor, as the rig's legs do not follow ours exactly.
const LIFT_MARGIN_M: f32 = 0.002;
/// Planted soles this close to the floor (our metres) need no further pass.
const SETTLE_TOLERANCE_M: f32 = 0.001;

/// How much more to raise the root on each frame (rig units): on a frame with planted
/// feet, what puts their lowest vertices on the floor (the mean of the two where both
/// are, the lower then lifted by IK); between plants, eased linearly from one to the
/// next; before the first and after the last, held. A take with no plants is left as is.
fn settle_step(lowest: &[[Option<f32>; 2]], planted: &[[bool; 2]]) -> Vec<f32> {
    let needs: Vec<Option<f32>> = lowest
        .iter()
        .zip(planted)
        .map(|(low, p)| {
            let raise: Vec<f32> = (0..2).filter(|&s| p[s]).filter_map(|s| low[s]).map(|h| -h).collect();
            (!raise.is_empty()).then(|| raise.iter().sum::<f32>() / raise.len() as f32)
        })
        .collect();
    let known: Vec<(usize, f32)> = needs.iter().enumerate().filter_map(|(f, n)| Some((f, (*n)?))).collect();
    let Some((&(first_f, first), &(last_f, last))) = known.first().zip(known.last()) else {
        return vec![0.0; lowest.len()];
    };
    let mut out = vec![0.0; lowest.len()];
    for (f, o) in out.iter_mut().enumerate() {
        *o = if f <= first_f {
            first
        } else if f >= last_f {
            last
        } else {
            let k = known.partition_point(|&(g, _)| g <= f);
            let ((fa, a), (fb, b)) = (known[k - 1], known[k.min(known.len() - 1)]);
            if fb == fa {
                a
            } else {
                a + (b - a) * (f - fa) as f32 / (fb - fa) as f32
            }
        };
    }
    out
}

/// A loop's last key must be its first: the difference between the ends is spread
/// evenly over the take (a few millimetres, where the two ends' plants settle apart).
fn loop_closed(raise: &mut [f32]) {
    let n = raise.len();
    if n < 2 {
        return;
    }
    let gap = raise[n - 1] - raise[0];
    for (f, r) in raise.iter_mut().enumerate() {
        *r -= gap * f as f32 / (n - 1) as f32;
    }
}

/// Bends our leg by two-bone IK where the rig's foot would still be below its floor once
/// the root is raised by `raise` (rig units); whether any was.
fn lift_out_of_floor(
    take: &mut Motion,
    skeleton: &Skeleton,
    lowest: &[[Option<f32>; 2]],
    raise: &[f32],
    scale: f32,
) -> bool {
    let mut lifted = false;
    for (f, sides) in lowest.iter().enumerate() {
        for (side, low) in sides.iter().enumerate() {
            let depth = -(low.unwrap_or(0.0) + raise[f]);
            if depth > LIFT_TOLERANCE * scale {
                let ankle = [LEFT_ANKLE, RIGHT_ANKLE][side];
                let pose = frame_pose(take, skeleton, f);
                let target = pose.positions[ankle] + Vec3::Z * (depth / scale + LIFT_MARGIN_M);
                solve_two_bone(take, skeleton, &pose, f, Limb::ending_at(ankle), target);
                lifted = true;
            }
        }
    }
    lifted
}

/// Everything about the rig that does not change from frame to frame: how each mapped
/// bone turns onto ours, how the travel is scaled and carried, its soles.
struct Fit<'a> {
    rig: &'a Rig,
    bones: &'a BTreeMap<usize, usize>,
    measurements: RigMeasurements,
    rest_world: Vec<Mat4>,
    /// Every node's world rotation at rest.
    rest_rot: Vec<Quat>,
    /// Per joint, the world turn taking the rig bone's rest onto our rest pose.
    correction: [Quat; JOINT_COUNT],
    /// Bones aimed past unmapped joints of ours → the joint they aim at.
    reaim: BTreeMap<usize, usize>,
    node_joint: BTreeMap<usize, usize>,
    travel: Travel,
    /// The node that carries the travel, and the inverse of its parent's rest world.
    carrier: usize,
    carrier_parent_inv: Mat4,
    /// (node, node of the joint above it in our tree) for bones outside that chain.
    detached: Vec<(usize, usize)>,
    soles: Vec<Sole>,
}

/// One frame of the take on the rig.
struct FramePose {
    locals: BTreeMap<usize, Quat>,
    trans: BTreeMap<usize, Vec3>,
    /// Per foot, its lowest point's height above the floor (rig units), where it has a sole.
    lowest: [Option<f32>; 2],
}

impl<'a> Fit<'a> {
    fn new(rig: &'a Rig, bones: &'a BTreeMap<usize, usize>) -> Fit<'a> {
        let rest_world = rig.world(&BTreeMap::new(), &BTreeMap::new());
        let (measurements, soles) = RigMeasurements::new(rig, bones, &rest_world);
        let pos = |j: usize| bones.get(&j).map(|&b| rest_world[b].w_axis.truncate());
        let correction = rest_corrections(&pos, measurements.rig_from_moco);
        let travel = Travel::new(&pos, &rest_world[bones[&PELVIS]].w_axis.truncate(), &measurements);
        let (carrier, carrier_parent_inv) = travel_carrier(rig, bones, &rest_world);
        let rest_rot = rest_world
            .iter()
            .map(|w| w.to_scale_rotation_translation().1.normalize())
            .collect();
        Fit {
            rig,
            bones,
            measurements,
            rest_rot,
            correction,
            reaim: reaim_targets(bones),
            node_joint: bones.iter().map(|(&j, &n)| (n, j)).collect(),
            travel,
            carrier,
            carrier_parent_inv,
            detached: detached_bones(rig, bones),
            soles,
            rest_world,
        }
    }

    /// One transfer of a prepared take with the root raised by `settle` (rig units per
    /// frame); also each frame's lowest sole heights above the floor.
    fn transfer(&self, take: &Motion, settle: &[f32], options: &GltfOptions) -> (RigAnimation, Vec<[Option<f32>; 2]>) {
        let skeleton = Skeleton::rest();
        let frames = take.frame_count();
        let mut tracks: BTreeMap<usize, Vec<Quat>> =
            self.bones.values().map(|&n| (n, Vec::with_capacity(frames))).collect();
        let mut moves: BTreeMap<usize, Vec<Vec3>> = std::iter::once(self.carrier)
            .chain(self.detached.iter().map(|d| d.0))
            .map(|n| (n, Vec::with_capacity(frames)))
            .collect();
        let mut lowest = Vec::with_capacity(frames);
        for f in 0..frames {
            let pose = fk_frame(&skeleton, take.frame_rotations(f), take.root_translation[f]);
            let frame = self.frame(&pose, settle.get(f).copied().unwrap_or(0.0));
            lowest.push(frame.lowest);
            for (n, q) in frame.locals {
                if let Some(t) = tracks.get_mut(&n) {
                    t.push(q);
                }
            }
            for (n, t) in frame.trans {
                if let Some(m) = moves.get_mut(&n) {
                    m.push(t);
                }
            }
        }
        let mut rotations: Vec<(usize, Vec<Quat>)> = tracks.into_iter().collect();
        for (_, t) in rotations.iter_mut() {
            continuous(t);
        }
        let mut translations = vec![(self.carrier, moves.remove(&self.carrier).unwrap_or_default())];
        translations.extend(moves);
        let m = &self.measurements;
        let anim = RigAnimation {
            fps: options.fps,
            rotations,
            translations,
            rig_from_moco: m.rig_from_moco,
            scale: m.scale,
            floor: m.floor,
            measurements: m.clone(),
            bones: self.bones.clone(),
            settle: settle.to_vec(),
        };
        (anim, lowest)
    }

    /// Our pose `pose` on the rig, its root raised by `settle` (rig units).
    fn frame(&self, pose: &Pose, settle: f32) -> FramePose {
        let (world_rot, mut locals) = self.world_rotations(pose);
        let mut trans = self.place_detached(&locals);
        // Where the reference point lands with the carrier at rest, and where it must be.
        let world = self.rig.world(&locals, &trans);
        let want = self.travel.target(self.travel.ours(pose)) + self.measurements.up * settle;
        let delta = self
            .carrier_parent_inv
            .transform_vector3(want - self.travel.rig(&world, self.bones));
        trans.insert(self.carrier, self.rig.nodes[self.carrier].translation + delta);
        let lowest = self.soles_out_of_floor(&world_rot, &mut locals, &trans);
        FramePose { locals, trans, lowest }
    }

    /// World rotations top-down: mapped bones take our joint's; others follow their
    /// parent. Also the mapped bones' local rotations.
    fn world_rotations(&self, pose: &Pose) -> (Vec<Quat>, BTreeMap<usize, Quat>) {
        let rig = self.rig;
        let b = self.measurements.rig_from_moco;
        let rest = Skeleton::rest().rest_positions();
        let mut world_rot = vec![Quat::IDENTITY; rig.nodes.len()];
        let mut locals = BTreeMap::new();
        for &n in &rig.order {
            let parent_rot = rig.nodes[n].parent.map(|p| world_rot[p]).unwrap_or(Quat::IDENTITY);
            world_rot[n] = match self.node_joint.get(&n) {
                Some(&j) => {
                    let ours = match self.reaim.get(&j) {
                        Some(&a) => {
                            let now = pose.rotations[j] * (rest[a] - rest[j]);
                            swing(now, pose.positions[a] - pose.positions[j]) * pose.rotations[j]
                        }
                        None => pose.rotations[j],
                    };
                    let w = (b * ours * b.conjugate() * self.correction[j] * self.rest_rot[n]).normalize();
                    locals.insert(n, (parent_rot.conjugate() * w).normalize());
                    w
                }
                None => (parent_rot * rig.nodes[n].rotation).normalize(),
            };
        }
        (world_rot, locals)
    }

    /// Bones hanging outside their limb, in our tree's order (parents first), each seeing
    /// the ones placed before it; the carrier moves them all alike.
    fn place_detached(&self, locals: &BTreeMap<usize, Quat>) -> BTreeMap<usize, Vec3> {
        let mut trans = BTreeMap::new();
        for &(n, above) in &self.detached {
            let world = self.rig.world(locals, &trans);
            let want = (world[above] * self.rest_world[above].inverse())
                .transform_point3(self.rest_world[n].w_axis.truncate());
            let parent = self.rig.nodes[n].parent.map(|p| world[p]).unwrap_or(Mat4::IDENTITY);
            trans.insert(n, parent.inverse().transform_point3(want));
        }
        trans
    }

    /// The rig's own feet out of its floor: where its longer foot would pass through the
    /// floor as ours rolls, it pitches about the ankle just enough. Returns each foot's
    /// lowest point above the floor afterwards.
    fn soles_out_of_floor(
        &self,
        world_rot: &[Quat],
        locals: &mut BTreeMap<usize, Quat>,
        trans: &BTreeMap<usize, Vec3>,
    ) -> [Option<f32>; 2] {
        let mut lowest = [None; 2];
        if self.soles.is_empty() {
            return lowest;
        }
        let (up, ground) = (self.measurements.up, self.measurements.floor);
        let world = self.rig.world(locals, trans);
        let mut pitched = false;
        for sole in &self.soles {
            let n = sole.node;
            let turn = (world_rot[n] * self.rest_rot[n].conjugate()).normalize();
            let ankle = world[n].w_axis.truncate();
            // The search moves the sole rigidly with the foot; its result is measured below
            // as the mesh is skinned.
            let (pitch, _) = pitch_out_of_floor(sole, ankle, turn, up, ground);
            if pitch != 0.0 {
                pitched = true;
                let lateral = (turn * sole.lateral_rest).normalize();
                let w = (Quat::from_axis_angle(lateral, pitch) * world_rot[n]).normalize();
                let parent_rot = self.rig.nodes[n].parent.map(|p| world_rot[p]).unwrap_or(Quat::IDENTITY);
                locals.insert(n, (parent_rot.conjugate() * w).normalize());
            }
        }
        // Each foot's lowest vertex as an engine skins it (a vertex between foot and toes
        // or shin moves with both: rigidly with the foot it reads a centimetre off at
        // toe-off).
        let world = if pitched { self.rig.world(locals, trans) } else { world };
        for sole in &self.soles {
            let low = sole
                .points
                .iter()
                .map(|p| p.posed(&world).dot(up))
                .fold(f32::INFINITY, f32::min);
            lowest[sole.side] = low.is_finite().then_some(low - ground);
        }
        lowest
    }
}

/// Per joint, the world turn taking the rig bone's rest onto our rest pose (`b`: rig
/// world from ours); `pos` is a mapped joint's rig position at rest.
fn rest_corrections(pos: &dyn Fn(usize) -> Option<Vec3>, b: Quat) -> [Quat; JOINT_COUNT] {
    let rest = Skeleton::rest().rest_positions();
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
    correction
}

/// A bone aimed past unmapped joints of ours (the rig's spine has two bones where ours
/// has three) is re-aimed every frame at where that joint is, so it follows the bend.
fn reaim_targets(bones: &BTreeMap<usize, usize>) -> BTreeMap<usize, usize> {
    bones
        .keys()
        .filter(|&&j| j != PELVIS && j != SPINE3)
        .filter_map(|&j| {
            let a = aim_targets(j).into_iter().find(|a| bones.contains_key(a))?;
            (PARENTS[a] as usize != j).then_some((j, a))
        })
        .collect()
}

/// How our travel becomes the rig's. It is measured at the leg roots (between the hip
/// joints; the pelvis where they are not mapped), since rigs place their hips bone
/// anywhere above them, and scales by the ratio of leg lengths (the legs are
/// straightened onto ours, so bone lengths, not the rest pose's hip height, say how high
/// the hips ride). Its height starts from the ankles: at rest the rig's ankles stand
/// where our scaled ankles stand; [`settle_step`] then puts the planted soles themselves
/// on the rig's floor.
struct Travel {
    legs_mapped: bool,
    scale: f32,
    /// Rig world from ours, and the rig's up.
    b: Quat,
    up: Vec3,
    rest_ref_rig: Vec3,
    rest_ref_ours: Vec3,
    /// Height along `up` where our floor (z = 0) lands, scaled.
    ankle_datum: f32,
}

impl Travel {
    fn new(pos: &dyn Fn(usize) -> Option<Vec3>, pelvis: &Vec3, m: &RigMeasurements) -> Travel {
        let skeleton = Skeleton::rest();
        let rest = skeleton.rest_positions();
        let standing = Vec3::new(0.0, 0.0, skeleton.rest_pelvis_height());
        let legs_mapped = pos(LEFT_HIP).is_some() && pos(RIGHT_HIP).is_some();
        let (rest_ref_rig, rest_ref_ours) = match (pos(LEFT_HIP), pos(RIGHT_HIP)) {
            (Some(l), Some(r)) => (0.5 * (l + r), 0.5 * (rest[LEFT_HIP] + rest[RIGHT_HIP]) + standing),
            _ => (*pelvis, standing),
        };
        let (scale, up) = (m.scale, m.up);
        let ankle_datum = match (pos(LEFT_ANKLE), pos(RIGHT_ANKLE)) {
            (Some(l), Some(r)) => {
                0.5 * (l + r).dot(up) - scale * (0.5 * (rest[LEFT_ANKLE].z + rest[RIGHT_ANKLE].z) + standing.z)
            }
            _ => rest_ref_rig.dot(up) - scale * rest_ref_ours.z,
        };
        Travel {
            legs_mapped,
            scale,
            b: m.rig_from_moco,
            up,
            rest_ref_rig,
            rest_ref_ours,
            ankle_datum,
        }
    }

    /// Our reference point in a pose.
    fn ours(&self, p: &Pose) -> Vec3 {
        if self.legs_mapped {
            0.5 * (p.positions[LEFT_HIP] + p.positions[RIGHT_HIP])
        } else {
            p.positions[PELVIS]
        }
    }

    /// The rig's reference point in a world.
    fn rig(&self, w: &[Mat4], bones: &BTreeMap<usize, usize>) -> Vec3 {
        let at = |j: usize| w[bones[&j]].w_axis.truncate();
        if self.legs_mapped {
            0.5 * (at(LEFT_HIP) + at(RIGHT_HIP))
        } else {
            at(PELVIS)
        }
    }

    /// Where the rig's reference point goes for ours at `p`: its rest spot plus the
    /// scaled travel across the floor, at the scaled height above the datum.
    fn target(&self, p: Vec3) -> Vec3 {
        let across = self.rest_ref_rig + self.scale * (self.b * (p - self.rest_ref_ours));
        across + self.up * (self.ankle_datum + self.scale * p.z - across.dot(self.up))
    }
}

/// The carrier of the travel: the lowest node above (or at) every mapped bone; and the
/// inverse of its parent's rest world matrix.
fn travel_carrier(rig: &Rig, bones: &BTreeMap<usize, usize>, rest_world: &[Mat4]) -> (usize, Mat4) {
    let mut carrier = bones[&PELVIS];
    while !bones.values().all(|&m| m == carrier || rig.is_ancestor(carrier, m)) {
        match rig.nodes[carrier].parent {
            Some(p) => carrier = p,
            None => break,
        }
    }
    let parent_inv = match rig.nodes[carrier].parent {
        Some(p) => rest_world[p].inverse(),
        None => Mat4::IDENTITY,
    };
    (carrier, parent_inv)
}

/// Mapped bones outside the rig chain of the joint above them in our tree, with that
/// joint's node.
fn detached_bones(rig: &Rig, bones: &BTreeMap<usize, usize>) -> Vec<(usize, usize)> {
    bones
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
        .collect()
}
