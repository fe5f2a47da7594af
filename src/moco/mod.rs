//! MOCO: one coherent motion for a whole timeline of text, speech and trajectory
//! conditions (paper §3.3–3.4, appendix B).
//!
//! The pipeline, one stage per file, each a value the next consumes
//! ([`sampler::run`] runs them): **Scene** (`scene`: the format, one validator per
//! condition kind) → **Route** (`sampler`: one pass, combine-last's two, a region's
//! window, a loop's take then its bridge) → per pass **Conditions** (`prepare`: each
//! condition encoded) → **Plan** (`plan`: part owners, crops, constraints, schedule;
//! pure data) → **Retrieval** (`retrieval`: the captures text draws on) → the **step
//! loop** (`step_loop`: x̂0 per step; in-painting's kept take is its `Known` option) →
//! **Finish** (`finish`: decode, feet, keys, targets, features, details) → the route's
//! post-stages (`baselines`: combine-last's merge; `inpaint`: a region blended back, a
//! loop's wrap joined). No stage calls back into an earlier one.
//!
//! The files, lowest first (each names only files above it in this list, #36):
//! `scene` (`pose_file` reads its keys' captures) → `timeline` (who owns each frame and
//! part) → `keys`, `control` (keys, targets, feet) and `models` → `crops` → `prepare`
//! → `retrieval`, `plan` → `step_loop` → `finish` → `baselines`, `inpaint` → `sampler`
//! (the entry points, [`sampler::generate`] and its kin).

mod baselines;
pub mod control;
mod crops;
pub mod face;
mod finish;
pub mod inpaint;
pub mod keys;
pub mod library;
pub mod models;
mod plan;
mod pose_file;
mod prepare;
mod retrieval;
pub mod root_solve;
pub mod sampler;
pub mod scene;
mod step_loop;
pub mod timeline;
pub mod trajectory;

/// Errors of scenes and sampling; each names the condition or file at fault.
#[derive(Debug, thiserror::Error)]
pub enum MocoError {
    #[error("{0}")]
    Scene(String),
    #[error("generation cancelled")]
    Cancelled,
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
    #[error(transparent)]
    Encode(#[from] crate::encode::EncodeError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}
