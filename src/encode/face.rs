//! Face curves: per-frame weights of the default human's ARKit face shapes
//! ([`crate::body::face::FACE_SHAPE_NAMES`]) from a take and the speech under it.
//!
//! Why the audio: S2D's jaw rotation barely moves (2.5° over a clip, as in BEAT2, whose
//! mouth motion lives in the FLAME expression coefficients) and FLAME's expression basis
//! is a PCA without a fixed meaning per coefficient, so on a mesh without FLAME's shapes
//! the coefficients cannot be read as "mouth open". The mapping, per 20 fps frame:
//!
//! - **gate** `g`: the speech probability (Silero VAD gated by loudness where it is
//!   loaded, else the energy VAD) through smoothstep(0.25, 0.6), attack 0.7 / release
//!   0.6 per frame, never above smoothstep(0.1, 0.4) + 0.2 of the raw probability. Silence closes the mouth: every mouth-opening shape is multiplied by `g`.
//! - **loudness** `l`: frame energy (dB) between the clip's floor (10th percentile of
//!   the covered frames + 6 dB) and its peak (97th percentile of speech frames), in [0, 1].
//! - **jawOpen** = g · min(1, 0.75 · l^0.8 + 0.25 · j) · 0.8, with `j` the take's jaw
//!   opening above its median, per 0.05 rad (the generated jaw joint still turns too,
//!   so both add); then a [¼ ½ ¼] smoothing.
//! - **mouth shape** from the spectral tilt `τ` = mean of mel bands 24–39 − mean of bands
//!   0–11 (per-clip standardised): rounded vowels (/u/, /o/: low tilt) funnel or pucker,
//!   spread ones (/i/, /e/: high tilt) smile. With voicing `v` and σ the logistic:
//!   mouthFunnel = 0.6 · g · v · σ(−1.5 τ) · l, mouthPucker = 0.5 · g · v · σ(−1.5 τ) · (1 − l),
//!   mouthSmileLeft/Right = 0.35 · g · v · σ(1.5 (τ − 0.3)).
//! - **mouthClose** = min(jawOpen, 0.6 · g · (1 − l)² · (1 − v)) (lips sealed on quiet
//!   unvoiced frames of speech: closures before /p b m/); **mouthPressLeft/Right** =
//!   0.15 · (1 − g) (a relaxed closed mouth in pauses).
//! - **eyeBlinkLeft/Right**: blinks at intervals of 1.8–5.2 s (uniform, mean 3.5 s, 17 a
//!   minute) drawn from the seed, each 150 ms (60 ms closing, 90 ms opening), the peak on
//!   a frame so every blink closes the eyes at any frame rate.
//!
//! Characters with SMPL-X expression shapes keep using the generated coefficients
//! directly; these curves are for the default human and for `--face-curves`.

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::audio::{AudioFeatures, MEL_BANDS};
use super::AUDIO_FEATURE_DIM;
use crate::body::face::{shape, FACE_SHAPE_NAMES};
use crate::body::skeleton::JAW;
use crate::motion::Motion;

/// Shapes per frame.
pub const FACE_CURVE_COUNT: usize = FACE_SHAPE_NAMES.len();
/// Frame rate the audio features come at.
const AUDIO_FPS: f32 = 20.0;
/// Blink length and its closing part.
pub const BLINK_SECS: f32 = 0.15;
const BLINK_CLOSE_SECS: f32 = 0.06;

/// The audio under a take, per 20 fps frame of the timeline.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FaceAudio {
    /// RMS energy, dB (frames without audio: −120).
    pub energy_db: Vec<f32>,
    /// YIN voicing, 0..1.
    pub voicing: Vec<f32>,
    /// Speech probability (VAD), 0..1.
    pub speech_prob: Vec<f32>,
    /// Spectral tilt (high − low mel bands, standardised per clip).
    pub tilt: Vec<f32>,
    /// Whether a frame has audio at all.
    pub covered: Vec<bool>,
}

impl FaceAudio {
    /// `frames` frames of silence.
    pub fn silent(frames: usize) -> FaceAudio {
        FaceAudio {
            energy_db: vec![-120.0; frames],
            voicing: vec![0.0; frames],
            speech_prob: vec![0.0; frames],
            tilt: vec![0.0; frames],
            covered: vec![false; frames],
        }
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.energy_db.len()
    }

