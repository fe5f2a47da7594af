//! Live editing's state, held by the editor ([`super::live`] acts on it): which scene
//! each take's motion was made from, the job in flight, and why the take waits.

use std::sync::Arc;

use super::worker::JobTimes;
use crate::moco::scene::Scene;
use crate::motion::Motion;
use crate::project::{ClipId, TakeId};

/// Scenes remembered as the origin of takes' motions (undo brings back older ones).
const MADE_FROM_KEPT: usize = 64;

/// Where a take's motion came from: the scene it was generated under and the clip of
/// each of its conditions.
pub(super) struct MadeFrom {
    pub(super) motion: Arc<Motion>,
    pub(super) scene: Scene,
    pub(super) ids: Vec<ClipId>,
}

/// A live job in flight.
pub(super) struct LiveJob {
    pub(super) take: TakeId,
    /// The document revision it regenerates for: a result for an older one is dropped.
    pub(super) revision: u64,
    pub(super) scene: Scene,
    pub(super) ids: Vec<ClipId>,
    pub(super) started: std::time::Instant,
}

/// The editor's live-editing state.
#[derive(Default)]
pub struct LiveState {
    /// The toolbar's "Live" switch (on by default).
    pub enabled: bool,
    pub(super) made_from: Vec<MadeFrom>,
    pub(super) job: Option<LiveJob>,
    /// The revision last looked at.
    pub(super) checked: Option<u64>,
    /// Why the take is not being kept up to date (a whole-take change), for the toolbar.
    pub waiting: Option<String>,
    /// Live results taken into takes so far (`moco bench editor` waits on it).
    pub results: usize,
    /// Where the latest result's job spent its time (for
    /// `moco bench editor`'s breakdown).
    pub(super) last_times: Option<JobTimes>,
}

impl LiveState {
    pub fn new() -> LiveState {
        LiveState {
            enabled: true,
            ..Default::default()
        }
    }

    /// Remembers that `motion` was made from `scene` (conditions from `ids`).
    pub(super) fn remember(&mut self, motion: Arc<Motion>, scene: Scene, ids: Vec<ClipId>) {
        self.made_from.retain(|m| !Arc::ptr_eq(&m.motion, &motion));
        self.made_from.push(MadeFrom { motion, scene, ids });
        if self.made_from.len() > MADE_FROM_KEPT {
            self.made_from.remove(0);
        }
    }
}
