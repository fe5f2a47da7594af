//! Crops: the windows each denoiser sees at every step, their per-part weights
//! (cross-fades or DiffCollage at seams, ramps between the windows of a long span), one
//! batched forward pass per denoiser over its crops, and the per-part assembly of the
//! crops' predictions into one x̂0.

use candle_core::{Device, Tensor};

use super::scene::Transition;
use super::timeline::Owner;
use super::MocoError;
use crate::model::checkpoint::Checkpoint;
use crate::model::diffusion::guided;

/// Longest crop a denoiser sees (its training windows); longer spans are split.
pub const MAX_CROP_FRAMES: usize = 120;
/// Overlap of the windows a long span is split into.
const WINDOW_OVERLAP: usize = 20;

/// What a crop conditions on.
#[derive(Clone)]
pub(super) enum CropCond {
    Token(Vec<f32>),
    /// Frames × dim, aligned with the crop.
    Sequence(Vec<f32>),
    None,
}

/// One window a denoiser sees at every step.
pub(super) struct Crop {
    pub(super) a: usize,
    pub(super) b: usize,
    pub(super) cond: CropCond,
    pub(super) cfg: f32,
    /// Per frame of the crop, per part (5 body parts, or 1 for details): the weight of
    /// its prediction in the assembly (negative for DiffCollage's overlap crops).
    pub(super) weights: Vec<Vec<f32>>,
}

/// Windows covering `[a, b)`: one if short enough, else overlapping windows.
pub(super) fn windows(a: usize, b: usize) -> Vec<(usize, usize)> {
    if b - a <= MAX_CROP_FRAMES {
        return vec![(a, b)];
    }
    let step = MAX_CROP_FRAMES - WINDOW_OVERLAP;
    let mut out = Vec::new();
    let mut s = a;
    loop {
        let e = (s + MAX_CROP_FRAMES).min(b);
        out.push((e.saturating_sub(MAX_CROP_FRAMES).max(a), e));
        if e == b {
            break;
        }
        s += step;
    }
    out
}

/// Ramp weights of overlapping windows of one span (sum to 1 in the overlaps).
pub(super) fn window_weight(wins: &[(usize, usize)], k: usize, f: usize) -> f32 {
    let (a, b) = wins[k];
    let mut w = 1.0f32;
    if k > 0 && f < wins[k - 1].1 {
        w = w.min((f + 1 - a) as f32 / (wins[k - 1].1 - a + 1) as f32);
    }
    if k + 1 < wins.len() && f >= wins[k + 1].0 {
        w = w.min((b - f) as f32 / (b - wins[k + 1].0 + 1) as f32);
    }
    w
}

/// Cross-fade weight of `owner` for one part track: 0.5 at a seam, 1 deep inside its
/// frames, 0 farther than `ext` outside them.
fn crossfade(track: &[Owner], owner: Owner, ext: usize) -> Vec<f32> {
    let n = track.len();
    let big = n + 1;
    // Distance to the nearest frame owned by `owner` and to the nearest not owned.
    let mut d_in = vec![big; n];
    let mut d_out = vec![big; n];
    let mut last_in = None;
    let mut last_out = None;
    for f in 0..n {
        if track[f] == owner {
            last_in = Some(f)
        } else {
            last_out = Some(f)
        }
        if let Some(l) = last_in {
            d_in[f] = f - l
        }
        if let Some(l) = last_out {
            d_out[f] = f - l
        }
    }
    let (mut next_in, mut next_out) = (None, None);
    for f in (0..n).rev() {
        if track[f] == owner {
            next_in = Some(f)
        } else {
            next_out = Some(f)
        }
        if let Some(l) = next_in {
            d_in[f] = d_in[f].min(l - f)
        }
        if let Some(l) = next_out {
            d_out[f] = d_out[f].min(l - f)
        }
    }
    (0..n)
        .map(|f| {
            if ext == 0 {
                return if track[f] == owner { 1.0 } else { 0.0 };
            }
            let signed = if track[f] == owner {
                d_out[f] as f32 - 0.5
            } else {
                -(d_in[f] as f32 - 0.5)
            };
            (0.5 + signed / (2.0 * ext as f32)).clamp(0.0, 1.0)
        })
        .collect()
}

