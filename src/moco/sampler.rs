//! The decoupled MOCO sampler (eq. 9, 10, 13): at every denoising step each crop's
//! denoiser predicts x̂0 from the same noisy body b_t; predictions are assembled per body
//! part with the timeline's masks (cross-fades or DiffCollage at seams), trajectory
//! crops replace the root velocity with T2V's L-BFGS-guided prediction, and the
//! assembled x̂0 is stepped to t−1. All crops of one denoiser go through one batched
//! forward pass, conditional and unconditional rows together (CFG).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{Device, Tensor};
use glam::Vec2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::control::Control;
use super::scene::{ConditionKind, Sampler, Scene, StepRule, Transition, Variant};
use super::timeline::{frame_span, resolve, Assignment, Modalities, Owner, BODY_PARTS};
use super::trajectory::{canonical_path, integrate, resample_path};
use super::MocoError;
use crate::body::Skeleton;
use crate::encode::audio::{analyze, load_audio, AudioClip};
use crate::encode::text::TextEncoder;
use crate::encode::vad::SileroVad;
use crate::encode::AUDIO_FEATURE_DIM;
use crate::model::checkpoint::TRAJECTORY_SCALE;
use crate::model::checkpoint::{Checkpoint, Slot};
use crate::model::diffusion::{guided, Schedule};
use crate::model::ModelError;
use crate::motion::features::{
    apply_details, body_layout, body_part_dims, decode_body, detail_layout, encode_body_on_ground, BODY_DIM,
    DETAIL_DIM, FEATURE_FPS,
};
use crate::motion::filter::lowpass_zero_lag;
use crate::motion::Motion;

/// Longest crop a denoiser sees (its training windows); longer spans are split.
pub const MAX_CROP_FRAMES: usize = 120;
/// Overlap of the windows a long span is split into.
const WINDOW_OVERLAP: usize = 20;

/// The four denoisers and the encoders; each slot keeps why it is absent or broken
/// until a scene that needs it reports that.
pub struct Models {
    pub t2m: Slot,
    pub s2g: Slot,
    pub t2v: Slot,
    pub s2d: Slot,
    pub text: Result<TextEncoder, crate::encode::EncodeError>,
    /// Absent: the energy VAD stands in (logged).
    pub vad: Option<SileroVad>,
    pub dir: PathBuf,
}

impl Models {
    /// Loads whatever of `dir/{t2m,s2g,t2v,s2d}` is there, and the encoders (from the
    /// data root); a model whose normalisation differs from T2M's is marked broken.
    pub fn load(dir: &Path) -> Models {
        let dev = Device::Cpu;
        let vad = SileroVad::load(&crate::encode::vad::default_weights())
            .map_err(|e| tracing::warn!("{e}; using the energy VAD"))
            .ok();
        let mut m = Models {
            t2m: Slot::load(&dir.join("t2m"), &dev),
            s2g: Slot::load(&dir.join("s2g"), &dev),
            t2v: Slot::load(&dir.join("t2v"), &dev),
            s2d: Slot::load(&dir.join("s2d"), &dev),
            text: TextEncoder::load_default(),
            vad,
            dir: dir.to_path_buf(),
        };
        let (s2g, t2v) = m.stats_mismatches();
        if let Some(e) = s2g {
            m.s2g = Slot::Broken(e);
        }
        if let Some(e) = t2v {
            m.t2v = Slot::Broken(e);
        }
        m
    }

