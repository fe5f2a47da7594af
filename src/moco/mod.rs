//! MOCO: one coherent motion for a whole timeline of text, speech and trajectory
//! conditions (paper §3.3–3.4, appendix B).
//!
//! The files, lowest first (each names only files above it in this list, #36):
//! `scene` (the format and its checks; `pose_file` reads its keys' captures) →
//! `timeline` (who owns each frame and part) → `keys`, `control` (keys, targets, feet)
//! and `models` → `crops` → `prepare` (conditions encoded, crops planned: the `Plan`)
//! → `step_loop` (one pass of the sampler, then `finish`) → `baselines` (the variant's
//! passes, [`baselines::generate_known`]) → `inpaint` (regions and loops) → `sampler`
//! (the entry points, [`sampler::generate`]).

mod baselines;
pub mod control;
mod crops;
pub mod face;
mod finish;
pub mod inpaint;
pub mod keys;
pub mod library;
pub mod models;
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
