//! What retargeting measures of a user's rig before it moves it: which way is up, its
//! size against ours (leg length, the armature's unit scale), and where its floor is,
//! read from its mesh (the lowest skinned vertex under each foot) rather than from joint
//! heights, which say nothing about how thick a sole or how low an ankle is.

use std::collections::BTreeMap;

use glam::{Mat4, Quat, Vec3};

use super::soles::{rig_soles, Sole};
use super::Rig;
use crate::body::joint::*;
use crate::body::rotation::rotation_between_frames;
use crate::body::Skeleton;
use crate::export::gltf::gltf_from_moco;

/// A rig measured at rest (its nodes' own transforms, the mesh skinned by them).
/// Lengths are in the rig's world units (a glTF's metres, whatever its armature's scale).
#[derive(Clone, Debug, PartialEq)]
pub struct RigMeasurements {
    /// Rig world from our world: our Z along the rig's world up, our X (left) along its
    /// hips' left, made level.
    pub rig_from_moco: Quat,
    /// The rig's world up (a world axis: glTF's +Y unless the file stands the rig on
    /// another one).
    pub up: Vec3,
    /// World scale of the node above the rig's hips (0.01 for a Mixamo armature in
    /// centimetres, 100 for RobotExpressive's); everything below is measured in world
    /// units, so it only informs.
    pub armature_scale: f32,
    /// Hip to knee to ankle, mean of both legs (None where the legs are not mapped).
    pub leg_length: Option<f32>,
    /// Rig units per metre of our skeleton (ratio of leg lengths).
    pub scale: f32,
    /// Height along `up` of the lowest vertex under the feet at rest: the rig's floor.
    pub floor: f32,
    /// Per foot (left, right): its ankle's height above that foot's lowest vertex.
    pub sole_height: [Option<f32>; 2],
}

impl RigMeasurements {
    /// Measures `rig` with our joints mapped onto its nodes by `bones`; also returns its
    /// soles (each foot's points, for keeping them out of the floor frame by frame).
    pub(super) fn new(rig: &Rig, bones: &BTreeMap<usize, usize>, rest_world: &[Mat4]) -> (RigMeasurements, Vec<Sole>) {
        let pos = |j: usize| bones.get(&j).map(|&b| rest_world[b].w_axis.truncate());
        let skeleton = Skeleton::rest();
        let pelvis = bones.get(&PELVIS).copied();
        let pelvis_pos = pos(PELVIS).unwrap_or(Vec3::ZERO);
        let (rig_from_moco, up) = rig_axes(&pos, pelvis_pos);
        let armature_scale = pelvis
            .and_then(|p| rig.nodes[p].parent)
            .map(|p| rest_world[p].to_scale_rotation_translation().0.abs().max_element())
            .unwrap_or(1.0);
        let leg = |hip: usize, knee: usize, ankle: usize| {
            Some((pos(knee)? - pos(hip)?).length() + (pos(ankle)? - pos(knee)?).length())
        };
        let leg_length = match (
            leg(LEFT_HIP, LEFT_KNEE, LEFT_ANKLE),
            leg(RIGHT_HIP, RIGHT_KNEE, RIGHT_ANKLE),
        ) {
            (Some(l), Some(r)) => Some(0.5 * (l + r)),
            _ => None,
        };
        let (soles, floor) = rig_soles(
            &rig.points,
            &|a, n| rig.is_ancestor(a, n),
            bones,
            rest_world,
            rig_from_moco * Vec3::X,
            up,
        );
        // Without feet the floor is where the scaled pelvis says it is.
        let scale = match leg_length {
            Some(l) => l / skeleton.leg_length(),
            None => pelvis_pos.dot(up) / skeleton.rest_pelvis_height(),
        };
        let scale = if scale.is_finite() && scale > 1e-6 { scale } else { 1.0 };
        let floor = if floor.is_finite() {
            floor
        } else {
            pelvis_pos.dot(up) - scale * skeleton.rest_pelvis_height()
        };
        let mut sole_height = [None; 2];
        for sole in &soles {
            // The offsets are from the ankle at rest: the lowest one is the sole.
            let lowest = sole.offsets.iter().map(|o| o.dot(up)).fold(f32::INFINITY, f32::min);
            sole_height[sole.side] = lowest.is_finite().then_some(-lowest);
        }
        (
            RigMeasurements {
                rig_from_moco,
                up,
                armature_scale,
                leg_length,
                scale,
                floor,
                sole_height,
            },
            soles,
        )
    }
}

/// Our axes in the rig's world. Up is the world axis nearest the rig's hips-to-neck
/// direction, not that direction itself: a spine modelled leaning a few degrees would
/// otherwise tilt the whole take, and a walk's travel along a tilted floor climbs into
/// or sinks below the real one (anny's Mixamo rig: 15 cm under it after 3 s of walking).
fn rig_axes(pos: &dyn Fn(usize) -> Option<Vec3>, pelvis_pos: Vec3) -> (Quat, Vec3) {
    let spine = [NECK, SPINE3, HEAD, SPINE2]
        .iter()
        .find_map(|&j| pos(j))
        .map(|p| p - pelvis_pos)
        .filter(|d| d.length() > 1e-6);
    let up = match spine {
        Some(d) => nearest_axis(d),
        None => gltf_from_moco() * Vec3::Z,
    };
    let left = [
        (LEFT_HIP, RIGHT_HIP),
        (LEFT_SHOULDER, RIGHT_SHOULDER),
        (LEFT_COLLAR, RIGHT_COLLAR),
    ]
    .iter()
    .find_map(|&(l, r)| Some(pos(l)? - pos(r)?))
    .map(|d| d - up * d.dot(up))
    .filter(|d| d.length() > 1e-6);
    let rig_from_moco = match left {
        Some(l) => {
            rotation_between_frames(Vec3::Z, Vec3::X, up, l).unwrap_or_else(|| Quat::from_rotation_arc(Vec3::Z, up))
        }
        None => Quat::from_rotation_arc(Vec3::Z, up),
    };
    (rig_from_moco, up)
}

/// The signed world axis closest to `d`.
fn nearest_axis(d: Vec3) -> Vec3 {
    let a = d.abs();
    if a.y >= a.x && a.y >= a.z {
        Vec3::Y * d.y.signum()
    } else if a.z >= a.x {
        Vec3::Z * d.z.signum()
    } else {
        Vec3::X * d.x.signum()
    }
}
