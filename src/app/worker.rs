//! The background MOCO worker: one generation at a time on its own thread, with
//! progress, the take forming (every step's x̂0, decoded), cancellation, and panics
//! turned into error messages.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::moco::inpaint::Inpaint;
use crate::moco::library::Drawn;
use crate::moco::sampler::{generate_inpainted_observed, generate_observed, Models, Observer};
use crate::moco::scene::Scene;
use crate::moco::MocoError;
use crate::motion::Motion;

enum Msg {
    Loaded,
    Progress(usize, usize),
    /// The take as it stands after a step (x̂0 decoded, no clean-up).
    Preview(Motion),
    /// The captures the take's text clips drew on.
    Drawn(Vec<Drawn>),
    Done(Result<Made, WorkerError>),
}

/// A job's takes, with when its thread had its parts done (for [`JobTimes`]).
struct Made {
    takes: Vec<(u64, Motion)>,
    thread_started: Instant,
    models_ready: Instant,
    stages: Vec<(&'static str, f64)>,
    sent: Instant,
}

/// Where a finished job's time went, for `moco bench editor`'s breakdown of a live
/// edit: when its thread began, had the models, and sent its result, when
/// [`Worker::poll`] took it in, and the generator's own stages (seconds, the last
/// seed's [`crate::moco::sampler::Generated::timings`]).
#[derive(Clone, Debug)]
pub struct JobTimes {
    pub asked: Instant,
    pub thread_started: Instant,
    pub models_ready: Instant,
    pub sent: Instant,
    pub received: Instant,
    pub stages: Vec<(&'static str, f64)>,
}

/// The job's observer on the worker thread: progress over all seeds of the job, and
/// every step's preview.
struct Stream<'a> {
    tx: &'a Sender<Msg>,
    /// Which seed of how many this pass is.
    seed_index: usize,
    seed_count: usize,
    /// Whether each step's take is decoded and sent (not for a live edit's job: it is
    /// over in a few tenths of a second, and each preview is the whole take blended
    /// and redrawn, time taken from the result the user waits for).
    previews: bool,
}

impl Observer for Stream<'_> {
    fn progress(&mut self, step: usize, total: usize) {
        let _ = self
            .tx
            .send(Msg::Progress(self.seed_index * total + step, self.seed_count * total));
    }
    fn wants_preview(&self) -> bool {
        self.previews
    }
    fn preview(&mut self, _step: usize, _total: usize, motion: Motion) {
        let _ = self.tx.send(Msg::Preview(motion));
    }
}

/// Why a job produced no take; the generator's own error is kept as it is.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    #[error(transparent)]
    Generate(#[from] MocoError),
    #[error("the generator crashed ({0}); your project is unchanged")]
    Crashed(String),
    #[error("the model cache was poisoned by an earlier crash")]
    Poisoned,
    #[error("the generator stopped unexpectedly")]
    Stopped,
    #[error("the generator returned no take")]
    NoTake,
}

/// What a job makes: a whole take, or regenerated regions of a kept take.
#[derive(Clone)]
enum JobKind {
    Generate,
    /// The kept take's region regenerated once per seed (one seed: "Regenerate
    /// selection"; several: variations).
    Regenerate {
        inpaint: Box<Inpaint>,
        seeds: Vec<u64>,
        /// A live edit's regeneration (its result amends the active take).
        live: bool,
    },
}

/// What a finished job reports.
pub enum WorkerEvent {
    Finished {
        motion: Motion,
        scene: Scene,
        secs: f64,
        /// Previews the job streamed before it (one per denoising step).
        previews: usize,
        /// The captures its text clips drew on (by condition of `scene`).
        drawn: Vec<Drawn>,
    },
    /// Regenerated takes, one per seed, of `region_secs` of the active take.
    Regenerated {
        takes: Vec<(u64, Motion)>,
        scene: Scene,
        region_secs: (f32, f32),
        secs: f64,
        previews: usize,
        /// Started by a live edit ([`Worker::start_live`]).
        live: bool,
        times: JobTimes,
    },
    Failed(WorkerError),
    Cancelled,
}

