//! The paper's yardsticks (§4.2, Table 1, Table 4) and two motion-quality checks, on
//! joint positions decoded from body features (24 SMPL joints, world metres, Z up, at
//! [`FEATURE_FPS`]). Every function states its definition and units.
//!
//! Over 600 lines on purpose, one role: the metrics side by side, so that one table
//! above defines them all and their shared helpers (speeds, low-pass, correlation) stay
//! in one place.
//!
//! | metric | definition | units |
//! |---|---|---|
//! | [`beat_consistency`] | EMAGE's BC with gated beats: per upper-body joint, mean over audio onsets of exp(−d²/2σ²), d = distance to the nearest motion beat (local minimum of that joint's 2.5 Hz low-passed speed with strokes faster than 0.3 m/s before and after); mean over joints | 0–1 |
//! | [`beat_consistency_emage`] | the same with EMAGE's ungated beats (minima of the raw speed above 0.3 × mean speed): the old column | 0–1 |
//! | [`arm_speech_correlation`] | Pearson correlation of wrist speed with the audio energy envelope, max over motion lags 0–0.3 s | −1–1 |
//! | [`l1_diversity`] | EMAGE's L1div: per clip, Σ over joints and axes of the mean absolute deviation of positions from the clip's mean pose | metres |
//! | [`max_transition_distance`] | largest mean-over-joints jump between consecutive local poses within ±`window` of interval seams, ×100 | cm per frame |
//! | [`trajectory_errors`] | Table 4: mean and final root distance to the target path; mean and final heading error against its tangent | m, rad |
//! | [`foot_skating_ratio`] | share of frames in which a foot near the ground (< 5 cm) slides faster than 0.5 m/s horizontally | 0–1 |
//! | [`jitter`] | mean magnitude of the third finite difference of joint positions (jerk) | m/s³ |
//! | [`frechet_distance`] | Fréchet distance of two Gaussians fitted to embedding sets | squared embedding units |

use glam::Vec3;

use crate::motion::features::{decode_body_positions, Placement, BODY_DIM, FEATURE_FPS};

/// Positions of the 24 SMPL joints per frame (pelvis first).
pub type Joints = [Vec3; 24];

/// World joint positions of raw (denormalised) body features, `frames × 205`, starting
/// at the origin facing −Y (the features' own integration of the root velocities).
pub fn joints_of(body: &[f32]) -> Vec<Joints> {
    decode_body_positions(body, Placement::default())
}

/// Local poses of raw body features: the 24 joints relative to the pelvis's floor point
/// in the heading frame (the position features plus the pelvis height), without the
/// global translation and heading. What transitions and gestures are measured on.
pub fn local_joints_of(body: &[f32]) -> Vec<Joints> {
    body.chunks_exact(BODY_DIM)
        .map(|f| {
            let mut j = [Vec3::ZERO; 24];
            j[0] = Vec3::new(0.0, 0.0, f[0]);
            for k in 0..23 {
                let o = 136 + 3 * k;
                j[k + 1] = Vec3::new(f[o], f[o + 1], f[o + 2]);
            }
            j
        })
        .collect()
}

/// SMPL joints EMAGE's BC uses: spine1–3, neck, collars, head, shoulders, elbows, wrists.
pub const BC_UPPER_BODY: [usize; 13] = [3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21];

/// Settings of [`beat_consistency`]: EMAGE's kernel and minimum order, with motion beats
/// gated so that frame noise and standing still give none.
#[derive(Clone, Copy, Debug)]
pub struct BcSettings {
    /// σ of the Gaussian kernel, seconds (EMAGE: 0.3).
    pub sigma_secs: f32,
    /// A motion beat is a frame whose speed is below that of every frame within this
    /// many seconds on either side (EMAGE: order 7 frames at 30 fps ≈ 0.23 s).
    pub order_secs: f32,
    /// Joint positions are low-passed (zero-lag, this cut-off) before speeds are taken,
    /// so frame-to-frame noise makes no minima (gesture strokes are slower than 2.5 Hz).
    pub smoothing_hz: f32,
    /// …and the joint must have moved faster than [`Self::min_peak_speed_mps`] within
    /// this many seconds before the minimum and again after it.
    pub peak_window_secs: f32,
    /// Speed (m/s) the joint must exceed before and after a beat: a stroke, not a drift.
    pub min_peak_speed_mps: f32,
    /// The minimum must be below this share of the slower of those two peaks.
    pub max_dip_share: f32,
}

