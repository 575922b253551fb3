//! The gate's input: what the agent does not know, as one number per step.
//!
//! Two signals come out of one batched forward pass of every ensemble member (see
//! [`Ensemble::signals`](crate::ensemble::Ensemble::signals)): the `M` candidate rows at s_t
//! and one more row at the transition that just happened, (s_{t−1}, a_{t−1}).
//!
//! ```text
//! disagreement   D_t = (1/M) Σ_i ‖Var_k f_k(s_t, a_i)‖₂                      (Eq. 6, §3.3)
//! one-step       s_t = sqrt( (1/o) Σ_d r_d² / (v_d + e_d) )                 [project]
//!                r_d = y_d − ȳ_d,   y = (Δs_obs − μ_Δ)/σ_Δ,   ȳ_d = (1/K) Σ_k f̄_k,d(s_{t−1}, a_{t−1})
//!                f̄ = the nominal model: the ensemble as its reference measured it, or a
//!                    model of nominal physics fitted apart from it (frozen either way)
//!                v_d = (1/K) Σ_k (f_k,d − ȳ_d)²,   e_d = median_nominal(r_d²) / 0.4549
//! surprise       S_t = median(s_{t−W+1}, …, s_t),   W = SURPRISE_WINDOW = 15      [project]
//! gate input     x_t = c_D·D_t | c_S·S_t | max(c_D·D_t, c_S·S_t)       (disagreement | surprise | combined)
//! calibration    c = τ / Q_q(signal on held-out nominal transitions)  (nominal),  c = 1  (none)
//! ```
//!
//! **Why surprise.** Eq. 6 measures how much the members disagree. A change of gravity or mass
//! changes the transition at the *same* states, where the members were trained and agree, so
//! they are all wrong together and D does not move (measured: U falls as CartPole's g rises).
//! Surprise asks instead how badly the ensemble predicted what just happened.
//!
//! **Why this normalisation.** `S²` is the normalised innovation squared of a filter: each
//! dimension's residual is divided by the variance the ensemble itself would expect of it, the
//! members' spread `v_d` (epistemic: in a state the members disagree about, a large residual is
//! no news) plus the residual variance `e_d` that the fitted ensemble still makes at nominal
//! physics on held-out nominal transitions (the model's own error: a simulator's transition is
//! deterministic, so this is what a deterministic model cannot fit). `e_d` is robust: the
//! variance of a Gaussian with the residuals' median square (median χ²₁ = 0.4549), because a
//! model's nominal residuals are heavy-tailed — rare events (MountainCar's wall, velocity
//! clipping, contacts, terminations) are mispredicted by orders of magnitude, and a mean would
//! let them set the scale of every ordinary step (measured: MountainCar's Δv mean square 15,
//! its median square 0.012). The tail is the calibration's business. Residuals are taken in the
//! standardised Δs units the ensemble is trained in, per dimension, so no dimension dominates by
//! its units; the mean over dimensions makes the typical `S ≈ 1` at nominal in every
//! environment. `e_d` is
//! floored at [`RESIDUAL_VAR_FLOOR`] (a residual std of 10⁻³ standardised units, well above f32
//! rounding of Δs) so that a dimension the model fits exactly (CartPole's Δx = τ·ẋ) cannot turn
//! float noise into alarms. An ensemble without a [`Reference`] (never fitted) uses `e_d = 1`,
//! i.e. residuals relative to the data's own spread.
//!
//! **Why against a frozen nominal model.** The ensemble keeps learning online, and on a changed
//! world it catches up within a few hundred steps: a residual against the learning ensemble
//! fades while the physics are still changed (measured: Acrobot with links ×2, the surprise
//! rose to half of τ and sank back while the L-layer kept failing) and rises when they change
//! back. The agent keeps the ensemble as it was when the reference was measured
//! ([`RscaAgent::nominal_model`](crate::agent::RscaAgent::nominal_model)) and measures S
//! against that: its nominal distribution is exactly the reference's, and it stays up for as
//! long as the world differs from the one the L-layer was calibrated for. D and the planner
//! use the learning ensemble. The nominal model must know the nominal world where the L-layer
//! goes, or its own misfit there sets the reference's tail: a host whose ensemble was fitted on
//! other data gives the agent one fitted on the L-layer's transitions too
//! ([`RscaAgent::set_nominal_model`](crate::agent::RscaAgent::set_nominal_model); the lab's
//! pre-training does, measured: MountainCar's q0.999 of S fell from 13.4 to 0.88).
//!
//! **Why a window, and its median.** A change of the physics persists; a mispredicted transition
//! of nominal physics (a wall, a contact, a clipped velocity) does not. One-step surprise is
//! heavy-tailed at nominal, so its high quantiles, where a calibrated τ sits, are set by those
//! rare events, and a shift that doubles the typical residual stays far below them (measured:
//! MountainCar force ×0.5, s_t/τ ≈ 0.01 at q = 0.999 while the car fails). The median of the
//! last W one-step surprises ignores up to ⌊W/2⌋ such events and moves once more than half of
//! the recent transitions are mispredicted, i.e. after about W/2 steps of a real change. W = 15
//! keeps that delay under the 20-step window by which `rsca experiment detection` scores a
//! detection, and is odd so that a full window's median is one sample. The window spans
//! episode boundaries (the physics do not reset with the episode); the reference measures S
//! the same way on its ordered held-out transitions (full windows only).
//!
//! **Why calibration.** τ is absolute in the paper, and U's scale differs by orders of
//! magnitude between environments. With `calibration = "nominal"`, when pre-training (or a
//! daemon session's warm-up fit) ends, each signal's distribution on the validation split fixes
//! its reference quantile Q_q (q = 0.99 by default) and the signal is scaled so that the gate
//! input equals τ there: at nominal difficulty the input stays below τ on a fraction q of the
//! held-out transitions, whatever the environment's units. The sigmoid of Eq. 2 is soft, so with
//! `sample` selection Slow Mode is still drawn with probability α below τ; the false-alarm rate
//! is measured by `rsca experiment detection`, not assumed from q.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::detector::{CusumConfig, CusumReference};
use crate::ensemble::{Ensemble, EnsembleError, EnsembleScratch};
use crate::gate::GateConfig;
use crate::policy::{LPolicy, PolicyScratch};
use crate::replay::Replay;
use crate::spec::ActionSpace;

