//! One client's session: its agent, its training slot or model group, its deadline, and the
//! request → decision step, independent of the transport.
//!
//! A session's ensemble starts untrained: the client's L-layer acts for `warmup_steps`
//! transitions (the session's own pre-training data, SPEC §5 at the client's nominal
//! conditions), the ensemble is fitted off the hot path, and from then on the gate decides.
//! Online updates also run on the trainer; the session swaps finished weights in at the start
//! of a step and never waits for them.
//!
//! A session with `l_layer = "distill"` has no L-layer at first: its warm-up acts with the
//! client's actions (or random ones), then CEM acts while the L-layer is distilled from it
//! (rsca-core's `dagger`, the lab's implementation); each round's fit runs on the trainer like
//! the warm-up fit, and the gate starts with the distilled MLP.

use std::sync::Arc;
use std::time::Duration;

use rsca_core::ActionSpace;
use rsca_core::agent::{AgentConfig, AgentState, Decision, RscaAgent, StepInput};
use rsca_core::dagger::DaggerConfig;
use rsca_core::ensemble::Ensemble;
use rsca_core::policy::LPolicy;

use crate::SessionError;
use crate::group::{Group, Groups};
use crate::trainer::{PolicySlot, Trainer, WeightsSlot};
use rsca_core::uncertainty::{Calibrator, Trigger};

/// Everything a session is built from (decoded and validated from the client's spec).
#[derive(Debug, Clone)]
pub struct SessionSettings {
    /// observation length
    pub obs_dim: usize,
    /// action space
    pub action: ActionSpace,
    /// the agent (gate, planner, ensemble config, replay, warm-up, seed)
    pub agent: AgentConfig,
    /// the L-layer (`Client` while a distillation is configured)
    pub l_layer: LPolicy,
    /// [project] learn the L-layer by distillation (`l_layer = "distill"`)
    pub distill: Option<DaggerConfig>,
    /// per-step time budget
    pub deadline: Option<Duration>,
    /// shared model group
    pub model_group: Option<String>,
}

/// What the client asks for.
#[derive(Debug, Clone, Copy)]
pub enum Request<'a> {
    /// start an episode at `obs`
    Reset {
        /// s_0
        obs: &'a [f32],
        /// the client's own action for s_0 (`client` L-layer)
        client_action: Option<&'a [f32]>,
    },
    /// one control step
    Step {
        /// the step's observation, reward and flags
        input: StepInput<'a>,
    },
}

/// Counters of one session.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SessionStats {
    /// requests answered with a decision
    pub decisions: u64,
    /// requests answered with an error
    pub errors: u64,
    /// Slow-Mode decisions
    pub slow: u64,
    /// Slow-Mode decisions whose gate input the disagreement D set
    pub slow_disagreement: u64,
    /// Slow-Mode decisions whose gate input the surprise S set
    pub slow_surprise: u64,
    /// decisions whose budget cut the plan
    pub deadline_misses: u64,
    /// weight swaps received from the trainer
    pub swaps: u64,
    /// decisions for which CEM ran (Slow Mode, and a distillation's labelling plans)
    pub plans: u64,
    /// CEM iterations over all plans
    pub plan_iterations: u64,
    /// plans the time budget cut below the configured iterations I
    pub plans_cut: u64,
}

/// Whether a session's planner rolls its L-layer through the model (the project planner's
/// policy-prior rows and tail; rsca-core's `LPolicy::acts_on_states`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Prior {
    /// It does: the L-layer (linear, ONNX, distilled) acts on the model's states.
    Yes,
    /// The planner is configured for a prior or a tail but plans without both: the L-layer
    /// is the client's (it acts in the client's process, on real states only), or it is
    /// still being distilled from these plans.
    No,
    /// The spec's planner asks for neither (`policy_prior = 0`, `tail = 0`: Alg. 2).
    Off,
}

impl Prior {
    /// Why the planner has no prior, for a [`Prior::No`] session's log.
    fn reason(self, distilling: bool) -> Option<&'static str> {
        match self {
            Prior::No if distilling => Some(
                "the L-layer is still being distilled from these plans, so there is none to \
                 roll through the model yet",
            ),
            Prior::No => Some(
                "the L-layer is client-side (l_layer = client): it acts in the client's process \
                 on real states only, so the planner cannot roll it through the model",
            ),
            Prior::Yes | Prior::Off => None,
        }
    }
}

/// A live session.
pub struct Session {
    agent: RscaAgent,
    slot: Arc<WeightsSlot>,
    /// a distillation round on the trainer comes back here
    policy_slot: Arc<PolicySlot>,
    group: Option<Arc<Group>>,
    group_version: u64,
    deadline: Option<Duration>,
    closed: bool,
    stats: SessionStats,
    /// Set by the session's first plan when it runs without a prior: why, for one log line.
    no_prior_note: Option<&'static str>,
}

