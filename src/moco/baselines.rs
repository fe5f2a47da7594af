//! The baselines MOCO is compared with that are not one pass of the sampler (the
//! weighted average is a crop weighting, in [`super::prepare`]): combine-last, as its
//! two passes' scenes ([`combine_last_passes`]) and the post-stage that combines their
//! takes ([`combine_last`]). The passes themselves are run by [`super::sampler`].

use super::control::Control;
use super::finish::{finish, Generated};
use super::models::Models;
use super::prepare::prepare;
use super::scene::{ConditionKind, Scene, Variant};
use super::timeline::{resolve, Modalities, Owner, BODY_PARTS};
use super::MocoError;
use crate::motion::features::{body_part_dims, BODY_DIM};

/// Combine-last's passes: the scene text-only, then audio-only.
pub(super) fn combine_last_passes(scene: &Scene) -> [Scene; 2] {
    let mut text = scene.clone();
    text.variant = Variant::TextOnly;
    let mut audio = scene.clone();
    audio.variant = Variant::AudioOnly;
    [text, audio]
}

/// The combine-only-at-the-last-step baseline: the text-only and audio-only takes'
/// final x̂0 combined per part by the MOCO masks, then placed.
pub(super) fn combine_last(
    scene: &Scene,
    models: &Models,
    text: &Generated,
    audio: &Generated,
) -> Result<Generated, MocoError> {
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
