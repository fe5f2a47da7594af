//! A scene: conditions on a timeline and the sampler's settings, as JSON (schema
//! version 4, documented in README.md; version 1–3 files read unchanged).
//!
//! Over 600 lines on purpose, one role: the scene format (its types, JSON defaults and
//! validation) with its unit tests.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::MocoError;
use crate::body::BodyPart;

/// Fastest a body's root can cover the floor between two waypoints (a sprint), m/s.
const MAX_ROOT_SPEED_MPS: f32 = 10.0;
/// Waypoints this close at one instant are the same place, metres.
const WAYPOINT_TOLERANCE_M: f32 = 0.05;
/// A waypoint further than this from a path at an instant both apply conflicts with it,
/// metres (paths are followed to the centimetre).
const PATH_TOLERANCE_M: f32 = 0.25;
/// Two pose keys on one frame that turn a shared joint further apart than this, degrees.
const KEY_CONFLICT_DEG: f32 = 15.0;
/// Shortest loop (seconds); here, where it is checked, so the scene needs nothing of
/// in-painting (`inpaint.rs` names it too).
pub const MIN_LOOP_SECS: f32 = 1.0;

/// Where a waypoint condition `w` (at `position`) and a path condition (its `points`)
/// both apply and the path is more than [`PATH_TOLERANCE_M`] away: the first such
/// instant and the distance. The path is laid over its span as the sampler lays it.
fn waypoint_off_path(
    w: &SceneCondition,
    path: &SceneCondition,
    position: [f32; 2],
    points: &[[f32; 2]],
) -> Option<(f32, f32)> {
    let fps = crate::motion::features::FEATURE_FPS;
    let (s, e) = (path.start_secs.max(w.start_secs), path.end_secs.min(w.end_secs));
    if s > e || points.len() < 2 {
        return None;
    }
    let frames = (((path.end_secs - path.start_secs) * fps).round() as usize).clamp(2, 1 << 20);
    let laid = crate::motion::path::resample_path(points, frames);
    let mut t = s;
    loop {
        let f = (((t - path.start_secs) * fps).round() as usize).min(frames - 1);
        let p = laid[f];
        let d = ((p.x - position[0]).powi(2) + (p.y - position[1]).powi(2)).sqrt();
        if d > PATH_TOLERANCE_M {
            return Some((t, d));
        }
        if t >= e {
            return None;
        }
        t = (t + 1.0 / fps).min(e);
    }
}

/// Current scene schema version (2 added waypoints, pose keys, effector targets and the
/// foot clean-up switch; 3 added pose keys on world joint positions; 4 made the
/// few-step sampler the default: a file that leaves out `sampler` or `steps` gets
/// DPM-Solver++ at [`FAST_STEPS`], where older files keep the full sampler at
/// [`FULL_STEPS`]; older files mean the same as before).
pub const SCENE_VERSION: u32 = 4;

/// Steps of the few-step sampler by default: what the shipped students are distilled for.
pub const FAST_STEPS: usize = 5;
/// Steps of the full (reference) sampler by default.
pub const FULL_STEPS: usize = 50;

/// What a pose key read from a file pins.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PosePin {
    /// The joints' rotations (and the root).
    #[default]
    Rotations,
    /// The joints' world positions: the body may reach them its own way.
    Positions,
    /// Both.
    Both,
}

impl PosePin {
    fn is_default(&self) -> bool {
        *self == PosePin::Rotations
    }
}

/// Largest floor coordinate a path, waypoint or target may have (metres): a scene is a
/// stage, not a map, and the solve's arithmetic stays exact well inside it.
pub const MAX_COORDINATE_M: f32 = 10_000.0;

/// Joints an effector target can pull: wrists and feet.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Effector {
    LeftWrist,
    RightWrist,
    LeftAnkle,
    RightAnkle,
}