struct Job {
    rx: Receiver<Msg>,
    cancel: Arc<AtomicBool>,
    scene: Scene,
    kind: JobKind,
    started: Instant,
    /// When the first denoising step began (models loaded).
    stepping_since: Option<Instant>,
    step: usize,
    total: usize,
    /// The latest step's take, and how many previews came.
    preview: Option<Arc<Motion>>,
    previews: usize,
    /// Seconds from the start to the first preview taken in by [`Worker::poll`].
    first_preview_secs: Option<f64>,
    drawn: Vec<Drawn>,
}

/// Models with a user's speech model, keyed by its folder.
type SpeechModels = Arc<Mutex<Option<(PathBuf, Arc<Models>)>>>;

/// The worker; models are loaded on the first job and kept.
pub struct Worker {
    models_dir: PathBuf,
    models: Arc<Mutex<Option<Arc<Models>>>>,
    /// The models with a scene's own speech model (`speech_model`), for the last folder
    /// asked for.
    speech_models: SpeechModels,
    job: Option<Job>,
    /// Generate below the window's priority ([`Worker::in_background`]).
    background: bool,
    /// Called from the job's thread once its result is sent, so that the window
    /// takes it in at once rather than at its next poll.
    waker: Option<Waker>,
}

/// Wakes the job's owner (the editor: a repaint requested).
pub type Waker = Arc<dyn Fn() + Send + Sync>;

/// How many nice steps below the editor's window its generation threads run, so that on
/// a few cores the UI and a software rasteriser's threads are served first when a frame
/// is due and the take forms with the rest of the CPU.
pub const BACKGROUND_NICE_STEPS: i32 = 10;

/// The nice value [`BACKGROUND_NICE_STEPS`] below the process's own (at most 19).
#[cfg(target_os = "linux")]
fn background_nice() -> libc::c_int {
    // SAFETY: getpid and getpriority read this process's own state.
    let base = unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::getpid() as libc::id_t) };
    (base + BACKGROUND_NICE_STEPS).min(19)
}

/// Lowers the calling thread to the background nice value (Linux nice values are per
/// thread, and threads it spawns later inherit them). Returns whether it did.
#[cfg(target_os = "linux")]
fn lower_own_priority() -> bool {
    // SAFETY: gettid has no arguments; setpriority changes this thread's nice only.
    let own = unsafe { libc::syscall(libc::SYS_gettid) } as libc::id_t;
    unsafe { libc::setpriority(libc::PRIO_PROCESS, own, background_nice()) == 0 }
}

/// Lowers candle's element-wise pool (`candle-bp-*`, spawned by whichever thread first
/// computed, maybe not this one). Returns how many of its threads it lowered.
#[cfg(target_os = "linux")]
fn lower_candle_pool_priority() -> usize {
    set_candle_pool_nice(background_nice())
}

/// Brings candle's element-wise pool back to the process's own nice value, where the
/// system lets it (raising priority needs CAP_SYS_NICE or RLIMIT_NICE; otherwise it
/// stays lowered). Returns how many of its threads it set.
#[cfg(target_os = "linux")]
fn restore_candle_pool_priority() -> usize {
    // SAFETY: getpid and getpriority read this process's own state.
    let base = unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::getpid() as libc::id_t) };
    set_candle_pool_nice(base)
}

#[cfg(target_os = "linux")]
fn set_candle_pool_nice(target: libc::c_int) -> usize {
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return 0;
    };
    dir.flatten()
        .filter(|e| std::fs::read_to_string(e.path().join("comm")).is_ok_and(|c| c.starts_with("candle-bp")))
        .filter_map(|e| e.file_name().to_str().and_then(|s| s.parse::<libc::id_t>().ok()))
        // SAFETY: setpriority changes the nice value of one of this process's threads.
        .filter(|&t| unsafe { libc::setpriority(libc::PRIO_PROCESS, t, target) } == 0)
        .count()
}

#[cfg(not(target_os = "linux"))]
fn lower_own_priority() -> bool {
    false
}

#[cfg(not(target_os = "linux"))]
fn lower_candle_pool_priority() -> usize {
    0
}

#[cfg(not(target_os = "linux"))]
fn restore_candle_pool_priority() -> usize {
    0
}

