//! The motion library: excerpts of real captures with their captions' embeddings, for
//! retrieval-augmented sampling. A text clip whose prompt is near a caption draws on
//! that caption's capture: its early, high-noise denoising steps are pulled towards the
//! capture (SDEdit's structure-from-a-guide, ReMoDiffuse's retrieval), the later steps
//! are the denoisers' own, so the action comes from 10 h of real motion while the
//! timeline's seams, paths, keys, speech and style stay the model's work.
//!
//! The shipped library (`models/library/`) holds the CMU train split only (free for
//! all uses), never a validation or test trial: the benchmarks stay held out. Motions
//! are kept at 10 fps as int8 quaternions (high-noise steps see nothing finer), about
//! 100 bytes a frame; re-encoded into body features at 20 fps when drawn.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::{Quat, Vec3};
use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};

use super::MocoError;
use crate::body::skeleton::{BODY_JOINT_COUNT, JOINT_COUNT};
use crate::body::Skeleton;
use crate::encode::text::{TextEncoder, TEXT_DIM};
use crate::motion::dataset::Shard;
use crate::motion::features::{decode_body, encode_body_on_ground, Placement, BODY_DIM, FEATURE_FPS};
use crate::motion::{Motion, EXPRESSION_COUNT};

/// Frame rate the shipped library stores its motions at (`--fps`).
pub const LIBRARY_FPS: f32 = 10.0;
/// Longest excerpt kept of a capture (its middle), in seconds: long enough that the
/// aligner can find where in a whole-trial capture its caption happens.
pub const MAX_EXCERPT_SECS: f32 = 20.0;
/// Below this cosine similarity between prompt and the nearest caption, nothing is
/// drawn on: the prompt is the model's alone.
pub const MIN_SIMILARITY: f32 = 0.6;
/// From this similarity up a capture pulls with the scene's full `retrieval`; between
/// [`MIN_SIMILARITY`] and it, proportionally less (a loose match only nudges).
pub const FULL_SIMILARITY: f32 = 0.75;
/// Captures whose caption is within this of the best similarity are equally good
/// candidates; the seed picks among them (different seeds, different takes).
const NEAR_MARGIN: f32 = 0.1;
/// At most this many candidates per prompt.
const MAX_CANDIDATES: usize = 8;
/// Taken off the similarity of a phrase of a segmented description (CMU clips named
/// `trial@k`): its segment matches its phrase only about half the time
/// (docs/benchmarks/vocabulary/caption_alignment.json: 55 %), a whole trial's caption
/// describes the whole trial.
const SEGMENT_PENALTY: f32 = 0.08;
/// Taken off the similarity of a caption that names the other side than the prompt
/// ("left" for "right", or one side for "both"): the sentence embedding barely tells
/// them apart.
const WRONG_SIDE_PENALTY: f32 = 0.15;
/// The library file inside its folder.
pub const LIBRARY_FILE: &str = "library.safetensors";
const FORMAT_VERSION: &str = "1";
/// Largest library file read (the shipped one is ~15 MB).
const MAX_LIBRARY_BYTES: u64 = 1 << 30;
/// The library's own text–motion model (an evaluator trained apart from the benchmarks'
/// judge), in this subfolder: it finds where in a capture its caption happens.
pub const ALIGNER_DIR: &str = "aligner";
/// Windows of a capture are tried every this many frames at [`FEATURE_FPS`] (0.5 s).
const ALIGN_STRIDE: usize = 10;
/// Captures whose best window matches the prompt this much worse (cosine in the
/// aligner's space) than the best capture's are not drawn: their caption is near the
/// prompt but their motion is not.
const ALIGN_MARGIN: f32 = 0.15;

/// One capture excerpt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LibraryClip {
    /// Trial name in its source (e.g. CMU `05_02@1`, the second phrase of trial 05_02).
    pub name: String,
    /// First frame in the library's frame arrays.
    pub offset: usize,
    /// Frames at the library's `fps`.
    pub frames: usize,
}

/// What a prompt drew on.
#[derive(Clone, Debug, PartialEq)]
pub struct Reference {
    pub caption: String,
    pub clip: String,
    /// The capture mirrored left–right (its caption's left/right swapped).
    pub mirrored: bool,
    pub similarity: f32,
    /// Where the excerpt drawn starts in the capture, seconds.
    pub from_secs: f32,
    /// Raw body features at [`FEATURE_FPS`], `frames × 205`: the window of the capture
    /// that was drawn, at most as long as the clip that asked.
    pub body: Vec<f32>,
}

/// A capture a prompt could draw on ([`MotionLibrary::candidates`]).
#[derive(Clone, Debug)]
pub struct Candidate {
    /// Index into [`MotionLibrary::captions`] of its nearest caption.
    pub caption: usize,
    /// Index into [`MotionLibrary::clips`].
    pub clip: usize,
    pub mirrored: bool,
    /// The caption's similarity to the prompt (sides penalised).
    pub similarity: f32,
    /// The similarity less the penalty of a segment of a multi-action label.
    pub score: f32,
    /// Start of the window drawn, frames at [`FEATURE_FPS`].
    pub start: usize,
    /// The aligner's cosine of that window and the prompt (`None`: no aligner).
    pub fit: Option<f32>,
    /// Whether the draw keeps it among those the seed picks from.
    pub kept: bool,
    /// The whole excerpt, raw body features at [`FEATURE_FPS`].
    pub body: Vec<f32>,
}

