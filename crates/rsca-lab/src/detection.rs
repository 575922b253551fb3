//! `rsca experiment detection`: does the gate notice when the physics change?
//!
//! For every built-in environment and each of its knobs (`rsca_envs::Env::knobs`), one run is
//! three segments of whole episodes: *nominal*, then the knob stepped to a multiplier and held
//! (*shifted*), then *back* at nominal. Each segment lasts until it holds at least
//! [`DetectionOptions::segment_steps`] decisions and its episode in progress has ended, so every
//! episode is played under one physics and its return belongs to one segment. The gate state
//! (α) carries over between episodes, as in a sweep. Every gate variant ([`gate_variants`]:
//! signal × calibration × q × selection, the paper's among them) and the Single Policy play the
//! same episodes (same reset seeds) from the same pre-training.
//!
//! Measured per run ([`RunMetrics`]):
//! - **false alarms**: the Slow-Mode share (the gate's choice) over the nominal segment;
//! - **detection delay**: shifted decisions until the Slow-Mode share of the trailing
//!   [`WINDOW`] decisions first reaches ½ (undefined if it never does in the segment);
//! - **return** per segment (mean episode return);
//! - **recovery**: back decisions until the trailing window's share is below ½ for good (0 if
//!   it never reached ½ in the back segment; undefined if it is still ≥ ½ at the end);
//! - **oracle shift**: at every shifted state s_t and action a_t, the built-in simulator is
//!   stepped from the same internal state at nominal physics too; the change of Δs,
//!   standardised by the ensemble's target stds, rms over dimensions, median over the segment.
//!   Beside it the ensemble's nominal one-step error (`Reference::nominal_error`): a change
//!   below the model's own error is invisible to any one-step signal.
//!
//! A shift **hurts** when the Single Policy (the L-layer alone) loses at least half of the way
//! from its nominal return to the environment's return floor ([`return_floor`]):
//! `(R_nominal − R_shifted) / (R_nominal − floor) ≥ ½`. For CartPole (floor 0) this is "the
//! return halves".
//!
//! The project default for the gate's input is chosen from this experiment by the rule in
//! [`choose_default`], written down before any result was looked at.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;
use rsca_core::Mode;
use rsca_core::agent::StepInput;
use rsca_core::gate::{GateConfig, GateKind, Selection};
use rsca_core::planner::CemConfig;
use rsca_core::uncertainty::{Calibration, Scales, Signal, Trigger};
use serde::{Deserialize, Serialize};

use crate::LabError;
use crate::config::{LabLifecycle, SweepConfig};
use crate::plot;
use crate::pretrain::{self, Pretrained};
use crate::results::{Stat, null_as_nan};
use crate::sweep::{Progress, Shared};

/// Trailing window (decisions) over which the Slow-Mode share decides detection and recovery.
pub const WINDOW: usize = 20;

/// The built-in environments the experiment runs, in order.
pub const ENVS: [&str; 5] = [
    "CartPole-v1",
    "Acrobot-v1",
    "MountainCar-v0",
    "MountainCarContinuous-v0",
    "Pendulum-v1",
];

/// A step change of one knob.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Shift {
    /// environment id
    pub env: String,
    /// the knob (`rsca_envs::Env::knobs`)
    pub knob: String,
    /// its multiplier while shifted
    pub multiplier: f64,
    /// why this shift is in the list
    pub why: String,
}

impl Shift {
    /// `knob×multiplier`, e.g. `gravity×10`.
    pub fn name(&self) -> String {
        format!("{}×{}", self.knob, num(self.multiplier))
    }
}

