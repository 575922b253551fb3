//! `rsca experiment`: the paper's protocols (SPEC §6) as named definitions, each a set of
//! sweeps ([`crate::sweep`]) that writes one directory per variant exactly as `rsca sweep`
//! does, plus an experiment-level `summary.json`, `summary.csv`, comparison plots and
//! `timing.json`.
//!
//! | protocol | paper | variants |
//! |---|---|---|
//! | `hysteresis` | §5.3–5.4, Table 1, Fig. 1–2 | CartPole, Acrobot, MountainCar; β = 0.9; each with the Full Ensemble |
//! | `noise` | §5.6, Fig. 5 | β ∈ {0, 0.9} × σ ∈ {0, 0.1, 0.3} on CartPole |
//! | `boundary` | §5.5, Fig. 4 | β ∈ {0, 0.9} on CartPole: failure rates by level and phase |
//! | `frozen` | App. D, Fig. 10 | frozen gate beside the active RSCA agent |
//! | `buffer` | §6.3, Table 3, App. E | buffer {200, 5000} × β {0, 0.9} |
//! | `tau` | App. F, Table 6 | τ ∈ {0.1, 0.3, 0.5, 0.7, 0.9} |
//! | `baselines` | §6.5–6.6, Fig. 6, Table 1's null baseline | Single Policy, Full Ensemble, entropy gating, random gating, RSCA on MountainCar |
//! | `nonstationary` | §5.4.1 | g ~ U[7, 15] per episode: RSCA β = 0.9 (with the Full Ensemble), β = 0, Single Policy |
//! | `adaptive` | §6.8 future work, Alg. 1 | A-RSCA (adaptive β) and Schmitt trigger beside fixed β ∈ {0, 0.9}, at σ ∈ {0, 0.3} |
//!
//! Budget ([project], see `docs/deviations.md`): the headline protocols (`hysteresis`,
//! `boundary`, `baselines`) play [`HEADLINE_EPISODES`] episodes per level and phase, the
//! ablations [`ABLATION_EPISODES`]; every variant of every protocol that agrees on
//! pre-training reuses it, and a run that two protocols share (e.g. `noise`'s β = 0.9, σ = 0
//! and `adaptive`'s fixed β = 0.9, σ = 0) is played once ([`Shared`]).
//!
//! A variant's `timing.json` holds, as `wall_time_s`, the one-core seconds of its runs (a run
//! shared with other variants counts in each); the experiment's `timing.json` has the
//! protocol's real wall time and what it played and reused.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use rsca_core::gate::{GateConfig, GateKind};
use rsca_core::metrics;
use rsca_core::planner::CemConfig;
use serde::{Deserialize, Serialize};

use crate::LabError;
use crate::config::{LabLifecycle, PlanModel, Schedule, SweepConfig};
use crate::plot::{self, Band};
use crate::protocol::Phase;
use crate::results::{self, LevelSummary, Stat, Summary};
use crate::sweep::{self, NoProgress, Progress, Shared};

/// [project] Episodes per level and phase of the headline protocols (the sweep's default).
pub const HEADLINE_EPISODES: usize = 3;
/// [project] Episodes per level and phase of the ablations (`noise`, `frozen`, `buffer`,
/// `tau`, `adaptive`): one, so that `rsca experiment all` fits its hour on 2 cores.
pub const ABLATION_EPISODES: usize = 1;
/// [project] Episodes of the non-stationary protocol (g ~ U[7, 15] each).
pub const NONSTATIONARY_EPISODES: usize = 60;
/// [project] A-RSCA's shock threshold θ_shock on U̇ for the `adaptive` protocol (the paper runs
/// with θ_shock = ∞ and gives no value): a tenth of τ = 0.5.
pub const ADAPTIVE_THETA_SHOCK: f64 = 0.05;

/// The protocols of SPEC §6, in the order `all` runs them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// §5.3–5.4: the hysteresis loop on CartPole, Acrobot and MountainCar (β = 0.9).
    Hysteresis,
    /// §5.6: chatter and failures under observation noise, β ∈ {0, 0.9} × σ ∈ {0, 0.1, 0.3}.
    Noise,
    /// §5.5: boundary hesitation, failure rates by level in loading and unloading, β ∈ {0, 0.9}.
    Boundary,
    /// App. D: the frozen control (gating disabled, U monitored) beside the active agent.
    Frozen,
    /// §6.3 / App. E: buffer {200, 5000} × β {0, 0.9}, with the buffer's mean-difficulty lag.
    Buffer,
    /// App. F: τ ∈ {0.1, 0.3, 0.5, 0.7, 0.9}.
    Tau,
    /// §6.6 Fig. 6 (MountainCar): Single Policy, Full Ensemble, entropy, random gating, RSCA.
    Baselines,
    /// §5.4.1: Non-Stationary CartPole, g ~ U[7, 15] per episode.
    Nonstationary,
    /// §6.8 (future work): A-RSCA's adaptive β and the Schmitt trigger against fixed β.
    Adaptive,
    /// [project] Shifts that hurt: per environment, a knob's range where the L-layer loses at
    /// least half of its return ([`crate::detection::stress_range`]), with the Single Policy,
    /// the Full Ensemble, RSCA in the paper's configuration and RSCA with the project default.
    Stress,
}

impl Protocol {
    /// Every protocol, in the order `rsca experiment all` runs them.
    pub const ALL: [Protocol; 9] = [
        Protocol::Hysteresis,
        Protocol::Noise,
        Protocol::Boundary,
        Protocol::Frozen,
        Protocol::Buffer,
        Protocol::Tau,
        Protocol::Baselines,
        Protocol::Nonstationary,
        Protocol::Adaptive,
    ];

    /// Protocols beyond the paper's, run by name only (not part of `all`).
    pub const EXTRA: [Protocol; 1] = [Protocol::Stress];

