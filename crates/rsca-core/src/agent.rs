//! `RscaAgent::step(obs) → Decision`: one control step of RSCA (paper Alg. 1, DESIGN "hot path").
//!
//! Per step: store the transition (s_{t−1}, a_{t−1}, s_t) tagged with the caller's difficulty →
//! candidate actions from π_L (Discrete: all n; Box: M = 8 draws of π_L(s) + N(0, (0.1·range)²),
//! clipped; SPEC §3) → one batched forward pass gives U(s_t) (Eq. 6) and the surprise of the
//! transition, both on the observations plus the configured noise (the noise reaches the
//! ensemble's inputs only, §5.6) → the gate input (the configured signal, calibrated:
//! [`crate::uncertainty`]) → gate α_t (Eq. 2) and mode → the L-layer's action, or a CEM plan
//! (Alg. 2) in Slow Mode → every `train_every` steps one online update of the ensemble
//! (App. C.7). When the warm-up fit ends, the agent measures the ensemble's nominal reference
//! on the fit's validation split (the calibration).
//!
//! The agent owns four independent random streams (gate, planner, candidates, noise), all
//! derived from `seed`, so the same config and seed give the same decisions.

use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::dagger::{Dagger, DaggerConfig, DistillJob};
use crate::detector::{Cusum, CusumReference, WindowDrift, window_drift};
use crate::ensemble::{Ensemble, EnsembleConfig, EnsembleError, EnsembleScratch};
use crate::gate::{Gate, GateConfig, GateError, GateKind, GateStep};
use crate::iteration_cost::IterationCost;
use crate::lifecycle::{Due, Lifecycle, Stages};
use crate::planner::{CemConfig, PlanOutcome, Planner, PlannerError, RowPolicy, WarmStart};
use crate::policy::{LPolicy, MlpPolicy, PolicyError, PolicyScratch};
use crate::replay::{Replay, ReplayError};
use crate::spec::{ActionSpace, Mode, SpaceError, check_finite};
use crate::task::{Task, TaskMismatch};
use crate::uncertainty::{
    Calibration, Calibrator, Candidates, Reference, SURPRISE_WINDOW, Scales, SurpriseWindow,
    Trigger, surprise,
};

/// Largest action dimension a [`Decision`] carries inline.
pub const MAX_ACTION_DIM: usize = 64;

/// Agent configuration; defaults are SPEC.md's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Seed of the agent's random streams.
    pub seed: u64,
    /// Planning reward and termination.
    pub task: Task,
    /// The gate.
    pub gate: GateConfig,
    /// The planner.
    pub planner: CemConfig,
    /// The ensemble (used when the agent builds one itself; see [`RscaAgent::new`]).
    pub ensemble: EnsembleConfig,
    /// Replay capacity; 10,000.
    pub replay_capacity: usize,
    /// Online ensemble update every this many steps; 10.
    pub train_every: usize,
    /// Whether the agent trains its ensemble itself (inline, every `train_every` steps, and the
    /// warm-up fit); false when a host trains it elsewhere and swaps the weights in
    /// ([`RscaAgent::set_ensemble`]); true.
    pub online_training: bool,
    /// [project] For an ensemble that is not pre-trained: transitions collected with the L-layer
    /// alone before the first fit (the session's own pre-training); 0 = the ensemble arrives
    /// pre-trained.
    pub warmup_steps: usize,
    /// [project] With `warmup_steps` > 0 and `gate.calibration = "nominal"`: decisions after the
    /// warm-up fit during which the L-layer keeps acting and the gate's signals are recorded;
    /// the nominal reference is then measured on them (the states the gate will see, the model
    /// as it learns online) instead of on the fit's validation split; 5,000. 0: the validation
    /// split's reference is used at once.
    pub calibration_steps: usize,
    /// Box candidates M for U(s); 8.
    pub box_candidates: usize,
    /// Box candidate noise std as a fraction of (high − low); 0.1.
    pub candidate_noise: f32,
    /// Lag-Aware Replay's decay γ of older transitions' weights per step with U < τ (App. C.2;
    /// used when `ensemble.lag_aware_replay`); 0.99 [project].
    pub lar_gamma_decay: f64,
    /// Std of Gaussian noise added to the observation before the ensemble measures U
    /// (the noise ablation, §5.6; raw observation units); 0.
    pub obs_noise: f32,
    /// [project] What the online learning rate's clock t (lr_t = lr_0·0.99^(t/100), App.
    /// C.7) counts from: `session` (the paper's: every step since the agent began, so a
    /// long-running session stops learning), `fit` (the last warm-up fit) or `shift` (the
    /// fit, and every detected shift: α rising through 0.5); `shift`.
    pub lr_clock: LrClock,
}

/// [project] What the online learning rate's schedule counts from (see
/// [`AgentConfig::lr_clock`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrClock {
    /// Every step of the agent's life (App. C.7 as written).
    Session,
    /// Steps since the warm-up fit (or since the agent began, when it arrived fitted).
    Fit,
    /// Steps since the fit or the last detected shift, whichever is later.
    Shift,
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            seed: 0,
            task: Task::Cartpole,
            gate: GateConfig::default(),
            planner: CemConfig::default(),
            ensemble: EnsembleConfig::default(),
            replay_capacity: 10_000,
            train_every: 10,
            online_training: true,
            warmup_steps: 0,
            calibration_steps: 5000,
            box_candidates: 8,
            candidate_noise: 0.1,
            lar_gamma_decay: 0.99,
            obs_noise: 0.0,
            lr_clock: LrClock::Shift,
        }
    }
}

impl AgentConfig {
    /// The candidate actions U(s) is measured over (SPEC §3).
    pub fn candidates(&self) -> Candidates {
        Candidates {
            box_m: self.box_candidates,
            noise: self.candidate_noise,
        }
    }
}

