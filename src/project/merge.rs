//! Undo merge keys: commands with the same key in a row make one undo step (one drag,
//! one spell of typing in a field). An enum, so keys of different gestures can never
//! collide the way hashed numbers could.

/// What a command belongs to, for [`super::History::apply`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MergeKey {
    /// One timeline gesture (a clip move or trim, a loop sweep), numbered by the timeline.
    Gesture(u64),
    /// Edits of one clip in the inspector during one editing session (a session ends
    /// when the field loses focus or the drag is released).
    ClipFields { clip: u64, session: u64 },
    /// The scene settings in the inspector during one session.
    Settings { session: u64 },
    /// The export settings during one session.
    Export { session: u64 },
    /// The clips cut by one split at the playhead, at this history revision.
    Split { revision: u64 },
}