/// Which signal the gate reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Signal {
    /// Eq. 6: the members' disagreement over candidate actions (the paper's signal).
    Disagreement,
    /// [project] the standardised residual of the transitions that just happened: the median
    /// of the last [`SURPRISE_WINDOW`] one-step values.
    Surprise,
    /// [project] both, each calibrated; the gate input is the larger, so either one fires it.
    Combined,
    /// [project] a one-sided CUSUM on the log of the one-step surprise
    /// ([`detector`](crate::detector)): the gate input is τ·G_t/h, τ at the threshold its
    /// false-alarm budget sets.
    Cusum,
}

impl Signal {
    /// Every signal, in declaration order (which is also the variant index a binary encoding
    /// such as the session spec's postcard carries).
    pub const ALL: [Signal; 4] = [
        Signal::Disagreement,
        Signal::Surprise,
        Signal::Combined,
        Signal::Cusum,
    ];

    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Signal::Disagreement => "disagreement",
            Signal::Surprise => "surprise",
            Signal::Combined => "combined",
            Signal::Cusum => "cusum",
        }
    }

    /// The signal called `name`, if any.
    pub fn from_name(name: &str) -> Option<Signal> {
        Signal::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// How a signal is scaled before the gate compares it with τ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Calibration {
    /// The signal as it is: the paper's absolute τ.
    None,
    /// [project] Scaled so that the reference quantile on held-out nominal transitions sits at τ.
    Nominal,
}

impl Calibration {
    /// Every calibration, in declaration order (the variant index of binary encodings).
    pub const ALL: [Calibration; 2] = [Calibration::None, Calibration::Nominal];

    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Calibration::None => "none",
            Calibration::Nominal => "nominal",
        }
    }

    /// The calibration called `name`, if any.
    pub fn from_name(name: &str) -> Option<Calibration> {
        Calibration::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// Which signal set the gate input of a step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    /// No signal was measured (warm-up, or a baseline gate that ignores it).
    #[default]
    None,
    /// D_t (for `combined`: the calibrated D was the larger).
    Disagreement,
    /// S_t (for `combined`: the calibrated S was the larger).
    Surprise,
    /// The L-layer's entropy (the entropy-gating baseline).
    Entropy,
    /// The CUSUM on the one-step surprise (`signal = "cusum"`).
    Cusum,
}

impl Trigger {
    /// A small code for telemetry records: 0 none, 1 disagreement, 2 surprise, 3 entropy,
    /// 4 cusum.
    pub fn code(self) -> u8 {
        match self {
            Trigger::None => 0,
            Trigger::Disagreement => 1,
            Trigger::Surprise => 2,
            Trigger::Entropy => 3,
            Trigger::Cusum => 4,
        }
    }