/// Everything that can be wrong with an agent's setup or a step's input.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AgentError {
    /// Gate parameters.
    #[error("gate config: {0}")]
    Gate(#[from] GateError),
    /// Planner parameters.
    #[error("planner config: {0}")]
    Planner(#[from] PlannerError),
    /// Ensemble parameters or data.
    #[error("ensemble: {0}")]
    Ensemble(#[from] EnsembleError),
    /// The task does not fit the spaces.
    #[error(transparent)]
    Task(#[from] TaskMismatch),
    /// A space or an input vector.
    #[error(transparent)]
    Space(#[from] SpaceError),
    /// Replay buffer.
    #[error("replay: {0}")]
    Replay(#[from] ReplayError),
    /// Any other out-of-range setting.
    #[error("agent config: {0}")]
    Config(String),
    /// `step` before `reset`, or after the episode ended.
    #[error("step called without reset (no episode in progress)")]
    NoEpisode,
    /// A `client` L-layer needs the caller's action every step.
    #[error("the client L-layer needs an action with every step")]
    MissingClientAction,
    /// The L-layer's distillation (its config, data or a fit handed back).
    #[error("distillation: {0}")]
    Distill(#[from] PolicyError),
}

pub use crate::lifecycle::Phase;

/// What an agent asks its host to train when it does not train itself (`online_training =
/// false`): run [`TrainingJob::run`] anywhere, then hand the result to
/// [`RscaAgent::set_ensemble`]. The agent keeps deciding with the old weights meanwhile.
#[derive(Debug, Clone)]
pub struct TrainingJob {
    /// the weights to start from
    pub base: Arc<Ensemble>,
    /// a copy of the data to train on
    pub data: Replay,
    /// what to run
    pub kind: TrainingKind,
    /// measures the nominal reference after a [`TrainingKind::Fit`] (the agent's L-layer and
    /// candidates), so that calibration happens off the latency-critical path too
    pub calibrator: Option<Calibrator>,
}

/// The two kinds of training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum TrainingKind {
    /// the session's pre-training at the end of warm-up ([`Ensemble::fit`])
    Fit,
    /// an online update at environment step `t` ([`Ensemble::online_update`])
    Online {
        /// steps since the start
        t: u64,
    },
}

impl TrainingJob {
    /// Trains a copy of `base` and returns it.
    pub fn run(&self) -> Result<Ensemble, EnsembleError> {
        self.run_until(&|| false)
    }

    /// [`TrainingJob::run`] that gives up with [`EnsembleError::Cancelled`] once `stop()` holds
    /// (checked before every minibatch): an owner shutting down need not wait for a whole fit.
    pub fn run_until(&self, stop: &dyn Fn() -> bool) -> Result<Ensemble, EnsembleError> {
        let mut e = (*self.base).clone();
        match self.kind {
            TrainingKind::Fit => {
                e.fit_until(&self.data, stop)?;
                if let Some(c) = &self.calibrator {
                    let r = c.reference(&e, &self.data)?;
                    e.set_reference(r)?;
                }
            }
            TrainingKind::Online { t } => {
                e.online_update_until(&self.data, t, stop)?;
            }
        }
        Ok(e)
    }
}

/// Time spent in each part of a step, in microseconds (reports only; never used to decide).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// U(s) over the candidates
    pub uncertainty_us: f32,
    /// L-layer inference
    pub policy_us: f32,
    /// CEM (0 in Fast Mode)
    pub plan_us: f32,
    /// online update (0 when none ran)
    pub train_us: f32,
    /// the whole step
    pub total_us: f32,
}

/// The agent's answer for one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    action: [f32; MAX_ACTION_DIM],
    action_len: usize,
    /// Which layer acted.
    pub mode: Mode,
    /// What the gate chose (differs from `mode` only for the `frozen` gate).
    pub proposed: Mode,
    /// α_t after this step's update.
    pub alpha: f64,
    /// σ(k(x − τ)) of this step.
    pub alpha_raw: f64,
    /// U(s_t) (Eq. 6, mean over candidates): the disagreement D_t.
    pub uncertainty: f64,
    /// S_t, the surprise of the transition that led here ([`crate::uncertainty`]); at the
    /// first decision of an episode, the last transition's (0 before any).
    pub surprise: f64,
    /// The gate's input x_t: the configured signal after calibration (the L-layer's entropy
    /// for entropy gating).
    pub signal: f64,
    /// Which signal set x_t.
    pub trigger: Trigger,
    /// CEM iterations run (0 in Fast Mode).
    pub plan_iterations: u32,
    /// Whether an online update (or the warm-up fit) ran during this step.
    pub trained: bool,
    /// The session's own pre-training is not over (the warm-up fit is pending, the L-layer is
    /// being distilled, or the calibration window is open): the gate was not consulted.
    pub warming_up: bool,
    /// Which part of its life the agent made this decision in.
    pub phase: Phase,
    /// The episode ended with this step: `action` is not meant to be applied.
    pub done: bool,
    /// The step's time budget cut the plan short (best plan so far) or skipped it (L-layer).
    pub deadline_missed: bool,
    /// Where the time went.
    pub timings: Timings,
}

impl Decision {
    /// The action to apply (Discrete: one element holding the index).
    pub fn action(&self) -> &[f32] {
        &self.action[..self.action_len]
    }

    /// A decision made outside an agent (the lab's oracle planner): `action` (at most
    /// [`MAX_ACTION_DIM`] floats) by `mode`, with no signals; `done` ends the episode.
    pub fn external(action: &[f32], mode: Mode, plan_iterations: u32, done: bool) -> Decision {
        let mut a = [0.0f32; MAX_ACTION_DIM];
        let n = action.len().min(MAX_ACTION_DIM);
        a[..n].copy_from_slice(&action[..n]);
        Decision {
            action: a,
            action_len: n,
            mode,
            proposed: mode,
            alpha: if mode == Mode::Slow { 1.0 } else { 0.0 },
            alpha_raw: 0.0,
            uncertainty: 0.0,
            surprise: 0.0,
            signal: 0.0,
            trigger: Trigger::None,
            plan_iterations,
            trained: false,
            warming_up: false,
            phase: Phase::Gating,
            done,
            deadline_missed: false,
            timings: Timings::default(),
        }
    }
}

/// One control step's input from the simulator side.
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'a> {
    /// s_t, the observation after the previous action
    pub obs: &'a [f32],
    /// reward of the previous action
    pub reward: f32,
    /// s_t is terminal
    pub terminated: bool,
    /// the episode was cut by a time limit
    pub truncated: bool,
    /// difficulty tag for the transition (App. E), if the caller knows it
    pub difficulty: f64,
    /// the client's own L-layer action for s_t (required for the `client` L-layer)
    pub client_action: Option<&'a [f32]>,
}

/// Counters an agent keeps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct AgentCounters {
    /// transitions observed
    pub steps: u64,
    /// decisions made
    pub decisions: u64,
    /// decisions in Slow Mode (H-layer calls)
    pub h_calls: u64,
    /// online updates run
    pub online_updates: u64,
    /// episodes started
    pub episodes: u64,
    /// decisions whose time budget cut or skipped the plan
    pub deadline_misses: u64,
    /// [project] calibration windows in which the world moved and stayed moved (their
    /// reference was measured on the decisions before the change point: [`window_drift`])
    pub calibration_drifts: u64,
}

/// Everything an agent has learned and will act on, for checkpoints (issue: resume exactly
/// where a session left off): weights and standardisation, the replay buffer with its tags,
/// the gate's α, the planner's warm start, the random streams and the counters. Scratch
/// buffers and timing estimates are not part of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentState {
    /// The configuration the agent was built with.
    pub config: AgentConfig,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action space.
    pub action: ActionSpace,
    /// The ensemble (weights and standardisation).
    pub ensemble: Ensemble,
    /// The nominal model S is measured against, where it is no longer the ensemble itself
    /// (`None`: the ensemble, if it has a reference; see [`RscaAgent::nominal_model`]).
    pub nominal_model: Option<Ensemble>,
    /// The replay buffer with its difficulty tags.
    pub replay: Replay,
    /// The gate (α and hysteresis state).
    pub gate: Gate,
    /// The planner's warm start.
    pub planner: WarmStart,
    /// The L-layer.
    pub policy: LPolicy,
    /// The gate, planner, candidate and noise streams.
    pub rngs: [ChaCha8Rng; 4],
    /// s_{t−1}.
    pub prev_obs: Vec<f32>,
    /// a_{t−1}.
    pub prev_action: Vec<f32>,
    /// An episode is in progress.
    pub in_episode: bool,
    /// The planner acted on the previous step.
    pub planned_last_step: bool,
    /// The gate input of the last decision's state (Lag-Aware Replay's weight).
    pub last_signal: f64,
    /// S of the last transition measured.
    pub last_surprise: f64,
    /// The one-step surprises S is the median of.
    pub surprise_window: SurpriseWindow,
    /// The CUSUM on the one-step surprise (`signal = "cusum"`; it runs for every signal).
    pub cusum: Cusum,
    /// A transition was stored since the last decision (its surprise can be measured).
    pub transition_ready: bool,
    /// s_{t−1} as the ensemble saw it (with the observation noise).
    pub prev_signal_obs: Vec<f32>,
    /// The reference the agent measured in its calibration window (`None`: the ensemble's).
    pub reference: Option<Reference>,
    /// The calibration window so far: D of each recorded transition…
    pub calibration_disagreement: Vec<f32>,
    /// … and its residual `r` then the members' variance `v` (2·obs_dim values each).
    pub calibration_residuals: Vec<f64>,
    /// Lag-Aware Replay decay count.
    pub lar_decays: f64,
    /// Training due for the host.
    pub pending: Option<TrainingKind>,
    /// The step the online learning rate's clock counts from ([`LrClock`]).
    pub lr_epoch: u64,
    /// Counters.
    pub counters: AgentCounters,
    /// [project] The L-layer's distillation while it runs (`None` before a distilling agent's
    /// last round is installed, and always for other agents; the distilled L-layer is then
    /// `policy`).
    pub distill: Option<Dagger>,
}

/// The RSCA agent: ensemble, replay, gate, planner and L-layer of one control loop.
#[derive(Debug)]
pub struct RscaAgent {
    config: AgentConfig,
    obs_dim: usize,
    action: ActionSpace,
    ensemble: Arc<Ensemble>,
    replay: Replay,
    gate: Gate,
    planner: Planner,
    policy: LPolicy,
    rng_gate: ChaCha8Rng,
    rng_plan: ChaCha8Rng,
    rng_cand: ChaCha8Rng,
    rng_noise: ChaCha8Rng,
    ens_scratch: EnsembleScratch,
    /// The ensemble as it was when the reference in force was measured: S's model of the
    /// nominal physics (see [`RscaAgent::nominal_model`]).
    nominal: Option<Arc<Ensemble>>,
    /// Scratch of the nominal model's forward pass.
    nominal_scratch: EnsembleScratch,
    /// The last surprise row ran through the nominal model (its scratch holds the residual).
    residual_in_nominal: bool,
    pol_scratch: PolicyScratch,
    prev_obs: Vec<f32>,
    prev_action: Vec<f32>,
    in_episode: bool,
    planned_last_step: bool,
    candidates: Vec<f32>,
    noisy_obs: Vec<f32>,
    /// s_{t−1} as the ensemble saw it (noise included): the surprise row's input.
    prev_signal_obs: Vec<f32>,
    l_action: Vec<f32>,
    /// The gate input of the last decision's state (the next stored transition starts there).
    last_signal: f64,
    /// S of the last transition measured (carried to an episode's first decision).
    last_surprise: f64,
    /// The last one-step surprises; S is their median (it spans episodes).
    surprise_window: SurpriseWindow,
    /// G_t of the sequential test on the one-step surprise, against `cusum_reference`.
    cusum: Cusum,
    /// The test's reference: the reference in force's, if it has one.
    cusum_reference: Option<CusumReference>,
    /// The drift the last calibration window found, until the host takes it.
    last_drift: Option<WindowDrift>,
    /// A transition was stored since the last decision.
    transition_ready: bool,
    /// c_D, c_S: derived from the gate config and the reference in force.
    scales: Scales,
    /// The reference measured in the agent's own calibration window, once it has ended.
    reference: Option<Reference>,
    /// The calibration window's records so far (see [`AgentState`]); capacity reserved when
    /// the agent is built, so recording allocates nothing.
    cal_disagreement: Vec<f32>,
    cal_residuals: Vec<f64>,
    /// r and v of the last transition (scratch for recording).
    cal_r: Vec<f64>,
    cal_v: Vec<f64>,
    /// Lag-Aware Replay: steps so far with U < τ (each decays older weights by γ).
    lar_decays: f64,
    /// Wall time of one CEM iteration, µs (for time budgets).
    iter_cost: IterationCost,
    /// Training due for the host (when the agent does not train itself).
    pending: Option<TrainingKind>,
    /// The warm-up fit was handed out and its result is not in yet.
    fit_handed_out: bool,
    counters: AgentCounters,
    /// [project] The L-layer's distillation while it runs (see [`RscaAgent::new_distilling`]).
    dagger: Option<Dagger>,
    /// What the last plan did (iterations, predicted returns of the best sequence and of the
    /// L-layer's rollout).
    last_plan: Option<PlanOutcome>,
    /// The step the online learning rate's clock counts from ([`LrClock`]).
    lr_epoch: u64,
    /// Where the agent is in its life (warm-up → distil → calibrate → gate).
    life: Lifecycle,
}

/// Why an agent refuses a fitted ensemble under `calibration = "nominal"`.
const NO_REFERENCE: &str = "calibration = \"nominal\" needs the fitted ensemble's nominal \
    reference (measure it with uncertainty::Calibrator after the fit), or set calibration = \"none\"";

fn stream(seed: u64, id: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(id);
    r
}

