//! The editor's document: tracks of clips, scene settings and generated takes.
//!
//! It knows nothing of the UI; every change goes through [`super::Command`] so that it
//! is undoable and testable.
//!
//! Over 600 lines on purpose, one role: the document's types and their conversion to and
//! from a scene.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

pub use super::export_settings::{ExportFormat, ExportSettings};
use crate::body::BodyPart;
use crate::moco::scene::{CfgWeights, ConditionKind, Sampler, Scene, SceneCondition, StepRule, Transition, Variant};
use crate::motion::Motion;

/// Current project schema version.
pub const PROJECT_VERSION: u32 = 1;
/// Shortest clip: one motion frame at 20 fps.
pub const MIN_CLIP_SECS: f32 = 0.05;

/// Stable identity of a track.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct TrackId(pub u64);

/// Stable identity of a clip (survives moves between tracks).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ClipId(pub u64);

/// Stable identity of a take.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct TakeId(pub u64);

/// What a track holds; a clip only lives on a track of its own kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackKind {
    Text,
    Audio,
    Trajectory,
    /// Floor positions the character passes at given times.
    Waypoint,
    /// Pinned poses.
    Keyframe,
    /// Hand and foot targets.
    Effector,
}

impl TrackKind {
    /// Every kind, in the timeline's order.
    pub const ALL: [TrackKind; 6] = [
        TrackKind::Text,
        TrackKind::Audio,
        TrackKind::Trajectory,
        TrackKind::Waypoint,
        TrackKind::Keyframe,
        TrackKind::Effector,
    ];

    pub fn name(self) -> &'static str {
        match self {
            TrackKind::Text => "Text",
            TrackKind::Audio => "Speech",
            TrackKind::Trajectory => "Path",
            TrackKind::Waypoint => "Waypoints",
            TrackKind::Keyframe => "Keys",
            TrackKind::Effector => "Targets",
        }
    }

    /// Position in the timeline (tracks are kept sorted by it).
    pub fn order(self) -> usize {
        TrackKind::ALL.iter().position(|k| *k == self).unwrap_or(0)
    }

    /// Constraints hold at an instant (or a short span) and are drawn as markers.
    pub fn is_constraint(self) -> bool {
        matches!(self, TrackKind::Waypoint | TrackKind::Keyframe | TrackKind::Effector)
    }
}

/// What a clip conditions on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ClipContent {
    Text {
        prompt: String,
    },
    /// `in_secs` is where in the file the clip starts; the file path is absolute in
    /// memory and relative to the project file on disk.
    Audio {
        file: PathBuf,
        #[serde(default)]
        in_secs: f32,
        #[serde(default = "one")]
        gain: f32,
    },
    /// A walk path on the floor in metres.
    Trajectory {
        points: Vec<[f32; 2]>,
    },
    /// Be at a floor point (metres), optionally facing a heading (degrees, 0 faces −Y).
    Waypoint {
        position: [f32; 2],
        #[serde(default)]
        heading_deg: Option<f32>,
    },
    /// A pinned pose: the 22 body joints' rotations (x, y, z, w), the pelvis position
    /// and the joints' world positions (captured together; `pin` says which are kept).
    Pose {
        rotations: Vec<[f32; 4]>,
        #[serde(default)]
        root: Option<[f32; 3]>,
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        positions: Vec<[f32; 3]>,
        #[serde(default)]
        pin: crate::moco::scene::PosePin,
    },
    /// A wrist or ankle at a world position (metres, Z up).
    Effector {
        joint: crate::moco::scene::Effector,
        position: [f32; 3],
    },
}

fn one() -> f32 {
    1.0
}

impl ClipContent {
    pub fn track_kind(&self) -> TrackKind {
        match self {
            ClipContent::Text { .. } => TrackKind::Text,
            ClipContent::Audio { .. } => TrackKind::Audio,
            ClipContent::Trajectory { .. } => TrackKind::Trajectory,
            ClipContent::Waypoint { .. } => TrackKind::Waypoint,
            ClipContent::Pose { .. } => TrackKind::Keyframe,
            ClipContent::Effector { .. } => TrackKind::Effector,
        }
    }