    /// The trigger of [`Trigger::code`]; unknown codes are `None`.
    pub fn from_code(code: u8) -> Trigger {
        match code {
            1 => Trigger::Disagreement,
            2 => Trigger::Surprise,
            3 => Trigger::Entropy,
            4 => Trigger::Cusum,
            _ => Trigger::None,
        }
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Trigger::None => "none",
            Trigger::Disagreement => "disagreement",
            Trigger::Surprise => "surprise",
            Trigger::Entropy => "entropy",
            Trigger::Cusum => "cusum",
        }
    }
}

/// Floor of the nominal residual variance `e_d` (standardised units²; a residual std of 1e-3).
pub const RESIDUAL_VAR_FLOOR: f32 = 1e-6;

/// The median of χ² with one degree of freedom: `e_d = median(r_d²) / CHI2_1_MEDIAN` is the
/// variance of a Gaussian residual with that median.
pub const CHI2_1_MEDIAN: f64 = 0.454_936_423_119_572_8;

/// Floor of a reference quantile, so that a signal that was exactly 0 on every nominal
/// transition (identical members) gives a finite scale. The smallest normal f64: raw-space U
/// of an environment in tiny units is legitimately below any "small" constant (10⁻¹³ at
/// units of 10⁻³).
pub const QUANTILE_FLOOR: f64 = f64::MIN_POSITIVE;

/// Eq. 6 averaged over candidates (§3.3): `preds` holds `k` blocks of `rows` rows of `n_out`
/// standardised outputs (member-major); rows `0..m` are the candidates. The first `o` outputs
/// are Δs. `raw_var` (the squared target stds) turns standardised variances into raw ones.
/// Var_k is the population variance (÷K).
pub fn disagreement(
    preds: &[f32],
    k: usize,
    rows: usize,
    m: usize,
    n_out: usize,
    o: usize,
    raw_var: Option<&[f32]>,
) -> f64 {
    let mut total = 0.0f64;
    for i in 0..m {
        let mut sq = 0.0f64;
        for d in 0..o {
            let at = |kk: usize| preds[(kk * rows + i) * n_out + d] as f64;
            let mean = (0..k).map(at).sum::<f64>() / k as f64;
            let mut var = (0..k).map(|kk| (at(kk) - mean).powi(2)).sum::<f64>() / k as f64;
            if let Some(s2) = raw_var {
                var *= s2[d] as f64;
            }
            sq += var * var;
        }
        total += sq.sqrt();
    }
    total / m.max(1) as f64
}

/// The residual of row `row` of `preds` (laid out as for [`disagreement`]) against `observed`
/// (the observed Δs, standardised): writes `r_d = y_d − ȳ_d` and the members' variance `v_d`
/// for the first `o` outputs.
#[allow(clippy::too_many_arguments)]
pub fn residual(
    preds: &[f32],
    k: usize,
    rows: usize,
    row: usize,
    n_out: usize,
    observed: &[f32],
    r: &mut [f64],
    v: &mut [f64],
) {
    for (d, (rd, vd)) in r.iter_mut().zip(v.iter_mut()).enumerate() {
        let at = |kk: usize| preds[(kk * rows + row) * n_out + d] as f64;
        let mean = (0..k).map(at).sum::<f64>() / k as f64;
        *vd = (0..k).map(|kk| (at(kk) - mean).powi(2)).sum::<f64>() / k as f64;
        *rd = observed[d] as f64 - mean;
    }
}

/// The one-step surprise `s = sqrt((1/o) Σ_d r_d² / (v_d + e_d))` (see the module docs); 0 for
/// `o = 0`.
pub fn surprise(r: &[f64], v: &[f64], e: &[f32]) -> f64 {
    let o = r.len();
    if o == 0 {
        return 0.0;
    }
    let s: f64 = r
        .iter()
        .zip(v)
        .zip(e)
        .map(|((r, v), e)| r * r / (v + *e as f64))
        .sum();
    (s / o as f64).sqrt()
}

/// W: how many one-step surprises S_t is the median of (see the module docs).
pub const SURPRISE_WINDOW: usize = 15;

/// The last [`SURPRISE_WINDOW`] one-step surprises, oldest overwritten first; S_t is their
/// median. A fixed array: pushing allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SurpriseWindow {
    values: [f64; SURPRISE_WINDOW],
    len: usize,
    next: usize,
}

impl Default for SurpriseWindow {
    fn default() -> Self {
        SurpriseWindow {
            values: [0.0; SURPRISE_WINDOW],
            len: 0,
            next: 0,
        }
    }
}

