//! Finish: what happens to the step loop's last x̂0, as an ordered list of post-stages
//! ([`finish`]): **decode** (denormalise, integrate the root into a placed motion),
//! **feet** (planted where they touch the floor), **keys** and **targets** (pose keys
//! and effector targets hit exactly), **features** (the body features re-read from the
//! result, so metrics see what is exported) and **details** (S2D's hands and face laid
//! on). Each is a function of the data it names; none runs a denoiser.

use super::control::Control;
use super::library::Drawn;
use super::scene::Scene;
use super::timeline::Assignment;
use super::MocoError;
use crate::body::Skeleton;
use crate::model::checkpoint::Checkpoint;
use crate::motion::features::{apply_details, decode_body, encode_body_on_ground, FEATURE_FPS};
use crate::motion::Motion;

/// The result of sampling.
pub struct Generated {
    /// Seconds spent in each denoiser's forward passes (`t2m`, `s2g` and `s2d` with the
    /// assembly of their crops; `t2v` with the trajectory crops' own), then in the work
    /// around them: `root` (the whole take's root solve and world controls, every step),
    /// `encode` (prompts embedded, speech features), `retrieval` (the library's
    /// captures drawn), `prepare` (crops planned, each denoiser's condition projected
    /// once), `between` (low-pass and solver steps), `cleanup` (planted feet, keys and
    /// targets on the result) and `finish` (decoding and re-encoding the result).
    pub timings: Vec<(&'static str, f64)>,
    pub motion: Motion,
    pub assignment: Assignment,
    /// Denormalised body features, `frames × 205`.
    pub body: Vec<f32>,
    /// Denormalised details, `frames × 286` (empty without S2D).
    pub details: Vec<f32>,
    /// The captured excerpts text conditions drew on ([`super::library`]).
    pub references: Vec<Drawn>,
}

/// The post-stages in order, on x̂0 (`body` and `details` normalised as the denoisers
/// see them): the take, its features and the seconds the clean-up took (`cleanup`).
#[allow(clippy::too_many_arguments)]
pub(super) fn finish(
    scene: &Scene,
    t2m: &Checkpoint,
    s2d: Option<&Checkpoint>,
    body: Vec<f32>,
    details: Vec<f32>,
    control: &Control,
    frames: usize,
    assignment: Assignment,
) -> Result<Generated, MocoError> {
    let skeleton = Skeleton::rest();
    let mut motion = decode(t2m, body, control);
    // Feet, keys and targets act on the skeleton's rotations, so after decoding.
    let cleanup_started = std::time::Instant::now();
    if control.edits_result() {
        plant_feet(control, &mut motion, &skeleton);
        let label = |i: usize| scene.conditions[i].label(i);
        control.hit_keys(&mut motion, &skeleton, &label)?;
        control.hit_targets(&mut motion, &skeleton, &label)?;
    }
    let cleanup_secs = cleanup_started.elapsed().as_secs_f64();
    let body = features(&motion, &skeleton);
    let details = lay_details(s2d, details, &mut motion);
    debug_assert_eq!(motion.frame_count(), frames);
    Ok(Generated {
        timings: vec![("cleanup", cleanup_secs)],
        motion,
        assignment,
        body,
        details,
        references: Vec::new(),
    })
}

/// Decode: x̂0's body denormalised and integrated into a motion placed where the
/// constraints put frame 0.
fn decode(t2m: &Checkpoint, mut body: Vec<f32>, control: &Control) -> Motion {
    t2m.stats.denormalize(&mut body);
    decode_body(&body, FEATURE_FPS, control.placement)
}

/// Feet: planted where they touch the floor (when the scene asks for it).
fn plant_feet(control: &Control, motion: &mut Motion, skeleton: &Skeleton) {
    if let Some(r) = control.plant_feet(motion, skeleton) {
        tracing::debug!(
            "feet planted on {:?} frames, pelvis lowered ≤ {:.3} m",
            r.planted_frames,
            r.max_pelvis_drop_m
        );
    }
}

/// Features: the body features re-read from the finished motion (with or without the
/// clean-up), so metrics see what is exported.
fn features(motion: &Motion, skeleton: &Skeleton) -> Vec<f32> {
    encode_body_on_ground(motion, skeleton, Some(0.0)).0
}

/// Details: S2D's hands and face (normalised `details`) denormalised and laid on the
/// motion; none without S2D.
fn lay_details(s2d: Option<&Checkpoint>, mut details: Vec<f32>, motion: &mut Motion) -> Vec<f32> {
    match s2d {
        Some(s2d) => {
            s2d.stats.denormalize(&mut details);
            apply_details(motion, &details);
        }
        None => details.clear(),
    }
    details
}