    /// The name on the command line and of the directory.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Hysteresis => "hysteresis",
            Protocol::Noise => "noise",
            Protocol::Boundary => "boundary",
            Protocol::Frozen => "frozen",
            Protocol::Buffer => "buffer",
            Protocol::Tau => "tau",
            Protocol::Baselines => "baselines",
            Protocol::Nonstationary => "nonstationary",
            Protocol::Adaptive => "adaptive",
            Protocol::Stress => "stress",
        }
    }

    /// The protocol called `name`, if any.
    pub fn from_name(name: &str) -> Option<Protocol> {
        Protocol::ALL
            .into_iter()
            .chain(Protocol::EXTRA)
            .find(|p| p.name() == name)
    }

    /// What the protocol measures and where the paper has it.
    pub fn description(self) -> &'static str {
        match self {
            Protocol::Hysteresis => {
                "§5.3-5.4, Table 1: forward-backward sweeps on CartPole (g 9.8-15, step 0.2), \
                 Acrobot (x1-2, step 0.1) and MountainCar (x1-3, step 0.2), beta = 0.9, \
                 tau = 0.5, each beside the Full Ensemble: hysteresis area (Eq. 7), \
                 Wilcoxon load vs unload, OOD variance increase, compute savings"
            }
            Protocol::Noise => {
                "§5.6, Fig. 5: observation noise sigma on the ensemble's inputs only, \
                 beta in {0, 0.9} x sigma in {0, 0.1, 0.3} on CartPole: mode switches per \
                 episode (chatter) and failure rates"
            }
            Protocol::Boundary => {
                "§5.5, Fig. 4: beta in {0, 0.9} on the CartPole sweep: failure rate \
                 (return < 195) by level in loading and unloading; the paper reports 20% vs \
                 0% at g = 15 while loading"
            }
            Protocol::Frozen => {
                "App. D: the frozen control (the L-layer always acts, the gate's would-be \
                 choice is recorded) beside the active RSCA agent on CartPole; the paper's \
                 frozen area is 0.0004"
            }
            Protocol::Buffer => {
                "§6.3 Table 3, App. E: replay buffer {200, 5000} x beta {0, 0.9} on CartPole: \
                 hysteresis area, main effects, and the buffer's mean difficulty lag"
            }
            Protocol::Tau => {
                "App. F, Table 6: tau in {0.1, 0.3, 0.5, 0.7, 0.9} on CartPole (beta = 0.9): \
                 hysteresis area, Slow Mode share and return"
            }
            Protocol::Baselines => {
                "§6.6 Fig. 6, §6.5, Table 1 null baseline: Single Policy (always fast), Full \
                 Ensemble (always slow), entropy gating, random gating (p = 0.5) and RSCA on \
                 the MountainCar sweep (x1-3): return and H-layer calls over difficulty"
            }
            Protocol::Nonstationary => {
                "§5.4.1: Non-Stationary CartPole, g ~ U[7, 15] drawn per episode, episodes \
                 recorded at the nearest g of the grid 7, 8, ..., 15: RSCA (beta = 0.9, beside \
                 the Full Ensemble), beta = 0 and the Single Policy"
            }
            Protocol::Adaptive => {
                "§6.8 future work, Alg. 1: A-RSCA's adaptive beta (theta_shock = 0.05, \
                 k_adj = 5) and the Schmitt trigger (on alpha, 0.6/0.4) beside fixed \
                 beta in {0, 0.9}, on the CartPole sweep with sigma in {0, 0.3}: chatter and \
                 failures at the top level"
            }
            Protocol::Stress => {
                "[project] shifts that hurt: per environment a knob's range where the L-layer \
                 loses at least half of its return (CartPole gravity x1-15, Acrobot links \
                 x1-2, MountainCar gravity x1-3, MountainCarContinuous gravity x1-3, Pendulum \
                 gravity x1-5), forward-backward: Single Policy, Full Ensemble, RSCA (paper's \
                 gate) and RSCA (project default): return and H-layer calls per level"
            }
        }
    }

    /// The protocol's variants for `opts`, in the order they are reported.
    pub fn variants(self, opts: &ExperimentOptions) -> Vec<VariantDef> {
        let cart = |episodes| base("CartPole-v1", episodes, opts);
        let mut v = Vec::new();
        match self {
            Protocol::Hysteresis => {
                for env in ["CartPole-v1", "Acrobot-v1", "MountainCar-v0"] {
                    let mut c = base(env, HEADLINE_EPISODES, opts);
                    c.compare_full_ensemble = true;
                    v.push(VariantDef::new(env, env, c));
                }
            }
            Protocol::Noise => {
                for beta in [0.0, 0.9] {
                    for sigma in [0.0f32, 0.1, 0.3] {
                        let mut c = cart(ABLATION_EPISODES);
                        c.agent.gate.beta = beta;
                        c.agent.obs_noise = sigma;
                        v.push(VariantDef::new(
                            &format!("beta{beta}-sigma{sigma}"),
                            &format!("β = {beta}, σ = {sigma}"),
                            c,
                        ));
                    }
                }
            }
            Protocol::Boundary => {
                for beta in [0.0, 0.9] {
                    let mut c = cart(HEADLINE_EPISODES);
                    c.agent.gate.beta = beta;
                    v.push(VariantDef::new(
                        &format!("beta{beta}"),
                        &format!("β = {beta}"),
                        c,
                    ));
                }
            }
            Protocol::Frozen => {
                v.push(VariantDef::new(
                    "rsca",
                    "RSCA (active)",
                    cart(ABLATION_EPISODES),
                ));
                let mut c = cart(ABLATION_EPISODES);
                c.agent.gate.kind = GateKind::Frozen;
                v.push(VariantDef::new("frozen", "frozen (gating disabled)", c));
            }
            Protocol::Buffer => {
                for buffer in [200usize, 5000] {
                    for beta in [0.0, 0.9] {
                        let mut c = cart(ABLATION_EPISODES);
                        c.agent.replay_capacity = buffer;
                        c.agent.gate.beta = beta;
                        v.push(VariantDef::new(
                            &format!("buffer{buffer}-beta{beta}"),
                            &format!("buffer {buffer}, β = {beta}"),
                            c,
                        ));
                    }
                }
            }
            Protocol::Tau => {
                for tau in TAUS {
                    let mut c = cart(ABLATION_EPISODES);
                    c.agent.gate.tau = tau;
                    v.push(VariantDef::new(
                        &format!("tau{tau}"),
                        &format!("τ = {tau}"),
                        c,
                    ));
                }
            }
            Protocol::Baselines => {
                let mc = || base("MountainCar-v0", HEADLINE_EPISODES, opts);
                for (name, label, kind) in [
                    ("single_policy", "Single Policy", GateKind::AlwaysFast),
                    ("full_ensemble", "Full Ensemble", GateKind::AlwaysSlow),
                    ("entropy", "entropy gating", GateKind::Entropy),
                    ("random", "random gating", GateKind::Random),
                    ("rsca", "RSCA", GateKind::Rsca),
                ] {
                    let mut c = mc();
                    c.agent.gate.kind = kind;
                    c.agent.gate.random_p = 0.5;
                    c.compare_full_ensemble = kind == GateKind::Rsca;
                    v.push(VariantDef::new(name, label, c));
                }
            }
            Protocol::Nonstationary => {
                let ns = |kind: GateKind, beta: f64| {
                    let mut c = base("CartPole-v1", 1, opts);
                    c.schedule = Schedule::RandomPerEpisode;
                    c.level_min = Some(7.0);
                    c.level_max = Some(15.0);
                    c.level_step = Some(if opts.quick { 2.0 } else { 1.0 });
                    c.random_episodes = Some(if opts.quick {
                        10
                    } else {
                        NONSTATIONARY_EPISODES
                    });
                    c.agent.gate.kind = kind;
                    c.agent.gate.beta = beta;
                    c
                };
                let mut c = ns(GateKind::Rsca, 0.9);
                c.compare_full_ensemble = true;
                v.push(VariantDef::new("rsca", "RSCA β = 0.9", c));
                v.push(VariantDef::new(
                    "beta0",
                    "RSCA β = 0",
                    ns(GateKind::Rsca, 0.0),
                ));
                v.push(VariantDef::new(
                    "single_policy",
                    "Single Policy",
                    ns(GateKind::AlwaysFast, 0.9),
                ));
            }
            Protocol::Stress => {
                for env in crate::detection::ENVS {
                    let Some((knob, top)) = crate::detection::stress_range(env) else {
                        continue;
                    };
                    let short = env.split('-').next().unwrap_or(env).to_lowercase();
                    let step = if opts.quick {
                        (top - 1.0) / 4.0
                    } else {
                        STRESS_STEPS
                            .iter()
                            .find(|(e, _)| *e == env)
                            .map_or((top - 1.0) / 10.0, |(_, s)| *s)
                    };
                    let stressed = |gate: GateConfig, compare: bool| {
                        let mut c = base(env, HEADLINE_EPISODES, opts);
                        c.knob = Some(knob.to_string());
                        c.levels = None;
                        c.level_min = Some(1.0);
                        c.level_max = Some(top);
                        c.level_step = Some(step);
                        c.agent.gate = gate;
                        c.compare_full_ensemble = compare;
                        c
                    };
                    let with_kind = |kind: GateKind, g: GateConfig| GateConfig { kind, ..g };
                    // (name, label, gate, compare with the Full Ensemble, the paper's
                    // planner and Eq. 12's reward, oracle)
                    for (name, label, gate, compare, paper, oracle) in [
                        (
                            "single_policy",
                            "Single Policy",
                            with_kind(GateKind::AlwaysFast, GateConfig::paper()),
                            false,
                            false,
                            false,
                        ),
                        (
                            "oracle_paper",
                            "Oracle, paper's planner",
                            with_kind(GateKind::AlwaysSlow, GateConfig::paper()),
                            false,
                            true,
                            true,
                        ),
                        (
                            "oracle",
                            "Oracle, project planner",
                            with_kind(GateKind::AlwaysSlow, GateConfig::default()),
                            false,
                            false,
                            true,
                        ),
                        (
                            "full_ensemble_paper",
                            "Full Ensemble, paper's planner",
                            with_kind(GateKind::AlwaysSlow, GateConfig::paper()),
                            false,
                            true,
                            false,
                        ),
                        // The default gate's config, so that this run is the one RSCA's
                        // comparison plays (one Full-Ensemble run per seed, shared).
                        (
                            "full_ensemble",
                            "Full Ensemble, project planner",
                            with_kind(GateKind::AlwaysSlow, GateConfig::default()),
                            false,
                            false,
                            false,
                        ),
                        (
                            "rsca_paper",
                            "RSCA, paper's gate and planner",
                            GateConfig::paper(),
                            false,
                            true,
                            false,
                        ),
                        (
                            "rsca_default",
                            "RSCA, project default",
                            GateConfig::default(),
                            true,
                            false,
                            false,
                        ),
                    ] {
                        if !opts.runs_agent(name) {
                            continue;
                        }
                        let mut c = stressed(gate, compare);
                        c.oracle = oracle;
                        if paper {
                            c.agent.planner = CemConfig::paper();
                            let task = crate::config::env_defaults(env)
                                .map(|d| d.task.paper())
                                .unwrap_or(c.agent.task);
                            c.task = Some(task);
                        }
                        v.push(VariantDef::new(
                            &format!("{short}-{name}"),
                            &format!("{label} ({env} {knob})"),
                            c,
                        ));
                    }
                }
            }
            Protocol::Adaptive => {
                for sigma in [0.0f32, 0.3] {
                    for (name, label, kind, beta, theta) in [
                        (
                            "fixed_beta0.9",
                            "fixed β = 0.9",
                            GateKind::Rsca,
                            0.9,
                            f64::INFINITY,
                        ),
                        (
                            "fixed_beta0",
                            "fixed β = 0",
                            GateKind::Rsca,
                            0.0,
                            f64::INFINITY,
                        ),
                        (
                            "a_rsca",
                            "A-RSCA (adaptive β)",
                            GateKind::Rsca,
                            0.9,
                            ADAPTIVE_THETA_SHOCK,
                        ),
                        (
                            "schmitt",
                            "Schmitt trigger",
                            GateKind::Schmitt,
                            0.9,
                            f64::INFINITY,
                        ),
                    ] {
                        let mut c = cart(ABLATION_EPISODES);
                        c.agent.gate.kind = kind;
                        c.agent.gate.beta = beta;
                        c.agent.gate.theta_shock = theta;
                        c.agent.obs_noise = sigma;
                        v.push(VariantDef::new(
                            &format!("{name}-sigma{sigma}"),
                            &format!("{label}, σ = {sigma}"),
                            c,
                        ));
                    }
                }
            }
        }
        v
    }
}

/// App. F's τ values.
pub const TAUS: [f64; 5] = [0.1, 0.3, 0.5, 0.7, 0.9];

/// [project] The stress sweeps' level steps (multipliers of the knob): SPEC §6's steps where
/// the range is SPEC's, about ten levels elsewhere.
pub const STRESS_STEPS: [(&str, f64); 5] = [
    ("CartPole-v1", 1.4),
    ("Acrobot-v1", 0.1),
    ("MountainCar-v0", 0.2),
    ("MountainCarContinuous-v0", 0.2),
    ("Pendulum-v1", 0.5),
];

/// Per seed: `(R − R_single) / (R_full − R_single)`, NaN where the reference's (the Full
/// Ensemble's or an oracle's) and the Single Policy's returns coincide (nothing to rescue).
pub fn rescue(r: &Stat, single: &Stat, full: &Stat) -> Stat {
    rescue_above(r, single, full, 1e-9)
}

/// [`rescue`], NaN for a seed where the reference gains less than `min_gain` over the Single
/// Policy: a ratio over a gain that small says nothing (one episode's luck), and it would
/// swamp the mean. The stress table uses 5 % of the way from the environment's floor to the
/// Single Policy's nominal return.
pub fn rescue_above(r: &Stat, single: &Stat, full: &Stat, min_gain: f64) -> Stat {
    Stat::of(
        r.per_seed
            .iter()
            .zip(&single.per_seed)
            .zip(&full.per_seed)
            .map(|((r, s), f)| {
                if (f - s).abs() < min_gain.max(1e-9) {
                    f64::NAN
                } else {
                    (r - s) / (f - s)
                }
            })
            .collect(),
    )
}