impl SurpriseWindow {
    /// Adds one one-step surprise (the oldest leaves a full window) and returns S, the median
    /// of what the window holds.
    pub fn push(&mut self, s: f64) -> f64 {
        self.values[self.next] = s;
        self.next = (self.next + 1) % SURPRISE_WINDOW;
        self.len = (self.len + 1).min(SURPRISE_WINDOW);
        self.median()
    }

    /// The median of the values held (the mean of the middle two for an even count); 0 when
    /// empty.
    pub fn median(&self) -> f64 {
        let n = self.len;
        if n == 0 {
            return 0.0;
        }
        let mut v = [0.0f64; SURPRISE_WINDOW];
        v[..n].copy_from_slice(&self.values[..n]);
        median_in_place(&mut v[..n])
    }

    /// How many values it holds (at most [`SURPRISE_WINDOW`]).
    pub fn len(&self) -> usize {
        self.len
    }

    /// It holds no value yet.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Its fields are consistent (a deserialised window may not be).
    pub fn is_valid(&self) -> bool {
        self.len <= SURPRISE_WINDOW
            && self.next < SURPRISE_WINDOW
            && self.values.iter().all(|v| v.is_finite())
    }

    /// Forgets every value.
    pub fn clear(&mut self) {
        *self = SurpriseWindow::default();
    }

    /// A full window of `s` (S = `s` until more than half of it is new).
    pub fn fill(&mut self, s: f64) {
        *self = SurpriseWindow {
            values: [s; SURPRISE_WINDOW],
            len: SURPRISE_WINDOW,
            next: 0,
        };
    }
}

/// The median of non-empty `v` (the mean of the middle two for an even count), by selection:
/// reorders `v`, allocates nothing.
pub fn median_in_place(v: &mut [f64]) -> f64 {
    let n = v.len();
    let (_, &mut hi, _) = v.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        hi
    } else {
        let lo = v[..n / 2].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lo + hi)
    }
}

/// The `q`-quantile of ascending `sorted` (linear interpolation between order statistics,
/// Hyndman–Fan type 7, numpy's default); NaN for an empty slice.
pub fn quantile(sorted: &[f32], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        1 => sorted[0] as f64,
        n => {
            let h = (n - 1) as f64 * q.clamp(0.0, 1.0);
            let lo = h.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            let (a, b) = (sorted[lo] as f64, sorted[hi] as f64);
            a + (h - lo as f64) * (b - a)
        }
    }
}

/// What the nominal physics look like to a fitted ensemble, measured on its validation split
/// when pre-training or a warm-up fit ends. It travels with the ensemble (checkpoints, model
/// groups) and stays fixed while the ensemble learns online.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// Held-out transitions measured.
    pub transitions: usize,
    /// `e_d`: per Δs dimension, the robust residual variance of the ensemble's mean prediction,
    /// `median(r_d²) / CHI2_1_MEDIAN` (standardised units², floored at [`RESIDUAL_VAR_FLOOR`]).
    pub residual_var: Vec<f32>,
    /// D on each held-out transition's state, ascending.
    pub disagreement: Vec<f32>,
    /// S (the window's median, [`SurpriseWindow`]) at each held-out transition with a full
    /// window behind it (every transition if there are fewer than W), ascending.
    pub surprise: Vec<f32>,
    /// The CUSUM's reference on the held-out one-step surprises, in their order
    /// ([`CusumReference::measure`] with the default [`CusumConfig`], seeded by the count);
    /// `None` with fewer than [`MIN_TRANSITIONS`](crate::detector::MIN_TRANSITIONS).
    #[serde(default)]
    pub cusum: Option<CusumReference>,
}

