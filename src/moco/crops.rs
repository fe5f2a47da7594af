//! Crops: the windows each denoiser sees at every step, their per-part weights
//! (cross-fades or DiffCollage at seams, ramps between the windows of a long span), one
//! batched forward pass per denoiser over its crops, and the per-part assembly of the
//! crops' predictions into one x̂0.

use candle_core::{Device, Tensor};

use super::scene::Transition;
use super::timeline::Owner;
use super::MocoError;
use crate::model::checkpoint::Checkpoint;
use crate::model::denoiser::CondCache;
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

/// How a crop's x̂0 comes out of its batch's rows.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Combine {
    /// One row as predicted: an unconditional crop, a student with the guidance folded
    /// in, or guidance weight 1, where u + 1·(c − u) is c and the unconditional row
    /// would only add rounding.
    Row(usize),
    /// Classifier-free guidance u + w·(c − u) of the conditional row and the
    /// unconditional one after it.
    Guided(usize, f32),
    /// The conditional row of a pair at guidance weight 1: the reference the skip is
    /// tested against (both rows run, the unconditional one unused).
    #[cfg(test)]
    Paired(usize),
}

#[cfg(test)]
thread_local! {
    /// Tests: crops of guidance weight 1 keep their unconditional row ([`Combine::Paired`]).
    static UNIT_GUIDANCE_ROWS: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Most crops one forward pass takes. A scene's crops grow with its length (an hour
/// at 20 fps is ~720 windows per denoiser), and a forward pass's activations and
/// attention with its rows; past this the crops go through passes of this many each,
/// so memory stays bounded whatever the length. Every scene of up to a few minutes has
/// fewer and keeps its single pass (and its condition prepared once).
pub const MAX_CROPS_PER_FORWARD: usize = 64;

/// A chunk's condition: prepared once, or its inputs prepared again at every pass.
enum ChunkCond {
    /// The batch's only chunk: what the forward pass needs of the condition, made once
    /// for every step.
    Cached(CondCache),
    /// One of several chunks: the condition's projections (cross-attention keys and
    /// values per block, frame positions per row) are as large as the activations, so
    /// a long scene keeps only their inputs and prepares one chunk at a time.
    Inputs { cond: Tensor, mask: Tensor, keep: Tensor },
}

/// Rows and forward passes of a [`CropBatch`].
pub(super) struct BatchShape {
    pub(super) rows: usize,
    pub(super) passes: usize,
    pub(super) max_crops_per_pass: usize,
    pub(super) max_rows_per_pass: usize,
}

/// At most [`MAX_CROPS_PER_FORWARD`] crops of a batch, run in one forward pass.
struct Chunk {
    /// Index of its first crop among the batch's crops.
    first_crop: usize,
    /// Frames `[a, b)` of the sequence that each row sees.
    spans: Vec<(usize, usize)>,
    /// Per crop of the chunk, its rows (indices within the chunk).
    combine: Vec<Combine>,
    cond: ChunkCond,
}

/// One denoiser's crops as one batch, made once per generation: the rows (one per crop,
/// two where classifier-free guidance needs an unconditional row), their frame masks
/// and conditions, and what of the forward pass depends on those alone (the
/// condition's projections, the cross-attention keys and values: [`CondCache`]). Every
/// denoising step then fills in x_t and runs one forward pass per chunk of at most
/// [`MAX_CROPS_PER_FORWARD`] crops.
pub(super) struct CropBatch<'a> {
    ck: &'a Checkpoint,
    chunks: Vec<Chunk>,
    dim: usize,
    /// Frames of every row (the longest crop's; shorter ones are masked padding), the
    /// same in every chunk so that a crop's rows look the same whichever chunk holds it.
    t_max: usize,
}

impl<'a> CropBatch<'a> {
    /// The batch of `crops` (of a `dim`-wide sequence) for checkpoint `ck`.
    pub(super) fn new(ck: &'a Checkpoint, crops: &[&Crop], dim: usize) -> Result<CropBatch<'a>, MocoError> {
        #[cfg(test)]
        let unit_rows = UNIT_GUIDANCE_ROWS.get();
        #[cfg(not(test))]
        let unit_rows = false;
        Self::with_options(ck, crops, dim, unit_rows, MAX_CROPS_PER_FORWARD)
    }

    /// [`CropBatch::new`]; with `unit_rows`, crops of guidance weight 1 get their
    /// unconditional row too (the reference the skip is tested against); at most
    /// `crops_per_forward` crops per forward pass.
    fn with_options(
        ck: &'a Checkpoint,
        crops: &[&Crop],
        dim: usize,
        unit_rows: bool,
        crops_per_forward: usize,
    ) -> Result<CropBatch<'a>, MocoError> {
        let t_max = crops.iter().map(|c| c.b - c.a).max().unwrap_or(1);
        let per_forward = crops_per_forward.max(1);
        let single = crops.len() <= per_forward;
        let mut chunks = Vec::with_capacity(crops.len().div_ceil(per_forward));
        for (k, group) in crops.chunks(per_forward).enumerate() {
            chunks.push(Self::chunk(ck, group, k * per_forward, t_max, unit_rows, single)?);
        }
        Ok(CropBatch { ck, chunks, dim, t_max })
    }

