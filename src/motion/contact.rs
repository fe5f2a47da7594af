//! Planted feet (after Kovar, Schreiner & Gleicher 2002, "Footskate cleanup for motion
//! capture editing"): foot contacts are detected from the heel (ankle) and toe (foot)
//! joints' height and speed with hysteresis; each contact is locked where the foot
//! landed; the legs are solved with two-bone IK so the planted joints stay put; the
//! corrections fade in and out over a few frames, and the pelvis is lowered only where a
//! leg could not otherwise reach (its floor position, and so the path, is kept).

use glam::Vec3;

use super::ik::{falloff, frame_pose, solve_two_bone, Limb};
use super::Motion;
use crate::body::{forward_kinematics, joint, Skeleton};

/// Thresholds of the contact detector (metres, m/s) and of the clean-up.
#[derive(Clone, Copy, Debug)]
pub struct ContactSettings {
    /// A joint this close above its standing height and slower than `on_speed` lands…
    pub on_height_m: f32,
    pub on_speed_mps: f32,
    /// …and lifts off once higher than `off_height_m` above it or faster than `off_speed`.
    pub off_height_m: f32,
    pub off_speed_mps: f32,
    /// Contacts shorter than this many frames are dropped (a swing foot brushing the floor).
    pub min_frames: usize,
    /// Frames over which a correction fades in before a contact and out after it.
    pub blend_frames: usize,
}

impl Default for ContactSettings {
    fn default() -> Self {
        ContactSettings {
            on_height_m: 0.03,
            on_speed_mps: 0.3,
            off_height_m: 0.05,
            off_speed_mps: 0.6,
            min_frames: 2,
            blend_frames: 4,
        }
    }
}

/// Per foot (left, right), per joint (heel = ankle, toe = foot joint): contact per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FootContacts {
    pub heel: [Vec<bool>; 2],
    pub toe: [Vec<bool>; 2],
}

const HEELS: [usize; 2] = [joint::LEFT_ANKLE, joint::RIGHT_ANKLE];
const TOES: [usize; 2] = [joint::LEFT_FOOT, joint::RIGHT_FOOT];

/// Heights of the heel and toe joints above the floor when standing on the rest skeleton.
fn standing_heights(skeleton: &Skeleton) -> (f32, f32) {
    let p = skeleton.rest_positions();
    let floor = p[joint::LEFT_FOOT].z.min(p[joint::RIGHT_FOOT].z) - Skeleton::FOOT_JOINT_HEIGHT;
    (p[joint::LEFT_ANKLE].z - floor, p[joint::LEFT_FOOT].z - floor)
}

/// Contact flags of one joint's track (`z` heights above its standing height).
fn detect_track(height: &[f32], speed: &[f32], s: &ContactSettings) -> Vec<bool> {
    let mut on = false;
    let mut out: Vec<bool> = height
        .iter()
        .zip(speed)
        .map(|(&h, &v)| {
            on = if on {
                h <= s.off_height_m && v <= s.off_speed_mps
            } else {
                h <= s.on_height_m && v <= s.on_speed_mps
            };
            on
        })
        .collect();
    // Drop contacts too short to be plants.
    let mut f = 0;
    while f < out.len() {
        if out[f] {
            let a = f;
            while f < out.len() && out[f] {
                f += 1;
            }
            if f - a < s.min_frames {
                out[a..f].iter_mut().for_each(|x| *x = false);
            }
        } else {
            f += 1;
        }
    }
    out
}