impl Reference {
    /// The reference of measured nominal transitions: `disagreement` holds D of each,
    /// `residuals` the residual `r` then the members' variance `v` of each (`2·o` values, see
    /// [`residual`]), in the order they happened. First `e_d` = `median(r_d²) / CHI2_1_MEDIAN`
    /// (floored), then each one's one-step surprise with it, and S through a
    /// [`SurpriseWindow`] rolled over them in order, and the CUSUM's reference on the same
    /// one-step surprises.
    pub fn measure(o: usize, mut disagreement: Vec<f32>, residuals: &[f64]) -> Reference {
        let n = residuals.len() / (2 * o).max(1);
        let mut sq = Vec::with_capacity(n);
        let residual_var: Vec<f32> = (0..o)
            .map(|d| {
                sq.clear();
                sq.extend(residuals.chunks_exact(2 * o).map(|c| c[d] * c[d]));
                sq.sort_by(f64::total_cmp);
                let median = match n {
                    0 => 1.0,
                    _ if n % 2 == 1 => sq[n / 2],
                    _ => 0.5 * (sq[n / 2 - 1] + sq[n / 2]),
                };
                ((median / CHI2_1_MEDIAN) as f32).max(RESIDUAL_VAR_FLOOR)
            })
            .collect();
        let one_step: Vec<f64> = residuals
            .chunks_exact(2 * o)
            .map(|c| surprise(&c[..o], &c[o..], &residual_var))
            .collect();
        let cusum = CusumReference::measure(&one_step, &CusumConfig::default(), n as u64).ok();
        let mut window = SurpriseWindow::default();
        let first = if n >= SURPRISE_WINDOW {
            SURPRISE_WINDOW - 1
        } else {
            0
        };
        let mut surprise: Vec<f32> = one_step
            .into_iter()
            .enumerate()
            .map(|(i, s)| (i, window.push(s) as f32))
            .filter(|&(i, _)| i >= first)
            .map(|(_, s)| s)
            .collect();
        disagreement.sort_by(f32::total_cmp);
        surprise.sort_by(f32::total_cmp);
        Reference {
            transitions: n,
            residual_var,
            disagreement,
            surprise,
            cusum,
        }
    }

    /// The `q`-quantile of D at nominal, floored at [`QUANTILE_FLOOR`].
    pub fn disagreement_quantile(&self, q: f64) -> f64 {
        quantile(&self.disagreement, q).max(QUANTILE_FLOOR)
    }

    /// The `q`-quantile of S at nominal, floored at [`QUANTILE_FLOOR`].
    pub fn surprise_quantile(&self, q: f64) -> f64 {
        quantile(&self.surprise, q).max(QUANTILE_FLOOR)
    }

    /// The model's nominal one-step error: sqrt of the mean of `e_d` over dimensions
    /// (standardised units; what a change of the dynamics must exceed to be seen at all).
    pub fn nominal_error(&self) -> f64 {
        let n = self.residual_var.len().max(1) as f64;
        (self.residual_var.iter().map(|&e| e as f64).sum::<f64>() / n).sqrt()
    }
}

/// The scale factors of the two signals (derived from a [`GateConfig`] and a [`Reference`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scales {
    /// c_D
    pub disagreement: f64,
    /// c_S
    pub surprise: f64,
}

impl Scales {
    /// No scaling (`calibration = "none"`, or no reference to calibrate with).
    pub const ONE: Scales = Scales {
        disagreement: 1.0,
        surprise: 1.0,
    };

    /// `c = τ / Q_q` for each signal under `calibration = "nominal"` with a reference; 1
    /// otherwise.
    pub fn new(gate: &GateConfig, reference: Option<&Reference>) -> Scales {
        match (gate.calibration, reference) {
            (Calibration::Nominal, Some(r)) => Scales {
                disagreement: gate.tau / r.disagreement_quantile(gate.quantile),
                surprise: gate.tau / r.surprise_quantile(gate.quantile),
            },
            _ => Scales::ONE,
        }
    }

    /// The gate input x_t for `signal` from D_t, S_t and the CUSUM's input `c` (τ·G_t/h,
    /// already on the gate's scale), and which of them set it (ties go to disagreement). A NaN
    /// signal is treated by the gate as maximal (Slow Mode is the safe side).
    pub fn gate_input(&self, signal: Signal, d: f64, s: f64, c: f64) -> (f64, Trigger) {
        let (xd, xs) = (self.disagreement * d, self.surprise * s);
        match signal {
            Signal::Disagreement => (xd, Trigger::Disagreement),
            Signal::Surprise => (xs, Trigger::Surprise),
            Signal::Cusum => (c, Trigger::Cusum),
            Signal::Combined if xs > xd || xs.is_nan() => (xs, Trigger::Surprise),
            Signal::Combined => (xd, Trigger::Disagreement),
        }
    }
}

/// Candidate actions a_i ~ π_L(s) for U(s) (SPEC §3): Discrete(n) → every action (M = n);
/// Box → M draws of `centre + N(0, (noise·range)²)`, clipped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidates {
    /// M for Box spaces; 8.
    pub box_m: usize,
    /// Noise std as a fraction of (high − low); 0.1.
    pub noise: f32,
}

impl Candidates {
    /// How many candidates a space gets.
    pub fn count(&self, space: &ActionSpace) -> usize {
        match space {
            ActionSpace::Discrete { n } => *n,
            ActionSpace::Box { .. } => self.box_m,
        }
    }