impl Candidate {
    /// The window drawn for a clip of `frames` frames (shorter where the excerpt is).
    pub fn window(&self, frames: usize) -> &[f32] {
        let have = self.body.len() / BODY_DIM;
        let start = self.start.min(have);
        let len = frames.max(1).min(have - start);
        &self.body[start * BODY_DIM..(start + len) * BODY_DIM]
    }
}

/// Which side of the body a text names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Side {
    Left,
    Right,
    /// "both" (hands, feet, legs): neither side alone.
    Both,
}

fn side_of(text: &str) -> Option<Side> {
    let words: Vec<String> = text
        .split(|c: char| !c.is_alphanumeric())
        .map(str::to_lowercase)
        .collect();
    let has = |w: &str| words.iter().any(|x| x == w);
    match (has("left"), has("right"), has("both")) {
        (true, false, false) => Some(Side::Left),
        (false, true, false) => Some(Side::Right),
        (_, _, true) | (true, true, _) => Some(Side::Both),
        _ => None,
    }
}

/// Whether a caption naming `caption` contradicts a prompt naming `prompt`: the other
/// side alone, or one side alone where both were asked for.
fn sides_clash(prompt: Side, caption: Option<Side>) -> bool {
    matches!(
        (prompt, caption),
        (Side::Left, Some(Side::Right))
            | (Side::Right, Some(Side::Left))
            | (Side::Both, Some(Side::Left | Side::Right))
    )
}

impl Reference {
    /// The share of the scene's `retrieval` this capture pulls with: full from
    /// [`FULL_SIMILARITY`], down to none at [`MIN_SIMILARITY`].
    pub fn strength(&self) -> f32 {
        ((self.similarity - MIN_SIMILARITY) / (FULL_SIMILARITY - MIN_SIMILARITY)).clamp(0.0, 1.0)
    }
}

impl Reference {
    /// What it was, without the motion: for reports and the inspector.
    pub fn drawn(&self, condition: usize) -> Drawn {
        Drawn {
            condition,
            caption: self.caption.clone(),
            clip: self.clip.clone(),
            mirrored: self.mirrored,
            similarity: self.similarity,
            from_secs: self.from_secs,
        }
    }
}

/// Which capture a text condition drew on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Drawn {
    /// Index of the condition in the scene.
    pub condition: usize,
    pub caption: String,
    pub clip: String,
    pub mirrored: bool,
    pub similarity: f32,
    /// Where the excerpt starts in the capture, seconds.
    #[serde(default)]
    pub from_secs: f32,
}

/// Captions, their embeddings and the captured motions they describe.
pub struct MotionLibrary {
    pub path: PathBuf,
    /// Frame rate of the stored motions.
    pub fps: f32,
    /// Distinct captions.
    pub captions: Vec<String>,
    /// `captions × 384` unit embeddings.
    embeddings: Vec<f32>,
    /// (caption, clip, mirrored): which capture each caption describes, and how.
    entries: Vec<(usize, usize, bool)>,
    pub clips: Vec<LibraryClip>,
    /// `frames × 22` body-joint rotations.
    rotations: Vec<Quat>,
    /// Pelvis position per frame (metres, ground at z = 0).
    root: Vec<Vec3>,
    /// Where the captures come from and their licence.
    pub source: String,
    /// Captions the shipped T2M was trained on that the library holds no capture of
    /// (Bandai's), text only: a prompt nearer one of them than any capture's caption is
    /// the model's own to make (its styles, its actions).
    pub known_captions: Vec<String>,
    known_embeddings: Vec<f32>,
    /// Text–motion model choosing among captures and their windows ([`ALIGNER_DIR`]);
    /// without it a capture's middle is drawn.
    pub aligner: Option<crate::model::evaluator::Evaluator>,
}

fn invalid(path: &Path, message: impl std::fmt::Display) -> MocoError {
    MocoError::Scene(format!(
        "{}: {message}; rebuild it with `moco dataset library --out {}`",
        path.display(),
        path.parent().map(|p| p.display().to_string()).unwrap_or_default()
    ))
}