impl Effector {
    pub const ALL: [Effector; 4] = [
        Effector::LeftWrist,
        Effector::RightWrist,
        Effector::LeftAnkle,
        Effector::RightAnkle,
    ];
    /// The SMPL-X joint it names.
    pub fn joint(self) -> usize {
        use crate::body::joint;
        match self {
            Effector::LeftWrist => joint::LEFT_WRIST,
            Effector::RightWrist => joint::RIGHT_WRIST,
            Effector::LeftAnkle => joint::LEFT_ANKLE,
            Effector::RightAnkle => joint::RIGHT_ANKLE,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Effector::LeftWrist => "left_wrist",
            Effector::RightWrist => "right_wrist",
            Effector::LeftAnkle => "left_ankle",
            Effector::RightAnkle => "right_ankle",
        }
    }
}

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
    /// Be at a floor point (pelvis, world metres) from `start_secs` to `end_secs` (equal
    /// for one frame), facing `heading_deg` when given (0 faces −Y, counter-clockwise).
    Waypoint {
        position: [f32; 2],
        #[serde(default)]
        heading_deg: Option<f32>,
    },
    /// A pose keyframe at `start_secs`: the parent-relative rotations (quaternions
    /// x, y, z, w) of the 22 body joints and/or their world `positions` (metres), of
    /// which the condition's `parts` (all when empty) are kept; `root` (pelvis world
    /// position, metres) places the body when the legs are keyed (the pelvis's
    /// position when only positions are given). Either inline, or read from frame
    /// `frame_idx` of a BVH/npz `file` (relative to the scene) when the scene is
    /// loaded, `pin` saying whether rotations, positions or both are taken from it.
    Pose {
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        rotations: Vec<[f32; 4]>,
        #[serde(default)]
        root: Option<[f32; 3]>,
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        positions: Vec<[f32; 3]>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        file: Option<PathBuf>,
        #[serde(default)]
        frame_idx: usize,
        #[serde(default, skip_serializing_if = "PosePin::is_default")]
        pin: PosePin,
    },
    /// A wrist or ankle at a world position (metres, Z up) from `start_secs` to
    /// `end_secs` (equal for one frame).
    Effector { joint: Effector, position: [f32; 3] },
}

impl ConditionKind {
    /// Constraints hold at instants or spans and may be a single frame long.
    pub fn is_constraint(&self) -> bool {
        matches!(
            self,
            ConditionKind::Waypoint { .. } | ConditionKind::Pose { .. } | ConditionKind::Effector { .. }
        )
    }
}

fn is_true(b: &bool) -> bool {
    *b
}

fn one() -> f32 {
    1.0
}

fn is_one(v: &f32) -> bool {
    *v == 1.0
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

impl ConditionKind {
    /// The audio file of a speech condition.
    pub fn audio_file(&self) -> Option<&Path> {
        match self {
            ConditionKind::Audio { file, .. } => Some(file),
            _ => None,
        }
    }
}

impl SceneCondition {
    /// A condition of any kind from `start_secs` to `end_secs`, default parts and guidance.
    pub fn new(kind: ConditionKind, start_secs: f32, end_secs: f32) -> SceneCondition {
        SceneCondition {
            kind,
            start_secs,
            end_secs,
            parts: vec![],
            cfg: None,
        }
    }

    /// A text prompt from `start_secs` to `end_secs`, default parts and guidance.
    pub fn text(prompt: &str, start_secs: f32, end_secs: f32) -> SceneCondition {
        SceneCondition::new(ConditionKind::Text { prompt: prompt.into() }, start_secs, end_secs)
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
            ConditionKind::Waypoint { position, .. } => {
                format!("condition {index} (waypoint at {:?})", position)
            }
            ConditionKind::Pose { .. } => format!("condition {index} (pose key at {} s)", self.start_secs),
            ConditionKind::Effector { joint, .. } => format!("condition {index} ({} target)", joint.name()),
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

/// How the denoising steps are taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Sampler {
    /// The reference: `steps` evenly respaced ancestral steps by the step rule.
    Full,
    /// DPM-Solver++(2M) on the composed x̂0: a few steps (4–8), deterministic after the
    /// first noise; the step rule does not apply. With the shipped few-step students at
    /// their [`FAST_STEPS`]: the default.
    #[default]
    Dpmpp,
}

impl Sampler {
    pub fn name(self) -> &'static str {
        match self {
            Sampler::Full => "full",
            Sampler::Dpmpp => "dpmpp",
        }
    }

    /// The steps a scene gets with this sampler unless it sets its own (and what
    /// switching to it sets).
    pub fn default_steps(self) -> usize {
        match self {
            Sampler::Full => FULL_STEPS,
            Sampler::Dpmpp => FAST_STEPS,
        }
    }

    /// What files written before the few-step sampler was the default mean by leaving
    /// `sampler` out.
    pub fn legacy() -> Sampler {
        Sampler::Full
    }

    /// The low-pass cut-off a scene gets unless it sets its own: 6 Hz (the usual for
    /// cleaning captured body motion) for the full sampler; 4 Hz for the few-step one,
    /// whose first-order steps leave more frame-to-frame noise (the step-950 student:
    /// jitter 551 m/s³ at 6 Hz, 183 at 4 Hz, the teacher 289 at 6 Hz; 24 items).
    pub fn default_smoothing_hz(self) -> f32 {
        match self {
            Sampler::Full => 6.0,
            Sampler::Dpmpp => 4.0,
        }
    }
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
    /// The full sampler or the few-step DPM-Solver++ (`steps` counts either's steps).
    #[serde(default)]
    pub sampler: Sampler,
    #[serde(default)]
    pub transition: Transition,
    #[serde(default = "default_overlap")]
    pub transition_secs: f32,
    /// γ of the weighted-average baseline.
    #[serde(default = "default_gamma")]
    pub gamma: f32,
    #[serde(default)]
    pub cfg: CfgWeights,
    /// The world root solve's path terms (the paper's eq. 12 guidance; off: Table 4's
    /// baseline).
    #[serde(default = "yes")]
    pub trajectory_guidance: bool,
    /// Pose keys' world positions and effector targets reached on x̂0 at every step
    /// (off: hit by IK at the end only, for measuring what the guidance buys).
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub reach_guidance: bool,
    /// Cut-off of the zero-lag low-pass (Butterworth, forwards and backwards) run over
    /// the body and finger features of x̂0 at every denoising step (the face is left as
    /// sampled: lips move faster); 0 leaves x̂0 as the denoisers made it. 6 Hz is the
    /// usual cut-off for cleaning captured body motion. None (left out of the file):
    /// the sampler's own ([`Sampler::default_smoothing_hz`]), read by
    /// [`Scene::smoothing_hz`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub smoothing_hz: Option<f32>,
    /// Plant the feet after sampling: contacts detected, each planted foot locked where
    /// it landed and the legs solved with two-bone IK (on unless switched off).
    #[serde(default = "yes")]
    pub foot_cleanup: bool,
    /// A seamless loop: the take ends on its first pose (root velocity matched across
    /// the wrap, the root's offset kept so a walk cycle chains); at least 1 s long.
    #[serde(default, rename = "loop")]
    pub looped: bool,
    /// How strongly each text clip draws on the nearest captured excerpt of the motion
    /// library (`models/library`, [`super::library`]): 1 (the default) has the early,
    /// high-noise steps follow the capture, 0 leaves prompts to the model alone.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub retrieval: f32,
    /// A speech-to-gesture checkpoint folder (`moco train --model s2g --out DIR`) that
    /// drives this scene's speech instead of the shipped S2G; relative to the scene
    /// file. None: the shipped model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speech_model: Option<PathBuf>,
    pub conditions: Vec<SceneCondition>,
}

fn default_steps() -> usize {
    Sampler::default().default_steps()
}
fn default_overlap() -> f32 {
    0.5
}
fn default_gamma() -> f32 {
    0.5
}
pub(crate) fn yes() -> bool {
    true
}

/// Whether a scene check refuses unreadable audio (the CLI) or lists it (the editor).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum MediaCheck {
    Refuse,
    Offline,
}

