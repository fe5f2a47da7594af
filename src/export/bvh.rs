//! BVH of a take on the project's SMPL-X skeleton: Y up, facing +Z, centimetres (what
//! Blender and most BVH readers expect), `Zrotation Xrotation Yrotation` channels whose
//! angles are read straight off each rotation matrix (no quaternion round trip).

use std::fmt::Write as _;
use std::path::Path;

use glam::{DMat3, DQuat, Vec3};

use super::gltf::prepared_take;
use super::ExportError;
use crate::body::{Skeleton, JOINT_COUNT, JOINT_NAMES, PARENTS};
use crate::motion::Motion;

/// Our Z-up world to BVH's Y-up one, (x, y, z) → (x, z, −y): the inverse of
/// [`crate::motion::npz::z_up_from_y_up`], the same change of axes as glTF's.
fn y_up_from_z_up() -> DQuat {
    DQuat::from_rotation_x(-std::f64::consts::FRAC_PI_2)
}

/// Intrinsic Z-X-Y Euler angles (radians) of a rotation matrix, R = Rz(z)·Rx(x)·Ry(y), as
/// BVH's `Zrotation Xrotation Yrotation` channels compose them.
///
/// With R = Rz·Rx·Ry the matrix entries are r21 = sin x, r20 = −cos x·sin y,
/// r22 = cos x·cos y, r01 = −sin z·cos x, r11 = cos z·cos x, so each angle is one atan2
/// of two entries. At x = ±90° (gimbal lock) z and y turn about the same axis; y is then
/// zero and z takes the whole turn, from r10 = sin z, r00 = cos z.
pub fn euler_zxy_from_matrix(r: &DMat3) -> [f64; 3] {
    // glam is column-major: r.col(c)[row].
    let e = |row: usize, col: usize| r.col(col)[row];
    let sx = e(2, 1).clamp(-1.0, 1.0);
    let x = sx.asin();
    let cx = (e(2, 0).powi(2) + e(2, 2).powi(2)).sqrt();
    if cx > 1e-9 {
        let y = (-e(2, 0)).atan2(e(2, 2));
        let z = (-e(0, 1)).atan2(e(1, 1));
        [z, x, y]
    } else {
        let z = e(1, 0).atan2(e(0, 0));
        [z, x, 0.0]
    }
}

/// Children of joint `j` in SMPL-X order.
fn children(j: usize) -> Vec<usize> {
    (0..JOINT_COUNT).filter(|&k| PARENTS[k] == j as i32).collect()
}

fn write_joint(s: &mut String, j: usize, depth: usize, skeleton: &Skeleton, c: DQuat) {
    let pad = "  ".repeat(depth);
    let cm = |v: Vec3| c * (v.as_dvec3() * 100.0);
    let o = cm(skeleton.offsets[j]);
    let kind = if j == 0 { "ROOT" } else { "JOINT" };
    let _ = writeln!(s, "{pad}{kind} {}", JOINT_NAMES[j]);
    let _ = writeln!(s, "{pad}{{");
    let _ = writeln!(s, "{pad}  OFFSET {:.5} {:.5} {:.5}", o.x, o.y, o.z);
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
        // Leaves get a short End Site along their bone (the head's reaches its top), so
        // importers can give the last bone a length and direction.
        let tip = if j == crate::body::joint::HEAD {
            skeleton.head_top_offset()
        } else {
            skeleton.offsets[j].normalize_or_zero() * 0.02
        };
        let e = cm(tip);
        let _ = writeln!(
            s,
            "{pad}  End Site\n{pad}  {{\n{pad}    OFFSET {:.5} {:.5} {:.5}\n{pad}  }}",
            e.x, e.y, e.z
        );
    }
    for k in kids {
        write_joint(s, k, depth + 1, skeleton, c);
    }
    let _ = writeln!(s, "{pad}}}");
}