impl Default for BcSettings {
    fn default() -> Self {
        BcSettings {
            sigma_secs: 0.3,
            order_secs: 7.0 / 30.0,
            smoothing_hz: 2.5,
            peak_window_secs: 0.5,
            min_peak_speed_mps: 0.3,
            max_dip_share: 0.5,
        }
    }
}

/// Settings of [`beat_consistency_emage`], EMAGE's `alignment(0.3, 7, …)` at 30 fps as
/// first implemented here (kept as the old column for comparison).
#[derive(Clone, Copy, Debug)]
pub struct EmageBcSettings {
    /// σ of the Gaussian kernel, seconds (EMAGE: 0.3).
    pub sigma_secs: f32,
    /// Minimum order, seconds (EMAGE: 7 frames at 30 fps).
    pub order_secs: f32,
    /// A beat's own speed must exceed this share of the joint's mean speed (EMAGE: 0.3).
    pub min_speed_share: f32,
}

impl Default for EmageBcSettings {
    fn default() -> Self {
        EmageBcSettings {
            sigma_secs: 0.3,
            order_secs: 7.0 / 30.0,
            min_speed_share: 0.3,
        }
    }
}

/// Speed of every joint per frame (m/s): central differences, one-sided at the ends.
pub fn joint_speeds(joints: &[Joints], fps: f32) -> Vec<[f32; 24]> {
    let n = joints.len();
    (0..n)
        .map(|t| {
            let (a, b) = (t.saturating_sub(1), (t + 1).min(n.saturating_sub(1)));
            let dt = (b - a).max(1) as f32 / fps;
            let mut s = [0.0f32; 24];
            for (j, v) in s.iter_mut().enumerate() {
                *v = (joints[b][j] - joints[a][j]).length() / dt;
            }
            s
        })
        .collect()
}

/// Frames that are strict minima of `speed` within ±`order` frames (not the ends).
fn speed_minima(speed: &[f32], order: usize) -> impl Iterator<Item = usize> + '_ {
    let n = speed.len();
    (1..n.saturating_sub(1)).filter(move |&t| {
        (t.saturating_sub(order)..(t + order + 1).min(n))
            .filter(|&u| u != t)
            .all(|u| speed[u] > speed[t])
    })
}

/// Motion beats of one joint (seconds), EMAGE's rule: strict local minima of its speed
/// within ±`order_secs`, faster than `min_speed` (m/s).
pub fn motion_beats(speed: &[f32], fps: f32, order_secs: f32, min_speed: f32) -> Vec<f32> {
    let order = (order_secs * fps).round().max(1.0) as usize;
    speed_minima(speed, order)
        .filter(|&t| speed[t] > min_speed)
        .map(|t| t as f32 / fps)
        .collect()
}

/// Gated motion beats of one joint (seconds): strict minima of its speed within
/// ±`order_secs` where the joint moved faster than `min_peak_speed_mps` within
/// `peak_window_secs` before and again after, and the minimum is below `max_dip_share`
/// of the slower of those peaks: the stop between two strokes. `speed` should come from
/// low-passed positions ([`gesture_speeds`]).
pub fn gated_motion_beats(speed: &[f32], fps: f32, settings: &BcSettings) -> Vec<f32> {
    let order = (settings.order_secs * fps).round().max(1.0) as usize;
    let look = (settings.peak_window_secs * fps).round().max(1.0) as usize;
    let n = speed.len();
    speed_minima(speed, order)
        .filter(|&t| {
            let before = speed[t.saturating_sub(look)..t].iter().copied().fold(0.0, f32::max);
            let after = speed[t + 1..(t + 1 + look).min(n)].iter().copied().fold(0.0, f32::max);
            before > settings.min_peak_speed_mps
                && after > settings.min_peak_speed_mps
                && speed[t] < settings.max_dip_share * before.min(after)
        })
        .map(|t| t as f32 / fps)
        .collect()
}