impl MotionLibrary {
    /// Loads `dir/library.safetensors`; `Ok(None)` when the folder has no library.
    pub fn load(dir: &Path) -> Result<Option<MotionLibrary>, MocoError> {
        let path = dir.join(LIBRARY_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let bytes = crate::fsio::read_limited(&path, MAX_LIBRARY_BYTES).map_err(|e| MocoError::Scene(e.to_string()))?;
        let mut lib = Self::parse(&bytes, &path)?;
        let aligner = dir.join(ALIGNER_DIR);
        if aligner.exists() {
            lib.aligner = Some(crate::model::evaluator::Evaluator::load(&aligner).map_err(|e| {
                MocoError::Scene(format!(
                    "{e} (the motion library's aligner; remove {} to draw captures' middles instead)",
                    aligner.display()
                ))
            })?);
        }
        Ok(Some(lib))
    }

    fn parse(bytes: &[u8], path: &Path) -> Result<MotionLibrary, MocoError> {
        let bad = |m: String| invalid(path, m);
        let (_, meta) =
            safetensors::SafeTensors::read_metadata(bytes).map_err(|e| bad(format!("not a library: {e}")))?;
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| bad(format!("not a library: {e}")))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        let field = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| bad(format!("no metadata field `{k}`")))
        };
        if field("version")? != FORMAT_VERSION {
            return Err(bad(format!(
                "format version {:?}, this build reads {FORMAT_VERSION}",
                field("version")?
            )));
        }
        let captions: Vec<String> =
            serde_json::from_str(&field("captions")?).map_err(|e| bad(format!("metadata `captions`: {e}")))?;
        let clips: Vec<LibraryClip> =
            serde_json::from_str(&field("clips")?).map_err(|e| bad(format!("metadata `clips`: {e}")))?;
        let source = field("source")?;
        let fps: f32 = field("fps")?
            .parse()
            .map_err(|_| bad("metadata `fps` is not a number".into()))?;
        if !(1.0..=120.0).contains(&fps) {
            return Err(bad(format!("fps {fps} is outside 1–120")));
        }
        let tensor = |name: &str, dtype: Dtype, shape: &[usize]| -> Result<&[u8], MocoError> {
            let t = st.tensor(name).map_err(|_| bad(format!("no tensor `{name}`")))?;
            if t.dtype() != dtype || t.shape() != shape {
                return Err(bad(format!(
                    "tensor `{name}` is {:?} {:?}, expected {dtype:?} {shape:?}",
                    t.dtype(),
                    t.shape()
                )));
            }
            Ok(t.data())
        };
        let n_entries = st
            .tensor("entries")
            .map(|t| t.shape().first().copied().unwrap_or(0))
            .unwrap_or(0);
        let frames: usize = clips.iter().map(|c| c.frames).sum();
        let f16s = |b: &[u8]| -> Vec<f32> {
            b.chunks_exact(2)
                .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect()
        };
        let embeddings = f16s(tensor("embeddings", Dtype::F16, &[captions.len(), TEXT_DIM])?);
        let known_captions: Vec<String> = match meta.get("known_captions") {
            Some(k) => serde_json::from_str(k).map_err(|e| bad(format!("metadata `known_captions`: {e}")))?,
            None => Vec::new(),
        };
        let known_embeddings = if known_captions.is_empty() {
            Vec::new()
        } else {
            f16s(tensor(
                "known_embeddings",
                Dtype::F16,
                &[known_captions.len(), TEXT_DIM],
            )?)
        };
        let raw_entries = tensor("entries", Dtype::I32, &[n_entries, 3])?;
        let mut entries = Vec::with_capacity(n_entries);
        for e in raw_entries.chunks_exact(12) {
            let v = |k: usize| i32::from_le_bytes([e[4 * k], e[4 * k + 1], e[4 * k + 2], e[4 * k + 3]]);
            let (c, k, m) = (v(0), v(1), v(2));
            if c < 0 || c as usize >= captions.len() || k < 0 || k as usize >= clips.len() || !(0..=1).contains(&m) {
                return Err(bad(format!("entry ({c}, {k}, {m}) names no caption or clip")));
            }
            entries.push((c as usize, k as usize, m == 1));
        }
        let mut next = 0;
        for c in &clips {
            if c.offset != next || c.frames == 0 {
                return Err(bad(format!("clip {} does not follow the one before it", c.name)));
            }
            next += c.frames;
        }
        let rotations: Vec<Quat> = tensor("rotations", Dtype::I8, &[frames, BODY_JOINT_COUNT, 4])?
            .chunks_exact(4)
            .map(|q| {
                let f = |b: u8| b as i8 as f32 / 127.0;
                let q = Quat::from_xyzw(f(q[0]), f(q[1]), f(q[2]), f(q[3]));
                if q.length_squared() > 1e-6 {
                    q.normalize()
                } else {
                    Quat::IDENTITY
                }
            })
            .collect();
        let root: Vec<Vec3> = crate::motion::dataset::f32_vec(tensor("root", Dtype::F32, &[frames, 3])?)
            .chunks_exact(3)
            .map(Vec3::from_slice)
            .collect();
        if embeddings.iter().chain(&known_embeddings).any(|v| !v.is_finite()) || root.iter().any(|v| !v.is_finite()) {
            return Err(bad("non-finite numbers".into()));
        }
        Ok(MotionLibrary {
            path: path.to_path_buf(),
            fps,
            captions,
            embeddings,
            entries,
            clips,
            rotations,
            root,
            source,
            known_captions,
            known_embeddings,
            aligner: None,
        })
    }

    /// Captions and their similarity to `query` (a unit text embedding), best first.
    pub fn nearest_captions(&self, queries: &[Vec<f32>], n: usize) -> Vec<(f32, &str)> {
        let mut v: Vec<(f32, &str)> = self
            .similarities(queries)
            .into_iter()
            .zip(&self.captions)
            .map(|(s, c)| (s, c.as_str()))
            .collect();
        v.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(b.1)));
        v.truncate(n);
        v
    }

    fn similarities(&self, queries: &[Vec<f32>]) -> Vec<f32> {
        max_cosines(&self.embeddings, queries)
    }

    /// The caption the model knows best near `prompt` (its text and embedding), with the
    /// similarity the draw compares (sides penalised alike).
    pub fn nearest_known(&self, prompt: &str, queries: &[Vec<f32>]) -> Option<(f32, &str)> {
        let mut sims = max_cosines(&self.known_embeddings, queries);
        penalise_sides(prompt, &mut sims, &self.known_captions);
        sims.iter()
            .zip(&self.known_captions)
            .max_by(|a, b| a.0.total_cmp(b.0))
            .map(|(s, c)| (*s, c.as_str()))
    }

    /// The capture a prompt draws on for a clip of `frames` frames at [`FEATURE_FPS`],
    /// the seed and `salt` choosing among the equally near; `None` when no caption is
    /// near enough. `queries`: the unit embeddings of the prompt's [`query_variants`],
    /// the prompt's own first; a caption's similarity is its best over them.
    pub fn draw(&self, prompt: &str, queries: &[Vec<f32>], seed: u64, salt: u64, frames: usize) -> Option<Reference> {
        let cands = self.candidates(prompt, queries, frames)?;
        let kept: Vec<&Candidate> = cands.iter().filter(|c| c.kept).collect();
        if kept.is_empty() {
            return None;
        }
        let c = kept[draw_order(&kept, salt)[(seed % kept.len() as u64) as usize]];
        Some(Reference {
            caption: self.captions[c.caption].clone(),
            clip: self.clips[c.clip].name.clone(),
            mirrored: c.mirrored,
            similarity: c.similarity,
            from_secs: c.start as f32 / FEATURE_FPS,
            body: c.window(frames).to_vec(),
        })
    }

    /// Every capture a prompt could draw on for a clip of `frames` frames, best caption
    /// first, with the window the aligner chose in each and whether the draw keeps it
    /// (the seed picks among the kept); `None` when no caption is near enough or the
    /// model's own captions are nearer. What [`MotionLibrary::draw`] decides, laid open
    /// for `moco eval vocabulary --library-only`.
    pub fn candidates(&self, prompt: &str, queries: &[Vec<f32>], frames: usize) -> Option<Vec<Candidate>> {
        let query = queries.first()?;
        let mut sims = self.similarities(queries);
        penalise_sides(prompt, &mut sims, &self.captions);
        let best = sims.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        if best.is_nan() || best < MIN_SIMILARITY {
            return None;
        }
        if self.nearest_known(prompt, queries).is_some_and(|(k, _)| k > best) {
            return None;
        }
        let score = |c: usize, k: usize| {
            sims[c]
                - if self.clips[k].name.contains('@') {
                    SEGMENT_PENALTY
                } else {
                    0.0
                }
        };
        let top = self
            .entries
            .iter()
            .map(|&(c, k, _)| score(c, k))
            .fold(f32::NEG_INFINITY, f32::max);
        let mut near: Vec<(f32, usize, usize, bool)> = self
            .entries
            .iter()
            .filter(|&&(c, k, _)| score(c, k) >= top - NEAR_MARGIN)
            .map(|&(c, k, m)| (score(c, k), c, k, m))
            .collect();
        near.sort_by(|a, b| b.0.total_cmp(&a.0).then((a.2, a.3, a.1).cmp(&(b.2, b.3, b.1))));
        // One candidate per capture and orientation, its best caption.
        let mut seen = std::collections::HashSet::new();
        near.retain(|&(_, _, k, m)| seen.insert((k, m)));
        near.truncate(MAX_CANDIDATES);
        let frames = frames.max(1);
        let mut cands: Vec<Candidate> = near
            .iter()
            .map(|&(score, c, k, m)| {
                let body = self.body_features(k, m);
                Candidate {
                    caption: c,
                    clip: k,
                    mirrored: m,
                    similarity: sims[c],
                    score,
                    // Without the aligner, each capture's middle.
                    start: (body.len() / BODY_DIM).saturating_sub(frames) / 2,
                    fit: None,
                    kept: true,
                    body,
                }
            })
            .collect();
        // With the aligner, each capture's best window, and only the captures whose
        // best window is near the best capture's.
        let bodies: Vec<&[f32]> = cands.iter().map(|c| c.body.as_slice()).collect();
        if let Some(fit) = self
            .aligner
            .as_ref()
            .and_then(|a| self.align(a, query, &bodies, frames))
        {
            let best_fit = fit.iter().map(|f| f.1).fold(f32::NEG_INFINITY, f32::max);
            for (c, &(start, cos)) in cands.iter_mut().zip(&fit) {
                c.start = start;
                c.fit = Some(cos);
                c.kept = cos >= best_fit - ALIGN_MARGIN;
            }
        }
        Some(cands)
    }

    /// Per candidate (its body features), the start of its window of `frames` that the
    /// aligner finds nearest the prompt, and that window's cosine; `None` if the aligner
    /// fails (its error goes to the log: the draw then falls back to middles).
    fn align(
        &self,
        aligner: &crate::model::evaluator::Evaluator,
        query: &[f32],
        cands: &[&[f32]],
        frames: usize,
    ) -> Option<Vec<(usize, f32)>> {
        let text = match aligner.embed_texts(&[query.to_vec()]) {
            Ok(mut t) => t.pop()?,
            Err(e) => {
                tracing::warn!("motion library aligner: {e}");
                return None;
            }
        };
        let min = aligner.net.config.min_frames.max(1);
        let mut starts: Vec<(usize, usize)> = Vec::new();
        let mut crops: Vec<&[f32]> = Vec::new();
        for (i, body) in cands.iter().enumerate() {
            let have = body.len() / BODY_DIM;
            let len = frames.min(have);
            if len < min {
                // Too short to judge: its whole self, scored alike.
                starts.push((i, 0));
                crops.push(*body);
                continue;
            }
            let last = have - len;
            let mut s = 0;
            loop {
                starts.push((i, s));
                crops.push(&body[s * BODY_DIM..(s + len) * BODY_DIM]);
                if s == last {
                    break;
                }
                s = (s + ALIGN_STRIDE).min(last);
            }
        }
        let embs = match aligner.embed_motions(&crops) {
            Ok(e) => e,
            Err(e) => {
                tracing::warn!("motion library aligner: {e}");
                return None;
            }
        };
        let mut fit = vec![(0usize, f32::NEG_INFINITY); cands.len()];
        for (&(i, s), e) in starts.iter().zip(&embs) {
            let cos: f32 = e.iter().zip(&text).map(|(a, b)| a * b).sum();
            if cos > fit[i].1 {
                fit[i] = (s, cos);
            }
        }
        Some(fit)
    }

    /// The motion of clip `k` at the library's rate (pelvis at its captured place).
    pub fn motion(&self, k: usize, mirrored: bool) -> Motion {
        let c = &self.clips[k];
        let mut local_rotations = vec![Quat::IDENTITY; c.frames * JOINT_COUNT];
        for f in 0..c.frames {
            let src = &self.rotations[(c.offset + f) * BODY_JOINT_COUNT..(c.offset + f + 1) * BODY_JOINT_COUNT];
            local_rotations[f * JOINT_COUNT..f * JOINT_COUNT + BODY_JOINT_COUNT].copy_from_slice(src);
        }
        let m = Motion {
            fps: self.fps,
            local_rotations,
            root_translation: self.root[c.offset..c.offset + c.frames].to_vec(),
            expressions: vec![0.0; c.frames * EXPRESSION_COUNT],
            has_details: false,
        };
        if mirrored {
            m.mirrored()
        } else {
            m
        }
    }

    /// Clip `k` as raw body features at [`FEATURE_FPS`].
    pub fn body_features(&self, k: usize, mirrored: bool) -> Vec<f32> {
        let m = self.motion(k, mirrored).resampled(FEATURE_FPS);
        encode_body_on_ground(&m, &Skeleton::rest(), Some(0.0)).0
    }
}

