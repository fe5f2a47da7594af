//! Smooth joins: bend the frames before a fixed continuation so that pose and velocity
//! both carry over it (a loop's wrap, where in-painting alone leaves a small pop).

use glam::{Quat, Vec3};

use super::Motion;
use super::EXPRESSION_COUNT;
use crate::body::skeleton::JOINT_COUNT;

/// Frames over which a velocity difference is taken up before a join.
const VELOCITY_FRAMES: f32 = 3.0;

/// Makes frames `join_frame - span_frames .. join_frame` lead into `join_frame` and
/// `join_frame + 1` (which stay as they are) with the same pose and velocity, for every
/// joint rotation, the root and the expressions.
///
/// Each channel gets a correction that is zero, with zero slope, just before the span
/// and, on its last frame, puts the channel where the continuation's first step leads
/// back to (so the second difference at `join_frame` is zero) with the frames' own
/// velocity bent to the continuation's. Rotations are corrected in the tangent space of
/// the continuation's pose. Does nothing if the motion is too short.
pub fn join_c1(m: &mut Motion, join_frame: usize, span_frames: usize) {
    let n = join_frame;
    if span_frames < 2 || n < span_frames.max(2) || n + 1 >= m.frame_count() {
        return;
    }
    // The value's difference is spread over the span (zero with zero slope at its
    // start, whole with zero slope at its end); the velocity's over the last few frames
    // only, d·e^(−d/τ) frames before the end, so a fast continuation does not make the
    // whole span overshoot.
    let k = span_frames as f32;
    let weights: Vec<(f32, f32)> = (0..span_frames)
        .map(|i| {
            let s = (i + 1) as f32 / k;
            let d = (span_frames - 1 - i) as f32;
            (s * s * (3.0 - 2.0 * s), -d * (-d / VELOCITY_FRAMES).exp())
        })
        .collect();
    let first = n - span_frames;
    for j in 0..JOINT_COUNT {
        let rot = &mut m.local_rotations;
        let reference = rot[n * JOINT_COUNT + j];
        let inv = reference.inverse();
        // Rotation vectors relative to the continuation's pose, on the short way round.
        let log = |q: Quat| {
            let d = inv * q;
            let d = if d.w < 0.0 { -d } else { d };
            d.to_scaled_axis()
        };
        let r: Vec<Vec3> = (first..n + 2).map(|f| log(rot[f * JOINT_COUNT + j])).collect();
        let at = |f: usize| r[f - first];
        let (a, b, next) = (at(n - 2), at(n - 1), at(n + 1));
        let value = -next - b;
        let slope = next - (b - a);
        for (i, &(h01, h11)) in weights.iter().enumerate() {
            let corrected = r[i] + h01 * value + h11 * slope;
            rot[(first + i) * JOINT_COUNT + j] = (reference * Quat::from_scaled_axis(corrected)).normalize();
        }
    }
    let root = &mut m.root_translation;
    let value = 2.0 * root[n] - root[n + 1] - root[n - 1];
    let slope = (root[n + 1] - root[n]) - (root[n - 1] - root[n - 2]);
    for (i, &(h01, h11)) in weights.iter().enumerate() {
        root[first + i] += h01 * value + h11 * slope;
    }
    let e = &mut m.expressions;
    if e.len() >= (n + 2) * EXPRESSION_COUNT {
        for c in 0..EXPRESSION_COUNT {
            let at = |f: usize| e[f * EXPRESSION_COUNT + c];
            let value = 2.0 * at(n) - at(n + 1) - at(n - 1);
            let slope = (at(n + 1) - at(n)) - (at(n - 1) - at(n - 2));
            for (i, &(h01, h11)) in weights.iter().enumerate() {
                e[(first + i) * EXPRESSION_COUNT + c] += h01 * value + h11 * slope;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::skeleton::Skeleton;

    /// A take whose frames before 30 swing one way and whose continuation from 30 on is
    /// another motion: after the join, value and velocity carry over frame 30.
    #[test]
    fn a_broken_join_becomes_c1_and_frames_before_the_span_stay() {
        let skeleton = Skeleton::rest();
        let mut m = Motion::rest(20.0, 40, &skeleton);
        for f in 0..40 {
            let t = f as f32 / 20.0;
            let angle = if f < 30 { 0.8 * t } else { 0.2 - 0.5 * (t - 1.5) };
            m.local_rotations[f * JOINT_COUNT + 16] = Quat::from_rotation_z(angle);
            m.root_translation[f] = if f < 30 {
                Vec3::new(t, 0.0, 0.9)
            } else {
                Vec3::new(2.0 + 0.5 * t, 0.1, 0.9)
            };
        }
        let before = m.clone();
        join_c1(&mut m, 30, 10);
        for f in (0..20).chain(30..40) {
            assert_eq!(
                m.local_rotations[f * JOINT_COUNT + 16],
                before.local_rotations[f * JOINT_COUNT + 16]
            );
            assert_eq!(m.root_translation[f], before.root_translation[f]);
        }
        let angle = |f: usize| m.local_rotations[f * JOINT_COUNT + 16].to_scaled_axis().z;
        // Second difference across the join is as small as inside the continuation.
        let accel = angle(31) - 2.0 * angle(30) + angle(29);
        assert!(accel.abs() < 2e-3, "{accel}");
        let x = |f: usize| m.root_translation[f];
        assert!((x(31) - 2.0 * x(30) + x(29)).length() < 1e-4);
        // Before, the join jumped by more than a metre and turned 0.8 rad back.
        let b = |f: usize| before.root_translation[f];
        assert!((b(31) - 2.0 * b(30) + b(29)).length() > 0.5);
        // And it bends smoothly: no step inside the span larger than the two ends' steps.
        let steps: Vec<f32> = (20..31).map(|f| (x(f + 1) - x(f)).length()).collect();
        assert!(steps.windows(2).all(|w| (w[1] - w[0]).abs() < 0.1), "{steps:?}");
    }

    #[test]
    fn too_short_motions_are_left_alone() {
        let skeleton = Skeleton::rest();
        let mut m = Motion::rest(20.0, 5, &skeleton);
        m.root_translation[4].x = 1.0;
        let before = m.clone();
        join_c1(&mut m, 4, 10);
        join_c1(&mut m, 4, 2);
        assert_eq!(m, before);
    }
}
