//! A scene: conditions on a timeline and the sampler's settings, as JSON (schema
//! version 1, documented in README.md).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::MocoError;
use crate::body::BodyPart;

/// Current scene schema version.
pub const SCENE_VERSION: u32 = 1;

/// What a condition is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ConditionKind {
    /// A text prompt (T2M).
    Text { prompt: String },
    /// Speech audio (S2G for the body, S2D for hands and face); `offset_secs` is where
    /// in the file the clip starts.
    Audio {
        file: PathBuf,
        #[serde(default)]
        offset_secs: f32,
        #[serde(default = "one")]
        gain: f32,
    },
    /// A walk path on the floor, metres (T2V); resampled over the condition's span.
    Trajectory { points: Vec<[f32; 2]> },
}

fn one() -> f32 {
    1.0
}

/// One condition on the timeline.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneCondition {
    #[serde(flatten)]
    pub kind: ConditionKind,
    pub start_secs: f32,
    pub end_secs: f32,
    /// Parts it drives; empty = the defaults (all, or head + arms for speech that
    /// overlaps text and legs + spine for that text).
    #[serde(default)]
    pub parts: Vec<BodyPart>,
    /// Classifier-free guidance weight (default: the scene's for its kind).
    #[serde(default)]
    pub cfg: Option<f32>,
}

impl SceneCondition {
    /// A text prompt from `start_secs` to `end_secs`, default parts and guidance.
    pub fn text(prompt: &str, start_secs: f32, end_secs: f32) -> SceneCondition {
        SceneCondition {
            kind: ConditionKind::Text { prompt: prompt.into() },
            start_secs,
            end_secs,
            parts: vec![],
            cfg: None,
        }
    }

    /// Speech from `file` (starting `offset_secs` into it) over `start_secs..end_secs`.
    pub fn speech(file: &std::path::Path, offset_secs: f32, start_secs: f32, end_secs: f32) -> SceneCondition {
        SceneCondition {
            kind: ConditionKind::Audio {
                file: file.to_path_buf(),
                offset_secs,
                gain: 1.0,
            },
            start_secs,
            end_secs,
            parts: vec![],
            cfg: None,
        }
    }

    pub fn label(&self, index: usize) -> String {
        match &self.kind {
            ConditionKind::Text { prompt } => format!("condition {index} (text \"{prompt}\")"),
            ConditionKind::Audio { file, .. } => format!("condition {index} (audio {})", file.display()),
            ConditionKind::Trajectory { points } => {
                format!("condition {index} (trajectory of {} points)", points.len())
            }
        }
    }
}

/// How the denoisers are combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// Per-part composition at every step (the paper's method).
    #[default]
    Moco,
    /// Text conditions only; speech ignored for the body.
    TextOnly,
    /// Speech conditions only; text ignored.
    AudioOnly,
    /// Where text and speech overlap, x̂0 = γ·T2M + (1−γ)·S2G for the whole body (eq. 8).
    WeightedAverage,
    /// Text-only and audio-only sampled apart, combined per part at the last step.
    CombineLast,
}

/// How x_{t−1} is made from x̂0.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum StepRule {
    /// The DDPM posterior q(x_{t−1} | x_t, x̂0).
    #[default]
    Ddpm,
    /// MOCO's eq. 10: re-noise x̂0 to level t−1.
    Renoise,
}

/// How crops meet at seams.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Transition {
    /// DiffCollage: in an overlap, A + B − U with U the unconditional prediction.
    #[default]
    Diffcollage,
    /// Plain cross-fade of A and B.
    Average,
}

/// Guidance weights per kind of condition.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CfgWeights {
    pub text: f32,
    pub audio: f32,
    pub trajectory: f32,
    pub details: f32,
}

impl Default for CfgWeights {
    fn default() -> Self {
        CfgWeights {
            text: 2.5,
            audio: 2.5,
            trajectory: 2.5,
            details: 2.0,
        }
    }
}

