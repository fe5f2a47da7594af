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

/// Low-passes each of `dims` (columns of a row-major `frames × dim` array) at
/// `cutoff_hz`, zero-lag. Edges are padded with the signal's odd reflection about its
/// end values (as `scipy.signal.filtfilt` does), so a motion's first and last poses
/// are kept and a steady drift continues through the edges.
///
/// Does nothing when `cutoff_hz` is not positive or not below the Nyquist rate, or
/// when there are fewer than 3 frames.
pub fn lowpass_zero_lag(data: &mut [f32], dim: usize, dims: std::ops::Range<usize>, cutoff_hz: f32, fps: f32) {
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
            column[pad - 1 - k] = 2.0 * first - at(k + 1);
            column[pad + frames + k] = 2.0 * last - at(frames - 2 - k);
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
}
