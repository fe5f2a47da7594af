//! BVH of a take on the project's SMPL-X skeleton: Y up and centimetres (what Blender
//! and most BVH readers expect), Euler angles taken straight from rotation matrices.

use std::fmt::Write as _;
use std::path::Path;

use glam::{Mat3, Quat, Vec3};

use super::ExportError;
use crate::body::rotation::euler_channels_from_mat3;
use crate::body::{Skeleton, JOINT_COUNT, JOINT_NAMES, PARENTS};
use crate::motion::Motion;

/// Our Z-up world to BVH's Y-up: the inverse of [`crate::motion::npz::z_up_from_y_up`].
fn y_up_from_z_up() -> Quat {
    Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2)
}

/// BVH text of `motion` (resampled to `fps`).
pub fn bvh_string(motion: &Motion, skeleton: &Skeleton, fps: f32) -> String {
    let m = motion.resampled(fps);
    let c = y_up_from_z_up();
    let mut s = String::from("HIERARCHY\n");
    let children = |j: usize| (0..JOINT_COUNT).filter(move |&k| PARENTS[k] == j as i32);
    fn write_joint(
        s: &mut String,
        j: usize,
        depth: usize,
        skeleton: &Skeleton,
        c: Quat,
        children: &dyn Fn(usize) -> Vec<usize>,
    ) {
        let pad = "  ".repeat(depth);
        let o = c * skeleton.offsets[j] * 100.0;
        if j == 0 {
            let _ = writeln!(s, "ROOT {}", JOINT_NAMES[j]);
        } else {
            let _ = writeln!(s, "{pad}JOINT {}", JOINT_NAMES[j]);
        }
        let _ = writeln!(s, "{pad}{{");
        let _ = writeln!(s, "{pad}  OFFSET {:.4} {:.4} {:.4}", o.x, o.y, o.z);
        if j == 0 {
            let _ = writeln!(
                s,
                "{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
            );
        } else {
            let _ = writeln!(s, "{pad}  CHANNELS 3 Zrotation Xrotation Yrotation");
        }
        let kids = children(j);
        if kids.is_empty() {
            let tip = if j == 15 {
                skeleton.head_top_offset()
            } else {
                skeleton.offsets[j].normalize_or_zero() * 0.02
            };
            let e = c * tip * 100.0;
            let _ = writeln!(
                s,
                "{pad}  End Site\n{pad}  {{\n{pad}    OFFSET {:.4} {:.4} {:.4}\n{pad}  }}",
                e.x, e.y, e.z
            );
        }
        for k in kids {
            write_joint(s, k, depth + 1, skeleton, c, children);
        }
        let _ = writeln!(s, "{pad}}}");
    }
    let kids = |j: usize| children(j).collect::<Vec<_>>();
    write_joint(&mut s, 0, 0, skeleton, c, &kids);
    let _ = writeln!(s, "MOTION\nFrames: {}\nFrame Time: {:.8}", m.frame_count(), 1.0 / fps);
    // Joints in the order the hierarchy lists them (depth first).
    let mut order = Vec::new();
    fn dfs(j: usize, order: &mut Vec<usize>, kids: &dyn Fn(usize) -> Vec<usize>) {
        order.push(j);
        for k in kids(j) {
            dfs(k, order, kids);
        }
    }
    dfs(0, &mut order, &kids);
    for f in 0..m.frame_count() {
        let local = m.frame_rotations(f);
        let t: Vec3 = c * m.root_translation[f] * 100.0;
        let mut line = format!("{:.4} {:.4} {:.4}", t.x, t.y, t.z);
        for &j in &order {
            let r = Mat3::from_quat(c * local[j] * c.conjugate());
            let e = euler_channels_from_mat3(*b"ZXY", r);
            let _ = write!(
                line,
                " {:.5} {:.5} {:.5}",
                e[0].to_degrees(),
                e[1].to_degrees(),
                e[2].to_degrees()
            );
        }
        s += &line;
        s.push('\n');
    }
    s
}

/// Writes a BVH file.
pub fn write_bvh(motion: &Motion, skeleton: &Skeleton, fps: f32, path: &Path) -> Result<(), ExportError> {
    std::fs::write(path, bvh_string(motion, skeleton, fps)).map_err(|e| ExportError::write(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::bvh::Bvh;
    use glam::EulerRot;

    #[test]
    fn our_bvh_reads_back_to_the_same_joint_positions() {
        let s = Skeleton::rest();
        let mut m = Motion::rest(20.0, 3, &s);
        for f in 0..3 {
            for j in 0..JOINT_COUNT {
                m.local_rotations[f * JOINT_COUNT + j] = Quat::from_euler(
                    EulerRot::XYZ,
                    0.1 * f as f32 + 0.01 * j as f32,
                    -0.2,
                    0.3 * (j % 3) as f32,
                );
            }
            m.root_translation[f] = Vec3::new(0.5 * f as f32, 1.0, 0.9);
        }
        let text = bvh_string(&m, &s, 20.0);
        let b = Bvh::parse(&text, "take.bvh").unwrap();
        assert_eq!(b.joints.len(), JOINT_COUNT);
        let ours = m.poses(&s);
        let up = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
        for f in 0..3 {
            let p = b.pose(f);
            for (k, joint) in b.joints.iter().enumerate() {
                let j = crate::body::skeleton::joint_index(&joint.name).unwrap();
                let back = up * p.positions[k] / 100.0;
                assert!(
                    (back - ours[f].positions[j]).length() < 1e-3,
                    "{} frame {f}",
                    joint.name
                );
            }
        }
    }
}