/// Per row of `rows`, its best cosine similarity over `queries`.
fn max_cosines(rows: &[f32], queries: &[Vec<f32>]) -> Vec<f32> {
    let mut best = vec![f32::NEG_INFINITY; rows.len() / TEXT_DIM];
    for q in queries {
        for (b, c) in best.iter_mut().zip(cosines(rows, q)) {
            *b = b.max(c);
        }
    }
    best
}

/// Subjects a prompt may open with ("the man", "she", "an old woman"): captions say "a
/// person" or nothing, and MiniLM weighs the subject words about as much as the action
/// ("the man takes a seat" is 0.58 from "a person sits", "a person takes a seat" 0.78).
const SUBJECT_NOUNS: &[&str] = &[
    "man",
    "woman",
    "person",
    "guy",
    "girl",
    "boy",
    "human",
    "character",
    "actor",
    "actress",
    "figure",
    "child",
    "kid",
    "lady",
    "gentleman",
    "dancer",
    "athlete",
    "player",
    "subject",
    "people",
    "men",
    "women",
    "soldier",
];
const SUBJECT_PRONOUNS: &[&str] = &["he", "she", "they", "someone", "somebody", "it", "i", "you"];

/// The texts a prompt is matched to captions by: itself, and its action after "a
/// person" in place of whatever subject it names (or none).
pub fn query_variants(prompt: &str) -> Vec<String> {
    let own = prompt.trim().to_string();
    let lower = own.to_lowercase();
    let words: Vec<&str> = lower.split_whitespace().collect();
    let rest_from = match words.as_slice() {
        [w, ..] if SUBJECT_PRONOUNS.contains(&w.trim_matches(|c: char| !c.is_alphanumeric())) => 1,
        [d, rest @ ..] if ["the", "a", "an", "this", "that", "our", "my"].contains(d) => rest
            .iter()
            .take(3)
            .position(|w| SUBJECT_NOUNS.contains(&w.trim_matches(|c: char| !c.is_alphanumeric())))
            .map_or(0, |i| i + 2),
        [n, ..] if SUBJECT_NOUNS.contains(n) => 1,
        _ => 0,
    };
    let rest = words[rest_from.min(words.len())..].join(" ");
    let mut out = vec![own];
    // Words to say of a person: "a person" before emoji or digits alone would match
    // every "a person …" caption on its own.
    if rest
        .split_whitespace()
        .any(|w| w.chars().filter(|c| c.is_alphabetic()).count() >= 2)
    {
        let v = format!("a person {rest}");
        if v != out[0].to_lowercase() {
            out.push(v);
        }
    }
    out
}

