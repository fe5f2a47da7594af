//! The MOCO denoisers (candle), the diffusion process and training.

pub mod checkpoint;
pub mod denoiser;
pub mod diffusion;
pub mod evaluator;
pub mod fused;
pub mod fused_train;
pub mod optim;
pub mod plot;
pub mod train;

/// Errors of model loading, training and sampling.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{path}: {message}")]
    File { path: String, message: String },
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Motion(#[from] crate::motion::MotionError),
    #[error(transparent)]
    Encode(#[from] crate::encode::EncodeError),
}

impl ModelError {
    pub(crate) fn file(path: &std::path::Path, message: impl Into<String>) -> ModelError {
        ModelError::File {
            path: path.display().to_string(),
            message: message.into(),
        }
    }
}
