//! Voice activity: Silero VAD v6 (16 kHz) ported to candle, weights from the PyPI
//! package silero-vad (scripts/setup puts them in models/silero_vad), and an energy VAD
//! for when the weights are absent. Speech segments follow Silero's own rules
//! (threshold 0.5 with a 0.15 lower hysteresis, 250 ms minimum speech, 100 ms minimum
//! silence, 30 ms padding).

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{Conv1d, Conv1dConfig, VarBuilder};

use super::EncodeError;

/// Samples per Silero chunk at 16 kHz (32 ms).
pub const CHUNK_SAMPLES: usize = 512;
/// Samples of the previous chunk prepended to each chunk.
pub const CONTEXT_SAMPLES: usize = 64;
const HIDDEN: usize = 128;

/// `models/silero_vad/silero_vad_16k.safetensors` of the data root (see [`crate::resources`]).
pub fn default_weights() -> PathBuf {
    crate::resources::models_dir().join("silero_vad/silero_vad_16k.safetensors")
}

/// Silero VAD v6: an STFT convolution, four convolutions, an LSTM cell, a 1×1 output.
pub struct SileroVad {
    stft: Conv1d,
    convs: Vec<Conv1d>,
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    bias: Vec<f32>,
    out_w: Vec<f32>,
    out_b: f32,
    device: Device,
}

impl SileroVad {
    /// Loads `silero_vad_16k.safetensors`.
    pub fn load(path: &Path) -> Result<SileroVad, EncodeError> {
        let fail = |m: String| EncodeError::Model {
            path: path.display().to_string(),
            message: m,
        };
        if !path.exists() {
            return Err(fail(format!("missing (Silero VAD: {})", crate::resources::FIX)));
        }
        let device = Device::Cpu;
        // SAFETY: read-only memory map of a file we do not modify while it is mapped.
        let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[path], DType::F32, &device) }
            .map_err(|e| fail(e.to_string()))?;
        let conv = |name: &str,
                    cin: usize,
                    cout: usize,
                    k: usize,
                    stride: usize,
                    padding: usize,
                    bias: bool|
         -> candle_core::Result<Conv1d> {
            let w = vb.get((cout, cin, k), &format!("{name}.weight"))?;
            let b = if bias {
                Some(vb.get(cout, &format!("{name}.bias"))?)
            } else {
                None
            };
            Ok(Conv1d::new(
                w,
                b,
                Conv1dConfig {
                    padding,
                    stride,
                    dilation: 1,
                    groups: 1,
                    cudnn_fwd_algo: None,
                },
            ))
        };
        let load = || -> candle_core::Result<SileroVad> {
            let stft = conv("stft_conv", 1, 258, 256, 128, 0, false)?;
            let convs = vec![
                conv("conv1", 129, 128, 3, 1, 1, true)?,
                conv("conv2", 128, 64, 3, 2, 1, true)?,
                conv("conv3", 64, 64, 3, 2, 1, true)?,
                conv("conv4", 64, 128, 3, 1, 1, true)?,
            ];
            let flat = |t: Tensor| t.flatten_all()?.to_vec1::<f32>();
            let b_ih = flat(vb.get(4 * HIDDEN, "lstm_cell.bias_ih")?)?;
            let b_hh = flat(vb.get(4 * HIDDEN, "lstm_cell.bias_hh")?)?;
            Ok(SileroVad {
                stft,
                convs,
                w_ih: flat(vb.get((4 * HIDDEN, HIDDEN), "lstm_cell.weight_ih")?)?,
                w_hh: flat(vb.get((4 * HIDDEN, HIDDEN), "lstm_cell.weight_hh")?)?,
                bias: b_ih.iter().zip(&b_hh).map(|(a, b)| a + b).collect(),
                out_w: flat(vb.get((1, HIDDEN, 1), "final_conv.weight")?)?,
                out_b: flat(vb.get(1, "final_conv.bias")?)?[0],
                device: device.clone(),
            })
        };
        load().map_err(|e| fail(e.to_string()))
    }

    /// Speech probability of every 512-sample chunk of 16 kHz audio (the last chunk
    /// zero-padded), state carried from chunk to chunk as Silero does.
    pub fn speech_probabilities(&self, samples: &[f32]) -> Result<Vec<f32>, EncodeError> {
        let n = samples.len().div_ceil(CHUNK_SAMPLES);
        if n == 0 {
            return Ok(Vec::new());
        }
        // Every chunk with its 64 samples of context, reflect-padded by 64 on the right
        // (Silero's own model code): the convolutions need no state, so all chunks go
        // through them in one batch.
        let width = CONTEXT_SAMPLES + CHUNK_SAMPLES + 64;
        let mut input = vec![0.0f32; n * width];
        let at = |i: isize| -> f32 {
            if i < 0 {
                0.0
            } else {
                samples.get(i as usize).copied().unwrap_or(0.0)
            }
        };
        for c in 0..n {
            let start = (c * CHUNK_SAMPLES) as isize - CONTEXT_SAMPLES as isize;
            let row = &mut input[c * width..(c + 1) * width];
            let core = CONTEXT_SAMPLES + CHUNK_SAMPLES;
            for k in 0..core {
                row[k] = at(start + k as isize);
            }
            for k in 0..64 {
                row[core + k] = row[core - 2 - k];
            }
        }
        let x = Tensor::from_vec(input, (n, 1, width), &self.device)?;
        let spec = self.stft.forward(&x)?;
        let re = spec.narrow(1, 0, 129)?;
        let im = spec.narrow(1, 129, 129)?;
        let mut h = (re.sqr()? + im.sqr()?)?.sqrt()?;
        for conv in &self.convs {
            h = conv.forward(&h)?.relu()?;
        }
        // (n, 128, 1) → one 128-vector per chunk.
        let feats = h.squeeze(2)?.to_vec2::<f32>()?;
        let mut hs = vec![0.0f32; HIDDEN];
        let mut cs = vec![0.0f32; HIDDEN];
        let mut gates = vec![0.0f32; 4 * HIDDEN];
        let mut out = Vec::with_capacity(n);
        let sigmoid = |v: f32| 1.0 / (1.0 + (-v).exp());
        for f in feats {
            for g in 0..4 * HIDDEN {
                let wi = &self.w_ih[g * HIDDEN..(g + 1) * HIDDEN];
                let wh = &self.w_hh[g * HIDDEN..(g + 1) * HIDDEN];
                let mut acc = self.bias[g];
                for k in 0..HIDDEN {
                    acc += wi[k] * f[k] + wh[k] * hs[k];
                }
                gates[g] = acc;
            }
            // PyTorch's gate order: input, forget, cell, output.
            for k in 0..HIDDEN {
                let i = sigmoid(gates[k]);
                let fg = sigmoid(gates[HIDDEN + k]);
                let g = gates[2 * HIDDEN + k].tanh();
                let o = sigmoid(gates[3 * HIDDEN + k]);
                cs[k] = fg * cs[k] + i * g;
                hs[k] = o * cs[k].tanh();
            }
            let logit: f32 = self.out_b + hs.iter().zip(&self.out_w).map(|(h, w)| h.max(0.0) * w).sum::<f32>();
            out.push(sigmoid(logit));
        }
        Ok(out)
    }
}