    /// Writes one clip's analysis into frames `start..` (clipped to the timeline).
    pub fn place(&mut self, features: &AudioFeatures, start: usize) {
        let d = AUDIO_FEATURE_DIM;
        for k in 0..features.frames {
            let t = start + k;
            if t >= self.frames() {
                break;
            }
            let f = &features.features[k * d..(k + 1) * d];
            let high = f[24..MEL_BANDS].iter().sum::<f32>() / (MEL_BANDS - 24) as f32;
            let low = f[..12].iter().sum::<f32>() / 12.0;
            self.energy_db[t] = features.energy_db[k];
            self.voicing[t] = f[MEL_BANDS + 3];
            self.speech_prob[t] = f[MEL_BANDS + 4];
            self.tilt[t] = high - low;
            self.covered[t] = true;
        }
    }

    /// One clip's analysis as the whole timeline.
    pub fn from_features(features: &AudioFeatures) -> FaceAudio {
        let mut a = FaceAudio::silent(features.frames);
        a.place(features, 0);
        a
    }
}

/// Per-frame ARKit face weights.
#[derive(Clone, Debug, PartialEq)]
pub struct FaceCurves {
    pub fps: f32,
    /// `frames × FACE_CURVE_COUNT`, in [`FACE_SHAPE_NAMES`] order.
    pub weights: Vec<f32>,
}

impl FaceCurves {
    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.weights.len() / FACE_CURVE_COUNT
    }

    /// The weights of one frame (the last for frames past the end; empty when none).
    pub fn frame(&self, frame_idx: usize) -> &[f32] {
        let n = self.frame_count();
        if n == 0 {
            return &[];
        }
        let f = frame_idx.min(n - 1);
        &self.weights[f * FACE_CURVE_COUNT..(f + 1) * FACE_CURVE_COUNT]
    }

    /// One shape's curve.
    pub fn curve(&self, shape_idx: usize) -> Vec<f32> {
        (0..self.frame_count())
            .map(|f| self.weights[f * FACE_CURVE_COUNT + shape_idx])
            .collect()
    }

    /// The curves at `fps` over `frames` frames, each frame the nearest in time (curves
    /// are sampled at 20–120 fps, finer than a mouth shape changes).
    pub fn resampled(&self, fps: f32, frames: usize) -> FaceCurves {
        let n = self.frame_count();
        let mut weights = Vec::with_capacity(frames * FACE_CURVE_COUNT);
        for f in 0..frames {
            if n == 0 {
                weights.extend([0.0; FACE_CURVE_COUNT]);
                continue;
            }
            let src = ((f as f64 * self.fps as f64 / fps.max(1e-3) as f64).round() as usize).min(n - 1);
            weights.extend_from_slice(self.frame(src));
        }
        FaceCurves { fps, weights }
    }

    /// Zero weights (the face muted).
    pub fn neutral(fps: f32, frames: usize) -> FaceCurves {
        FaceCurves {
            fps,
            weights: vec![0.0; frames * FACE_CURVE_COUNT],
        }
    }

    /// CSV: a header `frame,time_secs,jawOpen,…` and one row per frame.
    pub fn to_csv(&self) -> String {
        let mut s = String::from("frame,time_secs");
        for n in FACE_SHAPE_NAMES {
            s.push(',');
            s.push_str(n);
        }
        s.push('\n');
        for f in 0..self.frame_count() {
            s.push_str(&format!("{f},{:.4}", f as f32 / self.fps));
            for w in self.frame(f) {
                s.push_str(&format!(",{w:.4}"));
            }
            s.push('\n');
        }
        s
    }

    /// JSON: `{"fps", "names", "frames": [[w, …], …]}`.
    pub fn to_json(&self) -> serde_json::Value {
        let round = |w: f32| (w as f64 * 1e4).round() / 1e4;
        serde_json::json!({
            "format": "moco-face-curves",
            "version": 1,
            "fps": self.fps,
            "names": FACE_SHAPE_NAMES,
            "frames": (0..self.frame_count())
                .map(|f| self.frame(f).iter().map(|&w| round(w)).collect::<Vec<_>>())
                .collect::<Vec<_>>(),
        })
    }
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn percentile(values: &mut [f32], q: f32) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f32::total_cmp);
    Some(values[((values.len() - 1) as f32 * q).round() as usize])
}