/// Joint speeds (m/s) of positions low-passed at `smoothing_hz` (zero lag).
pub fn gesture_speeds(joints: &[Joints], fps: f32, smoothing_hz: f32) -> Vec<[f32; 24]> {
    let mut flat: Vec<f32> = joints
        .iter()
        .flat_map(|f| f.iter().flat_map(|p| p.to_array()))
        .collect();
    crate::motion::filter::lowpass_zero_lag(&mut flat, 72, 0..72, smoothing_hz, fps);
    let smoothed: Vec<Joints> = flat
        .chunks_exact(72)
        .map(|f| {
            let mut j = [Vec3::ZERO; 24];
            for (k, p) in j.iter_mut().enumerate() {
                *p = Vec3::new(f[3 * k], f[3 * k + 1], f[3 * k + 2]);
            }
            j
        })
        .collect();
    joint_speeds(&smoothed, fps)
}

/// The Gaussian alignment score of EMAGE's BC for one joint: the mean over audio onsets
/// of exp(−d²/(2σ²)), d the time to the nearest beat; 0 without beats.
fn onset_alignment(beats: &[f32], onsets_secs: &[f32], sigma_secs: f32) -> f64 {
    if beats.is_empty() || onsets_secs.is_empty() {
        return 0.0;
    }
    let two_s2 = 2.0 * (sigma_secs as f64).powi(2);
    let score: f64 = onsets_secs
        .iter()
        .map(|&o| {
            let d = beats.iter().map(|&b| (b - o).abs()).fold(f32::INFINITY, f32::min) as f64;
            (-(d * d) / two_s2).exp()
        })
        .sum();
    score / onsets_secs.len() as f64
}

/// Beat consistency (0–1, higher is better), EMAGE's BC with gated beats: for each
/// upper-body joint ([`BC_UPPER_BODY`]), the mean over audio onsets of exp(−d²/(2σ²))
/// with d the time to that joint's nearest gated motion beat ([`gated_motion_beats`] of
/// [`gesture_speeds`]); then the mean over joints. A joint without beats scores 0, so a
/// still or merely jittering body scores 0. `None` without onsets or below 3 frames.
pub fn beat_consistency(joints: &[Joints], fps: f32, onsets_secs: &[f32], settings: BcSettings) -> Option<f64> {
    if onsets_secs.is_empty() || joints.len() < 3 {
        return None;
    }
    let speeds = gesture_speeds(joints, fps, settings.smoothing_hz);
    let total: f64 = BC_UPPER_BODY
        .iter()
        .map(|&j| {
            let sp: Vec<f32> = speeds.iter().map(|s| s[j]).collect();
            onset_alignment(
                &gated_motion_beats(&sp, fps, &settings),
                onsets_secs,
                settings.sigma_secs,
            )
        })
        .sum();
    Some(total / BC_UPPER_BODY.len() as f64)
}

/// The first BC here, EMAGE's rule on raw speeds ([`motion_beats`] above
/// `min_speed_share × mean_speed[j]`): frame noise makes beats, so jitter raises it.
/// Kept as the old column. `None` without onsets or below 3 frames.
pub fn beat_consistency_emage(
    joints: &[Joints],
    fps: f32,
    onsets_secs: &[f32],
    mean_speed: &[f32; 24],
    settings: EmageBcSettings,
) -> Option<f64> {
    if onsets_secs.is_empty() || joints.len() < 3 {
        return None;
    }
    let speeds = joint_speeds(joints, fps);
    let total: f64 = BC_UPPER_BODY
        .iter()
        .map(|&j| {
            let sp: Vec<f32> = speeds.iter().map(|s| s[j]).collect();
            let beats = motion_beats(&sp, fps, settings.order_secs, settings.min_speed_share * mean_speed[j]);
            onset_alignment(&beats, onsets_secs, settings.sigma_secs)
        })
        .sum();
    Some(total / BC_UPPER_BODY.len() as f64)
}

/// SMPL wrists, whose speed the gesture–speech correlation reads.
pub const WRISTS: [usize; 2] = [20, 21];