/// The unit embeddings of `prompt`'s [`query_variants`], its own first: what
/// [`MotionLibrary::draw`] matches captions against.
pub fn query_embeddings(text: &TextEncoder, prompt: &str) -> Result<Vec<Vec<f32>>, crate::encode::EncodeError> {
    let variants = query_variants(prompt);
    text.embed_batch(&variants.iter().map(String::as_str).collect::<Vec<_>>())
}

/// Cosine similarity of `query` to each row of `rows` (unit rows, `n × 384`).
fn cosines(rows: &[f32], query: &[f32]) -> Vec<f32> {
    if query.len() != TEXT_DIM {
        return vec![f32::NEG_INFINITY; rows.len() / TEXT_DIM];
    }
    let qn = query.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
    rows.chunks_exact(TEXT_DIM)
        .map(|e| e.iter().zip(query).map(|(a, b)| a * b).sum::<f32>() / qn)
        .collect()
}

/// Captions whose side contradicts `prompt`'s lose [`WRONG_SIDE_PENALTY`].
fn penalise_sides(prompt: &str, sims: &mut [f32], captions: &[String]) {
    if let Some(side) = side_of(prompt) {
        for (s, c) in sims.iter_mut().zip(captions) {
            if sides_clash(side, side_of(c)) {
                *s -= WRONG_SIDE_PENALTY;
            }
        }
    }
}