    /// The scene condition this clip is.
    pub fn to_condition_kind(&self) -> ConditionKind {
        match self {
            ClipContent::Text { prompt } => ConditionKind::Text { prompt: prompt.clone() },
            ClipContent::Audio { file, in_secs, gain } => ConditionKind::Audio {
                file: file.clone(),
                offset_secs: *in_secs,
                gain: *gain,
            },
            ClipContent::Trajectory { points } => ConditionKind::Trajectory { points: points.clone() },
            ClipContent::Waypoint { position, heading_deg } => ConditionKind::Waypoint {
                position: *position,
                heading_deg: *heading_deg,
            },
            ClipContent::Pose {
                rotations,
                root,
                positions,
                pin,
            } => {
                use crate::moco::scene::PosePin;
                ConditionKind::Pose {
                    rotations: if *pin == PosePin::Positions {
                        Vec::new()
                    } else {
                        rotations.clone()
                    },
                    root: *root,
                    positions: if *pin == PosePin::Rotations {
                        Vec::new()
                    } else {
                        positions.clone()
                    },
                    file: None,
                    frame_idx: 0,
                    pin: PosePin::default(),
                }
            }
            ClipContent::Effector { joint, position } => ConditionKind::Effector {
                joint: *joint,
                position: *position,
            },
        }
    }

    /// The clip of a scene condition (a pose key read from a file is loaded already).
    pub fn from_condition_kind(kind: &ConditionKind) -> ClipContent {
        match kind {
            ConditionKind::Text { prompt } => ClipContent::Text { prompt: prompt.clone() },
            ConditionKind::Audio {
                file,
                offset_secs,
                gain,
            } => ClipContent::Audio {
                file: file.clone(),
                in_secs: *offset_secs,
                gain: *gain,
            },
            ConditionKind::Trajectory { points } => ClipContent::Trajectory { points: points.clone() },
            ConditionKind::Waypoint { position, heading_deg } => ClipContent::Waypoint {
                position: *position,
                heading_deg: *heading_deg,
            },
            ConditionKind::Pose {
                rotations,
                root,
                positions,
                ..
            } => {
                use crate::moco::scene::PosePin;
                ClipContent::Pose {
                    rotations: rotations.clone(),
                    root: *root,
                    positions: positions.clone(),
                    pin: match (rotations.is_empty(), positions.is_empty()) {
                        (false, false) => PosePin::Both,
                        (true, false) => PosePin::Positions,
                        _ => PosePin::Rotations,
                    },
                }
            }
            ConditionKind::Effector { joint, position } => ClipContent::Effector {
                joint: *joint,
                position: *position,
            },
        }
    }

    /// A short label for the timeline.
    pub fn label(&self) -> String {
        match self {
            ClipContent::Text { prompt } => prompt.clone(),
            ClipContent::Audio { file, .. } => file
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| file.display().to_string()),
            ClipContent::Trajectory { points } => {
                let len: f32 = points
                    .windows(2)
                    .map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt())
                    .sum();
                format!("path {len:.1} m")
            }
            ClipContent::Waypoint { position, .. } => format!("({:.1}, {:.1})", position[0], position[1]),
            ClipContent::Pose { .. } => "pose".into(),
            ClipContent::Effector { joint, .. } => joint.name().replace('_', " "),
        }
    }
}

/// One clip on a track.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Clip {
    pub id: ClipId,
    pub start_secs: f32,
    pub end_secs: f32,
    /// Parts it drives; empty = the paper's defaults.
    #[serde(default)]
    pub parts: Vec<BodyPart>,
    /// Guidance weight; None = the scene's for its kind.
    #[serde(default)]
    pub cfg: Option<f32>,
    pub content: ClipContent,
}

impl Clip {
    pub fn duration_secs(&self) -> f32 {
        self.end_secs - self.start_secs
    }
}

/// A row of the timeline.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Track {
    pub id: TrackId,
    pub name: String,
    pub kind: TrackKind,
    #[serde(default)]
    pub muted: bool,
    pub clips: Vec<Clip>,
}