/// The share of the way from the floor to the Single Policy's nominal return below which an
/// oracle's gain is too small for a rescue ratio ([`rescue_above`]).
pub const RESCUE_MIN_GAIN: f64 = 0.05;

/// The agents of a stress sweep, in the order they are reported.
pub const STRESS_AGENTS: [&str; 7] = [
    "single_policy",
    "oracle_paper",
    "oracle",
    "full_ensemble_paper",
    "full_ensemble",
    "rsca_paper",
    "rsca_default",
];

/// The settings every protocol of one command shares.
#[derive(Debug, Clone, PartialEq)]
pub struct ExperimentOptions {
    /// Seeds per variant (default 10; 2 with `quick`).
    pub seeds: Option<usize>,
    /// Test-sized runs: [`SweepConfig::quick`] on every variant (5 levels, 1 short episode
    /// per level, small pre-training).
    pub quick: bool,
    /// The gate input every protocol's agent starts from: its `signal`, `calibration`,
    /// `quantile` and `selection` (the protocols set the rest); `GateConfig::default()` is
    /// the project default, `GateConfig::paper()` the paper's.
    pub gate: GateConfig,
    /// [project] How every protocol's agents begin: pre-trained (the paper's) or through the
    /// daemon's session lifecycle (`--lifecycle daemon`).
    pub lifecycle: LabLifecycle,
    /// [project] The pre-trained model the agents plan on (`--plan-model`).
    pub plan_model: PlanModel,
    /// [project] Overrides of the project planner's horizon H and tail T (`--horizon`,
    /// `--tail`: candidates of the rule; the paper's planner keeps Alg. 2's).
    pub horizon: Option<usize>,
    /// See [`ExperimentOptions::horizon`].
    pub tail: Option<usize>,
    /// [project] `stress` only: the agents to run (e.g. `single_policy`, `oracle`,
    /// `rsca_default`); empty = all of [`STRESS_AGENTS`]. A rule's candidate runs need only
    /// the agents its candidates change.
    pub agents: Vec<String>,
}

impl ExperimentOptions {
    /// The seeds each variant runs.
    pub fn seed_count(&self) -> usize {
        self.seeds.unwrap_or(if self.quick { 2 } else { 10 })
    }

    /// The command line that reproduces `protocol` with these options.
    pub fn command(&self, protocol: &str) -> String {
        let mut c = format!("rsca experiment {protocol} --seeds {}", self.seed_count());
        if self.quick {
            c.push_str(" --quick");
        }
        let (g, d) = (&self.gate, GateConfig::default());
        if g.signal == GateConfig::paper().signal
            && g.calibration == GateConfig::paper().calibration
            && g.selection == GateConfig::paper().selection
            && (g.signal, g.calibration, g.selection) != (d.signal, d.calibration, d.selection)
        {
            c.push_str(" --paper-gate");
        } else {
            if g.signal != d.signal {
                c.push_str(&format!(" --signal {}", g.signal.name()));
            }
            if g.calibration != d.calibration {
                c.push_str(&format!(" --calibration {}", g.calibration.name()));
            }
            if g.selection != d.selection {
                c.push_str(&format!(" --selection {:?}", g.selection).to_lowercase());
            }
        }
        if g.quantile != d.quantile {
            c.push_str(&format!(" --quantile {}", g.quantile));
        }
        if self.lifecycle == LabLifecycle::Daemon {
            c.push_str(" --lifecycle daemon");
        }
        if self.plan_model == PlanModel::Nominal {
            c.push_str(" --plan-model nominal");
        }
        if let Some(h) = self.horizon {
            c.push_str(&format!(" --horizon {h}"));
        }
        if let Some(t) = self.tail {
            c.push_str(&format!(" --tail {t}"));
        }
        if !self.agents.is_empty() {
            c.push_str(&format!(" --agents {}", self.agents.join(",")));
        }
        c
    }

    /// Whether the stress agent `name` runs (every one when [`ExperimentOptions::agents`] is
    /// empty).
    pub fn runs_agent(&self, name: &str) -> bool {
        self.agents.is_empty() || self.agents.iter().any(|a| a == name)
    }

    /// Options with the project default gate.
    pub fn new(seeds: Option<usize>, quick: bool) -> Self {
        ExperimentOptions {
            seeds,
            quick,
            gate: GateConfig::default(),
            lifecycle: LabLifecycle::Pretrained,
            plan_model: PlanModel::Random,
            horizon: None,
            tail: None,
            agents: Vec::new(),
        }
    }
}

/// A protocol's sweep on the paper's defaults: env's levels, the Full Ensemble off (the
/// protocols that report compute savings switch it on).
fn base(env: &str, episodes: usize, opts: &ExperimentOptions) -> SweepConfig {
    let mut c = SweepConfig {
        env: env.to_string(),
        episodes_per_level: episodes,
        compare_full_ensemble: false,
        ..SweepConfig::default()
    };
    if opts.quick {
        c = c.quick();
    }
    c.seeds = opts.seed_count();
    c.lifecycle = opts.lifecycle;
    c.plan_model = opts.plan_model;
    if let Some(h) = opts.horizon {
        c.agent.planner.horizon = h;
    }
    if let Some(t) = opts.tail {
        c.agent.planner.tail = t;
    }
    let g = &mut c.agent.gate;
    g.signal = opts.gate.signal;
    g.calibration = opts.gate.calibration;
    g.quantile = opts.gate.quantile;
    g.selection = opts.gate.selection;
    g.episode_probe = opts.gate.episode_probe;
    c
}

/// One variant of a protocol: a sweep and its directory name.
#[derive(Debug, Clone, PartialEq)]
pub struct VariantDef {
    /// directory name under the experiment's directory
    pub name: String,
    /// legend text
    pub label: String,
    /// the sweep
    pub config: SweepConfig,
}

impl VariantDef {
    fn new(name: &str, label: &str, config: SweepConfig) -> Self {
        VariantDef {
            name: name.to_string(),
            label: label.to_string(),
            config,
        }
    }
}

/// A paired two-sided Wilcoxon signed-rank test over seeds (`metrics::wilcoxon_signed_rank`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairedTest {
    /// non-zero pairs
    pub n: usize,
    /// min(W+, W−)
    pub statistic: f64,
    /// two-sided p-value
    pub p_value: f64,
}

/// The paired test of `x` against `y` seed by seed; `None` when the samples do not pair up,
/// hold a non-finite value or do not differ at all.
pub fn paired_test(x: &[f64], y: &[f64]) -> Option<PairedTest> {
    if x.len() != y.len() || x.is_empty() {
        return None;
    }
    metrics::wilcoxon_signed_rank(x, y)
        .ok()
        .map(|w| PairedTest {
            n: w.n,
            statistic: w.statistic,
            p_value: w.p_value,
        })
}

/// A quantity a protocol derives from several variants (e.g. §5.6's chatter reduction).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Finding {
    /// identifier the report looks up
    pub name: String,
    /// what it is
    pub description: String,
    /// per-seed values with mean and SEM
    pub value: Stat,
    /// paired test over seeds behind it, if any
    pub test: Option<PairedTest>,
}

/// One variant's line of the experiment summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariantRow {
    /// directory name
    pub name: String,
    /// legend text
    pub label: String,
    /// environment
    pub env: String,
    /// gate kind
    pub gate: String,
    /// β
    pub beta: f64,
    /// τ
    pub tau: f64,
    /// A-RSCA θ_shock (∞ = off)
    pub theta_shock: Option<f64>,
    /// σ
    pub obs_noise: f64,
    /// replay capacity
    pub buffer_size: usize,
    /// levels of the grid
    pub levels: usize,
    /// episodes per level and phase (forward–backward)
    pub episodes_per_level: usize,
    /// schedule
    pub schedule: Schedule,
    /// Eq. 7
    pub hysteresis_area: Stat,
    /// Wilcoxon p of load vs unload at matched levels
    pub hysteresis_p: Option<f64>,
    /// Slow Mode share (gate's choice)
    pub activation_rate: Stat,
    /// switches per episode
    pub chatter_per_episode: Stat,
    /// mean return per episode
    pub mean_return: Stat,
    /// failure rate
    pub failure_rate: Stat,
    /// H-layer calls per seed
    pub h_layer_calls: Stat,
    /// decisions per seed
    pub decisions: Stat,
    /// compute savings vs the Full Ensemble (when compared)
    pub compute_savings: Option<Stat>,
    /// (buffer mean − nominal) / nominal at the end of unloading
    pub buffer_lag_at_end: Stat,
}

impl VariantRow {
    fn of(def: &VariantDef, s: &Summary, cfg: &SweepConfig) -> VariantRow {
        let theta = cfg.agent.gate.theta_shock;
        VariantRow {
            name: def.name.clone(),
            label: def.label.clone(),
            env: s.env.clone(),
            gate: s.gate.clone(),
            beta: s.beta,
            tau: s.tau,
            theta_shock: theta.is_finite().then_some(theta),
            obs_noise: s.obs_noise,
            buffer_size: s.buffer_size,
            levels: s.levels.len(),
            episodes_per_level: s.episodes_per_level,
            schedule: s.schedule,
            hysteresis_area: s.hysteresis_area.clone(),
            hysteresis_p: s.hysteresis_wilcoxon.as_ref().map(|w| w.p_value),
            activation_rate: s.activation_rate.clone(),
            chatter_per_episode: s.chatter_per_episode.clone(),
            mean_return: s.mean_return.clone(),
            failure_rate: s.failure_rate.clone(),
            h_layer_calls: s.h_layer_calls.clone(),
            decisions: s.decisions.clone(),
            compute_savings: s.compute_savings.clone(),
            buffer_lag_at_end: s.buffer_lag_at_end.clone(),
        }
    }
}

/// The experiment-level `summary.json`: deterministic for the command (no wall times).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentSummary {
    /// protocol name
    pub experiment: String,
    /// what it measures
    pub description: String,
    /// the command that reproduces it
    pub command: String,
    /// seeds of every variant
    pub seeds: Vec<u64>,
    /// test-sized run
    pub quick: bool,
    /// one line per variant
    pub variants: Vec<VariantRow>,
    /// what the protocol derives from its variants
    pub findings: Vec<Finding>,
    /// `stress` only: every loading level of every agent (see [`StressLevel`])
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub levels: Vec<StressLevel>,
}