/// The order in which seeds 0, 1, 2, … draw the kept candidates: a shuffle (the salt's)
/// of the captures, each capture once, then their other orientations in the same
/// order. Consecutive seeds (variations) thus show different captures before a mirror
/// of one already shown: a capture and its mirror are one action, two captures are two
/// chances that one shows it.
fn draw_order(kept: &[&Candidate], salt: u64) -> Vec<usize> {
    let key = splitmix(salt.wrapping_add(0x5eed));
    let mut order: Vec<usize> = (0..kept.len()).collect();
    order.sort_by_key(|&i| splitmix(key ^ splitmix(i as u64)));
    // Stable: within each round the shuffle's order stays.
    let mut seen = std::collections::HashSet::new();
    let round: Vec<usize> = order.iter().map(|&i| usize::from(!seen.insert(kept[i].clip))).collect();
    let mut ranked: Vec<(usize, usize)> = round.into_iter().zip(order).collect();
    ranked.sort_by_key(|&(r, _)| r);
    ranked.into_iter().map(|(_, i)| i).collect()
}

/// The salt a text clip's draw is made with: its prompt and its first frame, not its
/// index, so inserting a clip elsewhere leaves this one's capture as it was.
pub fn draw_salt(prompt: &str, start_frame: usize) -> u64 {
    crate::fsio::content_hash(prompt.as_bytes()) ^ start_frame as u64
}

/// A 64-bit mix (splitmix64's finaliser): a seed's pick that does not follow its bits.
fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[derive(clap::Args, Debug, Clone)]
pub struct LibraryArgs {
    /// Folder of shards from `moco dataset build` (default ~/.cache/moco-studio/shards).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// The library folder to write (e.g. models/library).
    #[arg(long)]
    pub out: PathBuf,
    /// Source shard (its train split only is read).
    #[arg(long, default_value = "cmu")]
    pub source: String,
    /// Longest excerpt kept of each capture (its middle), in seconds.
    #[arg(long, default_value_t = MAX_EXCERPT_SECS)]
    pub max_secs: f32,
    /// Frame rate the motions are stored at (the denoisers' 20 fps is restored on use).
    #[arg(long, default_value_t = LIBRARY_FPS)]
    pub fps: f32,
    /// Sources whose train captions the shipped T2M knows, stored as text only: a prompt
    /// nearer one of them than any capture is left to the model (empty: none).
    #[arg(long, value_delimiter = ',', default_value = "bandai")]
    pub known: Vec<String>,
    /// Instead of building: what each prompt (one per line of this file) draws on from
    /// the library in `--out`, and its nearest captions, as JSON.
    #[arg(long)]
    pub query: Option<PathBuf>,
}

/// `moco dataset library --query FILE`: per prompt, the capture seed 0 draws and the
/// five nearest captions.
pub fn query_library(args: &LibraryArgs, query: &Path, text: &TextEncoder) -> Result<serde_json::Value, MocoError> {
    let lib = MotionLibrary::load(&args.out)?
        .ok_or_else(|| MocoError::Scene(format!("{}: no {LIBRARY_FILE}", args.out.display())))?;
    let prompts = crate::fsio::read_text_limited(query, 1 << 20).map_err(|e| MocoError::Scene(e.to_string()))?;
    let mut rows = Vec::new();
    for p in prompts.lines().map(str::trim).filter(|l| !l.is_empty()) {
        let e = query_embeddings(text, p)?;
        let drawn = lib.draw(p, &e, 0, 0, (6.0 * FEATURE_FPS) as usize);
        rows.push(serde_json::json!({
            "prompt": p,
            "draws": drawn.map(|r| serde_json::json!({"clip": r.clip, "caption": r.caption, "similarity": r.similarity, "mirrored": r.mirrored, "from_secs": r.from_secs})),
            "model_knows": lib.nearest_known(p, &e).map(|(s, c)| serde_json::json!([c, s])),
            "nearest": lib.nearest_captions(&e, 5).iter().map(|(s, c)| serde_json::json!([c, s])).collect::<Vec<_>>(),
        }));
    }
    Ok(serde_json::Value::Array(rows))
}

/// What `moco dataset library` wrote.
#[derive(Debug, Serialize)]
pub struct LibrarySummary {
    pub clips: usize,
    pub captions: usize,
    pub entries: usize,
    pub minutes: f32,
    pub bytes: u64,
    pub wall_secs: f32,
}

