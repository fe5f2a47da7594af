//! Live editing: once an edit is made (a clip moved, trimmed, added or removed, a
//! prompt changed, a path redrawn, a key moved), the span it touched is regenerated
//! with the take's own seed and the result replaces the active take's motion as part of
//! the edit's undo step; frames outside the span stay as they were. A newer edit
//! cancels a live job still running; an edit of a whole-take setting (length, seed,
//! sampler) waits for Generate.

use std::sync::Arc;

use super::editor::Editor;
use super::live_state::LiveJob;
use crate::moco::inpaint::Inpaint;
use crate::motion::Motion;
use crate::project::live::{touched, Touched};
use crate::project::Command;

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
                self.drop_live_job();
                self.live.waiting = None;
            }
            Touched::WholeTake(why) => {
                self.drop_live_job();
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
                        self.live.job = Some(LiveJob {
                            take: take_id,
                            revision: rev,
                            scene,
                            ids,
                            started: std::time::Instant::now(),
                        });
                    }
                    Err(e) => self.live.waiting = Some(format!("live edit of {start_secs:.1}–{end_secs:.1} s: {e}")),
                }
            }
        }
    }

    /// Cancels the live job in flight, if any (never a Generate the user asked for).
    fn drop_live_job(&mut self) {
        if self.worker.is_live() {
            self.worker.cancel();
        }
        self.live.job = None;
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
                let secs = job.started.elapsed().as_secs_f64();
                self.live.remember(motion, job.scene, job.ids);
                self.live.checked = Some(self.history.revision);
                self.live.results += 1;
                self.info(format!(
                    "live: {:.1}–{:.1} s regenerated in {secs:.2} s; the rest of the take is unchanged",
                    region_secs.0, region_secs.1
                ));
            }
            Err(e) => self.error(format!("live edit: {e}")),
        }
    }
}

/// Live edits timed in `moco bench editor`.
const LIVE_EDITS: usize = 24;

/// The live-editing phase: the take made again on the default sampler, then edits of
/// different kinds, each timed from the edit to the frame that shows its span.
#[derive(Default)]
pub struct LiveBench {
    started: bool,
    edits: Vec<(&'static str, f64)>,
    /// The edit in flight: its kind, when it was made, live results before it.
    pending: Option<(&'static str, std::time::Instant, usize)>,
    failed: Vec<String>,
}

/// The `k`-th edit of the live phase: a text clip moved by 1 s (there and back), its
/// end trimmed by 0.5 s (and back), its prompt changed, the path's points shifted by
/// 0.3 m (and back); clips taken in turn.
fn live_edit(doc: &crate::project::Project, k: usize) -> Option<(&'static str, Command)> {
    use crate::project::{ClipContent, Edge};
    let texts: Vec<&crate::project::Clip> = doc
        .tracks
        .iter()
        .filter(|t| t.kind == crate::project::TrackKind::Text)
        .flat_map(|t| &t.clips)
        .collect();
    let clip = *texts.get((k / 4) % texts.len().max(1))?;
    let back = (k / 4 / texts.len().max(1)) % 2 == 1;
    let sign = if back { -1.0 } else { 1.0 };
    Some(match k % 4 {
        0 => (
            "move",
            Command::MoveClips {
                ids: vec![clip.id],
                delta_secs: sign,
            },
        ),
        1 => (
            "trim",
            Command::TrimClip {
                id: clip.id,
                edge: Edge::End,
                secs: clip.end_secs - 0.5 * sign,
            },
        ),
        2 => {
            let prompts = ["a person jumps", "a person waves the right hand", "a person sits down"];
            let mut c = clip.clone();
            c.content = ClipContent::Text {
                prompt: prompts[(k / 4) % prompts.len()].into(),
            };
            ("prompt", Command::SetClip(c))
        }
        _ => {
            let path = doc
                .tracks
                .iter()
                .flat_map(|t| &t.clips)
                .find(|c| matches!(c.content, ClipContent::Trajectory { .. }))?;
            let mut c = path.clone();
            if let ClipContent::Trajectory { points } = &mut c.content {
                for p in points.iter_mut() {
                    p[0] += 0.3 * sign;
                }
            }
            ("path", Command::SetClip(c))
        }
    })
}

/// One frame of the live phase; true once it is done.
pub fn live_bench_frame(editor: &mut Editor, l: &mut LiveBench, now: std::time::Instant) -> bool {
    if !l.started {
        // The default sampler's take: the phase edits what a user gets by default.
        let mut s = editor.doc.settings.clone();
        s.sampler = crate::moco::scene::Sampler::Dpmpp;
        s.steps = crate::moco::scene::FAST_STEPS;
        editor.apply(Command::SetSettings(s), None);
        editor.generate();
        l.started = true;
        return false;
    }
    if let Some((kind, t0, results_before)) = l.pending {
        if editor.live.results > results_before && !editor.worker.is_busy() {
            l.edits.push((kind, (now - t0).as_secs_f64()));
            l.pending = None;
        } else if (now - t0).as_secs_f64() > 120.0 {
            l.failed.push(format!("{kind}: no result in 120 s"));
            l.pending = None;
        } else {
            return false;
        }
    } else if editor.worker.is_busy() {
        // The whole take forming.
        return false;
    }
    let k = l.edits.len() + l.failed.len();
    if k >= LIVE_EDITS {
        return true;
    }
    match live_edit(&editor.doc, k) {
        Some((kind, cmd)) => {
            let before = editor.live.results;
            if editor.apply(cmd, None) {
                l.pending = Some((kind, now, before));
            } else {
                l.failed.push(format!("{kind}: the edit was refused"));
            }
        }
        None => l.failed.push(format!("edit {k}: nothing to edit")),
    }
    false
}

/// The live phase's figures: seconds from an edit to the frame showing its span.
pub fn live_bench_json(l: &LiveBench) -> serde_json::Value {
    let pct = |mut v: Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v.get(((v.len().max(1) - 1) as f64 * q).round() as usize).copied()
    };
    let all: Vec<f64> = l.edits.iter().map(|e| e.1).collect();
    let mut per_kind = serde_json::Map::new();
    for kind in ["move", "trim", "prompt", "path"] {
        let v: Vec<f64> = l.edits.iter().filter(|e| e.0 == kind).map(|e| e.1).collect();
        per_kind.insert(
            kind.into(),
            serde_json::json!({"edits": v.len(), "p50": pct(v.clone(), 0.5), "max": pct(v, 1.0)}),
        );
    }
    serde_json::json!({
        "live_edit_secs_p50": pct(all.clone(), 0.5),
        "live_edit_secs_p95": pct(all.clone(), 0.95),
        "live_edit_secs_max": pct(all, 1.0),
        "edits": l.edits.len(),
        "per_kind": per_kind,
        "failed": l.failed,
        "sampler": "dpmpp 5 (the default)",
        "what": "seconds from an edit (a text clip moved 1 s, its end trimmed 0.5 s, its prompt changed, the path shifted 0.3 m; and back) to the frame that shows the take with its touched span regenerated (live editing on), on the bench's 60 s scene",
    })
}