fn num(x: f64) -> String {
    let s = format!("{x:.4}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// [project] The direction in which each knob makes control harder (from the physics: a
/// weaker actuator, heavier or longer parts, stronger gravity), used for the factor-of-two
/// shifts: `true` if a larger multiplier is harder.
pub fn harder_up(env: &str, knob: &str) -> bool {
    !matches!(
        (env, knob),
        ("CartPole-v1", "force")
            | ("CartPole-v1", "pole_length")
            | ("Acrobot-v1", "torque")
            | ("MountainCar-v0", "force")
            | ("MountainCarContinuous-v0", "power")
            | ("Pendulum-v1", "torque")
    )
}

/// [project] The stress range of each environment (`rsca experiment stress`): the knob and
/// the multiplier at the top of the range, where the distilled L-layer has lost at least half
/// of its return (measured with `rsca experiment stress`'s scan; SPEC §6's ranges where they
/// already do, CartPole's and Pendulum's gravity far beyond them).
pub fn stress_range(env: &str) -> Option<(&'static str, f64)> {
    match env {
        "CartPole-v1" => Some(("gravity", 15.0)),
        "Acrobot-v1" => Some(("links", 2.0)),
        "MountainCar-v0" => Some(("gravity", 3.0)),
        "MountainCarContinuous-v0" => Some(("gravity", 3.0)),
        "Pendulum-v1" => Some(("gravity", 5.0)),
        _ => None,
    }
}

/// The shifts of `env`: every knob by a factor of two in its harder direction; SPEC §6's top
/// level of the difficulty knob; the top of the stress range. `quick`: the stress top only.
pub fn shifts(env: &str, quick: bool) -> Result<Vec<Shift>, LabError> {
    let knobs = rsca_envs::knob_names(env)?;
    let mut v: Vec<Shift> = Vec::new();
    let mut push = |knob: &str, m: f64, why: &str| {
        if !v
            .iter()
            .any(|s| s.knob == knob && (s.multiplier - m).abs() < 1e-9)
        {
            v.push(Shift {
                env: env.to_string(),
                knob: knob.to_string(),
                multiplier: m,
                why: why.to_string(),
            });
        }
    };
    if let Some((k, m)) = stress_range(env) {
        push(k, m, "top of the stress range");
    }
    if quick {
        return Ok(v);
    }
    let first = knobs
        .first()
        .ok_or_else(|| LabError::Invalid(format!("{env} has no knobs")))?;
    let (nominal, max) = rsca_envs::difficulty_range(env)?;
    let nominal_value = first.nominal;
    // SPEC's level is absolute for CartPole (g) and Pendulum (g), a multiplier elsewhere.
    let spec_top = if nominal == 1.0 {
        max
    } else {
        max / nominal_value
    };
    push(first.name, spec_top, "SPEC §6's top difficulty level");
    for k in knobs {
        let m = if harder_up(env, k.name) { 2.0 } else { 0.5 };
        push(k.name, m, "a factor of two, the harder way");
    }
    Ok(v)
}

/// [project] The environment's return floor: the return of an episode that gets the worst
/// reward on every step up to the time limit (CartPole 0; Acrobot −500; MountainCar −200;
/// MountainCarContinuous −0.1·1²·999 ≈ −100; Pendulum −(π² + 0.1·8² + 0.001·2²)·200).
pub fn return_floor(env: &str) -> f64 {
    match env {
        "Acrobot-v1" => -500.0,
        "MountainCar-v0" => -200.0,
        "MountainCarContinuous-v0" => -99.9,
        "Pendulum-v1" => -(std::f64::consts::PI.powi(2) + 0.1 * 64.0 + 0.001 * 4.0) * 200.0,
        _ => 0.0,
    }
}

/// How much of the way from `nominal` to the floor a return `r` has lost (1 = at the floor).
pub fn normalised_loss(env: &str, nominal: f64, r: f64) -> f64 {
    let span = nominal - return_floor(env);
    if span.abs() < 1e-12 {
        f64::NAN
    } else {
        (nominal - r) / span
    }
}

/// One gate configuration of the experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GateVariant {
    /// name in files, e.g. `surprise-nominal-q0.99-threshold`
    pub name: String,
    /// the gate
    pub gate: GateConfig,
}

/// Name of the Single-Policy (L-layer only) variant.
pub const SINGLE_POLICY: &str = "single_policy";

/// The variant name of a gate's input configuration.
pub fn variant_name(g: &GateConfig) -> String {
    let sel = match g.selection {
        Selection::Sample => "sample",
        Selection::Threshold => "threshold",
    };
    if g.signal == Signal::Cusum {
        // Calibrated by its own false-alarm budget: calibration and q do not apply.
        return format!("cusum-{sel}");
    }
    match g.calibration {
        Calibration::None => format!("{}-none-{sel}", g.signal.name()),
        Calibration::Nominal => {
            format!("{}-nominal-q{}-{sel}", g.signal.name(), num(g.quantile))
        }
    }
}

/// The reference quantiles the experiment compares.
pub const QUANTILES: [f64; 4] = [0.9, 0.95, 0.99, 0.999];

/// The Single Policy, then every signal × calibration (none; nominal at each of
/// [`QUANTILES`]) × selection (sample, threshold) on SPEC's β, τ, k; `quick`: q = 0.99 and the
/// default's q only (so that a quick run measures the default too). The CUSUM sets its own
/// threshold (its false-alarm budget), so it comes once per selection. Every gated candidate
/// has `episode_probe` (the Single Policy has no gate to probe).
pub fn gate_variants(quick: bool, episode_probe: bool) -> Vec<GateVariant> {
    let mut v = vec![GateVariant {
        name: SINGLE_POLICY.into(),
        gate: GateConfig {
            kind: GateKind::AlwaysFast,
            ..GateConfig::paper()
        },
    }];
    let default_q = GateConfig::default().quantile;
    let quick_qs: Vec<f64> = std::iter::once(0.99)
        .chain((default_q != 0.99).then_some(default_q))
        .collect();
    let qs: &[f64] = if quick { &quick_qs } else { &QUANTILES };
    for signal in [Signal::Disagreement, Signal::Surprise, Signal::Combined] {
        for selection in [Selection::Sample, Selection::Threshold] {
            let mut cals = vec![(Calibration::None, 0.99)];
            cals.extend(qs.iter().map(|&q| (Calibration::Nominal, q)));
            for (calibration, quantile) in cals {
                let gate = GateConfig {
                    kind: GateKind::Rsca,
                    signal,
                    calibration,
                    quantile,
                    selection,
                    episode_probe,
                    ..GateConfig::paper()
                };
                v.push(GateVariant {
                    name: variant_name(&gate),
                    gate,
                });
            }
        }
    }
    for selection in [Selection::Sample, Selection::Threshold] {
        let gate = GateConfig {
            kind: GateKind::Rsca,
            signal: Signal::Cusum,
            calibration: Calibration::Nominal,
            quantile: default_q,
            selection,
            episode_probe,
            ..GateConfig::paper()
        };
        v.push(GateVariant {
            name: variant_name(&gate),
            gate,
        });
    }
    v
}

/// The experiment's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectionOptions {
    /// seeds (default 3; 1 with `quick`)
    pub seeds: usize,
    /// test-sized: small pre-training, 300-decision segments, episodes of at most 200 steps,
    /// the stress-top shift only, q = 0.99 only
    pub quick: bool,
    /// decisions per segment at least; 1,000 (300 quick)
    pub segment_steps: usize,
    /// environments (default [`ENVS`])
    pub envs: Vec<String>,
    /// [project] how the agents begin: pre-trained, or the daemon's session lifecycle
    pub lifecycle: LabLifecycle,
    /// [project] every gated candidate's `episode_probe` (the project default's, `true`)
    pub episode_probe: bool,
}

impl DetectionOptions {
    /// The defaults, or the quick ones.
    pub fn new(seeds: Option<usize>, quick: bool) -> Self {
        DetectionOptions {
            seeds: seeds.unwrap_or(if quick { 1 } else { 3 }),
            quick,
            segment_steps: if quick { 300 } else { 1000 },
            envs: ENVS.iter().map(|s| s.to_string()).collect(),
            lifecycle: LabLifecycle::Pretrained,
            episode_probe: GateConfig::default().episode_probe,
        }
    }

    /// The pre-training configuration of `env` (the sweep's, or its quick size).
    pub fn sweep_config(&self, env: &str) -> Result<SweepConfig, LabError> {
        let mut c = SweepConfig {
            env: env.to_string(),
            seeds: self.seeds,
            compare_full_ensemble: false,
            lifecycle: self.lifecycle,
            ..SweepConfig::default()
        };
        if self.quick {
            c = c.quick();
            c.seeds = self.seeds;
        }
        Ok(c.resolved()?)
    }
}

/// What one run measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    /// Slow-Mode share over the nominal segment
    pub false_alarm_rate: f64,
    /// Slow-Mode share over the shifted segment
    pub shifted_slow_share: f64,
    /// Slow-Mode share over the back segment
    pub back_slow_share: f64,
    /// shifted decisions until the trailing window's share reached ½
    pub detection_delay: Option<usize>,
    /// back decisions until the trailing window's share stayed below ½
    pub recovery_steps: Option<usize>,
    /// mean episode return per segment
    pub nominal_return: f64,
    /// …
    pub shifted_return: f64,
    /// …
    pub back_return: f64,
    /// decisions per segment
    pub steps: [usize; 3],
    /// median standardised change of Δs at the shifted states (see the module docs)
    pub oracle_shift: f64,
    /// the ensemble's nominal one-step error, same units
    pub nominal_error: f64,
    /// Slow-Mode decisions of the shifted segment set off by each signal: [disagreement, surprise]
    pub shifted_fired: [usize; 2],
}

/// The first seed's per-step trace of a run (for the plots).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DetectionTrace {
    /// α_t
    pub alpha: Vec<f32>,
    /// calibrated disagreement over τ (q = the variant's, or 0.99), x_D/τ
    pub disagreement: Vec<f32>,
    /// calibrated surprise over τ, x_S/τ
    pub surprise: Vec<f32>,
    /// the decisions where the segments start
    pub boundaries: [usize; 2],
}