/// The sampler settings of the scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    pub duration_secs: f32,
    pub seed: u64,
    pub steps: usize,
    pub variant: Variant,
    pub step_rule: StepRule,
    /// Projects saved before the few-step sampler existed meant the full one.
    #[serde(default = "Sampler::legacy")]
    pub sampler: Sampler,
    pub transition: Transition,
    pub transition_secs: f32,
    pub gamma: f32,
    pub cfg: CfgWeights,
    pub trajectory_guidance: bool,
    /// None (left out of the file, as in projects saved before smoothing existed): the
    /// sampler's own cut-off, following it when the sampler is switched.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub smoothing_hz: Option<f32>,
    /// Planted feet after sampling; projects saved before it existed get it on.
    #[serde(default = "crate::moco::scene::yes")]
    pub foot_cleanup: bool,
    /// A seamless loop (the scene's `loop`); projects saved before it existed get off.
    #[serde(default, rename = "loop")]
    pub looped: bool,
    /// Text clips' pull towards the motion library's nearest capture (the scene's
    /// `retrieval`); projects saved before it existed get the default, 1.
    #[serde(default = "one")]
    pub retrieval: f32,
    /// The scene's `speech_model`: a speech-to-gesture checkpoint of the user's own
    /// instead of the shipped one (relative to the project file on disk).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speech_model: Option<PathBuf>,
}

impl Default for Settings {
    fn default() -> Self {
        Settings::from_scene(&Scene::new(20.0))
    }
}

impl Settings {
    /// Every number against the bounds of [`crate::limits`] (the scene's own, see
    /// `Scene::validate`); the message names the field (`settings.…`) and the range.
    pub fn validate(&self) -> Result<(), String> {
        use crate::limits::*;
        let d = self.duration_secs;
        check_range("settings.duration_secs", d, MIN_DURATION_SECS, MAX_DURATION_SECS, "s")?;
        if !(MIN_STEPS..=MAX_STEPS).contains(&self.steps) {
            return Err(format!(
                "settings.steps is {}; allowed: {MIN_STEPS} to {MAX_STEPS}",
                self.steps
            ));
        }
        check_range(
            "settings.transition_secs",
            self.transition_secs,
            0.0,
            MAX_TRANSITION_SECS,
            "s",
        )?;
        check_range("settings.gamma", self.gamma, 0.0, 1.0, "")?;
        check_range("settings.retrieval", self.retrieval, 0.0, 1.0, "")?;
        let c = &self.cfg;
        for (name, w) in [
            ("text", c.text),
            ("audio", c.audio),
            ("trajectory", c.trajectory),
            ("details", c.details),
        ] {
            check_range(&format!("settings.cfg.{name}"), w, 0.0, MAX_CFG, "")?;
        }
        let hz = self.smoothing_hz();
        if !(hz == 0.0 || (hz.is_finite() && (MIN_SMOOTHING_HZ..MAX_SMOOTHING_HZ_EXCLUSIVE).contains(&hz))) {
            return Err(format!(
                "settings.smoothing_hz is {}; allowed: 0 (off) or {MIN_SMOOTHING_HZ} to below {MAX_SMOOTHING_HZ_EXCLUSIVE} Hz",
                number(hz)
            ));
        }
        Ok(())
    }

    /// The low-pass cut-off generation uses: the project's own, or its sampler's (as
    /// [`Scene::smoothing_hz`]).
    pub fn smoothing_hz(&self) -> f32 {
        self.smoothing_hz.unwrap_or_else(|| self.sampler.default_smoothing_hz())
    }

    fn from_scene(s: &Scene) -> Settings {
        Settings {
            duration_secs: s.duration_secs,
            seed: s.seed,
            steps: s.steps,
            variant: s.variant,
            step_rule: s.step_rule,
            sampler: s.sampler,
            transition: s.transition,
            transition_secs: s.transition_secs,
            gamma: s.gamma,
            cfg: s.cfg.clone(),
            trajectory_guidance: s.trajectory_guidance,
            smoothing_hz: s.smoothing_hz,
            foot_cleanup: s.foot_cleanup,
            looped: s.looped,
            retrieval: s.retrieval,
            speech_model: s.speech_model.clone(),
        }
    }
}

