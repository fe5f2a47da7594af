//! The models a scene is sampled with: the four denoisers and the encoders, each slot
//! loaded once and kept absent or broken-with-its-error until a scene needs it.

use std::path::{Path, PathBuf};

use candle_core::Device;

use super::library::MotionLibrary;
use super::scene::Sampler;
use super::MocoError;
use crate::encode::text::TextEncoder;
use crate::encode::vad::SileroVad;
use crate::model::checkpoint::{Checkpoint, Slot};
use crate::model::ModelError;
use crate::motion::features::body_layout;

/// The four denoisers and the encoders; each slot keeps why it is absent or broken
/// until a scene that needs it reports that.
pub struct Models {
    pub t2m: Slot,
    /// A few-step T2M distilled from `t2m` (`moco train --distill`), in `t2m_fast/`:
    /// DPM-Solver++ scenes at the steps it was distilled for run it instead of the
    /// teacher ([`Models::t2m_for`]); absent, they run the teacher.
    pub t2m_fast: Slot,
    pub s2g: Slot,
    /// A few-step S2G distilled from `s2g`, in `s2g_fast/` ([`Models::s2g_for`]).
    pub s2g_fast: Slot,
    pub t2v: Slot,
    pub s2d: Slot,
    /// A few-step S2D distilled from `s2d`, in `s2d_fast/` ([`Models::s2d_for`]).
    pub s2d_fast: Slot,
    pub text: Result<TextEncoder, crate::encode::EncodeError>,
    /// Absent: the energy VAD stands in (logged).
    pub vad: Option<SileroVad>,
    /// Captured excerpts text clips draw on (`library/`); absent or broken (logged),
    /// prompts are the model's alone.
    pub library: Option<MotionLibrary>,
    pub dir: PathBuf,
}

impl Models {
    /// Loads whatever of `dir/{t2m,s2g,t2v,s2d}` is there, and the encoders (from the
    /// data root); a model whose normalisation differs from T2M's is marked broken.
    pub fn load(dir: &Path) -> Models {
        let dev = Device::Cpu;
        let vad = SileroVad::load(&crate::encode::vad::default_weights())
            .map_err(|e| tracing::warn!("{e}; using the energy VAD"))
            .ok();
        let mut m = Models {
            t2m: Slot::load(&dir.join("t2m"), &dev),
            t2m_fast: Slot::load(&dir.join("t2m_fast"), &dev),
            s2g: Slot::load(&dir.join("s2g"), &dev),
            s2g_fast: Slot::load(&dir.join("s2g_fast"), &dev),
            t2v: Slot::load(&dir.join("t2v"), &dev),
            s2d: Slot::load(&dir.join("s2d"), &dev),
            s2d_fast: Slot::load(&dir.join("s2d_fast"), &dev),
            text: TextEncoder::load_default(),
            vad,
            library: MotionLibrary::load(&dir.join("library"))
                .map_err(|e| tracing::warn!("{e}; text clips draw on no captures"))
                .ok()
                .flatten(),
            dir: dir.to_path_buf(),
        };
        let (s2g, t2v, fast) = m.stats_mismatches();
        if let Some(e) = s2g {
            m.s2g = Slot::Broken(e);
        }
        if let Some(e) = t2v {
            m.t2v = Slot::Broken(e);
        }
        if let Some(e) = fast {
            m.t2m_fast = Slot::Broken(e);
        }
        // A student denoises in its teacher's normalisation: S2G's is T2M's (checked
        // above), S2D's its own.
        for (student, teacher, name) in [(&mut m.s2g_fast, &m.s2g, "S2G"), (&mut m.s2d_fast, &m.s2d, "S2D")] {
            if let (Some(st), Some(te)) = (student.get(), teacher.get()) {
                if !same_normalisation(st, te) {
                    *student = Slot::Broken(ModelError::file(
                        &st.dir,
                        format!(
                            "trained on a different normalisation than its teacher {}: distil it again from that {name} (`moco train --model {} --distill {}`)",
                            te.dir.display(),
                            name.to_lowercase(),
                            te.dir.display()
                        ),
                    ));
                }
            }
        }
        for (slot, name) in [(&m.t2m_fast, "T2M"), (&m.s2g_fast, "S2G"), (&m.s2d_fast, "S2D")] {
            if let Some(e) = slot.broken() {
                tracing::warn!("{e}; DPM-Solver++ scenes run the full {name}");
            }
        }
        m
    }