/// The background jobs' compute threads: a rayon pool as wide as candle's (so the work
/// is split as it is elsewhere and the takes are the same), each thread lowered as it
/// starts. Jobs run inside it, so the fused kernels' and candle's matrix products'
/// rayon work lands on these threads rather than on the global pool. None when the
/// pool cannot be built (the job then runs on the global pool, at full priority).
fn background_pool() -> Option<&'static rayon::ThreadPool> {
    static POOL: std::sync::OnceLock<Option<rayon::ThreadPool>> = std::sync::OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(candle_core::utils::get_num_threads())
            .thread_name(|i| format!("moco-gen-{i}"))
            .start_handler(|_| {
                lower_own_priority();
            })
            .build()
            .ok()
    })
    .as_ref()
}

/// Live edits' compute threads: as wide as [`background_pool`] (the same split of the
/// work, so the same takes), at the priority of the thread that first builds it (a
/// live job's, the window's).
fn live_pool() -> Option<&'static rayon::ThreadPool> {
    static POOL: std::sync::OnceLock<Option<rayon::ThreadPool>> = std::sync::OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(candle_core::utils::get_num_threads())
            .thread_name(|i| format!("moco-live-{i}"))
            .build()
            .ok()
    })
    .as_ref()
}

/// The pool a job's thread runs it in, its priority set: a Generate (or regeneration
/// asked for) of the editor's worker below the window; a live edit's, short and waited
/// for, at the window's priority on threads of its own (the background pool's stay
/// lowered); a worker not in the background, the global pool.
fn job_pool(background: bool, live: bool) -> Option<&'static rayon::ThreadPool> {
    match (background, live) {
        (true, false) => {
            lower_own_priority();
            lower_candle_pool_priority();
            background_pool()
        }
        (true, true) => {
            restore_candle_pool_priority();
            live_pool()
        }
        (false, _) => None,
    }
}

/// The models a job of `scene` runs on: loaded on the first job and kept; those with a
/// scene's own speech model kept for the last folder asked for.
fn models_for(
    scene: &Scene,
    dir: &std::path::Path,
    models: &Mutex<Option<Arc<Models>>>,
    speech_models: &SpeechModels,
) -> Result<Arc<Models>, WorkerError> {
    Ok(match &scene.speech_model {
        None => {
            let mut slot = models.lock().map_err(|_| WorkerError::Poisoned)?;
            slot.get_or_insert_with(|| Arc::new(Models::load(dir))).clone()
        }
        Some(want) => {
            let mut slot = speech_models.lock().map_err(|_| WorkerError::Poisoned)?;
            match slot.as_ref() {
                Some((p, m)) if p == want => m.clone(),
                _ => {
                    let m = Arc::new(Models::for_scene(dir, scene)?);
                    *slot = Some((want.clone(), m.clone()));
                    m
                }
            }
        }
    })
}

/// Where a running job is.
pub struct JobProgress {
    pub step: usize,
    pub total: usize,
    pub loading: bool,
    pub elapsed_secs: f64,
    /// Estimated seconds left, once a step has finished.
    pub eta_secs: Option<f64>,
    /// The span being generated (seconds): None for the whole take.
    pub region_secs: Option<(f32, f32)>,
    /// Previews taken in so far.
    pub previews: usize,
    /// Seconds from the start to the first preview, once one came.
    pub first_preview_secs: Option<f64>,
}

impl Worker {
    pub fn new(models_dir: PathBuf) -> Worker {
        Worker {
            models_dir,
            models: Arc::new(Mutex::new(None)),
            speech_models: Arc::new(Mutex::new(None)),
            job: None,
            background: false,
            waker: None,
        }
    }

    /// Calls `wake` from the job's thread whenever a job ends.
    pub fn set_waker(&mut self, wake: Waker) {
        self.waker = Some(wake);
    }

    pub fn has_waker(&self) -> bool {
        self.waker.is_some()
    }

    /// The editor's worker: its jobs run [`BACKGROUND_NICE_STEPS`] below the window.
    pub fn in_background(mut self) -> Worker {
        self.background = true;
        self
    }

