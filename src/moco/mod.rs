//! MOCO: one coherent motion for a whole timeline of text, speech and trajectory
//! conditions (paper §3.3–3.4, appendix B).

mod baselines;
pub mod control;
mod crops;
pub mod face;
pub mod inpaint;
pub mod keys;
pub mod library;
pub mod models;
mod prepare;
pub mod root_solve;
pub mod sampler;
pub mod scene;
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