/// Arm–speech coupling (−1–1, higher = arms follow the speech): the Pearson correlation
/// between the summed wrist speed ([`gesture_speeds`] of local joints) and the audio
/// energy envelope (dB per frame, floored 60 dB below its peak), with the motion lagging
/// the audio by 0 to `max_lag_secs`; the maximum over those lags. `None` below 10
/// frames or for a constant signal.
pub fn arm_speech_correlation(local: &[Joints], energy_db: &[f32], fps: f32, max_lag_secs: f32) -> Option<f64> {
    let n = local.len().min(energy_db.len());
    if n < 10 {
        return None;
    }
    let speeds = gesture_speeds(&local[..n], fps, BcSettings::default().smoothing_hz);
    let wrist: Vec<f64> = speeds
        .iter()
        .map(|s| WRISTS.iter().map(|&j| s[j] as f64).sum())
        .collect();
    let peak = energy_db[..n].iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let env: Vec<f64> = energy_db[..n].iter().map(|&e| e.max(peak - 60.0) as f64).collect();
    let max_lag = ((max_lag_secs * fps).round().max(0.0) as usize).min(n - 10);
    (0..=max_lag)
        .filter_map(|lag| pearson(&wrist[lag..], &env[..n - lag]))
        .reduce(f64::max)
}

/// Pearson correlation of two equally long series; `None` when either is constant.
pub(crate) fn pearson(a: &[f64], b: &[f64]) -> Option<f64> {
    let n = a.len().min(b.len()) as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma).powi(2);
        sbb += (y - mb).powi(2);
    }
    (saa > 1e-12 && sbb > 1e-12).then(|| sab / (saa * sbb).sqrt())
}

/// Mean speed of every joint over some motions (m/s), the reference for BC's threshold.
pub fn mean_joint_speed(motions: &[Vec<Joints>], fps: f32) -> [f32; 24] {
    let mut sum = [0.0f64; 24];
    let mut n = 0usize;
    for m in motions {
        for s in joint_speeds(m, fps) {
            for j in 0..24 {
                sum[j] += s[j] as f64;
            }
            n += 1;
        }
    }
    let mut out = [0.0f32; 24];
    for j in 0..24 {
        out[j] = (sum[j] / n.max(1) as f64) as f32;
    }
    out
}

/// L1 diversity (EMAGE's L1div, metres, higher = more varied): the sum over joints and
/// axes of the mean absolute deviation of each coordinate from its mean over the clip's
/// frames. Of local poses ([`local_joints_of`]), so walking away does not count as
/// gesturing. Several clips are pooled as EMAGE does: frames weigh equally.
pub fn l1_diversity(clips: &[Vec<Joints>]) -> Option<f64> {
    let (total, frames) = clips
        .iter()
        .map(|c| l1_deviation_sum(c))
        .fold((0.0f64, 0usize), |(t, f), (a, b)| (t + a, f + b));
    (frames > 0).then(|| total / frames as f64)
}

/// One clip's share of [`l1_diversity`]: the sum over its frames, joints and axes of the
/// absolute deviation from the clip's mean pose (metres), and its frame count; pooled
/// clips' L1div is Σ sums / Σ frames.
pub fn l1_deviation_sum(clip: &[Joints]) -> (f64, usize) {
    if clip.is_empty() {
        return (0.0, 0);
    }
    let n = clip.len() as f64;
    let mut mean = [[0.0f64; 3]; 24];
    for f in clip {
        for j in 0..24 {
            for (c, m) in mean[j].iter_mut().enumerate() {
                *m += f[j][c] as f64 / n;
            }
        }
    }
    let mut total = 0.0f64;
    for f in clip {
        for j in 0..24 {
            total += (0..3).map(|c| (f[j][c] as f64 - mean[j][c]).abs()).sum::<f64>();
        }
    }
    (total, clip.len())
}

/// Mean over joints of the distance each joint moves from frame t−1 to t (metres).
fn mean_jump(a: &Joints, b: &Joints) -> f64 {
    a.iter().zip(b).map(|(p, q)| (*q - *p).length() as f64).sum::<f64>() / 24.0
}