    /// These models with the speech-to-gesture model from `dir` instead (one the user
    /// trained, `moco train --model s2g`): its own folder, no few-step student, checked
    /// against T2M's normalisation like the shipped one. A folder that is absent or
    /// unusable is an error here, not a silent fall-back to the shipped model.
    pub fn with_speech_model(mut self, dir: &Path) -> Result<Models, MocoError> {
        let slot = Slot::load(dir, &Device::Cpu);
        match &slot {
            Slot::Loaded(c) if c.meta.model.kind != crate::model::denoiser::ModelKind::S2g => {
                return Err(MocoError::Scene(format!(
                    "{}: a {} checkpoint, not a speech-to-gesture (s2g) model",
                    dir.display(),
                    c.meta.model.kind.name()
                )))
            }
            Slot::Loaded(_) => {}
            Slot::Absent(_) => {
                return Err(MocoError::Scene(format!(
                    "{}: no config.json; point at a folder written by `moco train --model s2g --out DIR`",
                    dir.display()
                )))
            }
            Slot::Broken(e) => return Err(MocoError::Scene(e.to_string())),
        }
        self.s2g = slot;
        self.s2g_fast = Slot::Absent(dir.join("no_student"));
        if let (Some(e), _, _) = self.stats_mismatches() {
            return Err(MocoError::Scene(e.to_string()));
        }
        Ok(self)
    }

    /// The models a scene needs: these, or with its own `speech_model` when it names one.
    pub fn for_scene(dir: &Path, scene: &super::scene::Scene) -> Result<Models, MocoError> {
        let m = Models::load(dir);
        match &scene.speech_model {
            Some(s2g) => m.with_speech_model(s2g),
            None => Ok(m),
        }
    }

    /// Refuses a scene whose `speech_model` is not the S2G loaded here (so a scene never
    /// runs on the shipped model when it asked for the user's).
    pub fn check_speech_model(&self, scene: &super::scene::Scene) -> Result<(), MocoError> {
        let Some(want) = &scene.speech_model else {
            return Ok(());
        };
        let same = |c: &Checkpoint| {
            let canon = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
            canon(&c.dir) == canon(want)
        };
        match self.s2g.get() {
            Some(c) if same(c) => Ok(()),
            _ => Err(MocoError::Scene(format!(
                "speech_model {}: not the speech model these models were loaded with (load them with Models::for_scene)",
                want.display()
            ))),
        }
    }

    /// S2G's, T2V's and the few-step T2M's disagreement with T2M's normalisation: the
    /// body models denoise one shared sequence (T2V the root-motion dims of it).
    fn stats_mismatches(&self) -> (Option<ModelError>, Option<ModelError>, Option<ModelError>) {
        let Some(t2m) = self.t2m.get() else {
            return (None, None, None);
        };
        let same_stats = |c: &&Checkpoint| same_normalisation(c, t2m);
        let differs = |c: &Checkpoint, name: &str| {
            ModelError::file(
                &c.dir,
                format!(
                    "trained on a different dataset normalisation than {}: retrain {name} on the same `moco dataset build`",
                    t2m.dir.display()
                ),
            )
        };
        let s2g = self.s2g.get().filter(|s| !same_stats(s)).map(|s| differs(s, "S2G"));
        let root = body_layout::ROOT_MOTION;
        let t2v = self
            .t2v
            .get()
            .filter(|t| {
                !close(&t.stats.mean, &t2m.stats.mean[root.clone()])
                    || !close(&t.stats.std, &t2m.stats.std[root.clone()])
            })
            .map(|t| differs(t, "T2V"));
        let fast = self
            .t2m_fast
            .get()
            .filter(|s| !same_stats(s))
            .map(|s| differs(s, "the few-step T2M (`moco train --distill`)"));
        (s2g, t2v, fast)
    }

    /// The T2M a scene samples with: the few-step student ([`Models::t2m_fast`]) for a
    /// DPM-Solver++ scene at the steps it was distilled for, else the teacher.
    pub fn t2m_for(&self, sampler: Sampler, steps: usize) -> &Slot {
        student_or_teacher(&self.t2m_fast, &self.t2m, sampler, steps)
    }