    pub fn models_dir(&self) -> &std::path::Path {
        &self.models_dir
    }

    pub fn is_busy(&self) -> bool {
        self.job.is_some()
    }

    /// Starts generating `scene` (a running job is cancelled first).
    pub fn start(&mut self, scene: Scene) {
        self.start_job(scene, JobKind::Generate);
    }

    /// Starts regenerating `inpaint`'s region of its kept take under `scene`, once per
    /// seed (a running job is cancelled first).
    pub fn start_regenerate(&mut self, scene: Scene, inpaint: Inpaint, seeds: Vec<u64>) {
        self.start_job(
            scene,
            JobKind::Regenerate {
                inpaint: Box::new(inpaint),
                seeds,
                live: false,
            },
        );
    }

    /// Starts a live edit's regeneration of `inpaint`'s region under `scene` with the
    /// take's own `seed` (a running job, live or not, is cancelled first).
    pub fn start_live(&mut self, scene: Scene, inpaint: Inpaint, seed: u64) {
        self.start_job(
            scene,
            JobKind::Regenerate {
                inpaint: Box::new(inpaint),
                seeds: vec![seed],
                live: true,
            },
        );
    }

    /// Whether the running job is a live edit's.
    pub fn is_live(&self) -> bool {
        matches!(&self.job, Some(j) if matches!(j.kind, JobKind::Regenerate { live: true, .. }))
    }

