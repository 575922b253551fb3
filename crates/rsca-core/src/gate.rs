//! The soft hysteresis gate (paper Eq. 2/3, Alg. 1) and the baselines' gates.
//!
//! Each step the gate takes a scalar signal `x_t` (the gate input of [`crate::uncertainty`]:
//! disagreement U(s_t), surprise or both, calibrated or not; or the L-layer's entropy for the
//! entropy-gating baseline) and updates
//!
//! ```text
//! α_raw = σ(k · (x_t − τ))
//! β_t   = β·exp(−k_adj·U̇_t) if U̇_t = x_t − x_{t−1} > θ_shock else β       (A-RSCA, Alg. 1)
//! α_t   = β_t · α_{t−1} + (1 − β_t) · α_raw,   α_0 = 0                  (Eq. 2)
//! ```
//!
//! and chooses the mode: `sample` draws Slow Mode with probability α_t (Alg. 1, sampling
//! Eq. 4's mixture); `threshold` picks Slow Mode iff α_t ≥ 0.5 (§3.1's naming rule).
//! Exactly one uniform number is drawn per step whatever the variant, so runs that differ
//! only in the gate stay on the same random stream.

use rand::Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::spec::Mode;
use crate::uncertainty::{Calibration, Signal};

/// Which gate decides the mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GateKind {
    /// Eq. 2 on U(s) (with A-RSCA's adaptive β when `theta_shock` is finite).
    Rsca,
    /// [project] dual-threshold (Schmitt trigger) on the smoothed α or on U (paper §6.8).
    Schmitt,
    /// Single Policy baseline: L-layer only.
    AlwaysFast,
    /// Full Ensemble / Oracle baseline: H-layer every step.
    AlwaysSlow,
    /// Entropy gating baseline (§6.5): Eq. 2 on H(π_L(·|s)) instead of U.
    Entropy,
    /// Random gating null baseline: H-layer with probability `random_p`.
    Random,
    /// Frozen control (App. D): the L-layer always acts; the RSCA gate still runs and its
    /// would-be decision is reported as the activation.
    Frozen,
}

impl GateKind {
    /// The gate compares the signal with τ, so that nominal calibration has something to
    /// calibrate (a session opens its calibration window only for such a gate).
    pub fn reads_signal(self) -> bool {
        !matches!(
            self,
            GateKind::AlwaysFast | GateKind::AlwaysSlow | GateKind::Random | GateKind::Entropy
        )
    }
}

/// How α_t becomes a mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// Slow Mode iff Uniform(0,1) < α_t (Alg. 1).
    Sample,
    /// Slow Mode iff α_t ≥ 0.5 (§3.1).
    Threshold,
}

/// What the Schmitt trigger compares with its thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SchmittSignal {
    /// The smoothed gate signal α_t.
    Alpha,
    /// The raw uncertainty U(s_t).
    Uncertainty,
}

/// Gate parameters; defaults are SPEC.md §1–2 (the paper's), except the gate's input and mode
/// selection, the project's: surprise, nominal calibration at q = 0.999, threshold selection,
/// from `rsca experiment detection`'s stated rule (`rsca_lab::detection::RULE`; the table is in
/// docs/REPORT.md). On the lab's path the rule now picks q = 0.99; q = 0.999 stays because on
/// the daemon's path (the warm-up fit as the nominal model) q = 0.99 fails the rule's own
/// false-alarm bound (docs/deviations.md, `defaults`). [`GateConfig::paper`] is the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GateConfig {
    /// Which gate.
    pub kind: GateKind,
    /// Hysteresis coefficient β ∈ [0, 1] (memory); 0.9.
    pub beta: f64,
    /// Uncertainty threshold τ > 0; 0.5.
    pub tau: f64,
    /// Sigmoid slope k > 0; 10.
    pub k: f64,
    /// Mode selection rule; `threshold` [project] (the paper's: `sample`).
    pub selection: Selection,
    /// A-RSCA shock threshold θ_shock on U̇; ∞ (off), as in the paper's experiments.
    pub theta_shock: f64,
    /// A-RSCA inertia reduction rate k_adj [project: 5.0; the paper gives no value].
    pub k_adj: f64,
    /// Schmitt: enter Slow Mode above this; 0.6 [project].
    pub schmitt_on: f64,
    /// Schmitt: leave Slow Mode below this; 0.4 [project].
    pub schmitt_off: f64,
    /// Schmitt: compare α (default) or U with the thresholds.
    pub schmitt_signal: SchmittSignal,
    /// Random gating: probability of Slow Mode; 0.5.
    pub random_p: f64,
    /// [project] The signal the gate reads ([`crate::uncertainty`]); `surprise` (`disagreement`
    /// is Eq. 6, the paper's).
    pub signal: Signal,
    /// [project] How the signal is scaled before it meets τ; `nominal` (`none` is the paper's
    /// absolute U).
    pub calibration: Calibration,
    /// [project] Reference quantile q ∈ (0, 1) of `nominal` calibration: the signal equals τ
    /// at this quantile of held-out nominal transitions; 0.999.
    pub quantile: f64,
    /// [project] Each episode starts the gate afresh: α = 0 and S's window held at the nominal
    /// median of S (the CUSUM's G held at most at h), so the L-layer acts until the new episode's own transitions
    /// call for the planner (under a shift that persists, S is over τ again within about W/2 + 7
    /// decisions); `true`. Off (the paper's), α and S carry over episodes, and a Slow Mode
    /// entered on a shift can hold itself after the world is back: the planner's own states
    /// are ones the nominal model never saw, so their surprise stays high at nominal physics.
    pub episode_probe: bool,
}

