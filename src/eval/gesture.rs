//! Gesture–speech measures proven on real capture (`moco eval gesture-sync`): on real
//! speech + mocap takes (ZEGGS, BEAT2), a measure worth relying on scores the speaker's
//! own audio above the same audio shifted in time and above another take's audio.
//!
//! Each take is cut into windows of `window_secs` (the bootstrap units). Per window:
//! gated BC ([`beat_consistency`]) and arm–speech r ([`arm_speech_correlation`]) of the
//! captured motion against (a) its own audio, (b) its own audio circularly shifted by at
//! least 10 s (the mean over several shifts), (c) the audio of the same window position
//! in the other takes (the mean over them). Shifting the audio's features (onset times,
//! energy per frame) is the same as shifting the audio, without decoding it again.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use serde_json::{json, Value};

use super::bootstrap::{self, paired_difference, percentile_interval, pooled_mean, resample_indices};
use super::metrics::{
    arm_speech_correlation, beat_consistency, l1_deviation_sum, local_joints_of, BcSettings, Joints, FPS,
};
use crate::body::Skeleton;
use crate::dataset::speech::{find_pairs, load_pair};
use crate::encode::audio::{analyze, AudioClip};
use crate::motion::dataset::AUDIO_RATE;
use crate::motion::features::encode_body;

/// Shortest circular shift of the audio, seconds (the README's null: ≥ 10 s).
pub const MIN_SHIFT_SECS: f32 = 10.0;

/// A take's signals at 20 fps: local joints and its audio's onsets and energy.
pub struct TakeSignals {
    pub name: String,
    /// [`root_sway_json`] of the capture.
    pub root: Value,
    pub local: Vec<Joints>,
    pub onsets_secs: Vec<f32>,
    pub energy_db: Vec<f32>,
}

impl TakeSignals {
    pub fn frames(&self) -> usize {
        self.local.len().min(self.energy_db.len())
    }

    pub fn duration_secs(&self) -> f32 {
        self.frames() as f32 / FPS
    }
}

/// Audio onsets and energy of 16 kHz samples, at 20 fps.
pub fn audio_signals(samples: Vec<f32>, path: &Path) -> Result<(Vec<f32>, Vec<f32>)> {
    let clip = AudioClip {
        path: path.to_path_buf(),
        samples,
        source_rate: AUDIO_RATE,
        source_channels: 1,
    };
    let f = analyze(&clip, None)?;
    Ok((f.onsets_secs, f.energy_db))
}

/// The paired takes of `dirs` (skipped pairs are returned with their reasons).
pub fn load_takes(dirs: &[PathBuf]) -> Result<(Vec<TakeSignals>, Vec<String>)> {
    let skeleton = Skeleton::rest();
    let mut takes = Vec::new();
    let mut skipped = Vec::new();
    for dir in dirs {
        if !dir.is_dir() {
            bail!("{}: not a folder of speech + motion pairs", dir.display());
        }
        let (pairs, s) = find_pairs(dir);
        skipped.extend(s);
        for pair in pairs {
            let loaded = match load_pair(&pair, &skeleton) {
                Ok(l) => l,
                Err(e) => {
                    skipped.push(e);
                    continue;
                }
            };
            let m = loaded.motion.resampled(FPS);
            let (body, _) = encode_body(&m, &skeleton);
            let (onsets_secs, energy_db) = audio_signals(loaded.audio, &pair.audio)?;
            takes.push(TakeSignals {
                root: root_sway_json(&body),
                name: pair
                    .motion
                    .file_name()
                    .map(|s| s.to_string_lossy().to_string())
                    .unwrap_or_default(),
                local: local_joints_of(&body),
                onsets_secs,
                energy_db,
            });
        }
    }
    Ok((takes, skipped))
}

/// Onsets in `[from, from + len)` seconds of a take of `total` seconds whose audio is
/// circularly shifted by `shift` seconds, relative to `from`.
pub fn window_onsets(onsets: &[f32], from: f32, len: f32, shift: f32, total: f32) -> Vec<f32> {
    let mut out: Vec<f32> = onsets
        .iter()
        .map(|&o| (o - shift).rem_euclid(total))
        .filter(|&o| o >= from && o < from + len)
        .map(|o| o - from)
        .collect();
    out.sort_by(f32::total_cmp);
    out
}

/// Energy frames `[from, from + len)` of an envelope circularly shifted by `shift` frames.
pub fn window_energy(energy: &[f32], from: usize, len: usize, shift: usize) -> Vec<f32> {
    let n = energy.len();
    (from..from + len).map(|f| energy[(f + shift) % n]).collect()
}

/// Gated BC and arm–speech r of one window of motion against one audio's signals.
pub fn window_scores(local: &[Joints], onsets: &[f32], energy: &[f32]) -> (Option<f64>, Option<f64>) {
    (
        beat_consistency(local, FPS, onsets, BcSettings::default()),
        arm_speech_correlation(local, energy, FPS, super::benchmark::ARM_LAG_SECS),
    )
}

