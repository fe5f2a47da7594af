//! Live editing: once an edit is made (a clip moved, trimmed, added or removed, a
//! prompt changed, a path redrawn, a key moved), the span it touched is regenerated
//! with the take's own seed and the result replaces the active take's motion as part of
//! the edit's undo step; frames outside the span stay as they were. A newer edit
//! cancels a live job still running; an edit of a whole-take setting (length, seed,
//! sampler) waits for Generate.

use std::sync::Arc;

use super::editor::Editor;
use crate::moco::inpaint::Inpaint;
use crate::moco::scene::Scene;
use crate::motion::Motion;
use crate::project::live::{touched, Touched};
use crate::project::{ClipId, Command, TakeId};

/// Scenes remembered as the origin of takes' motions (undo brings back older ones).
const MADE_FROM_KEPT: usize = 64;

/// Where a take's motion came from: the scene it was generated under and the clip of
/// each of its conditions.
pub(super) struct MadeFrom {
    motion: Arc<Motion>,
    scene: Scene,
    ids: Vec<ClipId>,
}

/// A live job in flight.
pub(super) struct LiveJob {
    take: TakeId,
    /// The document revision it regenerates for: a result for an older one is dropped.
    revision: u64,
    scene: Scene,
    ids: Vec<ClipId>,
}

/// The editor's live-editing state.
#[derive(Default)]
pub struct LiveState {
    /// The toolbar's "Live" switch (on by default).
    pub enabled: bool,
    made_from: Vec<MadeFrom>,
    pub(super) job: Option<LiveJob>,
    /// The revision last looked at.
    checked: Option<u64>,
    /// Why the take is not being kept up to date (a whole-take change), for the toolbar.
    pub waiting: Option<String>,
    /// Seconds the live jobs took, from edit to result (for `moco bench editor`).
    pub secs: Vec<f64>,
    started: Option<std::time::Instant>,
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

    /// Whether a live job is in flight.
    pub fn running(&self) -> bool {
        self.job.is_some()
    }
}

impl Editor {
    /// Starts regenerating what the latest edits touched, when the switch is on, the
    /// pointer is up (a drag is one edit, released) and no Generate is running.
    pub(super) fn live_tick(&mut self, pointer_down: bool) {
        let rev = self.history.revision;
        if !self.live.enabled || pointer_down || self.live.checked == Some(rev) {
            return;
        }
        if self.worker.is_busy() && !self.worker.is_live() {
            // Generate or a regeneration asked for: looked at again once it is done.
            return;
        }
        self.live.checked = Some(rev);
        let Some(take) = self.doc.active_take() else {
            return;
        };
        let (take_id, motion) = (take.id, take.motion.clone());
        let Ok((scene, ids, _)) = self.generation_scene() else {
            // An unfinished edit (an empty prompt): nothing to make yet.
            return;
        };
        let base = self
            .live
            .made_from
            .iter()
            .find(|m| Arc::ptr_eq(&m.motion, &motion))
            .map(|m| touched(&m.scene, &m.ids, &scene, &ids));
        let Some(change) = base else {
            // A take from a file: taken as made from the timeline as it is now.
            self.live.remember(motion, scene, ids);
            return;
        };
        match change {
            Touched::Nothing => {
                // Back where the take was made (an undo): an older live job is moot.
                if self.worker.is_live() {
                    self.worker.cancel();
                }
                self.live.job = None;
                self.live.waiting = None;
            }
            Touched::WholeTake(why) => {
                if self.worker.is_live() {
                    self.worker.cancel();
                }
                self.live.job = None;
                self.live.waiting = Some(format!("{why}: Generate to update the take"));
            }
            Touched::Span {
                start_secs,
                end_secs,
                parts,
            } => {
                self.live.waiting = None;
                let seed = scene.seed;
                match Inpaint::region_secs((*motion).clone(), start_secs, end_secs, parts) {
                    Ok(inpaint) => {
                        self.worker.start_live(scene.clone(), inpaint, seed);
                        self.live.started = Some(std::time::Instant::now());
                        self.live.job = Some(LiveJob {
                            take: take_id,
                            revision: rev,
                            scene,
                            ids,
                        });
                    }
                    Err(e) => self.live.waiting = Some(format!("live edit of {start_secs:.1}–{end_secs:.1} s: {e}")),
                }
            }
        }
    }

    /// A live job's result: the active take's motion replaced, within the edit's undo
    /// step; dropped when the document changed since the job started.
    pub(super) fn live_result(&mut self, mut takes: Vec<(u64, Motion)>, region_secs: (f32, f32)) {
        let Some(job) = self.live.job.take() else {
            return;
        };
        if job.revision != self.history.revision || self.doc.active_take != Some(job.take) || takes.is_empty() {
            return;
        }
        let motion = Arc::new(takes.swap_remove(0).1);
        let cmd = Command::SetTakeMotion {
            id: job.take,
            motion: motion.clone(),
        };
        match self.history.amend(&mut self.doc, &cmd) {
            Ok(()) => {
                self.live.remember(motion, job.scene, job.ids);
                self.live.checked = Some(self.history.revision);
                let secs = self.live.started.take().map(|t| t.elapsed().as_secs_f64());
                if let Some(s) = secs {
                    self.live.secs.push(s);
                }
                self.info(format!(
                    "live: {:.1}–{:.1} s regenerated{}; the rest of the take is unchanged",
                    region_secs.0,
                    region_secs.1,
                    secs.map(|s| format!(" in {s:.2} s")).unwrap_or_default()
                ));
            }
            Err(e) => self.error(format!("live edit: {e}")),
        }
    }
}