impl RscaAgent {
    /// Builds an agent around a (pre-trained) ensemble and L-layer; validates everything.
    pub fn new(
        config: AgentConfig,
        obs_dim: usize,
        action: ActionSpace,
        ensemble: impl Into<Arc<Ensemble>>,
        policy: LPolicy,
    ) -> Result<Self, AgentError> {
        let ensemble: Arc<Ensemble> = ensemble.into();
        action.validate()?;
        if obs_dim == 0 {
            return Err(SpaceError::EmptyObservation.into());
        }
        if action.dim() > MAX_ACTION_DIM {
            return Err(AgentError::Config(format!(
                "action dimension {} exceeds {MAX_ACTION_DIM}",
                action.dim()
            )));
        }
        config.task.check(obs_dim, &action)?;
        config.ensemble.validate()?;
        if ensemble.obs_dim() != obs_dim || ensemble.action_space() != &action {
            return Err(AgentError::Config(format!(
                "ensemble was built for obs_dim {} and {:?}, agent has {} and {:?}",
                ensemble.obs_dim(),
                ensemble.action_space(),
                obs_dim,
                action
            )));
        }
        if config.task.needs_learned_reward() && !ensemble.has_learned_reward() {
            return Err(AgentError::Config(
                "task `learned` needs an ensemble with a reward output".into(),
            ));
        }
        if config.train_every == 0 {
            return Err(AgentError::Config("train_every must be >= 1".into()));
        }
        if !action.is_discrete() && config.box_candidates == 0 {
            return Err(AgentError::Config("box_candidates must be >= 1".into()));
        }
        if !(config.lar_gamma_decay > 0.0 && config.lar_gamma_decay <= 1.0) {
            return Err(AgentError::Config(
                "lar_gamma_decay must be in (0, 1]".into(),
            ));
        }
        let ok = |x: f32| x >= 0.0 && x.is_finite();
        if !ok(config.candidate_noise) || !ok(config.obs_noise) {
            return Err(AgentError::Config(
                "candidate_noise and obs_noise must be finite and >= 0".into(),
            ));
        }
        if config.gate.kind == GateKind::Entropy && !matches!(policy, LPolicy::Mlp(_)) {
            return Err(AgentError::Config(
                "entropy gating needs the distilled (mlp) L-layer: it gates on H(pi_L(.|s))".into(),
            ));
        }
        if let LPolicy::Mlp(p) = &policy
            && p.action_space() != &action
        {
            return Err(AgentError::Config(
                "L-layer action space differs from the agent's".into(),
            ));
        }
        let gate = Gate::new(config.gate.clone())?;
        let planner = Planner::new(config.planner.clone(), action.clone(), config.task, obs_dim)?;
        let replay = Replay::new(config.replay_capacity, obs_dim, action.dim())?;
        if config.gate.calibration == Calibration::Nominal
            && ensemble.is_fitted()
            && ensemble.reference().is_none()
        {
            return Err(AgentError::Config(NO_REFERENCE.into()));
        }
        let nominal = ensemble
            .reference()
            .is_some()
            .then(|| Arc::clone(&ensemble));
        let m = config.candidates().count(&action);
        let scales = Scales::new(&config.gate, ensemble.reference());
        let cusum_reference = ensemble.reference().and_then(|r| r.cusum);
        let cal_n = if config.warmup_steps > 0 && config.gate.calibration == Calibration::Nominal {
            config.calibration_steps
        } else {
            0
        };
        let seed = config.seed;
        let life = Lifecycle::new(Self::stages(&config, false), ensemble.is_fitted());
        Ok(RscaAgent {
            life,
            obs_dim,
            ensemble,
            replay,
            gate,
            planner,
            policy,
            rng_gate: stream(seed, 1),
            rng_plan: stream(seed, 2),
            rng_cand: stream(seed, 3),
            rng_noise: stream(seed, 4),
            ens_scratch: EnsembleScratch::new(),
            nominal,
            nominal_scratch: EnsembleScratch::new(),
            residual_in_nominal: false,
            pol_scratch: PolicyScratch::new(),
            prev_obs: vec![0.0; obs_dim],
            prev_action: vec![0.0; action.dim()],
            in_episode: false,
            planned_last_step: false,
            candidates: vec![0.0; m * action.dim()],
            noisy_obs: vec![0.0; obs_dim],
            prev_signal_obs: vec![0.0; obs_dim],
            l_action: vec![0.0; action.dim()],
            last_signal: 0.0,
            last_surprise: 0.0,
            surprise_window: SurpriseWindow::default(),
            cusum: Cusum::default(),
            cusum_reference,
            last_drift: None,
            transition_ready: false,
            scales,
            reference: None,
            cal_disagreement: Vec::with_capacity(cal_n),
            cal_residuals: Vec::with_capacity(cal_n * 2 * obs_dim),
            cal_r: vec![0.0; obs_dim],
            cal_v: vec![0.0; obs_dim],
            lar_decays: 0.0,
            iter_cost: IterationCost::new(),
            pending: None,
            fit_handed_out: false,
            counters: AgentCounters::default(),
            dagger: None,
            last_plan: None,
            lr_epoch: 0,
            action,
            config,
        })
    }

    /// [project] An agent that learns its own L-layer (the daemon's `l_layer = "distill"`):
    /// it warms up with the client's actions if it is sent them and random ones otherwise,
    /// fits its ensemble (`warmup_steps`; 0 = `ensemble` arrives fitted), then distils an MLP
    /// from CEM with DAgger rounds ([`crate::dagger`], SPEC §5) while CEM plans every step, then
    /// (after the calibration window, under `calibration = "nominal"`) gates with it. Until
    /// its last round is installed the L-layer is [`LPolicy::Client`] with optional actions,
    /// and the online updates wait (the teacher's model stays the warm-up fit, as in the lab's
    /// pre-training). Distillation rounds run inside the step with `online_training`, else on
    /// the host ([`RscaAgent::take_distill_job`]).
    pub fn new_distilling(
        config: AgentConfig,
        obs_dim: usize,
        action: ActionSpace,
        ensemble: impl Into<Arc<Ensemble>>,
        distill: DaggerConfig,
    ) -> Result<Self, AgentError> {
        let seed = config.seed;
        let mut a = RscaAgent::new(config, obs_dim, action, ensemble, LPolicy::Client)?;
        if a.config.warmup_steps == 0 && !a.ensemble.is_fitted() {
            return Err(AgentError::Config(
                "a distilling agent needs warmup_steps >= 1 or a fitted ensemble".into(),
            ));
        }
        a.dagger = Some(Dagger::new(
            distill,
            obs_dim,
            a.action.clone(),
            seed ^ 0x0d15_7111,
        )?);
        a.life = Lifecycle::new(Self::stages(&a.config, true), a.ensemble.is_fitted());
        Ok(a)
    }

    /// Where the agent is in its life: the phase its next decision is made in.
    pub fn phase(&self) -> Phase {
        self.life.phase()
    }

    /// The stages of a life under `config` ([`crate::lifecycle`]): a warm-up of its own, a
    /// distillation, and a calibration window where the agent warms up itself, calibrates
    /// on the nominal reference and its gate reads the signal.
    fn stages(config: &AgentConfig, distil: bool) -> Stages {
        Stages {
            warmup_steps: config.warmup_steps,
            distil,
            calibrate: config.warmup_steps > 0
                && config.calibration_steps > 0
                && config.gate.calibration == Calibration::Nominal
                && config.gate.kind.reads_signal(),
        }
    }

    /// The distillation in progress (`None` once installed, or for agents that do not distil).
    pub fn distillation(&self) -> Option<&Dagger> {
        self.dagger.as_ref()
    }

    /// The L-layer.
    pub fn policy(&self) -> &LPolicy {
        &self.policy
    }

    /// The distillation round the host should run now, if any (only when `online_training`
    /// is false): copies the pairs, so call it off the latency-critical part of a step. Give
    /// the result to [`RscaAgent::set_distilled`]; meanwhile the agent keeps acting as the
    /// round did (round 0: CEM) without recording.
    pub fn take_distill_job(&mut self) -> Option<DistillJob> {
        if self.config.online_training || self.fit_pending() {
            return None;
        }
        let d = self.dagger.as_mut()?;
        d.fit_due().then(|| d.job())
    }

    /// The host could not run the distillation it took: it is asked for again.
    pub fn distill_job_dropped(&mut self) {
        if let Some(d) = &mut self.dagger {
            d.job_dropped();
        }
    }

