//! Live editing: once an edit is made (a clip moved, trimmed, added or removed, a
//! prompt changed, a path redrawn, a key moved), the span it touched is regenerated
//! with the take's own seed and the result replaces the active take's motion as part of
//! the edit's undo step; frames outside the span stay as they were. A newer edit
//! cancels a live job still running; an edit of a whole-take setting (length, seed,
//! sampler) waits for Generate.

use std::sync::Arc;

use super::editor::Editor;
use super::live_state::LiveJob;
use super::worker::JobTimes;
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
    pub(super) fn live_result(&mut self, mut takes: Vec<(u64, Motion)>, region_secs: (f32, f32), times: JobTimes) {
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
                self.live.last_times = Some(times);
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
    /// A repaint forced every frame, as a pointer moving over the window brings one
    /// (else the editor paints at its own pace: on events, its polls and its worker's
    /// wake-up).
    pub forced: bool,
    /// Whether this round's edits undo the first round's (it goes back over them).
    back: bool,
    edits: Vec<(&'static str, f64)>,
    /// Each timed edit's seconds by stage ([`breakdown`]), and its frames painted, their
    /// UI seconds and the process's CPU seconds.
    breakdowns: Vec<Vec<(&'static str, f64)>>,
    costs: Vec<Vec<(&'static str, f64)>>,
    /// The edit in flight.
    pending: Option<PendingEdit>,
    failed: Vec<String>,
}

/// An edit made and not yet shown: its kind, when it was made, live results before it,
/// and the frames painted, their UI seconds and the process's CPU seconds since.
struct PendingEdit {
    kind: &'static str,
    made: std::time::Instant,
    results_before: usize,
    frames: usize,
    ui_secs: f64,
    cpu_secs_at: Option<f64>,
}

/// Where an edit's seconds went, from the edit (`made`) to the frame that showed it
/// (`now`): the wait for the live job to start, its thread to run and have the models,
/// the generator's stages, the region's planning and blending (the rest of the job),
/// the result waiting for the UI to poll, and the frame after. The parts add up to the
/// whole.
fn breakdown(made: std::time::Instant, now: std::time::Instant, t: &JobTimes) -> Vec<(&'static str, f64)> {
    let secs = |a: std::time::Instant, b: std::time::Instant| b.saturating_duration_since(a).as_secs_f64();
    let staged: f64 = t.stages.iter().map(|s| s.1).sum();
    let mut out = vec![
        ("edit_to_job_start", secs(made, t.asked)),
        ("job_start_to_thread", secs(t.asked, t.thread_started)),
        ("models", secs(t.thread_started, t.models_ready)),
    ];
    out.extend(t.stages.iter().copied());
    out.push((
        "region_plan_and_blend",
        (secs(t.models_ready, t.sent) - staged).max(0.0),
    ));
    out.push(("result_to_poll", secs(t.sent, t.received)));
    out.push(("poll_to_frame", secs(t.received, now)));
    out
}

impl LiveBench {
    /// Whether an edit made before the frame at `now` waits for its result (the frame
    /// that made an edit asks for the next, as the input event that made it would).
    pub fn waits_since_before(&self, now: std::time::Instant) -> bool {
        self.pending.as_ref().is_some_and(|p| p.made < now)
    }

    /// A second round on the first's take, with a repaint forced every frame: the
    /// first round's edits undone one by one (clips back where they were, so that none
    /// is pushed past the scene's end).
    pub fn forced_after() -> LiveBench {
        LiveBench {
            started: true,
            forced: true,
            back: true,
            ..Default::default()
        }
    }
}

/// The `k`-th edit of the live phase: a text clip moved by 1 s, its end trimmed by
/// 0.5 s, its prompt changed, the path's points shifted by 0.3 m (`back`: the other
/// way); clips taken in turn.
fn live_edit(doc: &crate::project::Project, k: usize, back: bool) -> Option<(&'static str, Command)> {
    use crate::project::{ClipContent, Edge};
    let texts: Vec<&crate::project::Clip> = doc
        .tracks
        .iter()
        .filter(|t| t.kind == crate::project::TrackKind::Text)
        .flat_map(|t| &t.clips)
        .collect();
    let clip = *texts.get((k / 4) % texts.len().max(1))?;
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
                // Going back, another prompt than the first round's (a change again).
                prompt: prompts[(k / 4 + usize::from(back)) % prompts.len()].into(),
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

/// One frame of the live phase (`cpu_secs`: the process's CPU seconds now); true once
/// it is done.
pub fn live_bench_frame(
    editor: &mut Editor,
    l: &mut LiveBench,
    now: std::time::Instant,
    cpu_secs: Option<f64>,
) -> bool {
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
    if let Some(p) = &mut l.pending {
        p.frames += 1;
        p.ui_secs += editor.frame_secs.last().copied().unwrap_or(0.0);
        let elapsed_secs = (now - p.made).as_secs_f64();
        if editor.live.results > p.results_before && !editor.worker.is_busy() {
            l.edits.push((p.kind, elapsed_secs));
            if let Some(t) = &editor.live.last_times {
                l.breakdowns.push(breakdown(p.made, now, t));
                let cpu = p.cpu_secs_at.zip(cpu_secs).map(|(a, z)| z - a);
                l.costs.push(vec![
                    ("frames_painted", p.frames as f64),
                    ("ui_secs", p.ui_secs),
                    ("process_cpu_secs", cpu.unwrap_or(f64::NAN)),
                ]);
            }
            l.pending = None;
        } else if elapsed_secs > 120.0 {
            l.failed.push(format!("{}: no result in 120 s", p.kind));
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
    match live_edit(&editor.doc, k, l.back) {
        Some((kind, cmd)) => {
            let before = editor.live.results;
            if editor.apply(cmd, None) {
                l.pending = Some(PendingEdit {
                    kind,
                    made: now,
                    results_before: before,
                    frames: 0,
                    ui_secs: 0.0,
                    cpu_secs_at: cpu_secs,
                });
            } else {
                l.failed.push(format!("{kind}: the edit was refused"));
            }
        }
        None => l.failed.push(format!("edit {k}: nothing to edit")),
    }
    false
}

/// The `q` quantile of sorted values, the nearest rank's (None when empty).
fn nearest_rank(sorted: &[f64], q: f64) -> Option<f64> {
    sorted
        .get(((sorted.len().max(1) - 1) as f64 * q).round() as usize)
        .copied()
}

/// p50 and p95 of each named figure over the edits, and (given the edits' total
/// seconds) its share of them.
fn summary(rows: &[Vec<(&'static str, f64)>], total_secs: Option<f64>) -> serde_json::Value {
    let mut out = serde_json::Map::new();
    for (name, _) in rows.first().map(Vec::as_slice).unwrap_or_default() {
        let mut v: Vec<f64> = rows
            .iter()
            .filter_map(|r| r.iter().find(|s| s.0 == *name).map(|s| s.1))
            .filter(|x| x.is_finite())
            .collect();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| nearest_rank(&v, q);
        let share = total_secs.filter(|t| *t > 0.0).map(|t| v.iter().sum::<f64>() / t);
        out.insert(
            (*name).into(),
            serde_json::json!({"p50": at(0.5), "p95": at(0.95), "share": share}),
        );
    }
    out.into()
}

/// The live phase's figures: seconds from an edit to the frame showing its span.
pub fn live_bench_json(l: &LiveBench) -> serde_json::Value {
    let pct = |mut v: Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        nearest_rank(&v, q)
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
    let total: f64 = all.iter().sum();
    serde_json::json!({
        "live_breakdown_secs": summary(&l.breakdowns, Some(total)),
        "live_costs_per_edit": summary(&l.costs, None),
        "live_edit_secs_p50": pct(all.clone(), 0.5),
        "live_edit_secs_p95": pct(all.clone(), 0.95),
        "live_edit_secs_max": pct(all, 1.0),
        "edits": l.edits.len(),
        "per_kind": per_kind,
        "failed": l.failed,
        "sampler": "dpmpp 5 (the default)",
        "repaint": if l.forced { "forced every frame (as a pointer moving over the window)" } else { "the editor's own pace (on events, its polls, the worker's wake-up)" },
        "what": "seconds from an edit (a text clip moved 1 s, its end trimmed 0.5 s, its prompt changed, the path shifted 0.3 m; and back) to the frame that shows the take with its touched span regenerated (live editing on), on the bench's 60 s scene",
        "what_breakdown": "live_breakdown_secs: each edit's seconds by stage, adding up to the edit's: edit_to_job_start (the edit to the live job's start), job_start_to_thread, models (the worker's models at hand), the generator's stages (Generated::timings: encode, prepare, retrieval, the denoisers t2m/s2g/t2v/s2d, root, between: the step loop's other work, cleanup, finish), region_plan_and_blend (the rest of the job: the region's window planned from the kept take and blended back into it), result_to_poll (the result waiting for the UI), poll_to_frame (taking it in and the rest of that frame); share: of all edits' seconds. live_costs_per_edit: frames painted, their UI seconds and the process's CPU seconds (all threads) per edit",
    })
}