/// Why an audio file cannot be used, or None when it is there: "audio file not found",
/// a loop of symbolic links, or the system's reason. A link loop or a folder without
/// permission is not "not found".
pub fn audio_unreadable(file: &Path) -> Option<String> {
    let e = std::fs::metadata(file).err()?;
    Some(match e.kind() {
        std::io::ErrorKind::NotFound => "audio file not found".to_string(),
        _ if e.raw_os_error() == Some(40) => {
            "the audio path is a loop of symbolic links; point it at the file".to_string()
        }
        _ => format!("the audio file cannot be read ({e})"),
    })
}

fn within_stage(p: &[f32; 2]) -> bool {
    p[0].abs() <= MAX_COORDINATE_M && p[1].abs() <= MAX_COORDINATE_M
}

impl Scene {
    /// The low-pass cut-off this scene samples with: its own, or its sampler's.
    pub fn smoothing_hz(&self) -> f32 {
        self.smoothing_hz.unwrap_or_else(|| self.sampler.default_smoothing_hz())
    }

    /// An empty scene of `duration_secs` sampled by `sampler` at `steps` (a measurement
    /// that must mean what it meant whatever the default sampler is).
    pub fn with_sampler(duration_secs: f32, sampler: Sampler, steps: usize) -> Scene {
        Scene {
            sampler,
            steps,
            ..Scene::new(duration_secs)
        }
    }

    /// An empty scene of `duration_secs`.
    pub fn new(duration_secs: f32) -> Scene {
        Scene {
            version: SCENE_VERSION,
            duration_secs,
            seed: 0,
            steps: default_steps(),
            variant: Variant::Moco,
            step_rule: StepRule::Ddpm,
            sampler: Sampler::default(),
            transition: Transition::Diffcollage,
            transition_secs: default_overlap(),
            gamma: default_gamma(),
            cfg: CfgWeights::default(),
            trajectory_guidance: true,
            reach_guidance: true,
            smoothing_hz: None,
            foot_cleanup: true,
            looped: false,
            retrieval: 1.0,
            speech_model: None,
            conditions: Vec::new(),
        }
    }

