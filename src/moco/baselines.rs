//! The baselines MOCO is compared with that are not one pass of the sampler (the
//! weighted average is a crop weighting, in [`super::prepare`]): combine-last; and
//! [`generate_known`], where a scene's variant picks its passes of the step loop.

use std::sync::atomic::AtomicBool;

use super::control::Control;
use super::models::Models;
use super::prepare::prepare;
use super::scene::{ConditionKind, Scene, Variant};
use super::step_loop::{finish, sample_scene, Generated, Known, Observer, Offset};
use super::timeline::{resolve, Modalities, Owner, BODY_PARTS};
use super::MocoError;
use crate::motion::features::{body_part_dims, BODY_DIM};

/// [`super::sampler::generate`] with part of the take known (in-painting), or nothing
/// known: the scene checked, then one pass of the step loop, or combine-last's two.
pub(super) fn generate_known(
    scene: &Scene,
    models: &Models,
    known: Option<&Known>,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    scene.validate().map_err(MocoError::Scene)?;
    models.check_speech_model(scene)?;
    if scene.variant == Variant::CombineLast {
        if known.is_some() {
            return Err(MocoError::Scene(
                "variant combine-last cannot regenerate a region: use moco (the default)".into(),
            ));
        }
        return combine_last(scene, models, observer, cancel);
    }
    sample_scene(scene, models, known, observer, cancel)
}

/// The combine-only-at-the-last-step baseline: text-only and audio-only sampled apart,
/// their final x̂0 combined per part by the MOCO masks.
fn combine_last(
    scene: &Scene,
    models: &Models,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Generated, MocoError> {
    let mut s = scene.clone();
    let total = 2 * scene.steps;
    s.variant = Variant::TextOnly;
    let mut first = Offset {
        inner: observer,
        offset: 0,
        total,
        previews: true,
    };
    // `s` is not looped (a loop's passes come here unlooped): this is what
    // `generate_observed` runs for it, without calling back up to it.
    let text = generate_known(&s, models, None, &mut first, cancel)?;
    s.variant = Variant::AudioOnly;
    let mut second = Offset {
        inner: observer,
        offset: scene.steps,
        total,
        previews: true,
    };
    let audio = generate_known(&s, models, None, &mut second, cancel)?;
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
    let s2d = models.s2d(scene.sampler, scene.steps)?;
    if let Some(s2d) = s2d {
        s2d.stats.normalize(&mut details);
    }
    // The parts sampled apart were each finished already; only the placement is needed.
    let control = Control::new(scene, &prep.paths, &asg).placement_only();
    finish(scene, t2m, s2d, normed, details, &control, frames, asg)
}