/// A whole scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub version: u32,
    /// Length of the motion; at least the last condition's end.
    pub duration_secs: f32,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_steps")]
    pub steps: usize,
    #[serde(default)]
    pub variant: Variant,
    #[serde(default)]
    pub step_rule: StepRule,
    #[serde(default)]
    pub transition: Transition,
    #[serde(default = "default_overlap")]
    pub transition_secs: f32,
    /// γ of the weighted-average baseline.
    #[serde(default = "default_gamma")]
    pub gamma: f32,
    #[serde(default)]
    pub cfg: CfgWeights,
    /// L-BFGS trajectory guidance (eq. 12).
    #[serde(default = "yes")]
    pub trajectory_guidance: bool,
    /// Cut-off of the zero-lag low-pass (Butterworth, forwards and backwards) run over
    /// the body and finger features of x̂0 at every denoising step (the face is left as
    /// sampled: lips move faster); 0 leaves x̂0 as the denoisers made it. 6 Hz is the
    /// usual cut-off for cleaning captured body motion.
    #[serde(default = "default_smoothing_hz")]
    pub smoothing_hz: f32,
    pub conditions: Vec<SceneCondition>,
}

fn default_steps() -> usize {
    50
}
fn default_overlap() -> f32 {
    0.5
}
fn default_gamma() -> f32 {
    0.5
}
pub(crate) fn default_smoothing_hz() -> f32 {
    6.0
}
fn yes() -> bool {
    true
}

impl Scene {
    /// An empty scene of `duration_secs`.
    pub fn new(duration_secs: f32) -> Scene {
        Scene {
            version: SCENE_VERSION,
            duration_secs,
            seed: 0,
            steps: default_steps(),
            variant: Variant::Moco,
            step_rule: StepRule::Ddpm,
            transition: Transition::Diffcollage,
            transition_secs: default_overlap(),
            gamma: default_gamma(),
            cfg: CfgWeights::default(),
            trajectory_guidance: true,
            smoothing_hz: default_smoothing_hz(),
            conditions: Vec::new(),
        }
    }

    /// Reads and validates a scene file; audio paths are taken relative to it.
    pub fn load(path: &Path) -> Result<Scene, MocoError> {
        let text = std::fs::read_to_string(path).map_err(|e| MocoError::Scene(format!("{}: {e}", path.display())))?;
        let mut scene: Scene =
            serde_json::from_str(&text).map_err(|e| MocoError::Scene(format!("{}: {e}", path.display())))?;
        let base = path.parent().unwrap_or(Path::new("."));
        for c in &mut scene.conditions {
            if let ConditionKind::Audio { file, .. } = &mut c.kind {
                if file.is_relative() {
                    *file = base.join(&*file);
                }
            }
        }
        scene
            .validate()
            .map_err(|e| MocoError::Scene(format!("{}: {e}", path.display())))?;
        Ok(scene)
    }