/// [project] One level of one agent of a stress sweep while loading: its return, the share
/// of its decisions the planner made, and how much of what planning can do there it does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StressLevel {
    /// environment id
    pub env: String,
    /// the agent (one of [`STRESS_AGENTS`])
    pub agent: String,
    /// knob multiplier
    pub level: f64,
    /// mean return per episode
    #[serde(rename = "return")]
    pub mean_return: Stat,
    /// share of decisions in Slow Mode (the Single Policy 0, the oracles and Full Ensembles 1)
    pub planner_share: Stat,
    /// (R − R_single) / (R_oracle − R_single) per seed against the oracle with the project
    /// planner: 1 = all that planning with a perfect model gains, 0 = the L-layer's return;
    /// NaN for a seed where the oracle gains less than [`RESCUE_MIN_GAIN`] of the way from
    /// the floor to the Single Policy's nominal return
    pub rescue_vs_oracle: Stat,
    /// the same against the oracle with the paper's planner
    pub rescue_vs_oracle_paper: Stat,
}

/// The per-level table of a stress experiment (empty for other protocols).
pub fn stress_levels(defs: &[VariantDef], sums: &[Summary]) -> Vec<StressLevel> {
    let mut out = Vec::new();
    for env in crate::detection::ENVS {
        let short = env.split('-').next().unwrap_or(env).to_lowercase();
        let get = |a: &str| by_name(defs, sums, &format!("{short}-{a}"));
        // The paper's oracle may be left out of a rule's candidate run (its rescue is NaN).
        let (Some(single), Some(oracle)) = (get("single_policy"), get("oracle")) else {
            continue;
        };
        let oracle_paper = get("oracle_paper");
        let nominal = single
            .per_level
            .iter()
            .find(|l| l.phase == Phase::Load)
            .map_or(f64::NAN, |l| l.mean_return.mean);
        let min_gain = RESCUE_MIN_GAIN * (nominal - crate::detection::return_floor(env)).abs();
        let min_gain = if min_gain.is_finite() { min_gain } else { 0.0 };
        for a in STRESS_AGENTS {
            let Some(s) = get(a) else { continue };
            for l in s.per_level.iter().filter(|l| l.phase == Phase::Load) {
                fn ret(x: &Summary, level: f64) -> Option<&Stat> {
                    level_entry(x, Phase::Load, level).map(|e| &e.mean_return)
                }
                let (Some(r_s), Some(r_o)) = (ret(single, l.level), ret(oracle, l.level)) else {
                    continue;
                };
                let rescue_paper = match oracle_paper.and_then(|o| ret(o, l.level)) {
                    Some(r_op) => rescue_above(&l.mean_return, r_s, r_op, min_gain),
                    None => Stat::of(vec![f64::NAN; l.mean_return.per_seed.len()]),
                };
                out.push(StressLevel {
                    env: env.to_string(),
                    agent: a.to_string(),
                    level: l.level,
                    mean_return: l.mean_return.clone(),
                    planner_share: l.h_rate.clone(),
                    rescue_vs_oracle: rescue_above(&l.mean_return, r_s, r_o, min_gain),
                    rescue_vs_oracle_paper: rescue_paper,
                });
            }
        }
    }
    out
}

impl ExperimentSummary {
    /// The finding called `name`.
    pub fn finding(&self, name: &str) -> Option<&Finding> {
        self.findings.iter().find(|f| f.name == name)
    }

    /// The variant called `name`.
    pub fn variant(&self, name: &str) -> Option<&VariantRow> {
        self.variants.iter().find(|v| v.name == name)
    }
}

/// Wall times of one protocol (`timing.json`; not deterministic).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentTiming {
    /// protocol name
    pub experiment: String,
    /// the whole protocol, seconds
    pub wall_time_s: f64,
    /// pre-training this protocol ran (none if earlier protocols had it), seconds
    pub pretrain_s: f64,
    /// playing this protocol's new runs, seconds
    pub play_s: f64,
    /// aggregating and writing (summaries, CSVs, PNGs), seconds
    pub write_s: f64,
    /// pre-trainings run by this protocol
    pub pretrainings: u64,
    /// runs played by this protocol
    pub runs_played: u64,
    /// runs this protocol took from earlier protocols or other variants
    pub runs_reused: u64,
    /// one-core seconds of the runs this protocol played
    pub played_core_s: f64,
    /// per variant: one-core seconds of all its runs, shared ones included
    pub variant_core_s: Vec<(String, f64)>,
    /// rayon threads
    pub threads: usize,
}

/// What [`run`] wrote.
#[derive(Debug, Clone)]
pub struct ExperimentOutput {
    /// the experiment-level summary
    pub summary: ExperimentSummary,
    /// its timing
    pub timing: ExperimentTiming,
    /// each variant's sweep summary, in order
    pub variant_summaries: Vec<Summary>,
    /// every file written
    pub files: Vec<PathBuf>,
}

/// Runs `protocol` into `out/<protocol>/`: pre-trains what `shared` lacks, plays every new run
/// of every variant in one parallel pool (the always-Slow-Mode runs first), then writes each
/// variant's directory through [`results::write`] and the experiment-level files.
pub fn run(
    protocol: Protocol,
    opts: &ExperimentOptions,
    out: &Path,
    shared: &Shared,
    progress: &dyn Progress,
) -> Result<ExperimentOutput, LabError> {
    let t0 = Instant::now();
    let before = shared.counts();
    let dir = out.join(protocol.name());
    let defs = protocol.variants(opts);
    let mut configs = Vec::with_capacity(defs.len());
    let mut jobs = Vec::new();
    for d in &defs {
        let c = d.config.resolved()?;
        jobs.extend(sweep::run_jobs(&c)?);
        configs.push(c);
    }
    // Pre-training of every (configuration, seed) the jobs need, once each.
    let mut pre_needed: Vec<(String, &SweepConfig, u64)> = Vec::new();
    for j in &jobs {
        let k = sweep::pretrain_key(&j.config, j.seed);
        if !shared.has_pretrained(&k) && !pre_needed.iter().any(|(x, _, _)| *x == k) {
            pre_needed.push((k, &j.config, j.seed));
        }
    }
    let mut todo_units: u64 = 0;
    let mut seen = std::collections::HashSet::new();
    for j in &jobs {
        if !shared.has_run(&j.key) && seen.insert(j.key.clone()) {
            todo_units += j.units;
        }
    }
    let pre_units = 50u64; // pre-training weighs about one CartPole sweep of 25 levels
    progress.start(pre_needed.len() as u64 * pre_units + todo_units);
    pre_needed
        .par_iter()
        .map(|(_, c, s)| {
            let r = shared.pretrained(c, *s).map(|_| ());
            progress.advance(pre_units, &format!("pre-trained {} seed {s}", c.env));
            r
        })
        .collect::<Result<(), LabError>>()?;
    let pretrain_s = t0.elapsed().as_secs_f64();
    sweep::play(&jobs, shared, progress)?;
    let play_s = t0.elapsed().as_secs_f64() - pretrain_s;
    let after = shared.counts();

    let mut files = Vec::new();
    let mut summaries = Vec::new();
    let mut rows = Vec::new();
    let mut variant_core_s = Vec::new();
    for (d, c) in defs.iter().zip(&configs) {
        let mut rec = sweep::run_records_shared(c, &NoProgress, shared)?;
        let core: f64 = sweep::run_jobs(c)?
            .iter()
            .filter_map(|j| shared.run_seconds(&j.key))
            .sum();
        rec.wall_seconds = core;
        let o = results::write(&rec, &dir.join(&d.name))?;
        files.extend(o.files);
        variant_core_s.push((d.name.clone(), core));
        rows.push(VariantRow::of(d, &o.summary, c));
        summaries.push(o.summary);
    }
    let seeds = summaries
        .first()
        .map(|s| s.seeds.clone())
        .unwrap_or_default();
    let summary = ExperimentSummary {
        experiment: protocol.name().to_string(),
        description: protocol.description().to_string(),
        command: opts.command(protocol.name()),
        seeds,
        quick: opts.quick,
        findings: findings(protocol, &defs, &summaries),
        variants: rows,
        levels: if protocol == Protocol::Stress {
            stress_levels(&defs, &summaries)
        } else {
            Vec::new()
        },
    };
    fs::create_dir_all(&dir).map_err(|e| LabError::io(&dir, e))?;
    let json =
        serde_json::to_string_pretty(&summary).map_err(|e| LabError::Invalid(e.to_string()))?;
    files.push(put(&dir.join("summary.json"), &(json + "\n"))?);
    files.push(put(&dir.join("summary.csv"), &summary_csv(&summary)?)?);
    files.extend(plots(protocol, &dir, &defs, &summaries)?);
    let runs_played = after.runs_played - before.runs_played;
    let wall = t0.elapsed().as_secs_f64();
    let timing = ExperimentTiming {
        experiment: protocol.name().to_string(),
        wall_time_s: wall,
        pretrain_s,
        play_s,
        write_s: wall - pretrain_s - play_s,
        pretrainings: after.pretrain_runs - before.pretrain_runs,
        runs_played,
        runs_reused: (jobs.len() as u64).saturating_sub(runs_played),
        played_core_s: after.played_s - before.played_s,
        variant_core_s,
        threads: rayon::current_num_threads(),
    };
    let tj = serde_json::to_string_pretty(&timing).map_err(|e| LabError::Invalid(e.to_string()))?;
    files.push(put(&dir.join("timing.json"), &(tj + "\n"))?);
    Ok(ExperimentOutput {
        summary,
        timing,
        variant_summaries: summaries,
        files,
    })
}

fn put(p: &Path, text: &str) -> Result<PathBuf, LabError> {
    fs::write(p, text).map_err(|e| LabError::io(p, e))?;
    Ok(p.to_path_buf())
}

