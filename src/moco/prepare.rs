//! What a scene is sampled from, made once before the step loop: each condition's
//! inputs (text embeddings, speech features, resampled paths) and the plan of which
//! denoiser sees which window with which condition.

use std::collections::HashMap;
use std::path::PathBuf;

use glam::Vec2;

use super::crops::{build_crops, window_weight, windows, Crop, CropCond};
use super::models::Models;
use super::scene::{ConditionKind, Scene, Transition, Variant};
use super::timeline::{frame_span, resolve, Assignment, Modalities, Owner};
use super::trajectory::{canonical_path, resample_path};
use super::MocoError;
use crate::encode::audio::{analyze, load_audio, AudioClip};
use crate::encode::AUDIO_FEATURE_DIM;
use crate::model::checkpoint::{Checkpoint, TRAJECTORY_SCALE};
use crate::motion::features::FEATURE_FPS;

/// Per-condition inputs, encoded once for the whole pass.
pub(super) struct Conditions {
    pub(super) text: HashMap<usize, Vec<f32>>,
    /// Text conditions' prompts as the motion library matches them: the embeddings of
    /// their [`super::library::query_variants`] (only with a library and retrieval on).
    pub(super) retrieval: HashMap<usize, Vec<Vec<f32>>>,
    /// Audio features over each audio condition's span.
    pub(super) audio: HashMap<usize, Vec<f32>>,
    /// Trajectory conditions: frame span and the path resampled over it (world metres).
    pub(super) paths: Vec<(usize, usize, Vec<Vec2>)>,
}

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

/// Conditions: each condition's inputs encoded (prompts embedded, speech analysed,
/// paths resampled). The only stage before the step loop that runs models (the
/// encoders, not the denoisers).
pub(super) fn prepare(scene: &Scene, models: &Models, frames: usize) -> Result<Conditions, MocoError> {
    let mut p = Conditions {
        text: HashMap::new(),
        retrieval: HashMap::new(),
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
                if models.library.is_some() && scene.retrieval > 0.0 {
                    p.retrieval.insert(i, super::library::query_embeddings(enc, prompt)?);
                }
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

/// A trajectory crop: T2V's window of one path, in the path's canonical frame.
pub(super) struct TrajCrop {
    pub(super) a: usize,
    pub(super) b: usize,
    pub(super) cond: Vec<f32>,
    pub(super) weight: Vec<f32>,
}

/// Which denoiser sees which window with which condition: fixed for the whole
/// sampling, so made once.
pub(super) struct Plan<'a> {
    pub(super) modalities: Modalities,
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
}

/// The crops of every denoiser for this scene: per-part owners from the timeline,
/// cross-fades or DiffCollage at seams, long spans split into windows.
pub(super) fn plan<'a>(
    scene: &Scene,
    models: &'a Models,
    prep: &Conditions,
    frames: usize,
) -> Result<Plan<'a>, MocoError> {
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