impl Default for GateConfig {
    fn default() -> Self {
        GateConfig {
            kind: GateKind::Rsca,
            beta: 0.9,
            tau: 0.5,
            k: 10.0,
            selection: Selection::Threshold,
            theta_shock: f64::INFINITY,
            k_adj: 5.0,
            schmitt_on: 0.6,
            schmitt_off: 0.4,
            schmitt_signal: SchmittSignal::Alpha,
            random_p: 0.5,
            signal: Signal::Surprise,
            calibration: Calibration::Nominal,
            quantile: 0.999,
            episode_probe: true,
        }
    }
}

impl GateConfig {
    /// The paper's gate input: Eq. 6's disagreement against the absolute τ, sampled selection
    /// (q is the default's, unused without calibration).
    pub fn paper() -> Self {
        GateConfig {
            signal: Signal::Disagreement,
            calibration: Calibration::None,
            selection: Selection::Sample,
            episode_probe: false,
            ..GateConfig::default()
        }
    }

    /// Takes [`GateConfig::paper`]'s gate input (signal, calibration, q, selection and the
    /// episode probe) and keeps the rest: what `--paper-gate` means before the single flags.
    pub fn adopt_paper_input(&mut self) {
        let p = GateConfig::paper();
        self.signal = p.signal;
        self.calibration = p.calibration;
        self.quantile = p.quantile;
        self.selection = p.selection;
        self.episode_probe = p.episode_probe;
    }
}

/// A gate configuration that cannot work.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GateError {
    /// β must lie in [0, 1].
    #[error("gate beta must be in [0, 1], got {0}")]
    Beta(f64),
    /// τ must be positive and finite.
    #[error("gate tau must be > 0 and finite, got {0}")]
    Tau(f64),
    /// k must be positive and finite.
    #[error("gate k must be > 0 and finite, got {0}")]
    Slope(f64),
    /// Schmitt thresholds must satisfy off < on.
    #[error("schmitt thresholds need schmitt_off < schmitt_on, got off {off}, on {on}")]
    Schmitt {
        /// leave threshold
        off: f64,
        /// enter threshold
        on: f64,
    },
    /// random_p must lie in [0, 1].
    #[error("random_p must be in [0, 1], got {0}")]
    RandomP(f64),
    /// The calibration quantile must lie strictly between 0 and 1.
    #[error("gate quantile must be in (0, 1), got {0}")]
    Quantile(f64),
    /// θ_shock must not be NaN; k_adj must be finite and ≥ 0.
    #[error(
        "adaptive beta needs theta_shock not NaN and k_adj >= 0 finite (theta_shock {theta}, k_adj {k_adj})"
    )]
    Adaptive {
        /// θ_shock
        theta: f64,
        /// k_adj
        k_adj: f64,
    },
}