/// One capture to put in a library: its body features at 20 fps and the captions of it
/// as captured and mirrored.
pub struct LibraryItem {
    pub name: String,
    /// Raw body features at [`FEATURE_FPS`], `frames × 205`.
    pub body: Vec<f32>,
    pub captions: Vec<String>,
    pub mirrored_captions: Vec<String>,
}

/// Builds the library from the train shard of `args.source`: the middle `max_secs` of
/// each unmirrored clip, its captions and its mirror's (left and right swapped).
pub fn build_library(args: &LibraryArgs, text: &TextEncoder) -> Result<LibrarySummary, MocoError> {
    let started = std::time::Instant::now();
    if !(args.max_secs.is_finite() && (1.0..=60.0).contains(&args.max_secs)) {
        return Err(MocoError::Scene(format!(
            "--max-secs {}: give 1 to 60 seconds",
            args.max_secs
        )));
    }
    let dir = args.data.clone().unwrap_or_else(crate::motion::dataset::default_shards);
    let shard_path = dir.join(format!("{}-train.safetensors", args.source));
    let shard =
        Shard::load(&shard_path).map_err(|e| MocoError::Scene(format!("{e}; run `moco dataset build` first")))?;
    let max_frames = (args.max_secs * FEATURE_FPS).round() as usize;
    let mirror_of: HashMap<&str, usize> = shard
        .clips
        .iter()
        .enumerate()
        .filter(|(_, c)| c.mirrored)
        .map(|(i, c)| (c.name.trim_end_matches("#mirror"), i))
        .collect();
    // Two-person captures are kept with the clauses of their own subject (the dataset's
    // `own_clauses`: "B kneels, comforts A" is subject B's "kneels"): the only kneels
    // in CMU are there. Left out, `moco eval vocabulary` passed 37 of 46 prompts and 30
    // of 39 other phrasings; kept, 38 and 32.
    let items: Vec<LibraryItem> = shard
        .clips
        .iter()
        .filter(|c| !c.mirrored && !c.captions.is_empty())
        .map(|c| {
            // The middle of a long capture: its first seconds are mostly the actor
            // standing ready, and a caption describes what happens in between.
            let frames = c.frames.min(max_frames);
            let first = c.frame_offset + (c.frames - frames) / 2;
            LibraryItem {
                name: c.name.clone(),
                body: shard.body[first * BODY_DIM..(first + frames) * BODY_DIM].to_vec(),
                captions: c.captions.clone(),
                mirrored_captions: mirror_of
                    .get(c.name.as_str())
                    .map(|&i| shard.clips[i].captions.clone())
                    .unwrap_or_default(),
            }
        })
        .collect();
    let source = format!(
        "{} train split of `moco dataset build` ({}): the middle {} s of each captured clip at {} fps",
        args.source,
        if args.source == "cmu" {
            "CMU Graphics Lab mocap, mocap.cs.cmu.edu, free for all uses; captions: CMU descriptions and KIT-ML sentences (Plappert et al. 2016)"
        } else {
            "see models/README.md for its licence"
        },
        args.max_secs,
        args.fps
    );
    let mut known: Vec<String> = Vec::new();
    for k in &args.known {
        let path = dir.join(format!("{k}-train.safetensors"));
        let shard = Shard::load(&path).map_err(|e| MocoError::Scene(format!("--known {k}: {e}")))?;
        known.extend(shard.clips.iter().flat_map(|c| c.captions.iter().cloned()));
    }
    known.sort();
    known.dedup();
    let bytes = library_bytes(&items, &known, text, args.fps, &source)
        .map_err(|e| MocoError::Scene(format!("{}: {e}", shard_path.display())))?;
    std::fs::create_dir_all(&args.out).map_err(|e| MocoError::Scene(format!("{}: {e}", args.out.display())))?;
    let out = args.out.join(LIBRARY_FILE);
    crate::fsio::write_atomic(&out, &bytes).map_err(|e| MocoError::Scene(e.to_string()))?;
    let lib = MotionLibrary::parse(&bytes, &out)?;
    Ok(LibrarySummary {
        clips: lib.clips.len(),
        captions: lib.captions.len(),
        entries: lib.entries.len(),
        minutes: lib.root.len() as f32 / lib.fps / 60.0,
        bytes: bytes.len() as u64,
        wall_secs: started.elapsed().as_secs_f32(),
    })
}