/// `summary.csv`: one row per variant, mean and SEM of the main metrics.
fn summary_csv(s: &ExperimentSummary) -> Result<String, LabError> {
    #[derive(Serialize)]
    struct Row<'a> {
        variant: &'a str,
        env: &'a str,
        gate: &'a str,
        beta: f64,
        tau: f64,
        obs_noise: f64,
        buffer_size: usize,
        hysteresis_area_mean: f64,
        hysteresis_area_sem: f64,
        hysteresis_p: Option<f64>,
        activation_mean: f64,
        activation_sem: f64,
        chatter_mean: f64,
        chatter_sem: f64,
        return_mean: f64,
        return_sem: f64,
        failure_mean: f64,
        failure_sem: f64,
        h_calls_mean: f64,
        compute_savings_mean: Option<f64>,
    }
    let mut w = csv::Writer::from_writer(Vec::new());
    for v in &s.variants {
        w.serialize(Row {
            variant: &v.name,
            env: &v.env,
            gate: &v.gate,
            beta: v.beta,
            tau: v.tau,
            obs_noise: v.obs_noise,
            buffer_size: v.buffer_size,
            hysteresis_area_mean: v.hysteresis_area.mean,
            hysteresis_area_sem: v.hysteresis_area.sem,
            hysteresis_p: v.hysteresis_p,
            activation_mean: v.activation_rate.mean,
            activation_sem: v.activation_rate.sem,
            chatter_mean: v.chatter_per_episode.mean,
            chatter_sem: v.chatter_per_episode.sem,
            return_mean: v.mean_return.mean,
            return_sem: v.mean_return.sem,
            failure_mean: v.failure_rate.mean,
            failure_sem: v.failure_rate.sem,
            h_calls_mean: v.h_layer_calls.mean,
            compute_savings_mean: v.compute_savings.as_ref().map(|c| c.mean),
        })
        .map_err(|e| LabError::Invalid(e.to_string()))?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| LabError::Invalid(e.to_string()))?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

// ---------------------------------------------------------------------------------------------
// Findings: what each protocol derives from several variants
// ---------------------------------------------------------------------------------------------

/// Per-seed `f(a, b)` of two variants run on the same seeds.
pub fn per_seed(a: &Stat, b: &Stat, f: impl Fn(f64, f64) -> f64) -> Stat {
    Stat::of(
        a.per_seed
            .iter()
            .zip(&b.per_seed)
            .map(|(&x, &y)| f(x, y))
            .collect(),
    )
}

/// The level entry of `s` at `phase` and `level` (matched within 1e-9).
pub fn level_entry(s: &Summary, phase: Phase, level: f64) -> Option<&LevelSummary> {
    s.per_level
        .iter()
        .find(|l| l.phase == phase && (l.level - level).abs() < 1e-9)
}

/// Per-seed mean of `f` over the levels of `s` (both phases) with `keep(level)`.
pub fn mean_over_levels(
    s: &Summary,
    keep: impl Fn(f64) -> bool,
    f: impl Fn(&LevelSummary) -> &Stat,
) -> Stat {
    let ls: Vec<&LevelSummary> = s.per_level.iter().filter(|l| keep(l.level)).collect();
    let n = s.seeds.len();
    Stat::of(
        (0..n)
            .map(|i| {
                let v: Vec<f64> = ls
                    .iter()
                    .filter_map(|l| f(l).per_seed.get(i).copied())
                    .filter(|x| x.is_finite())
                    .collect();
                if v.is_empty() {
                    f64::NAN
                } else {
                    v.iter().sum::<f64>() / v.len() as f64
                }
            })
            .collect(),
    )
}

/// §5.6's chatter reduction per seed, `1 − chatter(β = 0.9) / chatter(β = 0)` (NaN for a seed
/// whose β = 0 run never switched).
pub fn chatter_reduction(beta09: &Stat, beta0: &Stat) -> Stat {
    per_seed(beta09, beta0, |a, b| {
        metrics::chatter_reduction(a, b).unwrap_or(f64::NAN)
    })
}

/// The normalised return gap `(R − R_ref) / |R_ref|` per seed (negative: worse than the
/// reference); works for negative returns (MountainCar, Acrobot) where a ratio would not.
pub fn return_gap(r: &Stat, reference: &Stat) -> Stat {
    per_seed(r, reference, |a, b| {
        if b == 0.0 {
            f64::NAN
        } else {
            (a - b) / b.abs()
        }
    })
}

/// Main effects of a 2×2 design on per-seed values (§6.3 Table 3): `(effect of the second
/// factor, effect of the first)` where `cells[i][j]` is factor one at level i, factor two at
/// level j; each effect is the mean change from level 0 to level 1, averaged over the other
/// factor.
pub fn main_effects(cells: [[&Stat; 2]; 2]) -> (Stat, Stat) {
    let n = cells[0][0].per_seed.len();
    let at =
        |i: usize, j: usize, k: usize| cells[i][j].per_seed.get(k).copied().unwrap_or(f64::NAN);
    let second = (0..n)
        .map(|k| ((at(0, 1, k) - at(0, 0, k)) + (at(1, 1, k) - at(1, 0, k))) / 2.0)
        .collect();
    let first = (0..n)
        .map(|k| ((at(1, 0, k) - at(0, 0, k)) + (at(1, 1, k) - at(0, 1, k))) / 2.0)
        .collect();
    (Stat::of(second), Stat::of(first))
}

fn finding(name: &str, description: &str, value: Stat, test: Option<PairedTest>) -> Finding {
    Finding {
        name: name.to_string(),
        description: description.to_string(),
        value,
        test,
    }
}

fn by_name<'a>(defs: &[VariantDef], sums: &'a [Summary], name: &str) -> Option<&'a Summary> {
    defs.iter()
        .position(|d| d.name == name)
        .and_then(|i| sums.get(i))
}

/// The top level of the loading phase.
fn top_load(s: &Summary) -> Option<&LevelSummary> {
    let top = s.levels.last().copied()?;
    level_entry(s, Phase::Load, top)
}