/// Means of the defined values (None when none is).
fn mean_of(values: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = values.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// One window's scores under each audio.
#[derive(Clone, Default)]
struct WindowScores {
    take: usize,
    own: [Option<f64>; 2],
    shifted: [Option<f64>; 2],
    other: [Option<f64>; 2],
}

/// The scores of a subset of the windows: own audio, shifted and another take's, with
/// their intervals and paired differences.
fn summarise_windows(windows: &[WindowScores], subset: &[usize], resamples: usize, seed: u64) -> Value {
    let r = resample_indices(subset.len(), resamples, seed);
    let mut out = serde_json::Map::new();
    for (k, key) in ["bc", "arm_r"].iter().enumerate() {
        let col = |f: fn(&WindowScores) -> [Option<f64>; 2]| -> Vec<Vec<f64>> {
            subset
                .iter()
                .map(|&i| f(&windows[i])[k].into_iter().collect())
                .collect()
        };
        let (own, shifted, other) = (col(|w| w.own), col(|w| w.shifted), col(|w| w.other));
        let stat = |v: &Vec<Vec<f64>>| {
            let all: Vec<usize> = (0..v.len()).collect();
            let s = |u: &[usize]| pooled_mean(u, &|i| v[i].as_slice());
            (s(&all), bootstrap::draws(&r, &s))
        };
        let (o, od) = stat(&own);
        let (s, sd) = stat(&shifted);
        let (x, xd) = stat(&other);
        out.insert(
            key.to_string(),
            json!({
                "own": percentile_interval(o, &od),
                "shifted": percentile_interval(s, &sd),
                "other_take": percentile_interval(x, &xd),
                "own_minus_shifted": paired_difference(o, &od, s, &sd),
                "own_minus_other_take": paired_difference(o, &od, x, &xd),
            }),
        );
    }
    json!({"windows": subset.len(), "scores": out})
}

/// `moco eval gesture-sync`: own vs shifted vs other-take audio on real takes.
pub fn eval_gesture_sync(dirs: &[PathBuf], window_secs: f32, shifts: usize, resamples: usize) -> Result<Value> {
    let (takes, skipped) = load_takes(dirs)?;
    if takes.is_empty() {
        bail!("no usable speech + motion pair in {dirs:?} (skipped: {skipped:?})");
    }
    let win = (window_secs * FPS).round() as usize;
    let mut windows: Vec<WindowScores> = Vec::new();
    for (ti, t) in takes.iter().enumerate() {
        let n = t.frames();
        let total = n as f32 / FPS;
        if total < 2.0 * MIN_SHIFT_SECS + window_secs {
            continue;
        }
        // Shifts spread evenly over [10 s, total − 10 s].
        let shift_secs: Vec<f32> = (0..shifts)
            .map(|k| {
                MIN_SHIFT_SECS + (total - 2.0 * MIN_SHIFT_SECS) * k as f32 / shifts.max(2).saturating_sub(1) as f32
            })
            .collect();
        for (wi, from) in (0..n.saturating_sub(win - 1)).step_by(win).enumerate() {
            let local = &t.local[from..from + win];
            let from_secs = from as f32 / FPS;
            let score = |onsets: &[f32], energy: &[f32]| {
                let (bc, r) = window_scores(local, onsets, energy);
                [bc, r]
            };
            let own = score(
                &window_onsets(&t.onsets_secs, from_secs, window_secs, 0.0, total),
                &window_energy(&t.energy_db[..n], from, win, 0),
            );
            let shifted: Vec<[Option<f64>; 2]> = shift_secs
                .iter()
                .map(|&s| {
                    let sf = (s * FPS).round() as usize;
                    score(
                        &window_onsets(&t.onsets_secs, from_secs, window_secs, sf as f32 / FPS, total),
                        &window_energy(&t.energy_db[..n], from, win, sf),
                    )
                })
                .collect();
            // The same position in each other take (wrapping round a shorter one).
            let other: Vec<[Option<f64>; 2]> = takes
                .iter()
                .enumerate()
                .filter(|&(oi, _)| oi != ti)
                .filter_map(|(_, o)| {
                    let on = o.frames();
                    if on < win {
                        return None;
                    }
                    let ofrom = (wi * win) % (on - win + 1);
                    let otot = on as f32 / FPS;
                    Some(score(
                        &window_onsets(&o.onsets_secs, ofrom as f32 / FPS, window_secs, 0.0, otot),
                        &window_energy(&o.energy_db[..on], ofrom, win, 0),
                    ))
                })
                .collect();
            let avg = |v: &[[Option<f64>; 2]], k: usize| mean_of(v.iter().map(|s| s[k]));
            windows.push(WindowScores {
                take: ti,
                own,
                shifted: [avg(&shifted, 0), avg(&shifted, 1)],
                other: [avg(&other, 0), avg(&other, 1)],
            });
        }
    }
    if windows.is_empty() {
        bail!(
            "every take is shorter than {:.0} s; nothing to shift",
            2.0 * MIN_SHIFT_SECS + window_secs
        );
    }
    let summarise = |subset: &[usize], seed: u64| summarise_windows(&windows, subset, resamples, seed);
    let all: Vec<usize> = (0..windows.len()).collect();
    let per_take: Vec<Value> = takes
        .iter()
        .enumerate()
        .map(|(ti, t)| {
            let subset: Vec<usize> = all.iter().copied().filter(|&i| windows[i].take == ti).collect();
            json!({"take": t.name, "secs": t.duration_secs(), "root_sway": t.root, "summary": summarise(&subset, 31 + ti as u64)})
        })
        .collect();
    Ok(json!({
        "eval": "gesture-sync",
        "what": "real speech + mocap takes scored against their own audio, the same audio circularly shifted by >= 10 s (mean over shifts), and the audio of the other takes at the same position (mean over them); bc: gated beat consistency, arm_r: wrist speed vs energy envelope (arms lagging 0-0.3 s)",
        "window_secs": window_secs,
        "shifts": shifts,
        "bootstrap": {"unit": "window", "resamples": resamples, "level": bootstrap::LEVEL},
        "pooled": summarise(&all, 29),
        "takes": per_take,
        "skipped": skipped,
    }))
}

/// Window of [`root_sway`], seconds: the 12 s speech-only scenes.
pub const SWAY_WINDOW_SECS: f32 = 12.0;

/// How a standing speaker's pelvis moves, means over 12 s windows: `range_m` the
/// diagonal of the box its floor point stays in, `travel_m` from the window's first to
/// its last frame, `speed_mps` its mean planar speed (positions low-passed at 2 Hz, so
/// capture noise is not sway). None below one window.
pub fn root_sway(pelvis_xy: &[[f32; 2]]) -> Option<[f64; 3]> {
    let win = (SWAY_WINDOW_SECS * FPS) as usize;
    if pelvis_xy.len() < win {
        return None;
    }
    let mut flat: Vec<f32> = pelvis_xy.iter().flat_map(|p| *p).collect();
    crate::motion::filter::lowpass_zero_lag(&mut flat, 2, 0..2, 2.0, FPS);
    let mut sums = [0.0f64; 3];
    let mut n = 0usize;
    for from in (0..=pelvis_xy.len() - win).step_by(win) {
        let w = &flat[from * 2..(from + win) * 2];
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in w.chunks_exact(2) {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        sums[0] += ((hi[0] - lo[0]).hypot(hi[1] - lo[1])) as f64;
        sums[1] += ((w[w.len() - 2] - w[0]).hypot(w[w.len() - 1] - w[1])) as f64;
        let path: f64 = w
            .chunks_exact(2)
            .zip(w.chunks_exact(2).skip(1))
            .map(|(a, b)| ((b[0] - a[0]).hypot(b[1] - a[1])) as f64)
            .sum();
        sums[2] += path / SWAY_WINDOW_SECS as f64;
        n += 1;
    }
    Some(sums.map(|s| s / n as f64))
}

/// [`root_sway`] of raw body features, and their foot skating, as JSON.
pub fn root_sway_json(body: &[f32]) -> Value {
    let world = super::metrics::joints_of(body);
    let xy: Vec<[f32; 2]> = world.iter().map(|j| [j[0].x, j[0].y]).collect();
    let skate = super::metrics::foot_skating_ratio(&world, FPS);
    match root_sway(&xy) {
        Some([range_m, travel_m, speed_mps]) => {
            json!({"range_m": range_m, "travel_m": travel_m, "speed_mps": speed_mps, "foot_skate": skate})
        }
        None => Value::Null,
    }
}

/// L1div of windows of local joints (EMAGE's, pooled over frames).
pub fn windows_l1(local: &[Joints], win: usize) -> Vec<f64> {
    (0..local.len().saturating_sub(win - 1))
        .step_by(win.max(1))
        .map(|from| {
            let (sum, frames) = l1_deviation_sum(&local[from..from + win]);
            sum / frames.max(1) as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shifted_onsets_wrap_round_the_take_and_stay_in_their_window() {
        // A 30 s take with onsets at 1, 12 and 25 s; shifted by 10 s they fall at 21,
        // 2 and 15 s; the window [0, 10) keeps only the one at 2 s.
        let o = window_onsets(&[1.0, 12.0, 25.0], 0.0, 10.0, 10.0, 30.0);
        assert_eq!(o, vec![2.0]);
        let o = window_onsets(&[1.0, 12.0, 25.0], 10.0, 10.0, 0.0, 30.0);
        assert_eq!(o, vec![2.0]);
        assert_eq!(window_energy(&[0.0, 1.0, 2.0, 3.0], 2, 3, 1), vec![3.0, 0.0, 1.0]);
    }
}
