//! Plan: everything a pass of the step loop needs that is fixed for the whole pass,
//! made once from the scene and its encoded [`Conditions`] without running a model:
//! the resolved part owners, which denoiser sees which window with which condition
//! (the crops, long spans split into windows, cross-fades or DiffCollage at seams), the
//! constraints ([`Control`]: paths, waypoints, keys, targets, where frame 0 stands)
//! and the noise schedule. The checkpoints it names are picked, not run.

use super::control::Control;
use super::crops::{build_crops, window_weight, windows, Crop, CropCond};
use super::models::Models;
use super::prepare::Conditions;
use super::scene::{ConditionKind, Sampler, Scene, Transition, Variant};
use super::timeline::{frame_span, resolve, Assignment, Modalities, Owner};
use super::trajectory::canonical_path;
use super::MocoError;
use crate::encode::AUDIO_FEATURE_DIM;
use crate::model::checkpoint::{Checkpoint, TRAJECTORY_SCALE};
use crate::model::diffusion::Schedule;
use crate::motion::features::{Placement, FEATURE_FPS};

/// The scene as sampled: with the walks and stances its clips imply.
pub(super) fn as_sampled(scene: &Scene, models: &Models) -> Scene {
    let s2g_parts = models
        .s2g_for(scene.sampler, scene.steps)
        .get()
        .and_then(|c| c.meta.body_parts.clone());
    super::control::with_implied_stance(&super::control::with_implied_walks(scene), s2g_parts.as_deref())
}

/// The T2M the scene's sampler runs.
pub(super) fn t2m_of<'m>(scene: &Scene, models: &'m Models) -> Result<&'m Checkpoint, MocoError> {
    models.need(
        models.t2m_for(scene.sampler, scene.steps),
        "T2M",
        "every scene (its unconditional branch fills gaps)",
    )
}

/// A trajectory crop: T2V's window of one path, in the path's canonical frame.
pub(super) struct TrajCrop {
    pub(super) a: usize,
    pub(super) b: usize,
    pub(super) cond: Vec<f32>,
    pub(super) weight: Vec<f32>,
}

/// A pass planned: fixed for the whole sampling, so made once.
pub(super) struct Plan<'a> {
    /// The T2M the scene's sampler runs (its unconditional branch fills the gaps).
    pub(super) t2m: &'a Checkpoint,
    /// T2M's body crops, then S2G's (assembled in this order).
    pub(super) t2m_crops: Vec<Crop>,
    pub(super) s2g_crops: Vec<Crop>,
    pub(super) s2g: Option<&'a Checkpoint>,
    pub(super) detail_crops: Vec<Crop>,
    pub(super) s2d: Option<&'a Checkpoint>,
    pub(super) traj_crops: Vec<TrajCrop>,
    /// T2V's view of `traj_crops`.
    pub(super) t2v_crops: Vec<Crop>,
    pub(super) t2v: Option<&'a Checkpoint>,
    pub(super) resolved: Assignment,
    /// The constraints, placed (where a kept take stands, when in-painting).
    pub(super) control: Control,
    /// The step levels of the scene's sampler.
    pub(super) schedule: Schedule,
}

/// The pass of `scene` (as sampled, [`as_sampled`]): the crops of every denoiser
/// (per-part owners from the timeline, cross-fades or DiffCollage at seams, long spans
/// split into windows), the constraints, placed at `kept_placement` when part of the
/// take is kept, and the schedule.
pub(super) fn plan<'a>(
    scene: &Scene,
    models: &'a Models,
    prep: &Conditions,
    frames: usize,
    kept_placement: Option<Placement>,
) -> Result<Plan<'a>, MocoError> {
    let t2m = t2m_of(scene, models)?;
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
    let cond_of = |o: Owner, a: usize, b: usize| crop_cond(scene, prep, frames, o, a, b);
    let body_crops = body_crops(scene, modalities, ext, &cond_of);
    let s2g = if body_crops.iter().any(|(a, _)| *a) {
        Some(models.need(models.s2g_for(scene.sampler, scene.steps), "S2G", "speech conditions")?)
    } else {
        None
    };
    let resolved = resolve(scene, Modalities::All);
    let s2d = models.s2d(scene.sampler, scene.steps)?;
    let detail_crops: Vec<Crop> = match s2d {
        Some(_) => detail_crops(scene, &resolved, ext, &cond_of),
        None => Vec::new(),
    };
    if has_audio && s2d.is_none() {
        tracing::warn!("no S2D model: hands and face stay at rest");
    }
    let t2v = if prep.paths.is_empty() {
        None
    } else {
        Some(models.need(&models.t2v, "T2V", "trajectory conditions")?)
    };
    let (traj_crops, t2v_crops) = trajectory_crops(scene, prep);
    let (mut t2m_crops, mut s2g_crops) = (Vec::new(), Vec::new());
    for (speech, c) in body_crops {
        if speech {
            s2g_crops.push(c)
        } else {
            t2m_crops.push(c)
        }
    }
    let mut control = Control::new(scene, &prep.paths, &resolve(scene, modalities));
    if let Some(p) = kept_placement {
        control.placement = p;
    }
    Ok(Plan {
        t2m,
        t2m_crops,
        s2g_crops,
        s2g,
        detail_crops,
        s2d,
        traj_crops,
        t2v_crops,
        t2v,
        resolved,
        control,
        schedule: schedule_of(scene, t2m.model.config.diffusion_steps),
    })
}

/// What the crop of owner `o` over `[a, b)` conditions on, and its guidance scale.
fn crop_cond(scene: &Scene, prep: &Conditions, frames: usize, o: Owner, a: usize, b: usize) -> (CropCond, f32) {
    match o {
        Owner::Unconditional => (CropCond::None, 1.0),
        Owner::Condition(i) => {
            let c = &scene.conditions[i];
            match &c.kind {
                ConditionKind::Text { .. } => (CropCond::Token(prep.text[&i].clone()), c.cfg.unwrap_or(scene.cfg.text)),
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
}

/// Body crops, each marked whether it is S2G's (Sequence-conditioned); the weighted
/// average baseline lays both modalities' crops over each other, weighted by γ.
fn body_crops(
    scene: &Scene,
    modalities: Modalities,
    ext: usize,
    cond_of: &dyn Fn(Owner, usize, usize) -> (CropCond, f32),
) -> Vec<(bool, Crop)> {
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
        for crop in build_crops(&tracks, &factor, ext, scene.transition, cond_of) {
            body_crops.push((matches!(crop.cond, CropCond::Sequence(_)), crop));
        }
    }
    body_crops
}

/// Details crops (S2D): speech owners conditional, elsewhere unconditional.
fn detail_crops(
    scene: &Scene,
    resolved: &Assignment,
    ext: usize,
    cond_of: &dyn Fn(Owner, usize, usize) -> (CropCond, f32),
) -> Vec<Crop> {
    build_crops(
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
    )
}

/// Trajectory crops (T2V), one set of windows per path, and T2V's view of them.
fn trajectory_crops(scene: &Scene, prep: &Conditions) -> (Vec<TrajCrop>, Vec<Crop>) {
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
    (traj_crops, t2v_crops)
}

/// The step levels of the chosen sampler over the denoisers' training schedule.
fn schedule_of(scene: &Scene, training_steps: usize) -> Schedule {
    let full = Schedule::cosine(training_steps);
    match scene.sampler {
        Sampler::Full => full.respaced(scene.steps),
        Sampler::Dpmpp => full.respaced_for_solver(scene.steps),
    }
}