/// Detects contacts on a motion (floor at z = 0, Z up).
pub fn detect_contacts(motion: &Motion, skeleton: &Skeleton, s: &ContactSettings) -> FootContacts {
    let poses = motion.poses(skeleton);
    let (heel_h, toe_h) = standing_heights(skeleton);
    let track = |j: usize, rest: f32| -> Vec<bool> {
        let n = poses.len();
        let height: Vec<f32> = poses.iter().map(|p| p.positions[j].z - rest).collect();
        let speed: Vec<f32> = (0..n)
            .map(|f| {
                // Central difference where there are neighbours.
                let (a, b) = (f.saturating_sub(1), (f + 1).min(n - 1));
                if a == b {
                    return 0.0;
                }
                (poses[b].positions[j] - poses[a].positions[j]).truncate().length() * motion.fps / (b - a) as f32
            })
            .collect();
        detect_track(&height, &speed, s)
    };
    FootContacts {
        heel: [track(HEELS[0], heel_h), track(HEELS[1], heel_h)],
        toe: [track(TOES[0], toe_h), track(TOES[1], toe_h)],
    }
}

/// Contiguous runs of `true`.
fn segments(flags: &[bool]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut f = 0;
    while f < flags.len() {
        if flags[f] {
            let a = f;
            while f < flags.len() && flags[f] {
                f += 1;
            }
            out.push((a, f));
        } else {
            f += 1;
        }
    }
    out
}

/// Per frame, the offset that moves a joint onto its locked positions: the lock inside
/// each contact (where the joint was on average, never below `min_z`), fading to zero
/// over `blend` frames around it.
fn lock_offsets(track: &[Vec3], flags: &[bool], min_z: f32, blend: usize) -> Vec<Vec3> {
    let n = track.len();
    let mut offset = vec![Vec3::ZERO; n];
    let mut weight = vec![0.0f32; n];
    for (a, b) in segments(flags) {
        let mean = track[a..b].iter().copied().sum::<Vec3>() / (b - a) as f32;
        let lock = Vec3::new(mean.x, mean.y, mean.z.max(min_z));
        for f in a..b {
            offset[f] = lock - track[f];
            weight[f] = 1.0;
        }
        // Fade: hold the edge offset, weighted down, unless a nearer contact owns the frame.
        for k in 1..=blend {
            let w = falloff(k as f32, (blend + 1) as f32);
            if a >= k && weight[a - k] < w {
                offset[a - k] = (lock - track[a]) * w;
                weight[a - k] = w;
            }
            if b - 1 + k < n && weight[b - 1 + k] < w {
                offset[b - 1 + k] = (lock - track[b - 1]) * w;
                weight[b - 1 + k] = w;
            }
        }
    }
    offset
}

/// What the clean-up did, for reports.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CleanupReport {
    /// Frames with a planted heel or toe, per foot.
    pub planted_frames: [usize; 2],
    /// Largest pelvis drop needed to reach a planted foot (m).
    pub max_pelvis_drop_m: f32,
}

