//! The editor's document, its commands with undo, and project files. No UI here: the
//! app sends commands, this layer applies them.

pub mod command;
pub mod document;
pub mod file;

pub use command::{Command, Edge, History};
pub use document::{
    Clip, ClipContent, ClipId, ExportFormat, ExportSettings, Project, Settings, Take, TakeId, Track, TrackId, TrackKind,
};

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
}