/// Plays one run (see the module docs).
#[allow(clippy::too_many_arguments)]
pub fn run_one(
    config: &SweepConfig,
    pre: &Pretrained,
    shift: &Shift,
    variant: &GateVariant,
    seed: u64,
    segment_steps: usize,
    keep_trace: bool,
) -> Result<(RunMetrics, Option<DetectionTrace>), LabError> {
    let mut env = pretrain::make_env(config)?;
    let cap = config
        .max_episode_steps
        .unwrap_or(usize::MAX)
        .min(env.max_episode_steps());
    let mut agent_cfg = config.agent.clone();
    agent_cfg.seed = seed;
    agent_cfg.gate = variant.gate.clone();
    let mut agent = pretrain::lab_agent(config, agent_cfg, env.as_ref(), pre)?;
    // The plotted signals are calibrated at the variant's q (0.99 for uncalibrated ones), so
    // every trace reads against the same line x/τ = 1.
    let plot_gate = GateConfig {
        calibration: Calibration::Nominal,
        quantile: if variant.gate.calibration == Calibration::Nominal {
            variant.gate.quantile
        } else {
            0.99
        },
        ..variant.gate.clone()
    };
    // The agent's reference and nominal model: pre-training's, or (daemon lifecycle) the ones
    // its own warm-up fit and calibration window measured.
    let reference = agent.reference_in_force().cloned();
    let plot_scales = Scales::new(&plot_gate, reference.as_ref());
    let tau = variant.gate.tau;
    let nominal_error = reference.as_ref().map_or(f64::NAN, |r| r.nominal_error());
    // The nominal model's units: those of its one-step error beside the oracle.
    let out_std = agent
        .nominal_model()
        .unwrap_or(&pre.nominal)
        .normaliser()
        .out_std
        .clone();
    let o = env.obs_dim();
    let mut obs = vec![0.0f32; o];
    let mut nominal_obs = vec![0.0f32; o];
    let mut nominal_env = env.boxed_clone();
    let mut trace = keep_trace.then(DetectionTrace::default);
    let mut slow: Vec<bool> = Vec::new();
    let mut seg_steps = [0usize; 3];
    let mut seg_returns: [Vec<f64>; 3] = Default::default();
    let mut oracle: Vec<f64> = Vec::new();
    let mut fired = [0usize; 2];
    let mut seg_start = [0usize; 3];
    let mut episode = 0u64;
    let episode_seed = seed.wrapping_mul(100_003).wrapping_add(29);
    for seg in 0..3 {
        let m = if seg == 1 { shift.multiplier } else { 1.0 };
        env.set_knob(&shift.knob, m)?;
        seg_start[seg] = slow.len();
        if let Some(t) = trace.as_mut()
            && seg > 0
        {
            t.boundaries[seg - 1] = slow.len();
        }
        while seg_steps[seg] < segment_steps {
            env.reset(Some(episode_seed.wrapping_add(episode)), &mut obs);
            episode += 1;
            let mut ret = 0.0;
            let mut t = 0usize;
            let mut d = agent.reset(&obs, None)?;
            loop {
                let is_slow = d.proposed == Mode::Slow;
                slow.push(is_slow);
                seg_steps[seg] += 1;
                if seg == 1 && is_slow {
                    match d.trigger {
                        Trigger::Disagreement => fired[0] += 1,
                        Trigger::Surprise | Trigger::Cusum => fired[1] += 1,
                        _ => {}
                    }
                }
                if let Some(tr) = trace.as_mut() {
                    tr.alpha.push(d.alpha as f32);
                    let (xd, _) =
                        plot_scales.gate_input(Signal::Disagreement, d.uncertainty, 0.0, 0.0);
                    let (xs, _) = plot_scales.gate_input(Signal::Surprise, 0.0, d.surprise, 0.0);
                    tr.disagreement.push((xd / tau) as f32);
                    tr.surprise.push((xs / tau) as f32);
                }
                let state = (seg == 1).then(|| env.state());
                let out = env.step(d.action(), &mut obs)?;
                if let Some(state) = state {
                    // The same step at nominal physics from the same internal state.
                    nominal_env.reset(Some(0), &mut nominal_obs);
                    nominal_env.set_state(&state)?;
                    nominal_env.step(d.action(), &mut nominal_obs)?;
                    let ss: f64 = (0..o)
                        .map(|i| ((obs[i] - nominal_obs[i]) / out_std[i]) as f64)
                        .map(|z| z * z)
                        .sum();
                    oracle.push((ss / o as f64).sqrt());
                }
                ret += out.reward;
                t += 1;
                let truncated = out.truncated || t >= cap;
                d = agent.step(&StepInput {
                    obs: &obs,
                    reward: out.reward as f32,
                    terminated: out.terminated,
                    truncated,
                    difficulty: m,
                    client_action: None,
                })?;
                if d.done {
                    break;
                }
            }
            seg_returns[seg].push(ret);
        }
    }
    let played = Played {
        slow,
        segment_starts: seg_start,
        returns: seg_returns,
        shifted_fired: fired,
        oracle,
        nominal_error,
    };
    Ok((played.metrics(), trace))
}

/// [project] The oracle at `shift`: the project planner ([`CemConfig::default`]) on the true
/// simulator, planning every step at the shifted physics with pre-training's L-layer as its
/// prior and tail, for whole episodes until at least `segment_steps` decisions; returns the
/// mean return per episode. The yardstick beside a variant's shifted return.
pub fn oracle_shifted_return(
    config: &SweepConfig,
    pre: &Pretrained,
    shift: &Shift,
    seed: u64,
    segment_steps: usize,
) -> Result<f64, LabError> {
    use crate::protocol::Controller;
    let mut env = pretrain::make_env(config)?;
    let cap = config
        .max_episode_steps
        .unwrap_or(usize::MAX)
        .min(env.max_episode_steps());
    env.set_knob(&shift.knob, shift.multiplier)?;
    let mut oracle = crate::oracle::OracleAgent::new(
        CemConfig::default(),
        config.agent.task,
        env.as_ref(),
        pretrain::as_l_policy(&pre.policy),
        seed,
    )?;
    let mut obs = vec![0.0f32; env.obs_dim()];
    let (mut steps, mut returns) = (0usize, Vec::new());
    let episode_seed = seed.wrapping_mul(100_003).wrapping_add(31);
    while steps < segment_steps {
        env.reset(
            Some(episode_seed.wrapping_add(returns.len() as u64)),
            &mut obs,
        );
        oracle.begin_episode(env.as_ref())?;
        let mut d = oracle.reset(&obs)?;
        let (mut ret, mut t) = (0.0, 0usize);
        loop {
            let out = env.step(d.action(), &mut obs)?;
            ret += out.reward;
            t += 1;
            steps += 1;
            let truncated = out.truncated || t >= cap;
            d = oracle.step(&StepInput {
                obs: &obs,
                reward: out.reward as f32,
                terminated: out.terminated,
                truncated,
                difficulty: shift.multiplier,
                client_action: None,
            })?;
            if d.done {
                break;
            }
        }
        returns.push(ret);
    }
    Ok(returns.iter().sum::<f64>() / returns.len().max(1) as f64)
}

/// What one run recorded, whoever played it (the built-in simulators here, or a Python
/// client through the binding): enough to compute its [`RunMetrics`] by one definition.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Played {
    /// per decision, whether the gate chose Slow Mode
    pub slow: Vec<bool>,
    /// the decision indices where the nominal, shifted and back segments start
    pub segment_starts: [usize; 3],
    /// the returns of each segment's episodes
    pub returns: [Vec<f64>; 3],
    /// Slow-Mode decisions of the shifted segment set off by [disagreement, surprise]
    pub shifted_fired: [usize; 2],
    /// per shifted decision, the standardised change of Δs against nominal physics (may be
    /// empty where no oracle exists)
    pub oracle: Vec<f64>,
    /// the ensemble's nominal one-step error (NaN if unknown)
    pub nominal_error: f64,
}

