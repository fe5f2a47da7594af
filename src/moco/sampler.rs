//! Generation's pipeline and its one entry point, [`run`] (behind [`generate`],
//! [`generate_observed`], [`generate_inpainted`] and [`generate_inpainted_observed`],
//! which the CLI, the editor's worker, the eval and the bench call). It reads top to
//! bottom, each stage a value the next one consumes:
//!
//! 1. **Scene**: the format checked ([`Scene::validate`]).
//! 2. **Route**: the passes the scene needs, from the scene alone (`Route`): one pass,
//!    combine-last's two, a region's window, or a loop's take and then its bridge.
//! 3. Per pass (`pass`): **Conditions** (each condition encoded,
//!    `prepare::prepare`) → **Plan** (part owners, crops, constraints, schedule; pure
//!    data, `plan::plan`) → **Retrieval** (the captures text draws on,
//!    `retrieval::Pull`) → the **step loop** (x̂0 per step, `step_loop::sample`;
//!    in-painting is its `Known` option, a student checkpoint the plan's choice) →
//!    **Finish** (decode, feet, keys, targets, features, details, `finish::finish`).
//! 4. **Post-stages of the route**: combine-last's merge, a region blended back into
//!    the kept take, a loop's bridge joined over the wrap.
//!
//! No stage calls back into an earlier one. Also what a scene's passes cost
//! ([`forward_passes`]) and a take's root path.

use std::sync::atomic::AtomicBool;

use super::baselines::{combine_last, combine_last_passes};
use super::crops::{Crop, CropBatch};
pub use super::crops::{MAX_CROPS_PER_FORWARD, MAX_CROP_FRAMES};
use super::finish::finish;
pub use super::finish::Generated;
use super::inpaint::{loop_base, Inpaint, LoopBridge, Region};
pub use super::models::Models;
use super::plan::{as_sampled, plan};
use super::prepare::prepare;
use super::retrieval::Pull;
pub use super::retrieval::{RETRIEVAL_AT_END, RETRIEVAL_FULL_ABOVE};
use super::scene::{Scene, Variant};
use super::step_loop::{sample, Known, Offset, ProgressOnly};
pub use super::step_loop::{LastEstimate, Observer};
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
    run(scene, models, None, &mut ProgressOnly(progress), cancel)
}

/// [`generate`] with an [`Observer`] (progress and, if it wants them, previews); the
/// result is the same bytes as [`generate`]'s.
pub fn generate_observed(
    scene: &Scene,
    models: &Models,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    run(scene, models, None, observer, cancel)
}

/// Regenerates `inpaint.region_frames` (and `parts`) of the kept take under `scene`.
/// Frames outside the region are the kept take's, unchanged.
pub fn generate_inpainted(
    scene: &Scene,
    models: &Models,
    inpaint: &Inpaint,
    progress: &mut dyn FnMut(usize, usize),
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    run(scene, models, Some(inpaint), &mut ProgressOnly(progress), cancel)
}

/// [`generate_inpainted`] with an [`Observer`]: its previews are the whole kept take
/// with the window's x̂0 blended in; the result is the same bytes.
pub fn generate_inpainted_observed(
    scene: &Scene,
    models: &Models,
    inpaint: &Inpaint,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    run(scene, models, Some(inpaint), observer, cancel)
}

/// The passes a scene needs, decided from the scene (and the region asked for) alone.
enum Route<'a> {
    /// One pass of the step loop over the whole take (moco, text-only, audio-only,
    /// weighted average).
    OnePass,
    /// Text-only and audio-only passes, merged per part after both.
    CombineLast,
    /// A pass over a region's window of a kept take, blended back into it.
    Region(&'a Inpaint),
    /// A pass over the take, then its end regenerated across the wrap (a region pass).
    Loop,
}

/// The one pipeline (see the module's docs): Scene → Route → passes → post-stages.
pub fn run(
    scene: &Scene,
    models: &Models,
    region: Option<&Inpaint>,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    scene.validate().map_err(MocoError::Scene)?;
    let steps = scene.steps;
    match route(scene, region) {
        Route::OnePass => pass(scene, models, None, observer, cancel),
        Route::CombineLast => {
            let [text_scene, audio_scene] = combine_last_passes(scene);
            let mut first = Offset::new(observer, 0, 2 * steps);
            let text = pass(&text_scene, models, None, &mut first, cancel)?;
            let mut second = Offset::new(observer, steps, 2 * steps);
            let audio = pass(&audio_scene, models, None, &mut second, cancel)?;
            combine_last(scene, models, &text, &audio)
        }
        Route::Region(inpaint) => region_pass(scene, models, inpaint, observer, cancel),
        Route::Loop => {
            let base = loop_base(scene);
            let mut first = Offset::new(observer, 0, 2 * steps);
            let take = pass(&base, models, None, &mut first, cancel)?;
            let bridge = LoopBridge::plan(&base, &take)?;
            // The bridge pass's frames run past the take's end: the first pass's last
            // preview stays on show.
            let mut later = Offset::new(observer, steps, 2 * steps).without_previews();
            let bridged = region_pass(&bridge.scene, models, &bridge.region, &mut later, cancel)?;
            Ok(bridge.join(take, bridged))
        }
    }
}

