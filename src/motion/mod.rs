//! Motion data: the `Motion` type, the paper's feature layouts, import (BVH, BEAT2 npz),
//! retargeting onto the SMPL-X skeleton, resampling, mirroring and the dataset builder.

pub mod bvh;
pub mod contact;
pub mod dataset;
pub mod features;
pub mod filter;
pub mod ik;
mod load;
pub mod npz;
pub mod path;
pub mod reach;
pub mod retarget;
pub mod seam;
pub mod stats;
pub mod upper_npy;

use glam::{Quat, Vec3};

pub use load::load_motion_file;

use crate::body::rotation::mirror_quat;
use crate::body::skeleton::mirror_joint;
use crate::body::{forward_kinematics, Pose, Skeleton, JOINT_COUNT};

/// Number of face expression coefficients (SMPL-X / FLAME).
pub const EXPRESSION_COUNT: usize = 100;

/// Errors of motion import and processing; each names the file (and line) at fault.
#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    #[error("{file}:{line}: {message}")]
    Parse { file: String, line: usize, message: String },
    #[error("{file}: {message}")]
    Invalid { file: String, message: String },
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
}

impl MotionError {
    pub(crate) fn invalid(file: &str, message: impl Into<String>) -> MotionError {
        MotionError::Invalid {
            file: file.to_string(),
            message: message.into(),
        }
    }
    pub(crate) fn io(file: &std::path::Path, source: std::io::Error) -> MotionError {
        MotionError::Io {
            file: file.display().to_string(),
            source,
        }
    }
}

/// A motion on the SMPL-X skeleton: per-frame local joint rotations, the pelvis's world
/// position (Z up, metres) and face expression coefficients.
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    /// Frames per second.
    pub fps: f32,
    /// `frames × 55` parent-relative rotations, SMPL-X order.
    pub local_rotations: Vec<Quat>,
    /// Pelvis world position per frame.
    pub root_translation: Vec<Vec3>,
    /// `frames × 100` expression coefficients (zeros where the source has none).
    pub expressions: Vec<f32>,
    /// Whether the source carried hands and face (fingers, jaw, expressions).
    pub has_details: bool,
}