impl Played {
    /// The run's metrics (see the module docs for each definition).
    pub fn metrics(&self) -> RunMetrics {
        let n = self.slow.len();
        let [a, b, c] = self.segment_starts.map(|x| x.min(n));
        let (b, c) = (b.max(a), c.max(b.max(a)));
        let bounds = [(a, b), (b, c), (c, n)];
        let mut window_on = Vec::with_capacity(n);
        let mut in_window = 0usize;
        for i in 0..n {
            in_window += usize::from(self.slow[i]);
            if i >= WINDOW {
                in_window -= usize::from(self.slow[i - WINDOW]);
            }
            window_on.push(i + 1 >= WINDOW && in_window as f64 >= 0.5 * WINDOW as f64);
        }
        let share = |(lo, hi): (usize, usize)| {
            self.slow[lo..hi].iter().filter(|&&s| s).count() as f64 / (hi - lo).max(1) as f64
        };
        let mean = |v: &[f64]| {
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let detection_delay = window_on[b..c].iter().position(|&on| on).map(|i| i + 1);
        let back = &window_on[c..];
        let recovery_steps = match back.iter().rposition(|&on| on) {
            None => Some(0),
            Some(i) if i + 1 == back.len() => None,
            Some(i) => Some(i + 1),
        };
        let mut oracle = self.oracle.clone();
        oracle.sort_by(f64::total_cmp);
        RunMetrics {
            false_alarm_rate: share(bounds[0]),
            shifted_slow_share: share(bounds[1]),
            back_slow_share: share(bounds[2]),
            detection_delay,
            recovery_steps,
            nominal_return: mean(&self.returns[0]),
            shifted_return: mean(&self.returns[1]),
            back_return: mean(&self.returns[2]),
            steps: [b - a, c - b, n - c],
            oracle_shift: oracle.get(oracle.len() / 2).copied().unwrap_or(f64::NAN),
            nominal_error: self.nominal_error,
            shifted_fired: self.shifted_fired,
        }
    }
}

/// One (shift, variant) row of the summary, over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionRow {
    /// environment id
    pub env: String,
    /// `knob×multiplier`
    pub shift: String,
    /// the knob
    pub knob: String,
    /// the multiplier
    pub multiplier: f64,
    /// gate variant
    pub variant: String,
    /// signal (`null` for the Single Policy)
    pub signal: Option<Signal>,
    /// calibration
    pub calibration: Option<Calibration>,
    /// reference quantile
    pub quantile: Option<f64>,
    /// mode selection
    pub selection: Option<Selection>,
    /// false-alarm rate
    pub false_alarm_rate: Stat,
    /// detection delay per seed (`null`: not detected)
    pub detection_delay: Vec<Option<usize>>,
    /// mean delay over the seeds that detected it
    pub mean_delay: Option<f64>,
    /// seeds that detected it / seeds
    pub detected_fraction: f64,
    /// Slow-Mode share while shifted
    pub shifted_slow_share: Stat,
    /// Slow-Mode share after the world went back
    pub back_slow_share: Stat,
    /// recovery per seed (`null`: still in Slow Mode at the end)
    pub recovery_steps: Vec<Option<usize>>,
    /// return per segment
    pub nominal_return: Stat,
    /// …
    pub shifted_return: Stat,
    /// …
    pub back_return: Stat,
    /// the shifted return as a loss from the Single Policy's nominal return to the floor
    /// (0 = as good as the L-layer at nominal, 1 = the floor)
    pub shifted_loss: Stat,
    /// oracle shift magnitude
    pub oracle_shift: Stat,
    /// the model's nominal error
    pub nominal_error: Stat,
    /// Slow-Mode decisions while shifted set off by [disagreement, surprise], summed over seeds
    pub shifted_fired: [usize; 2],
}

/// One shift's facts, over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShiftRow {
    /// environment id
    pub env: String,
    /// `knob×multiplier`
    pub shift: String,
    /// why it is in the list
    pub why: String,
    /// the Single Policy's loss (see [`normalised_loss`]), mean over seeds
    #[serde(deserialize_with = "null_as_nan")]
    pub single_policy_loss: f64,
    /// it hurts: the loss is at least ½
    pub hurts: bool,
    /// oracle shift magnitude (Single Policy's states), mean over seeds
    #[serde(deserialize_with = "null_as_nan")]
    pub oracle_shift: f64,
    /// the ensemble's nominal one-step error, mean over seeds (NaN, written `null`, where
    /// the player does not know it: the Python runs)
    #[serde(deserialize_with = "null_as_nan")]
    pub nominal_error: f64,
    /// the change exceeds the model's error (visible to a one-step signal at all)
    pub visible: bool,
    /// [project] The oracle (the project planner on the true simulator at the shifted
    /// physics, every step; [`crate::oracle`]): mean return per episode over the shifted
    /// segment's length, mean over seeds. What planning can do at this shift, beside which a
    /// row's shifted return reads; NaN (written `null`) where it was not measured (the Python
    /// runs).
    #[serde(default = "nan", deserialize_with = "null_as_nan")]
    pub oracle_return: f64,
}

fn nan() -> f64 {
    f64::NAN
}

/// The experiment's `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionSummary {
    /// "detection"
    pub experiment: String,
    /// the command that reproduces it
    pub command: String,
    /// seeds
    pub seeds: Vec<u64>,
    /// test-sized run
    pub quick: bool,
    /// decisions per segment at least
    pub segment_steps: usize,
    /// the trailing window of the delay and recovery
    pub window: usize,
    /// every shift
    pub shifts: Vec<ShiftRow>,
    /// every (shift, variant)
    pub rows: Vec<DetectionRow>,
    /// the rule's table and its choice
    pub choice: DefaultChoice,
}

impl DetectionSummary {
    /// The environments of its shifts, in the order they first appear.
    pub fn envs(&self) -> Vec<&str> {
        let mut envs: Vec<&str> = Vec::new();
        for x in &self.shifts {
            if !envs.contains(&x.env.as_str()) {
                envs.push(&x.env);
            }
        }
        envs
    }
}

/// One candidate's line of the rule's table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// variant name
    pub variant: String,
    /// the largest false-alarm rate over environments (each the mean over its shifts' runs)
    #[serde(deserialize_with = "null_as_nan")]
    pub worst_false_alarm: f64,
    /// the environment where it is largest
    pub worst_env: String,
    /// false alarms at most [`MAX_FALSE_ALARM`] everywhere
    pub admissible: bool,
    /// shifts that hurt and were detected on every seed / shifts that hurt
    pub hurting_detected: usize,
    /// …
    pub hurting: usize,
    /// mean detection delay over the shifts that hurt (an undetected seed counts as the
    /// segment's length)
    #[serde(deserialize_with = "null_as_nan")]
    pub mean_delay: f64,
    /// mean loss while shifted over the shifts that hurt (lower is better)
    #[serde(deserialize_with = "null_as_nan")]
    pub mean_shifted_loss: f64,
}

/// The rule's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DefaultChoice {
    /// the rule, in words
    pub rule: String,
    /// every RSCA-gate candidate, in the rule's order (best first)
    pub candidates: Vec<Candidate>,
    /// the chosen variant (`null` if there is none)
    pub chosen: Option<String>,
}