    /// Reads and validates a scene file; audio paths are taken relative to it.
    pub fn load(path: &Path) -> Result<Scene, MocoError> {
        // Pipes and devices are refused before reading; the size is capped.
        let text = crate::fsio::read_text_limited(path, crate::limits::MAX_SCENE_BYTES)
            .map_err(|e| MocoError::Scene(e.to_string()))?;
        Scene::parse(&text, path)
    }

    /// Reads a scene file for the editor: every check of [`Scene::load`] but whether
    /// its audio files are there, so a scene moved away from its media still opens
    /// (those clips offline, to be relinked). Returns the audio files that cannot be
    /// read, in condition order. The CLI keeps [`Scene::load`], which refuses them.
    ///
    /// A pose key whose BVH/npz `file` is missing has no pose to keep, so it is left out,
    /// and the third value says which (the scene file itself is never written).
    pub fn load_for_editor(path: &Path) -> Result<(Scene, Vec<PathBuf>, Vec<String>), MocoError> {
        let text = crate::fsio::read_text_limited(path, crate::limits::MAX_SCENE_BYTES)
            .map_err(|e| MocoError::Scene(e.to_string()))?;
        let mut left_out = Vec::new();
        let (scene, missing) = Scene::parse_with(&text, path, MediaCheck::Offline, &mut left_out)?;
        Ok((scene, missing, left_out))
    }

    /// Parses and validates scene JSON as [`Scene::load`] does; `path` names it in
    /// errors and audio paths are taken relative to its folder.
    pub fn parse(text: &str, path: &Path) -> Result<Scene, MocoError> {
        Scene::parse_with(text, path, MediaCheck::Refuse, &mut Vec::new()).map(|(scene, _)| scene)
    }

    fn parse_with(
        text: &str,
        path: &Path,
        media: MediaCheck,
        left_out: &mut Vec<String>,
    ) -> Result<(Scene, Vec<PathBuf>), MocoError> {
        let mut scene: Scene =
            serde_json::from_str(text).map_err(|e| MocoError::Scene(format!("{}: {e}", path.display())))?;
        scene.read_legacy_defaults(text);
        let base = path.parent().unwrap_or(Path::new("."));
        if let Some(dir) = &mut scene.speech_model {
            if dir.is_relative() {
                *dir = base.join(&*dir);
            }
        }
        for c in &mut scene.conditions {
            match &mut c.kind {
                ConditionKind::Audio { file, .. } | ConditionKind::Pose { file: Some(file), .. }
                    if file.is_relative() =>
                {
                    *file = base.join(&*file);
                }
                _ => {}
            }
        }
        for (i, c) in scene.conditions.iter_mut().enumerate() {
            let label = c.label(i);
            if let ConditionKind::Pose {
                rotations,
                root,
                positions,
                file: file @ Some(_),
                frame_idx,
                pin,
            } = &mut c.kind
            {
                let Some(src) = file.take() else { continue };
                if media == MediaCheck::Offline && std::fs::symlink_metadata(&src).is_err() {
                    left_out.push(format!(
                        "{}: {label}: its pose file {} is missing, so the key was left out (the scene file is untouched; put the file back and open the scene again to keep it)",
                        path.display(),
                        src.display()
                    ));
                    c.end_secs = f32::NAN;
                    continue;
                }
                let (r, t, p) = super::pose_file::pose_from_file(&src, *frame_idx)
                    .map_err(|e| MocoError::Scene(format!("{}: {label}: {e}", path.display())))?;
                if *pin != PosePin::Positions {
                    *rotations = r;
                }
                if *pin != PosePin::Rotations {
                    *positions = p;
                }
                if root.is_none() {
                    *root = Some(t);
                }
            }
        }
        // Keys left out above are marked with a NaN end.
        scene.conditions.retain(|c| !c.end_secs.is_nan());
        let missing = scene
            .check(media)
            .map_err(|e| MocoError::Scene(format!("{}: {e}", path.display())))?;
        Ok((scene, missing))
    }

    /// A file of version 1–3 that leaves out `sampler` or `steps` meant the full
    /// sampler at 50 steps, the defaults of its time.
    fn read_legacy_defaults(&mut self, text: &str) {
        if self.version >= 4 {
            return;
        }
        #[derive(Deserialize)]
        struct Written {
            sampler: Option<serde::de::IgnoredAny>,
            steps: Option<serde::de::IgnoredAny>,
        }
        let Ok(w) = serde_json::from_str::<Written>(text) else {
            return;
        };
        if w.sampler.is_none() {
            self.sampler = Sampler::legacy();
        }
        if w.steps.is_none() {
            self.steps = FULL_STEPS;
        }
    }

    /// Checks every field; the message names the condition at fault. A missing or
    /// unreadable audio file is an error (what `moco generate` needs).
    pub fn validate(&self) -> Result<(), String> {
        self.check(MediaCheck::Refuse).map(|_| ())
    }

