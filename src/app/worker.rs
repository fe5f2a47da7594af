//! The background MOCO worker: one generation at a time on its own thread, with
//! progress, cancellation, and panics turned into error messages.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::moco::sampler::{generate, Models};
use crate::moco::scene::Scene;
use crate::moco::MocoError;
use crate::motion::Motion;

enum Msg {
    Loaded,
    Progress(usize, usize),
    Done(Result<Motion, WorkerError>),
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
}

/// What a finished job reports.
pub enum WorkerEvent {
    Finished { motion: Motion, scene: Scene, secs: f64 },
    Failed(WorkerError),
    Cancelled,
}

struct Job {
    rx: Receiver<Msg>,
    cancel: Arc<AtomicBool>,
    scene: Scene,
    started: Instant,
    /// When the first denoising step began (models loaded).
    stepping_since: Option<Instant>,
    step: usize,
    total: usize,
}

/// The worker; models are loaded on the first job and kept.
pub struct Worker {
    models_dir: PathBuf,
    models: Arc<Mutex<Option<Arc<Models>>>>,
    job: Option<Job>,
}

/// Where a running job is.
pub struct JobProgress {
    pub step: usize,
    pub total: usize,
    pub loading: bool,
    pub elapsed_secs: f64,
    /// Estimated seconds left, once a step has finished.
    pub eta_secs: Option<f64>,
}

impl Worker {
    pub fn new(models_dir: PathBuf) -> Worker {
        Worker {
            models_dir,
            models: Arc::new(Mutex::new(None)),
            job: None,
        }
    }

    pub fn models_dir(&self) -> &std::path::Path {
        &self.models_dir
    }

    pub fn is_busy(&self) -> bool {
        self.job.is_some()
    }

    /// Starts generating `scene` (a running job is cancelled first).
    pub fn start(&mut self, scene: Scene) {
        self.cancel();
        let (tx, rx) = channel();
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = cancel.clone();
        let models = self.models.clone();
        let dir = self.models_dir.clone();
        let job_scene = scene.clone();
        std::thread::spawn(move || {
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                let loaded = {
                    let mut slot = models.lock().map_err(|_| WorkerError::Poisoned)?;
                    slot.get_or_insert_with(|| Arc::new(Models::load(&dir))).clone()
                };
                let _ = tx.send(Msg::Loaded);
                let mut progress = |step: usize, total: usize| {
                    let _ = tx.send(Msg::Progress(step, total));
                };
                generate(&job_scene, &loaded, &mut progress, &flag)
                    .map(|g| g.motion)
                    .map_err(WorkerError::from)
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
        });
        self.job = Some(Job {
            rx,
            cancel,
            scene,
            started: Instant::now(),
            stepping_since: None,
            step: 0,
            total: 0,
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
                Ok(Msg::Done(r)) => {
                    let job = self.job.take()?;
                    return Some(match r {
                        Ok(motion) => WorkerEvent::Finished {
                            motion,
                            scene: job.scene,
                            secs: job.started.elapsed().as_secs_f64(),
                        },
                        Err(WorkerError::Generate(MocoError::Cancelled)) => WorkerEvent::Cancelled,
                        Err(_) if job.cancel.load(Ordering::Acquire) => WorkerEvent::Cancelled,
                        Err(e) => WorkerEvent::Failed(e),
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
        Some(JobProgress {
            step: job.step,
            total: job.total,
            loading: job.stepping_since.is_none(),
            elapsed_secs: job.started.elapsed().as_secs_f64(),
            eta_secs,
        })
    }
}