/// Joints in the order the hierarchy lists them (depth first), which is the order of
/// their channels in each frame line.
pub fn channel_order() -> Vec<usize> {
    fn dfs(j: usize, order: &mut Vec<usize>) {
        order.push(j);
        for k in children(j) {
            dfs(k, order);
        }
    }
    let mut order = Vec::with_capacity(JOINT_COUNT);
    dfs(0, &mut order);
    order
}

/// BVH text of `motion`, resampled to `fps`.
pub fn bvh_string(motion: &Motion, skeleton: &Skeleton, fps: f32) -> Result<String, ExportError> {
    let m = prepared_take(motion, fps, false, "take.bvh")?;
    let c = y_up_from_z_up();
    let cm = DMat3::from_quat(c);
    let mut s = String::from("HIERARCHY\n");
    write_joint(&mut s, 0, 0, skeleton, c);
    let _ = writeln!(
        s,
        "MOTION\nFrames: {}\nFrame Time: {:.8}",
        m.frame_count(),
        1.0 / fps as f64
    );
    let order = channel_order();
    for f in 0..m.frame_count() {
        let local = m.frame_rotations(f);
        let t = c * (m.root_translation[f].as_dvec3() * 100.0);
        let _ = write!(s, "{:.5} {:.5} {:.5}", t.x, t.y, t.z);
        for &j in &order {
            let q = local[j].as_dquat().normalize();
            let r = cm * DMat3::from_quat(q) * cm.transpose();
            let e = euler_zxy_from_matrix(&r);
            let _ = write!(
                s,
                " {:.6} {:.6} {:.6}",
                e[0].to_degrees(),
                e[1].to_degrees(),
                e[2].to_degrees()
            );
        }
        s.push('\n');
    }
    Ok(s)
}

/// Writes a BVH file of `motion` at `fps`.
pub fn write_bvh(motion: &Motion, skeleton: &Skeleton, fps: f32, path: &Path) -> Result<(), ExportError> {
    let text = bvh_string(motion, skeleton, fps).map_err(|e| with_path(e, path))?;
    super::gltf::write_file(path, text.as_bytes())
}

/// Puts the real output path into an error raised before the file was named.
pub(crate) fn with_path(e: ExportError, path: &Path) -> ExportError {
    let p = path.display().to_string();
    match e {
        ExportError::Write { message, .. } => ExportError::Write { path: p, message },
        ExportError::Invalid { message, .. } => ExportError::Invalid { path: p, message },
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::rotation::quat_from_euler_channels;
    use crate::motion::bvh::Bvh;
    use glam::{EulerRot, Quat};

    #[test]
    fn euler_from_matrix_inverts_bvh_composition_even_at_gimbal_lock() {
        for a in [
            [0.4f64, -0.3, 1.1],
            [-2.9, 1.2, -3.0],
            [0.0, std::f64::consts::FRAC_PI_2, 0.7],
            [1.0, -std::f64::consts::FRAC_PI_2, 0.0],
        ] {
            let r = DMat3::from_rotation_z(a[0]) * DMat3::from_rotation_x(a[1]) * DMat3::from_rotation_y(a[2]);
            let e = euler_zxy_from_matrix(&r);
            let back = DMat3::from_rotation_z(e[0]) * DMat3::from_rotation_x(e[1]) * DMat3::from_rotation_y(e[2]);
            assert!(
                (back - r).to_cols_array().iter().all(|d| d.abs() < 1e-9),
                "{a:?} → {e:?}"
            );
            // Our importer composes the channels the same way.
            let q = quat_from_euler_channels(b"ZXY", &e.map(|x| x as f32));
            assert!(q.dot(Quat::from_mat3(&r.as_mat3())).abs() > 1.0 - 1e-6);
        }
    }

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
        let text = bvh_string(&m, &s, 20.0).unwrap();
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
                    (back - ours[f].positions[j]).length() < 1e-4,
                    "{} frame {f}",
                    joint.name
                );
            }
        }
    }
}
