//! Generation's entry points: [`generate`] and [`generate_observed`] take a scene to
//! its take. A looped scene goes to [`super::inpaint::generate_loop`]; any other to
//! [`super::baselines::generate_known`], which runs the variant's passes of the step
//! loop ([`super::step_loop`]: every step's x̂0 assembled from all crops' denoisers, then
//! decoded). Also what a scene's passes cost ([`forward_passes`]) and a take's root path.

use std::sync::atomic::AtomicBool;

use super::baselines::generate_known;
use super::crops::{Crop, CropBatch};
pub use super::crops::{MAX_CROPS_PER_FORWARD, MAX_CROP_FRAMES};
pub use super::models::Models;
use super::prepare::{plan, prepare};
use super::scene::Scene;
use super::step_loop::{t2m_of, with_implied, ProgressOnly};
pub use super::step_loop::{Generated, LastEstimate, Observer, RETRIEVAL_AT_END, RETRIEVAL_FULL_ABOVE};
use super::trajectory::integrate;
use super::MocoError;
use crate::motion::features::{BODY_DIM, DETAIL_DIM};

/// Generates the scene's motion. `progress(step, total)` is called after every step;
/// setting `cancel` stops at the next step with [`MocoError::Cancelled`].
pub fn generate(
    scene: &Scene,
    models: &Models,
    progress: &mut dyn FnMut(usize, usize),
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    generate_observed(scene, models, &mut ProgressOnly(progress), cancel)
}

/// [`generate`] with an [`Observer`] (progress and, if it wants them, previews); the
/// result is the same bytes as [`generate`]'s.
pub fn generate_observed(
    scene: &Scene,
    models: &Models,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    if scene.looped {
        return super::inpaint::generate_loop(scene, models, observer, cancel);
    }
    generate_known(scene, models, None, observer, cancel)
}

/// How one denoiser's crops go through its forward passes at every step.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ForwardPasses {
    /// `t2m`, `s2g`, `s2d` or `t2v`.
    pub denoiser: &'static str,
    pub crops: usize,
    /// Rows over all passes (a guided crop has two).
    pub rows: usize,
    /// Forward passes per step.
    pub passes: usize,
    /// Most crops and rows one pass runs: bounded whatever the scene's length.
    pub max_crops_per_pass: usize,
    pub max_rows_per_pass: usize,
}

/// The forward passes each denoiser of `scene` runs per denoising step, as
/// [`generate`] plans them (conditions encoded, crops planned; nothing denoised).
pub fn forward_passes(scene: &Scene, models: &Models) -> Result<Vec<ForwardPasses>, MocoError> {
    scene.validate().map_err(MocoError::Scene)?;
    let scene = &with_implied(scene, models);
    let frames = scene.frames();
    let t2m = t2m_of(scene, models)?;
    let prep = prepare(scene, models, frames)?;
    let plan = plan(scene, models, &prep, frames)?;
    let jobs = [
        ("t2m", Some(t2m), &plan.t2m_crops, BODY_DIM),
        ("s2g", plan.s2g, &plan.s2g_crops, BODY_DIM),
        ("s2d", plan.s2d, &plan.detail_crops, DETAIL_DIM),
        ("t2v", plan.t2v, &plan.t2v_crops, 3),
    ];
    let mut out = Vec::new();
    for (denoiser, ck, crops, dim) in jobs {
        let Some(ck) = ck else { continue };
        let crops: Vec<&Crop> = crops.iter().collect();
        let batch = CropBatch::new(ck, &crops, dim)?;
        let shape = batch.shape();
        out.push(ForwardPasses {
            denoiser,
            crops: crops.len(),
            rows: shape.rows,
            passes: shape.passes,
            max_crops_per_pass: shape.max_crops_per_pass,
            max_rows_per_pass: shape.max_rows_per_pass,
        });
    }
    Ok(out)
}

/// Root path of a generated motion, for trajectory metrics.
pub fn root_path(body: &[f32]) -> Vec<[f64; 2]> {
    let v: Vec<[f64; 3]> = body
        .chunks_exact(BODY_DIM)
        .map(|f| [f[1] as f64, f[2] as f64, f[3] as f64])
        .collect();
    integrate(&v)
}