    /// The S2G a scene samples with, chosen as [`Models::t2m_for`] chooses.
    pub fn s2g_for(&self, sampler: Sampler, steps: usize) -> &Slot {
        student_or_teacher(&self.s2g_fast, &self.s2g, sampler, steps)
    }

    /// The S2D a scene samples with, chosen as [`Models::t2m_for`] chooses.
    pub fn s2d_for(&self, sampler: Sampler, steps: usize) -> &Slot {
        student_or_teacher(&self.s2d_fast, &self.s2d, sampler, steps)
    }

    /// The first broken checkpoint's error (normalisation mismatches included), for
    /// runs that should stop before they start.
    pub fn check_shared_stats(&self) -> Result<(), MocoError> {
        for slot in [
            &self.t2m,
            &self.t2m_fast,
            &self.s2g,
            &self.s2g_fast,
            &self.t2v,
            &self.s2d,
            &self.s2d_fast,
        ] {
            if let Slot::Broken(e) = slot {
                return Err(MocoError::Scene(format!("{e}")));
            }
        }
        Ok(())
    }

    pub(super) fn need<'a>(&'a self, m: &'a Slot, name: &str, why: &str) -> Result<&'a Checkpoint, MocoError> {
        let lower = name.to_lowercase();
        match m {
            Slot::Loaded(c) => Ok(c.as_ref()),
            Slot::Absent(dir) => {
                // Say why this folder was searched: a wrong MOCO_STUDIO_DATA shows itself.
                let data = crate::resources::data_root();
                let from = if self.dir == data.models() {
                    format!("; data root from {}", data.source)
                } else {
                    String::new()
                };
                Err(MocoError::Scene(format!(
                    "{why} needs the {name} model, which is not in {} (no {}{from}): {}; or train it with `moco train --model {lower} --out {}`",
                    self.dir.display(),
                    dir.join("config.json").display(),
                    crate::resources::FIX,
                    dir.display()
                )))
            }
            Slot::Broken(e) => Err(MocoError::Scene(format!(
                "{why} needs the {name} model, which cannot be used: {e}; reinstall it (`bash scripts/setup`, then `bash scripts/install PREFIX` for an installed copy) or retrain it with `moco train --model {lower} --out {}`",
                self.dir.join(&lower).display()
            ))),
        }
    }

    /// S2D when loaded; a broken S2D is an error (hands and face would silently stay at
    /// rest), an absent one is not (logged).
    pub(super) fn s2d(&self, sampler: Sampler, steps: usize) -> Result<Option<&Checkpoint>, MocoError> {
        match self.s2d_for(sampler, steps) {
            Slot::Broken(e) => Err(MocoError::Scene(format!(
                "the S2D model (hands and face) cannot be used: {e}; reinstall it (`bash scripts/setup`, then `bash scripts/install PREFIX` for an installed copy), retrain it with `moco train --model s2d --out {dir}`, or remove {dir} to generate without hands and face",
                dir = self.dir.join("s2d").display()
            ))),
            slot => Ok(slot.get()),
        }
    }
}

/// A DPM-Solver++ scene at exactly the steps the student was distilled for runs the
/// student; every other scene (and a missing or broken student) runs the teacher.
fn student_or_teacher<'a>(student: &'a Slot, teacher: &'a Slot, sampler: Sampler, steps: usize) -> &'a Slot {
    match student.get().and_then(|c| c.meta.distilled.as_ref()) {
        Some(d) if sampler == Sampler::Dpmpp && d.sampler_steps == steps => student,
        _ => teacher,
    }
}

/// Whether two checkpoints normalise their features alike.
fn same_normalisation(a: &Checkpoint, b: &Checkpoint) -> bool {
    close(&a.stats.mean, &b.stats.mean) && close(&a.stats.std, &b.stats.std)
}

/// Equal lengths and every value within 1e-4 (relative): normalisations written by the
/// same `moco dataset build`.
fn close(x: &[f32], y: &[f32]) -> bool {
    x.len() == y.len() && x.iter().zip(y).all(|(p, q)| (p - q).abs() <= 1e-4 * (1.0 + p.abs()))
}