/// Crops for a set of part tracks (`tracks[p][f]`) with per-frame factors per owner.
pub(super) fn build_crops(
    tracks: &[Vec<Owner>],
    factor: &dyn Fn(Owner, usize) -> f32,
    ext: usize,
    transition: Transition,
    cond_of: &dyn Fn(Owner, usize, usize) -> (CropCond, f32),
) -> Vec<Crop> {
    let n = tracks[0].len();
    let mut owners: Vec<Owner> = tracks.iter().flat_map(|t| t.iter().copied()).collect();
    owners.sort();
    owners.dedup();
    let mut crops = Vec::new();
    // weight[owner][part][frame]
    let mut all_w: Vec<(Owner, Vec<Vec<f32>>)> = Vec::new();
    for &o in &owners {
        let w: Vec<Vec<f32>> = tracks.iter().map(|t| crossfade(t, o, ext)).collect();
        all_w.push((o, w));
    }
    if transition == Transition::Diffcollage && ext > 0 {
        // In an overlap both sides count fully and an unconditional crop of the overlap
        // is subtracted: x̂ = x̂_A + x̂_B − x̂_∅.
        let mut overlap = vec![vec![false; n]; tracks.len()];
        for p in 0..tracks.len() {
            for f in 0..n {
                let partial = all_w.iter().filter(|(_, w)| w[p][f] > 0.0 && w[p][f] < 1.0).count();
                overlap[p][f] = partial >= 2;
            }
        }
        for (_, w) in all_w.iter_mut() {
            for p in 0..tracks.len() {
                for f in 0..n {
                    if overlap[p][f] && w[p][f] > 0.0 {
                        w[p][f] = 1.0;
                    }
                }
            }
        }
        let mut f = 0;
        while f < n {
            if (0..tracks.len()).any(|p| overlap[p][f]) {
                let a = f;
                while f < n && (0..tracks.len()).any(|p| overlap[p][f]) {
                    f += 1;
                }
                let weights = (a..f)
                    .map(|g| {
                        (0..tracks.len())
                            .map(|p| if overlap[p][g] { -1.0 } else { 0.0 })
                            .collect()
                    })
                    .collect();
                crops.push(Crop {
                    a,
                    b: f,
                    cond: CropCond::None,
                    cfg: 1.0,
                    weights,
                });
            } else {
                f += 1;
            }
        }
    }
    for (o, w) in all_w {
        // Spans where the owner has any weight.
        let mut f = 0;
        while f < n {
            if (0..tracks.len()).all(|p| w[p][f] <= 0.0) {
                f += 1;
                continue;
            }
            let a = f;
            while f < n && (0..tracks.len()).any(|p| w[p][f] > 0.0) {
                f += 1;
            }
            let wins = windows(a, f);
            for (k, &(wa, wb)) in wins.iter().enumerate() {
                let (cond, cfg) = cond_of(o, wa, wb);
                let weights = (wa..wb)
                    .map(|g| {
                        (0..tracks.len())
                            .map(|p| w[p][g] * window_weight(&wins, k, g) * factor(o, g))
                            .collect()
                    })
                    .collect();
                crops.push(Crop {
                    a: wa,
                    b: wb,
                    cond,
                    cfg,
                    weights,
                });
            }
        }
    }
    crops
}