    /// Installs the MLP of distillation round `round` (from [`DistillJob::run`]); after the
    /// last round it becomes the agent's L-layer, and the calibration window (if any) or the
    /// gate follows.
    pub fn set_distilled(&mut self, round: usize, policy: MlpPolicy) -> Result<(), AgentError> {
        let d = self
            .dagger
            .as_mut()
            .ok_or_else(|| AgentError::Config("this agent is not distilling".into()))?;
        d.install(round, policy)?;
        if d.is_done()
            && let Some(p) = self.dagger.take().and_then(|d| d.policy().cloned())
        {
            self.policy = LPolicy::Mlp(p);
            // The gate starts (or its calibration window opens) with the new L-layer.
            self.planned_last_step = false;
            self.life.distilled();
        }
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &AgentConfig {
        &self.config
    }

    /// A copy of everything the agent has learned and will act on (see [`AgentState`]).
    pub fn snapshot(&self) -> AgentState {
        AgentState {
            config: self.config.clone(),
            obs_dim: self.obs_dim,
            action: self.action.clone(),
            ensemble: (*self.ensemble).clone(),
            nominal_model: self
                .nominal
                .as_ref()
                .filter(|n| !Arc::ptr_eq(n, &self.ensemble))
                .map(|n| (**n).clone()),
            replay: self.replay.clone(),
            gate: self.gate.clone(),
            planner: self.planner.warm_start(),
            policy: self.policy.clone(),
            rngs: [
                self.rng_gate.clone(),
                self.rng_plan.clone(),
                self.rng_cand.clone(),
                self.rng_noise.clone(),
            ],
            prev_obs: self.prev_obs.clone(),
            prev_action: self.prev_action.clone(),
            in_episode: self.in_episode,
            planned_last_step: self.planned_last_step,
            last_signal: self.last_signal,
            last_surprise: self.last_surprise,
            surprise_window: self.surprise_window,
            cusum: self.cusum,
            transition_ready: self.transition_ready,
            prev_signal_obs: self.prev_signal_obs.clone(),
            reference: self.reference.clone(),
            calibration_disagreement: self.cal_disagreement.clone(),
            calibration_residuals: self.cal_residuals.clone(),
            lar_decays: self.lar_decays,
            pending: self.pending,
            lr_epoch: self.lr_epoch,
            counters: self.counters,
            distill: self.dagger.clone(),
        }
    }

    /// An agent that continues exactly where `state` was taken: the same decisions follow
    /// for the same inputs (with `online_training`; a host that trains elsewhere re-issues a
    /// warm-up fit that was in flight). Every part is validated as in [`RscaAgent::new`].
    pub fn restore(state: AgentState) -> Result<Self, AgentError> {
        let AgentState {
            config,
            obs_dim,
            action,
            ensemble,
            nominal_model,
            replay,
            gate,
            planner,
            policy,
            rngs,
            prev_obs,
            prev_action,
            in_episode,
            planned_last_step,
            last_signal,
            last_surprise,
            surprise_window,
            cusum,
            transition_ready,
            prev_signal_obs,
            reference,
            calibration_disagreement,
            calibration_residuals,
            lar_decays,
            pending,
            lr_epoch,
            counters,
            distill,
        } = state;
        let mut a = RscaAgent::new(config, obs_dim, action, ensemble, policy)?;
        let ad = a.action.dim();
        replay.check()?;
        if replay.obs_dim() != obs_dim
            || replay.act_dim() != a.replay.act_dim()
            || replay.capacity() != a.config.replay_capacity
        {
            return Err(AgentError::Config("replay buffer shape differs".into()));
        }
        if gate.config() != &a.config.gate {
            return Err(AgentError::Config("gate state of another config".into()));
        }
        if prev_obs.len() != obs_dim || prev_action.len() != ad || prev_signal_obs.len() != obs_dim
        {
            return Err(AgentError::Config(
                "previous transition shape differs".into(),
            ));
        }
        a.planner.set_warm_start(planner)?;
        if let Some(n) = nominal_model {
            a.set_nominal_model(Arc::new(n))?;
        }
        let [g, p, c, n] = rngs;
        a.replay = replay;
        a.gate = gate;
        a.rng_gate = g;
        a.rng_plan = p;
        a.rng_cand = c;
        a.rng_noise = n;
        a.prev_obs = prev_obs;
        a.prev_action = prev_action;
        a.in_episode = in_episode;
        a.planned_last_step = planned_last_step;
        a.last_signal = last_signal;
        a.last_surprise = last_surprise;
        if !surprise_window.is_valid() {
            return Err(AgentError::Config(
                "surprise window state is malformed".into(),
            ));
        }
        a.surprise_window = surprise_window;
        a.transition_ready = transition_ready;
        a.prev_signal_obs = prev_signal_obs;
        if calibration_residuals.len() != 2 * obs_dim * calibration_disagreement.len()
            || calibration_disagreement.len() > a.config.calibration_steps
            || reference
                .as_ref()
                .is_some_and(|r| r.residual_var.len() != obs_dim)
        {
            return Err(AgentError::Config(
                "calibration window state differs in shape".into(),
            ));
        }
        a.cal_disagreement
            .extend_from_slice(&calibration_disagreement);
        a.cal_residuals.extend_from_slice(&calibration_residuals);
        a.reference = reference;
        a.rescale();
        if !cusum.is_valid() {
            return Err(AgentError::Config("CUSUM state is malformed".into()));
        }
        a.cusum = cusum;
        a.lar_decays = lar_decays;
        a.pending = pending;
        if lr_epoch > counters.steps {
            return Err(AgentError::Config(
                "learning-rate clock starts after the last step".into(),
            ));
        }
        a.lr_epoch = lr_epoch;
        a.counters = counters;
        if let Some(mut d) = distill {
            if !matches!(a.policy, LPolicy::Client) {
                return Err(AgentError::Config(
                    "a distillation in progress with an L-layer already set".into(),
                ));
            }
            // A round whose fit was in flight when the state was taken is handed out again
            // (inline: run at the next step).
            d.check_restored(obs_dim, &a.action)?;
            a.dagger = Some(d);
        }
        a.life = Lifecycle::resume(
            Self::stages(&a.config, a.dagger.is_some()),
            a.ensemble.is_fitted(),
            a.dagger.is_some(),
            a.reference.is_some(),
        );
        Ok(a)
    }
    /// The ensemble.
    pub fn ensemble(&self) -> &Ensemble {
        &self.ensemble
    }
    /// A shared handle on the current ensemble (for a host that trains a copy elsewhere).
    pub fn ensemble_handle(&self) -> Arc<Ensemble> {
        Arc::clone(&self.ensemble)
    }
    /// Swaps in new weights (trained elsewhere) from the next decision on. The replacement must
    /// have the same dimensions.
    pub fn set_ensemble(&mut self, ensemble: Arc<Ensemble>) -> Result<(), AgentError> {
        if ensemble.obs_dim() != self.obs_dim
            || ensemble.action_space() != &self.action
            || ensemble.has_learned_reward() != self.ensemble.has_learned_reward()
        {
            return Err(AgentError::Config(
                "replacement ensemble has different dimensions".into(),
            ));
        }
        if self.config.gate.calibration == Calibration::Nominal
            && ensemble.is_fitted()
            && ensemble.reference().is_none()
            && self.reference.is_none()
        {
            return Err(AgentError::Config(NO_REFERENCE.into()));
        }
        if ensemble.online_updates() > self.ensemble.online_updates() {
            self.counters.online_updates += 1;
        }
        // A new fit brings a new reference, and with it a new nominal model; an online update
        // carries its base's reference along and leaves the nominal model as it was.
        let nominal_reference = self.nominal.as_ref().and_then(|n| n.reference());
        if ensemble.reference().is_some() && ensemble.reference() != nominal_reference {
            self.nominal = Some(Arc::clone(&ensemble));
            self.restart_lr_clock(LrClock::Fit);
        }
        if ensemble.is_fitted() {
            // The host's warm-up fit is in (later swaps change no phase).
            self.life.fitted();
        }
        self.ensemble = ensemble;
        self.rescale();
        Ok(())
    }

    /// The model S is measured against: the ensemble as it was when its reference was
    /// measured (the end of pre-training or of the warm-up fit), kept while the ensemble itself
    /// learns online. Online learning fits a changed world within a few hundred steps, so a
    /// surprise against the learning ensemble fades while the physics are still changed (and
    /// returns, the other way, when they change back); against the nominal model S keeps
    /// asking one question, "are these the physics the L-layer was calibrated for?", and its
    /// nominal distribution stays the reference's. `None` before any fit. The planner and D
    /// use the learning ensemble.
    pub fn nominal_model(&self) -> Option<&Ensemble> {
        self.nominal.as_deref()
    }

    /// [project] Measures S against `nominal` from now on: a model of the nominal physics
    /// fitted apart from the learning ensemble, on data that covers the states the L-layer
    /// visits (the lab's pre-training fits one on random play plus L-layer episodes; see
    /// `rsca_lab::pretrain`). It stays frozen like any nominal model; a later fit that brings
    /// a new reference replaces it. Refused unless it has this agent's spaces and a reference.
    pub fn set_nominal_model(&mut self, nominal: Arc<Ensemble>) -> Result<(), AgentError> {
        if nominal.obs_dim() != self.obs_dim
            || nominal.action_space() != &self.action
            || nominal.has_learned_reward() != self.ensemble.has_learned_reward()
            || nominal.reference().is_none()
        {
            return Err(AgentError::Config(
                "nominal model differs in shape or has no reference".into(),
            ));
        }
        self.nominal = Some(nominal);
        Ok(())
    }

    /// The nominal reference the gate's calibration uses: the one this agent measured in its
    /// calibration window, else its ensemble's.
    pub fn reference_in_force(&self) -> Option<&Reference> {
        self.reference.as_ref().or(self.ensemble.reference())
    }

    /// Derives c_D and c_S from the reference in force; the CUSUM starts again from 0 when
    /// that reference's test is not the one it ran against (an online update's swap keeps it).
    fn rescale(&mut self) {
        self.scales = Scales::new(&self.config.gate, self.reference_in_force());
        let test = self.reference_in_force().and_then(|r| r.cusum);
        if test != self.cusum_reference {
            self.cusum.reset();
            self.cusum_reference = test;
        }
    }

    /// The sequential test's statistic G_t and its threshold h (`None` before a reference
    /// with a CUSUM is in force).
    pub fn cusum(&self) -> Option<(f64, f64)> {
        self.cusum_reference
            .as_ref()
            .map(|r| (self.cusum.statistic(), r.h))
    }

    /// What measures this agent's nominal reference: its L-layer and candidates.
    pub fn calibrator(&self) -> Calibrator {
        Calibrator::new(
            self.policy.clone(),
            self.config.candidates(),
            self.config.seed,
        )
    }

    /// The scale factors the gate input uses now (1 without calibration or reference).
    pub fn scales(&self) -> Scales {
        self.scales
    }
    /// The training the host should run now, if any (only when `online_training` is false).
    /// Copies the data it needs, so call it off the latency-critical part of a step.
    pub fn take_training_job(&mut self) -> Option<TrainingJob> {
        let kind = self.pending.take()?;
        let n = match kind {
            TrainingKind::Fit => {
                self.fit_handed_out = true;
                self.replay.len()
            }
            TrainingKind::Online { .. } => self.ensemble.config().online_window,
        };
        Some(TrainingJob {
            base: Arc::clone(&self.ensemble),
            data: self.replay.recent_copy(n),
            kind,
            calibrator: (kind == TrainingKind::Fit).then(|| self.calibrator()),
        })
    }

    /// The host could not run the job it took (its queue was full): a warm-up fit is asked
    /// for again at the next step, or the session would warm up forever; a dropped online
    /// update needs nothing, since the next one supersedes it.
    pub fn training_job_dropped(&mut self, kind: TrainingKind) {
        if kind == TrainingKind::Fit && self.fit_pending() {
            self.fit_handed_out = false;
        }
    }

    /// True while the session's own pre-training is pending: its warm-up fit (see
    /// `warmup_steps`) or its calibration window (`calibration_steps`). The L-layer acts and
    /// the gate is not consulted meanwhile.
    pub fn is_warming_up(&self) -> bool {
        self.life.is_warming_up()
    }

    /// The warm-up fit has not happened yet.
    fn fit_pending(&self) -> bool {
        self.life.phase() == Phase::Warmup
    }
    /// The replay buffer.
    pub fn replay(&self) -> &Replay {
        &self.replay
    }
    /// The gate.
    pub fn gate(&self) -> &Gate {
        &self.gate
    }
    /// Counters.
    pub fn counters(&self) -> AgentCounters {
        self.counters
    }
    /// The action space.
    pub fn action_space(&self) -> &ActionSpace {
        &self.action
    }
    /// The observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Starts an episode at `obs` and decides its first action. Once gating, the gate starts
    /// the episode afresh under [`GateConfig::episode_probe`](crate::gate::GateConfig) (the
    /// default); without it (the paper's) α and S carry over: the sweep is one continuous
    /// experience.
    pub fn reset(
        &mut self,
        obs: &[f32],
        client_action: Option<&[f32]>,
    ) -> Result<Decision, AgentError> {
        self.reset_within(obs, client_action, None)
    }

    /// [`RscaAgent::reset`] with a time budget for the decision (see [`RscaAgent::step_within`]).
    pub fn reset_within(
        &mut self,
        obs: &[f32],
        client_action: Option<&[f32]>,
        budget: Option<Duration>,
    ) -> Result<Decision, AgentError> {
        check_finite("obs", obs, self.obs_dim)?;
        self.check_client(client_action)?;
        self.counters.episodes += 1;
        self.in_episode = true;
        self.planned_last_step = false;
        self.transition_ready = false;
        self.planner.reset();
        let t0 = Instant::now();
        let phase = self.phase();
        if phase == Phase::Gating && self.config.gate.episode_probe {
            self.probe();
        }
        let mut d = self.decide(obs, client_action, budget.map(|b| (t0, b)));
        d.phase = phase;
        d.timings.total_us = t0.elapsed().as_secs_f32() * 1e6;
        Ok(d)
    }

    /// [`GateConfig::episode_probe`](crate::gate::GateConfig::episode_probe): the gate
    /// starts the episode at α = 0 and S's window at the reference's median S (emptied
    /// without a reference). S then reads nominal until more than half of the window is this
    /// episode's: one surprising transition at a reset does not fire, and a shift that
    /// persists does again. The CUSUM keeps its evidence up to its threshold (G = min(G, h),
    /// gate input at most τ): it is evidence accumulated over hundreds of decisions, which a
    /// reset to 0 would throw away in episodes shorter than its delay, while a G kept over h
    /// would call the planner back before the L-layer's own transitions could draw it down.
    fn probe(&mut self) {
        self.gate.restart();
        let nominal = self
            .reference_in_force()
            .filter(|r| !r.surprise.is_empty())
            .map(|r| crate::uncertainty::quantile(&r.surprise, 0.5));
        match nominal {
            Some(s) => self.surprise_window.fill(s),
            None => self.surprise_window.clear(),
        }
        self.last_surprise = nominal.unwrap_or(0.0);
        if let Some(r) = &self.cusum_reference {
            self.cusum.hold_at_threshold(r);
        }
    }

    fn check_client(&self, client_action: Option<&[f32]>) -> Result<(), AgentError> {
        match (client_action, &self.policy) {
            // A distilling agent warms up with random actions when it is sent none.
            (None, LPolicy::Client) if self.dagger.is_none() => {
                Err(AgentError::MissingClientAction)
            }
            (Some(a), _) => Ok(self.action.check(a)?),
            _ => Ok(()),
        }
    }

    /// One step: records (s_{t−1}, a_{t−1}, s_t), maybe trains, and decides a_t, unless the
    /// episode ended (`done` set, no decision computed).
    pub fn step(&mut self, input: &StepInput<'_>) -> Result<Decision, AgentError> {
        self.step_within(input, None)
    }

    /// [`RscaAgent::step`] with a time budget counted from the call: in Slow Mode, CEM stops
    /// after the iteration that would otherwise overrun it and answers with the best plan so
    /// far; if not even one iteration fits, the L-layer's action is used. Either way the
    /// decision has `deadline_missed` set and the miss is counted (DESIGN "hot path" 5).
    /// This is the one place where wall time changes a decision; without a budget the agent is
    /// deterministic.
    pub fn step_within(
        &mut self,
        input: &StepInput<'_>,
        budget: Option<Duration>,
    ) -> Result<Decision, AgentError> {
        if !self.in_episode {
            return Err(AgentError::NoEpisode);
        }
        check_finite("obs", input.obs, self.obs_dim)?;
        if !input.reward.is_finite() {
            return Err(SpaceError::NonFinite {
                what: "reward",
                index: 0,
                value: input.reward,
            }
            .into());
        }
        let done = input.terminated || input.truncated;
        if !done {
            self.check_client(input.client_action)?;
        }
        let t0 = Instant::now();
        self.replay.push(
            &self.prev_obs,
            &self.prev_action,
            input.obs,
            input.reward,
            input.terminated,
            input.difficulty,
        )?;
        if self.ensemble.config().lag_aware_replay {
            // w_i = exp(k(U(s_i) − τ)) · γ^(decays since s_i), stored as a log-weight relative
            // to a common factor γ^(decays so far), which cancels when sampling.
            let g = &self.config.gate;
            let lw = g.k * (self.last_signal - g.tau)
                - self.config.lar_gamma_decay.ln() * self.lar_decays;
            self.replay.set_last_log_weight(lw as f32);
        }
        self.transition_ready = true;
        self.counters.steps += 1;
        let due = self.life.training_due(
            self.counters.steps,
            self.replay.len(),
            self.config.train_every,
        );
        let (trained, train_us) = if self.config.online_training {
            let tt = Instant::now();
            let trained = self.train_inline(due)?;
            let us = if trained {
                tt.elapsed().as_secs_f32() * 1e6
            } else {
                0.0
            };
            (trained, us)
        } else {
            self.schedule_training(due);
            (false, 0.0)
        };
        let mut d = if done {
            self.in_episode = false;
            Decision {
                action: [0.0; MAX_ACTION_DIM],
                action_len: self.action.dim(),
                mode: Mode::Fast,
                proposed: Mode::Fast,
                alpha: self.gate.alpha(),
                alpha_raw: 0.0,
                uncertainty: 0.0,
                surprise: 0.0,
                signal: 0.0,
                trigger: Trigger::None,
                plan_iterations: 0,
                trained,
                warming_up: self.is_warming_up(),
                phase: self.phase(),
                done: true,
                deadline_missed: false,
                timings: Timings::default(),
            }
        } else {
            let phase = self.phase();
            let mut d = self.decide(input.obs, input.client_action, budget.map(|b| (t0, b)));
            d.phase = phase;
            d
        };
        d.trained = trained;
        d.timings.train_us = train_us;
        d.timings.total_us = t0.elapsed().as_secs_f32() * 1e6;
        Ok(d)
    }

    /// Runs the training `due` inside the step (`online_training`): the warm-up fit and its
    /// reference, a full distillation round, or an online update. Returns whether it trained.
    fn train_inline(&mut self, due: Due) -> Result<bool, AgentError> {
        match due {
            Due::Nothing => Ok(false),
            Due::Fit => {
                let calibrator = self.calibrator();
                let e = Arc::make_mut(&mut self.ensemble);
                e.fit(&self.replay)?;
                e.set_reference(calibrator.reference(e, &self.replay)?)?;
                self.nominal = Some(Arc::clone(&self.ensemble));
                self.restart_lr_clock(LrClock::Fit);
                self.rescale();
                self.life.fitted();
                Ok(true)
            }
            Due::DistilRound => {
                // A full round is fitted here, inside the step (deterministic).
                let Some(d) = self.dagger.as_mut().filter(|d| d.fit_due()) else {
                    return Ok(false);
                };
                let job = d.job();
                let p = job.run().inspect_err(|_| d.job_dropped())?;
                self.set_distilled(job.round, p)?;
                Ok(true)
            }
            Due::Online => {
                // Unshared (the usual case) this trains in place; shared, it copies first.
                let t = self.lr_clock();
                Arc::make_mut(&mut self.ensemble).online_update(&self.replay, t)?;
                self.counters.online_updates += 1;
                Ok(true)
            }
        }
    }

    /// Leaves the training `due` for the host (`online_training` false): the warm-up fit once
    /// (until it is handed back or dropped), the latest online update (a newer one supersedes
    /// one the host has not picked up). Distillation rounds go through
    /// [`RscaAgent::take_distill_job`].
    fn schedule_training(&mut self, due: Due) {
        match due {
            Due::Fit if !self.fit_handed_out => self.pending = Some(TrainingKind::Fit),
            Due::Online => self.pending = Some(TrainingKind::Online { t: self.lr_clock() }),
            Due::Fit | Due::DistilRound | Due::Nothing => {}
        }
    }

    /// t of the online learning rate lr_t = lr_0·0.99^(t/100) ([`LrClock`]).
    pub fn lr_clock(&self) -> u64 {
        match self.config.lr_clock {
            LrClock::Session => self.counters.steps,
            LrClock::Fit | LrClock::Shift => self.counters.steps - self.lr_epoch,
        }
    }

    /// Restarts the learning rate's clock at this step for `why` (a fit or a detected shift),
    /// if the configured clock counts from it.
    fn restart_lr_clock(&mut self, why: LrClock) {
        let restart = match self.config.lr_clock {
            LrClock::Session => false,
            LrClock::Fit => why == LrClock::Fit,
            LrClock::Shift => true,
        };
        if restart {
            self.lr_epoch = self.counters.steps;
        }
    }

    /// What the last plan did, if the agent has planned.
    pub fn last_plan(&self) -> Option<PlanOutcome> {
        self.last_plan
    }

    /// What every decision leaves for the next step: the transition's start `(obs, action)`
    /// (the surprise's and the replay's s_{t−1}, a_{t−1}) and the decision counters.
    fn note_decision(&mut self, obs: &[f32], action: &[f32], deadline_missed: bool) {
        self.prev_obs.copy_from_slice(obs);
        self.prev_action.copy_from_slice(action);
        self.counters.decisions += 1;
        self.counters.deadline_misses += u64::from(deadline_missed);
    }

    /// One CEM plan from `obs` into `action` (warm-started only when the last step planned
    /// too), cut short once one more iteration would overrun the step's `budget` (its start
    /// and length); returns its µs, its iterations and whether it was cut short.
    fn plan_timed(
        &mut self,
        obs: &[f32],
        action: &mut [f32],
        budget: Option<(Instant, Duration)>,
    ) -> (f32, u32, bool) {
        if !self.planned_last_step {
            self.planner.reset();
        }
        let budgeted = budget.is_some();
        let cost = self.iter_cost;
        let over = move || !fits_budget(&cost, budget);
        let t_p = Instant::now();
        // The policy prior and tail need an L-layer that acts on model states; a distilling
        // agent's teacher plans without one (its L-layer is being learned from these plans).
        let (policy, pol_scratch, space) = (&self.policy, &mut self.pol_scratch, &self.action);
        let mut rows =
            |st: &[f32], n: usize, out: &mut [f32]| policy.act_rows(space, st, n, pol_scratch, out);
        let prior: Option<&mut dyn RowPolicy> =
            (policy.acts_on_states() && self.dagger.is_none()).then_some(&mut rows);
        let cfg = &self.config.planner;
        let (iters, cap) = (cfg.iterations, cfg.iteration_cap());
        // Without a budget exactly I iterations (deterministic); with one, up to the anytime
        // cap while one more fits.
        let mut keep_going = |it: usize| {
            if budgeted {
                it < cap && !over()
            } else {
                it < iters
            }
        };
        let out = self.planner.plan_within(
            &*self.ensemble,
            &mut self.ens_scratch,
            obs,
            &self.l_action,
            prior,
            &mut self.rng_plan,
            action,
            &mut keep_going,
        );
        self.last_plan = Some(out);
        let plan_us = t_p.elapsed().as_secs_f32() * 1e6;
        let per_iter = plan_us as f64 / out.iterations.max(1) as f64;
        let overran = budget.is_some_and(|(t0, b)| t0.elapsed() > b);
        self.iter_cost.observe(per_iter, overran);
        (
            plan_us,
            out.iterations as u32,
            out.iterations < self.config.planner.iterations,
        )
    }

    fn l_layer_only(
        &mut self,
        obs: &[f32],
        measured: (f64, f64, f64, Trigger),
        timings: Timings,
    ) -> Decision {
        let ad = self.action.dim();
        let mut action = [0.0f32; MAX_ACTION_DIM];
        action[..ad].copy_from_slice(&self.l_action);
        self.planned_last_step = false;
        self.note_decision(obs, &action[..ad], false);
        let (uncertainty, surprise, signal, trigger) = measured;
        Decision {
            action,
            action_len: ad,
            mode: Mode::Fast,
            proposed: Mode::Fast,
            alpha: self.gate.alpha(),
            alpha_raw: 0.0,
            uncertainty,
            surprise,
            signal,
            trigger,
            plan_iterations: 0,
            trained: false,
            warming_up: true,
            phase: Phase::Warmup,
            done: false,
            deadline_missed: false,
            timings,
        }
    }

    /// A decision of the distillation ([`crate::dagger`]): CEM plans from the L-layer's guess
    /// and labels the state (Slow Mode forced); CEM's action is applied in round 0, the
    /// guess in the DAgger rounds. While a full round waits for its fit (on the host), the
    /// agent acts as the round did, without recording, and plans only if CEM acts. A plan the
    /// budget cut short is applied but not recorded: labels are full plans. The gate's signals
    /// are not measured.
    fn distilling(&mut self, obs: &[f32], budget: Option<(Instant, Duration)>) -> Decision {
        let ad = self.action.dim();
        let Some(dg) = self.dagger.as_mut() else {
            // The lifecycle is in Distilling only while a distillation runs; were it not, the
            // L-layer (the client's action) answers rather than the step failing.
            let timings = Timings::default();
            return self.l_layer_only(obs, (0.0, 0.0, 0.0, Trigger::None), timings);
        };
        let t_pol = Instant::now();
        dg.guess(
            obs,
            &mut self.pol_scratch,
            &mut self.rng_plan,
            &mut self.l_action,
        );
        let policy_us = t_pol.elapsed().as_secs_f32() * 1e6;
        let collecting = !dg.round_full();
        let cem_acts = dg.cem_acts();
        let mut action = [0.0f32; MAX_ACTION_DIM];
        let (mut plan_us, mut plan_iterations, mut deadline_missed) = (0.0, 0u32, false);
        if collecting || cem_acts {
            (plan_us, plan_iterations, deadline_missed) =
                self.plan_timed(obs, &mut action[..ad], budget);
            if collecting
                && !deadline_missed
                && let Some(dg) = self.dagger.as_mut()
            {
                dg.record(obs, &action[..ad]);
            }
            self.counters.h_calls += 1;
        }
        let mode = if cem_acts {
            Mode::Slow
        } else {
            action[..ad].copy_from_slice(&self.l_action);
            Mode::Fast
        };
        // CEM's warm start carries over only while CEM keeps planning from consecutive states.
        self.planned_last_step = collecting || cem_acts;
        self.prev_signal_obs.copy_from_slice(obs);
        self.transition_ready = false;
        self.note_decision(obs, &action[..ad], deadline_missed);
        Decision {
            action,
            action_len: ad,
            mode,
            proposed: mode,
            alpha: self.gate.alpha(),
            alpha_raw: 0.0,
            uncertainty: 0.0,
            surprise: 0.0,
            signal: 0.0,
            trigger: Trigger::None,
            plan_iterations,
            trained: false,
            warming_up: true,
            phase: Phase::Distilling,
            done: false,
            deadline_missed,
            timings: Timings {
                policy_us,
                plan_us,
                ..Timings::default()
            },
        }
    }

    /// Records the calibration window's transition just measured (D and the residual left in
    /// the scratch), and ends the window with the reference once it holds `calibration_steps`.
    fn record_calibration(&mut self, d: f64) {
        let scratch = if self.residual_in_nominal {
            &self.nominal_scratch
        } else {
            &self.ens_scratch
        };
        scratch.last_residual(&mut self.cal_r, &mut self.cal_v);
        self.cal_disagreement.push(d as f32);
        self.cal_residuals.extend_from_slice(&self.cal_r);
        self.cal_residuals.extend_from_slice(&self.cal_v);
        if self.cal_disagreement.len() >= self.config.calibration_steps {
            let rows = std::mem::take(&mut self.cal_residuals);
            let disagreement = std::mem::take(&mut self.cal_disagreement);
            let o = self.obs_dim;
            let r = self.window_reference(o, disagreement, &rows);
            // The window was filled on the old scale (e_d): refill it with the last W
            // transitions on the new one, so S continues as the reference measured it.
            self.surprise_window.clear();
            let n = rows.len() / (2 * o).max(1);
            for c in rows
                .chunks_exact(2 * o)
                .skip(n.saturating_sub(SURPRISE_WINDOW))
            {
                self.last_surprise =
                    self.surprise_window
                        .push(surprise(&c[..o], &c[o..], &r.residual_var));
            }
            self.reference = Some(r);
            self.rescale();
            self.life.calibrated();
        }
    }

    /// The calibration window's reference, from the decisions before the change point when the
    /// world moved inside the window and stayed moved ([`window_drift`] on its one-step
    /// surprises, measured with the whole window's e_d): a shift that began during the window
    /// must not become part of what nominal looks like, or the gate could never fire on it.
    fn window_reference(&mut self, o: usize, disagreement: Vec<f32>, rows: &[f64]) -> Reference {
        let whole = Reference::measure(o, disagreement.clone(), rows);
        let one_step: Vec<f64> = rows
            .chunks_exact(2 * o)
            .map(|c| surprise(&c[..o], &c[o..], &whole.residual_var))
            .collect();
        let Some(drift) = window_drift(&one_step) else {
            return whole;
        };
        self.counters.calibration_drifts += 1;
        self.last_drift = Some(drift);
        let at = drift.at;
        let (d, r) = (&disagreement[..at], &rows[..at * 2 * o]);
        Reference::measure(o, d.to_vec(), r)
    }

    /// Once, after a calibration window whose world moved: where the change point was and
    /// how far the shift lay above the nominal part (for the host's log).
    pub fn take_calibration_drift(&mut self) -> Option<WindowDrift> {
        self.last_drift.take()
    }

    /// Alg. 1 on a validated observation, in the phase the lifecycle is in: warm-up and the
    /// calibration window let the L-layer act (the window records the gate's signals), the
    /// distillation lets CEM plan, and the gate decides after them.
    fn decide(
        &mut self,
        obs: &[f32],
        client_action: Option<&[f32]>,
        budget: Option<(Instant, Duration)>,
    ) -> Decision {
        let policy_us = self.l_layer_action(obs, client_action);
        let phase = self.life.phase();
        match phase {
            Phase::Warmup => {
                // Nothing to measure with yet: the L-layer acts and the data is collected.
                self.prev_signal_obs.copy_from_slice(obs);
                self.transition_ready = false;
                let timings = Timings {
                    policy_us,
                    ..Timings::default()
                };
                self.l_layer_only(obs, (0.0, 0.0, 0.0, Trigger::None), timings)
            }
            Phase::Distilling => self.distilling(obs, budget),
            Phase::Calibrating | Phase::Gating => {
                let t_u = Instant::now();
                let (u, fresh) = self.measure(obs);
                if phase == Phase::Calibrating && fresh {
                    // May end the window: the gate input below is then on the new scale.
                    self.record_calibration(u);
                }
                let (signal, trigger) = self.gate_input(obs, u);
                let timings = Timings {
                    policy_us,
                    uncertainty_us: t_u.elapsed().as_secs_f32() * 1e6,
                    ..Timings::default()
                };
                let measured = (u, self.last_surprise, signal, trigger);
                if phase == Phase::Calibrating {
                    // The calibration window: the L-layer acts, the gate is not consulted.
                    self.l_layer_only(obs, measured, timings)
                } else {
                    self.gated(obs, measured, timings, budget)
                }
            }
        }
    }

    /// π_L(s) into `l_action` (the client's action for a client L-layer; a distilling
    /// agent's warm-up without one acts at random); returns its µs.
    fn l_layer_action(&mut self, obs: &[f32], client_action: Option<&[f32]>) -> f32 {
        let t_pol = Instant::now();
        match (&self.policy, client_action) {
            (_, Some(a)) if matches!(self.policy, LPolicy::Client) => {
                self.l_action.copy_from_slice(a)
            }
            (LPolicy::Mlp(p), _) => p.act(obs, &mut self.pol_scratch, &mut self.l_action),
            (LPolicy::Linear(p), _) => p.act(obs, &mut self.l_action),
            (LPolicy::External(p), _) => p.act(&self.action, obs, &mut self.l_action),
            (LPolicy::Client, _) => {
                // Only a distilling agent gets here without a client action (check_client):
                // its warm-up acts at random, from the planner's stream (unused until then).
                crate::dagger::random_action(&self.action, &mut self.rng_plan, &mut self.l_action)
            }
        }
        t_pol.elapsed().as_secs_f32() * 1e6
    }

    /// The gate's signals at `obs` (SPEC §3): D(s_t) over candidate actions a_i ~ π_L(s) and,
    /// after a stored transition, its one-step surprise pushed into S's window, in one batched
    /// forward pass (on the observation plus the configured noise). Returns D and whether a
    /// new surprise was measured.
    fn measure(&mut self, obs: &[f32]) -> (f64, bool) {
        let ad = self.action.dim();
        let m = self.config.candidates().fill(
            &self.action,
            &self.l_action,
            &mut self.rng_cand,
            &mut self.candidates,
        );
        let u_obs: &[f32] = if self.config.obs_noise > 0.0 {
            for (y, &x) in self.noisy_obs.iter_mut().zip(obs) {
                let e: f32 = StandardNormal.sample(&mut self.rng_noise);
                *y = x + self.config.obs_noise * e;
            }
            &self.noisy_obs
        } else {
            obs
        };
        let last = self.transition_ready.then_some((
            &self.prev_signal_obs[..],
            &self.prev_action[..],
            u_obs,
        ));
        // Once online learning has moved the ensemble away from the nominal model, the
        // transition row runs through the nominal model instead (a second, one-row pass).
        let residual_var = self.reference.as_ref().map(|r| &r.residual_var[..]);
        let frozen = self
            .nominal
            .as_ref()
            .filter(|n| !Arc::ptr_eq(n, &self.ensemble));
        let (u, one_step) = match frozen {
            Some(nominal) => {
                let d = self
                    .ensemble
                    .signals_against(
                        u_obs,
                        &self.candidates[..m * ad],
                        m,
                        None,
                        None,
                        &mut self.ens_scratch,
                    )
                    .disagreement;
                let s = last.and_then(|l| {
                    nominal
                        .signals_against(
                            u_obs,
                            &[],
                            0,
                            Some(l),
                            residual_var,
                            &mut self.nominal_scratch,
                        )
                        .surprise
                });
                (d, s)
            }
            None => {
                let sig = self.ensemble.signals_against(
                    u_obs,
                    &self.candidates[..m * ad],
                    m,
                    last,
                    residual_var,
                    &mut self.ens_scratch,
                );
                (sig.disagreement, sig.surprise)
            }
        };
        self.residual_in_nominal = frozen.is_some();
        if let Some(sv) = one_step {
            self.last_surprise = self.surprise_window.push(sv);
            if let Some(r) = &self.cusum_reference {
                self.cusum.push(r, sv);
            }
        }
        self.prev_signal_obs.copy_from_slice(u_obs);
        self.transition_ready = false;
        (u, one_step.is_some())
    }

    /// The gate input x_t from D and S (calibrated: [`Scales::gate_input`]), with Lag-Aware
    /// Replay's decay count; returns what the gate reads (x_t, or the L-layer's entropy for
    /// the entropy gate) with its trigger.
    fn gate_input(&mut self, obs: &[f32], u: f64) -> (f64, Trigger) {
        let c = self
            .cusum_reference
            .as_ref()
            .map_or(0.0, |r| self.cusum.input(r, self.config.gate.tau));
        let (x_u, u_trigger) =
            self.scales
                .gate_input(self.config.gate.signal, u, self.last_surprise, c);
        self.last_signal = x_u;
        if x_u < self.config.gate.tau {
            self.lar_decays += 1.0;
        }
        if self.config.gate.kind == GateKind::Entropy {
            let h = match &self.policy {
                LPolicy::Mlp(p) => p.entropy(obs, &mut self.pol_scratch),
                _ => 0.0,
            };
            (h, Trigger::Entropy)
        } else {
            (x_u, u_trigger)
        }
    }

    /// The gate decides (Eq. 2, Alg. 1): α_t from the measured signal, then the L-layer's
    /// action in Fast Mode or a CEM plan in Slow Mode (within the budget: see
    /// [`RscaAgent::step_within`]).
    fn gated(
        &mut self,
        obs: &[f32],
        measured: (f64, f64, f64, Trigger),
        timings: Timings,
        budget: Option<(Instant, Duration)>,
    ) -> Decision {
        let ad = self.action.dim();
        let (u, surprise, signal, trigger) = measured;
        let alpha_before = self.gate.alpha();
        let g: GateStep = self.gate.step(signal, &mut self.rng_gate);
        if alpha_before < 0.5 && g.alpha >= 0.5 {
            // A detected shift: the model must learn the new physics at full speed.
            self.restart_lr_clock(LrClock::Shift);
        }
        let mut action = [0.0f32; MAX_ACTION_DIM];
        let mut plan_us = 0.0;
        let mut plan_iterations = 0;
        let mut deadline_missed = false;
        let mut mode = g.mode;
        if g.mode == Mode::Slow && !fits_budget(&self.iter_cost, budget) {
            // Not even one iteration fits: the L-layer answers, and the estimate decays so
            // that a plan is tried again (crate::iteration_cost).
            self.iter_cost.skipped();
            deadline_missed = true;
            mode = Mode::Fast;
        }
        if mode == Mode::Slow {
            (plan_us, plan_iterations, deadline_missed) =
                self.plan_timed(obs, &mut action[..ad], budget);
            self.counters.h_calls += 1;
            self.planned_last_step = true;
        } else {
            action[..ad].copy_from_slice(&self.l_action);
            self.planned_last_step = false;
        }
        self.note_decision(obs, &action[..ad], deadline_missed);
        Decision {
            action,
            action_len: ad,
            mode,
            proposed: g.proposed,
            alpha: g.alpha,
            alpha_raw: g.alpha_raw,
            uncertainty: u,
            surprise,
            signal,
            trigger,
            plan_iterations,
            trained: false,
            warming_up: false,
            phase: Phase::Gating,
            done: false,
            deadline_missed,
            timings: Timings { plan_us, ..timings },
        }
    }
}

/// Whether one more CEM iteration, by `cost`'s estimate, ends within the decision's `budget`
/// (its start and length); without a budget, always.
fn fits_budget(cost: &IterationCost, budget: Option<(Instant, Duration)>) -> bool {
    budget.is_none_or(|(t0, b)| cost.fits(t0.elapsed().as_secs_f64() * 1e6, b.as_secs_f64() * 1e6))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::LinearPolicy;

    fn cartpole_agent(gate: GateKind, seed: u64) -> RscaAgent {
        let space = ActionSpace::Discrete { n: 2 };
        let ens = Ensemble::new(4, space.clone(), false, EnsembleConfig::default()).unwrap();
        // Push right iff θ + 0.3·θ̇ > 0: logits (−z, +z).
        let w = vec![0.0, 0.0, -1.0, -0.3, 0.0, 0.0, 1.0, 0.3];
        let pol = LPolicy::Linear(LinearPolicy::new(w, vec![0.0; 2], 4, space.clone()).unwrap());
        let mut cfg = AgentConfig {
            seed,
            ..AgentConfig::default()
        };
        cfg.gate.kind = gate;
        RscaAgent::new(cfg, 4, space, ens, pol).unwrap()
    }

    fn input(obs: &[f32]) -> StepInput<'_> {
        StepInput {
            obs,
            reward: 1.0,
            terminated: false,
            truncated: false,
            difficulty: 9.8,
            client_action: None,
        }
    }