/// Every finding of `protocol` from its variants' summaries.
pub fn findings(protocol: Protocol, defs: &[VariantDef], sums: &[Summary]) -> Vec<Finding> {
    let get = |n: &str| by_name(defs, sums, n);
    let mut f = Vec::new();
    match protocol {
        Protocol::Hysteresis => {
            let m = sums.len();
            for s in sums {
                if let Some(w) = &s.hysteresis_wilcoxon {
                    f.push(finding(
                        &format!("bonferroni_p_{}", s.env),
                        &format!(
                            "Wilcoxon p of load vs unload at matched levels × {m} environments (Bonferroni)"
                        ),
                        Stat::of(vec![metrics::bonferroni(w.p_value, m)]),
                        None,
                    ));
                }
                if let Some(full) = &s.full_ensemble {
                    f.push(finding(
                        &format!("return_gap_{}", s.env),
                        "(R_RSCA − R_Full) / |R_Full| per seed",
                        return_gap(&s.mean_return, &full.mean_return),
                        paired_test(&s.mean_return.per_seed, &full.mean_return.per_seed),
                    ));
                }
            }
        }
        Protocol::Noise => {
            for sigma in ["0", "0.1", "0.3"] {
                if let (Some(a), Some(b)) = (
                    get(&format!("beta0.9-sigma{sigma}")),
                    get(&format!("beta0-sigma{sigma}")),
                ) {
                    f.push(finding(
                        &format!("chatter_reduction_sigma{sigma}"),
                        "1 − chatter(β = 0.9) / chatter(β = 0) per seed; test: chatter β = 0.9 vs β = 0",
                        chatter_reduction(&a.chatter_per_episode, &b.chatter_per_episode),
                        paired_test(
                            &a.chatter_per_episode.per_seed,
                            &b.chatter_per_episode.per_seed,
                        ),
                    ));
                    f.push(finding(
                        &format!("failure_difference_sigma{sigma}"),
                        "failure rate β = 0.9 − β = 0 per seed",
                        per_seed(&a.failure_rate, &b.failure_rate, |x, y| x - y),
                        paired_test(&a.failure_rate.per_seed, &b.failure_rate.per_seed),
                    ));
                }
            }
        }
        Protocol::Boundary | Protocol::Adaptive => {
            let pairs: Vec<(String, String, String)> = if protocol == Protocol::Boundary {
                vec![("beta0.9".into(), "beta0".into(), String::new())]
            } else {
                ["0", "0.3"]
                    .iter()
                    .flat_map(|s| {
                        ["a_rsca", "schmitt", "fixed_beta0.9"]
                            .into_iter()
                            .map(move |g| {
                                (
                                    format!("{g}-sigma{s}"),
                                    format!("fixed_beta0-sigma{s}"),
                                    format!("_{g}-sigma{s}"),
                                )
                            })
                    })
                    .collect()
            };
            for (a, b, suffix) in pairs {
                let (Some(sa), Some(sb)) = (get(&a), get(&b)) else {
                    continue;
                };
                for (sx, name) in [(sa, &a), (sb, &b)] {
                    if let Some(t) = top_load(sx) {
                        f.push(finding(
                            &format!("failure_top_load_{name}"),
                            "failure rate at the top level while loading",
                            t.failure_rate.clone(),
                            None,
                        ));
                    }
                }
                if let (Some(ta), Some(tb)) = (top_load(sa), top_load(sb)) {
                    f.push(finding(
                        &format!("failure_top_load_difference{suffix}"),
                        &format!(
                            "failure rate at the top level while loading, {a} − {b}, per seed"
                        ),
                        per_seed(&ta.failure_rate, &tb.failure_rate, |x, y| x - y),
                        paired_test(&ta.failure_rate.per_seed, &tb.failure_rate.per_seed),
                    ));
                }
                if protocol == Protocol::Adaptive {
                    f.push(finding(
                        &format!("chatter_reduction{suffix}"),
                        &format!("1 − chatter({a}) / chatter({b}) per seed"),
                        chatter_reduction(&sa.chatter_per_episode, &sb.chatter_per_episode),
                        paired_test(
                            &sa.chatter_per_episode.per_seed,
                            &sb.chatter_per_episode.per_seed,
                        ),
                    ));
                }
            }
            dedup(&mut f);
        }
        Protocol::Frozen => {
            if let (Some(a), Some(fr)) = (get("rsca"), get("frozen")) {
                f.push(finding(
                    "area_difference",
                    "hysteresis area of the active agent − the frozen control, per seed",
                    per_seed(&a.hysteresis_area, &fr.hysteresis_area, |x, y| x - y),
                    paired_test(&a.hysteresis_area.per_seed, &fr.hysteresis_area.per_seed),
                ));
            }
        }
        Protocol::Buffer => {
            let cell = |b: usize, beta: &str| get(&format!("buffer{b}-beta{beta}"));
            if let (Some(a), Some(b), Some(c), Some(d)) = (
                cell(200, "0"),
                cell(200, "0.9"),
                cell(5000, "0"),
                cell(5000, "0.9"),
            ) {
                // factor one: buffer 200 → 5000; factor two: β 0 → 0.9.
                let (beta_eff, buf_eff) = main_effects([
                    [&a.hysteresis_area, &b.hysteresis_area],
                    [&c.hysteresis_area, &d.hysteresis_area],
                ]);
                let abs = |s: &Stat| Stat::of(s.per_seed.iter().map(|x| x.abs()).collect());
                let share = per_seed(&buf_eff, &beta_eff, |x, y| {
                    let t = x.abs() + y.abs();
                    if t == 0.0 { f64::NAN } else { x.abs() / t }
                });
                let test = paired_test(&abs(&buf_eff).per_seed, &abs(&beta_eff).per_seed);
                f.push(finding(
                    "buffer_effect",
                    "main effect on the area of buffer 200 → 5000, per seed",
                    buf_eff,
                    None,
                ));
                f.push(finding(
                    "beta_effect",
                    "main effect on the area of β 0 → 0.9, per seed",
                    beta_eff,
                    None,
                ));
                f.push(finding(
                    "buffer_share",
                    "|buffer effect| / (|buffer effect| + |β effect|) per seed; test: |buffer effect| vs |β effect|",
                    share,
                    test,
                ));
            }
        }
        Protocol::Tau => {}
        Protocol::Baselines => {
            if let (Some(r), Some(full)) = (get("rsca"), get("full_ensemble")) {
                f.push(finding(
                    "compute_savings",
                    "1 − H calls(RSCA) / H calls(Full Ensemble) per seed",
                    per_seed(&r.h_layer_calls, &full.h_layer_calls, |a, b| {
                        if b == 0.0 { f64::NAN } else { 1.0 - a / b }
                    }),
                    None,
                ));
                f.push(finding(
                    "return_gap_rsca",
                    "(R_RSCA − R_Full) / |R_Full| per seed",
                    return_gap(&r.mean_return, &full.mean_return),
                    paired_test(&r.mean_return.per_seed, &full.mean_return.per_seed),
                ));
                if let Some(single) = get("single_policy") {
                    let hard = |s: &Summary| mean_over_levels(s, |l| l > 1.5, |l| &l.mean_return);
                    let (rs, rf, rr) = (hard(single), hard(full), hard(r));
                    f.push(finding(
                        "return_gap_single_hard",
                        "(R_Single − R_Full) / |R_Full| per seed over the levels above 1.5",
                        return_gap(&rs, &rf),
                        paired_test(&rs.per_seed, &rf.per_seed),
                    ));
                    f.push(finding(
                        "return_gap_rsca_hard",
                        "(R_RSCA − R_Full) / |R_Full| per seed over the levels above 1.5",
                        return_gap(&rr, &rf),
                        paired_test(&rr.per_seed, &rf.per_seed),
                    ));
                }
            }
            if let (Some(r), Some(rand)) = (get("rsca"), get("random")) {
                f.push(finding(
                    "area_rsca_minus_random",
                    "hysteresis area RSCA − random gating, per seed",
                    per_seed(&r.hysteresis_area, &rand.hysteresis_area, |x, y| x - y),
                    paired_test(&r.hysteresis_area.per_seed, &rand.hysteresis_area.per_seed),
                ));
            }
            if let Some(e) = get("entropy") {
                let low = e.levels.first().copied().unwrap_or(f64::NAN);
                if let Some(l) = level_entry(e, Phase::Unload, low) {
                    f.push(finding(
                        "entropy_activation_end_of_unloading",
                        "entropy gating's Slow Mode share at the last unloading level (back at nominal)",
                        l.activation.clone(),
                        None,
                    ));
                }
            }
        }
        Protocol::Stress => {
            for env in crate::detection::ENVS {
                let short = env.split('-').next().unwrap_or(env).to_lowercase();
                let agent = |a: &str| get(&format!("{short}-{a}"));
                let (Some(single), Some(full)) = (agent("single_policy"), agent("full_ensemble"))
                else {
                    continue;
                };
                let top = single.levels.last().copied().unwrap_or(f64::NAN);
                let at = |s: &Summary, level: f64| {
                    level_entry(s, Phase::Load, level).map(|l| l.mean_return.clone())
                };
                let (Some(s_nom), Some(s_top), Some(f_top)) =
                    (at(single, 1.0), at(single, top), at(full, top))
                else {
                    continue;
                };
                f.push(finding(
                    &format!("single_policy_loss_{short}"),
                    "the Single Policy's loss at the top level while loading, (R(x1) − R(top)) / \
                     (R(x1) − floor) per seed: at least 0.5 means the range hurts",
                    per_seed(&s_nom, &s_top, |a, b| {
                        crate::detection::normalised_loss(env, a, b)
                    }),
                    paired_test(&s_nom.per_seed, &s_top.per_seed),
                ));
                for a in &STRESS_AGENTS[1..] {
                    let Some(s) = agent(a) else { continue };
                    let Some(r_top) = at(s, top) else { continue };
                    f.push(finding(
                        &format!("return_top_{short}_{a}"),
                        "mean return at the top level while loading",
                        r_top.clone(),
                        paired_test(&r_top.per_seed, &s_top.per_seed),
                    ));
                    f.push(finding(
                        &format!("rescue_{short}_{a}"),
                        "(R − R_Single) / (R_Full − R_Single) at the top level while loading, \
                         per seed: 1 = the Full Ensemble's return, 0 = the L-layer's",
                        rescue(&r_top, &s_top, &f_top),
                        None,
                    ));
                    f.push(finding(
                        &format!("compute_share_{short}_{a}"),
                        "H-layer calls / the Full Ensemble's over the whole sweep, per seed",
                        per_seed(&s.h_layer_calls, &full.h_layer_calls, |x, y| {
                            if y > 0.0 { x / y } else { f64::NAN }
                        }),
                        None,
                    ));
                }
            }
        }
        Protocol::Nonstationary => {
            if let (Some(a), Some(b)) = (get("rsca"), get("beta0")) {
                f.push(finding(
                    "chatter_reduction",
                    "1 − chatter(β = 0.9) / chatter(β = 0) per seed",
                    chatter_reduction(&a.chatter_per_episode, &b.chatter_per_episode),
                    paired_test(
                        &a.chatter_per_episode.per_seed,
                        &b.chatter_per_episode.per_seed,
                    ),
                ));
            }
            if let (Some(a), Some(s)) = (get("rsca"), get("single_policy")) {
                f.push(finding(
                    "return_gap_to_single_policy",
                    "(R_RSCA − R_Single) / |R_Single| per seed",
                    return_gap(&a.mean_return, &s.mean_return),
                    paired_test(&a.mean_return.per_seed, &s.mean_return.per_seed),
                ));
            }
        }
    }
    f
}

fn dedup(f: &mut Vec<Finding>) {
    let mut seen = std::collections::HashSet::new();
    f.retain(|x| seen.insert(x.name.clone()));
}

// ---------------------------------------------------------------------------------------------
// Comparison plots
// ---------------------------------------------------------------------------------------------

/// A curve of one per-level statistic over the levels of one phase.
/// The loading and the unloading curve of one metric of one variant, labelled `<name> loading`
/// and `<name> unloading`.
fn phase_bands(s: &Summary, name: &str, f: impl Fn(&LevelSummary) -> &Stat + Copy) -> [Band; 2] {
    [
        level_band(s, Phase::Load, &format!("{name} loading"), f),
        level_band(s, Phase::Unload, &format!("{name} unloading"), f),
    ]
}

fn level_band(s: &Summary, phase: Phase, label: &str, f: impl Fn(&LevelSummary) -> &Stat) -> Band {
    let mut ls: Vec<&LevelSummary> = s.per_level.iter().filter(|l| l.phase == phase).collect();
    ls.sort_by(|a, b| a.level.total_cmp(&b.level));
    Band {
        label: label.to_string(),
        x: ls.iter().map(|l| l.level).collect(),
        mean: ls.iter().map(|l| f(l).mean).collect(),
        sem: ls.iter().map(|l| f(l).sem).collect(),
    }
}

/// One point per variant: (x of the variant, its statistic).
fn point_band(label: &str, pts: &[(f64, &Stat)]) -> Band {
    Band {
        label: label.to_string(),
        x: pts.iter().map(|p| p.0).collect(),
        mean: pts.iter().map(|p| p.1.mean).collect(),
        sem: pts.iter().map(|p| p.1.sem).collect(),
    }
}

/// Keeps the bands that have a finite point (a plot of nothing is an error, not a figure).
fn drawable(bands: Vec<Band>) -> Vec<Band> {
    bands
        .into_iter()
        .filter(|b| {
            b.x.iter()
                .zip(&b.mean)
                .any(|(x, m)| x.is_finite() && m.is_finite())
        })
        .collect()
}

fn lines(
    files: &mut Vec<PathBuf>,
    path: PathBuf,
    title: &str,
    x: &str,
    y: &str,
    bands: Vec<Band>,
    range: Option<(f64, f64)>,
) -> Result<(), LabError> {
    let bands = drawable(bands);
    if bands.is_empty() {
        return Ok(());
    }
    plot::lines_png(&path, title, x, y, &bands, range)?;
    files.push(path);
    Ok(())
}