    /// Writes the candidates around `centre` (π_L(s)) into `out` (≥ count × dim floats) and
    /// returns their number. Draws only for Box spaces.
    pub fn fill(
        &self,
        space: &ActionSpace,
        centre: &[f32],
        rng: &mut ChaCha8Rng,
        out: &mut [f32],
    ) -> usize {
        match space {
            &ActionSpace::Discrete { n } => {
                for (i, c) in out.iter_mut().take(n).enumerate() {
                    *c = i as f32;
                }
                n
            }
            ActionSpace::Box { .. } => {
                let ad = space.dim();
                for i in 0..self.box_m {
                    let cand = &mut out[i * ad..(i + 1) * ad];
                    for (d, c) in cand.iter_mut().enumerate() {
                        let e: f32 = StandardNormal.sample(rng);
                        *c = centre[d] + e * self.noise * space.range(d);
                    }
                    space.clip(cand);
                }
                self.box_m
            }
        }
    }
}

/// Measures a fitted ensemble's [`Reference`] on the validation split of the data it was
/// fitted on, with the same candidates the agent's gate will use: centred on the L-layer's
/// action for the state (a `client` L-layer: the action the transition recorded, which during a
/// session's warm-up *is* the client's policy).
#[derive(Debug, Clone, PartialEq)]
pub struct Calibrator {
    policy: LPolicy,
    candidates: Candidates,
    seed: u64,
}

impl Calibrator {
    /// A calibrator for an agent with this L-layer and candidate settings; `seed` drives the
    /// Box candidates' noise (its own stream, so calibrating changes no decision's draws).
    pub fn new(policy: LPolicy, candidates: Candidates, seed: u64) -> Self {
        Calibrator {
            policy,
            candidates,
            seed,
        }
    }

    /// The reference of `ensemble` on `data`'s validation rows (the split
    /// [`Ensemble::fit`] held out for the same number of transitions), in the order they were
    /// stored. S's window then spans the gaps between held-out rows, so on a signal whose
    /// errors persist from step to step this reference is narrower than the consecutive
    /// transitions the gate will see: the reason an agent's default is a calibration window
    /// of consecutive transitions (`AgentConfig::calibration_steps`).
    pub fn reference(
        &self,
        ensemble: &Ensemble,
        data: &Replay,
    ) -> Result<Reference, EnsembleError> {
        let mut rows = ensemble.validation_rows(data.len())?;
        rows.sort_unstable();
        self.reference_on(ensemble, data, &rows)
    }

    /// The reference of `ensemble` on rows `rows` of `data`: transitions it was not trained
    /// on (e.g. nominal episodes of the L-layer, the states the gate will see), in the order
    /// given (S's window rolls over them in that order).
    pub fn reference_on(
        &self,
        ensemble: &Ensemble,
        data: &Replay,
        rows: &[usize],
    ) -> Result<Reference, EnsembleError> {
        if rows.is_empty() {
            return Err(EnsembleError::TooLittleData { needed: 1, got: 0 });
        }
        let (o, space) = (ensemble.obs_dim(), ensemble.action_space().clone());
        let ad = space.dim();
        let m = self.candidates.count(&space);
        let mut scratch = EnsembleScratch::new();
        let mut pol = PolicyScratch::new();
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0xca11_b4a7_e000);
        let mut centre = vec![0.0f32; ad];
        let mut cands = vec![0.0f32; m * ad];
        let mut r = vec![0.0f64; o];
        let mut v = vec![0.0f64; o];
        let mut residuals = Vec::with_capacity(rows.len() * o * 2);
        let mut disagreement = Vec::with_capacity(rows.len());
        for &i in rows {
            let t = data.get(i).ok_or(EnsembleError::TooLittleData {
                needed: i + 1,
                got: data.len(),
            })?;
            match &self.policy {
                LPolicy::Mlp(p) => p.act(t.obs, &mut pol, &mut centre),
                LPolicy::Linear(p) => p.act(t.obs, &mut centre),
                LPolicy::External(p) => p.act(&space, t.obs, &mut centre),
                LPolicy::Client => centre.copy_from_slice(t.action),
            }
            let m = self.candidates.fill(&space, &centre, &mut rng, &mut cands);
            let sig = ensemble.signals(
                t.obs,
                &cands[..m * ad],
                m,
                Some((t.obs, t.action, t.next_obs)),
                &mut scratch,
            );
            disagreement.push(sig.disagreement as f32);
            scratch.last_residual(&mut r, &mut v);
            residuals.extend_from_slice(&r);
            residuals.extend_from_slice(&v);
        }
        Ok(Reference::measure(o, disagreement, &residuals))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disagreement_by_hand() {
        // K = 2 members, 2 candidate rows + 1 extra row, n_out = o = 2.
        // Row 0: member outputs (1, 0) and (3, 0): var (1, 0) → ‖·‖ = 1.
        // Row 1: (0, 2) and (0, −2): var (0, 4) → 4. Mean over the 2 candidates: 2.5.
        // The extra row (9, 9) / (−9, −9) must not count.
        let preds = [
            1.0, 0.0, 0.0, 2.0, 9.0, 9.0, // member 0: rows 0, 1, 2
            3.0, 0.0, 0.0, -2.0, -9.0, -9.0, // member 1
        ];
        assert_eq!(disagreement(&preds, 2, 3, 2, 2, 2, None), 2.5);
        // Raw units: variances × σ²: row 0 (1·4, 0) → 4; row 1 (0, 4·9) → 36; mean 20.
        assert_eq!(disagreement(&preds, 2, 3, 2, 2, 2, Some(&[4.0, 9.0])), 20.0);
        // A learned-reward output (n_out = o + 1) is not part of U.
        let preds = [1.0, 5.0, 3.0, -5.0];
        assert_eq!(disagreement(&preds, 2, 1, 1, 2, 1, None), 1.0);
    }

