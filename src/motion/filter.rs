//! Zero-lag low-pass filtering of feature sequences: the biomechanics standard for
//! cleaning motion capture (a 2nd-order Butterworth run forwards and backwards, so a
//! 4th-order response with no phase shift), used on sampled motion to take off the
//! frame-to-frame noise a diffusion model leaves without moving its poses in time.

/// Coefficients of a 2nd-order low-pass Butterworth biquad (bilinear transform with
/// pre-warping), normalised so that `a0 = 1`.
#[derive(Clone, Copy, Debug)]
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
}

impl Biquad {
    fn lowpass(cutoff_hz: f64, fps: f64) -> Biquad {
        let k = (std::f64::consts::PI * cutoff_hz / fps).tan();
        let sqrt2 = std::f64::consts::SQRT_2;
        let norm = 1.0 / (1.0 + sqrt2 * k + k * k);
        let b0 = k * k * norm;
        Biquad {
            b: [b0, 2.0 * b0, b0],
            a: [2.0 * (k * k - 1.0) * norm, (1.0 - sqrt2 * k + k * k) * norm],
        }
    }

    /// Runs over `x` in place (transposed direct form II), starting in the steady
    /// state of a constant input equal to `x[0]`, so a signal that starts at rest
    /// does not ring.
    fn run(&self, x: &mut [f64]) {
        let Some(&x0) = x.first() else {
            return;
        };
        let [b0, b1, b2] = self.b;
        let [a1, a2] = self.a;
        let mut z2 = (b2 - a2) * x0;
        let mut z1 = (b1 - a1) * x0 + z2;
        for v in x.iter_mut() {
            let input = *v;
            let y = b0 * input + z1;
            z1 = b1 * input - a1 * y + z2;
            z2 = b2 * input - a2 * y;
            *v = y;
        }
    }
}

/// How [`lowpass_zero_lag`] pads a signal's ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ends {
    /// Odd reflection about the end values (as `scipy.signal.filtfilt` does): the first
    /// and last values are kept and a steady drift continues through the edges. For
    /// measured signals, whose ends are as good as their middle.
    Kept,
    /// Even (mirror) reflection: the ends are filtered like the interior. For estimates
    /// whose ends are their noisiest part (a denoiser's x̂0 at the first and last frames
    /// of a take): kept, such an end is a pop in the first or last frame.
    Filtered,
}

/// Low-passes each of `dims` (columns of a row-major `frames × dim` array) at
/// `cutoff_hz`, zero-lag, its ends kept ([`Ends::Kept`]).
///
/// Does nothing when `cutoff_hz` is not positive or not below the Nyquist rate, or
/// when there are fewer than 3 frames.
pub fn lowpass_zero_lag(data: &mut [f32], dim: usize, dims: std::ops::Range<usize>, cutoff_hz: f32, fps: f32) {
    lowpass_zero_lag_ends(data, dim, dims, cutoff_hz, fps, Ends::Kept);
}

/// [`lowpass_zero_lag`] with the ends padded as `ends` says.
pub fn lowpass_zero_lag_ends(
    data: &mut [f32],
    dim: usize,
    dims: std::ops::Range<usize>,
    cutoff_hz: f32,
    fps: f32,
    ends: Ends,
) {
    if dim == 0 || !(cutoff_hz > 0.0 && fps > 0.0 && cutoff_hz < 0.5 * fps) {
        return;
    }
    let frames = data.len() / dim;
    if frames < 3 {
        return;
    }
    let filter = Biquad::lowpass(cutoff_hz as f64, fps as f64);
    // About three time constants of the filter, as long as the signal allows.
    let pad = ((3.0 * fps / cutoff_hz).ceil() as usize).min(frames - 1);
    let mut column = vec![0.0f64; frames + 2 * pad];
    for d in dims.filter(|&d| d < dim) {
        let at = |f: usize| data[f * dim + d] as f64;
        let (first, last) = (at(0), at(frames - 1));
        for k in 0..pad {
            let (before, after) = (at(k + 1), at(frames - 2 - k));
            (column[pad - 1 - k], column[pad + frames + k]) = match ends {
                Ends::Kept => (2.0 * first - before, 2.0 * last - after),
                Ends::Filtered => (before, after),
            };
        }
        for f in 0..frames {
            column[pad + f] = at(f);
        }
        filter.run(&mut column);
        column.reverse();
        filter.run(&mut column);
        column.reverse();
        for f in 0..frames {
            data[f * dim + d] = column[pad + f] as f32;
        }
    }
}

