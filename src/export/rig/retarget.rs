//! The transfer of a take onto a rig: each mapped bone turned from its rest pose onto ours,
//! then given our joint's world rotation; the pelvis's travel scaled by leg length.

use std::collections::BTreeMap;

use glam::{Mat4, Quat, Vec3};

use super::soles::{pitch_out_of_floor, Sole, MAX_SOLE_POINTS};
use super::{BoneMap, Rig};
use crate::body::fk::fk_frame;
use crate::body::joint::*;
use crate::body::rotation::{rotation_between_frames, swing};
use crate::body::skeleton::FINGER_JOINTS;
use crate::body::{Skeleton, JOINT_COUNT, PARENTS};
use crate::export::gltf::{continuous, gltf_from_moco, prepared_for, GltfOptions};
use crate::export::ExportError;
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
    /// Height of the rig's floor along its up axis (`rig_from_moco · Z`).
    pub floor: f32,
    /// Our joint → the rig node that follows it.
    pub bones: BTreeMap<usize, usize>,
}

/// Transfers `motion` onto `rig` through `map`, resampled to `options.fps`. World
/// rotations are composed without scale, which is exact for the uniform scales rigs use.
///
/// The rig's own feet are kept out of its floor: each frame a foot that would pass
/// through it is first pitched about its ankle; where that is not enough (the rig's
/// thigh and shin proportions put its ankle lower than ours scaled), our leg is bent by
/// two-bone IK to lift that ankle and the take transferred again (a few passes).
pub fn retarget(rig: &Rig, map: &BoneMap, motion: &Motion, options: &GltfOptions) -> Result<RigAnimation, ExportError> {
    let what = rig.path.clone();
    let bones = map.resolve(rig, &what)?;
    let mut take = prepared_for(motion, options, &what)?;
    let skeleton = Skeleton::rest();
    for _ in 0..LIFT_PASSES {
        let (anim, below) = retarget_take(rig, &bones, &take, options);
        let mut lifted = false;
        for (f, sides) in below.iter().enumerate() {
            for (side, &depth) in sides.iter().enumerate() {
                if depth > LIFT_TOLERANCE * anim.scale {
                    let ankle = [LEFT_ANKLE, RIGHT_ANKLE][side];
                    let pose = frame_pose(&take, &skeleton, f);
                    let target = pose.positions[ankle] + Vec3::Z * (depth / anim.scale + LIFT_MARGIN_M);
                    solve_two_bone(&mut take, &skeleton, &pose, f, Limb::ending_at(ankle), target);
                    lifted = true;
                }
            }
        }
        if !lifted {
            return Ok(anim);
        }
    }
    Ok(retarget_take(rig, &bones, &take, options).0)
}

/// Passes of [`retarget`] that lift feet out of the rig's floor.
const LIFT_PASSES: usize = 3;
/// A sole this far below the rig's floor (in our metres) is left as it is.
const LIFT_TOLERANCE: f32 = 0.002;
/// Lifted a little past the floor, as the rig's legs do not follow ours exactly.
const LIFT_MARGIN_M: f32 = 0.002;

/// One transfer of a prepared take; also, per frame and foot (left, right), how far the
/// rig's sole still is below its floor (rig units).
fn retarget_take(
    rig: &Rig,
    bones: &BTreeMap<usize, usize>,
    take: &Motion,
    options: &GltfOptions,
) -> (RigAnimation, Vec<[f32; 2]>) {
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
    let (soles, ground) = rig_soles(rig, bones, &rest_world, b * Vec3::X, up_unit);
    let mut below = Vec::with_capacity(frames);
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
        // The rig's own feet out of its floor: where its longer foot would pass through
        // the floor as ours rolls, it pitches about the ankle just enough.
        let mut depth = [0.0f32; 2];
        if !soles.is_empty() {
            let world = rig.world(&locals, &trans);
            for sole in &soles {
                let n = sole.node;
                let turn = (world_rot[n] * rest_rot[n].conjugate()).normalize();
                let ankle = world[n].w_axis.truncate();
                let (pitch, lowest) = pitch_out_of_floor(sole, ankle, turn, up_unit, ground);
                depth[sole.side] = (ground - lowest).max(0.0);
                if pitch != 0.0 {
                    let lateral = (turn * sole.lateral_rest).normalize();
                    let w = (Quat::from_axis_angle(lateral, pitch) * world_rot[n]).normalize();
                    let parent_rot = rig.nodes[n].parent.map(|p| world_rot[p]).unwrap_or(Quat::IDENTITY);
                    locals.insert(n, (parent_rot.conjugate() * w).normalize());
                }
            }
        }
        below.push(depth);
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
    let anim = RigAnimation {
        fps: options.fps,
        rotations,
        translations,
        rig_from_moco,
        scale,
        floor,
        bones: bones.clone(),
    };
    (anim, below)
}

/// The soles of the rig's mapped feet (each foot's points and its toes', as offsets from
/// the foot at rest) and the height of its floor along `up`: where its soles stand at
/// rest (a rig is modelled standing on its floor, and the travel keeps its rest ankle
/// height over it).
fn rig_soles(
    rig: &Rig,
    bones: &BTreeMap<usize, usize>,
    rest_world: &[Mat4],
    lateral: Vec3,
    up: Vec3,
) -> (Vec<Sole>, f32) {
    let mut soles = Vec::new();
    let mut ground = f32::INFINITY;
    for (side, ankle) in [LEFT_ANKLE, RIGHT_ANKLE].into_iter().enumerate() {
        let Some(&n) = bones.get(&ankle) else {
            continue;
        };
        let at = rest_world[n].w_axis.truncate();
        let mut offsets: Vec<Vec3> = rig
            .points
            .iter()
            .filter(|(&j, _)| j == n || rig.is_ancestor(n, j))
            .flat_map(|(_, pts)| pts.iter().map(|p| *p - at))
            .collect();
        // What lies below the ankle is what can touch the floor.
        if offsets.iter().any(|o| o.dot(up) <= 0.0) {
            offsets.retain(|o| o.dot(up) <= 0.0);
        }
        if offsets.is_empty() {
            continue;
        }
        if offsets.len() > MAX_SOLE_POINTS {
            let step = offsets.len().div_ceil(MAX_SOLE_POINTS);
            offsets = offsets.into_iter().step_by(step).collect();
        }
        ground = ground.min(offsets.iter().map(|o| (at + *o).dot(up)).fold(f32::INFINITY, f32::min));
        soles.push(Sole {
            node: n,
            side,
            offsets,
            lateral_rest: lateral,
        });
    }
    (soles, ground)
}
