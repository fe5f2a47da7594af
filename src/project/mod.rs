//! The editor's document, its commands with undo, and project files. No UI here: the
//! app sends commands, this layer applies them.

pub mod command;
pub mod document;
pub mod export_settings;
pub mod file;
pub mod live;
pub mod media;
pub mod merge;

pub use command::{Command, Edge, History};
pub use document::{Clip, ClipContent, ClipId, Project, Settings, Take, TakeId, Track, TrackId, TrackKind};
pub use export_settings::{ExportFormat, ExportSettings};
pub use merge::MergeKey;

/// Errors of editing and of project files; file errors name the file (and line).
#[derive(Debug, thiserror::Error)]
pub enum ProjectError {
    #[error("{0}")]
    Edit(String),
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("{path}:{line}:{column}: the project file is damaged ({message}); it was left untouched — open a backup or the autosave")]
    Parse {
        path: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{path}: project version {found} is newer than this MOCO Studio reads ({supported}); update MOCO Studio — the file was left untouched")]
    Version { path: String, found: u64, supported: u32 },
    #[error("{path}: {message}")]
    Format { path: String, message: String },
    /// A number out of its documented range (see [`crate::limits`]).
    #[error("{path}: {message}; the file was left untouched — correct the value in a text editor or open a backup")]
    OutOfRange { path: String, message: String },
    #[error("the autosave {path} is damaged ({reason}); it was moved aside to {moved_to}, not deleted")]
    CorruptRecovery {
        path: String,
        moved_to: String,
        reason: String,
    },
}

impl From<crate::fsio::FsError> for ProjectError {
    fn from(e: crate::fsio::FsError) -> ProjectError {
        ProjectError::Io {
            path: e.path.display().to_string(),
            message: e.message,
        }
    }
}