/// A generated motion kept in the project.
#[derive(Clone, Debug, PartialEq)]
pub struct Take {
    pub id: TakeId,
    pub name: String,
    pub seed: u64,
    pub steps: usize,
    pub variant: Variant,
    /// Whether the user kept it (new takes wait for Keep or Discard).
    pub kept: bool,
    /// Shared so that undo snapshots of the document stay cheap.
    pub motion: Arc<Motion>,
}

/// The whole document.
#[derive(Clone, Debug, PartialEq)]
pub struct Project {
    pub settings: Settings,
    pub tracks: Vec<Track>,
    pub takes: Vec<Take>,
    pub active_take: Option<TakeId>,
    /// Loop region of playback, seconds.
    pub loop_region: Option<(f32, f32)>,
    /// Next free id for tracks, clips and takes.
    pub next_id: u64,
    pub export: ExportSettings,
}

impl Default for Project {
    fn default() -> Self {
        Project::empty()
    }
}

impl Project {
    /// A new project: one track of each kind, no clips, a 20 s scene.
    pub fn empty() -> Project {
        Project::from_scene(&Scene::new(20.0))
    }

    /// Settings, clips, loop region and export settings against [`crate::limits`]: what
    /// a project file (or an imported scene) must satisfy before the editor uses it.
    /// Takes are checked where they are decoded.
    pub fn validate(&self) -> Result<(), String> {
        use crate::limits::*;
        self.settings.validate()?;
        self.export.validate()?;
        if let Some((a, b)) = self.loop_region {
            check_range("loop_region start", a, 0.0, MAX_DURATION_SECS, "s")?;
            check_range("loop_region end", b, 0.0, MAX_DURATION_SECS, "s")?;
        }
        for t in &self.tracks {
            for c in &t.clips {
                let at = |field: &str| format!("track \"{}\", clip {}: {field}", t.name, c.id.0);
                check_range(&at("start_secs"), c.start_secs, 0.0, MAX_DURATION_SECS, "s")?;
                check_range(&at("end_secs"), c.end_secs, 0.0, MAX_DURATION_SECS, "s")?;
                // Waypoints, keys and targets may hold for a single frame.
                let point = c.content.track_kind().is_constraint();
                if c.end_secs < c.start_secs || (!point && c.end_secs == c.start_secs) {
                    return Err(format!("{} must be after start_secs {}", at("end_secs"), c.start_secs));
                }
                // What the edits allow (and generating requires): one frame at least.
                if !point && c.end_secs - c.start_secs < MIN_CLIP_SECS - 1e-4 {
                    return Err(format!(
                        "{} is {} s after start_secs; a clip lasts at least {MIN_CLIP_SECS} s (one frame)",
                        at("end_secs"),
                        number(c.end_secs - c.start_secs)
                    ));
                }
                if let Some(w) = c.cfg {
                    check_range(&at("cfg"), w, 0.0, MAX_CFG, "")?;
                }
                if c.content.track_kind() != t.kind {
                    return Err(format!(
                        "{}: a {:?} clip on a {:?} track",
                        at("content"),
                        c.content.track_kind(),
                        t.kind
                    ));
                }
                match &c.content {
                    ClipContent::Text { .. } => {}
                    ClipContent::Audio { in_secs, gain, .. } => {
                        check_range(&at("in_secs"), *in_secs, 0.0, MAX_DURATION_SECS, "s")?;
                        check_range(&at("gain"), *gain, 0.0, MAX_GAIN, "")?;
                    }
                    ClipContent::Trajectory { points } => {
                        if points.len() < 2 {
                            return Err(format!(
                                "{} has {} point(s); a path needs at least two",
                                at("points"),
                                points.len()
                            ));
                        }
                        if points.len() > MAX_PATH_POINTS {
                            return Err(format!(
                                "{} has {} points; allowed: at most {MAX_PATH_POINTS}",
                                at("points"),
                                points.len()
                            ));
                        }
                        for (i, p) in points.iter().enumerate() {
                            for v in p {
                                check_range(&at(&format!("points[{i}]")), *v, -MAX_COORD_M, MAX_COORD_M, "m")?;
                            }
                        }
                    }
                    ClipContent::Waypoint { position, heading_deg } => {
                        for v in position {
                            check_range(&at("position"), *v, -MAX_COORD_M, MAX_COORD_M, "m")?;
                        }
                        if let Some(h) = heading_deg {
                            check_range(&at("heading_deg"), *h, -3600.0, 3600.0, "°")?;
                        }
                    }
                    ClipContent::Pose {
                        rotations,
                        root,
                        positions,
                        pin,
                    } => check_pose_clip(&at, rotations, root, positions, pin)?,
                    ClipContent::Effector { position, .. } => {
                        check_range(&at("position[0]"), position[0], -MAX_COORD_M, MAX_COORD_M, "m")?;
                        check_range(&at("position[1]"), position[1], -MAX_COORD_M, MAX_COORD_M, "m")?;
                        check_range(&at("position[2]"), position[2], -10.0, 10.0, "m")?;
                    }
                }
            }
        }
        Ok(())
    }