    #[test]
    fn surprise_by_hand() {
        // K = 2, the transition row is row 1 of 2; o = 2.
        // Member predictions at that row: (0.5, 1.0) and (1.5, 1.0): ȳ = (1, 1), v = (0.25, 0).
        let preds = [9.0, 9.0, 0.5, 1.0, 9.0, 9.0, 1.5, 1.0];
        let observed = [2.0f32, 1.5];
        let (mut r, mut v) = ([0.0; 2], [0.0; 2]);
        residual(&preds, 2, 2, 1, 2, &observed, &mut r, &mut v);
        assert_eq!(r, [1.0, 0.5]);
        assert_eq!(v, [0.25, 0.0]);
        // e = (0.75, 0.25): S² = (1/2)(1²/1 + 0.5²/0.25) = (1 + 1)/2 = 1.
        assert_eq!(surprise(&r, &v, &[0.75, 0.25]), 1.0);
        // e = (0.75, 0.0625): S² = (1 + 4)/2 = 2.5.
        assert!((surprise(&r, &v, &[0.75, 0.0625]) - 2.5f64.sqrt()).abs() < 1e-15);
        assert_eq!(surprise(&[], &[], &[]), 0.0);
    }

    #[test]
    fn the_reference_scale_is_the_residuals_median_square_not_their_mean() {
        // o = 1: residuals r = 0.1, −0.2, 0.3 and one wall hit of 50; spreads v = 0.
        let residuals = [0.1, 0.0, -0.2, 0.0, 0.3, 0.0, 50.0, 0.0];
        let r = Reference::measure(1, vec![4.0, 1.0, 3.0, 2.0], &residuals);
        assert_eq!(r.transitions, 4);
        // r² = 0.01, 0.04, 0.09, 2500: median (0.04 + 0.09)/2 = 0.065.
        let e = 0.065 / CHI2_1_MEDIAN;
        assert!(
            (r.residual_var[0] as f64 - e).abs() < 1e-7,
            "{:?}",
            r.residual_var
        );
        // One-step s = |r| / sqrt(e); fewer than W transitions, so S at every one: the
        // window's median of 0.1 | 0.1, 0.2 | 0.1, 0.2, 0.3 | 0.1, 0.2, 0.3, 50 (the wall hit
        // moves the median by half a step, not to 50). Ascending; D ascending.
        let want: Vec<f32> = [0.1f64, 0.15, 0.2, 0.25]
            .iter()
            .map(|x| (x / e.sqrt()) as f32)
            .collect();
        assert_eq!(r.surprise.len(), 4);
        for (a, b) in r.surprise.iter().zip(&want) {
            assert!((a / b - 1.0).abs() < 1e-5, "{:?} vs {want:?}", r.surprise);
        }
        assert_eq!(r.disagreement, vec![1.0, 2.0, 3.0, 4.0]);
        // Tiny residuals are floored.
        let r = Reference::measure(1, vec![0.0; 2], &[0.0, 0.0, 0.0, 0.0]);
        assert_eq!(r.residual_var, vec![RESIDUAL_VAR_FLOOR]);
    }

