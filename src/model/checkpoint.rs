//! Checkpoints: a folder with `config.json` (model kind and sizes, feature layout
//! version, what the condition is, training progress), `model.safetensors` (the EMA
//! weights used for sampling) and `stats.safetensors` (normalisation of the motion and
//! of the condition). Loading needs no training code and checks every tensor's shape.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use super::denoiser::{Config, Denoiser};
use super::ModelError;
use crate::motion::features::FEATURE_LAYOUT_VERSION;
use crate::motion::stats::FeatureStats;

/// Trajectories are divided by this many metres before entering T2V: an input scaling
/// the shipped T2V checkpoints were trained with, so training and sampling share it.
pub const TRAJECTORY_SCALE: f32 = 2.0;

/// What `config.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub model: Config,
    pub feature_layout_version: u32,
    /// What the condition vectors are, e.g. "all-MiniLM-L6-v2 text embedding".
    pub condition: String,
    /// Normalisation file, relative to the checkpoint folder.
    pub stats: String,
    pub trained_steps: usize,
    pub trained_minutes: f64,
    pub train_loss: Option<f64>,
    pub val_loss: Option<f64>,
    /// Data the weights were trained on, and its licence.
    pub data: String,
    /// Set for a few-step student distilled from a teacher (`moco train --distill`):
    /// which teacher, for which sampler and steps, with which guidance folded in.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distilled: Option<DistillCard>,
    /// The body parts its training data drove, when not all of them (a speech model
    /// trained on upper-body captures: spine and arms). Scenes give the others to
    /// another model ([`crate::moco::control::with_implied_stance`]). Absent: all.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body_parts: Option<Vec<crate::body::BodyPart>>,
}

/// The model card of a distilled checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DistillCard {
    /// The teacher's checkpoint folder, as given.
    pub teacher: String,
    pub teacher_trained_steps: usize,
    /// How it was distilled, in words.
    pub method: String,
    /// The sampler it is distilled for (`dpmpp`, run first-order: see `sampler_steps`).
    pub sampler: String,
    /// Model evaluations of the student's sampler.
    pub sampler_steps: usize,
    /// Teacher evaluations the student replaces (its DPM-Solver++(2M) steps).
    pub teacher_steps: usize,
    /// The classifier-free guidance weight folded into the student's conditional
    /// prediction: one row per crop, no unconditional row; `None` if not folded.
    pub guidance_folded: Option<f32>,
}

/// Writes tensors to a temporary file and renames it into place.
pub(crate) fn save_tensors(
    tensors: &std::collections::HashMap<String, candle_core::Tensor>,
    path: &Path,
) -> Result<(), ModelError> {
    crate::fsio::write_atomic_via(path, |tmp| {
        candle_core::safetensors::save(tensors, tmp).map_err(|e| e.to_string())
    })
    .map_err(|e| ModelError::file(path, e.message))
}

impl CheckpointMeta {
    /// Metadata of a model not trained yet.
    pub fn new(model: Config, condition: impl Into<String>, data: impl Into<String>) -> CheckpointMeta {
        CheckpointMeta {
            model,
            feature_layout_version: FEATURE_LAYOUT_VERSION,
            condition: condition.into(),
            stats: "stats.safetensors".into(),
            trained_steps: 0,
            trained_minutes: 0.0,
            train_loss: None,
            val_loss: None,
            data: data.into(),
            distilled: None,
            body_parts: None,
        }
    }
}

/// A loaded denoiser with its normalisation.
pub struct Checkpoint {
    pub dir: PathBuf,
    pub meta: CheckpointMeta,
    pub model: Denoiser,
    /// Of the motion features the model denoises.
    pub stats: FeatureStats,
    /// Of the condition features (identity for text).
    pub cond_stats: FeatureStats,
}

/// A model slot as loaded: the checkpoint, or why there is none, kept until a scene
/// that needs the model can say so (a load error logged and dropped is never seen).
pub enum Slot {
    /// Boxed: a checkpoint is large beside the other variants.
    Loaded(Box<Checkpoint>),
    /// No `config.json` in this folder: never installed or trained.
    Absent(PathBuf),
    /// There but unusable (truncated, wrong shapes, another feature layout, another
    /// normalisation): the file and the reason.
    Broken(ModelError),
}

impl Slot {
    /// Loads `dir`; a folder without `config.json` is absent, any other failure broken.
    pub fn load(dir: &Path, device: &Device) -> Slot {
        if !dir.join("config.json").exists() {
            // A folder that is there without its model card is damage, not absence: a
            // missing `t2m_fast/config.json` fell back to the teacher without a word.
            return match std::fs::read_dir(dir) {
                Err(_) => Slot::Absent(dir.to_path_buf()),
                Ok(entries) => {
                    let what = match entries.count() {
                        0 => "is empty",
                        _ => "has no config.json",
                    };
                    Slot::Broken(ModelError::file(
                        dir,
                        format!("{what}: the model folder is damaged; restore it (`git checkout -- {}`) or remove the folder", dir.display()),
                    ))
                }
            };
        }
        match Checkpoint::load(dir, device) {
            Ok(c) => Slot::Loaded(Box::new(c)),
            Err(e) => Slot::Broken(e),
        }
    }