impl GateConfig {
    /// Checks every parameter (SPEC: bad config is a clear error, never a panic).
    pub fn validate(&self) -> Result<(), GateError> {
        if !(0.0..=1.0).contains(&self.beta) {
            return Err(GateError::Beta(self.beta));
        }
        if !(self.tau > 0.0 && self.tau.is_finite()) {
            return Err(GateError::Tau(self.tau));
        }
        if !(self.k > 0.0 && self.k.is_finite()) {
            return Err(GateError::Slope(self.k));
        }
        if self.schmitt_off.partial_cmp(&self.schmitt_on) != Some(std::cmp::Ordering::Less)
            || !self.schmitt_on.is_finite()
        {
            return Err(GateError::Schmitt {
                off: self.schmitt_off,
                on: self.schmitt_on,
            });
        }
        if !(0.0..=1.0).contains(&self.random_p) {
            return Err(GateError::RandomP(self.random_p));
        }
        if !(self.quantile > 0.0 && self.quantile < 1.0) {
            return Err(GateError::Quantile(self.quantile));
        }
        if self.theta_shock.is_nan() || !(self.k_adj >= 0.0 && self.k_adj.is_finite()) {
            return Err(GateError::Adaptive {
                theta: self.theta_shock,
                k_adj: self.k_adj,
            });
        }
        Ok(())
    }
}

/// The logistic function σ(x) = 1 / (1 + e^{−x}).
#[inline]
pub fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Closed form of Eq. 2 for a constant α_raw: α_n = β^n·α_0 + (1 − β^n)·α_raw.
pub fn alpha_closed_form(beta: f64, alpha0: f64, alpha_raw: f64, n: u32) -> f64 {
    let bn = beta.powi(n as i32);
    bn * alpha0 + (1.0 - bn) * alpha_raw
}

/// One step of the gate: everything a caller may want to record.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GateStep {
    /// σ(k·(x − τ)) of this step.
    pub alpha_raw: f64,
    /// α_t after the update (for `random`: `random_p`).
    pub alpha: f64,
    /// β_t used in this update.
    pub beta_t: f64,
    /// The mode the gate chose (for `frozen`: what RSCA would have chosen).
    pub proposed: Mode,
    /// The mode that acts.
    pub mode: Mode,
}

/// Gate state: α_{t−1}, the previous signal (for U̇), the Schmitt latch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Gate {
    config: GateConfig,
    alpha: f64,
    prev_signal: Option<f64>,
    latched: bool,
}

impl Gate {
    /// A gate at α_0 = 0.
    pub fn new(config: GateConfig) -> Result<Self, GateError> {
        config.validate()?;
        Ok(Gate {
            config,
            alpha: 0.0,
            prev_signal: None,
            latched: false,
        })
    }

    /// Back to α_0 = 0, with no previous signal (U̇) and the Schmitt latch open: an episode's
    /// start under [`GateConfig::episode_probe`].
    pub fn restart(&mut self) {
        self.alpha = 0.0;
        self.prev_signal = None;
        self.latched = false;
    }

    /// The configuration.
    pub fn config(&self) -> &GateConfig {
        &self.config
    }

    /// α_{t} of the last update (α_0 = 0 before any).
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// Whether the gate needs U(s) (all but `always_fast`/`always_slow`/`random`/`entropy` use it;
    /// callers may still compute it to monitor).
    pub fn uses_uncertainty(&self) -> bool {
        matches!(
            self.config.kind,
            GateKind::Rsca | GateKind::Schmitt | GateKind::Frozen
        )
    }