/// Level of each 512-sample chunk in dB and the recording's noise floor (its
/// 10th-percentile chunk level).
fn chunk_levels(samples: &[f32]) -> (Vec<f32>, f32) {
    let db: Vec<f32> = samples
        .chunks(CHUNK_SAMPLES)
        .map(|c| {
            let rms = (c.iter().map(|v| v * v).sum::<f32>() / c.len().max(1) as f32).sqrt();
            20.0 * (rms + 1e-8).log10()
        })
        .collect();
    let mut sorted = db.clone();
    sorted.sort_by(f32::total_cmp);
    let floor = sorted.get(sorted.len() / 10).copied().unwrap_or(-100.0);
    (db, floor)
}

/// Silero's probabilities gated by loudness: a chunk quieter than 14 dB above the noise
/// floor is not speech. Silero alone keeps pauses as speech (on BEAT2 it marks 38 % of
/// the transcript's silent chunks as speech); the gate brings that to 2 % while keeping
/// 95 % of the words (tests/audio_encoder.rs).
pub fn gated_probabilities(silero: &[f32], samples: &[f32]) -> Vec<f32> {
    let (db, floor) = chunk_levels(samples);
    silero
        .iter()
        .zip(&db)
        .map(|(p, d)| p / (1.0 + (-(d - floor - 14.0) / 2.0).exp()))
        .collect()
}

/// Speech probability per 512-sample chunk from energy alone: a soft threshold 10 dB
/// above the recording's noise floor (less for quiet recordings: at most halfway to
/// their 90th-percentile level).
pub fn energy_probabilities(samples: &[f32]) -> Vec<f32> {
    let (db, floor) = chunk_levels(samples);
    if db.is_empty() {
        return db;
    }
    let mut sorted = db.clone();
    sorted.sort_by(f32::total_cmp);
    let loud = sorted[sorted.len() * 9 / 10];
    let threshold = floor + 10.0f32.min(0.5 * (loud - floor)).max(3.0);
    db.iter()
        .map(|d| 1.0 / (1.0 + (-(d - threshold) / 2.0).exp()))
        .collect()
}

/// Speech segments (start, end seconds) from per-chunk probabilities, with Silero's
/// default rules.
pub fn speech_segments(probs: &[f32]) -> Vec<(f32, f32)> {
    let chunk_secs = CHUNK_SAMPLES as f32 / 16_000.0;
    let (threshold, neg) = (0.5f32, 0.35f32);
    let (min_speech, min_silence, pad) = (0.25f32, 0.1f32, 0.03f32);
    let mut raw: Vec<(f32, f32)> = Vec::new();
    let mut start: Option<f32> = None;
    let mut silence_since: Option<f32> = None;
    for (i, &p) in probs.iter().enumerate() {
        let t = i as f32 * chunk_secs;
        match start {
            None if p >= threshold => {
                start = Some(t);
                silence_since = None;
            }
            Some(s) => {
                if p >= threshold {
                    silence_since = None;
                } else if p < neg {
                    let since = *silence_since.get_or_insert(t);
                    if t + chunk_secs - since >= min_silence {
                        raw.push((s, since));
                        start = None;
                        silence_since = None;
                    }
                }
            }
            None => {}
        }
    }
    if let Some(s) = start {
        raw.push((s, probs.len() as f32 * chunk_secs));
    }
    let total = probs.len() as f32 * chunk_secs;
    let mut out: Vec<(f32, f32)> = Vec::new();
    for (s, e) in raw.into_iter().filter(|(s, e)| e - s >= min_speech) {
        let (s, e) = ((s - pad).max(0.0), (e + pad).min(total));
        match out.last_mut() {
            Some(last) if s <= last.1 => last.1 = e,
            _ => out.push((s, e)),
        }
    }
    out
}