/// The false-alarm bound of the rule.
pub const MAX_FALSE_ALARM: f64 = 0.02;

/// The rule that picks the project default, stated before the results were seen:
pub const RULE: &str = "Among the RSCA-gate variants (signal × calibration × q × selection): \
1. admissible: the false-alarm rate (Slow-Mode share of the nominal segment, mean over an \
environment's runs) is at most 2 % in every built-in environment; \
2. most shifts that hurt (the Single Policy loses at least half of its return) detected on every \
seed; 3. then the smallest mean detection delay over those shifts (an undetected seed counts as \
the whole segment); delays within 10 % of the best are ties; 4. ties go to the smallest mean \
loss of return while shifted, then to the name. If no variant is admissible, the smallest worst \
false-alarm rate decides first.";

/// Applies [`RULE`] to the rows.
pub fn choose_default(rows: &[DetectionRow], shifts: &[ShiftRow], segment: usize) -> DefaultChoice {
    let hurting: Vec<&ShiftRow> = shifts.iter().filter(|s| s.hurts).collect();
    let mut variants: Vec<&str> = Vec::new();
    for r in rows {
        if r.signal.is_some() && !variants.contains(&r.variant.as_str()) {
            variants.push(&r.variant);
        }
    }
    let mut cands: Vec<Candidate> = variants
        .iter()
        .map(|&v| {
            let mine: Vec<&DetectionRow> = rows.iter().filter(|r| r.variant == v).collect();
            let mut envs: Vec<&str> = mine.iter().map(|r| r.env.as_str()).collect();
            envs.dedup();
            let (mut worst, mut worst_env) = (f64::NEG_INFINITY, String::new());
            for e in envs {
                let fa: Vec<f64> = mine
                    .iter()
                    .filter(|r| r.env == e)
                    .map(|r| r.false_alarm_rate.mean)
                    .filter(|x| x.is_finite())
                    .collect();
                let m = fa.iter().sum::<f64>() / fa.len().max(1) as f64;
                if m > worst {
                    (worst, worst_env) = (m, e.to_string());
                }
            }
            let on_hurting: Vec<&&DetectionRow> = mine
                .iter()
                .filter(|r| hurting.iter().any(|h| h.env == r.env && h.shift == r.shift))
                .collect();
            let detected = on_hurting
                .iter()
                .filter(|r| r.detected_fraction >= 1.0)
                .count();
            let delays: Vec<f64> = on_hurting
                .iter()
                .map(|r| {
                    let d: Vec<f64> = r
                        .detection_delay
                        .iter()
                        .map(|d| d.map_or(segment as f64, |x| x as f64))
                        .collect();
                    d.iter().sum::<f64>() / d.len().max(1) as f64
                })
                .collect();
            let loss: Vec<f64> = on_hurting.iter().map(|r| r.shifted_loss.mean).collect();
            let mean = |v: &[f64]| {
                if v.is_empty() {
                    f64::NAN
                } else {
                    v.iter().sum::<f64>() / v.len() as f64
                }
            };
            Candidate {
                variant: v.to_string(),
                worst_false_alarm: worst,
                worst_env,
                admissible: worst <= MAX_FALSE_ALARM,
                hurting_detected: detected,
                hurting: hurting.len(),
                mean_delay: mean(&delays),
                mean_shifted_loss: mean(&loss),
            }
        })
        .collect();
    let best_delay = |c: &[Candidate], adm: bool, det: usize| {
        c.iter()
            .filter(|x| x.admissible == adm && x.hurting_detected == det)
            .map(|x| x.mean_delay)
            .fold(f64::INFINITY, f64::min)
    };
    let any_admissible = cands.iter().any(|c| c.admissible);
    let snapshot = cands.clone();
    cands.sort_by(|a, b| {
        use std::cmp::Ordering;
        let fa = |c: &Candidate| {
            if any_admissible {
                if c.admissible { 0.0 } else { 1.0 }
            } else {
                c.worst_false_alarm
            }
        };
        let tie = |c: &Candidate| {
            let best = best_delay(&snapshot, c.admissible, c.hurting_detected);
            c.mean_delay <= best * 1.1 + 1e-9
        };
        fa(a)
            .total_cmp(&fa(b))
            .then(b.hurting_detected.cmp(&a.hurting_detected))
            .then_with(|| match (tie(a), tie(b)) {
                (true, true) => a.mean_shifted_loss.total_cmp(&b.mean_shifted_loss),
                (true, false) => Ordering::Less,
                (false, true) => Ordering::Greater,
                (false, false) => a.mean_delay.total_cmp(&b.mean_delay),
            })
            .then_with(|| a.variant.cmp(&b.variant))
    });
    DefaultChoice {
        rule: RULE.to_string(),
        chosen: cands.first().map(|c| c.variant.clone()),
        candidates: cands,
    }
}

/// What [`run`] wrote.
#[derive(Debug, Clone)]
pub struct DetectionOutput {
    /// the summary
    pub summary: DetectionSummary,
    /// every file written
    pub files: Vec<PathBuf>,
}

type Job<'a> = (usize, &'a Shift, &'a GateVariant, u64, Arc<Pretrained>);