    /// Every check of [`Scene::validate`] but whether the audio files can be read: the
    /// editor's, which opens such clips offline. Returns the unreadable audio files
    /// (each once, in condition order).
    pub fn validate_except_media(&self) -> Result<Vec<PathBuf>, String> {
        self.check(MediaCheck::Offline)
    }

    fn check(&self, media: MediaCheck) -> Result<Vec<PathBuf>, String> {
        self.check_settings()?;
        let mut missing: Vec<PathBuf> = Vec::new();
        for (i, c) in self.conditions.iter().enumerate() {
            c.check(i, self.duration_secs, media, &mut missing)?;
        }
        self.check_conflicts()?;
        Ok(missing)
    }

    /// The scene-wide settings: version, length, steps, smoothing, loop, weights.
    fn check_settings(&self) -> Result<(), String> {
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
        let hz = self.smoothing_hz();
        if !(hz.is_finite() && (hz == 0.0 || (1.0..nyquist).contains(&hz))) {
            return Err(format!(
                "smoothing_hz {} must be 0 (off) or between 1 and {nyquist} (half the {} fps feature rate)",
                hz,
                crate::motion::features::FEATURE_FPS
            ));
        }
        if self.looped && self.duration_secs < MIN_LOOP_SECS {
            return Err(format!(
                "loop: the scene lasts {} s; a loop needs at least {} s (lengthen duration_secs or set loop to false)",
                self.duration_secs, MIN_LOOP_SECS
            ));
        }
        if self.looped && self.variant == Variant::CombineLast {
            return Err("loop: variant combine-last cannot loop; use moco (the default)".into());
        }
        use crate::limits::{check_range, MAX_CFG, MAX_TRANSITION_SECS};
        check_range("gamma", self.gamma, 0.0, 1.0, "")?;
        check_range("retrieval", self.retrieval, 0.0, 1.0, "")?;
        check_range("transition_secs", self.transition_secs, 0.0, MAX_TRANSITION_SECS, "s")?;
        // Guidance weights scale the difference of two denoiser outputs: a huge one
        // turns the sample into NaN, which would then be blamed on the output file.
        for (name, w) in [
            ("text", self.cfg.text),
            ("audio", self.cfg.audio),
            ("trajectory", self.cfg.trajectory),
            ("details", self.cfg.details),
        ] {
            check_range(&format!("cfg.{name}"), w, 0.0, MAX_CFG, "")?;
        }
        Ok(())
    }