/// Predicts x̂0 for every crop of one model in one batched forward pass (conditional and
/// unconditional rows for CFG). `x` is the full noisy sequence (`frames × dim`).
pub(super) fn predict_crops(
    ck: &Checkpoint,
    crops: &[&Crop],
    x: &[f32],
    dim: usize,
    timestep: u32,
) -> Result<Vec<Vec<f32>>, MocoError> {
    if crops.is_empty() {
        return Ok(Vec::new());
    }
    let dev = Device::Cpu;
    let cfg = &ck.model.config;
    let token = cfg.cond_kind == crate::model::denoiser::CondKind::Token;
    let t_max = crops.iter().map(|c| c.b - c.a).max().unwrap_or(1);
    let mut rows: Vec<(usize, bool)> = Vec::new();
    // A distilled student has the guidance folded in: one conditional row, no CFG.
    let folded = ck.meta.distilled.as_ref().is_some_and(|d| d.guidance_folded.is_some());
    for (i, c) in crops.iter().enumerate() {
        match c.cond {
            CropCond::None => rows.push((i, false)),
            _ if folded => rows.push((i, true)),
            _ => {
                rows.push((i, true));
                rows.push((i, false));
            }
        }
    }
    let r = rows.len();
    let cd = cfg.cond_dim;
    let mut xs = vec![0.0f32; r * t_max * dim];
    let mut mask = vec![0.0f32; r * t_max];
    let mut cond = vec![0.0f32; if token { r * cd } else { r * t_max * cd }];
    let mut keep = vec![0.0f32; r];
    for (row, &(ci, k)) in rows.iter().enumerate() {
        let c = &crops[ci];
        let len = c.b - c.a;
        xs[row * t_max * dim..row * t_max * dim + len * dim].copy_from_slice(&x[c.a * dim..c.b * dim]);
        mask[row * t_max..row * t_max + len].fill(1.0);
        keep[row] = if k { 1.0 } else { 0.0 };
        match &c.cond {
            CropCond::Token(e) if token => cond[row * cd..(row + 1) * cd].copy_from_slice(e),
            CropCond::Sequence(s) if !token => {
                let mut s = s.clone();
                ck.cond_stats.normalize(&mut s);
                cond[row * t_max * cd..row * t_max * cd + len * cd].copy_from_slice(&s);
            }
            _ => {}
        }
    }
    let xs = Tensor::from_vec(xs, (r, t_max, dim), &dev)?;
    let mask = Tensor::from_vec(mask, (r, t_max), &dev)?;
    let cond = if token {
        Tensor::from_vec(cond, (r, cd), &dev)?
    } else {
        Tensor::from_vec(cond, (r, t_max, cd), &dev)?
    };
    let keep = Tensor::from_vec(keep, r, &dev)?;
    let ts = vec![timestep; r];
    let pred = ck.model.predict(&xs, &ts, &mask, &cond, &keep, false)?;
    let mut out = Vec::with_capacity(crops.len());
    let mut row = 0;
    for c in crops {
        let len = c.b - c.a;
        let p = match c.cond {
            CropCond::None => {
                row += 1;
                pred.narrow(0, row - 1, 1)?
            }
            _ if folded => {
                row += 1;
                pred.narrow(0, row - 1, 1)?
            }
            _ => {
                row += 2;
                guided(&pred.narrow(0, row - 2, 2)?, c.cfg as f64)?
            }
        };
        out.push(p.narrow(1, 0, len)?.flatten_all()?.to_vec1::<f32>()?);
    }
    Ok(out)
}

/// Σ w·x̂ / Σ w per frame and part (parts' dims from `part_dims`).
pub(super) fn assemble(
    frames: usize,
    dim: usize,
    crops: &[&Crop],
    preds: &[&Vec<f32>],
    part_dims: &[Vec<usize>],
) -> Vec<f32> {
    let mut num = vec![0.0f32; frames * dim];
    let mut den = vec![0.0f32; frames * dim];
    for (c, p) in crops.iter().zip(preds) {
        for (k, f) in (c.a..c.b).enumerate() {
            for (pi, dims) in part_dims.iter().enumerate() {
                let w = c.weights[k][pi];
                if w == 0.0 {
                    continue;
                }
                for &d in dims {
                    num[f * dim + d] += w * p[k * dim + d];
                    den[f * dim + d] += w;
                }
            }
        }
    }
    num.iter()
        .zip(&den)
        .map(|(n, d)| if d.abs() > 1e-6 { n / d } else { 0.0 })
        .collect()
}