/// Runs the experiment into `out/detection/`.
pub fn run(
    opts: &DetectionOptions,
    out: &Path,
    shared: &Shared,
    progress: &dyn Progress,
) -> Result<DetectionOutput, LabError> {
    let dir = out.join("detection");
    fs::create_dir_all(&dir).map_err(|e| LabError::io(&dir, e))?;
    let variants = gate_variants(opts.quick, opts.episode_probe);
    let mut configs = Vec::new();
    let mut all_shifts = Vec::new();
    for e in &opts.envs {
        let c = opts.sweep_config(e)?;
        all_shifts.extend(
            shifts(&c.env, opts.quick)?
                .into_iter()
                .map(|s| (configs.len(), s)),
        );
        configs.push(c);
    }
    let seeds: Vec<u64> = (0..opts.seeds as u64).collect();
    let pre_jobs: Vec<(usize, u64)> = (0..configs.len())
        .flat_map(|i| seeds.iter().map(move |&s| (i, s)))
        .collect();
    let runs = all_shifts.len() * variants.len() * seeds.len();
    progress.start((pre_jobs.len() * 20 + runs) as u64);
    let pre: Vec<Arc<Pretrained>> = pre_jobs
        .par_iter()
        .map(|&(i, s)| {
            let p = shared.pretrained(&configs[i], s);
            progress.advance(20, &format!("pre-trained {} seed {s}", configs[i].env));
            p
        })
        .collect::<Result<_, _>>()?;
    let pre_of = |i: usize, s: u64| Arc::clone(&pre[i * seeds.len() + s as usize]);
    let mut jobs: Vec<Job> = Vec::new();
    for (ci, shift) in &all_shifts {
        for v in &variants {
            for &s in &seeds {
                jobs.push((*ci, shift, v, s, pre_of(*ci, s)));
            }
        }
    }
    // Uncalibrated surprise plans on almost every step: start the long runs first.
    jobs.sort_by_key(|j| {
        !(j.2.gate.calibration == Calibration::None && j.2.gate.signal != Signal::Disagreement)
    });
    let results: Vec<(RunMetrics, Option<DetectionTrace>)> = jobs
        .par_iter()
        .map(|(ci, shift, v, s, p)| {
            let r = run_one(&configs[*ci], p, shift, v, *s, opts.segment_steps, *s == 0);
            progress.advance(1, &format!("{} {} {}", shift.env, shift.name(), v.name));
            r
        })
        .collect::<Result<_, _>>()?;
    // The oracle once per (shift, seed): what planning with a perfect model does there.
    let oracle_jobs: Vec<(usize, &Shift, u64)> = all_shifts
        .iter()
        .flat_map(|(ci, shift)| seeds.iter().map(move |&s| (*ci, shift, s)))
        .collect();
    let oracle: Vec<f64> = oracle_jobs
        .par_iter()
        .map(|&(ci, shift, s)| {
            oracle_shifted_return(&configs[ci], &pre_of(ci, s), shift, s, opts.segment_steps)
        })
        .collect::<Result<_, _>>()?;
    let runs: Vec<RunResult> = jobs
        .iter()
        .zip(&results)
        .map(|(j, r)| RunResult {
            shift: j.1.clone(),
            variant: j.2.clone(),
            seed: j.3,
            metrics: r.0.clone(),
        })
        .collect();
    let shift_list: Vec<Shift> = all_shifts.iter().map(|(_, s)| s.clone()).collect();
    let (mut shift_rows, rows) = summarise(&shift_list, &variants, &runs);
    for (row, shift) in shift_rows.iter_mut().zip(&shift_list) {
        let of: Vec<f64> = oracle_jobs
            .iter()
            .zip(&oracle)
            .filter(|((_, s, _), _)| *s == shift)
            .map(|(_, r)| *r)
            .collect();
        row.oracle_return = of.iter().sum::<f64>() / of.len().max(1) as f64;
    }
    let choice = choose_default(&rows, &shift_rows, opts.segment_steps);
    let mut command = format!("rsca experiment detection --seeds {}", opts.seeds);
    if opts.quick {
        command.push_str(" --quick");
    }
    if opts.lifecycle == LabLifecycle::Daemon {
        command.push_str(" --lifecycle daemon");
    }
    if opts.envs.iter().map(String::as_str).ne(ENVS) {
        command.push_str(&format!(" --envs {}", opts.envs.join(",")));
    }
    if opts.episode_probe != GateConfig::default().episode_probe {
        command.push_str(&format!(" --episode-probe {}", opts.episode_probe));
    }
    let summary = DetectionSummary {
        experiment: "detection".into(),
        command,
        seeds,
        quick: opts.quick,
        segment_steps: opts.segment_steps,
        window: WINDOW,
        shifts: shift_rows,
        rows,
        choice,
    };
    let mut files = Vec::new();
    let json =
        serde_json::to_string_pretty(&summary).map_err(|e| LabError::Invalid(e.to_string()))?;
    files.push(put(&dir.join("summary.json"), &(json + "\n"))?);
    files.push(put(&dir.join("summary.csv"), &csv(&summary)?)?);
    files.extend(plots(&dir, &summary, &jobs, &results)?);
    Ok(DetectionOutput { summary, files })
}

/// One run's identity and metrics (see [`summarise`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// the shift it played
    pub shift: Shift,
    /// the gate
    pub variant: GateVariant,
    /// the seed
    pub seed: u64,
    /// what it measured
    pub metrics: RunMetrics,
}

/// The summary's shift and (shift, variant) rows from every run: the Single Policy's runs of
/// a shift decide whether it hurts, and every row's shifted loss is taken against the Single
/// Policy's nominal return (the same definitions for the built-in and the Python runs).
pub fn summarise(
    shifts: &[Shift],
    variants: &[GateVariant],
    runs: &[RunResult],
) -> (Vec<ShiftRow>, Vec<DetectionRow>) {
    let find = |shift: &Shift, v: &str| -> Vec<&RunMetrics> {
        runs.iter()
            .filter(|r| &r.shift == shift && r.variant.name == v)
            .map(|r| &r.metrics)
            .collect()
    };
    let mut rows = Vec::new();
    let mut shift_rows = Vec::new();
    for shift in shifts {
        let single = find(shift, SINGLE_POLICY);
        let sp_nominal: Vec<f64> = single.iter().map(|r| r.nominal_return).collect();
        let sp_nom = sp_nominal.iter().sum::<f64>() / sp_nominal.len().max(1) as f64;
        let sp_loss = single
            .iter()
            .map(|r| normalised_loss(&shift.env, r.nominal_return, r.shifted_return))
            .sum::<f64>()
            / single.len().max(1) as f64;
        let mean_of = |f: &dyn Fn(&RunMetrics) -> f64| {
            single.iter().map(|r| f(r)).sum::<f64>() / single.len().max(1) as f64
        };
        let (oracle, err) = (mean_of(&|m| m.oracle_shift), mean_of(&|m| m.nominal_error));
        shift_rows.push(ShiftRow {
            env: shift.env.clone(),
            shift: shift.name(),
            why: shift.why.clone(),
            single_policy_loss: sp_loss,
            hurts: sp_loss >= 0.5,
            oracle_shift: oracle,
            nominal_error: err,
            visible: oracle > err,
            oracle_return: f64::NAN,
        });
        for v in variants {
            let rs = find(shift, &v.name);
            let stat = |f: &dyn Fn(&RunMetrics) -> f64| Stat::of(rs.iter().map(|r| f(r)).collect());
            let delays: Vec<Option<usize>> = rs.iter().map(|r| r.detection_delay).collect();
            let found: Vec<f64> = delays.iter().flatten().map(|&d| d as f64).collect();
            let rsca = v.gate.kind == GateKind::Rsca;
            let mut fired = [0usize; 2];
            for r in &rs {
                fired[0] += r.shifted_fired[0];
                fired[1] += r.shifted_fired[1];
            }
            rows.push(DetectionRow {
                env: shift.env.clone(),
                shift: shift.name(),
                knob: shift.knob.clone(),
                multiplier: shift.multiplier,
                variant: v.name.clone(),
                signal: rsca.then_some(v.gate.signal),
                calibration: rsca.then_some(v.gate.calibration),
                quantile: (rsca && v.gate.calibration == Calibration::Nominal)
                    .then_some(v.gate.quantile),
                selection: rsca.then_some(v.gate.selection),
                false_alarm_rate: stat(&|m| m.false_alarm_rate),
                mean_delay: (!found.is_empty())
                    .then(|| found.iter().sum::<f64>() / found.len() as f64),
                detected_fraction: found.len() as f64 / delays.len().max(1) as f64,
                detection_delay: delays,
                shifted_slow_share: stat(&|m| m.shifted_slow_share),
                back_slow_share: stat(&|m| m.back_slow_share),
                recovery_steps: rs.iter().map(|r| r.recovery_steps).collect(),
                nominal_return: stat(&|m| m.nominal_return),
                shifted_return: stat(&|m| m.shifted_return),
                back_return: stat(&|m| m.back_return),
                shifted_loss: stat(&|m| normalised_loss(&shift.env, sp_nom, m.shifted_return)),
                oracle_shift: stat(&|m| m.oracle_shift),
                nominal_error: stat(&|m| m.nominal_error),
                shifted_fired: fired,
            });
        }
    }
    (shift_rows, rows)
}