/// The jaw's opening angle per frame (rotation about its X axis, radians).
fn jaw_angles(motion: &Motion) -> Vec<f32> {
    (0..motion.frame_count())
        .map(|f| {
            let q = motion.frame_rotations(f)[JAW];
            let (axis, angle) = q.to_axis_angle();
            angle * axis.dot(Vec3::X)
        })
        .collect()
}

/// Face curves of `motion` at `out_fps` with the audio under it (None: the take alone,
/// mouth from the jaw joint only) and blinks drawn from `seed`. See the module docs.
pub fn face_curves(motion: &Motion, audio: Option<&FaceAudio>, seed: u64, out_fps: f32) -> FaceCurves {
    let n = motion.frame_count();
    let fps = motion.fps.max(1.0);
    let silent = FaceAudio::silent(0);
    let audio = audio.unwrap_or(&silent);
    // Audio frame of a motion frame (audio is at 20 fps; out of range → silence).
    let at = |t: usize| -> Option<usize> {
        let k = ((t as f32 + 0.5) / fps * AUDIO_FPS) as usize;
        (k < audio.frames()).then_some(k)
    };
    let mut covered_db: Vec<f32> = (0..audio.frames())
        .filter(|&k| audio.covered[k])
        .map(|k| audio.energy_db[k])
        .collect();
    let floor = percentile(&mut covered_db, 0.1).unwrap_or(-60.0) + 6.0;
    let mut speech_db: Vec<f32> = (0..audio.frames())
        .filter(|&k| audio.speech_prob[k] > 0.5)
        .map(|k| audio.energy_db[k])
        .collect();
    let peak = percentile(&mut speech_db, 0.97)
        .unwrap_or(floor + 30.0)
        .max(floor + 6.0);
    let jaw = jaw_angles(motion);
    let mut sorted = jaw.clone();
    let jaw_median = percentile(&mut sorted, 0.5).unwrap_or(0.0);

    let mut base = vec![0.0f32; n * FACE_CURVE_COUNT];
    let mut gate = 0.0f32;
    let mut jaw_open = vec![0.0f32; n];
    for t in 0..n {
        let (p, e, v, tilt) = match at(t) {
            Some(k) => (
                audio.speech_prob[k],
                audio.energy_db[k],
                audio.voicing[k],
                audio.tilt[k],
            ),
            None => (0.0, -120.0, 0.0, 0.0),
        };
        let g_raw = smoothstep(0.25, 0.6, p);
        gate += if g_raw > gate { 0.7 } else { 0.6 } * (g_raw - gate);
        // The release is only for short dips: a pause closes the mouth within 100 ms.
        let g = gate.min(smoothstep(0.1, 0.4, p) + 0.2);
        let l = ((e - floor) / (peak - floor)).clamp(0.0, 1.0);
        let j = ((jaw[t] - jaw_median) / 0.05).clamp(0.0, 1.0);
        jaw_open[t] = g * (0.75 * l.powf(0.8) + 0.25 * j).min(1.0) * 0.8;
        let w = &mut base[t * FACE_CURVE_COUNT..(t + 1) * FACE_CURVE_COUNT];
        let rounded = sigmoid(-1.5 * tilt);
        w[shape::MOUTH_FUNNEL] = 0.6 * g * v * rounded * l;
        w[shape::MOUTH_PUCKER] = 0.5 * g * v * rounded * (1.0 - l);
        let smile = 0.35 * g * v * sigmoid(1.5 * (tilt - 0.3));
        w[shape::MOUTH_SMILE_LEFT] = smile;
        w[shape::MOUTH_SMILE_RIGHT] = smile;
        w[shape::MOUTH_CLOSE] = 0.6 * g * (1.0 - l).powi(2) * (1.0 - v);
        w[shape::MOUTH_PRESS_LEFT] = 0.15 * (1.0 - g);
        w[shape::MOUTH_PRESS_RIGHT] = 0.15 * (1.0 - g);
    }
    for t in 0..n {
        let a = jaw_open[t.saturating_sub(1)];
        let b = jaw_open[(t + 1).min(n - 1)];
        let open = 0.25 * a + 0.5 * jaw_open[t] + 0.25 * b;
        let w = &mut base[t * FACE_CURVE_COUNT..(t + 1) * FACE_CURVE_COUNT];
        w[shape::JAW_OPEN] = open;
        w[shape::MOUTH_CLOSE] = w[shape::MOUTH_CLOSE].min(open);
    }
    // Resample to out_fps (linear), then the blinks, evaluated at the output frames.
    let out_fps = out_fps.max(1.0);
    let duration = n as f32 / fps;
    let m = if n == 0 {
        0
    } else {
        ((duration * out_fps).round() as usize).max(1)
    };
    let mut weights = vec![0.0f32; m * FACE_CURVE_COUNT];
    for o in 0..m {
        let x = (o as f32 / out_fps * fps).min((n - 1) as f32);
        let (i0, a) = (x.floor() as usize, x.fract());
        let i1 = (i0 + 1).min(n - 1);
        for c in 0..FACE_CURVE_COUNT {
            weights[o * FACE_CURVE_COUNT + c] =
                base[i0 * FACE_CURVE_COUNT + c] * (1.0 - a) + base[i1 * FACE_CURVE_COUNT + c] * a;
        }
    }
    for peak_secs in blink_peaks(seed, duration) {
        // The peak on the nearest output frame.
        let pf = (peak_secs * out_fps).round();
        let lo = ((pf - BLINK_CLOSE_SECS * out_fps).floor().max(0.0)) as usize;
        let hi = (((pf + (BLINK_SECS - BLINK_CLOSE_SECS) * out_fps).ceil()) as usize).min(m.saturating_sub(1));
        for o in lo..=hi {
            let dt = (o as f32 - pf) / out_fps;
            let b = if dt <= 0.0 {
                1.0 + dt / BLINK_CLOSE_SECS
            } else {
                1.0 - dt / (BLINK_SECS - BLINK_CLOSE_SECS)
            }
            .clamp(0.0, 1.0);
            for c in [shape::EYE_BLINK_LEFT, shape::EYE_BLINK_RIGHT] {
                let w = &mut weights[o * FACE_CURVE_COUNT + c];
                *w = w.max(b);
            }
        }
    }
    FaceCurves { fps: out_fps, weights }
}