    /// Checks every field; the message names the condition at fault.
    pub fn validate(&self) -> Result<(), String> {
        if self.version > SCENE_VERSION {
            return Err(format!(
                "scene version {} is newer than this build reads ({SCENE_VERSION}): update MOCO Studio",
                self.version
            ));
        }
        if !(self.duration_secs.is_finite() && self.duration_secs > 0.0 && self.duration_secs <= 3600.0) {
            return Err(format!(
                "duration_secs {} must be between 0 and 3600",
                self.duration_secs
            ));
        }
        if self.steps == 0 || self.steps > 1000 {
            return Err(format!("steps {} must be between 1 and 1000", self.steps));
        }
        let nyquist = 0.5 * crate::motion::features::FEATURE_FPS;
        if !(self.smoothing_hz.is_finite() && (self.smoothing_hz == 0.0 || (1.0..nyquist).contains(&self.smoothing_hz)))
        {
            return Err(format!(
                "smoothing_hz {} must be 0 (off) or between 1 and {nyquist} (half the {} fps feature rate)",
                self.smoothing_hz,
                crate::motion::features::FEATURE_FPS
            ));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma {} must be in [0, 1]", self.gamma));
        }
        for (i, c) in self.conditions.iter().enumerate() {
            let label = c.label(i);
            if !(c.start_secs.is_finite() && c.end_secs.is_finite()) {
                return Err(format!("{label}: start/end must be numbers"));
            }
            if c.end_secs <= c.start_secs {
                return Err(format!(
                    "{label}: ends at {} s, not after its start {} s",
                    c.end_secs, c.start_secs
                ));
            }
            if c.start_secs < 0.0 || c.end_secs > self.duration_secs + 1e-3 {
                return Err(format!(
                    "{label}: {}–{} s lies outside the scene's 0–{} s",
                    c.start_secs, c.end_secs, self.duration_secs
                ));
            }
            if c.end_secs - c.start_secs < 0.05 {
                return Err(format!("{label}: shorter than one frame (50 ms)"));
            }
            if let Some(w) = c.cfg {
                if !(w.is_finite() && (0.0..=20.0).contains(&w)) {
                    return Err(format!("{label}: cfg {w} must be in [0, 20]"));
                }
            }
            match &c.kind {
                ConditionKind::Text { prompt } if prompt.trim().is_empty() => {
                    return Err(format!("{label}: empty prompt"))
                }
                ConditionKind::Audio {
                    file,
                    offset_secs,
                    gain,
                } => {
                    if !file.exists() {
                        return Err(format!("{label}: audio file not found"));
                    }
                    if !(offset_secs.is_finite() && *offset_secs >= 0.0 && gain.is_finite() && *gain >= 0.0) {
                        return Err(format!("{label}: offset_secs and gain must be non-negative numbers"));
                    }
                }
                ConditionKind::Trajectory { points } => {
                    if points.len() < 2 {
                        return Err(format!("{label}: a path needs at least two points"));
                    }
                    if points.iter().any(|p| !(p[0].is_finite() && p[1].is_finite())) {
                        return Err(format!("{label}: the path has a NaN or infinite point"));
                    }
                    if !c.parts.is_empty() {
                        return Err(format!("{label}: a trajectory drives the root; it takes no parts"));
                    }
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// Motion frames at 20 fps.
    pub fn frames(&self) -> usize {
        (self.duration_secs * crate::motion::features::FEATURE_FPS)
            .round()
            .max(1.0) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_scenes_name_the_condition() {
        let mut s = Scene::new(10.0);
        s.conditions.push(SceneCondition {
            kind: ConditionKind::Text { prompt: "walk".into() },
            start_secs: 3.0,
            end_secs: 2.0,
            parts: vec![],
            cfg: None,
        });
        assert!(s
            .validate()
            .unwrap_err()
            .contains("condition 0 (text \"walk\"): ends at 2"));
        s.conditions[0] = SceneCondition {
            kind: ConditionKind::Text { prompt: " ".into() },
            start_secs: 0.0,
            end_secs: 2.0,
            parts: vec![],
            cfg: None,
        };
        assert!(s.validate().unwrap_err().contains("empty prompt"));
        s.conditions[0].kind = ConditionKind::Trajectory {
            points: vec![[0.0, 0.0]],
        };
        assert!(s.validate().unwrap_err().contains("at least two points"));
        s.conditions[0].kind = ConditionKind::Trajectory {
            points: vec![[0.0, 0.0], [f32::NAN, 1.0]],
        };
        assert!(s.validate().unwrap_err().contains("NaN"));
        s.conditions[0].kind = ConditionKind::Audio {
            file: "/nonexistent.wav".into(),
            offset_secs: 0.0,
            gain: 1.0,
        };
        assert!(s
            .validate()
            .unwrap_err()
            .contains("condition 0 (audio /nonexistent.wav): audio file not found"));
        let e = serde_json::from_str::<Scene>(r#"{"version":1,"duration_secs":5,"conditions":[{"kind":"text","prompt":"x","start_secs":0,"end_secs":1,"parts":["tail"]}]}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("tail"), "{e}");
    }
}
