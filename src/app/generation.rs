//! Generation from the editor: the scene of the timeline, the worker's jobs (whole take,
//! a region, variations, a new seed), and the takes it sends back.

use std::sync::Arc;

use super::editor::Editor;
use super::worker::WorkerEvent;
use crate::moco::scene::Scene;
use crate::moco::scene::Variant;
use crate::moco::timeline::{resolve, Assignment, Modalities};
use crate::project::{ClipId, Command, Take, TakeId};

impl Editor {
    /// The scene the worker would generate now, validated: without the offline clips
    /// (their media missing), and with the shipped speech model if the scene's own is
    /// offline.
    pub fn scene(&self) -> Result<(Scene, Vec<ClipId>), String> {
        self.generation_scene().map(|(scene, ids, _)| (scene, ids))
    }

    /// [`Editor::scene`], with the offline media it left out.
    pub fn generation_scene(&self) -> Result<(Scene, Vec<ClipId>, Vec<crate::project::media::OfflineMedia>), String> {
        let (scene, ids, left_out) = crate::project::media::scene_without_offline(&self.doc);
        scene.validate()?;
        Ok((scene, ids, left_out))
    }

    /// Which condition drives which part per frame, cached per document revision.
    pub fn assignment(&mut self) -> Option<(&Assignment, &[ClipId])> {
        let rev = self.history.revision;
        if self.assignment.as_ref().is_none_or(|(r, _, _)| *r != rev) {
            // As generation will run it: without the offline clips.
            let (scene, ids, _) = crate::project::media::scene_without_offline(&self.doc);
            let modalities = match scene.variant {
                Variant::TextOnly => Modalities::TextOnly,
                Variant::AudioOnly => Modalities::AudioOnly,
                _ => Modalities::All,
            };
            let a = resolve(&scene, modalities);
            self.assignment = Some((rev, a, ids));
        }
        self.assignment.as_ref().map(|(_, a, ids)| (a, ids.as_slice()))
    }

    /// Starts generating the current scene.
    pub fn generate(&mut self) {
        match self.generation_scene() {
            Ok((scene, ids, left_out)) => {
                if !left_out.is_empty() {
                    let names: Vec<String> = left_out.iter().map(|m| m.describe()).collect();
                    self.info(format!(
                        "generating without the offline {}: the file is missing; relink it in the inspector to use it",
                        names.join("; ")
                    ));
                }
                self.generating_ids = ids;
                self.worker.start(scene);
            }
            Err(e) => self.error(format!("cannot generate: {e}")),
        }
    }

    /// The span "Regenerate selection" works on: the loop region, else the selected
    /// clips' span.
    pub fn edit_region_secs(&self) -> Option<(f32, f32)> {
        self.doc.loop_region.or_else(|| self.selected_span_secs())
    }

    /// The active take as the kept take of an edit over `region` (seconds), checked
    /// against the scene it would be regenerated under.
    pub(super) fn inpaint_of(
        &self,
        region: (f32, f32),
        parts: Vec<crate::body::BodyPart>,
    ) -> Result<(Scene, crate::moco::inpaint::Inpaint), String> {
        let take = self
            .doc
            .active_take()
            .ok_or("there is no take to edit: Generate one first")?;
        let (scene, _) = self.scene()?;
        if take.motion.frame_count() != scene.frames() {
            return Err(format!(
                "{} is {:.2} s but the scene is now {:.2} s: generate the whole take again",
                take.name,
                take.motion.duration_secs(),
                scene.duration_secs
            ));
        }
        let inpaint = crate::moco::inpaint::Inpaint::region_secs((*take.motion).clone(), region.0, region.1, parts)
            .map_err(|e| e.to_string())?;
        Ok((scene, inpaint))
    }

    /// A seed no take of this project used yet, after the scene's.
    pub(super) fn fresh_seed(&self, from: u64) -> u64 {
        let mut s = from.wrapping_add(1);
        while self.doc.takes.iter().any(|t| t.seed == s) {
            s = s.wrapping_add(1);
        }
        s
    }

    /// "Regenerate selection": the loop region (or the selected clips' span) of the
    /// active take, the parts in `regen_parts`, with a fresh seed; the rest of the take
    /// is kept. The result arrives as a new take (Keep / Discard).
    pub fn regenerate_selection(&mut self) {
        let Some(region) = self.edit_region_secs() else {
            return self.error("Regenerate selection: Shift+drag a time range on the ruler or select clips first");
        };
        match self.inpaint_of(region, self.regen_parts.clone()) {
            Ok((scene, inpaint)) => {
                let seed = self.fresh_seed(scene.seed);
                self.worker.start_regenerate(scene, inpaint, vec![seed]);
            }
            Err(e) => self.error(format!("cannot regenerate {:.2}–{:.2} s: {e}", region.0, region.1)),
        }
    }