impl Motion {
    /// A motion of `frames` frames in the rest pose, pelvis at rest height.
    pub fn rest(fps: f32, frames: usize, skeleton: &Skeleton) -> Motion {
        Motion {
            fps,
            local_rotations: vec![Quat::IDENTITY; frames * JOINT_COUNT],
            root_translation: vec![Vec3::new(0.0, 0.0, skeleton.rest_pelvis_height()); frames],
            expressions: vec![0.0; frames * EXPRESSION_COUNT],
            has_details: false,
        }
    }

    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.root_translation.len()
    }

    /// Duration in seconds (frames / fps).
    pub fn duration_secs(&self) -> f32 {
        self.frame_count() as f32 / self.fps
    }

    /// The 55 local rotations of one frame.
    pub fn frame_rotations(&self, frame_idx: usize) -> &[Quat] {
        &self.local_rotations[frame_idx * JOINT_COUNT..(frame_idx + 1) * JOINT_COUNT]
    }

    /// World poses of all frames.
    pub fn poses(&self, skeleton: &Skeleton) -> Vec<Pose> {
        forward_kinematics(skeleton, &self.local_rotations, &self.root_translation)
    }

    /// Frames `range` as a motion of its own.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Motion {
        Motion {
            fps: self.fps,
            local_rotations: self.local_rotations[range.start * JOINT_COUNT..range.end * JOINT_COUNT].to_vec(),
            root_translation: self.root_translation[range.clone()].to_vec(),
            expressions: self.expressions[range.start * EXPRESSION_COUNT..range.end * EXPRESSION_COUNT].to_vec(),
            has_details: self.has_details,
        }
    }

    /// Checks lengths and finiteness; `file` names the source in the error.
    pub fn validate(&self, file: &str) -> Result<(), MotionError> {
        let n = self.frame_count();
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(MotionError::invalid(
                file,
                format!("frame rate {} is not a positive number", self.fps),
            ));
        }
        if self.local_rotations.len() != n * JOINT_COUNT || self.expressions.len() != n * EXPRESSION_COUNT {
            return Err(MotionError::invalid(
                file,
                "rotation/expression arrays do not match the frame count",
            ));
        }
        if let Some(i) = self.root_translation.iter().position(|t| !t.is_finite()) {
            return Err(MotionError::invalid(
                file,
                format!("frame {i}: root translation is not finite"),
            ));
        }
        if let Some(i) = self.local_rotations.iter().position(|q| !q.is_finite()) {
            return Err(MotionError::invalid(
                file,
                format!(
                    "frame {}: joint {} rotation is not finite",
                    i / JOINT_COUNT,
                    i % JOINT_COUNT
                ),
            ));
        }
        if let Some(i) = self.expressions.iter().position(|e| !e.is_finite()) {
            return Err(MotionError::invalid(
                file,
                format!("frame {}: expression is not finite", i / EXPRESSION_COUNT),
            ));
        }
        Ok(())
    }

    /// Left/right mirror image across the YZ plane (x → −x). Mirroring twice is the
    /// identity. Expression coefficients are kept: FLAME's PCA basis has no simple
    /// left/right permutation.
    pub fn mirrored(&self) -> Motion {
        let mut local_rotations = Vec::with_capacity(self.local_rotations.len());
        for frame in self.local_rotations.chunks_exact(JOINT_COUNT) {
            for j in 0..JOINT_COUNT {
                local_rotations.push(mirror_quat(frame[mirror_joint(j)]));
            }
        }
        Motion {
            fps: self.fps,
            local_rotations,
            root_translation: self
                .root_translation
                .iter()
                .map(|t| Vec3::new(-t.x, t.y, t.z))
                .collect(),
            expressions: self.expressions.clone(),
            has_details: self.has_details,
        }
    }

    /// Resamples to `fps`: slerp for rotations, linear for positions and expressions.
    /// The output spans the same time, starting at the first frame.
    pub fn resampled(&self, fps: f32) -> Motion {
        let n = self.frame_count();
        if n == 0 || (fps - self.fps).abs() < 1e-6 {
            let mut m = self.clone();
            m.fps = fps;
            return m;
        }
        let out_frames = (((n - 1) as f64) * fps as f64 / self.fps as f64 + 1e-6).floor() as usize + 1;
        let mut out = Motion {
            fps,
            local_rotations: Vec::with_capacity(out_frames * JOINT_COUNT),
            root_translation: Vec::with_capacity(out_frames),
            expressions: Vec::with_capacity(out_frames * EXPRESSION_COUNT),
            has_details: self.has_details,
        };
        for k in 0..out_frames {
            let s = k as f64 * self.fps as f64 / fps as f64;
            let i0 = (s.floor() as usize).min(n - 1);
            let i1 = (i0 + 1).min(n - 1);
            let a = (s - i0 as f64) as f32;
            let (r0, r1) = (self.frame_rotations(i0), self.frame_rotations(i1));
            for j in 0..JOINT_COUNT {
                out.local_rotations.push(r0[j].slerp(r1[j], a).normalize());
            }
            out.root_translation
                .push(self.root_translation[i0].lerp(self.root_translation[i1], a));
            let (e0, e1) = (i0 * EXPRESSION_COUNT, i1 * EXPRESSION_COUNT);
            for c in 0..EXPRESSION_COUNT {
                out.expressions
                    .push(self.expressions[e0 + c] * (1.0 - a) + self.expressions[e1 + c] * a);
            }
        }
        out
    }

    /// Puts the motion on a level floor: the lowest foot joint stands at
    /// [`Skeleton::FOOT_JOINT_HEIGHT`]. The floor is the lower envelope of the feet
    /// (10th percentiles per half second) fitted by a straight line over time, so mocap whose floor
    /// drifts or slopes by a few centimetres is levelled, and one glitch frame does not
    /// lift the clip.
    pub fn grounded(mut self, skeleton: &Skeleton) -> Motion {
        let poses = self.poses(skeleton);
        if poses.is_empty() {
            return self;
        }
        let lows: Vec<f32> = poses
            .iter()
            .map(|p| {
                [7, 8, 10, 11]
                    .iter()
                    .map(|&j| p.positions[j].z)
                    .fold(f32::INFINITY, f32::min)
            })
            .collect();
        let per_window = ((self.fps * 0.5).round() as usize).max(1);
        let points: Vec<(f32, f32)> = lows
            .chunks(per_window)
            .enumerate()
            .map(|(k, c)| {
                let t = (k * per_window) as f32 + 0.5 * (c.len() as f32 - 1.0);
                let mut sorted = c.to_vec();
                sorted.sort_by(f32::total_cmp);
                (t, sorted[sorted.len() / 10])
            })
            .collect();
        let floor = fit_line(&points);
        for (f, t) in self.root_translation.iter_mut().enumerate() {
            t.z += Skeleton::FOOT_JOINT_HEIGHT - (floor.0 + floor.1 * f as f32);
        }
        self
    }
}