    #[test]
    fn bookkeeping_training_and_done() {
        let mut a = cartpole_agent(GateKind::AlwaysFast, 0);
        assert_eq!(a.step(&input(&[0.0; 4])), Err(AgentError::NoEpisode));
        let d = a.reset(&[0.0, 0.0, 0.05, 0.0], None).unwrap();
        assert_eq!(d.action(), &[1.0]);
        assert_eq!(d.mode, Mode::Fast);
        for t in 1..=25u64 {
            let d = a.step(&input(&[0.0, 0.0, -0.05, 0.0])).unwrap();
            assert_eq!(d.action(), &[0.0]);
            assert_eq!(d.trained, t % 10 == 0, "step {t}");
        }
        assert_eq!(a.replay().len(), 25);
        assert_eq!(a.counters().online_updates, 2);
        // The first stored transition starts from the reset observation with its action.
        let first = a.replay().get(0).unwrap();
        assert_eq!(first.obs, &[0.0, 0.0, 0.05, 0.0]);
        assert_eq!(first.action, &[1.0]);
        assert_eq!(first.difficulty, 9.8);
        let end = a
            .step(&StepInput {
                terminated: true,
                ..input(&[0.0; 4])
            })
            .unwrap();
        assert!(end.done);
        assert!(a.replay().get(25).unwrap().terminated);
        assert_eq!(a.step(&input(&[0.0; 4])), Err(AgentError::NoEpisode));
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let mut a = cartpole_agent(GateKind::Rsca, 0);
        assert!(matches!(
            a.reset(&[0.0; 3], None),
            Err(AgentError::Space(SpaceError::Length { .. }))
        ));
        assert!(matches!(
            a.reset(&[f32::NAN, 0.0, 0.0, 0.0], None),
            Err(AgentError::Space(SpaceError::NonFinite { .. }))
        ));
        a.reset(&[0.0; 4], None).unwrap();
        let bad_reward = StepInput {
            reward: f32::INFINITY,
            ..input(&[0.0; 4])
        };
        assert!(matches!(a.step(&bad_reward), Err(AgentError::Space(_))));
        assert!(matches!(
            a.step(&StepInput {
                client_action: Some(&[5.0]),
                ..input(&[0.0; 4])
            }),
            Err(AgentError::Space(SpaceError::BadDiscrete(..)))
        ));
        // Nothing was stored by the rejected steps.
        assert_eq!(a.replay().len(), 0);
    }