    /// The rows of `crops` (the batch's from `first_crop` on) and their condition.
    fn chunk(
        ck: &Checkpoint,
        crops: &[&Crop],
        first_crop: usize,
        t_max: usize,
        unit_rows: bool,
        cached: bool,
    ) -> Result<Chunk, MocoError> {
        let cfg = &ck.model.config;
        let token = cfg.cond_kind == crate::model::denoiser::CondKind::Token;
        // A distilled student has the guidance folded in: one conditional row, no CFG.
        let folded = ck.meta.distilled.as_ref().is_some_and(|d| d.guidance_folded.is_some());
        let mut rows: Vec<(usize, bool)> = Vec::new();
        let mut combine = Vec::with_capacity(crops.len());
        for (i, c) in crops.iter().enumerate() {
            combine.push(match c.cond {
                CropCond::None => Combine::Row(rows.len()),
                _ if folded || (c.cfg == 1.0 && !unit_rows) => Combine::Row(rows.len()),
                #[cfg(test)]
                _ if c.cfg == 1.0 => Combine::Paired(rows.len()),
                _ => Combine::Guided(rows.len(), c.cfg),
            });
            match (&c.cond, combine[i]) {
                (CropCond::None, _) => rows.push((i, false)),
                (_, Combine::Row(_)) => rows.push((i, true)),
                _ => {
                    rows.push((i, true));
                    rows.push((i, false));
                }
            }
        }
        let spans: Vec<(usize, usize)> = rows.iter().map(|&(ci, _)| (crops[ci].a, crops[ci].b)).collect();
        let r = rows.len();
        let cd = cfg.cond_dim;
        let mut mask = vec![0.0f32; r * t_max];
        let mut cond = vec![0.0f32; if token { r * cd } else { r * t_max * cd }];
        let mut keep = vec![0.0f32; r];
        for (row, &(ci, k)) in rows.iter().enumerate() {
            let c = &crops[ci];
            let len = c.b - c.a;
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
        let dev = Device::Cpu;
        let mask = Tensor::from_vec(mask, (r, t_max), &dev)?;
        let cond = if token {
            Tensor::from_vec(cond, (r, cd), &dev)?
        } else {
            Tensor::from_vec(cond, (r, t_max, cd), &dev)?
        };
        let keep = Tensor::from_vec(keep, r, &dev)?;
        let cond = match cached {
            true => ChunkCond::Cached(ck.model.prepare_tensor(&cond, &mask, &keep)?),
            false => ChunkCond::Inputs { cond, mask, keep },
        };
        Ok(Chunk {
            first_crop,
            spans,
            combine,
            cond,
        })
    }

    /// Rows of the forward passes (conditional and unconditional together).
    #[cfg(test)]
    fn rows(&self) -> usize {
        self.shape().rows
    }

    /// Forward passes per step: one per chunk that has rows.
    #[cfg(test)]
    fn passes(&self) -> usize {
        self.shape().passes
    }

    /// How the batch's crops go through its forward passes.
    pub(super) fn shape(&self) -> BatchShape {
        let with_rows = || self.chunks.iter().filter(|c| !c.spans.is_empty());
        BatchShape {
            rows: with_rows().map(|c| c.spans.len()).sum(),
            passes: with_rows().count(),
            max_crops_per_pass: with_rows().map(|c| c.combine.len()).max().unwrap_or(0),
            max_rows_per_pass: with_rows().map(|c| c.spans.len()).max().unwrap_or(0),
        }
    }

    /// Every row's x̂0 `(rows, t_max, dim)` of `chunk` at `timestep` from `x`, the whole
    /// noisy sequence (`frames × dim`).
    fn forward(&self, chunk: &Chunk, x: &[f32], timestep: u32) -> Result<Tensor, MocoError> {
        let (r, t_max, dim) = (chunk.spans.len(), self.t_max, self.dim);
        let mut xs = vec![0.0f32; r * t_max * dim];
        for (row, &(a, b)) in chunk.spans.iter().enumerate() {
            xs[row * t_max * dim..row * t_max * dim + (b - a) * dim].copy_from_slice(&x[a * dim..b * dim]);
        }
        let xs = Tensor::from_vec(xs, (r, t_max, dim), &Device::Cpu)?;
        let ts = vec![timestep; r];
        let made;
        let cache = match &chunk.cond {
            ChunkCond::Cached(c) => c,
            ChunkCond::Inputs { cond, mask, keep } => {
                made = self.ck.model.prepare_tensor(cond, mask, keep)?;
                &made
            }
        };
        Ok(self.ck.model.forward_prepared(&xs, &ts, cache, false)?)
    }

    /// x̂0 of every crop at `timestep` from `x`, the whole noisy sequence
    /// (`frames × dim`), handed to `sink` with the crop's index in crop order, one
    /// forward pass per chunk: only one chunk's predictions are held at a time.
    pub(super) fn predict_each(
        &self,
        x: &[f32],
        timestep: u32,
        sink: &mut dyn FnMut(usize, Vec<f32>) -> Result<(), MocoError>,
    ) -> Result<(), MocoError> {
        for chunk in &self.chunks {
            if chunk.spans.is_empty() {
                continue;
            }
            let pred = self.forward(chunk, x, timestep)?;
            for (k, &c) in chunk.combine.iter().enumerate() {
                let (p, row) = match c {
                    Combine::Row(row) => (pred.narrow(0, row, 1)?, row),
                    #[cfg(test)]
                    Combine::Paired(row) => (pred.narrow(0, row, 1)?, row),
                    Combine::Guided(row, w) => (guided(&pred.narrow(0, row, 2)?, w as f64)?, row),
                };
                let (a, b) = chunk.spans[row];
                sink(
                    chunk.first_crop + k,
                    p.narrow(1, 0, b - a)?.flatten_all()?.to_vec1::<f32>()?,
                )?;
            }
        }
        Ok(())
    }

    /// x̂0 of every crop at `timestep`, collected ([`CropBatch::predict_each`]).
    pub(super) fn predict(&self, x: &[f32], timestep: u32) -> Result<Vec<Vec<f32>>, MocoError> {
        let mut out = Vec::new();
        self.predict_each(x, timestep, &mut |_, p| {
            out.push(p);
            Ok(())
        })?;
        Ok(out)
    }
}

/// Σ w·x̂ / Σ w per frame and part, accumulated one crop's prediction at a time (so the
/// predictions need not be held together).
pub(super) struct Assembly<'p> {
    dim: usize,
    part_dims: &'p [Vec<usize>],
    num: Vec<f32>,
    /// Σ w per frame and part (every dim of a part gets the same weights).
    den: Vec<f32>,
}