/// Table 6 of the paper: τ → (area, ± , Slow Mode share).
pub const PAPER_TAU_TABLE: [(f64, f64, f64, f64); 5] = [
    (0.1, 0.72, 0.08, 0.85),
    (0.3, 0.68, 0.10, 0.72),
    (0.5, 0.65, 0.08, 0.58),
    (0.7, 0.61, 0.12, 0.42),
    (0.9, 0.55, 0.15, 0.28),
];

fn plots(
    protocol: Protocol,
    dir: &Path,
    defs: &[VariantDef],
    sums: &[Summary],
) -> Result<Vec<PathBuf>, LabError> {
    let get = |n: &str| by_name(defs, sums, n);
    let label = |n: &str| {
        defs.iter()
            .find(|d| d.name == n)
            .map_or(n.to_string(), |d| d.label.clone())
    };
    // One statistic's loading and unloading curves for each of `names` that ran.
    let phase_curves = |names: &[&str], f: fn(&LevelSummary) -> &Stat| -> Vec<Band> {
        names
            .iter()
            .filter_map(|&n| Some(phase_bands(get(n)?, &label(n), f)))
            .flatten()
            .collect()
    };
    let mut files = Vec::new();
    let x_label = sums
        .first()
        .map_or("difficulty", |s| results::level_label(&s.env));
    match protocol {
        Protocol::Hysteresis => {}
        Protocol::Noise => {
            let mut chatter = Vec::new();
            let mut fail = Vec::new();
            for beta in ["0", "0.9"] {
                let pts: Vec<(f64, &Summary)> = [0.0, 0.1, 0.3]
                    .iter()
                    .filter_map(|&s| get(&format!("beta{beta}-sigma{s}")).map(|x| (s, x)))
                    .collect();
                let c: Vec<(f64, &Stat)> = pts
                    .iter()
                    .map(|(s, x)| (*s, &x.chatter_per_episode))
                    .collect();
                let f: Vec<(f64, &Stat)> = pts.iter().map(|(s, x)| (*s, &x.failure_rate)).collect();
                chatter.push(point_band(&format!("β = {beta}"), &c));
                fail.push(point_band(&format!("β = {beta}"), &f));
            }
            lines(
                &mut files,
                dir.join("chatter_vs_noise.png"),
                "Mode switches per episode vs observation noise (CartPole)",
                "noise sigma",
                "switches per episode",
                chatter,
                None,
            )?;
            lines(
                &mut files,
                dir.join("failure_vs_noise.png"),
                "Failure rate vs observation noise (CartPole)",
                "noise sigma",
                "failure rate",
                fail,
                Some((0.0, 1.0)),
            )?;
        }
        Protocol::Boundary => {
            let b = phase_curves(&["beta0", "beta0.9"], |l| &l.failure_rate);
            lines(
                &mut files,
                dir.join("failure_by_level.png"),
                "Failure rate by level and phase (CartPole)",
                x_label,
                "failure rate",
                b,
                Some((0.0, 1.0)),
            )?;
        }
        Protocol::Frozen => {
            let b = phase_curves(&["rsca", "frozen"], |l| &l.activation);
            lines(
                &mut files,
                dir.join("activation_active_vs_frozen.png"),
                "Slow Mode activation: active vs frozen (CartPole)",
                x_label,
                "Slow Mode activation",
                b,
                Some((0.0, 1.0)),
            )?;
        }
        Protocol::Buffer => {
            let mut area = Vec::new();
            let mut lag = Vec::new();
            for beta in ["0", "0.9"] {
                let pts: Vec<(f64, &Stat)> = [200usize, 5000]
                    .iter()
                    .filter_map(|&b| {
                        get(&format!("buffer{b}-beta{beta}"))
                            .map(|x| (b as f64, &x.hysteresis_area))
                    })
                    .collect();
                area.push(point_band(&format!("β = {beta}"), &pts));
                for b in [200usize, 5000] {
                    if let Some(s) = get(&format!("buffer{b}-beta{beta}")) {
                        lag.push(level_band(
                            s,
                            Phase::Unload,
                            &format!("buffer {b}, β = {beta}"),
                            |l| &l.buffer_mean_difficulty,
                        ));
                    }
                }
            }
            if let Some(s) = sums.first() {
                lag.push(Band {
                    label: "environment level".into(),
                    x: s.levels.clone(),
                    mean: s.levels.clone(),
                    sem: vec![],
                });
            }
            lines(
                &mut files,
                dir.join("area_vs_buffer.png"),
                "Hysteresis area by buffer size and beta (CartPole)",
                "replay buffer size",
                "hysteresis area",
                area,
                None,
            )?;
            lines(
                &mut files,
                dir.join("buffer_lag.png"),
                "Buffer mean difficulty while unloading (CartPole)",
                x_label,
                "buffer mean level",
                lag,
                None,
            )?;
        }
        Protocol::Tau => {
            let pts: Vec<(f64, &Summary)> = TAUS
                .iter()
                .filter_map(|&t| get(&format!("tau{t}")).map(|s| (t, s)))
                .collect();
            let area: Vec<(f64, &Stat)> =
                pts.iter().map(|(t, s)| (*t, &s.hysteresis_area)).collect();
            let act: Vec<(f64, &Stat)> =
                pts.iter().map(|(t, s)| (*t, &s.activation_rate)).collect();
            let paper_area = Band {
                label: "paper (Table 6)".into(),
                x: PAPER_TAU_TABLE.iter().map(|r| r.0).collect(),
                mean: PAPER_TAU_TABLE.iter().map(|r| r.1).collect(),
                sem: PAPER_TAU_TABLE.iter().map(|r| r.2).collect(),
            };
            let paper_act = Band {
                label: "paper (Table 6)".into(),
                x: PAPER_TAU_TABLE.iter().map(|r| r.0).collect(),
                mean: PAPER_TAU_TABLE.iter().map(|r| r.3).collect(),
                sem: vec![],
            };
            let floor = Band {
                label: "sigmoid floor sigma(-k tau)".into(),
                x: TAUS.to_vec(),
                mean: TAUS
                    .iter()
                    .map(|t| rsca_core::gate::sigmoid(-10.0 * t))
                    .collect(),
                sem: vec![],
            };
            lines(
                &mut files,
                dir.join("tau_sensitivity.png"),
                "Hysteresis area vs tau (CartPole)",
                "tau",
                "hysteresis area",
                vec![point_band("ours", &area), paper_area],
                Some((0.0, 1.0)),
            )?;
            lines(
                &mut files,
                dir.join("activation_vs_tau.png"),
                "Slow Mode share vs tau (CartPole)",
                "tau",
                "Slow Mode share",
                vec![point_band("ours", &act), paper_act, floor],
                Some((0.0, 1.0)),
            )?;
        }
        Protocol::Baselines => {
            let names = [
                "single_policy",
                "full_ensemble",
                "entropy",
                "random",
                "rsca",
            ];
            let mut ret = Vec::new();
            let mut h = Vec::new();
            let mut scatter = Vec::new();
            for n in names {
                if let Some(s) = get(n) {
                    ret.push(level_band(s, Phase::Load, &label(n), |l| &l.mean_return));
                    h.push(level_band(s, Phase::Load, &label(n), |l| &l.h_rate));
                    scatter.push(Band {
                        label: label(n),
                        x: vec![s.h_layer_calls.mean],
                        mean: vec![s.mean_return.mean],
                        sem: vec![s.mean_return.sem],
                    });
                }
            }
            let env = sums.first().map_or("", |s| s.env.as_str());
            lines(
                &mut files,
                dir.join("return_vs_difficulty.png"),
                &format!("{env}: return vs difficulty (loading)"),
                x_label,
                "return",
                ret,
                None,
            )?;
            lines(
                &mut files,
                dir.join("h_rate_vs_difficulty.png"),
                &format!("{env}: H-layer active rate vs difficulty (loading)"),
                x_label,
                "H-layer active rate",
                h,
                Some((0.0, 1.0)),
            )?;
            lines(
                &mut files,
                dir.join("return_vs_h_calls.png"),
                &format!("{env}: return vs H-layer calls per seed"),
                "H-layer calls per seed",
                "mean return",
                scatter,
                None,
            )?;
        }
        Protocol::Nonstationary => {
            let mut act = Vec::new();
            let mut ret = Vec::new();
            for n in ["rsca", "beta0", "single_policy"] {
                if let Some(s) = get(n) {
                    act.push(level_band(s, Phase::Random, &label(n), |l| &l.activation));
                    ret.push(level_band(s, Phase::Random, &label(n), |l| &l.mean_return));
                }
            }
            lines(
                &mut files,
                dir.join("activation_vs_level.png"),
                "Non-stationary CartPole: Slow Mode share vs g",
                x_label,
                "Slow Mode share",
                act,
                Some((0.0, 1.0)),
            )?;
            lines(
                &mut files,
                dir.join("return_vs_level.png"),
                "Non-stationary CartPole: return vs g",
                x_label,
                "return",
                ret,
                None,
            )?;
        }
        Protocol::Stress => {
            for env in crate::detection::ENVS {
                let short = env.split('-').next().unwrap_or(env).to_lowercase();
                let runs: Vec<(&str, &Summary)> = STRESS_AGENTS
                    .iter()
                    .filter_map(|a| get(&format!("{short}-{a}")).map(|s| (*a, s)))
                    .collect();
                let Some((_, first)) = runs.first() else {
                    continue;
                };
                let knob = first.knob.clone().unwrap_or_default();
                let x = format!("{knob} multiplier");
                let ret: Vec<Band> = runs
                    .iter()
                    .map(|(a, s)| level_band(s, Phase::Load, a, |l| &l.mean_return))
                    .collect();
                lines(
                    &mut files,
                    dir.join(format!("{short}_return.png")),
                    &format!("{env}: return while loading, {knob} x1 to top"),
                    &x,
                    "return",
                    ret,
                    None,
                )?;
                let share: Vec<Band> = runs
                    .iter()
                    .filter(|(a, _)| a.starts_with("rsca"))
                    .map(|(a, s)| level_band(s, Phase::Load, a, |l| &l.h_rate))
                    .collect();
                lines(
                    &mut files,
                    dir.join(format!("{short}_compute.png")),
                    &format!("{env}: share of decisions the planner made (Full Ensemble = 1)"),
                    &x,
                    "H-layer share",
                    share,
                    Some((0.0, 1.0)),
                )?;
            }
        }
        Protocol::Adaptive => {
            let gates = ["fixed_beta0.9", "fixed_beta0", "a_rsca", "schmitt"];
            let mut chatter = Vec::new();
            let mut fail = Vec::new();
            for g in gates {
                let pts: Vec<(f64, &Summary)> = [0.0, 0.3]
                    .iter()
                    .filter_map(|&s| get(&format!("{g}-sigma{s}")).map(|x| (s, x)))
                    .collect();
                let c: Vec<(f64, &Stat)> = pts
                    .iter()
                    .map(|(s, x)| (*s, &x.chatter_per_episode))
                    .collect();
                chatter.push(point_band(g, &c));
                if let Some(s) = get(&format!("{g}-sigma0")) {
                    fail.push(level_band(s, Phase::Load, g, |l| &l.failure_rate));
                }
            }
            lines(
                &mut files,
                dir.join("chatter_vs_noise.png"),
                "Mode switches per episode by gate (CartPole)",
                "noise sigma",
                "switches per episode",
                chatter,
                None,
            )?;
            lines(
                &mut files,
                dir.join("failure_by_level.png"),
                "Failure rate while loading by gate (CartPole, sigma = 0)",
                x_label,
                "failure rate",
                fail,
                Some((0.0, 1.0)),
            )?;
        }
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rescue_is_the_share_of_the_oracles_gain_and_nan_where_the_gain_is_too_small() {
        let st = |v: &[f64]| Stat::of(v.to_vec());
        let (single, oracle) = (st(&[100.0, 100.0, 100.0]), st(&[200.0, 101.0, 100.0]));
        let r = st(&[150.0, 101.0, 90.0]);
        // Seed 0: half the gain. Seed 1: a gain of 1 (below 5) says nothing. Seed 2: none.
        let x = rescue_above(&r, &single, &oracle, 5.0);
        assert_eq!(x.per_seed[0], 0.5);
        assert!(x.per_seed[1].is_nan() && x.per_seed[2].is_nan());
        assert_eq!(x.mean, 0.5);
        // Without the floor seed 1 counts fully (1.0), seed 2 is still undefined.
        let y = rescue(&r, &single, &oracle);
        assert_eq!(y.per_seed[1], 1.0);
        assert!(y.per_seed[2].is_nan());
        // Below the Single Policy is negative.
        assert_eq!(
            rescue(&st(&[50.0]), &st(&[100.0]), &st(&[200.0])).mean,
            -0.5
        );
    }

    fn stat(v: &[f64]) -> Stat {
        Stat::of(v.to_vec())
    }

    #[test]
    fn every_protocol_has_a_unique_name_and_variants() {
        let opts = ExperimentOptions::new(None, false);
        for p in Protocol::ALL {
            assert_eq!(Protocol::from_name(p.name()), Some(p));
            let v = p.variants(&opts);
            assert!(!v.is_empty(), "{p:?}");
            let mut names: Vec<&str> = v.iter().map(|d| d.name.as_str()).collect();
            names.sort_unstable();
            names.dedup();
            assert_eq!(names.len(), v.len(), "{p:?} has duplicate variant names");
            for d in &v {
                let c = d.config.resolved().unwrap();
                assert_eq!(c.seeds, 10);
            }
        }
        assert_eq!(Protocol::from_name("nope"), None);
    }

    #[test]
    fn protocols_have_the_papers_settings() {
        let opts = ExperimentOptions::new(Some(3), false);
        let noise = Protocol::Noise.variants(&opts);
        assert_eq!(noise.len(), 6);
        let grid: Vec<(f64, f32)> = noise
            .iter()
            .map(|d| (d.config.agent.gate.beta, d.config.agent.obs_noise))
            .collect();
        assert_eq!(
            grid,
            vec![
                (0.0, 0.0),
                (0.0, 0.1),
                (0.0, 0.3),
                (0.9, 0.0),
                (0.9, 0.1),
                (0.9, 0.3)
            ]
        );
        let tau: Vec<f64> = Protocol::Tau
            .variants(&opts)
            .iter()
            .map(|d| d.config.agent.gate.tau)
            .collect();
        assert_eq!(tau, TAUS.to_vec());
        let buf: Vec<(usize, f64)> = Protocol::Buffer
            .variants(&opts)
            .iter()
            .map(|d| (d.config.agent.replay_capacity, d.config.agent.gate.beta))
            .collect();
        assert_eq!(buf, vec![(200, 0.0), (200, 0.9), (5000, 0.0), (5000, 0.9)]);
        let hyst = Protocol::Hysteresis.variants(&opts);
        assert!(hyst.iter().all(|d| d.config.compare_full_ensemble
            && d.config.agent.gate.beta == 0.9
            && d.config.episodes_per_level == HEADLINE_EPISODES));
        let base = Protocol::Baselines.variants(&opts);
        let kinds: Vec<GateKind> = base.iter().map(|d| d.config.agent.gate.kind).collect();
        assert_eq!(
            kinds,
            vec![
                GateKind::AlwaysFast,
                GateKind::AlwaysSlow,
                GateKind::Entropy,
                GateKind::Random,
                GateKind::Rsca
            ]
        );
        assert!(base.iter().all(|d| d.config.env == "MountainCar-v0"));
        let ns = Protocol::Nonstationary.variants(&opts);
        let c = ns[0].config.resolved().unwrap();
        assert_eq!(c.schedule, Schedule::RandomPerEpisode);
        assert_eq!(
            c.level_list().unwrap(),
            vec![7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0]
        );
        assert_eq!(c.random_episode_count().unwrap(), NONSTATIONARY_EPISODES);
        let ad = Protocol::Adaptive.variants(&opts);
        assert!(
            ad.iter()
                .any(|d| d.config.agent.gate.theta_shock == ADAPTIVE_THETA_SHOCK)
        );
        assert!(
            ad.iter()
                .any(|d| d.config.agent.gate.kind == GateKind::Schmitt)
        );
        assert_eq!(
            ExperimentOptions::new(Some(3), true).command("tau"),
            "rsca experiment tau --seeds 3 --quick"
        );
    }

    #[test]
    fn shared_runs_have_equal_configs() {
        // The runs the budget relies on sharing really are the same sweep.
        let opts = ExperimentOptions::new(None, false);
        let find = |p: Protocol, n: &str| {
            p.variants(&opts)
                .into_iter()
                .find(|d| d.name == n)
                .unwrap()
                .config
                .resolved()
                .unwrap()
        };
        let jobs = |c: &SweepConfig| -> Vec<String> {
            sweep::run_jobs(c)
                .unwrap()
                .into_iter()
                .filter(|j| j.variant == sweep::Variant::Main)
                .map(|j| j.key)
                .collect()
        };
        assert_eq!(
            jobs(&find(Protocol::Noise, "beta0.9-sigma0")),
            jobs(&find(Protocol::Tau, "tau0.5"))
        );
        assert_eq!(
            jobs(&find(Protocol::Noise, "beta0.9-sigma0")),
            jobs(&find(Protocol::Frozen, "rsca"))
        );
        assert_eq!(
            jobs(&find(Protocol::Noise, "beta0-sigma0.3")),
            jobs(&find(Protocol::Adaptive, "fixed_beta0-sigma0.3"))
        );
        assert_eq!(
            jobs(&find(Protocol::Hysteresis, "CartPole-v1")),
            jobs(&find(Protocol::Boundary, "beta0.9"))
        );
        assert_eq!(
            jobs(&find(Protocol::Hysteresis, "MountainCar-v0")),
            jobs(&find(Protocol::Baselines, "rsca"))
        );
        // The hysteresis sweep's Full-Ensemble run is the baselines' full_ensemble variant.
        let full: Vec<String> = sweep::run_jobs(&find(Protocol::Hysteresis, "MountainCar-v0"))
            .unwrap()
            .into_iter()
            .filter(|j| j.variant == sweep::Variant::FullEnsemble)
            .map(|j| j.key)
            .collect();
        assert_eq!(full, jobs(&find(Protocol::Baselines, "full_ensemble")));
        assert_ne!(
            jobs(&find(Protocol::Tau, "tau0.1")),
            jobs(&find(Protocol::Tau, "tau0.5"))
        );
        // Every CartPole variant shares one pre-training per seed.
        let keys: std::collections::HashSet<String> = Protocol::ALL
            .iter()
            .flat_map(|p| p.variants(&opts))
            .filter(|d| d.config.env == "CartPole-v1")
            .map(|d| sweep::pretrain_key(&d.config.resolved().unwrap(), 0))
            .collect();
        assert_eq!(keys.len(), 1);
    }

    #[test]
    fn derived_values() {
        let r = chatter_reduction(&stat(&[1.0, 2.0, 0.0]), &stat(&[25.0, 10.0, 0.0]));
        assert_eq!(r.per_seed[..2], [0.96, 0.8]);
        assert!(r.per_seed[2].is_nan());
        assert!((r.mean - 0.88).abs() < 1e-12);
        let g = return_gap(&stat(&[-150.0, 480.0]), &stat(&[-120.0, 500.0]));
        assert!(
            (g.per_seed[0] + 0.25).abs() < 1e-12,
            "worse than the reference is negative"
        );
        assert!((g.per_seed[1] + 0.04).abs() < 1e-12);
        // Table 3's cells: buffer 200 / 5000 × β 0 / 0.9 (the paper's means).
        let (beta, buffer) = main_effects([
            [&stat(&[0.061]), &stat(&[0.049])],
            [&stat(&[0.008]), &stat(&[0.0])],
        ]);
        assert!((beta.mean - (-0.010)).abs() < 1e-12);
        assert!((buffer.mean - (-0.051)).abs() < 1e-12);
        let t = paired_test(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &[0.0; 6]).unwrap();
        assert_eq!(t.n, 6);
        assert!((t.p_value - 0.03125).abs() < 1e-12);
        assert!(paired_test(&[1.0, 2.0], &[1.0, 2.0]).is_none());
        assert!(paired_test(&[1.0], &[1.0, 2.0]).is_none());
    }
}