    /// Updates with this step's signal `x` (U(s_t), or the L-layer entropy for `entropy`) and
    /// chooses the mode. A non-finite signal is treated as maximal uncertainty (Slow Mode is the
    /// safe side) rather than poisoning α with NaN.
    pub fn step(&mut self, x: f64, rng: &mut impl Rng) -> GateStep {
        let c = &self.config;
        let x = if x.is_finite() { x } else { f64::MAX };
        let u01: f64 = rng.random();
        let alpha_raw = sigmoid(c.k * (x - c.tau));
        // A-RSCA (Alg. 1): a sharp rise of the signal lowers the inertia for this step.
        let beta_t = match self.prev_signal {
            Some(prev) if x - prev > c.theta_shock => c.beta * (-c.k_adj * (x - prev)).exp(),
            _ => c.beta,
        };
        self.prev_signal = Some(x);
        let alpha = beta_t * self.alpha + (1.0 - beta_t) * alpha_raw;
        self.alpha = alpha;
        let select = |a: f64| match c.selection {
            Selection::Sample if u01 < a => Mode::Slow,
            Selection::Threshold if a >= 0.5 => Mode::Slow,
            _ => Mode::Fast,
        };
        let (alpha_out, proposed, mode) = match c.kind {
            GateKind::Rsca | GateKind::Entropy => {
                let m = select(alpha);
                (alpha, m, m)
            }
            GateKind::Frozen => (alpha, select(alpha), Mode::Fast),
            GateKind::AlwaysFast => (alpha, Mode::Fast, Mode::Fast),
            GateKind::AlwaysSlow => (alpha, Mode::Slow, Mode::Slow),
            GateKind::Random => {
                let m = if u01 < c.random_p {
                    Mode::Slow
                } else {
                    Mode::Fast
                };
                (c.random_p, m, m)
            }
            GateKind::Schmitt => {
                let s = match c.schmitt_signal {
                    SchmittSignal::Alpha => alpha,
                    SchmittSignal::Uncertainty => x,
                };
                if !self.latched && s > c.schmitt_on {
                    self.latched = true;
                } else if self.latched && s < c.schmitt_off {
                    self.latched = false;
                }
                let m = if self.latched { Mode::Slow } else { Mode::Fast };
                (alpha, m, m)
            }
        };
        GateStep {
            alpha_raw,
            alpha: alpha_out,
            beta_t,
            proposed,
            mode,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::chatter;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn gate(kind: GateKind, beta: f64, selection: Selection) -> Gate {
        Gate::new(GateConfig {
            kind,
            beta,
            selection,
            ..GateConfig::default()
        })
        .unwrap()
    }

    proptest! {
        /// Eq. 2 iterated on a constant signal equals its closed form.
        #[test]
        fn recursion_matches_closed_form(beta in 0.0f64..=1.0, u in 0.0f64..2.0, n in 1u32..200) {
            let mut g = gate(GateKind::Rsca, beta, Selection::Threshold);
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let mut last = 0.0;
            for _ in 0..n { last = g.step(u, &mut rng).alpha; }
            let raw = sigmoid(10.0 * (u - 0.5));
            prop_assert!((last - alpha_closed_form(beta, 0.0, raw, n)).abs() < 1e-12);
        }

        /// α stays in [0, 1] for any signal, including non-finite ones.
        #[test]
        fn alpha_in_unit_interval(xs in proptest::collection::vec(prop_oneof![any::<f64>(), -10.0f64..10.0], 1..100)) {
            let mut g = gate(GateKind::Rsca, 0.9, Selection::Sample);
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            for x in xs {
                let s = g.step(x, &mut rng);
                prop_assert!((0.0..=1.0).contains(&s.alpha));
            }
        }

        /// The Schmitt trigger on U never switches while the signal stays inside its band,
        /// whatever the noise inside the band.
        #[test]
        fn schmitt_never_chatters_inside_band(noise in proptest::collection::vec(-0.099f64..0.099, 10..300)) {
            let mut g = Gate::new(GateConfig {
                kind: GateKind::Schmitt,
                schmitt_signal: SchmittSignal::Uncertainty,
                schmitt_on: 0.6,
                schmitt_off: 0.4,
                ..GateConfig::default()
            }).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            // Latch first, then hover around the band's centre.
            prop_assert_eq!(g.step(1.0, &mut rng).mode, Mode::Slow);
            let modes: Vec<Mode> = noise.iter().map(|n| g.step(0.5 + n, &mut rng).mode).collect();
            prop_assert_eq!(chatter(&modes), 0);
            prop_assert!(modes.iter().all(|&m| m == Mode::Slow));
        }
    }

    #[test]
    fn threshold_selection_and_survival_margin_by_simulation() {
        // Saturate α at 1 with a huge U, then drop U to 0: Slow Mode (α ≥ 0.5 here with τ = 0.5
        // as App. L's threshold) persists for ⌈ln τ / ln β⌉ = 7 steps.
        let mut g = gate(GateKind::Rsca, 0.9, Selection::Threshold);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..400 {
            g.step(100.0, &mut rng);
        }
        assert!((g.alpha() - 1.0).abs() < 1e-12);
        let mut slow_steps = 0;
        loop {
            let s = g.step(-100.0, &mut rng);
            if s.alpha < 0.5 {
                break;
            }
            slow_steps += 1;
        }
        // α_n = 0.9^n: 0.9^6 = 0.531 ≥ 0.5, 0.9^7 = 0.478 < 0.5 → the 7th step leaves.
        assert_eq!(slow_steps + 1, 7);
        assert_eq!(
            crate::metrics::survival_margin_analytic(0.9, 0.5).unwrap(),
            7
        );
    }

    #[test]
    fn first_step_from_alpha_zero() {
        // α_1 = (1 − β)·σ(k(U − τ)): U = 0.5 → σ(0) = 0.5 → α_1 = 0.05 for β = 0.9.
        let mut g = gate(GateKind::Rsca, 0.9, Selection::Threshold);
        let s = g.step(0.5, &mut ChaCha8Rng::seed_from_u64(0));
        assert!((s.alpha_raw - 0.5).abs() < 1e-15);
        assert!((s.alpha - 0.05).abs() < 1e-15);
        assert_eq!(s.mode, Mode::Fast);
    }

    #[test]
    fn adaptive_beta_reduces_inertia_on_shock() {
        let mut g = Gate::new(GateConfig {
            theta_shock: 0.2,
            k_adj: 5.0,
            ..GateConfig::default()
        })
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert_eq!(g.step(0.1, &mut rng).beta_t, 0.9);
        let s = g.step(0.6, &mut rng); // U̇ = 0.5 > 0.2
        assert!((s.beta_t - 0.9 * (-2.5f64).exp()).abs() < 1e-12);
        assert_eq!(g.step(0.65, &mut rng).beta_t, 0.9); // U̇ = 0.05 ≤ θ
    }

    #[test]
    fn baselines_choose_as_documented() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut fast = gate(GateKind::AlwaysFast, 0.9, Selection::Sample);
        let mut slow = gate(GateKind::AlwaysSlow, 0.9, Selection::Sample);
        let mut frozen = gate(GateKind::Frozen, 0.0, Selection::Threshold);
        for _ in 0..10 {
            assert_eq!(fast.step(5.0, &mut rng).mode, Mode::Fast);
            assert_eq!(slow.step(0.0, &mut rng).mode, Mode::Slow);
            let f = frozen.step(5.0, &mut rng);
            assert_eq!((f.mode, f.proposed), (Mode::Fast, Mode::Slow));
        }
        let mut random = Gate::new(GateConfig {
            kind: GateKind::Random,
            random_p: 0.3,
            ..GateConfig::default()
        })
        .unwrap();
        let n = 20_000;
        let slow_count = (0..n)
            .filter(|_| random.step(0.0, &mut rng).mode == Mode::Slow)
            .count();
        let p = slow_count as f64 / n as f64;
        // 5 standard errors of a Binomial(20000, 0.3) proportion ≈ 0.016.
        assert!((p - 0.3).abs() < 0.016, "p = {p}");
    }

    #[test]
    fn sample_selection_uses_alpha_as_probability() {
        // α converges to σ(k(U−τ)) = σ(0) = 0.5 for U = τ: half the steps go to Slow Mode.
        let mut g = gate(GateKind::Rsca, 0.0, Selection::Sample);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = 20_000;
        let slow = (0..n)
            .filter(|_| g.step(0.5, &mut rng).mode == Mode::Slow)
            .count();
        assert!((slow as f64 / n as f64 - 0.5).abs() < 0.018);
    }

    #[test]
    fn bad_configs_are_typed_errors() {
        let bad = |c: GateConfig| Gate::new(c).unwrap_err();
        let d = GateConfig::default;
        assert_eq!(bad(GateConfig { tau: 0.0, ..d() }), GateError::Tau(0.0));
        assert_eq!(bad(GateConfig { tau: -1.0, ..d() }), GateError::Tau(-1.0));
        assert_eq!(bad(GateConfig { beta: 1.5, ..d() }), GateError::Beta(1.5));
        assert!(matches!(
            bad(GateConfig {
                beta: f64::NAN,
                ..d()
            }),
            GateError::Beta(_)
        ));
        assert_eq!(bad(GateConfig { k: 0.0, ..d() }), GateError::Slope(0.0));
        assert!(matches!(
            bad(GateConfig {
                schmitt_on: 0.3,
                schmitt_off: 0.4,
                ..d()
            }),
            GateError::Schmitt { .. }
        ));
        assert_eq!(
            bad(GateConfig {
                random_p: 2.0,
                ..d()
            }),
            GateError::RandomP(2.0)
        );
        for q in [0.0, 1.0, -0.5, 1.5] {
            assert_eq!(
                bad(GateConfig { quantile: q, ..d() }),
                GateError::Quantile(q)
            );
        }
        assert!(matches!(
            bad(GateConfig {
                quantile: f64::NAN,
                ..d()
            }),
            GateError::Quantile(_)
        ));
    }
}
