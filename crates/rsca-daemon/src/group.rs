//! Model groups: sessions naming the same `model_group` share one ensemble and its replay
//! buffer (DESIGN "Sessions"). Every member's transitions go into the group's buffer; the group
//! is pre-trained once it holds `warmup_steps` transitions and then updated every
//! `train_every` group steps, off the hot path; each member swaps the group's newest weights in
//! at the start of its next step.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use arc_swap::ArcSwap;
use rsca_core::ActionSpace;
use rsca_core::agent::{TrainingJob, TrainingKind};
use rsca_core::ensemble::Ensemble;
use rsca_core::replay::{Replay, TransitionRef};
use rsca_core::uncertainty::Calibrator;

use crate::SessionError;
use crate::trainer::{Trainer, WeightsSlot};

/// One shared model.
pub struct Group {
    name: String,
    obs_dim: usize,
    action: ActionSpace,
    current: ArcSwap<Ensemble>,
    version: AtomicU64,
    replay: Mutex<Replay>,
    steps: AtomicU64,
    warmup_steps: usize,
    train_every: u64,
    slot: Arc<WeightsSlot>,
    members: AtomicU64,
    /// measures the nominal reference after the group's fit (its first member's L-layer)
    calibrator: Calibrator,
}

impl Group {
    /// The group's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Version of the current weights (bumped on every swap).
    pub fn version(&self) -> u64 {
        self.version.load(Ordering::Acquire)
    }

    /// The current weights.
    pub fn current(&self) -> Arc<Ensemble> {
        self.current.load_full()
    }

    /// Sessions attached.
    pub fn members(&self) -> u64 {
        self.members.load(Ordering::Relaxed)
    }

    /// Transitions in the shared buffer.
    pub fn buffered(&self) -> usize {
        self.replay.lock().map(|r| r.len()).unwrap_or(0)
    }

    /// Publishes finished training, if any (called by members at the start of a step).
    pub fn collect(&self) {
        if let Some(e) = self.slot.take() {
            self.current.store(e);
            self.version.fetch_add(1, Ordering::AcqRel);
        }
    }

    /// Adds a member's transition and, when due, hands a training job to the trainer.
    pub fn record(&self, t: TransitionRef<'_>, trainer: &Trainer) {
        let job = {
            let Ok(mut r) = self.replay.lock() else {
                return;
            };
            if r.push_ref(t).is_err() {
                return;
            }
            let steps = self.steps.fetch_add(1, Ordering::AcqRel) + 1;
            let current = self.current.load_full();
            if self.slot.busy() {
                None
            } else if !current.is_fitted() {
                (self.warmup_steps > 0 && r.len() >= self.warmup_steps).then(|| TrainingJob {
                    data: r.recent_copy(r.len()),
                    base: current,
                    kind: TrainingKind::Fit,
                    calibrator: Some(self.calibrator.clone()),
                })
            } else if steps.is_multiple_of(self.train_every) {
                Some(TrainingJob {
                    data: r.recent_copy(current.config().online_window),
                    base: current,
                    kind: TrainingKind::Online { t: steps },
                    calibrator: None,
                })
            } else {
                None
            }
        };
        if let Some(job) = job {
            trainer.submit(job, &self.slot);
        }
    }

    pub(crate) fn leave(&self) {
        self.members.fetch_sub(1, Ordering::AcqRel);
    }
}

/// All groups of a daemon, by name.
#[derive(Default)]
pub struct Groups {
    by_name: Mutex<HashMap<String, Arc<Group>>>,
}

impl Groups {
    /// An empty registry.
    pub fn new() -> Self {
        Self::default()
    }

    /// Joins (or creates, with `ensemble` as its initial weights) the group `name`. Sessions of
    /// one group must agree on the observation and action spaces. The creating session's
    /// `calibrator` measures the group's nominal reference when its fit ends.
    #[allow(clippy::too_many_arguments)]
    pub fn join(
        &self,
        name: &str,
        ensemble: Ensemble,
        replay_capacity: usize,
        warmup_steps: usize,
        train_every: usize,
        calibrator: Calibrator,
    ) -> Result<Arc<Group>, SessionError> {
        let mut map = self
            .by_name
            .lock()
            .map_err(|_| SessionError::Internal("group registry poisoned".into()))?;
        if let Some(g) = map.get(name) {
            if g.obs_dim != ensemble.obs_dim() || &g.action != ensemble.action_space() {
                return Err(SessionError::GroupMismatch(name.to_string()));
            }
            g.members.fetch_add(1, Ordering::AcqRel);
            return Ok(Arc::clone(g));
        }
        let replay = Replay::new(
            replay_capacity,
            ensemble.obs_dim(),
            ensemble.action_space().dim(),
        )
        .map_err(|e| SessionError::Agent(e.to_string()))?;
        let g = Arc::new(Group {
            name: name.to_string(),
            obs_dim: ensemble.obs_dim(),
            action: ensemble.action_space().clone(),
            current: ArcSwap::from_pointee(ensemble),
            version: AtomicU64::new(0),
            replay: Mutex::new(replay),
            steps: AtomicU64::new(0),
            warmup_steps,
            train_every: train_every.max(1) as u64,
            slot: WeightsSlot::new(),
            members: AtomicU64::new(1),
            calibrator,
        });
        map.insert(name.to_string(), Arc::clone(&g));
        Ok(g)
    }

    /// Groups currently registered.
    pub fn len(&self) -> usize {
        self.by_name.lock().map(|m| m.len()).unwrap_or(0)
    }

    /// Whether no group exists.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