    /// `variation_count` variations of the selected clip's span (its parts), each with
    /// its own seed, as new takes; keep one.
    pub fn variations(&mut self) {
        let clips = self.selected_clips();
        let [clip] = clips[..] else {
            return self.error("Variations: select one clip");
        };
        let region = (clip.start_secs, clip.end_secs);
        let parts = clip.parts.clone();
        match self.inpaint_of(region, parts) {
            Ok((scene, inpaint)) => {
                let mut seeds = Vec::new();
                let mut s = scene.seed;
                for _ in 0..self.variation_count.clamp(1, 16) {
                    s = self.fresh_seed(s);
                    seeds.push(s);
                }
                self.worker.start_regenerate(scene, inpaint, seeds);
            }
            Err(e) => self.error(format!(
                "cannot make variations of {:.2}–{:.2} s: {e}",
                region.0, region.1
            )),
        }
    }

    /// A new seed, then Generate.
    pub fn regenerate_new_seed(&mut self) {
        let mut s = self.doc.settings.clone();
        s.seed = s.seed.wrapping_add(1);
        if self.apply(Command::SetSettings(s), None) {
            self.generate();
        }
    }

    pub fn cancel_generation(&mut self) {
        self.worker.cancel();
    }

    /// Takes the worker's results in.
    pub fn poll_worker(&mut self) {
        match self.worker.poll() {
            Some(WorkerEvent::Finished {
                motion,
                scene,
                secs,
                drawn,
                ..
            }) => {
                self.drawn = drawn
                    .into_iter()
                    .filter_map(|d| Some((*self.generating_ids.get(d.condition)?, d)))
                    .collect();
                let id = TakeId(self.doc.fresh_id());
                let n = self.doc.takes.len() + 1;
                let motion = Arc::new(motion);
                self.live
                    .remember(motion.clone(), scene.clone(), self.generating_ids.clone());
                let take = Take {
                    id,
                    name: format!("Take {n}"),
                    seed: scene.seed,
                    steps: scene.steps,
                    variant: scene.variant,
                    kept: false,
                    motion,
                };
                if self.apply(Command::AddTake(take), None) {
                    self.info(format!("Take {n} generated in {secs:.1} s (seed {})", scene.seed));
                }
            }
            Some(WorkerEvent::Regenerated {
                takes,
                region_secs,
                live: true,
                times,
                ..
            }) => self.live_result(takes, region_secs, times),
            Some(WorkerEvent::Regenerated {
                takes,
                scene,
                region_secs: (a, b),
                secs,
                ..
            }) => {
                let count = takes.len();
                for (k, (seed, motion)) in takes.into_iter().enumerate() {
                    let id = TakeId(self.doc.fresh_id());
                    let n = self.doc.takes.len() + 1;
                    let what = if count == 1 {
                        format!("{a:.1}–{b:.1} s regenerated")
                    } else {
                        format!("variation {} of {a:.1}–{b:.1} s", k + 1)
                    };
                    let take = Take {
                        id,
                        name: format!("Take {n} ({what})"),
                        seed,
                        steps: scene.steps,
                        variant: scene.variant,
                        kept: false,
                        motion: Arc::new(motion),
                    };
                    self.apply(Command::AddTake(take), None);
                }
                self.info(format!(
                    "{count} take(s) of {a:.1}–{b:.1} s in {secs:.1} s; the rest of the take is unchanged"
                ));
            }
            Some(WorkerEvent::Failed(e)) => {
                let what = if self.live.job.take().is_some() {
                    "live edit"
                } else {
                    "generation"
                };
                self.error(format!("{what} failed: {e}"));
            }
            Some(WorkerEvent::Cancelled) => {
                // A live job is cancelled by the edit after it: nothing to say.
                let was_live = self.live.job.take().is_some();
                if !was_live {
                    self.info("generation cancelled");
                }
            }
            None => {}
        }
    }

    pub fn keep_take(&mut self, id: TakeId) {
        self.apply(Command::KeepTake(id), None);
    }

    pub fn discard_take(&mut self, id: TakeId) {
        self.apply(Command::RemoveTake(id), None);
    }
}
