//! Condition encoders: text embeddings (MiniLM) and, later, audio features.

pub mod audio;
pub mod face;
pub mod phrases;
pub mod text;
pub mod vad;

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

/// Numbers per motion frame of the audio features: 40 log-mel bands, onset strength,
/// RMS energy (dB), log f0, voicing, speech probability.
pub const AUDIO_FEATURE_DIM: usize = 45;