fn put(p: &Path, text: &str) -> Result<PathBuf, LabError> {
    fs::write(p, text).map_err(|e| LabError::io(p, e))?;
    Ok(p.to_path_buf())
}

/// `summary.csv`: one row per (shift, variant).
pub fn csv(s: &DetectionSummary) -> Result<String, LabError> {
    #[derive(Serialize)]
    struct Row<'a> {
        env: &'a str,
        shift: &'a str,
        variant: &'a str,
        hurts: bool,
        false_alarm_rate: f64,
        detected_fraction: f64,
        mean_delay: Option<f64>,
        shifted_slow_share: f64,
        nominal_return: f64,
        shifted_return: f64,
        back_return: f64,
        shifted_loss: f64,
        recovery_steps_seed0: Option<usize>,
        oracle_shift: f64,
        nominal_error: f64,
        oracle_return: f64,
        fired_disagreement: usize,
        fired_surprise: usize,
    }
    let mut w = ::csv::Writer::from_writer(Vec::new());
    for r in &s.rows {
        let shift = s
            .shifts
            .iter()
            .find(|x| x.env == r.env && x.shift == r.shift);
        let hurts = shift.is_some_and(|x| x.hurts);
        w.serialize(Row {
            env: &r.env,
            shift: &r.shift,
            variant: &r.variant,
            hurts,
            false_alarm_rate: r.false_alarm_rate.mean,
            detected_fraction: r.detected_fraction,
            mean_delay: r.mean_delay,
            shifted_slow_share: r.shifted_slow_share.mean,
            nominal_return: r.nominal_return.mean,
            shifted_return: r.shifted_return.mean,
            back_return: r.back_return.mean,
            shifted_loss: r.shifted_loss.mean,
            recovery_steps_seed0: r.recovery_steps.first().copied().flatten(),
            oracle_shift: r.oracle_shift.mean,
            nominal_error: r.nominal_error.mean,
            oracle_return: shift.map_or(f64::NAN, |x| x.oracle_return),
            fired_disagreement: r.shifted_fired[0],
            fired_surprise: r.shifted_fired[1],
        })
        .map_err(|e| LabError::Invalid(e.to_string()))?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| LabError::Invalid(e.to_string()))?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

/// Per environment, one PNG: the first seed's run of the shift that hurt the Single Policy
/// most: α of the paper's gate and of the chosen default, and the two calibrated signals over
/// τ (clipped at 3), with the shift and the return marked.
fn plots(
    dir: &Path,
    s: &DetectionSummary,
    jobs: &[Job],
    results: &[(RunMetrics, Option<DetectionTrace>)],
) -> Result<Vec<PathBuf>, LabError> {
    let paper = variant_name(&GateConfig::paper());
    let chosen = s.choice.chosen.clone().unwrap_or_else(|| paper.clone());
    let mut files = Vec::new();
    for env in ENVS {
        let Some(worst) = s
            .shifts
            .iter()
            .filter(|x| x.env == env)
            .max_by(|a, b| a.single_policy_loss.total_cmp(&b.single_policy_loss))
        else {
            continue;
        };
        let trace_of = |v: &str| {
            jobs.iter()
                .zip(results)
                .find(|(j, _)| j.1.env == env && j.1.name() == worst.shift && j.2.name == v)
                .and_then(|(_, r)| r.1.clone())
        };
        let (Some(tp), Some(tc)) = (trace_of(&paper), trace_of(&chosen)) else {
            continue;
        };
        let clip = |v: &[f32]| v.iter().map(|&x| (x as f64).min(3.0)).collect::<Vec<f64>>();
        let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
        let series = vec![
            (format!("α, paper ({paper})"), f64s(&tp.alpha)),
            (format!("α, default ({chosen})"), f64s(&tc.alpha)),
            ("surprise x_S/τ (≤ 3)".to_string(), clip(&tc.surprise)),
            (
                "disagreement x_D/τ (≤ 3)".to_string(),
                clip(&tc.disagreement),
            ),
        ];
        let markers: Vec<f64> = tc.boundaries.iter().map(|&b| b as f64).collect();
        let path = dir.join(format!("{}.png", short(env)));
        plot::trace_png_with_markers(
            &path,
            &format!("{env}: {} (nominal | shifted | back), seed 0", worst.shift),
            "decision",
            "α and calibrated signal / τ",
            &series,
            &[
                ("signal at τ (x/τ = 1)".to_string(), 1.0),
                ("α = 0.5".to_string(), 0.5),
            ],
            &markers,
        )?;
        files.push(path);
    }
    Ok(files)
}