    #[test]
    fn bad_setups_are_typed_errors() {
        let space = ActionSpace::Discrete { n: 2 };
        let ens = Ensemble::new(4, space.clone(), false, EnsembleConfig::default()).unwrap();
        let wrong_dims = RscaAgent::new(
            AgentConfig::default(),
            5,
            space.clone(),
            ens.clone(),
            LPolicy::Client,
        );
        assert!(matches!(wrong_dims, Err(AgentError::Task(_))));
        let mut cfg = AgentConfig::default();
        cfg.gate.tau = -1.0;
        assert!(matches!(
            RscaAgent::new(cfg, 4, space.clone(), ens.clone(), LPolicy::Client),
            Err(AgentError::Gate(GateError::Tau(_)))
        ));
        let mut cfg = AgentConfig::default();
        cfg.gate.kind = GateKind::Entropy;
        assert!(matches!(
            RscaAgent::new(cfg, 4, space.clone(), ens.clone(), LPolicy::Client),
            Err(AgentError::Config(_))
        ));
        let mut a = RscaAgent::new(AgentConfig::default(), 4, space, ens, LPolicy::Client).unwrap();
        assert_eq!(
            a.reset(&[0.0; 4], None),
            Err(AgentError::MissingClientAction)
        );
        let d = a.reset(&[0.0; 4], Some(&[1.0])).unwrap();
        assert!(d.mode == Mode::Slow || d.action() == [1.0]);
    }

