//! The soles of a user's rig: where its feet really are (their own length, toe and
//! heel, from the rig's meshes), so a retargeted take does not push a rig's longer or
//! flatter feet through the floor when ours pitch. Our feet are short and their toes
//! are planted by the clean-up; a rig with long feet (RobotExpressive's blocks) would
//! otherwise stand a toe 20 cm deep whenever our foot rolls.

use std::collections::BTreeMap;

use glam::{Mat4, Quat, Vec3};

use crate::body::joint::{LEFT_ANKLE, RIGHT_ANKLE};

/// At most this many points are kept per joint (an even subsample of its vertices).
const MAX_POINTS_PER_JOINT: usize = 512;
/// At most this many vertices are read per primitive (a larger one is skipped).
const MAX_VERTICES_PER_PRIMITIVE: usize = 4_000_000;

/// A vertex of the rig: where it is at rest, and how it moves: (node, weight, the vertex
/// in that node's frame) per influence, so that posed it is Σ weight · world(node) · point.
#[derive(Clone, Debug)]
pub(super) struct SkinPoint {
    pub rest: Vec3,
    pub bound: Vec<(usize, f32, Vec3)>,
}

impl SkinPoint {
    /// Where the vertex is with the rig's nodes at `world`, skinned as an engine does.
    pub fn posed(&self, world: &[Mat4]) -> Vec3 {
        self.bound
            .iter()
            .map(|&(n, w, p)| w * world.get(n).map_or(p, |m| m.transform_point3(p)))
            .sum()
    }
}

/// Rest-pose world positions of the rig's vertices, by the joint node that moves each
/// (the dominant skin joint, or the nearest joint above a rigidly parented mesh);
/// `rest_world` is every node's world matrix at rest (the rig's `world` at rest).
pub(super) fn vertex_points(
    doc: &gltf::Gltf,
    bin: &[u8],
    rest_world: &[Mat4],
    parent: &[Option<usize>],
    is_joint: &[bool],
) -> BTreeMap<usize, Vec<SkinPoint>> {
    let n = rest_world.len();
    let buffer = |b: gltf::Buffer| match b.source() {
        gltf::buffer::Source::Bin => Some(bin),
        gltf::buffer::Source::Uri(_) => None,
    };
    let mut out: BTreeMap<usize, Vec<SkinPoint>> = BTreeMap::new();
    for node in doc.nodes() {
        let Some(mesh) = node.mesh() else {
            continue;
        };
        let skin = node.skin().map(|s| {
            let joints: Vec<usize> = s.joints().map(|j| j.index()).collect();
            let ibm: Vec<Mat4> = s
                .reader(buffer)
                .read_inverse_bind_matrices()
                .map(|it| it.map(|m| Mat4::from_cols_array_2d(&m)).collect())
                .unwrap_or_else(|| vec![Mat4::IDENTITY; joints.len()]);
            (joints, ibm)
        });
        // A rigid mesh moves with the nearest joint at or above its node.
        let mut rigid_joint = Some(node.index());
        while let Some(i) = rigid_joint {
            if is_joint.get(i).copied().unwrap_or(false) {
                break;
            }
            rigid_joint = parent.get(i).copied().flatten();
        }
        let Some(&mesh_world) = rest_world.get(node.index()) else {
            continue;
        };
        for prim in mesh.primitives() {
            if prim.get(&gltf::Semantic::Positions).map_or(0, |a| a.count()) > MAX_VERTICES_PER_PRIMITIVE {
                continue;
            }
            let reader = prim.reader(buffer);
            let Some(positions) = reader.read_positions() else {
                continue;
            };
            let positions: Vec<Vec3> = positions.map(Vec3::from).collect();
            match &skin {
                Some((joints, ibm)) => {
                    let (Some(js), Some(ws)) = (reader.read_joints(0), reader.read_weights(0)) else {
                        continue;
                    };
                    for ((p, j), w) in positions.iter().zip(js.into_u16()).zip(ws.into_f32()) {
                        let k = (0..4).fold(0, |best, k| if w[k] > w[best] { k } else { best });
                        let Some(&joint) = joints.get(j[k] as usize) else {
                            continue;
                        };
                        if joint >= n {
                            continue;
                        }
                        // Where the rest pose puts the vertex, all its influences blended (as
                        // an engine skins it; a rig whose nodes' rest is not its bind pose
                        // moves it from where it was modelled).
                        let mut bound = Vec::with_capacity(4);
                        let total: f32 = (0..4).filter(|&s| w[s] > 0.0).map(|s| w[s]).sum();
                        for s in 0..4 {
                            let slot = j[s] as usize;
                            if let (Some(&jn), Some(inv)) = (joints.get(slot), ibm.get(slot)) {
                                if jn < n && w[s] > 0.0 {
                                    bound.push((jn, w[s] / total, inv.transform_point3(*p)));
                                }
                            }
                        }
                        let point = SkinPoint {
                            rest: Vec3::ZERO,
                            bound,
                        };
                        let rest = point.posed(rest_world);
                        out.entry(joint).or_default().push(SkinPoint { rest, ..point });
                    }
                }
                None => {
                    let Some(joint) = rigid_joint else {
                        continue;
                    };
                    out.entry(joint)
                        .or_default()
                        .extend(positions.iter().map(|p| SkinPoint {
                            rest: mesh_world.transform_point3(*p),
                            bound: vec![(node.index(), 1.0, *p)],
                        }));
                }
            }
        }
    }
    for points in out.values_mut() {
        points.retain(|p| p.rest.is_finite() && p.bound.iter().all(|b| b.2.is_finite() && b.1.is_finite()));
        if points.len() > MAX_POINTS_PER_JOINT {
            // The extremes along each world axis survive the subsample: the lowest vertex
            // under a foot is the rig's floor, whichever axis is up.
            let mut extremes = Vec::with_capacity(6);
            for axis in 0..3 {
                let by = |a: &&SkinPoint, b: &&SkinPoint| a.rest[axis].total_cmp(&b.rest[axis]);
                extremes.extend(points.iter().min_by(by).cloned());
                extremes.extend(points.iter().max_by(by).cloned());
            }
            let step = points.len().div_ceil(MAX_POINTS_PER_JOINT);
            *points = points.iter().step_by(step).cloned().chain(extremes).collect();
        }
    }
    out
}