    /// Conditions that cannot all hold at one instant, named together: two waypoints
    /// farther apart than a body can run in the time between them, a waypoint off a
    /// path at the instant both apply, and two pose keys on the same frame that turn a
    /// joint both of them key more than [`KEY_CONFLICT_DEG`] apart. Resolving any of
    /// these silently (the later one winning) would leave the user's other condition
    /// quietly broken.
    fn check_conflicts(&self) -> Result<(), String> {
        let frame_secs = 1.0 / crate::motion::features::FEATURE_FPS;
        let conds: Vec<(usize, &SceneCondition)> = self.conditions.iter().enumerate().collect();
        for (ai, (i, a)) in conds.iter().enumerate() {
            for (j, b) in conds.iter().skip(ai + 1) {
                // The time between the two spans (0 when they overlap).
                let gap = (b.start_secs - a.end_secs).max(a.start_secs - b.end_secs).max(0.0);
                let at = a.start_secs.max(b.start_secs).min(a.end_secs.max(b.end_secs));
                match (&a.kind, &b.kind) {
                    (ConditionKind::Waypoint { position: p, .. }, ConditionKind::Waypoint { position: q, .. }) => {
                        let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
                        if d > WAYPOINT_TOLERANCE_M + MAX_ROOT_SPEED_MPS * gap {
                            return Err(format!(
                                "{} and {} conflict: {d:.2} m apart {}, farther than a body runs ({MAX_ROOT_SPEED_MPS} m/s); move one or give the body time between them",
                                a.label(*i),
                                b.label(*j),
                                if gap < frame_secs {
                                    format!("at {at:.2} s")
                                } else {
                                    format!("{gap:.2} s apart")
                                }
                            ));
                        }
                    }
                    (ConditionKind::Waypoint { position, .. }, ConditionKind::Trajectory { points })
                    | (ConditionKind::Trajectory { points }, ConditionKind::Waypoint { position, .. }) => {
                        let ((wi, w), (pi, path)) = if matches!(a.kind, ConditionKind::Waypoint { .. }) {
                            ((*i, a), (*j, b))
                        } else {
                            ((*j, b), (*i, a))
                        };
                        if let Some((t, d)) = waypoint_off_path(w, path, *position, points) {
                            return Err(format!(
                                "{} and {} conflict: at {t:.2} s the path is {d:.2} m from the waypoint; move the waypoint onto the path, or end the path before it",
                                w.label(wi),
                                path.label(pi)
                            ));
                        }
                    }
                    (ConditionKind::Pose { rotations: r, .. }, ConditionKind::Pose { rotations: q, .. })
                        if gap < frame_secs && !r.is_empty() && !q.is_empty() =>
                    {
                        let parts = |c: &SceneCondition| -> Vec<usize> {
                            if c.parts.is_empty() {
                                (0..crate::body::BODY_JOINT_COUNT).collect()
                            } else {
                                c.parts.iter().flat_map(|p| p.joints().iter().copied()).collect()
                            }
                        };
                        let (pa, pb) = (parts(a), parts(b));
                        for &k in pa.iter().filter(|k| pb.contains(k) && **k < r.len().min(q.len())) {
                            let dot: f32 = r[k].iter().zip(&q[k]).map(|(x, y)| x * y).sum::<f32>().abs();
                            let deg = 2.0 * dot.min(1.0).acos().to_degrees();
                            if deg > KEY_CONFLICT_DEG {
                                return Err(format!(
                                    "{} and {} conflict: at {at:.2} s they key {} {deg:.0}° apart; remove one, move it to another frame, or key different parts",
                                    a.label(*i),
                                    b.label(*j),
                                    crate::body::skeleton::JOINT_NAMES.get(k).copied().unwrap_or("a joint")
                                ));
                            }
                        }
                    }
                    _ => {}
                }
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

/// One validator per condition kind ([`Scene::validate`] runs them in condition order).
impl SceneCondition {
    /// Condition `i` of a scene of `duration_secs`: its span and guidance, then its
    /// kind's own checks. Unreadable audio is refused or added to `missing` (`media`).
    fn check(&self, i: usize, duration_secs: f32, media: MediaCheck, missing: &mut Vec<PathBuf>) -> Result<(), String> {
        use crate::limits::{check_range, MAX_CFG};
        let (c, label) = (self, self.label(i));
        if !(c.start_secs.is_finite() && c.end_secs.is_finite()) {
            return Err(format!("{label}: start/end must be numbers"));
        }
        let point = c.kind.is_constraint();
        if c.end_secs < c.start_secs || (!point && c.end_secs == c.start_secs) {
            return Err(format!(
                "{label}: ends at {} s, not after its start {} s",
                c.end_secs, c.start_secs
            ));
        }
        if c.start_secs < 0.0 || c.end_secs > duration_secs + 1e-3 {
            return Err(format!(
                "{label}: {}–{} s lies outside the scene's 0–{} s",
                c.start_secs, c.end_secs, duration_secs
            ));
        }
        // With the editor's slack: a clip it shortened to one frame, 1.30–1.35 s, is
        // 0.04999995 s in f32.
        if !point && c.end_secs - c.start_secs < 0.05 - 1e-4 {
            return Err(format!("{label}: shorter than one frame (50 ms)"));
        }
        if let Some(w) = c.cfg {
            check_range("cfg", w, 0.0, MAX_CFG, "").map_err(|e| format!("{label}: {e}"))?;
        }
        match &c.kind {
            ConditionKind::Text { prompt } if prompt.trim().is_empty() => Err(format!("{label}: empty prompt")),
            ConditionKind::Text { .. } => Ok(()),
            ConditionKind::Audio {
                file,
                offset_secs,
                gain,
            } => check_audio(&label, file, *offset_secs, *gain, media, missing),
            ConditionKind::Trajectory { points } => check_path(&label, points, &c.parts),
            ConditionKind::Waypoint { position, heading_deg } => {
                check_waypoint(&label, position, *heading_deg, &c.parts)
            }
            ConditionKind::Pose {
                rotations,
                root,
                positions,
                ..
            } => check_pose(&label, rotations, root.as_ref(), positions),
            ConditionKind::Effector { position, .. } => check_effector(&label, position, &c.parts),
        }
    }
}

fn check_audio(
    label: &str,
    file: &Path,
    offset_secs: f32,
    gain: f32,
    media: MediaCheck,
    missing: &mut Vec<PathBuf>,
) -> Result<(), String> {
    use crate::limits::{check_range, MAX_DURATION_SECS, MAX_GAIN};
    if let Some(why) = audio_unreadable(file) {
        if media == MediaCheck::Refuse {
            return Err(format!("{label}: {why}"));
        }
        if !missing.iter().any(|m| m == file) {
            missing.push(file.to_path_buf());
        }
    }
    check_range("offset_secs", offset_secs, 0.0, MAX_DURATION_SECS, "s")
        .and_then(|()| check_range("gain", gain, 0.0, MAX_GAIN, ""))
        .map_err(|e| format!("{label}: {e}"))?;
    Ok(())
}

fn check_path(label: &str, points: &[[f32; 2]], parts: &[BodyPart]) -> Result<(), String> {
    if points.len() < 2 {
        return Err(format!("{label}: a path needs at least two points"));
    }
    if points.iter().any(|p| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(format!("{label}: the path has a NaN or infinite point"));
    }
    if let Some(k) = points.iter().position(|p| !within_stage(p)) {
        return Err(format!(
            "{label}: point {k} {:?} is farther than {MAX_COORDINATE_M} m from the origin: draw the path on the stage",
            points[k]
        ));
    }
    if points.len() > 100_000 {
        return Err(format!("{label}: {} points; at most 100000", points.len()));
    }
    if !parts.is_empty() {
        return Err(format!("{label}: a trajectory drives the root; it takes no parts"));
    }
    Ok(())
}

fn check_waypoint(
    label: &str,
    position: &[f32; 2],
    heading_deg: Option<f32>,
    parts: &[BodyPart],
) -> Result<(), String> {
    if !(position[0].is_finite() && position[1].is_finite()) {
        return Err(format!("{label}: the position is NaN or infinite"));
    }
    if !within_stage(position) {
        return Err(format!(
            "{label}: {:?} is farther than {MAX_COORDINATE_M} m from the origin",
            position
        ));
    }
    if heading_deg.is_some_and(|h| !(h.is_finite() && h.abs() <= 3600.0)) {
        return Err(format!("{label}: heading_deg must be a number of degrees (|h| ≤ 3600)"));
    }
    if !parts.is_empty() {
        return Err(format!("{label}: a waypoint places the root; it takes no parts"));
    }
    Ok(())
}

fn check_pose(
    label: &str,
    rotations: &[[f32; 4]],
    root: Option<&[f32; 3]>,
    positions: &[[f32; 3]],
) -> Result<(), String> {
    let n = crate::body::BODY_JOINT_COUNT;
    if rotations.is_empty() && positions.is_empty() {
        return Err(format!(
                "{label}: a pose key needs `rotations` or `positions` (one per body joint, {n}), or a `file` to read them from"
            ));
    }
    if !rotations.is_empty() && rotations.len() != n {
        return Err(format!(
            "{label}: {} rotations; a pose key has one per body joint ({n})",
            rotations.len()
        ));
    }
    if !positions.is_empty() && positions.len() != n {
        return Err(format!(
            "{label}: {} positions; a pose key has one per body joint ({n})",
            positions.len()
        ));
    }
    if let Some(j) = positions.iter().position(|p| {
        !(p.iter().all(|x| x.is_finite()) && within_stage(&[p[0], p[1]]) && (-10.0..=10.0).contains(&p[2]))
    }) {
        return Err(format!(
                "{label}: position {j} {:?} must be finite, within {MAX_COORDINATE_M} m of the origin and at most 10 m high",
                positions[j]
            ));
    }
    if let Some(j) = rotations.iter().position(|q| {
        let n2: f32 = q.iter().map(|x| x * x).sum();
        !(q.iter().all(|x| x.is_finite()) && (n2 - 1.0).abs() < 0.05)
    }) {
        return Err(format!("{label}: rotation {j} is not a unit quaternion (x, y, z, w)"));
    }
    if let Some(r) = root {
        if !(r.iter().all(|x| x.is_finite()) && within_stage(&[r[0], r[1]]) && (-10.0..=10.0).contains(&r[2])) {
            return Err(format!(
                "{label}: root {:?} must be finite, within {MAX_COORDINATE_M} m and at most 10 m high",
                r
            ));
        }
    }
    Ok(())
}

fn check_effector(label: &str, position: &[f32; 3], parts: &[BodyPart]) -> Result<(), String> {
    if !(position.iter().all(|x| x.is_finite())
        && within_stage(&[position[0], position[1]])
        && (-10.0..=10.0).contains(&position[2]))
    {
        return Err(format!(
            "{label}: position {:?} must be finite, within {MAX_COORDINATE_M} m of the origin and at most 10 m high",
            position
        ));
    }
    if !parts.is_empty() {
        return Err(format!("{label}: an effector target takes no parts"));
    }
    Ok(())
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
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.wav"), dir.path().join("b.wav"));
        std::os::unix::fs::symlink(&b, &a).unwrap();
        std::os::unix::fs::symlink(&a, &b).unwrap();
        s.conditions[0].kind = ConditionKind::Audio {
            file: a,
            offset_secs: 0.0,
            gain: 1.0,
        };
        let e = s.validate().unwrap_err();
        assert!(e.contains("a.wav") && e.contains("loop of symbolic links"), "{e}");
        let e = serde_json::from_str::<Scene>(r#"{"version":1,"duration_secs":5,"conditions":[{"kind":"text","prompt":"x","start_secs":0,"end_secs":1,"parts":["tail"]}]}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("tail"), "{e}");
    }

    /// #37: the demo scene copied away from its audio. The CLI's check refuses it
    /// naming the file; the editor's opens it whole and lists the file.
    #[test]
    fn the_editor_s_check_lists_missing_audio_where_the_cli_s_refuses_it() {
        let demo = include_str!("../../assets/demo.scene.json");
        let dir = tempfile::tempdir().unwrap();
        let at = dir.path().join("copied.scene.json");
        std::fs::write(&at, demo).unwrap();
        let wav = dir.path().join("speech/beat2_scott_0_2_2_10s.wav");
        let e = Scene::load(&at).unwrap_err().to_string();
        assert!(
            e.contains("audio file not found") && e.contains("beat2_scott_0_2_2_10s.wav"),
            "{e}"
        );
        let (scene, missing, left_out) = Scene::load_for_editor(&at).unwrap();
        assert_eq!(missing, vec![wav.clone()]);
        assert!(left_out.is_empty());
        assert_eq!((scene.conditions.len(), scene.seed, scene.duration_secs), (4, 7, 20.0));
        assert_eq!(scene.validate_except_media().unwrap(), vec![wav]);
        assert!(scene.validate().unwrap_err().contains("audio file not found"));
        // Everything else is still checked.
        let mut bad = scene.clone();
        bad.duration_secs = -1.0;
        assert!(bad.validate_except_media().unwrap_err().contains("duration_secs"));
    }

    #[test]
    fn the_editor_leaves_out_a_pose_key_whose_file_is_missing_and_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let at = dir.path().join("keyed.scene.json");
        std::fs::write(
            &at,
            r#"{"version": 4, "duration_secs": 6, "seed": 3, "conditions": [
                {"kind": "text", "prompt": "a person walks forward", "start_secs": 0, "end_secs": 6},
                {"kind": "pose", "file": "keys/pose.bvh", "frame_idx": 0, "start_secs": 2, "end_secs": 2},
                {"kind": "text", "prompt": "a person waves", "start_secs": 3, "end_secs": 6}
            ]}"#,
        )
        .unwrap();
        let e = Scene::load(&at).unwrap_err().to_string();
        assert!(e.contains("pose.bvh"), "{e}");
        let (scene, missing, left_out) = Scene::load_for_editor(&at).unwrap();
        assert!(missing.is_empty());
        assert_eq!((scene.conditions.len(), scene.seed), (2, 3), "both text clips kept");
        assert_eq!(left_out.len(), 1);
        assert!(
            left_out[0].contains("keys/pose.bvh")
                && left_out[0].contains("left out")
                && left_out[0].contains("condition 1"),
            "{left_out:?}"
        );
    }

    #[test]
    fn new_scenes_sample_fast_and_older_files_keep_the_full_sampler() {
        let at = Path::new("/tmp/x.scene.json");
        let body =
            r#""duration_secs":5,"conditions":[{"kind":"text","prompt":"a person walks","start_secs":0,"end_secs":5}]"#;
        let v = |json: String| Scene::parse(&json, at).unwrap();
        // Version 4 without `sampler`/`steps`: the distilled students' sampler.
        let new = v(format!("{{\"version\":4,{body}}}"));
        assert_eq!((new.sampler, new.steps), (Sampler::Dpmpp, FAST_STEPS));
        assert_eq!(
            (Scene::new(5.0).sampler, Scene::new(5.0).steps),
            (Sampler::Dpmpp, FAST_STEPS)
        );
        // Versions 1–3 mean what they meant: full at 50.
        for version in 1..=3 {
            let old = v(format!("{{\"version\":{version},{body}}}"));
            assert_eq!(
                (old.sampler, old.steps),
                (Sampler::Full, FULL_STEPS),
                "version {version}"
            );
        }
        // What a file says is kept, whatever its version.
        let said = v(format!("{{\"version\":3,\"sampler\":\"dpmpp\",\"steps\":8,{body}}}"));
        assert_eq!((said.sampler, said.steps), (Sampler::Dpmpp, 8));
        let said = v(format!("{{\"version\":4,\"sampler\":\"full\",\"steps\":20,{body}}}"));
        assert_eq!((said.sampler, said.steps), (Sampler::Full, 20));
        // A saved scene reads back as it was.
        let back = v(serde_json::to_string(&Scene::parse(&format!("{{\"version\":2,{body}}}"), at).unwrap()).unwrap());
        assert_eq!((back.sampler, back.steps), (Sampler::Full, FULL_STEPS));
    }
}