    #[test]
    fn same_seed_same_decisions_and_slow_mode_plans() {
        let run = |seed| {
            let mut a = cartpole_agent(GateKind::AlwaysSlow, seed);
            let mut out = vec![];
            let mut d = a.reset(&[0.0, 0.0, 0.02, 0.0], None).unwrap();
            for t in 0..30 {
                assert_eq!(d.mode, Mode::Slow);
                assert_eq!(d.plan_iterations, 3);
                out.push((d.action()[0], d.alpha.to_bits(), d.uncertainty.to_bits()));
                let x = (t as f32 * 0.37).sin() * 0.05;
                d = a.step(&input(&[x, 0.0, x, -x])).unwrap();
            }
            assert_eq!(a.counters().h_calls, 31);
            out
        };
        assert_eq!(run(3), run(3));
    }

    #[test]
    fn warm_up_collects_then_fits_then_gates() {
        let space = ActionSpace::Discrete { n: 2 };
        let ens = Ensemble::new(4, space.clone(), false, EnsembleConfig::default()).unwrap();
        let w = vec![0.0, 0.0, -1.0, -0.3, 0.0, 0.0, 1.0, 0.3];
        let pol = LPolicy::Linear(LinearPolicy::new(w, vec![0.0; 2], 4, space.clone()).unwrap());
        // The warm-up alone (the calibration window has its own tests).
        let cfg = AgentConfig {
            warmup_steps: 50,
            calibration_steps: 0,
            ..AgentConfig::default()
        };
        let mut a = RscaAgent::new(cfg, 4, space, ens, pol).unwrap();
        assert!(a.is_warming_up());
        let d = a.reset(&[0.0, 0.0, 0.01, 0.0], None).unwrap();
        assert!(d.warming_up && d.mode == Mode::Fast);
        for t in 1..=60usize {
            let x = (t as f32 * 0.7).sin() * 0.05;
            let d = a.step(&input(&[x, -x, x, 0.5 * x])).unwrap();
            // The fit runs on the step that brings the buffer to 50 transitions.
            assert_eq!(d.trained, t == 50 || (t > 50 && t % 10 == 0), "step {t}");
            assert_eq!(d.warming_up, t < 50, "step {t}");
        }
        assert!(a.ensemble().is_fitted());
        assert!(!a.is_warming_up());
        assert!(a.gate().alpha() > 0.0);
    }