/// The smoothest track through weighted targets: minimises
/// `Σ wₜ (xₜ − targetₜ)² + jerk_weight · Σ (Δ³x)ₜ²` (Δ³ the third finite difference).
/// A large weight pins a frame (a planted foot); weight 1 with `jerk_weight` from
/// [`jerk_weight_for_cutoff`] behaves as a zero-lag low-pass elsewhere. Its normal
/// equations are banded (bandwidth 3), so this is a linear-time Cholesky solve.
///
/// Returns the targets unchanged when there are fewer than 4 frames, when the lengths
/// differ, or when a weight is negative or not finite.
pub fn min_jerk_fit(target: &[f64], weight: &[f64], jerk_weight: f64) -> Vec<f64> {
    const P: usize = 3;
    const D3: [f64; 4] = [-1.0, 3.0, -3.0, 1.0];
    let n = target.len();
    if n < P + 1 || weight.len() != n || weight.iter().any(|w| !(w.is_finite() && *w >= 0.0)) {
        return target.to_vec();
    }
    let jw = if jerk_weight.is_finite() {
        jerk_weight.max(0.0)
    } else {
        0.0
    };
    // Lower band of the normal matrix: band[i * (P + 1) + k] = A[i][i − k].
    let mut band = vec![0.0f64; n * (P + 1)];
    for (i, w) in weight.iter().enumerate() {
        band[i * (P + 1)] = *w;
    }
    for r in 0..n - P {
        for a in 0..=P {
            for b in 0..=a {
                band[(r + a) * (P + 1) + (a - b)] += jw * D3[a] * D3[b];
            }
        }
    }
    // Banded Cholesky, in place: band becomes L (same layout).
    for i in 0..n {
        for k in (0..=P.min(i)).rev() {
            let j = i - k;
            let mut s = band[i * (P + 1) + k];
            for m in (i.saturating_sub(P)).max(j.saturating_sub(P))..j {
                s -= band[i * (P + 1) + (i - m)] * band[j * (P + 1) + (j - m)];
            }
            if k == 0 {
                if s.is_nan() || s <= 0.0 {
                    // Only when every weight near here is zero: nothing pins the track.
                    return target.to_vec();
                }
                band[i * (P + 1)] = s.sqrt();
            } else {
                band[i * (P + 1) + k] = s / band[j * (P + 1)];
            }
        }
    }
    let mut x: Vec<f64> = target.iter().zip(weight).map(|(t, w)| t * w).collect();
    for i in 0..n {
        let mut s = x[i];
        for m in i.saturating_sub(P)..i {
            s -= band[i * (P + 1) + (i - m)] * x[m];
        }
        x[i] = s / band[i * (P + 1)];
    }
    for i in (0..n).rev() {
        let mut s = x[i];
        for m in i + 1..(i + P + 1).min(n) {
            s -= band[m * (P + 1) + (m - i)] * x[m];
        }
        x[i] = s / band[i * (P + 1)];
    }
    x
}