    fn start_job(&mut self, scene: Scene, kind: JobKind) {
        self.cancel();
        let job_kind = kind.clone();
        let (tx, rx) = channel();
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = cancel.clone();
        let models = self.models.clone();
        let speech_models = self.speech_models.clone();
        let dir = self.models_dir.clone();
        let job_scene = scene.clone();
        let background = self.background;
        let live = matches!(kind, JobKind::Regenerate { live: true, .. });
        let waker = self.waker.clone();
        std::thread::spawn(move || {
            let thread_started = Instant::now();
            let pool = job_pool(background, live);
            let job = || {
                let loaded = models_for(&job_scene, &dir, &models, &speech_models)?;
                let _ = tx.send(Msg::Loaded);
                let models_ready = Instant::now();
                let mut stages = Vec::new();
                let made = match &job_kind {
                    JobKind::Generate => {
                        let mut stream = Stream {
                            tx: &tx,
                            seed_index: 0,
                            seed_count: 1,
                            previews: true,
                        };
                        generate_observed(&job_scene, &loaded, &mut stream, &flag).map(|g| {
                            let _ = tx.send(Msg::Drawn(g.references));
                            stages = g.timings;
                            vec![(job_scene.seed, g.motion)]
                        })
                    }
                    JobKind::Regenerate { inpaint, seeds, live } => {
                        let mut out = Vec::new();
                        let mut failed = None;
                        for (k, &seed) in seeds.iter().enumerate() {
                            let mut s = job_scene.clone();
                            s.seed = seed;
                            let mut stream = Stream {
                                tx: &tx,
                                seed_index: k,
                                seed_count: seeds.len(),
                                previews: !live,
                            };
                            match generate_inpainted_observed(&s, &loaded, inpaint, &mut stream, &flag) {
                                Ok(g) => {
                                    stages = g.timings;
                                    out.push((seed, g.motion));
                                }
                                Err(e) => {
                                    failed = Some(e);
                                    break;
                                }
                            }
                        }
                        match failed {
                            Some(e) => Err(e),
                            None => Ok(out),
                        }
                    }
                };
                made.map_err(WorkerError::from).map(|takes| Made {
                    takes,
                    thread_started,
                    models_ready,
                    stages,
                    sent: Instant::now(),
                })
            };
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| match pool {
                Some(p) => p.install(job),
                None => job(),
            }));
            let msg = match result {
                Ok(r) => r,
                Err(panic) => {
                    let what = panic
                        .downcast_ref::<String>()
                        .cloned()
                        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_else(|| "unknown".into());
                    Err(WorkerError::Crashed(what))
                }
            };
            let _ = tx.send(Msg::Done(msg));
            if let Some(wake) = waker {
                wake();
            }
        });
        self.job = Some(Job {
            rx,
            cancel,
            scene,
            kind,
            started: Instant::now(),
            stepping_since: None,
            step: 0,
            total: 0,
            preview: None,
            previews: 0,
            first_preview_secs: None,
            drawn: Vec::new(),
        });
    }

    /// Asks the running job to stop at its next step.
    pub fn cancel(&mut self) {
        if let Some(job) = &self.job {
            job.cancel.store(true, Ordering::Release);
        }
    }

    /// Drains messages; returns the job's end when it has ended.
    pub fn poll(&mut self) -> Option<WorkerEvent> {
        let job = self.job.as_mut()?;
        loop {
            match job.rx.try_recv() {
                Ok(Msg::Loaded) => job.stepping_since = Some(Instant::now()),
                Ok(Msg::Progress(s, t)) => {
                    job.step = s;
                    job.total = t;
                }
                Ok(Msg::Preview(m)) => {
                    job.preview = Some(Arc::new(m));
                    job.previews += 1;
                    if job.first_preview_secs.is_none() {
                        job.first_preview_secs = Some(job.started.elapsed().as_secs_f64());
                    }
                }
                Ok(Msg::Drawn(d)) => job.drawn = d,
                Ok(Msg::Done(r)) => {
                    let job = self.job.take()?;
                    let secs = job.started.elapsed().as_secs_f64();
                    return Some(match (r, job.kind) {
                        (Ok(mut made), JobKind::Generate) if made.takes.len() == 1 => WorkerEvent::Finished {
                            motion: made.takes.remove(0).1,
                            scene: job.scene,
                            secs,
                            previews: job.previews,
                            drawn: job.drawn,
                        },
                        (Ok(made), JobKind::Regenerate { inpaint, live, .. }) => {
                            let (a, b) = inpaint.region_frames;
                            let fps = crate::motion::features::FEATURE_FPS;
                            let times = JobTimes {
                                asked: job.started,
                                thread_started: made.thread_started,
                                models_ready: made.models_ready,
                                sent: made.sent,
                                received: Instant::now(),
                                stages: made.stages,
                            };
                            WorkerEvent::Regenerated {
                                takes: made.takes,
                                times,
                                scene: job.scene,
                                region_secs: (a as f32 / fps, b as f32 / fps),
                                secs,
                                previews: job.previews,
                                live,
                            }
                        }
                        (Ok(_), JobKind::Generate) => WorkerEvent::Failed(WorkerError::NoTake),
                        (Err(WorkerError::Generate(MocoError::Cancelled)), _) => WorkerEvent::Cancelled,
                        (Err(_), _) if job.cancel.load(Ordering::Acquire) => WorkerEvent::Cancelled,
                        (Err(e), _) => WorkerEvent::Failed(e),
                    });
                }
                Err(TryRecvError::Empty) => return None,
                Err(TryRecvError::Disconnected) => {
                    self.job = None;
                    return Some(WorkerEvent::Failed(WorkerError::Stopped));
                }
            }
        }
    }

    pub fn progress(&self) -> Option<JobProgress> {
        let job = self.job.as_ref()?;
        let eta_secs = job.stepping_since.filter(|_| job.step > 0 && job.total > 0).map(|t| {
            let per = t.elapsed().as_secs_f64() / job.step as f64;
            per * (job.total - job.step.min(job.total)) as f64
        });
        let region_secs = match &job.kind {
            JobKind::Generate => None,
            JobKind::Regenerate { inpaint, .. } => {
                let (a, b) = inpaint.region_frames;
                let fps = crate::motion::features::FEATURE_FPS;
                Some((a as f32 / fps, b as f32 / fps))
            }
        };
        Some(JobProgress {
            step: job.step,
            total: job.total,
            loading: job.stepping_since.is_none(),
            elapsed_secs: job.started.elapsed().as_secs_f64(),
            eta_secs,
            region_secs,
            previews: job.previews,
            first_preview_secs: job.first_preview_secs,
        })
    }

    /// The running job's take as it forms (the latest step's x̂0), once a step is done.
    pub fn preview(&self) -> Option<Arc<Motion>> {
        self.job.as_ref()?.preview.clone()
    }
}