    /// Hands out an id never used in this document.
    pub fn fresh_id(&mut self) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        id
    }

    /// A project from a scene file's contents: one track per kind in use (text tracks
    /// split where prompts overlap, so no track holds overlapping clips).
    pub fn from_scene(scene: &Scene) -> Project {
        let mut p = Project {
            settings: Settings::from_scene(scene),
            tracks: Vec::new(),
            takes: Vec::new(),
            active_take: None,
            loop_region: None,
            next_id: 1,
            export: ExportSettings::default(),
        };
        for c in &scene.conditions {
            let content = ClipContent::from_condition_kind(&c.kind);
            let kind = content.track_kind();
            let id = ClipId(p.fresh_id());
            let clip = Clip {
                id,
                start_secs: c.start_secs,
                end_secs: c.end_secs,
                parts: c.parts.clone(),
                cfg: c.cfg,
                content,
            };
            let free = p.tracks.iter().position(|t| {
                t.kind == kind
                    && t.clips
                        .iter()
                        .all(|o| o.end_secs <= clip.start_secs || o.start_secs >= clip.end_secs)
            });
            let index = match free {
                Some(i) => i,
                None => {
                    let tid = TrackId(p.fresh_id());
                    let n = p.tracks.iter().filter(|t| t.kind == kind).count();
                    let name = if n == 0 {
                        kind.name().to_string()
                    } else {
                        format!("{} {}", kind.name(), n + 1)
                    };
                    p.tracks.push(Track {
                        id: tid,
                        name,
                        kind,
                        muted: false,
                        clips: Vec::new(),
                    });
                    p.tracks.len() - 1
                }
            };
            p.tracks[index].clips.push(clip);
        }
        for kind in [TrackKind::Text, TrackKind::Audio, TrackKind::Trajectory] {
            if !p.tracks.iter().any(|t| t.kind == kind) {
                let id = TrackId(p.fresh_id());
                p.tracks.push(Track {
                    id,
                    name: kind.name().to_string(),
                    kind,
                    muted: false,
                    clips: Vec::new(),
                });
            }
        }
        p.tracks.sort_by_key(|t| t.kind.order());
        p
    }

    /// The scene the sampler runs, with the clip behind each condition (same order).
    /// Muted tracks are left out.
    pub fn to_scene(&self) -> (Scene, Vec<ClipId>) {
        let mut scene = Scene::new(self.settings.duration_secs);
        let s = &self.settings;
        scene.seed = s.seed;
        scene.steps = s.steps;
        scene.variant = s.variant;
        scene.step_rule = s.step_rule;
        scene.sampler = s.sampler;
        scene.transition = s.transition;
        scene.transition_secs = s.transition_secs;
        scene.gamma = s.gamma;
        scene.cfg = s.cfg.clone();
        scene.trajectory_guidance = s.trajectory_guidance;
        scene.smoothing_hz = s.smoothing_hz;
        scene.foot_cleanup = s.foot_cleanup;
        scene.looped = s.looped;
        scene.retrieval = s.retrieval;
        scene.speech_model = s.speech_model.clone();
        let mut clips: Vec<&Clip> = self
            .tracks
            .iter()
            .filter(|t| !t.muted)
            .flat_map(|t| t.clips.iter())
            .collect();
        // Earlier start first: the paper's tie rule (equal parts → earlier start wins)
        // then does not depend on which track a clip sits on.
        clips.sort_by(|a, b| a.start_secs.total_cmp(&b.start_secs).then(a.id.cmp(&b.id)));
        let mut ids = Vec::with_capacity(clips.len());
        for c in clips {
            let kind = c.content.to_condition_kind();
            scene.conditions.push(SceneCondition {
                kind,
                start_secs: c.start_secs,
                end_secs: c.end_secs,
                parts: c.parts.clone(),
                cfg: c.cfg,
            });
            ids.push(c.id);
        }
        (scene, ids)
    }

    pub fn track(&self, id: TrackId) -> Option<&Track> {
        self.tracks.iter().find(|t| t.id == id)
    }

    pub fn track_mut(&mut self, id: TrackId) -> Option<&mut Track> {
        self.tracks.iter_mut().find(|t| t.id == id)
    }

    /// The clip and the track it sits on.
    pub fn clip(&self, id: ClipId) -> Option<(&Track, &Clip)> {
        self.tracks
            .iter()
            .find_map(|t| t.clips.iter().find(|c| c.id == id).map(|c| (t, c)))
    }

    pub fn clip_mut(&mut self, id: ClipId) -> Option<&mut Clip> {
        self.tracks
            .iter_mut()
            .find_map(|t| t.clips.iter_mut().find(|c| c.id == id))
    }

    pub fn take(&self, id: TakeId) -> Option<&Take> {
        self.takes.iter().find(|t| t.id == id)
    }

    /// The take the viewport shows.
    pub fn active_take(&self) -> Option<&Take> {
        self.active_take.and_then(|id| self.take(id))
    }

    /// Every clip edge, for snapping.
    pub fn clip_edges(&self) -> Vec<(ClipId, f32)> {
        self.tracks
            .iter()
            .flat_map(|t| t.clips.iter())
            .flat_map(|c| [(c.id, c.start_secs), (c.id, c.end_secs)])
            .collect()
    }

    /// Turns clip audio paths (and the export rig) into absolute ones, relative to `base`.
    pub fn absolutize_paths(&mut self, base: &Path) {
        if let Some(dir) = &mut self.settings.speech_model {
            if dir.is_relative() {
                *dir = base.join(&*dir);
            }
        }
        if let Some(rig) = &mut self.export.rig {
            if rig.is_relative() {
                *rig = base.join(&*rig);
            }
        }
        for c in self.tracks.iter_mut().flat_map(|t| t.clips.iter_mut()) {
            if let ClipContent::Audio { file, .. } = &mut c.content {
                if file.is_relative() {
                    *file = base.join(&*file);
                }
            }
        }
    }
}

