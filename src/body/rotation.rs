//! Rotation conversions on glam: axis-angle, quaternion, 6D (PyTorch3D's convention: the
//! first two rows of the matrix), matrix, Euler, and the yaw used for heading.

use glam::{EulerRot, Mat3, Quat, Vec3};

/// Quaternion from an axis-angle vector (direction = axis, length = angle in radians).
pub fn quat_from_axis_angle(v: Vec3) -> Quat {
    let angle = v.length();
    if angle < 1e-12 {
        // First-order: q ≈ (v/2, 1), exact enough below f32 resolution.
        return Quat::from_xyzw(0.5 * v.x, 0.5 * v.y, 0.5 * v.z, 1.0).normalize();
    }
    Quat::from_axis_angle(v / angle, angle)
}

/// Axis-angle vector of a quaternion, angle in [0, π].
pub fn axis_angle_from_quat(q: Quat) -> Vec3 {
    let q = if q.w < 0.0 { -q } else { q };
    let s = Vec3::new(q.x, q.y, q.z);
    let sin_half = s.length();
    if sin_half < 1e-12 {
        return 2.0 * s;
    }
    let angle = 2.0 * sin_half.atan2(q.w);
    s * (angle / sin_half)
}

/// 6D representation: the first two rows of the rotation matrix (PyTorch3D).
pub fn rot6d_from_mat3(m: Mat3) -> [f32; 6] {
    // glam is column-major: row r is (x_axis[r], y_axis[r], z_axis[r]).
    [m.x_axis.x, m.y_axis.x, m.z_axis.x, m.x_axis.y, m.y_axis.y, m.z_axis.y]
}

/// Rotation matrix from 6D by Gram–Schmidt (PyTorch3D's `rotation_6d_to_matrix`).
/// Degenerate input (zero or parallel rows) gives the identity rather than NaN.
pub fn mat3_from_rot6d(d: &[f32]) -> Mat3 {
    let a1 = Vec3::new(d[0], d[1], d[2]);
    let a2 = Vec3::new(d[3], d[4], d[5]);
    let b1 = a1.normalize_or_zero();
    let b2 = (a2 - b1.dot(a2) * b1).normalize_or_zero();
    if b1 == Vec3::ZERO || b2 == Vec3::ZERO {
        return Mat3::IDENTITY;
    }
    let b3 = b1.cross(b2);
    // Rows b1, b2, b3 → columns of the transpose.
    Mat3::from_cols(b1, b2, b3).transpose()
}

/// 6D of a quaternion.
pub fn rot6d_from_quat(q: Quat) -> [f32; 6] {
    rot6d_from_mat3(Mat3::from_quat(q))
}

/// Quaternion from 6D.
pub fn quat_from_rot6d(d: &[f32]) -> Quat {
    Quat::from_mat3(&mat3_from_rot6d(d)).normalize()
}

/// Rotation about Z by `angle` radians.
pub fn rot_z(angle: f32) -> Quat {
    Quat::from_rotation_z(angle)
}

/// Yaw (heading) of a global orientation: the Z angle of its ZYX Euler decomposition
/// R = Rz(yaw)·Ry·Rx, as STMC's smplrifke features use.
pub fn yaw_of(q: Quat) -> f32 {
    q.to_euler(EulerRot::ZYX).0
}

/// The orientation with its heading removed: Rz(-yaw)·q = Ry·Rx.
pub fn remove_yaw(q: Quat) -> Quat {
    (rot_z(-yaw_of(q)) * q).normalize()
}

/// Wraps an angle into [-π, π).
pub fn wrap_angle(a: f32) -> f32 {
    (a + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU) - std::f32::consts::PI
}

/// Rotation from Euler angles applied in the listed axis order as intrinsic rotations
/// (BVH's convention: `CHANNELS … Zrotation Xrotation Yrotation` means Rz·Rx·Ry).
pub fn quat_from_euler_channels(axes: &[u8], angles_rad: &[f32]) -> Quat {
    let mut q = Quat::IDENTITY;
    for (axis, angle) in axes.iter().zip(angles_rad) {
        let r = match axis {
            b'X' => Quat::from_rotation_x(*angle),
            b'Y' => Quat::from_rotation_y(*angle),
            _ => Quat::from_rotation_z(*angle),
        };
        q *= r;
    }
    q.normalize()
}

/// Euler angles (radians) in the given intrinsic axis order from a rotation matrix,
/// straight from the matrix (no quaternion round trip), the inverse of
/// [`quat_from_euler_channels`] for three distinct axes.
pub fn euler_channels_from_mat3(axes: [u8; 3], m: Mat3) -> [f32; 3] {
    let order = match axes {
        [b'X', b'Y', b'Z'] => EulerRot::XYZ,
        [b'X', b'Z', b'Y'] => EulerRot::XZY,
        [b'Y', b'X', b'Z'] => EulerRot::YXZ,
        [b'Y', b'Z', b'X'] => EulerRot::YZX,
        [b'Z', b'X', b'Y'] => EulerRot::ZXY,
        _ => EulerRot::ZYX,
    };
    let (a, b, c) = Quat::from_mat3(&m).to_euler(order);
    [a, b, c]
}