/// Least-squares line (intercept, slope) through points; a constant for fewer than
/// three points (too few to tell a slope from a step).
fn fit_line(points: &[(f32, f32)]) -> (f32, f32) {
    let n = points.len() as f32;
    let mean_t = points.iter().map(|p| p.0).sum::<f32>() / n;
    let mean_z = points.iter().map(|p| p.1).sum::<f32>() / n;
    if points.len() < 3 {
        let low = points.iter().map(|p| p.1).fold(f32::INFINITY, f32::min);
        return (low, 0.0);
    }
    let var = points.iter().map(|p| (p.0 - mean_t).powi(2)).sum::<f32>();
    let cov = points.iter().map(|p| (p.0 - mean_t) * (p.1 - mean_z)).sum::<f32>();
    let slope = if var > 0.0 { cov / var } else { 0.0 };
    (mean_z - slope * mean_t, slope)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::EulerRot;

    fn wavy(frames: usize) -> Motion {
        let s = Skeleton::rest();
        let mut m = Motion::rest(30.0, frames, &s);
        for f in 0..frames {
            for j in 0..JOINT_COUNT {
                let t = f as f32 * 0.1 + j as f32;
                m.local_rotations[f * JOINT_COUNT + j] =
                    Quat::from_euler(EulerRot::XYZ, t.sin() * 0.5, t.cos() * 0.3, (0.7 * t).sin());
            }
            m.root_translation[f] = Vec3::new(f as f32 * 0.03, (f as f32 * 0.2).sin(), 0.9);
        }
        m
    }

    #[test]
    fn mirroring_twice_is_identity_and_mirrors_positions() {
        let s = Skeleton::rest();
        let m = wavy(10);
        let back = m.mirrored().mirrored();
        assert_eq!(m.local_rotations, back.local_rotations);
        assert_eq!(m.root_translation, back.root_translation);
        let (p, q) = (m.poses(&s), m.mirrored().poses(&s));
        for (a, b) in p.iter().zip(&q) {
            for j in 0..JOINT_COUNT {
                let mj = mirror_joint(j);
                let pa = a.positions[j];
                assert!((Vec3::new(-pa.x, pa.y, pa.z) - b.positions[mj]).length() < 1e-5);
            }
        }
    }

    #[test]
    fn resampling_keeps_endpoints_and_interpolates() {
        let m = wavy(31);
        let r = m.resampled(20.0);
        assert_eq!(r.frame_count(), 21);
        assert!((r.root_translation[20] - m.root_translation[30]).length() < 1e-5);
        // Frame 1 of 20 fps = frame 1.5 of 30 fps.
        let mid = m.root_translation[1].lerp(m.root_translation[2], 0.5);
        assert!((r.root_translation[1] - mid).length() < 1e-5);
        let q = m.frame_rotations(1)[3].slerp(m.frame_rotations(2)[3], 0.5);
        assert!(r.frame_rotations(1)[3].dot(q).abs() > 1.0 - 1e-6);
    }

    #[test]
    fn validate_names_the_bad_frame() {
        let mut m = wavy(4);
        m.root_translation[2].x = f32::NAN;
        let e = m.validate("clip.bvh").unwrap_err().to_string();
        assert!(e.contains("clip.bvh") && e.contains("frame 2"), "{e}");
    }
}