impl Session {
    /// Builds the agent (an untrained ensemble seeded from the spec) and joins the model group.
    pub fn new(settings: SessionSettings, groups: &Groups) -> Result<Session, SessionError> {
        // `online_training` false (the default of specs): the daemon trains on its trainer
        // threads, never inside a step; true: inline, deterministic (`inline_training`).
        let cfg = settings.agent.clone();
        if settings.distill.is_some() && settings.model_group.is_some() {
            return Err(SessionError::Spec(
                "l_layer = distill does not combine with a model group: each session distils \
                 from its own ensemble"
                    .into(),
            ));
        }
        if cfg.warmup_steps == 0 {
            return Err(SessionError::Spec(
                "warmup_steps must be >= 1: a session's ensemble is fitted on its own data".into(),
            ));
        }
        let mut ens_cfg = cfg.ensemble.clone();
        ens_cfg.seed = ens_cfg.seed.wrapping_add(cfg.seed.wrapping_mul(1000));
        let ensemble = Ensemble::new(
            settings.obs_dim,
            settings.action.clone(),
            cfg.task.needs_learned_reward(),
            ens_cfg,
        )
        .map_err(|e| SessionError::Spec(e.to_string()))?;
        let group = match &settings.model_group {
            Some(name) => Some(groups.join(
                name,
                ensemble.clone(),
                cfg.replay_capacity,
                cfg.warmup_steps,
                cfg.train_every,
                Calibrator::new(settings.l_layer.clone(), cfg.candidates(), cfg.seed),
            )?),
            None => None,
        };
        let start: Arc<Ensemble> = match &group {
            Some(g) => g.current(),
            None => Arc::new(ensemble),
        };
        let agent = match settings.distill {
            Some(d) => RscaAgent::new_distilling(cfg, settings.obs_dim, settings.action, start, d),
            None => RscaAgent::new(
                cfg,
                settings.obs_dim,
                settings.action,
                start,
                settings.l_layer,
            ),
        }
        .map_err(|e| SessionError::Spec(e.to_string()))?;
        Ok(Session {
            group_version: group.as_ref().map_or(0, |g| g.version()),
            agent,
            slot: WeightsSlot::new(),
            policy_slot: PolicySlot::new(),
            group,
            deadline: settings.deadline,
            closed: false,
            stats: SessionStats::default(),
            no_prior_note: None,
        })
    }

    /// A session that continues a checkpointed agent (its weights, buffer, gate, planner warm
    /// start, random streams and counters); `settings` must describe the same spaces.
    pub fn resume(
        settings: SessionSettings,
        groups: &Groups,
        state: AgentState,
    ) -> Result<Session, SessionError> {
        if state.obs_dim != settings.obs_dim || state.action != settings.action {
            return Err(SessionError::Spec(
                "the checkpoint was made for other observation/action spaces".into(),
            ));
        }
        let mut state = state;
        // An ONNX L-layer is stored as its source only: bind the file loaded for this open,
        // if it is the one the checkpoint was made with.
        match (&mut state.policy, &settings.l_layer) {
            (LPolicy::External(stored), LPolicy::External(loaded)) => stored
                .bind(loaded)
                .map_err(|e| SessionError::Onnx(format!("onnx changed: {e}")))?,
            (LPolicy::External(_), _) | (_, LPolicy::External(_)) => {
                return Err(SessionError::Spec(
                    "the checkpoint's L-layer is not the spec's".into(),
                ));
            }
            _ => {}
        }
        // A distilling session's checkpoint holds its distillation (in progress: resumed
        // from the pairs so far) or the distilled L-layer (not distilled again).
        if settings.distill.is_some()
            && state.distill.is_none()
            && !matches!(state.policy, LPolicy::Mlp(_))
        {
            return Err(SessionError::Spec(
                "the checkpoint holds neither a distillation nor a distilled L-layer".into(),
            ));
        }
        if let Some(d) = &state.distill
            && settings.distill.as_ref() != Some(d.config())
        {
            return Err(SessionError::Spec(
                "the checkpoint's distillation was configured otherwise".into(),
            ));
        }
        let mut s = Session::new(settings, groups)?;
        s.agent = RscaAgent::restore(state)
            .map_err(|e| SessionError::Spec(format!("checkpoint: {e}")))?;
        Ok(s)
    }

    /// Counters.
    pub fn stats(&self) -> SessionStats {
        self.stats
    }

    /// The agent (read-only).
    pub fn agent(&self) -> &RscaAgent {
        &self.agent
    }

    /// The per-decision time budget (the spec's `deadline_us` or the daemon's default).
    pub fn deadline(&self) -> Option<Duration> {
        self.deadline
    }

    /// The most CEM iterations one plan may run: with a time budget the planner's anytime cap
    /// (`CemConfig::iteration_cap`), without one exactly its `iterations`.
    pub fn iteration_cap(&self) -> usize {
        let cfg = &self.agent.config().planner;
        if self.deadline.is_some() {
            cfg.iteration_cap()
        } else {
            cfg.iterations
        }
    }