/// The `jerk_weight` for [`min_jerk_fit`] with unit weights that halves a sine of
/// `cutoff_hz` sampled at `fps`: its response is `1 / (1 + λ (2 sin(ω/2))⁶)`.
pub fn jerk_weight_for_cutoff(cutoff_hz: f64, fps: f64) -> f64 {
    if !(cutoff_hz > 0.0 && fps > 0.0 && cutoff_hz < 0.5 * fps) {
        return 0.0;
    }
    let omega = 2.0 * std::f64::consts::PI * cutoff_hz / fps;
    1.0 / (2.0 * (omega / 2.0).sin()).powi(6)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(frames: usize, hz: f32, fps: f32) -> Vec<f32> {
        (0..frames)
            .map(|f| (2.0 * std::f32::consts::PI * hz * f as f32 / fps).sin())
            .collect()
    }

    #[test]
    fn slow_motion_passes_in_phase_and_frame_noise_is_removed() {
        let fps = 20.0;
        let slow = sine(200, 1.0, fps);
        let mut filtered = slow.clone();
        lowpass_zero_lag(&mut filtered, 1, 0..1, 6.0, fps);
        // A 1 Hz swing keeps its amplitude and timing (zero lag) to within 1 %.
        for f in 20..180 {
            assert!(
                (filtered[f] - slow[f]).abs() < 0.01,
                "frame {f}: {} vs {}",
                filtered[f],
                slow[f]
            );
        }
        // Alternating ±1 (the Nyquist rate, pure frame-to-frame noise) is gone.
        let mut noise: Vec<f32> = (0..200).map(|f| if f % 2 == 0 { 1.0 } else { -1.0 }).collect();
        lowpass_zero_lag(&mut noise, 1, 0..1, 6.0, fps);
        assert!(noise[20..180].iter().all(|v| v.abs() < 1e-3), "{:?}", &noise[90..96]);
    }

    #[test]
    fn ends_constants_and_other_columns_are_kept() {
        // Two columns: a ramp (filtered) and a column outside `dims` (untouched).
        let frames = 50;
        let mut data: Vec<f32> = (0..frames).flat_map(|f| [0.1 * f as f32 + 2.0, f as f32]).collect();
        let before = data.clone();
        lowpass_zero_lag(&mut data, 2, 0..1, 4.0, 20.0);
        for f in 0..frames {
            assert!(
                (data[2 * f] - before[2 * f]).abs() < 1e-4,
                "a ramp is kept at frame {f}"
            );
            assert_eq!(data[2 * f + 1], before[2 * f + 1]);
        }
        let mut short = vec![1.0f32, 5.0];
        lowpass_zero_lag(&mut short, 1, 0..1, 4.0, 20.0);
        assert_eq!(short, vec![1.0, 5.0]);
        let mut off = before.clone();
        lowpass_zero_lag(&mut off, 2, 0..2, 0.0, 20.0);
        assert_eq!(off, before);
    }

    #[test]
    fn filtered_ends_take_a_noisy_first_frame_off_where_kept_ends_hold_it() {
        // A standing pose (constant) whose first and last estimates are off by 2, as a
        // denoiser's edge frames are: kept, the pop stays; filtered, it is mostly gone.
        let frames = 60;
        let mut data = vec![1.0f32; frames];
        data[0] = 3.0;
        data[frames - 1] = -1.0;
        let mut kept = data.clone();
        lowpass_zero_lag_ends(&mut kept, 1, 0..1, 4.0, 20.0, Ends::Kept);
        let mut filtered = data.clone();
        lowpass_zero_lag_ends(&mut filtered, 1, 0..1, 4.0, 20.0, Ends::Filtered);
        assert!((kept[0] - 3.0).abs() < 1e-4 && (kept[frames - 1] + 1.0).abs() < 1e-4);
        // The first frame-to-frame jump: 2 kept, a fraction of it filtered.
        let jump = |x: &[f32], a: usize, b: usize| (x[a] - x[b]).abs();
        assert!(jump(&kept, 0, 1) > 1.0, "{kept:?}");
        assert!(
            jump(&filtered, 0, 1) < 0.3 && jump(&filtered, frames - 1, frames - 2) < 0.3,
            "{filtered:?}"
        );
        // Less than half of the pop is left at the end frames themselves.
        assert!(
            (filtered[0] - 1.0).abs() < 0.9 && (filtered[frames - 1] - 1.0).abs() < 0.9,
            "{filtered:?}"
        );
        assert!((filtered[30] - 1.0).abs() < 1e-4);
        // A constant stays constant, and a slow swing passes in the middle as before.
        let mut flat = vec![0.5f32; frames];
        lowpass_zero_lag_ends(&mut flat, 1, 0..1, 4.0, 20.0, Ends::Filtered);
        assert!(flat.iter().all(|v| (v - 0.5).abs() < 1e-5), "{flat:?}");
        let slow = sine(200, 1.0, 20.0);
        let mut swing = slow.clone();
        lowpass_zero_lag_ends(&mut swing, 1, 0..1, 6.0, 20.0, Ends::Filtered);
        assert!((20..180).all(|f| (swing[f] - slow[f]).abs() < 0.01));
    }

    /// Dense normal equations, solved by Gaussian elimination: the reference.
    fn min_jerk_dense(t: &[f64], w: &[f64], lam: f64) -> Vec<f64> {
        let n = t.len();
        let mut a = vec![vec![0.0f64; n + 1]; n];
        for i in 0..n {
            a[i][i] = w[i];
            a[i][n] = w[i] * t[i];
        }
        let d = [-1.0, 3.0, -3.0, 1.0];
        for r in 0..n - 3 {
            for x in 0..4 {
                for y in 0..4 {
                    a[r + x][r + y] += lam * d[x] * d[y];
                }
            }
        }
        for c in 0..n {
            let p = a[c][c];
            for r in c + 1..n {
                let f = a[r][c] / p;
                for k in c..=n {
                    a[r][k] -= f * a[c][k];
                }
            }
        }
        let mut x = vec![0.0; n];
        for r in (0..n).rev() {
            let s: f64 = (r + 1..n).map(|k| a[r][k] * x[k]).sum();
            x[r] = (a[r][n] - s) / a[r][r];
        }
        x
    }

    #[test]
    fn min_jerk_fit_matches_the_dense_solve_and_pins_what_is_pinned() {
        // A stride-like track: a ramp with a step, pinned over two "plants".
        let t: Vec<f64> = (0..40)
            .map(|f| 0.03 * f as f64 + if f > 20 { 0.2 } else { 0.0 })
            .collect();
        let w: Vec<f64> = (0..40)
            .map(|f| {
                if (5..12).contains(&f) || (25..31).contains(&f) {
                    1e6
                } else {
                    1.0
                }
            })
            .collect();
        let lam = jerk_weight_for_cutoff(4.0, 20.0);
        let fast = min_jerk_fit(&t, &w, lam);
        let dense = min_jerk_dense(&t, &w, lam);
        for f in 0..40 {
            assert!(
                (fast[f] - dense[f]).abs() < 1e-9,
                "frame {f}: {} vs {}",
                fast[f],
                dense[f]
            );
        }
        for f in (5..12).chain(25..31) {
            assert!(
                (fast[f] - t[f]).abs() < 1e-4,
                "pinned frame {f} moved by {}",
                fast[f] - t[f]
            );
        }
        // A parabola has no jerk: it passes through unchanged.
        let q: Vec<f64> = (0..30).map(|f| 0.5 * (f as f64 - 10.0).powi(2)).collect();
        let out = min_jerk_fit(&q, &vec![1.0; 30], 50.0);
        assert!(q.iter().zip(&out).all(|(a, b)| (a - b).abs() < 1e-6));
        // Frame-to-frame noise is taken down to 1 / (1 + 64 λ) (25× at a 4 Hz cutoff);
        // the cutoff's own sine is halved.
        let noise: Vec<f64> = (0..200).map(|f| if f % 2 == 0 { 1.0 } else { -1.0 }).collect();
        let out = min_jerk_fit(&noise, &vec![1.0; 200], lam);
        let expected = 1.0 / (1.0 + 64.0 * lam);
        assert!(
            out[20..180].iter().all(|v| (v.abs() - expected).abs() < 1e-6),
            "{:?}",
            &out[90..94]
        );
        let sine: Vec<f64> = (0..400)
            .map(|f| (2.0 * std::f64::consts::PI * 4.0 * f as f64 / 20.0).sin())
            .collect();
        let out = min_jerk_fit(&sine, &vec![1.0; 400], lam);
        // (Its samples miss the crest: compare with the input's largest sample.)
        let peak = |x: &[f64]| x[100..300].iter().map(|v| v.abs()).fold(0.0, f64::max);
        let gain = peak(&out) / peak(&sine);
        assert!((gain - 0.5).abs() < 1e-3, "gain at the cutoff {gain}");
        // Bad input: returned as it came.
        assert_eq!(min_jerk_fit(&[1.0, 2.0], &[1.0, 1.0], 1.0), vec![1.0, 2.0]);
        assert_eq!(min_jerk_fit(&q, &vec![f64::NAN; 30], 1.0), q);
    }
}