/// `path` relative to the folder `base` where it can be (`..` steps allowed), else as
/// it is: projects then move with their audio.
pub fn relative_path(path: &Path, base: &Path) -> PathBuf {
    use std::path::Component;
    if !path.is_absolute() || !base.is_absolute() {
        return path.to_path_buf();
    }
    let p: Vec<Component> = path.components().collect();
    let b: Vec<Component> = base.components().collect();
    let common = p.iter().zip(&b).take_while(|(x, y)| x == y).count();
    // Only the root in common: an absolute path is clearer.
    if common <= 1 {
        return path.to_path_buf();
    }
    let mut out = PathBuf::new();
    for _ in common..b.len() {
        out.push("..");
    }
    for c in &p[common..] {
        out.push(c.as_os_str());
    }
    out
}

/// A pose key's joints against [`crate::limits`] (`at` names a field of the clip).
fn check_pose_clip(
    at: &dyn Fn(&str) -> String,
    rotations: &[[f32; 4]],
    root: &Option<[f32; 3]>,
    positions: &[[f32; 3]],
    pin: &crate::moco::scene::PosePin,
) -> Result<(), String> {
    use crate::limits::*;
    let n = crate::body::BODY_JOINT_COUNT;
    if *pin != crate::moco::scene::PosePin::Rotations && positions.len() != n {
        return Err(format!(
            "{} has {} joints; pinning positions needs one per body joint ({n}): pin the pose at the playhead again",
            at("positions"),
            positions.len()
        ));
    }
    for (i, p) in positions.iter().enumerate() {
        check_range(&at(&format!("positions[{i}][0]")), p[0], -MAX_COORD_M, MAX_COORD_M, "m")?;
        check_range(&at(&format!("positions[{i}][1]")), p[1], -MAX_COORD_M, MAX_COORD_M, "m")?;
        check_range(&at(&format!("positions[{i}][2]")), p[2], -10.0, 10.0, "m")?;
    }
    // A key holds the body joints (the editor's keys and scenes' do).
    if *pin != crate::moco::scene::PosePin::Positions && rotations.len() != n {
        return Err(format!(
            "{} has {} joints; a pose key has one per body joint ({})",
            at("rotations"),
            rotations.len(),
            crate::body::BODY_JOINT_COUNT
        ));
    }
    for (i, q) in rotations.iter().enumerate() {
        for v in q {
            // Unit quaternions; a little slack for rounding in hand edits.
            check_range(&at(&format!("rotations[{i}]")), *v, -1.01, 1.01, "")?;
        }
        // The same slack as the scene check, which generating applies.
        let n2: f32 = q.iter().map(|x| x * x).sum();
        if (n2 - 1.0).abs() >= 0.05 {
            return Err(format!(
                "{} is not a unit quaternion (x, y, z, w; its length is {:.3})",
                at(&format!("rotations[{i}]")),
                n2.sqrt()
            ));
        }
    }
    if let Some(r) = root {
        check_range(&at("root[0]"), r[0], -MAX_COORD_M, MAX_COORD_M, "m")?;
        check_range(&at("root[1]"), r[1], -MAX_COORD_M, MAX_COORD_M, "m")?;
        // Height, as the scene check: a pelvis at most 10 m up or down.
        check_range(&at("root[2]"), r[2], -10.0, 10.0, "m")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_paths_step_up_and_down() {
        assert_eq!(
            relative_path(Path::new("/a/b/speech/x.wav"), Path::new("/a/b")),
            PathBuf::from("speech/x.wav")
        );
        assert_eq!(
            relative_path(Path::new("/a/c/x.wav"), Path::new("/a/b/p")),
            PathBuf::from("../../c/x.wav")
        );
        assert_eq!(
            relative_path(Path::new("/x/y.wav"), Path::new("/a/b")),
            PathBuf::from("/x/y.wav")
        );
    }

    #[test]
    fn scene_round_trip_keeps_conditions() {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/demo.scene.json")).unwrap();
        let scene: Scene = serde_json::from_str(&text).unwrap();
        let p = Project::from_scene(&scene);
        // Two text prompts overlap nowhere, so one text track suffices.
        assert_eq!(p.tracks.iter().filter(|t| t.kind == TrackKind::Text).count(), 1);
        let (back, ids) = p.to_scene();
        assert_eq!(ids.len(), scene.conditions.len());
        let mut want = scene.conditions.clone();
        want.sort_by(|a, b| a.start_secs.total_cmp(&b.start_secs));
        assert_eq!(back.conditions, want);
        assert_eq!(back.seed, 7);
        // The demo is a version-4 scene: the fast sampler at its own steps.
        assert_eq!(
            (back.sampler, back.steps),
            (crate::moco::scene::Sampler::Dpmpp, crate::moco::scene::FAST_STEPS)
        );
    }
}