    /// Whether the planner gets the L-layer's policy prior now (it does as soon as the
    /// L-layer acts on model states; a `distill` session's does once it is distilled).
    pub fn prior(&self) -> Prior {
        let cfg = &self.agent.config().planner;
        if cfg.policy_prior == 0 && cfg.tail == 0 {
            Prior::Off
        } else if self.agent.policy().acts_on_states() && self.agent.distillation().is_none() {
            Prior::Yes
        } else {
            Prior::No
        }
    }

    /// Once, after the session's first plan if that plan had no policy prior ([`Prior::No`]):
    /// why, for the session's log.
    pub fn take_no_prior_note(&mut self) -> Option<&'static str> {
        self.no_prior_note.take()
    }

    /// Once, after a calibration window in which the world moved: the change point whose
    /// later decisions the reference left out (rsca-core's `window_drift`), for the session's
    /// log.
    pub fn take_calibration_drift(&mut self) -> Option<rsca_core::detector::WindowDrift> {
        self.agent.take_calibration_drift()
    }

    /// Ends the session: later requests get [`SessionError::Closed`].
    pub fn close(&mut self) {
        if !self.closed {
            self.closed = true;
            if let Some(g) = &self.group {
                g.leave();
            }
        }
    }

    /// Whether the session was closed.
    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// Swaps in weights that finished training since the last step.
    fn collect_weights(&mut self) {
        let fresh = match &self.group {
            Some(g) => {
                g.collect();
                let v = g.version();
                (v != self.group_version).then(|| {
                    self.group_version = v;
                    g.current()
                })
            }
            None => self.slot.take(),
        };
        if let Some(e) = fresh
            && self.agent.set_ensemble(e).is_ok()
        {
            self.stats.swaps += 1;
        }
        // A distillation round: busy is read before the result, since the trainer publishes
        // before it clears busy. Not busy and no result: the round failed or was dropped, so
        // the agent asks for it again.
        if self.agent.distillation().is_some() && !self.policy_slot.busy() {
            match self.policy_slot.take() {
                Some(r) => {
                    let (round, p) = (*r).clone();
                    if self.agent.set_distilled(round, p).is_err() {
                        self.agent.distill_job_dropped();
                    }
                }
                None => self.agent.distill_job_dropped(),
            }
        }
    }

    /// Answers one request. Errors are typed and leave the session usable (except after
    /// [`Session::close`]).
    pub fn handle(
        &mut self,
        req: Request<'_>,
        trainer: &Trainer,
    ) -> Result<Decision, SessionError> {
        if self.closed {
            self.stats.errors += 1;
            return Err(SessionError::Closed);
        }
        self.collect_weights();
        let out = match req {
            Request::Reset { obs, client_action } => self
                .agent
                .reset_within(obs, client_action, self.deadline)
                .map_err(SessionError::from),
            Request::Step { input } => {
                let r = self.agent.step_within(&input, self.deadline);
                if r.is_ok() {
                    self.after_transition(trainer);
                }
                r.map_err(SessionError::from)
            }
        };
        match &out {
            Ok(d) => {
                self.stats.decisions += 1;
                if d.mode == rsca_core::Mode::Slow {
                    self.stats.slow += 1;
                    match d.trigger {
                        Trigger::Disagreement => self.stats.slow_disagreement += 1,
                        // The CUSUM is the surprise's sequential test: counted with it.
                        Trigger::Surprise | Trigger::Cusum => self.stats.slow_surprise += 1,
                        Trigger::None | Trigger::Entropy => {}
                    }
                }
                self.stats.deadline_misses += u64::from(d.deadline_missed);
                if d.plan_iterations > 0 {
                    if self.stats.plans == 0 {
                        let distilling = self.agent.distillation().is_some();
                        self.no_prior_note = self.prior().reason(distilling);
                    }
                    self.stats.plans += 1;
                    self.stats.plan_iterations += u64::from(d.plan_iterations);
                    let i = self.agent.config().planner.iterations;
                    self.stats.plans_cut += u64::from((d.plan_iterations as usize) < i);
                }
            }
            Err(_) => self.stats.errors += 1,
        }
        out
    }

    /// Hands the new transition to the group, or this session's due training to the trainer.
    fn after_transition(&mut self, trainer: &Trainer) {
        match &self.group {
            Some(g) => {
                let r = self.agent.replay();
                if let Some(t) = r.len().checked_sub(1).and_then(|i| r.get(i)) {
                    g.record(t, trainer);
                }
            }
            None => {
                if !self.slot.busy()
                    && let Some(job) = self.agent.take_training_job()
                {
                    let kind = job.kind;
                    if !trainer.submit(job, &self.slot) {
                        self.agent.training_job_dropped(kind);
                    }
                }
                if !self.policy_slot.busy()
                    && let Some(job) = self.agent.take_distill_job()
                    && !trainer.submit_distill(job, &self.policy_slot)
                {
                    self.agent.distill_job_dropped();
                }
            }
        }
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        if !self.closed
            && let Some(g) = &self.group
        {
            g.leave();
        }
    }
}