/// The library file of `items` and the model's `known` captions, motions stored at
/// `fps`, captions embedded by `text`.
pub fn library_bytes(
    items: &[LibraryItem],
    known: &[String],
    text: &TextEncoder,
    fps: f32,
    source: &str,
) -> Result<Vec<u8>, MocoError> {
    if !(fps.is_finite() && (1.0..=FEATURE_FPS).contains(&fps)) {
        return Err(MocoError::Scene(format!("--fps {fps}: give 1 to {FEATURE_FPS}")));
    }
    let mut captions: Vec<String> = Vec::new();
    let mut caption_id: HashMap<String, usize> = HashMap::new();
    let mut entries: Vec<(usize, usize, bool)> = Vec::new();
    let mut clips: Vec<LibraryClip> = Vec::new();
    let mut rotations: Vec<Quat> = Vec::new();
    let mut root: Vec<Vec3> = Vec::new();
    for item in items {
        let m = decode_body(&item.body, FEATURE_FPS, Placement::default()).resampled(fps);
        if m.frame_count() < 2 || item.captions.is_empty() {
            continue;
        }
        let k = clips.len();
        clips.push(LibraryClip {
            name: item.name.clone(),
            offset: root.len(),
            frames: m.frame_count(),
        });
        for f in 0..m.frame_count() {
            rotations.extend_from_slice(&m.frame_rotations(f)[..BODY_JOINT_COUNT]);
        }
        root.extend_from_slice(&m.root_translation);
        for (caps, mirrored) in [(&item.captions, false), (&item.mirrored_captions, true)] {
            for cap in caps {
                let id = *caption_id.entry(cap.clone()).or_insert_with(|| {
                    captions.push(cap.clone());
                    captions.len() - 1
                });
                entries.push((id, k, mirrored));
            }
        }
    }
    if clips.is_empty() {
        return Err(MocoError::Scene("no captioned clips of at least 2 frames".into()));
    }
    let embed = |texts: &[String]| -> Result<Vec<u8>, MocoError> {
        let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
        let mut out: Vec<u8> = Vec::with_capacity(texts.len() * TEXT_DIM * 2);
        for chunk in refs.chunks(256) {
            for e in text.embed_batch(chunk)? {
                out.extend(e.iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()));
            }
        }
        Ok(out)
    };
    let embeddings = embed(&captions)?;
    let known_embeddings = embed(known)?;
    let quant: Vec<u8> = rotations
        .iter()
        .flat_map(|q| {
            // One hemisphere, so the sign never flips between frames.
            let q = if q.w < 0.0 { -*q } else { *q };
            q.to_array()
                .map(|v| ((v * 127.0).round().clamp(-127.0, 127.0) as i8) as u8)
        })
        .collect();
    let root_bytes: Vec<u8> = root
        .iter()
        .flat_map(|v| v.to_array())
        .flat_map(f32::to_le_bytes)
        .collect();
    let entry_bytes: Vec<u8> = entries
        .iter()
        .flat_map(|&(c, k, m)| [c as i32, k as i32, m as i32])
        .flat_map(i32::to_le_bytes)
        .collect();
    let frames = root.len();
    fn view(dtype: Dtype, shape: Vec<usize>, data: &[u8]) -> Result<TensorView<'_>, MocoError> {
        TensorView::new(dtype, shape, data).map_err(|e| MocoError::Scene(format!("library tensor: {e}")))
    }
    let mut tensors = vec![
        (
            "embeddings",
            view(Dtype::F16, vec![captions.len(), TEXT_DIM], &embeddings)?,
        ),
        ("entries", view(Dtype::I32, vec![entries.len(), 3], &entry_bytes)?),
        ("rotations", view(Dtype::I8, vec![frames, BODY_JOINT_COUNT, 4], &quant)?),
        ("root", view(Dtype::F32, vec![frames, 3], &root_bytes)?),
    ];
    if !known.is_empty() {
        tensors.push((
            "known_embeddings",
            view(Dtype::F16, vec![known.len(), TEXT_DIM], &known_embeddings)?,
        ));
    }
    let mut meta = HashMap::new();
    meta.insert("version".to_string(), FORMAT_VERSION.to_string());
    let json_err = |e: serde_json::Error| MocoError::Scene(format!("library metadata: {e}"));
    meta.insert(
        "captions".to_string(),
        serde_json::to_string(&captions).map_err(json_err)?,
    );
    meta.insert("clips".to_string(), serde_json::to_string(&clips).map_err(json_err)?);
    meta.insert("source".to_string(), source.to_string());
    meta.insert("fps".to_string(), fps.to_string());
    if !known.is_empty() {
        meta.insert(
            "known_captions".to_string(),
            serde_json::to_string(known).map_err(json_err)?,
        );
    }
    let bytes = safetensors::serialize(tensors, Some(meta)).map_err(|e| MocoError::Scene(format!("library: {e}")))?;
    // The same captures give the same bytes (the metadata comes out of a HashMap).
    crate::motion::dataset::sorted_header(bytes).ok_or_else(|| MocoError::Scene("library: unreadable header".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sides_are_read_from_words_and_clash_only_when_they_contradict() {
        assert_eq!(side_of("wave the LEFT hand"), Some(Side::Left));
        assert_eq!(side_of("A person is waving the right hand."), Some(Side::Right));
        assert_eq!(side_of("raise both hands"), Some(Side::Both));
        assert_eq!(side_of("first left then right"), Some(Side::Both));
        // Words, not substrings: "bright" and "leftover" name no side.
        assert_eq!(side_of("a bright leftover walk"), None);
        assert!(sides_clash(Side::Left, Some(Side::Right)));
        assert!(sides_clash(Side::Both, Some(Side::Left)));
        assert!(!sides_clash(Side::Left, Some(Side::Left)));
        assert!(!sides_clash(Side::Left, Some(Side::Both)));
        assert!(!sides_clash(Side::Right, None));
    }

    #[test]
    fn the_pick_is_a_function_of_seed_and_salt() {
        assert_eq!(splitmix(42), splitmix(42));
        let picks: std::collections::HashSet<u64> = (0..64).map(|s| splitmix(s) % 6).collect();
        assert_eq!(picks.len(), 6, "64 seeds reach every one of 6 candidates");
    }
}
