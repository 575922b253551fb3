//! The gate-input flags shared by `rsca sweep` and `rsca experiment`: which signal the gate
//! reads, its calibration and reference quantile, the episode probe, and `--paper-gate` for the paper's
//! configuration in one flag.

use clap::{Args, ValueEnum};
use rsca_core::gate::{GateConfig, Selection};
use rsca_core::uncertainty::{Calibration, Signal};

/// `--signal`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SignalArg {
    /// Eq. 6: the members' disagreement (the paper's)
    Disagreement,
    /// the median of the last 15 transitions' standardised residuals
    Surprise,
    /// both, each calibrated; either one fires the gate
    Combined,
    /// a CUSUM on the log of the one-step surprise, its threshold set by a false-alarm budget
    Cusum,
}

/// `--calibration`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum CalibrationArg {
    /// the paper's absolute τ
    None,
    /// τ at the reference quantile of held-out nominal transitions
    Nominal,
}

/// `--selection`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SelectionArg {
    /// Slow Mode with probability α (Alg. 1)
    Sample,
    /// Slow Mode iff α ≥ 0.5 (§3.1)
    Threshold,
}

impl From<SelectionArg> for Selection {
    fn from(s: SelectionArg) -> Self {
        match s {
            SelectionArg::Sample => Selection::Sample,
            SelectionArg::Threshold => Selection::Threshold,
        }
    }
}

/// The gate-input flags (defaults: the project's, `GateConfig::default()`).
#[derive(Args, Clone, Debug, Default)]
pub struct GateInputArgs {
    /// The gate's signal [default: the project default, see `rsca sweep --print-config`].
    #[arg(long, value_enum)]
    pub signal: Option<SignalArg>,
    /// How the signal is scaled before it meets τ.
    #[arg(long, value_enum)]
    pub calibration: Option<CalibrationArg>,
    /// Reference quantile q ∈ (0, 1) of nominal calibration.
    #[arg(long)]
    pub quantile: Option<f64>,
    /// Start each episode's gate afresh (α = 0, S at its nominal median) so the L-layer acts
    /// until the episode's own transitions call for the planner [default: true; the paper's:
    /// false].
    #[arg(long, value_name = "BOOL")]
    pub episode_probe: Option<bool>,
    /// The paper's gate input: disagreement, no calibration, sampled selection, no episode
    /// probe (the flags above override parts of it).
    #[arg(long)]
    pub paper_gate: bool,
}

impl GateInputArgs {
    /// Applies the flags to `g` (`--paper-gate` first, then the single flags).
    pub fn apply(&self, g: &mut GateConfig) {
        if self.paper_gate {
            g.adopt_paper_input();
        }
        if let Some(s) = self.signal {
            g.signal = match s {
                SignalArg::Disagreement => Signal::Disagreement,
                SignalArg::Surprise => Signal::Surprise,
                SignalArg::Combined => Signal::Combined,
                SignalArg::Cusum => Signal::Cusum,
            };
        }
        if let Some(c) = self.calibration {
            g.calibration = match c {
                CalibrationArg::None => Calibration::None,
                CalibrationArg::Nominal => Calibration::Nominal,
            };
        }
        if let Some(q) = self.quantile {
            g.quantile = q;
        }
        if let Some(p) = self.episode_probe {
            g.episode_probe = p;
        }
    }
}