/// Times (seconds) of the blinks' closed moments over `duration_secs`, from `seed`.
pub fn blink_peaks(seed: u64, duration_secs: f32) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xb11c_5eed);
    let mut out = Vec::new();
    let mut t = 0.6 + rng.random::<f32>() * 2.0;
    while t + BLINK_SECS < duration_secs {
        out.push(t);
        t += 1.8 + 3.4 * rng.random::<f32>();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::Skeleton;

    #[test]
    fn blinks_are_deterministic_at_a_natural_rate_and_close_the_eyes() {
        let a = blink_peaks(7, 600.0);
        assert_eq!(a, blink_peaks(7, 600.0));
        assert_ne!(a, blink_peaks(8, 600.0));
        let per_min = a.len() as f32 / 10.0;
        assert!((15.0..=20.0).contains(&per_min), "{per_min} blinks a minute");
        let m = Motion::rest(20.0, 200, &Skeleton::rest());
        for fps in [20.0, 30.0, 24.0] {
            let c = face_curves(&m, None, 7, fps);
            let blink = c.curve(shape::EYE_BLINK_LEFT);
            for &p in blink_peaks(7, 10.0).iter() {
                let f = (p * fps).round() as usize;
                assert_eq!(blink[f], 1.0, "closed at {p} s, {fps} fps");
                // Open again 150 ms later.
                assert_eq!(blink[((p + BLINK_SECS) * fps).ceil() as usize + 1], 0.0);
            }
            // Without audio the mouth stays shut.
            assert!(c.curve(shape::JAW_OPEN).iter().all(|&w| w == 0.0));
        }
    }

    #[test]
    fn csv_and_json_carry_the_arkit_names() {
        let c = FaceCurves::neutral(30.0, 3);
        let csv = c.to_csv();
        assert!(csv.starts_with("frame,time_secs,jawOpen,mouthClose,"), "{csv}");
        assert_eq!(csv.lines().count(), 4);
        let j = c.to_json();
        assert_eq!(j["names"][8], "eyeBlinkLeft");
        assert_eq!(j["frames"].as_array().unwrap().len(), 3);
    }
}
