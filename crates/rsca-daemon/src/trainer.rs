//! The background trainer: ensembles refit off the hot path (DESIGN "hot path" 4).
//!
//! A session (or a model group) hands a [`TrainingJob`] to the trainer and keeps deciding with
//! its current weights; the trainer's thread runs the job and publishes the new ensemble in the
//! job's [`WeightsSlot`], from which the owner swaps it in atomically at the start of a later
//! step. A step never waits for training: submitting never blocks (a full queue drops the job
//! and counts it), and taking a result is one atomic swap. A distilling session's rounds
//! ([`DistillJob`], `l_layer = "distill"`) run the same way and come back in a [`PolicySlot`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

use arc_swap::ArcSwapOption;
use crossbeam_channel::{Receiver, Sender, TrySendError, bounded};
use rsca_core::agent::TrainingJob;
use rsca_core::dagger::DistillJob;
use rsca_core::ensemble::{Ensemble, EnsembleError};
use rsca_core::policy::{MlpPolicy, PolicyError};
use tracing::warn;

/// Where finished weights wait for their owner.
pub type WeightsSlot = Slot<Ensemble>;

/// Where a finished distillation round (its number and its MLP) waits for its session.
pub type PolicySlot = Slot<(usize, MlpPolicy)>;

/// Where a finished training result waits for its owner.
#[derive(Debug)]
pub struct Slot<T> {
    ready: ArcSwapOption<T>,
    /// Set after `ready` is stored: the step's check is one atomic load, not an arc-swap swap
    /// (whose debt bookkeeping showed in the per-step profile).
    fresh: AtomicBool,
    /// Jobs submitted and not finished (0 or 1 in normal operation).
    in_flight: AtomicU64,
}

impl<T> Default for Slot<T> {
    fn default() -> Self {
        Slot {
            ready: ArcSwapOption::empty(),
            fresh: AtomicBool::new(false),
            in_flight: AtomicU64::new(0),
        }
    }
}

impl<T> Slot<T> {
    /// An empty slot.
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    fn publish(&self, value: T) {
        self.ready.store(Some(Arc::new(value)));
        self.fresh.store(true, Ordering::Release);
    }

    /// The newest finished result, if one arrived since the last call.
    pub fn take(&self) -> Option<Arc<T>> {
        if !self.fresh.load(Ordering::Acquire) {
            return None;
        }
        self.fresh.store(false, Ordering::Release);
        self.ready.swap(None)
    }

    /// Whether a job for this slot is queued or running.
    pub fn busy(&self) -> bool {
        self.in_flight.load(Ordering::Acquire) > 0
    }
}

/// Counters of the trainer.
#[derive(Debug, Default)]
pub struct TrainerStats {
    /// jobs finished
    pub done: AtomicU64,
    /// jobs dropped because the queue was full
    pub dropped: AtomicU64,
    /// jobs that failed
    pub failed: AtomicU64,
    /// queued jobs not run: their session was gone, or the trainer was stopping
    pub abandoned: AtomicU64,
    /// jobs stopped midway for the same reasons (their results discarded)
    pub cancelled: AtomicU64,
}

enum Work {
    Ensemble {
        // Boxed: a TrainingJob (a replay copy's header, the calibrator) is several hundred
        // bytes, a DistillJob a few dozen, and every queue slot has the larger size.
        job: Box<TrainingJob>,
        slot: Arc<WeightsSlot>,
    },
    Distill {
        job: DistillJob,
        slot: Arc<PolicySlot>,
    },
}

/// How a job ended.
enum Outcome {
    Done,
    Cancelled,
    Failed(String),
}

impl Work {
    fn in_flight(&self) -> &AtomicU64 {
        match self {
            Work::Ensemble { slot, .. } => &slot.in_flight,
            Work::Distill { slot, .. } => &slot.in_flight,
        }
    }

    /// Only the job holds its slot: its session is gone.
    fn orphaned(&self) -> bool {
        match self {
            Work::Ensemble { slot, .. } => Arc::strong_count(slot) == 1,
            Work::Distill { slot, .. } => Arc::strong_count(slot) == 1,
        }
    }

    fn run(&self, stop: &dyn Fn() -> bool) -> Outcome {
        match self {
            Work::Ensemble { job, slot } => match job.run_until(stop) {
                Ok(e) => {
                    slot.publish(e);
                    Outcome::Done
                }
                Err(EnsembleError::Cancelled) => Outcome::Cancelled,
                Err(e) => Outcome::Failed(e.to_string()),
            },
            Work::Distill { job, slot } => match job.run_until(stop) {
                Ok(p) => {
                    slot.publish((job.round, p));
                    Outcome::Done
                }
                Err(PolicyError::Cancelled) => Outcome::Cancelled,
                Err(e) => Outcome::Failed(e.to_string()),
            },
        }
    }
}