/// Max transition distance (TEACH/STMC's MTD, ×100 so in cm per frame, lower is
/// smoother): over the frame pairs (t−1, t) with t within `window_frames` of a seam
/// frame, the largest mean-over-joints distance between consecutive local poses
/// ([`local_joints_of`]). `None` without seams inside the motion.
pub fn max_transition_distance(local: &[Joints], seams: &[usize], window_frames: usize) -> Option<f64> {
    let n = local.len();
    let mut best: Option<f64> = None;
    for &s in seams {
        if s == 0 || s >= n {
            continue;
        }
        let lo = s.saturating_sub(window_frames).max(1);
        let hi = (s + window_frames).min(n - 1);
        for t in lo..=hi {
            let d = 100.0 * mean_jump(&local[t - 1], &local[t]);
            best = Some(best.map_or(d, |b: f64| b.max(d)));
        }
    }
    best
}

/// Trajectory errors (the paper's Table 4).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct TrajectoryErrors {
    /// Mean over frames of the root's floor distance to the target path point (m).
    pub average_location_m: f64,
    /// The same at the last frame (m).
    pub goal_location_m: f64,
    /// Mean over frames of |heading − path tangent direction| (rad, wrapped to [0, π]).
    pub average_orientation_rad: f64,
    /// The same at the last frame with a tangent (rad).
    pub goal_orientation_rad: f64,
}