fn route<'a>(scene: &Scene, region: Option<&'a Inpaint>) -> Route<'a> {
    match region {
        Some(inpaint) => Route::Region(inpaint),
        None if scene.looped => Route::Loop,
        None if scene.variant == Variant::CombineLast => Route::CombineLast,
        None => Route::OnePass,
    }
}

/// A region's pass: its window planned from the kept take, sampled with the take kept
/// around the region, and blended back into the take.
fn region_pass(
    scene: &Scene,
    models: &Models,
    inpaint: &Inpaint,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    scene.validate().map_err(MocoError::Scene)?;
    let region = Region::plan(scene, inpaint)?;
    region.scene.validate().map_err(MocoError::Scene)?;
    if region.scene.variant == Variant::CombineLast {
        return Err(MocoError::Scene(
            "variant combine-last cannot regenerate a region: use moco (the default)".into(),
        ));
    }
    let g = pass(
        &region.scene,
        models,
        Some(&region.known),
        &mut region.spliced(observer),
        cancel,
    )?;
    Ok(region.onto_kept(scene, g))
}

/// One pass over a checked scene of a one-pass variant: Conditions → Plan → step loop
/// → Finish, with part of the take known (in-painting) or nothing known.
fn pass(
    scene: &Scene,
    models: &Models,
    known: Option<&Known>,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    models.check_speech_model(scene)?;
    let scene = &as_sampled(scene, models);
    let frames = scene.frames();
    let tick = std::time::Instant::now();
    let conditions = prepare(scene, models, frames)?;
    let encode_secs = tick.elapsed().as_secs_f64();
    let tick = std::time::Instant::now();
    let plan = plan(scene, models, &conditions, frames, known.map(|k| k.placement))?;
    let t2m = plan.t2m;
    let plan_secs = tick.elapsed().as_secs_f64();
    let tick = std::time::Instant::now();
    // In-painting (a regenerated region, a loop's bridge) keeps the take around it,
    // which already holds the capture: the region is the denoisers' own, joined to it.
    let pull = match known {
        None => Pull::new(
            scene,
            models.library.as_ref(),
            &conditions,
            &plan.resolved,
            &t2m.stats,
            frames,
        ),
        Some(_) => None,
    };
    let retrieval_secs = tick.elapsed().as_secs_f64();
    let x0 = sample(scene, &plan, pull.as_ref(), known, observer, cancel)?;
    let finish_started = std::time::Instant::now();
    let mut g = finish(
        scene,
        t2m,
        plan.s2d,
        x0.body,
        x0.details,
        &plan.control,
        frames,
        plan.resolved.clone(),
    )?;
    g.references = pull.map(|p| p.drawn).unwrap_or_default();
    let cleanup_secs = g.timings.iter().find(|(k, _)| *k == "cleanup").map_or(0.0, |t| t.1);
    let mut timings = x0.timings;
    for (k, secs) in timings.iter_mut() {
        match *k {
            "encode" => *secs += encode_secs,
            "retrieval" => *secs += retrieval_secs,
            "prepare" => *secs += plan_secs,
            _ => {}
        }
    }
    timings.push(("cleanup", cleanup_secs));
    timings.push((
        "finish",
        (finish_started.elapsed().as_secs_f64() - cleanup_secs).max(0.0),
    ));
    g.timings = timings;
    Ok(g)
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
    let scene = &as_sampled(scene, models);
    let frames = scene.frames();
    let prep = prepare(scene, models, frames)?;
    let plan = plan(scene, models, &prep, frames, None)?;
    let t2m = plan.t2m;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_route_is_decided_by_the_scene_and_the_region_alone() {
        let mut s = Scene::new(4.0);
        assert!(matches!(route(&s, None), Route::OnePass));
        s.variant = Variant::CombineLast;
        assert!(matches!(route(&s, None), Route::CombineLast));
        s.variant = Variant::Moco;
        s.looped = true;
        assert!(matches!(route(&s, None), Route::Loop));
        let kept = crate::motion::Motion::rest(20.0, 80, &crate::body::Skeleton::rest());
        let inpaint = Inpaint::region_secs(kept, 1.0, 2.0, Vec::new()).unwrap();
        // A region of a looped scene is refused later, by the region's checks.
        assert!(matches!(route(&s, Some(&inpaint)), Route::Region(_)));
    }
}