/// The rotation that turns frame (`from_primary`, `from_secondary`) onto
/// (`to_primary`, `to_secondary`): primaries matched exactly, secondaries as closely as
/// possible. None when a pair is degenerate (zero or parallel vectors).
pub fn rotation_between_frames(
    from_primary: Vec3,
    from_secondary: Vec3,
    to_primary: Vec3,
    to_secondary: Vec3,
) -> Option<Quat> {
    let f = orthonormal_frame(from_primary, from_secondary)?;
    let t = orthonormal_frame(to_primary, to_secondary)?;
    Some(Quat::from_mat3(&(t * f.transpose())).normalize())
}

/// Columns (x = primary, y = secondary made orthogonal, z = x × y).
fn orthonormal_frame(primary: Vec3, secondary: Vec3) -> Option<Mat3> {
    let x = primary.try_normalize()?;
    let y = (secondary - x.dot(secondary) * x).try_normalize()?;
    Some(Mat3::from_cols(x, y, x.cross(y)))
}

/// The smallest rotation taking direction `from` onto `to` (identity if degenerate).
pub fn swing(from: Vec3, to: Vec3) -> Quat {
    match (from.try_normalize(), to.try_normalize()) {
        (Some(a), Some(b)) => Quat::from_rotation_arc(a, b),
        _ => Quat::IDENTITY,
    }
}

/// The mirror image of a rotation across the YZ plane (x → −x): M·R·M, M = diag(−1, 1, 1).
pub fn mirror_quat(q: Quat) -> Quat {
    Quat::from_xyzw(q.x, -q.y, -q.z, q.w)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Quat, b: Quat, tol: f32) -> bool {
        a.dot(b).abs() > 1.0 - tol
    }

    #[test]
    fn conversions_round_trip() {
        let qs = [
            Quat::IDENTITY,
            Quat::from_euler(EulerRot::ZYX, 0.3, -1.2, 2.9),
            Quat::from_axis_angle(Vec3::new(1.0, 2.0, -0.5).normalize(), 3.1),
            Quat::from_axis_angle(Vec3::Y, 1e-7),
        ];
        for q in qs {
            assert!(close(quat_from_axis_angle(axis_angle_from_quat(q)), q, 1e-6));
            assert!(close(quat_from_rot6d(&rot6d_from_quat(q)), q, 1e-6));
            let m = Mat3::from_quat(q);
            let r6 = rot6d_from_mat3(m);
            // Rows of the matrix (PyTorch3D's layout).
            assert!((r6[0] - m.row(0).x).abs() < 1e-7 && (r6[4] - m.row(1).y).abs() < 1e-7);
        }
    }

    #[test]
    fn yaw_removal_leaves_tilt() {
        let tilt = Quat::from_rotation_y(0.2) * Quat::from_rotation_x(-0.1);
        let q = rot_z(2.5) * tilt;
        assert!((yaw_of(q) - 2.5).abs() < 1e-5);
        assert!(close(remove_yaw(q), tilt, 1e-6));
    }

    #[test]
    fn bvh_euler_order_is_intrinsic_and_inverts() {
        let a = [0.4f32, -0.3, 1.1];
        let q = quat_from_euler_channels(b"ZXY", &a);
        let expected = Quat::from_rotation_z(a[0]) * Quat::from_rotation_x(a[1]) * Quat::from_rotation_y(a[2]);
        assert!(close(q, expected, 1e-7));
        let back = euler_channels_from_mat3(*b"ZXY", Mat3::from_quat(q));
        assert!(close(quat_from_euler_channels(b"ZXY", &back), q, 1e-6));
    }

    #[test]
    fn frames_and_mirror() {
        let q = rotation_between_frames(Vec3::X, Vec3::Y, Vec3::Y, -Vec3::X).unwrap();
        assert!((q * Vec3::X - Vec3::Y).length() < 1e-6);
        assert!(rotation_between_frames(Vec3::X, Vec3::X, Vec3::Y, Vec3::Z).is_none());
        let r = Quat::from_euler(EulerRot::XYZ, 0.3, 0.2, -0.7);
        let v = Vec3::new(0.3, -0.5, 0.8);
        let m = |v: Vec3| Vec3::new(-v.x, v.y, v.z);
        assert!((mirror_quat(r) * m(v) - m(r * v)).length() < 1e-6);
    }
}