impl<'p> Assembly<'p> {
    /// An empty assembly of `frames × dim` values, parts' dims from `part_dims`.
    pub(super) fn new(frames: usize, dim: usize, part_dims: &'p [Vec<usize>]) -> Assembly<'p> {
        Assembly {
            dim,
            part_dims,
            num: vec![0.0f32; frames * dim],
            den: vec![0.0f32; frames * part_dims.len()],
        }
    }

    /// Adds crop `c`'s prediction `p` (`(c.b − c.a) × dim`).
    pub(super) fn add(&mut self, c: &Crop, p: &[f32]) {
        let (dim, parts) = (self.dim, self.part_dims.len());
        for (k, f) in (c.a..c.b).enumerate() {
            for (pi, dims) in self.part_dims.iter().enumerate() {
                let w = c.weights[k][pi];
                if w == 0.0 {
                    continue;
                }
                for &d in dims {
                    self.num[f * dim + d] += w * p[k * dim + d];
                }
                self.den[f * parts + pi] += w;
            }
        }
    }

    /// The weighted mean per value (0 where no crop has weight).
    pub(super) fn finish(self) -> Vec<f32> {
        let (dim, parts) = (self.dim, self.part_dims.len());
        // Which part each dim belongs to (parts are disjoint; none: no crop reaches it).
        let mut part_of = vec![None; dim];
        for (pi, dims) in self.part_dims.iter().enumerate() {
            for &d in dims {
                debug_assert!(part_of[d].is_none(), "dim {d} in two parts");
                part_of[d] = Some(pi);
            }
        }
        let mut out = self.num;
        for (f, row) in out.chunks_exact_mut(dim).enumerate() {
            for (d, x) in row.iter_mut().enumerate() {
                let den = part_of[d].map_or(0.0, |pi| self.den[f * parts + pi]);
                *x = if den.abs() > 1e-6 { *x / den } else { 0.0 };
            }
        }
        out
    }
}

// Its tests drive the plan and the sampler above this file: a child module of their own
// file, so the file stays below them.
#[cfg(test)]
mod tests;