fn short(env: &str) -> String {
    env.split('-').next().unwrap_or(env).to_lowercase()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn played(slow: &[bool], starts: [usize; 3]) -> Played {
        Played {
            slow: slow.to_vec(),
            segment_starts: starts,
            returns: [vec![10.0, 20.0], vec![4.0], vec![]],
            shifted_fired: [1, 2],
            oracle: vec![0.3, 0.1, 0.2],
            nominal_error: 0.05,
        }
    }

    #[test]
    fn metrics_by_hand() {
        // 40 nominal decisions with 2 false alarms; shifted: 30 fast then 30 slow; back: 12
        // slow then 28 fast.
        let mut slow = vec![false; 40];
        slow[5] = true;
        slow[30] = true;
        slow.extend(std::iter::repeat_n(false, 30));
        slow.extend(std::iter::repeat_n(true, 30));
        slow.extend(std::iter::repeat_n(true, 12));
        slow.extend(std::iter::repeat_n(false, 28));
        let m = played(&slow, [0, 40, 100]).metrics();
        assert_eq!(m.steps, [40, 60, 40]);
        assert_eq!(m.false_alarm_rate, 2.0 / 40.0);
        assert_eq!(m.shifted_slow_share, 0.5);
        assert_eq!(m.back_slow_share, 12.0 / 40.0);
        // The trailing 20 reach 10 slow at the 10th slow decision: shifted decision 40.
        assert_eq!(m.detection_delay, Some(40));
        // Back: decision j is "on" while its trailing 20 hold ≥ 10 slow; recovery is the
        // last such j + 1, counted here directly.
        let on = |j: usize| {
            let i = 100 + j;
            slow[i + 1 - 20..=i].iter().filter(|&&s| s).count() >= 10
        };
        let last = (0..40).filter(|&j| on(j)).max().unwrap();
        assert_eq!(m.recovery_steps, Some(last + 1));
        assert_eq!(m.nominal_return, 15.0);
        assert!(
            m.back_return.is_nan(),
            "a segment without episodes has no return"
        );
        assert_eq!(m.oracle_shift, 0.2, "the median");
        // Never on while shifted: no delay; still on at the end: not recovered.
        let mut slow = vec![false; 60];
        slow.extend(std::iter::repeat_n(true, 30));
        let m = played(&slow, [0, 30, 60]).metrics();
        assert_eq!(m.detection_delay, None);
        assert_eq!(m.recovery_steps, None);
        // Never on after the switch back: recovered at once.
        let m = played(&[false; 90], [0, 30, 60]).metrics();
        assert_eq!(m.recovery_steps, Some(0));
    }

    #[test]
    fn normalised_loss_against_the_floor() {
        assert_eq!(normalised_loss("CartPole-v1", 500.0, 250.0), 0.5);
        // Acrobot: nominal −100, floor −500: −300 lost half the way.
        assert_eq!(normalised_loss("Acrobot-v1", -100.0, -300.0), 0.5);
        assert_eq!(normalised_loss("MountainCar-v0", -120.0, -200.0), 1.0);
        assert!(normalised_loss("Acrobot-v1", -500.0, -500.0).is_nan());
    }

    #[test]
    fn every_env_has_its_shifts_and_variant_names_are_unique() {
        for env in ENVS {
            let s = shifts(env, false).unwrap();
            let knobs = rsca_envs::knob_names(env).unwrap();
            assert!(
                knobs.iter().all(|k| s.iter().any(|x| x.knob == k.name)),
                "{env}"
            );
            let (k, m) = stress_range(env).unwrap();
            assert!(s.iter().any(|x| x.knob == k && x.multiplier == m));
            assert_eq!(shifts(env, true).unwrap().len(), 1);
        }
        let cart = shifts("CartPole-v1", false).unwrap();
        assert!(
            cart.iter()
                .any(|x| x.knob == "gravity" && (x.multiplier - 15.0 / 9.8).abs() < 1e-9)
        );
        assert!(
            cart.iter()
                .any(|x| x.knob == "force" && x.multiplier == 0.5)
        );
        let v = gate_variants(false, true);
        let mut names: Vec<&str> = v.iter().map(|x| x.name.as_str()).collect();
        // The Single Policy, 3 signals × 2 selections × (none + 4 quantiles), the CUSUM × 2.
        assert_eq!(names.len(), 1 + 3 * 2 * 5 + 2);
        names.sort();
        names.dedup();
        assert_eq!(names.len(), 33);
        assert!(names.contains(&"cusum-threshold") && names.contains(&"cusum-sample"));
        assert!(names.contains(&variant_name(&GateConfig::paper()).as_str()));
    }

    fn row(
        env: &str,
        shift: &str,
        variant: &str,
        fa: f64,
        delays: &[Option<usize>],
    ) -> DetectionRow {
        let found: Vec<f64> = delays.iter().flatten().map(|&d| d as f64).collect();
        DetectionRow {
            env: env.into(),
            shift: shift.into(),
            knob: "k".into(),
            multiplier: 2.0,
            variant: variant.into(),
            signal: Some(Signal::Surprise),
            calibration: Some(Calibration::Nominal),
            quantile: Some(0.99),
            selection: Some(Selection::Threshold),
            false_alarm_rate: Stat::of(vec![fa]),
            mean_delay: (!found.is_empty()).then(|| found.iter().sum::<f64>() / found.len() as f64),
            detected_fraction: found.len() as f64 / delays.len() as f64,
            detection_delay: delays.to_vec(),
            shifted_slow_share: Stat::of(vec![0.5]),
            back_slow_share: Stat::of(vec![0.1]),
            recovery_steps: vec![Some(0)],
            nominal_return: Stat::of(vec![1.0]),
            shifted_return: Stat::of(vec![1.0]),
            back_return: Stat::of(vec![1.0]),
            shifted_loss: Stat::of(vec![0.5]),
            oracle_shift: Stat::of(vec![0.1]),
            nominal_error: Stat::of(vec![0.01]),
            shifted_fired: [0, 0],
        }
    }

    fn shift_row(env: &str, shift: &str, hurts: bool) -> ShiftRow {
        ShiftRow {
            env: env.into(),
            shift: shift.into(),
            why: String::new(),
            single_policy_loss: if hurts { 0.8 } else { 0.1 },
            hurts,
            oracle_shift: 0.1,
            nominal_error: 0.01,
            visible: true,
            oracle_return: f64::NAN,
        }
    }

    #[test]
    fn a_summary_with_unknown_values_reads_back() {
        // The Python runs do not know the model's nominal error: NaN, written as `null`.
        let mut sr = shift_row("Hopper-v5", "gravity×5", true);
        sr.nominal_error = f64::NAN;
        let rows = vec![row("Hopper-v5", "gravity×5", "v", 0.0, &[None])];
        let mut choice = choose_default(&rows, std::slice::from_ref(&sr), 1000);
        choice.candidates[0].mean_shifted_loss = f64::NAN;
        let s = DetectionSummary {
            experiment: "detection".into(),
            command: "c".into(),
            seeds: vec![0],
            quick: true,
            segment_steps: 1000,
            window: WINDOW,
            shifts: vec![sr],
            rows,
            choice,
        };
        let text = serde_json::to_string(&s).unwrap();
        assert!(text.contains("\"nominal_error\":null"), "{text}");
        let back: DetectionSummary = serde_json::from_str(&text).unwrap();
        assert!(back.shifts[0].nominal_error.is_nan());
        assert!(back.choice.candidates[0].mean_shifted_loss.is_nan());
        assert_eq!(
            serde_json::to_string(&back).unwrap(),
            text,
            "written as read"
        );
    }

    #[test]
    fn the_rule_orders_false_alarms_then_detections_then_delay() {
        let shifts = vec![
            shift_row("A", "x", true),
            shift_row("B", "y", true),
            shift_row("B", "z", false),
        ];
        let rows = vec![
            // fast but noisy: inadmissible
            row("A", "x", "noisy", 0.05, &[Some(2)]),
            row("B", "y", "noisy", 0.0, &[Some(2)]),
            row("B", "z", "noisy", 0.0, &[Some(2)]),
            // quiet, detects both
            row("A", "x", "good", 0.01, &[Some(30)]),
            row("B", "y", "good", 0.0, &[Some(40)]),
            row("B", "z", "good", 0.0, &[None]),
            // quiet, detects one only
            row("A", "x", "blind", 0.0, &[Some(5)]),
            row("B", "y", "blind", 0.0, &[None]),
            row("B", "z", "blind", 0.0, &[None]),
        ];
        let c = choose_default(&rows, &shifts, 1000);
        assert_eq!(c.chosen.as_deref(), Some("good"));
        let order: Vec<&str> = c.candidates.iter().map(|x| x.variant.as_str()).collect();
        assert_eq!(order, ["good", "blind", "noisy"]);
        let good = &c.candidates[0];
        assert_eq!((good.hurting_detected, good.hurting), (2, 2));
        assert_eq!(good.mean_delay, 35.0);
        assert_eq!(good.worst_env, "A");
        // An undetected seed counts as the whole segment.
        assert_eq!(c.candidates[1].mean_delay, (5.0 + 1000.0) / 2.0);
        // Nobody admissible: the smallest worst false-alarm rate decides first.
        let rows: Vec<DetectionRow> = rows
            .into_iter()
            .map(|mut r| {
                r.false_alarm_rate = Stat::of(vec![r.false_alarm_rate.mean + 0.1]);
                r
            })
            .collect();
        let c = choose_default(&rows, &shifts, 1000);
        assert!(c.candidates.iter().all(|x| !x.admissible));
        assert_eq!(c.chosen.as_deref(), Some("blind"));
    }
}