/// Plants the feet of `motion` in place (floor at z = 0): the heel and toe of each
/// contact are locked, toes kept at or above their standing height, the legs solved by
/// two-bone IK and the foot turned so the toe lands on its lock.
pub fn plant_feet(motion: &mut Motion, skeleton: &Skeleton, s: &ContactSettings) -> CleanupReport {
    let n = motion.frame_count();
    let mut report = CleanupReport::default();
    if n < 2 {
        return report;
    }
    let contacts = detect_contacts(motion, skeleton, s);
    let poses = forward_kinematics(skeleton, &motion.local_rotations, &motion.root_translation);
    let (heel_h, toe_h) = standing_heights(skeleton);
    let mut heel_target = [vec![None; n], vec![None; n]];
    let mut toe_target = [vec![None; n], vec![None; n]];
    for side in 0..2 {
        report.planted_frames[side] = (0..n)
            .filter(|&f| contacts.heel[side][f] || contacts.toe[side][f])
            .count();
        let heel: Vec<Vec3> = poses.iter().map(|p| p.positions[HEELS[side]]).collect();
        let toe: Vec<Vec3> = poses.iter().map(|p| p.positions[TOES[side]]).collect();
        let heel_off = lock_offsets(&heel, &contacts.heel[side], heel_h * 0.9, s.blend_frames);
        let toe_off = lock_offsets(&toe, &contacts.toe[side], toe_h, s.blend_frames);
        for f in 0..n {
            let (h, t) = (heel_off[f], toe_off[f]);
            match (h != Vec3::ZERO, t != Vec3::ZERO) {
                (true, true) => {
                    heel_target[side][f] = Some(heel[f] + h);
                    toe_target[side][f] = Some(toe[f] + t);
                }
                (true, false) => heel_target[side][f] = Some(heel[f] + h),
                // Toe planted, heel up (push-off): the whole foot moves with the toe.
                (false, true) => {
                    heel_target[side][f] = Some(heel[f] + t);
                    toe_target[side][f] = Some(toe[f] + t);
                }
                (false, false) => {}
            }
        }
    }
    // Lower the pelvis where a leg cannot reach its target, smoothly.
    let mut drop = vec![0.0f32; n];
    for f in 0..n {
        for side in 0..2 {
            if let Some(t) = heel_target[side][f] {
                let limb = Limb::ending_at(HEELS[side]);
                let hip = poses[f].positions[limb.root];
                let reach = 0.995 * (skeleton.offsets[limb.mid].length() + skeleton.offsets[limb.end].length());
                let r = (t - hip).truncate().length();
                if r < reach {
                    let need = (hip.z - t.z) - (reach * reach - r * r).sqrt();
                    drop[f] = drop[f].max(need);
                }
            }
        }
    }
    let radius = s.blend_frames as f32 + 1.0;
    let smooth: Vec<f32> = (0..n)
        .map(|f| {
            let lo = f.saturating_sub(s.blend_frames);
            let hi = (f + s.blend_frames + 1).min(n);
            (lo..hi)
                .map(|g| drop[g] * falloff((g as f32 - f as f32).abs(), radius))
                .fold(0.0f32, f32::max)
        })
        .collect();
    for f in 0..n {
        if smooth[f] > 0.0 {
            motion.root_translation[f].z -= smooth[f];
            report.max_pelvis_drop_m = report.max_pelvis_drop_m.max(smooth[f]);
        }
    }
    for f in 0..n {
        for side in 0..2 {
            let Some(heel) = heel_target[side][f] else { continue };
            let pose = frame_pose(motion, skeleton, f);
            solve_two_bone(motion, skeleton, &pose, f, Limb::ending_at(HEELS[side]), heel);
            if let Some(toe) = toe_target[side][f] {
                // Turn the foot about the heel so the toe lands on its lock.
                let pose = frame_pose(motion, skeleton, f);
                let (a, t) = (pose.positions[HEELS[side]], pose.positions[TOES[side]]);
                let world = crate::body::rotation::swing(t - a, toe - a) * pose.rotations[HEELS[side]];
                let parent = pose.rotations[crate::body::PARENTS[HEELS[side]] as usize];
                motion.local_rotations[f * crate::body::JOINT_COUNT + HEELS[side]] =
                    (parent.inverse() * world).normalize();
            }
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hysteresis_keeps_a_contact_through_small_wobbles() {
        let s = ContactSettings::default();
        let h = [0.10, 0.02, 0.04, 0.02, 0.01, 0.08, 0.02, 0.10];
        let v = [0.0; 8];
        // Frame 2 (0.04) is above the landing height but below the lift-off height.
        let c = detect_track(&h, &v, &s);
        assert_eq!(c, vec![false, true, true, true, true, false, false, false]);
    }

    #[test]
    fn locks_fade_in_and_out() {
        let track: Vec<Vec3> = (0..12).map(|f| Vec3::new(0.01 * f as f32, 0.0, 0.0)).collect();
        let flags: Vec<bool> = (0..12).map(|f| (4..8).contains(&f)).collect();
        let off = lock_offsets(&track, &flags, -1.0, 2);
        // Inside the contact every frame lands on the mean (x = 0.055).
        for f in 4..8 {
            assert!((track[f].x + off[f].x - 0.055).abs() < 1e-6);
        }
        // Outside, the offset shrinks to zero.
        assert!(off[3].x.abs() < off[4].x.abs() && off[1].x == 0.0 && off[10].x == 0.0);
    }
}