/// Table 4's errors of body features (`frames × 205`, their root velocities integrated
/// from the origin facing −Y) against a target path per frame in that same frame (as
/// [`crate::motion::path::canonical_path`] gives it). The heading is the integrated
/// yaw; the tangent at frame k is the direction from target k to k+1.
pub fn trajectory_errors(body: &[f32], target: &[[f64; 2]]) -> TrajectoryErrors {
    let ours = crate::moco::sampler::root_path(body);
    let n = ours.len().min(target.len());
    let loc: Vec<f64> = (0..n)
        .map(|k| ((ours[k][0] - target[k][0]).powi(2) + (ours[k][1] - target[k][1]).powi(2)).sqrt())
        .collect();
    let mut yaw = 0.0f64;
    let mut ori = Vec::with_capacity(n);
    for k in 0..n.saturating_sub(1) {
        let (dx, dy) = (target[k + 1][0] - target[k][0], target[k + 1][1] - target[k][1]);
        let tangent = dx.atan2(-dy);
        let d = (yaw - tangent + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        ori.push(d.abs());
        yaw += body[k * BODY_DIM + 3] as f64;
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    TrajectoryErrors {
        average_location_m: mean(&loc),
        goal_location_m: loc.last().copied().unwrap_or(0.0),
        average_orientation_rad: mean(&ori),
        goal_orientation_rad: ori.last().copied().unwrap_or(0.0),
    }
}

/// SMPL joints that touch the ground: ankles and feet (toe bases).
pub const FOOT_JOINTS: [usize; 4] = [7, 8, 10, 11];
/// A foot joint lower than this above the ground is in contact (m).
pub const CONTACT_HEIGHT_M: f32 = 0.05;
/// A foot in contact moving faster than this over the floor is skating (m/s; 2.5 cm
/// per frame at 20 fps, the GMD convention).
pub const SKATE_SPEED_MPS: f32 = 0.5;

/// Foot-skating ratio (0–1, lower is better; the GMD convention): the share of frame
/// pairs (t−1, t) in which some foot joint ([`FOOT_JOINTS`]) is in contact at both
/// frames (height above the ground z = 0 below [`CONTACT_HEIGHT_M`]) and moves
/// horizontally faster than [`SKATE_SPEED_MPS`]. World positions ([`joints_of`]). A
/// swing foot that passes within 5 cm of the floor counts too, so real walks score
/// above 0 (the Bandai walk fixture: 0.20); compare against the ground-truth row.
pub fn foot_skating_ratio(joints: &[Joints], fps: f32) -> Option<f64> {
    if joints.len() < 2 {
        return None;
    }
    let skating = joints
        .windows(2)
        .filter(|w| {
            FOOT_JOINTS.iter().any(|&j| {
                let (a, b) = (w[0][j], w[1][j]);
                a.z < CONTACT_HEIGHT_M && b.z < CONTACT_HEIGHT_M && (b - a).truncate().length() * fps > SKATE_SPEED_MPS
            })
        })
        .count();
    Some(skating as f64 / (joints.len() - 1) as f64)
}

/// A foot joint within this of its standing height counts as on the floor (m).
pub const GROUNDED_TOLERANCE_M: f32 = 0.02;

/// Each foot joint's ([`FOOT_JOINTS`]) height above the floor when `skeleton` stands
/// flat in its rest pose (the toe joints [`crate::body::Skeleton::FOOT_JOINT_HEIGHT`]
/// above the sole): a joint this high has its part of the sole on the floor.
pub fn rest_foot_heights(skeleton: &crate::body::Skeleton) -> [f32; 4] {
    let rest = skeleton.rest_positions();
    let z = FOOT_JOINTS.map(|j| rest.get(j).map_or(0.0, |p| p.z));
    let floor = z.iter().copied().fold(f32::INFINITY, f32::min) - crate::body::Skeleton::FOOT_JOINT_HEIGHT;
    z.map(|h| h - floor)
}

/// Grounded share (0–1, higher is better for walks): the share of frames in which the
/// lowest foot's sole is within [`GROUNDED_TOLERANCE_M`] of the floor — some foot joint
/// within that of its standing height (`rest_heights`, [`rest_foot_heights`]) above the ground z = 0. A
/// walk keeps a foot down except in a run's or a jump's flight; a take floating above
/// the floor scores low where foot skating (a foot in the air does not skate) cannot see
/// it. World positions ([`joints_of`]).
pub fn grounded_share(joints: &[Joints], rest_heights: [f32; 4]) -> Option<f64> {
    if joints.is_empty() {
        return None;
    }
    let down = joints
        .iter()
        .filter(|f| {
            FOOT_JOINTS
                .iter()
                .zip(rest_heights)
                .any(|(&j, h)| f[j].z - h <= GROUNDED_TOLERANCE_M)
        })
        .count();
    Some(down as f64 / joints.len() as f64)
}

/// Jitter (m/s³, lower is smoother): the mean over frames and joints of the magnitude of
/// the third finite difference of world joint positions, times fps³.
pub fn jitter(joints: &[Joints], fps: f32) -> Option<f64> {
    if joints.len() < 4 {
        return None;
    }
    let f3 = (fps as f64).powi(3);
    let mut total = 0.0;
    for w in joints.windows(4) {
        for j in 0..24 {
            let jerk = w[3][j] - 3.0 * w[2][j] + 3.0 * w[1][j] - w[0][j];
            total += jerk.length() as f64 * f3;
        }
    }
    Some(total / ((joints.len() - 3) * 24) as f64)
}

/// Eigen-decomposition of a symmetric matrix (cyclic Jacobi): eigenvalues and the
/// eigenvectors as columns of a row-major `n × n` matrix.
fn symmetric_eigen(a: &[f64], n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut a = a.to_vec();
    let mut v = vec![0.0f64; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i * n + j].powi(2))
            .sum();
        let scale: f64 = (0..n).map(|i| a[i * n + i].powi(2)).sum::<f64>().max(1e-300);
        if off <= 1e-22 * scale {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq.abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let (vkp, vkq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i * n + i]).collect(), v)
}

/// Mean and covariance (divided by N − 1) of row vectors.
fn mean_cov(x: &[Vec<f32>]) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    let d = x.first().map_or(0, |r| r.len());
    let mut mean = vec![0.0f64; d];
    for r in x {
        for (m, v) in mean.iter_mut().zip(r) {
            *m += *v as f64 / n as f64;
        }
    }
    let mut cov = vec![0.0f64; d * d];
    for r in x {
        for i in 0..d {
            let di = r[i] as f64 - mean[i];
            for j in i..d {
                cov[i * d + j] += di * (r[j] as f64 - mean[j]);
            }
        }
    }
    let k = (n.max(2) - 1) as f64;
    for i in 0..d {
        for j in i..d {
            cov[i * d + j] /= k;
            cov[j * d + i] = cov[i * d + j];
        }
    }
    (mean, cov)
}

