//! Condition encoders: text embeddings (MiniLM) and, later, audio features.

pub mod text;

/// Errors of the encoders; each names the file or input at fault and what to do.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    #[error("{path}: {message}")]
    Model { path: String, message: String },
    #[error("{0}")]
    Input(String),
    #[error("text encoder: {0}")]
    Candle(#[from] candle_core::Error),
}