    #[test]
    fn a_distilling_agent_warms_up_at_random_distils_then_gates_deterministically() {
        let space = ActionSpace::Discrete { n: 2 };
        let cfg = AgentConfig {
            warmup_steps: 40,
            calibration_steps: 0,
            seed: 5,
            ..AgentConfig::default()
        };
        let dagger = DaggerConfig {
            distill_steps: 20,
            dagger_rounds: 1,
            distill: crate::policy::DistillConfig {
                epochs: 2,
                ..Default::default()
            },
        };
        let run = || {
            let ens = Ensemble::new(4, space.clone(), false, EnsembleConfig::default()).unwrap();
            let mut a =
                RscaAgent::new_distilling(cfg.clone(), 4, space.clone(), ens, dagger.clone())
                    .unwrap();
            // No client action: the warm-up acts at random.
            let mut d = a.reset(&[0.0, 0.0, 0.01, 0.0], None).unwrap();
            let mut log = vec![(d.phase, d.mode, d.action()[0])];
            for t in 1..=120usize {
                let x = (t as f32 * 0.7).sin() * 0.05;
                d = a.step(&input(&[x, -x, x, 0.5 * x])).unwrap();
                log.push((d.phase, d.mode, d.action()[0]));
            }
            assert!(
                a.take_distill_job().is_none(),
                "inline: the agent fits itself"
            );
            (a, log)
        };
        let (a, log) = run();
        let (_, again) = run();
        assert_eq!(log, again, "same seed, same decisions");
        let mut phases: Vec<Phase> = log.iter().map(|l| l.0).collect();
        phases.dedup();
        assert_eq!(phases, [Phase::Warmup, Phase::Distilling, Phase::Gating]);
        // Round 0: CEM acts (Slow); round 1: the MLP so far (Fast).
        let distilling: Vec<Mode> = log
            .iter()
            .filter(|l| l.0 == Phase::Distilling)
            .map(|l| l.1)
            .collect();
        assert_eq!(distilling.len(), 40);
        assert!(distilling[..20].iter().all(|&m| m == Mode::Slow));
        assert!(distilling[20..].iter().all(|&m| m == Mode::Fast));
        assert!(matches!(a.policy(), LPolicy::Mlp(_)) && a.distillation().is_none());
        // The state round-trips with the distilled L-layer and no distillation.
        let back = RscaAgent::restore(a.snapshot()).unwrap();
        assert_eq!(back.phase(), Phase::Gating);
        assert_eq!(back.policy(), a.policy());
    }

    #[test]
    fn set_ensemble_swaps_weights_and_checks_dims() {
        let mut a = cartpole_agent(GateKind::AlwaysFast, 1);
        let obs = [0.01, 0.0, 0.02, 0.0];
        let u0 = a.reset(&obs, None).unwrap().uncertainty;
        let other = EnsembleConfig {
            seed: 99,
            ..EnsembleConfig::default()
        };
        let space = ActionSpace::Discrete { n: 2 };
        let e2 = Arc::new(Ensemble::new(4, space.clone(), false, other).unwrap());
        a.set_ensemble(Arc::clone(&e2)).unwrap();
        assert!(Arc::ptr_eq(&a.ensemble_handle(), &e2));
        let u1 = a.reset(&obs, None).unwrap().uncertainty;
        assert_ne!(u0, u1);
        let wrong = Arc::new(Ensemble::new(5, space, false, EnsembleConfig::default()).unwrap());
        assert!(matches!(a.set_ensemble(wrong), Err(AgentError::Config(_))));
    }

    #[test]
    fn lag_aware_replay_weights_decay_older_transitions() {
        let space = ActionSpace::Discrete { n: 2 };
        let ecfg = EnsembleConfig {
            lag_aware_replay: true,
            ..EnsembleConfig::default()
        };
        let ens = Ensemble::new(4, space.clone(), false, ecfg).unwrap();
        // No training: the same observation keeps the same U, isolating the decay.
        // The paper's gate input: the weights are Eq. 6's U.
        let mut cfg = AgentConfig {
            online_training: false,
            gate: GateConfig::paper(),
            ..AgentConfig::default()
        };
        cfg.gate.kind = GateKind::AlwaysFast;
        let mut a = RscaAgent::new(cfg, 4, space, ens, LPolicy::Client).unwrap();
        let obs = [0.01, 0.0, 0.01, 0.0];
        a.reset(&obs, Some(&[0.0])).unwrap();
        for _ in 0..20 {
            a.step(&StepInput {
                client_action: Some(&[1.0]),
                ..input(&obs)
            })
            .unwrap();
        }
        // U ≪ τ throughout: each step decays every older weight by γ = 0.99, i.e. each newer
        // transition weighs 1/0.99 more: log-weights rise by −ln 0.99 per step.
        let r = a.replay();
        for i in 1..r.len() {
            let d = r.log_weight(i).unwrap() - r.log_weight(i - 1).unwrap();
            assert!((d as f64 + 0.99f64.ln()).abs() < 1e-5, "step {i}: {d}");
        }
        // And the first one's is k(U − τ) with U of the reset observation, relative to the one
        // decay its own (low-U) decision counted.
        let u = a
            .ensemble()
            .uncertainty(&obs, &[0.0, 1.0], 2, &mut EnsembleScratch::new());
        let want = 10.0 * (u - 0.5) - 0.99f64.ln();
        assert!((r.log_weight(0).unwrap() as f64 - want).abs() < 1e-4);
    }

    #[test]
    fn time_budget_falls_back_and_counts_misses() {
        let mut a = cartpole_agent(GateKind::AlwaysSlow, 2);
        let obs = [0.0, 0.0, 0.02, 0.0];
        // An ample budget: the whole plan runs.
        let d = a
            .reset_within(&obs, None, Some(Duration::from_secs(10)))
            .unwrap();
        assert_eq!(
            (d.mode, d.plan_iterations, d.deadline_missed),
            (Mode::Slow, 3, false)
        );
        // No time at all (with the iteration cost now known): the L-layer answers, and the
        // gate's choice is still reported.
        let d = a.step_within(&input(&obs), Some(Duration::ZERO)).unwrap();
        assert!(d.deadline_missed);
        assert_eq!(
            (d.mode, d.proposed, d.plan_iterations),
            (Mode::Fast, Mode::Slow, 0)
        );
        assert_eq!(d.action(), &[1.0], "the L-layer's push toward the pole");
        assert_eq!(a.counters().deadline_misses, 1);
        assert_eq!(a.counters().h_calls, 1);
    }

    #[test]
    fn host_side_training_jobs() {
        let space = ActionSpace::Discrete { n: 2 };
        let ens = Ensemble::new(4, space.clone(), false, EnsembleConfig::default()).unwrap();
        let cfg = AgentConfig {
            online_training: false,
            warmup_steps: 30,
            calibration_steps: 0,
            ..AgentConfig::default()
        };
        let mut a = RscaAgent::new(cfg, 4, space, ens, LPolicy::Client).unwrap();
        a.reset(&[0.0; 4], Some(&[0.0])).unwrap();
        let mut obs = [0.0f32; 4];
        let mut step = |a: &mut RscaAgent, t: usize| {
            obs[2] = (t as f32 * 0.3).sin() * 0.05;
            a.step(&StepInput {
                client_action: Some(&[(t % 2) as f32]),
                ..input(&obs)
            })
            .unwrap()
        };
        for t in 1..30 {
            assert!(step(&mut a, t).warming_up);
            assert!(a.take_training_job().is_none());
        }
        step(&mut a, 30);
        let job = a.take_training_job().expect("warm-up fit due");
        assert_eq!(job.kind, TrainingKind::Fit);
        assert_eq!(job.data.len(), 30);
        // Until the result arrives the agent keeps collecting and asks for nothing else.
        assert!(step(&mut a, 31).warming_up);
        assert!(a.take_training_job().is_none());
        // A fit the host had to drop is asked for again, with the data collected since.
        a.training_job_dropped(TrainingKind::Fit);
        assert!(step(&mut a, 32).warming_up);
        let job = a.take_training_job().expect("the dropped fit, re-issued");
        assert_eq!((job.kind, job.data.len()), (TrainingKind::Fit, 32));
        a.set_ensemble(Arc::new(job.run().unwrap())).unwrap();
        assert!(!a.is_warming_up());
        for t in 33..=40 {
            step(&mut a, t);
        }
        let job = a.take_training_job().expect("online update due at step 40");
        // The learning rate's clock counts from the fit, which arrived at step 32.
        assert_eq!(job.kind, TrainingKind::Online { t: 8 });
        assert_eq!(a.lr_clock(), 8);
        let trained = job.run().unwrap();
        assert_eq!(trained.online_updates(), 1);
        a.set_ensemble(Arc::new(trained)).unwrap();
        assert_eq!(a.counters().online_updates, 1);
    }
}