/// One foot of the rig: its node and the points of its sole, as offsets from the
/// foot node at rest (world units).
pub(super) struct Sole {
    pub node: usize,
    /// 0 left, 1 right.
    pub side: usize,
    pub offsets: Vec<Vec3>,
    /// The same points skinned (`offsets[i]` is `points[i]` at rest, from the ankle).
    pub points: Vec<SkinPoint>,
    /// The foot's left–right axis at rest, in the world (the pitch axis).
    pub lateral_rest: Vec3,
}

/// Largest pitch tried either way (radians) when lifting a toe or heel out of the floor,
/// in steps of about a degree, then refined by bisection.
const MAX_PITCH: f32 = 1.3;
const PITCH_STEPS: usize = 75;
const BISECTIONS: usize = 10;
/// Points kept per sole (an even subsample of its lower half).
pub(super) const MAX_SOLE_POINTS: usize = 256;

/// The pitch (radians, about the foot's left–right axis) nearest 0 that keeps every
/// point of the sole at or above `ground` along `up`, with the foot node at `ankle`
/// turned by `rotation` (world) from its rest; where none does, the pitch that lifts the
/// lowest point highest. Also returns the sole's lowest height with that pitch.
pub(super) fn pitch_out_of_floor(sole: &Sole, ankle: Vec3, rotation: Quat, up: Vec3, ground: f32) -> (f32, f32) {
    let lateral_world = (rotation * sole.lateral_rest).normalize_or_zero();
    if lateral_world == Vec3::ZERO || sole.offsets.is_empty() {
        return (0.0, ground);
    }
    let lowest = |pitch: f32| {
        let r = Quat::from_axis_angle(lateral_world, pitch) * rotation;
        sole.offsets
            .iter()
            .map(|o| (ankle + r * *o).dot(up))
            .fold(f32::INFINITY, f32::min)
    };
    let flat = lowest(0.0);
    if flat >= ground {
        return (0.0, flat);
    }
    let mut best = (flat, 0.0f32);
    for k in 1..=PITCH_STEPS {
        let a = MAX_PITCH * k as f32 / PITCH_STEPS as f32;
        for sign in [1.0f32, -1.0] {
            let h = lowest(sign * a);
            if h >= ground {
                // The first step that clears it: the least pitch lies within the last step.
                let (mut fail, mut pass) = (MAX_PITCH * (k - 1) as f32 / PITCH_STEPS as f32, a);
                let mut at = (pass, h);
                for _ in 0..BISECTIONS {
                    let mid = 0.5 * (fail + pass);
                    let hm = lowest(sign * mid);
                    if hm >= ground {
                        pass = mid;
                        at = (mid, hm);
                    } else {
                        fail = mid;
                    }
                }
                return (sign * at.0, at.1);
            }
            if h > best.0 {
                best = (h, sign * a);
            }
        }
    }
    (best.1, best.0)
}

/// The soles of the rig's mapped feet (each foot's points and its toes', as offsets from
/// the foot at rest) and the height of its floor along `up`: where its soles stand at
/// rest (a rig is modelled standing on its floor).
pub(super) fn rig_soles(
    skin_points: &BTreeMap<usize, Vec<SkinPoint>>,
    is_ancestor: &dyn Fn(usize, usize) -> bool,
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
        let mut points: Vec<SkinPoint> = skin_points
            .iter()
            .filter(|(&j, _)| j == n || is_ancestor(n, j))
            .flat_map(|(_, pts)| pts.iter().cloned())
            .collect();
        // What lies below the ankle is what can touch the floor.
        if points.iter().any(|p| (p.rest - at).dot(up) <= 0.0) {
            points.retain(|p| (p.rest - at).dot(up) <= 0.0);
        }
        let Some(lowest) = points
            .iter()
            .min_by(|a, b| a.rest.dot(up).total_cmp(&b.rest.dot(up)))
            .cloned()
        else {
            continue;
        };
        if points.len() > MAX_SOLE_POINTS {
            // The lowest point is kept whatever the subsample keeps: it is the floor.
            let step = points.len().div_ceil(MAX_SOLE_POINTS);
            points = points.into_iter().step_by(step).collect();
            points.push(lowest.clone());
        }
        ground = ground.min(lowest.rest.dot(up));
        soles.push(Sole {
            node: n,
            side,
            offsets: points.iter().map(|p| p.rest - at).collect(),
            points,
            lateral_rest: lateral,
        });
    }
    (soles, ground)
}