    /// The checkpoint, when loaded.
    pub fn get(&self) -> Option<&Checkpoint> {
        match self {
            Slot::Loaded(c) => Some(c.as_ref()),
            _ => None,
        }
    }

    /// Why a present checkpoint could not be used.
    pub fn broken(&self) -> Option<&ModelError> {
        match self {
            Slot::Broken(e) => Some(e),
            _ => None,
        }
    }
}

/// Writes a checkpoint folder: `config.json`, `model.safetensors` (`weights`) and
/// `stats.safetensors`; files are written to temporaries and renamed, so a crash never
/// leaves a half-written checkpoint.
pub fn save_checkpoint(
    dir: &Path,
    meta: &CheckpointMeta,
    weights: &std::collections::HashMap<String, candle_core::Tensor>,
    stats: &FeatureStats,
    cond_stats: &FeatureStats,
) -> Result<(), ModelError> {
    std::fs::create_dir_all(dir).map_err(|e| ModelError::file(dir, e.to_string()))?;
    save_tensors(weights, &dir.join("model.safetensors"))?;
    FeatureStats::save_many(&[("", stats), ("cond_", cond_stats)], &dir.join(&meta.stats))?;
    let cfg_path = dir.join("config.json");
    let json = serde_json::to_string_pretty(meta).map_err(|e| ModelError::file(&cfg_path, e.to_string()))?;
    crate::fsio::write_atomic(&cfg_path, json.as_bytes()).map_err(|e| ModelError::file(&cfg_path, e.message))
}

/// Copies the checkpoint in `src` to `dst` for shipping: its weights stored as f16 (half
/// the bytes; [`Checkpoint::load`] reads them back as f32), its config, normalisation
/// and loss curve; no optimiser state, so it is not resumed from. The config is checked
/// by loading `src` first. Returns the weights' bytes before and after.
pub fn pack_half(src: &Path, dst: &Path) -> Result<(u64, u64), ModelError> {
    let ck = Checkpoint::load(src, &Device::Cpu)?;
    let weights = src.join("model.safetensors");
    let tensors = candle_core::safetensors::load(&weights, &Device::Cpu)
        .map_err(|e| ModelError::file(&weights, format!("not a safetensors file: {e}")))?;
    let half = tensors
        .into_iter()
        .map(|(name, t)| Ok((name, t.to_dtype(DType::F16)?)))
        .collect::<Result<std::collections::HashMap<_, _>, candle_core::Error>>()?;
    std::fs::create_dir_all(dst).map_err(|e| ModelError::file(dst, e.to_string()))?;
    let out = dst.join("model.safetensors");
    save_tensors(&half, &out)?;
    let mut copied = vec!["config.json".to_string(), ck.meta.stats.clone()];
    copied.extend(
        ["loss.csv", "loss.png", "phrases.json", "train_state.json"]
            .into_iter()
            .map(String::from)
            .filter(|f| src.join(f).exists()),
    );
    for f in copied {
        let bytes = std::fs::read(src.join(&f)).map_err(|e| ModelError::file(&src.join(&f), e.to_string()))?;
        crate::fsio::write_atomic(&dst.join(&f), &bytes).map_err(|e| ModelError::file(&dst.join(&f), e.message))?;
    }
    let size = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    Ok((size(&weights), size(&out)))
}

impl Checkpoint {
    /// Loads `dir` (config.json, model.safetensors, stats.safetensors).
    pub fn load(dir: &Path, device: &Device) -> Result<Checkpoint, ModelError> {
        let cfg_path = dir.join("config.json");
        let text =
            crate::fsio::read_text_limited(&cfg_path, 16 << 20).map_err(|e| ModelError::file(&cfg_path, e.message))?;
        let meta: CheckpointMeta =
            serde_json::from_str(&text).map_err(|e| ModelError::file(&cfg_path, format!("invalid: {e}")))?;
        if meta.feature_layout_version != FEATURE_LAYOUT_VERSION {
            return Err(ModelError::file(
                &cfg_path,
                format!(
                    "feature layout version {} but this build uses {FEATURE_LAYOUT_VERSION}: retrain or use a matching build",
                    meta.feature_layout_version
                ),
            ));
        }
        let weights = dir.join("model.safetensors");
        if !weights.exists() {
            return Err(ModelError::file(&weights, "missing"));
        }
        // Memory-mapping a pipe or a device fails late and obscurely; say what it is.
        if let Err(e) = crate::fsio::open_regular(&weights) {
            return Err(ModelError::file(&weights, e.message));
        }
        // SAFETY: read-only memory map of a file we do not modify while it is mapped.
        let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&weights], DType::F32, device) }
            .map_err(|e| ModelError::file(&weights, format!("not a safetensors file: {e}")))?;
        let model = Denoiser::new(meta.model.clone(), vb).map_err(|e| ModelError::file(&weights, e.to_string()))?;
        let stats_path = dir.join(&meta.stats);
        let stats = FeatureStats::load(&stats_path, "", meta.model.input_dim)?;
        let cond_stats = FeatureStats::load(&stats_path, "cond_", meta.model.cond_dim)?;
        Ok(Checkpoint {
            dir: dir.to_path_buf(),
            meta,
            model,
            stats,
            cond_stats,
        })
    }
}