    /// S2G's and T2V's disagreement with T2M's normalisation: the body models denoise
    /// one shared sequence (T2V the root-motion dims of it).
    fn stats_mismatches(&self) -> (Option<ModelError>, Option<ModelError>) {
        let Some(t2m) = self.t2m.get() else { return (None, None) };
        let close = |a: &[f32], b: &[f32]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-4 * (1.0 + x.abs()))
        };
        let differs = |c: &Checkpoint, name: &str| {
            ModelError::file(
                &c.dir,
                format!(
                    "trained on a different dataset normalisation than {}: retrain {name} on the same `moco dataset build`",
                    t2m.dir.display()
                ),
            )
        };
        let s2g = self
            .s2g
            .get()
            .filter(|s| !close(&s.stats.mean, &t2m.stats.mean) || !close(&s.stats.std, &t2m.stats.std))
            .map(|s| differs(s, "S2G"));
        let root = body_layout::ROOT_MOTION;
        let t2v = self
            .t2v
            .get()
            .filter(|t| {
                !close(&t.stats.mean, &t2m.stats.mean[root.clone()])
                    || !close(&t.stats.std, &t2m.stats.std[root.clone()])
            })
            .map(|t| differs(t, "T2V"));
        (s2g, t2v)
    }

    /// The first broken checkpoint's error (normalisation mismatches included), for
    /// runs that should stop before they start.
    pub fn check_shared_stats(&self) -> Result<(), MocoError> {
        for slot in [&self.t2m, &self.s2g, &self.t2v, &self.s2d] {
            if let Slot::Broken(e) = slot {
                return Err(MocoError::Scene(format!("{e}")));
            }
        }
        Ok(())
    }

    fn need<'a>(&'a self, m: &'a Slot, name: &str, why: &str) -> Result<&'a Checkpoint, MocoError> {
        let lower = name.to_lowercase();
        match m {
            Slot::Loaded(c) => Ok(c.as_ref()),
            Slot::Absent(dir) => {
                // Say why this folder was searched: a wrong MOCO_STUDIO_DATA shows itself.
                let data = crate::resources::data_root();
                let from = if self.dir == data.models() {
                    format!("; data root from {}", data.source)
                } else {
                    String::new()
                };
                Err(MocoError::Scene(format!(
                    "{why} needs the {name} model, which is not in {} (no {}{from}): {}; or train it with `moco train --model {lower} --out {}`",
                    self.dir.display(),
                    dir.join("config.json").display(),
                    crate::resources::FIX,
                    dir.display()
                )))
            }
            Slot::Broken(e) => Err(MocoError::Scene(format!(
                "{why} needs the {name} model, which cannot be used: {e}; reinstall it (`bash scripts/setup`, then `bash scripts/install PREFIX` for an installed copy) or retrain it with `moco train --model {lower} --out {}`",
                self.dir.join(&lower).display()
            ))),
        }
    }

    /// S2D when loaded; a broken S2D is an error (hands and face would silently stay at
    /// rest), an absent one is not (logged).
    fn s2d(&self) -> Result<Option<&Checkpoint>, MocoError> {
        match &self.s2d {
            Slot::Broken(e) => Err(MocoError::Scene(format!(
                "the S2D model (hands and face) cannot be used: {e}; reinstall it (`bash scripts/setup`, then `bash scripts/install PREFIX` for an installed copy), retrain it with `moco train --model s2d --out {dir}`, or remove {dir} to generate without hands and face",
                dir = self.dir.join("s2d").display()
            ))),
            slot => Ok(slot.get()),
        }
    }
}