/// Puts the calling (trainer) thread at the lowest CPU priority: a refit must yield the core
/// to a session's step at once, or every step that meets a 2 ms online update waits for it
/// (the p99 round trip was ≈ the update's duration before this).
fn lower_priority() {
    #[cfg(target_os = "linux")]
    {
        // SCHED_IDLE, not just nice 19: under EEVDF a nice-19 thread still runs out its slice
        // (milliseconds) before a woken session thread gets the core, while a SCHED_IDLE thread
        // yields at once. It needs no privilege.
        // SAFETY: sched_setscheduler with pid 0 changes only the calling thread's policy; the
        // param struct is fully initialised (priority 0, as SCHED_IDLE requires).
        let idle = unsafe {
            let param = libc::sched_param { sched_priority: 0 };
            libc::sched_setscheduler(0, libc::SCHED_IDLE, &param)
        };
        if idle == 0 {
            return;
        }
        // SAFETY: gettid has no preconditions; setpriority on our own thread id only changes
        // this thread's nice value (PRIO_PROCESS with a tid addresses one thread on Linux).
        let r = unsafe {
            let tid = libc::gettid();
            libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, 19)
        };
        if r != 0 {
            warn!("could not lower the trainer thread's priority");
        }
    }
}

/// Handle to the trainer threads; dropping it stops a running job at its next minibatch,
/// abandons the queued ones (their results would have no session to go to) and joins the
/// threads.
pub struct Trainer {
    tx: Option<Sender<Work>>,
    threads: Vec<JoinHandle<()>>,
    stats: Arc<TrainerStats>,
    stopping: Arc<AtomicBool>,
}

impl Trainer {
    /// Starts `threads` trainer threads with a queue of `queue` jobs, at the lowest CPU
    /// priority (SCHED_IDLE on Linux; see `lower_priority`).
    pub fn start(threads: usize, queue: usize) -> std::io::Result<Trainer> {
        Trainer::start_with(threads, queue, true)
    }

    /// [`Trainer::start`] whose threads keep the caller's priority when `idle` is false: for
    /// tests on a machine kept busy by other processes, where a SCHED_IDLE thread gets almost
    /// no CPU (its weight is a fifth of nice 19's) and a fit waits for minutes.
    pub fn start_with(threads: usize, queue: usize, idle: bool) -> std::io::Result<Trainer> {
        let (tx, rx): (Sender<Work>, Receiver<Work>) = bounded(queue.max(1));
        let stats = Arc::new(TrainerStats::default());
        let stopping = Arc::new(AtomicBool::new(false));
        let mut handles = Vec::new();
        for i in 0..threads.max(1) {
            let rx = rx.clone();
            let stats = Arc::clone(&stats);
            let stopping = Arc::clone(&stopping);
            handles.push(
                std::thread::Builder::new()
                    .name(format!("rsca-trainer-{i}"))
                    .spawn(move || {
                        if idle {
                            lower_priority();
                        }
                        for w in rx.iter() {
                            // Only the job holds the slot: its session is gone. Checked again
                            // before every minibatch, so that a shutdown never waits for a
                            // whole fit (at SCHED_IDLE on a loaded machine that could be
                            // minutes).
                            let pointless = || stopping.load(Ordering::Acquire) || w.orphaned();
                            if pointless() {
                                w.in_flight().fetch_sub(1, Ordering::AcqRel);
                                stats.abandoned.fetch_add(1, Ordering::Relaxed);
                                continue;
                            }
                            match w.run(&pointless) {
                                Outcome::Done => {
                                    stats.done.fetch_add(1, Ordering::Relaxed);
                                }
                                Outcome::Cancelled => {
                                    stats.cancelled.fetch_add(1, Ordering::Relaxed);
                                }
                                Outcome::Failed(e) => {
                                    warn!(error = %e, "training job failed");
                                    stats.failed.fetch_add(1, Ordering::Relaxed);
                                }
                            }
                            w.in_flight().fetch_sub(1, Ordering::AcqRel);
                        }
                    })?,
            );
        }
        Ok(Trainer {
            tx: Some(tx),
            threads: handles,
            stats,
            stopping,
        })
    }

    /// Queues a job without blocking; returns false (and counts it) if the queue is full.
    pub fn submit(&self, job: TrainingJob, slot: &Arc<WeightsSlot>) -> bool {
        slot.in_flight.fetch_add(1, Ordering::AcqRel);
        self.send(
            Work::Ensemble {
                job: Box::new(job),
                slot: Arc::clone(slot),
            },
            &slot.in_flight,
        )
    }

    /// Queues a distillation round without blocking; returns false (and counts it) if the
    /// queue is full.
    pub fn submit_distill(&self, job: DistillJob, slot: &Arc<PolicySlot>) -> bool {
        slot.in_flight.fetch_add(1, Ordering::AcqRel);
        self.send(
            Work::Distill {
                job,
                slot: Arc::clone(slot),
            },
            &slot.in_flight,
        )
    }

    fn send(&self, work: Work, in_flight: &AtomicU64) -> bool {
        let Some(tx) = &self.tx else {
            in_flight.fetch_sub(1, Ordering::AcqRel);
            return false;
        };
        match tx.try_send(work) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                in_flight.fetch_sub(1, Ordering::AcqRel);
                self.stats.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// The trainer's counters.
    pub fn stats(&self) -> &TrainerStats {
        &self.stats
    }
}

impl Drop for Trainer {
    fn drop(&mut self) {
        self.stopping.store(true, Ordering::Release);
        self.tx.take();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