    #[test]
    fn the_surprise_window_is_the_median_of_the_last_w() {
        let mut w = SurpriseWindow::default();
        assert!(w.is_empty());
        assert_eq!(w.median(), 0.0);
        assert_eq!(w.push(4.0), 4.0);
        assert_eq!(w.push(1.0), 2.5);
        assert_eq!(w.push(9.0), 4.0);
        // Fill it: values 4, 1, 9, then 100 ×12 (W = 15): the median is 100.
        for _ in 3..SURPRISE_WINDOW {
            w.push(100.0);
        }
        assert_eq!(w.len(), SURPRISE_WINDOW);
        assert_eq!(w.median(), 100.0);
        // Eight small values push the old ones out; once 8 of the 15 are small, the median is.
        for i in 0..7 {
            let m = w.push(0.5);
            assert_eq!(m, 100.0, "after {} small values", i + 1);
        }
        assert_eq!(w.push(0.5), 0.5);
        // Up to 7 spikes in a full window leave the median alone.
        let mut w = SurpriseWindow::default();
        for _ in 0..8 {
            w.push(1.0);
        }
        for _ in 0..7 {
            w.push(1e9);
        }
        assert_eq!(w.median(), 1.0);
        assert!(w.is_valid());
        w.clear();
        assert!(w.is_empty());
    }

    #[test]
    fn a_long_reference_measures_s_on_full_windows_only() {
        // o = 1, 20 transitions with r = 1, …, 20, v = 0: 6 full windows (ending at 15…20),
        // medians 8 … 13 (÷ sqrt(e)).
        let residuals: Vec<f64> = (1..=20).flat_map(|i| [i as f64, 0.0]).collect();
        let r = Reference::measure(1, vec![0.0; 20], &residuals);
        assert_eq!(r.transitions, 20);
        let e = (r.residual_var[0] as f64).sqrt();
        let got: Vec<f64> = r.surprise.iter().map(|&s| (s as f64 * e).round()).collect();
        assert_eq!(got, vec![8.0, 9.0, 10.0, 11.0, 12.0, 13.0]);
    }

    #[test]
    fn quantile_interpolates_like_numpy() {
        let x = [1.0f32, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile(&x, 0.5), 3.0);
        assert_eq!(quantile(&x, 0.0), 1.0);
        assert_eq!(quantile(&x, 1.0), 5.0);
        // numpy.quantile([1,2,3,4,5], 0.99) = 4.96
        assert!((quantile(&x, 0.99) - 4.96).abs() < 1e-12);
        assert!(quantile(&[], 0.5).is_nan());
        assert_eq!(quantile(&[7.0], 0.3), 7.0);
    }

    #[test]
    fn scales_put_the_reference_quantile_at_tau() {
        let r = Reference {
            transitions: 5,
            residual_var: vec![1.0],
            disagreement: vec![0.001, 0.002, 0.003, 0.004, 0.005],
            surprise: vec![0.5, 1.0, 1.5, 2.0, 2.5],
            cusum: None,
        };
        let mut g = GateConfig {
            calibration: Calibration::Nominal,
            quantile: 0.5,
            tau: 0.5,
            ..GateConfig::default()
        };
        let s = Scales::new(&g, Some(&r));
        // The samples are f32: the median is 0.003f32, 1.5f32.
        assert!((s.disagreement * 0.003f32 as f64 - 0.5).abs() < 1e-12);
        assert!((s.surprise * 1.5 - 0.5).abs() < 1e-12);
        // combined: the larger calibrated signal sets the input.
        assert_eq!(
            s.gate_input(Signal::Combined, 0.006, 1.5, 0.0).1,
            Trigger::Disagreement
        );
        let (x, t) = s.gate_input(Signal::Combined, 0.001f32 as f64, 3.0, 0.0);
        assert_eq!(t, Trigger::Surprise);
        assert!((x - 1.0).abs() < 1e-12);
        // none, or no reference: unscaled.
        assert_eq!(Scales::new(&g, None), Scales::ONE);
        g.calibration = Calibration::None;
        assert_eq!(Scales::new(&g, Some(&r)), Scales::ONE);
        // An all-zero nominal signal gives a finite (huge) scale, not a division by zero.
        let zero = Reference {
            disagreement: vec![0.0; 5],
            ..r
        };
        g.calibration = Calibration::Nominal;
        assert!(Scales::new(&g, Some(&zero)).disagreement.is_finite());
    }

    #[test]
    fn names_round_trip() {
        for s in Signal::ALL {
            assert_eq!(Signal::from_name(s.name()), Some(s));
        }
        for c in [Calibration::None, Calibration::Nominal] {
            assert_eq!(Calibration::from_name(c.name()), Some(c));
        }
        for t in [
            Trigger::None,
            Trigger::Disagreement,
            Trigger::Surprise,
            Trigger::Entropy,
            Trigger::Cusum,
        ] {
            assert_eq!(Trigger::from_code(t.code()), t);
        }
        assert_eq!(Signal::from_name("variance"), None);
    }
}