/// Fréchet distance between Gaussians fitted to two sets of embeddings (FID's formula,
/// ‖μ₁ − μ₂‖² + Tr(Σ₁ + Σ₂ − 2(Σ₁^½ Σ₂ Σ₁^½)^½), in squared embedding units; 0 for
/// identical sets). `None` with fewer than two rows on a side or mismatched widths.
pub fn frechet_distance(a: &[Vec<f32>], b: &[Vec<f32>]) -> Option<f64> {
    let d = a.first()?.len();
    if a.len() < 2 || b.len() < 2 || b[0].len() != d || a.iter().chain(b).any(|r| r.len() != d) {
        return None;
    }
    let (m1, c1) = mean_cov(a);
    let (m2, c2) = mean_cov(b);
    // Σ₁^½ from its eigen-decomposition (negative round-off clamped).
    let (w, v) = symmetric_eigen(&c1, d);
    let mut s1 = vec![0.0f64; d * d];
    for i in 0..d {
        for j in 0..d {
            s1[i * d + j] = (0..d).map(|k| v[i * d + k] * w[k].max(0.0).sqrt() * v[j * d + k]).sum();
        }
    }
    let mul = |x: &[f64], y: &[f64]| -> Vec<f64> {
        let mut out = vec![0.0f64; d * d];
        for i in 0..d {
            for k in 0..d {
                let xik = x[i * d + k];
                if xik == 0.0 {
                    continue;
                }
                for j in 0..d {
                    out[i * d + j] += xik * y[k * d + j];
                }
            }
        }
        out
    };
    let mut m = mul(&mul(&s1, &c2), &s1);
    // Symmetrise against round-off before the second decomposition.
    for i in 0..d {
        for j in i + 1..d {
            let avg = 0.5 * (m[i * d + j] + m[j * d + i]);
            m[i * d + j] = avg;
            m[j * d + i] = avg;
        }
    }
    let (mw, _) = symmetric_eigen(&m, d);
    let tr_sqrt: f64 = mw.iter().map(|x| x.max(0.0).sqrt()).sum();
    let diff: f64 = m1.iter().zip(&m2).map(|(x, y)| (x - y).powi(2)).sum();
    let tr: f64 = (0..d).map(|i| c1[i * d + i] + c2[i * d + i]).sum();
    Some((diff + tr - 2.0 * tr_sqrt).max(0.0))
}

/// Frames per second every metric here assumes for body features.
pub const FPS: f32 = FEATURE_FPS;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frechet_of_shifted_and_scaled_gaussians_matches_the_formula() {
        // Same spread, means 3 apart in one axis: distance 9.
        let a: Vec<Vec<f32>> = (0..50)
            .map(|i| vec![(i as f32 * 0.37).sin(), (i as f32 * 0.71).cos()])
            .collect();
        let b: Vec<Vec<f32>> = a.iter().map(|r| vec![r[0] + 3.0, r[1]]).collect();
        let d = frechet_distance(&a, &b).unwrap();
        assert!((d - 9.0).abs() < 1e-6, "{d}");
        assert!(frechet_distance(&a, &a).unwrap() < 1e-9);
        // Scaling one set by 2 in 1-D: (μ − 2μ)² + (σ − 2σ)² = μ² + σ².
        let c: Vec<Vec<f32>> = a.iter().map(|r| vec![r[0]]).collect();
        let e: Vec<Vec<f32>> = a.iter().map(|r| vec![2.0 * r[0]]).collect();
        let (m, cov) = mean_cov(&c);
        let d = frechet_distance(&c, &e).unwrap();
        assert!((d - (m[0] * m[0] + cov[0])).abs() < 1e-9, "{d} {} {}", m[0], cov[0]);
        assert!(frechet_distance(&a[..1], &b).is_none());
    }

    #[test]
    fn jacobi_diagonalises() {
        let m = vec![4.0, 1.0, 2.0, 1.0, 3.0, 0.5, 2.0, 0.5, 5.0];
        let (w, v) = symmetric_eigen(&m, 3);
        for k in 0..3 {
            for i in 0..3 {
                let mv: f64 = (0..3).map(|j| m[i * 3 + j] * v[j * 3 + k]).sum();
                assert!((mv - w[k] * v[i * 3 + k]).abs() < 1e-9);
            }
        }
        assert!((w.iter().sum::<f64>() - 12.0).abs() < 1e-9);
    }
}