/// The result of sampling.
pub struct Generated {
    /// Seconds spent in each denoiser's forward passes (and L-BFGS for T2V).
    pub timings: Vec<(&'static str, f64)>,
    pub motion: Motion,
    pub assignment: Assignment,
    /// Denormalised body features, `frames × 205`.
    pub body: Vec<f32>,
    /// Denormalised details, `frames × 286` (empty without S2D).
    pub details: Vec<f32>,
}

/// What a crop conditions on.
#[derive(Clone)]
enum CropCond {
    Token(Vec<f32>),
    /// Frames × dim, aligned with the crop.
    Sequence(Vec<f32>),
    None,
}

/// One window a denoiser sees at every step.
struct Crop {
    a: usize,
    b: usize,
    cond: CropCond,
    cfg: f32,
    /// Per frame of the crop, per part (5 body parts, or 1 for details): the weight of
    /// its prediction in the assembly (negative for DiffCollage's overlap crops).
    weights: Vec<Vec<f32>>,
}

/// Per-condition inputs prepared once.
struct Prepared {
    text: HashMap<usize, Vec<f32>>,
    /// Audio features over each audio condition's span.
    audio: HashMap<usize, Vec<f32>>,
    /// Trajectory conditions: frame span and the path resampled over it (world metres).
    paths: Vec<(usize, usize, Vec<Vec2>)>,
}

fn prepare(scene: &Scene, models: &Models, frames: usize) -> Result<Prepared, MocoError> {
    let mut p = Prepared {
        text: HashMap::new(),
        audio: HashMap::new(),
        paths: Vec::new(),
    };
    let mut clips: HashMap<PathBuf, AudioClip> = HashMap::new();
    for (i, c) in scene.conditions.iter().enumerate() {
        let (a, b) = frame_span(c.start_secs, c.end_secs, frames);
        match &c.kind {
            ConditionKind::Text { prompt } => {
                let enc = models
                    .text
                    .as_ref()
                    .map_err(|e| MocoError::Scene(format!("{}: the text encoder cannot be loaded: {e}", c.label(i))))?;
                p.text.insert(i, enc.embed(prompt)?);
            }
            ConditionKind::Audio {
                file,
                offset_secs,
                gain,
            } => {
                if !clips.contains_key(file) {
                    let clip = load_audio(file).map_err(|e| MocoError::Scene(format!("{}: {e}", c.label(i))))?;
                    clips.insert(file.clone(), clip);
                }
                let seg = condition_segment(&clips[file], *offset_secs, *gain, b - a);
                let mut f = analyze(&seg, models.vad.as_ref())?.features;
                f.resize((b - a) * AUDIO_FEATURE_DIM, 0.0);
                p.audio.insert(i, f);
            }
            ConditionKind::Trajectory { points } => p.paths.push((a, b, resample_path(points, b - a))),
            // Constraints act on x̂0 and the result (`control`), not through a denoiser.
            ConditionKind::Waypoint { .. } | ConditionKind::Pose { .. } | ConditionKind::Effector { .. } => {}
        }
    }
    Ok(p)
}

/// The samples an audio condition plays over `frames` feature frames: from its in
/// point, with its gain, padded with silence.
pub(crate) fn condition_segment(clip: &AudioClip, offset_secs: f32, gain: f32, frames: usize) -> AudioClip {
    let spf = (16_000.0 / FEATURE_FPS) as usize;
    let start = (offset_secs * 16_000.0) as usize;
    let mut samples: Vec<f32> = clip
        .samples
        .iter()
        .skip(start)
        .take(frames * spf)
        .map(|s| s * gain)
        .collect();
    samples.resize(frames * spf, 0.0);
    AudioClip {
        path: clip.path.clone(),
        samples,
        source_rate: 16_000,
        source_channels: 1,
    }
}

/// Windows covering `[a, b)`: one if short enough, else overlapping windows.
fn windows(a: usize, b: usize) -> Vec<(usize, usize)> {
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
fn window_weight(wins: &[(usize, usize)], k: usize, f: usize) -> f32 {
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
fn build_crops(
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

fn randn(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| StandardNormal.sample(rng)).collect()
}

/// Predicts x̂0 for every crop of one model in one batched forward pass (conditional and
/// unconditional rows for CFG). `x` is the full noisy sequence (`frames × dim`).
fn predict_crops(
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
fn assemble(frames: usize, dim: usize, crops: &[&Crop], preds: &[&Vec<f32>], part_dims: &[Vec<usize>]) -> Vec<f32> {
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

/// Generates the scene's motion. `progress(step, total)` is called after every step;
/// setting `cancel` stops at the next step with [`MocoError::Cancelled`].
pub fn generate(
    scene: &Scene,
    models: &Models,
    progress: &mut dyn FnMut(usize, usize),
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    if scene.looped {
        return super::inpaint::generate_loop(scene, models, progress, cancel);
    }
    generate_known(scene, models, None, progress, cancel)
}

/// What in-painting keeps of a take ([`super::inpaint`]): over the scene's frames, the
/// kept take's raw features and, per frame and dim, how much of the denoisers' x̂0 is
/// used (1 inside the regenerated region and parts, 0 where the take is kept, a ramp in
/// the blend margin).
pub(crate) struct Known {
    /// Raw (denormalised) body features of the kept take, `frames × 205`.
    pub body: Vec<f32>,
    /// Raw details of the kept take, `frames × 286`.
    pub details: Vec<f32>,
    /// Weight of the generated x̂0 per body value, `frames × 205`.
    pub body_weight: Vec<f32>,
    /// Weight of the generated x̂0 per detail value, `frames × 286`.
    pub details_weight: Vec<f32>,
    /// Where frame 0 of the kept take stands (replaces the scene's placement).
    pub placement: crate::motion::features::Placement,
    /// Per frame: the kept take's floor point and heading, to pin the root solve to
    /// where the root is kept (`None` where it is regenerated, or everywhere when the
    /// root is kept as a whole).
    pub root_pins: Vec<Option<([f64; 2], f64)>>,
}

impl Known {
    /// x̂0 (normalised) with the kept take blended in, and the regenerated root solved to
    /// leave and rejoin the kept root.
    fn impose_body(&self, b0: &mut [f32], kept_norm: &[f32], stats: &crate::motion::stats::FeatureStats) {
        for ((x, k), w) in b0.iter_mut().zip(kept_norm).zip(&self.body_weight) {
            *x = w * *x + (1.0 - w) * k;
        }
        if self.root_pins.iter().all(Option::is_none) {
            return;
        }
        use crate::motion::features::body_layout as layout;
        let mut raw = b0.to_vec();
        stats.denormalize(&mut raw);
        let (vel, yaw) = (layout::ROOT_VELOCITY.start, layout::YAW_VELOCITY.start);
        let prior: Vec<[f64; 3]> = raw
            .chunks_exact(BODY_DIM)
            .map(|f| [f[vel] as f64, f[vel + 1] as f64, f[yaw] as f64])
            .collect();
        let p = self.placement;
        let mut t = super::root_solve::RootTargets::new(prior, [p.xy.x as f64, p.xy.y as f64], p.yaw as f64);
        for (f, pin) in self.root_pins.iter().enumerate() {
            if let Some((xy, heading)) = pin {
                t.add_waypoint(f, *xy, Some(*heading));
            }
        }
        let (v, _) = super::root_solve::solve_root(&t);
        for (f, row) in raw.chunks_exact_mut(BODY_DIM).enumerate() {
            // Only where the root is regenerated: the kept frames keep their velocities.
            if self.body_weight[f * BODY_DIM + vel] > 0.0 {
                row[vel] = v[f][0] as f32;
                row[vel + 1] = v[f][1] as f32;
                row[yaw] = v[f][2] as f32;
            }
        }
        stats.normalize(&mut raw);
        for (f, (row, src)) in b0
            .chunks_exact_mut(BODY_DIM)
            .zip(raw.chunks_exact(BODY_DIM))
            .enumerate()
        {
            if self.body_weight[f * BODY_DIM + vel] > 0.0 {
                row[vel..yaw + 1].copy_from_slice(&src[vel..yaw + 1]);
            }
        }
    }
}

/// x_t where the take is kept: the kept take noised to this level (q_sample), blended by
/// the weights in the margin.
fn impose_noisy(x_t: &mut [f32], kept_norm: &[f32], weight: &[f32], alpha_bar: f64, rng: &mut ChaCha8Rng) {
    let (a, b) = (alpha_bar.sqrt() as f32, (1.0 - alpha_bar).sqrt() as f32);
    for ((x, k), w) in x_t.iter_mut().zip(kept_norm).zip(weight) {
        let e: f32 = StandardNormal.sample(rng);
        if *w < 1.0 {
            *x = w * *x + (1.0 - w) * (a * k + b * e);
        }
    }
}

/// [`generate`] with part of the take known (in-painting), or nothing known.
pub(crate) fn generate_known(
    scene: &Scene,
    models: &Models,
    known: Option<&Known>,
    progress: &mut dyn FnMut(usize, usize),
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    scene.validate().map_err(MocoError::Scene)?;
    if scene.variant == Variant::CombineLast {
        if known.is_some() {
            return Err(MocoError::Scene(
                "variant combine-last cannot regenerate a region: use moco (the default)".into(),
            ));
        }
        return combine_last(scene, models, progress, cancel);
    }
    let implied = super::control::with_implied_walks(scene);
    let scene = &implied;
    let frames = scene.frames();
    let t2m = models.need(&models.t2m, "T2M", "every scene (its unconditional branch fills gaps)")?;
    let prep = prepare(scene, models, frames)?;
    let plan = plan(scene, models, &prep, frames)?;
    sample(scene, t2m, &plan, &prep, known, progress, cancel)
}

/// A trajectory crop: T2V's window of one path, in the path's canonical frame.
struct TrajCrop {
    a: usize,
    b: usize,
    cond: Vec<f32>,
    weight: Vec<f32>,
}

/// Which denoiser sees which window with which condition: fixed for the whole
/// sampling, so made once.
struct Plan<'a> {
    modalities: Modalities,
    /// T2M's body crops, then S2G's (assembled in this order).
    t2m_crops: Vec<Crop>,
    s2g_crops: Vec<Crop>,
    s2g: Option<&'a Checkpoint>,
    detail_crops: Vec<Crop>,
    s2d: Option<&'a Checkpoint>,
    traj_crops: Vec<TrajCrop>,
    /// T2V's view of `traj_crops`.
    t2v_crops: Vec<Crop>,
    t2v: Option<&'a Checkpoint>,
    resolved: Assignment,
}

/// The crops of every denoiser for this scene: per-part owners from the timeline,
/// cross-fades or DiffCollage at seams, long spans split into windows.
fn plan<'a>(scene: &Scene, models: &'a Models, prep: &Prepared, frames: usize) -> Result<Plan<'a>, MocoError> {
    let has_audio = scene
        .conditions
        .iter()
        .any(|c| matches!(c.kind, ConditionKind::Audio { .. }));
    let modalities = match scene.variant {
        Variant::TextOnly => Modalities::TextOnly,
        Variant::AudioOnly => Modalities::AudioOnly,
        _ => Modalities::All,
    };
    let ext = ((scene.transition_secs * FEATURE_FPS) / 2.0).round() as usize;
    let cond_of = |o: Owner, a: usize, b: usize| -> (CropCond, f32) {
        match o {
            Owner::Unconditional => (CropCond::None, 1.0),
            Owner::Condition(i) => {
                let c = &scene.conditions[i];
                match &c.kind {
                    ConditionKind::Text { .. } => {
                        (CropCond::Token(prep.text[&i].clone()), c.cfg.unwrap_or(scene.cfg.text))
                    }
                    ConditionKind::Audio { .. } => {
                        // Crops reach past the clip into seams; there the speech is silent
                        // (zero, the clip's mean features).
                        let (ca, cb) = frame_span(c.start_secs, c.end_secs, frames);
                        let f = &prep.audio[&i];
                        let mut seq = vec![0.0f32; (b - a) * AUDIO_FEATURE_DIM];
                        for g in a.max(ca)..b.min(cb) {
                            let (src, dst) = ((g - ca) * AUDIO_FEATURE_DIM, (g - a) * AUDIO_FEATURE_DIM);
                            seq[dst..dst + AUDIO_FEATURE_DIM].copy_from_slice(&f[src..src + AUDIO_FEATURE_DIM]);
                        }
                        (CropCond::Sequence(seq), c.cfg.unwrap_or(scene.cfg.audio))
                    }
                    ConditionKind::Trajectory { .. }
                    | ConditionKind::Waypoint { .. }
                    | ConditionKind::Pose { .. }
                    | ConditionKind::Effector { .. } => (CropCond::None, 1.0),
                }
            }
        }
    };
    // Body crops; Sequence-conditioned ones are S2G's.
    let mut body_crops: Vec<(bool, Crop)> = Vec::new();
    let text_asg = resolve(scene, Modalities::TextOnly);
    let audio_asg = resolve(scene, Modalities::AudioOnly);
    let text_active: Vec<bool> = text_asg.body.iter().map(|r| r[0] != Owner::Unconditional).collect();
    let audio_active: Vec<bool> = audio_asg.body.iter().map(|r| r[0] != Owner::Unconditional).collect();
    // (assignment, its weight where both modalities are active, the other's activity)
    let assignments: Vec<(Assignment, f32, &Vec<bool>)> = if scene.variant == Variant::WeightedAverage {
        vec![
            (text_asg.clone(), scene.gamma, &audio_active),
            (audio_asg.clone(), 1.0 - scene.gamma, &text_active),
        ]
    } else {
        vec![(resolve(scene, modalities), 1.0, &text_active)]
    };
    let single = assignments.len() == 1;
    for (asg, gamma, other_active) in &assignments {
        let tracks: Vec<Vec<Owner>> = (0..5).map(|p| asg.body.iter().map(|row| row[p]).collect()).collect();
        let factor = |o: Owner, f: usize| -> f32 {
            if single {
                1.0
            } else if text_active[f] && audio_active[f] {
                *gamma
            } else if o == Owner::Unconditional && other_active[f] {
                0.0
            } else {
                1.0
            }
        };
        for crop in build_crops(&tracks, &factor, ext, scene.transition, &cond_of) {
            body_crops.push((matches!(crop.cond, CropCond::Sequence(_)), crop));
        }
    }
    let s2g = if body_crops.iter().any(|(a, _)| *a) {
        Some(models.need(&models.s2g, "S2G", "speech conditions")?)
    } else {
        None
    };
    // Details crops (S2D): speech owners conditional, elsewhere unconditional.
    let resolved = resolve(scene, Modalities::All);
    let s2d = models.s2d()?;
    let detail_crops: Vec<Crop> = match s2d {
        Some(_) => build_crops(
            std::slice::from_ref(&resolved.details),
            &|_, _| 1.0,
            ext,
            Transition::Average,
            &|o, a, b| match o {
                Owner::Condition(i) => {
                    let (seq, _) = cond_of(o, a, b);
                    (seq, scene.conditions[i].cfg.unwrap_or(scene.cfg.details))
                }
                Owner::Unconditional => (CropCond::None, 1.0),
            },
        ),
        None => Vec::new(),
    };
    if has_audio && s2d.is_none() {
        tracing::warn!("no S2D model: hands and face stay at rest");
    }
    // Trajectory crops (T2V), one set per path.
    let t2v = if prep.paths.is_empty() {
        None
    } else {
        Some(models.need(&models.t2v, "T2V", "trajectory conditions")?)
    };
    let mut traj_crops: Vec<TrajCrop> = Vec::new();
    for (pa, pb, path) in &prep.paths {
        let wins = windows(*pa, *pb);
        for (k, &(a, b)) in wins.iter().enumerate() {
            let (canon, _, _) = canonical_path(&path[a - pa..b - pa]);
            traj_crops.push(TrajCrop {
                a,
                b,
                cond: canon
                    .iter()
                    .flat_map(|p| [p.x / TRAJECTORY_SCALE, p.y / TRAJECTORY_SCALE])
                    .collect(),
                weight: (a..b).map(|f| window_weight(&wins, k, f)).collect(),
            });
        }
    }
    let t2v_crops: Vec<Crop> = traj_crops
        .iter()
        .map(|c| Crop {
            a: c.a,
            b: c.b,
            cond: CropCond::Sequence(c.cond.clone()),
            cfg: scene.cfg.trajectory,
            weights: Vec::new(),
        })
        .collect();
    let (mut t2m_crops, mut s2g_crops) = (Vec::new(), Vec::new());
    for (speech, c) in body_crops {
        if speech {
            s2g_crops.push(c)
        } else {
            t2m_crops.push(c)
        }
    }
    Ok(Plan {
        modalities,
        t2m_crops,
        s2g_crops,
        s2g,
        detail_crops,
        s2d,
        traj_crops,
        t2v_crops,
        t2v,
        resolved,
    })
}

/// The step levels of the chosen sampler over the denoisers' training schedule.
fn schedule_of(scene: &Scene, training_steps: usize) -> Schedule {
    let full = Schedule::cosine(training_steps);
    match scene.sampler {
        Sampler::Full => full.respaced(scene.steps),
        Sampler::Dpmpp => full.respaced_for_solver(scene.steps),
    }
}

/// The denoising loop: at every level each denoiser predicts x̂0 for its crops, the
/// predictions are assembled per part, the trajectory and the world controls act on
/// the assembled x̂0, and the chosen sampler steps to the next level.
#[allow(clippy::too_many_arguments)]
fn sample(
    scene: &Scene,
    t2m: &Checkpoint,
    plan: &Plan,
    prep: &Prepared,
    known: Option<&Known>,
    progress: &mut dyn FnMut(usize, usize),
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    let frames = scene.frames();
    let s2d = plan.s2d;
    let skeleton = Skeleton::rest();
    let mut control = Control::new(scene, &prep.paths, &resolve(scene, plan.modalities));
    let mut rng = ChaCha8Rng::seed_from_u64(scene.seed);
    let sched = schedule_of(scene, t2m.model.config.diffusion_steps);
    let n_steps = sched.len();
    let mut b_t = randn(frames * BODY_DIM, &mut rng);
    let mut d_t = randn(frames * DETAIL_DIM, &mut rng);
    // In-painting: the kept take, normalised as the denoisers see it, and its own noise.
    let mut known_rng = ChaCha8Rng::seed_from_u64(scene.seed ^ 0x1a9a_17ed);
    let kept_norm = known.map(|k| {
        let mut b = k.body.clone();
        t2m.stats.normalize(&mut b);
        let mut d = k.details.clone();
        if let Some(s2d) = s2d {
            s2d.stats.normalize(&mut d);
        }
        (b, d)
    });
    if let (Some(k), Some((kb, kd))) = (known, &kept_norm) {
        control.placement = k.placement;
        let ab = sched.alphas_cumprod[n_steps - 1];
        impose_noisy(&mut b_t, kb, &k.body_weight, ab, &mut known_rng);
        impose_noisy(&mut d_t, kd, &k.details_weight, ab, &mut known_rng);
    }
    let body_dims: Vec<Vec<usize>> = BODY_PARTS.iter().map(|&p| body_part_dims(p)).collect();
    let all_details: Vec<Vec<usize>> = vec![(0..DETAIL_DIM).collect()];
    let mut clock = [0.0f64; 4];
    let mut b0 = vec![0.0f32; frames * BODY_DIM];
    let mut d0 = vec![0.0f32; frames * DETAIL_DIM];
    // The multistep solver's memory: the previous level's composed x̂0.
    let mut prev: Option<(Vec<f32>, Vec<f32>)> = None;
    let t2m_crops: Vec<&Crop> = plan.t2m_crops.iter().collect();
    let s2g_crops: Vec<&Crop> = plan.s2g_crops.iter().collect();
    let body_crops: Vec<&Crop> = t2m_crops.iter().chain(s2g_crops.iter()).copied().collect();
    let detail_crops: Vec<&Crop> = plan.detail_crops.iter().collect();
    for i in (0..n_steps).rev() {
        if cancel.load(Ordering::Relaxed) {
            return Err(MocoError::Cancelled);
        }
        let ts = sched.model_timesteps[i];
        let tick = std::time::Instant::now();
        let p_t2m = predict_crops(t2m, &t2m_crops, &b_t, BODY_DIM, ts)?;
        clock[0] += tick.elapsed().as_secs_f64();
        let tick = std::time::Instant::now();
        let p_s2g = match plan.s2g {
            Some(m) => predict_crops(m, &s2g_crops, &b_t, BODY_DIM, ts)?,
            None => Vec::new(),
        };
        clock[1] += tick.elapsed().as_secs_f64();
        let preds: Vec<&Vec<f32>> = p_t2m.iter().chain(p_s2g.iter()).collect();
        b0 = assemble(frames, BODY_DIM, &body_crops, &preds, &body_dims);
        // x̂0 is an estimate of clean motion, so it has no business jerking from frame to
        // frame; taking that off at every step keeps the next steps from treating a
        // mid-noise estimate's wobble as signal and building on it. Per-dimension
        // normalisation is affine, so filtering normalised features is the same. The
        // path's root velocities are smoothed before L-BFGS, which must have the last word
        // on them for the root to stay on the path.
        lowpass_zero_lag(&mut b0, BODY_DIM, 0..BODY_DIM, scene.smoothing_hz, FEATURE_FPS);
        let tick = std::time::Instant::now();
        steer_root(scene, plan, &b_t, &mut b0, ts, frames)?;
        // The whole take's root in the world (paths where drawn, waypoints, standing
        // still where nothing says move) and the pose keys, on this step's x̂0.
        control.apply_step(&mut b0, &t2m.stats, &skeleton);
        if let (Some(k), Some((kb, _))) = (known, &kept_norm) {
            k.impose_body(&mut b0, kb, &t2m.stats);
        }
        clock[2] += tick.elapsed().as_secs_f64();
        let tick = std::time::Instant::now();
        if let Some(s2d) = s2d {
            let p = predict_crops(s2d, &detail_crops, &d_t, DETAIL_DIM, ts)?;
            let prefs: Vec<&Vec<f32>> = p.iter().collect();
            d0 = assemble(frames, DETAIL_DIM, &detail_crops, &prefs, &all_details);
            if let (Some(k), Some((_, kd))) = (known, &kept_norm) {
                for ((x, kv), w) in d0.iter_mut().zip(kd).zip(&k.details_weight) {
                    *x = w * *x + (1.0 - w) * kv;
                }
            }
        }
        clock[3] += tick.elapsed().as_secs_f64();
        if s2d.is_some() {
            lowpass_zero_lag(
                &mut d0,
                DETAIL_DIM,
                detail_layout::FINGERS,
                scene.smoothing_hz,
                FEATURE_FPS,
            );
        }
        match scene.sampler {
            Sampler::Full => {
                b_t = ancestral_step(scene, &sched, &b0, &b_t, i, frames, BODY_DIM, &mut rng)?;
                d_t = ancestral_step(scene, &sched, &d0, &d_t, i, frames, DETAIL_DIM, &mut rng)?;
            }
            // The last level's x̂0 is the result: the solver's final jump to σ = 0.
            Sampler::Dpmpp if i > 0 => {
                // A distilled T2M is trained for first-order steps: no multistep memory.
                let (pb, pd) = match &prev {
                    Some((pb, pd)) if t2m.meta.distilled.is_none() => (Some(pb.as_slice()), Some(pd.as_slice())),
                    _ => (None, None),
                };
                b_t = sched.dpmpp_2m_step(&b_t, &b0, pb, i);
                d_t = sched.dpmpp_2m_step(&d_t, &d0, pd, i);
                prev = Some((b0.clone(), d0.clone()));
            }
            Sampler::Dpmpp => {}
        }
        if let (Some(k), Some((kb, kd)), true) = (known, &kept_norm, i > 0) {
            let ab = sched.alphas_cumprod[i - 1];
            impose_noisy(&mut b_t, kb, &k.body_weight, ab, &mut known_rng);
            impose_noisy(&mut d_t, kd, &k.details_weight, ab, &mut known_rng);
        }
        progress(n_steps - i, n_steps);
    }
    let mut g = finish(scene, t2m, s2d, b0, d0, &control, frames, plan.resolved.clone())?;
    g.timings = vec![
        ("t2m", clock[0]),
        ("s2g", clock[1]),
        ("t2v", clock[2]),
        ("s2d", clock[3]),
    ];
    Ok(g)
}

/// Trajectory crops: T2V's velocities (L-BFGS-guided) replace the root velocity dims
/// of x̂0 where a path is drawn.
fn steer_root(
    scene: &Scene,
    plan: &Plan,
    b_t: &[f32],
    b0: &mut [f32],
    ts: u32,
    frames: usize,
) -> Result<(), MocoError> {
    let Some(t2v) = plan.t2v else { return Ok(()) };
    let vel_x: Vec<f32> = (0..frames)
        .flat_map(|f| b_t[f * BODY_DIM + 1..f * BODY_DIM + 4].to_vec())
        .collect();
    let preds = predict_crops(t2v, &plan.t2v_crops.iter().collect::<Vec<_>>(), &vel_x, 3, ts)?;
    let mut num = vec![0.0f32; frames * 3];
    let mut den = vec![0.0f32; frames];
    for (c, p) in plan.traj_crops.iter().zip(preds) {
        let mut v = p.clone();
        t2v.stats.denormalize(&mut v);
        lowpass_zero_lag(&mut v, 3, 0..3, scene.smoothing_hz, FEATURE_FPS);
        t2v.stats.normalize(&mut v);
        for (k, f) in (c.a..c.b).enumerate() {
            for d in 0..3 {
                num[f * 3 + d] += c.weight[k] * v[k * 3 + d];
            }
            den[f] += c.weight[k];
        }
    }
    for f in 0..frames {
        if den[f] > 1e-6 {
            for d in 0..3 {
                b0[f * BODY_DIM + 1 + d] = num[f * 3 + d] / den[f];
            }
        }
    }
    Ok(())
}

/// The full sampler's step from level `i` by the scene's step rule (fresh noise from
/// `rng`).
#[allow(clippy::too_many_arguments)]
fn ancestral_step(
    scene: &Scene,
    sched: &Schedule,
    x0: &[f32],
    xt: &[f32],
    i: usize,
    frames: usize,
    dim: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<f32>, MocoError> {
    let dev = Device::Cpu;
    let x0t = Tensor::from_vec(x0.to_vec(), (frames, dim), &dev)?;
    let noise = Tensor::from_vec(randn(frames * dim, rng), (frames, dim), &dev)?;
    let next = match scene.step_rule {
        StepRule::Ddpm => sched.ddpm_step(&x0t, &Tensor::from_vec(xt.to_vec(), (frames, dim), &dev)?, i, &noise)?,
        StepRule::Renoise => sched.renoise_step(&x0t, i, &noise)?,
    };
    Ok(next.flatten_all()?.to_vec1::<f32>()?)
}

/// Denormalises x̂0 and decodes it into a placed motion.
#[allow(clippy::too_many_arguments)]
fn finish(
    scene: &Scene,
    t2m: &Checkpoint,
    s2d: Option<&Checkpoint>,
    mut body: Vec<f32>,
    mut details: Vec<f32>,
    control: &Control,
    frames: usize,
    assignment: Assignment,
) -> Result<Generated, MocoError> {
    t2m.stats.denormalize(&mut body);
    let mut motion = decode_body(&body, FEATURE_FPS, control.placement);
    // Planted feet, keys and targets act on the skeleton's rotations; the features are
    // re-read from the result (with or without them) so metrics see what is exported.
    let skeleton = Skeleton::rest();
    if control.edits_result() {
        let cleanup = control.finish(&mut motion, &skeleton, &|i| scene.conditions[i].label(i))?;
        if let Some(r) = cleanup {
            tracing::debug!(
                "feet planted on {:?} frames, pelvis lowered ≤ {:.3} m",
                r.planted_frames,
                r.max_pelvis_drop_m
            );
        }
    }
    body = encode_body_on_ground(&motion, &skeleton, Some(0.0)).0;
    match s2d {
        Some(s2d) => {
            s2d.stats.denormalize(&mut details);
            apply_details(&mut motion, &details);
        }
        None => details.clear(),
    }
    debug_assert_eq!(motion.frame_count(), frames);
    Ok(Generated {
        timings: Vec::new(),
        motion,
        assignment,
        body,
        details,
    })
}

/// The combine-only-at-the-last-step baseline: text-only and audio-only sampled apart,
/// their final x̂0 combined per part by the MOCO masks.
fn combine_last(
    scene: &Scene,
    models: &Models,
    progress: &mut dyn FnMut(usize, usize),
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    let mut s = scene.clone();
    let total = 2 * scene.steps;
    s.variant = Variant::TextOnly;
    let text = generate(&s, models, &mut |k, _| progress(k, total), cancel)?;
    s.variant = Variant::AudioOnly;
    let audio = generate(&s, models, &mut |k, _| progress(scene.steps + k, total), cancel)?;
    let asg = resolve(scene, Modalities::All);
    let frames = scene.frames();
    let mut body = text.body.clone();
    for f in 0..frames {
        for (p, part) in BODY_PARTS.iter().enumerate() {
            let from_audio = matches!(asg.body[f][p], Owner::Condition(i) if matches!(scene.conditions[i].kind, ConditionKind::Audio { .. }));
            if from_audio {
                for d in body_part_dims(*part) {
                    body[f * BODY_DIM + d] = audio.body[f * BODY_DIM + d];
                }
            }
        }
    }
    let t2m = models.need(&models.t2m, "T2M", "every scene")?;
    let mut normed = body.clone();
    t2m.stats.normalize(&mut normed);
    let prep = prepare(scene, models, frames)?;
    let mut details = audio.details.clone();
    let s2d = models.s2d()?;
    if let Some(s2d) = s2d {
        s2d.stats.normalize(&mut details);
    }
    // The parts sampled apart were each finished already; only the placement is needed.
    let control = Control::new(scene, &prep.paths, &asg).placement_only();
    finish(scene, t2m, s2d, normed, details, &control, frames, asg)
}

/// Root path of a generated motion, for trajectory metrics.
pub fn root_path(body: &[f32]) -> Vec<[f64; 2]> {
    let v: Vec<[f64; 3]> = body
        .chunks_exact(BODY_DIM)
        .map(|f| [f[1] as f64, f[2] as f64, f[3] as f64])
        .collect();
    integrate(&v)
}
