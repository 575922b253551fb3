//! [project] A session's life as a small state machine: warm-up → distil → calibrate → gate.
//!
//! The paper's agent arrives pre-trained (App. C.7) and gates from its first step. A session of
//! the daemon, and the lab's `--lifecycle daemon`, trains itself first:
//!
//! 1. **Warm-up** (`warmup_steps` > 0): the L-layer (or, for a distilling agent without client
//!    actions, a random policy) acts while transitions are collected; then the ensemble is
//!    fitted on them (inline, or by the host: [`Lifecycle::fitted`]).
//! 2. **Distilling** (`l_layer = "distill"`): CEM plans on every step and the L-layer is
//!    distilled from it in DAgger rounds ([`crate::dagger`]); after the last round
//!    ([`Lifecycle::distilled`]) the distilled MLP is the L-layer.
//! 3. **Calibrating** (a warm-up of its own, `calibration_steps` > 0, nominal calibration and
//!    a gate that reads the signal): the L-layer acts while the gate's signals are recorded;
//!    the nominal reference is then measured on them ([`Lifecycle::calibrated`]).
//! 4. **Gating**: Alg. 1.
//!
//! Stages that do not apply are skipped. The machine knows nothing of models or data: the
//! agent ([`crate::agent::RscaAgent`]) reports the events and asks it which phase it is in,
//! which training a step is due, and whether the gate decides. Its phase is also a function
//! of what has happened ([`Lifecycle::resume`]), so a restored checkpoint resumes in the phase
//! it was taken in without storing it.

use serde::{Deserialize, Serialize};

/// The daemon's default warm-up (`warmup_steps` of a session spec): transitions collected
/// before a session's first fit.
pub const DAEMON_WARMUP_STEPS: usize = 1000;

/// Where an agent is in its life (reported with every decision): the session's own
/// pre-training first (warm-up, distillation, calibration window), then the gate.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// The gate decides (Alg. 1): pre-training is over.
    #[default]
    Gating,
    /// Collecting `warmup_steps` transitions for the first ensemble fit; the L-layer acts (a
    /// distilling agent: the client's action, else a random one).
    Warmup,
    /// [project] Distilling the L-layer from CEM with DAgger rounds ([`crate::dagger`]): CEM
    /// plans every step; it acts in round 0, the L-layer so far in later rounds.
    Distilling,
    /// The calibration window (`calibration_steps`): the L-layer acts while the gate's signals
    /// are recorded for the nominal reference.
    Calibrating,
}

impl Phase {
    /// Every phase, in the order of their wire codes (`Phase::ALL[code]`).
    pub const ALL: [Phase; 4] = [
        Phase::Gating,
        Phase::Warmup,
        Phase::Distilling,
        Phase::Calibrating,
    ];

    /// The wire code (0 gating, 1 warmup, 2 distilling, 3 calibrating).
    pub fn code(self) -> u32 {
        self as u32
    }

    /// The phase of a wire code (`None` for codes ≥ 4).
    pub fn from_code(code: u32) -> Option<Phase> {
        Phase::ALL.get(code as usize).copied()
    }

    /// Its name: `gating`, `warmup`, `distilling`, `calibrating`.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Gating => "gating",
            Phase::Warmup => "warmup",
            Phase::Distilling => "distilling",
            Phase::Calibrating => "calibrating",
        }
    }
}

/// Which stages a life has, fixed when the agent is built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stages {
    /// Transitions collected before the first fit (0: the ensemble arrives fitted).
    pub warmup_steps: usize,
    /// The L-layer is distilled after the fit.
    pub distil: bool,
    /// A calibration window follows (the agent measures its own nominal reference).
    pub calibrate: bool,
}

/// The training a step is due (what [`Lifecycle::training_due`] asks for).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Due {
    /// Nothing this step.
    Nothing,
    /// The warm-up fit: enough transitions are in.
    Fit,
    /// A distillation round, if its data is complete (the distillation decides).
    DistilRound,
    /// An online update of the ensemble (App. C.7, every `train_every` steps).
    Online,
}

/// The state machine: its stages and the phase it is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lifecycle {
    stages: Stages,
    phase: Phase,
}

impl Lifecycle {
    /// A new life: in warm-up unless the ensemble arrives `fitted` (or no warm-up is asked
    /// for), then at the first stage that applies.
    pub fn new(stages: Stages, fitted: bool) -> Lifecycle {
        Lifecycle::resume(stages, fitted, stages.distil, false)
    }

    /// The phase of a life from what has happened: whether the ensemble is fitted, a
    /// distillation is still running, and the calibration window's reference is measured.
    /// [`Lifecycle::new`] is this at the start; a restored agent resumes with it.
    pub fn resume(stages: Stages, fitted: bool, distilling: bool, calibrated: bool) -> Lifecycle {
        let phase = if stages.warmup_steps > 0 && !fitted {
            Phase::Warmup
        } else if stages.distil && distilling {
            Phase::Distilling
        } else if stages.calibrate && !calibrated {
            Phase::Calibrating
        } else {
            Phase::Gating
        };
        Lifecycle { stages, phase }
    }

    /// The phase the next decision is made in.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The stages of this life.
    pub fn stages(&self) -> Stages {
        self.stages
    }

    /// True until the gate decides: the L-layer (or the distillation's CEM) acts.
    pub fn is_warming_up(&self) -> bool {
        self.phase != Phase::Gating
    }

    /// True when the gate's signals are measured at decisions (the calibration window and
    /// the gate itself; not during warm-up or distillation).
    pub fn measures_signals(&self) -> bool {
        matches!(self.phase, Phase::Calibrating | Phase::Gating)
    }

    /// What training step `step` (counted from 1) is due, with `collected` transitions in the
    /// replay: the fit once `warmup_steps` are in; distillation rounds while distilling (no
    /// online update meanwhile: the teacher's model stays the warm-up fit, as in the lab's
    /// pre-training); afterwards an online update every `train_every` steps.
    pub fn training_due(&self, step: u64, collected: usize, train_every: usize) -> Due {
        match self.phase {
            Phase::Warmup if collected >= self.stages.warmup_steps => Due::Fit,
            Phase::Warmup => Due::Nothing,
            Phase::Distilling => Due::DistilRound,
            Phase::Calibrating | Phase::Gating
                if step.is_multiple_of(train_every.max(1) as u64) =>
            {
                Due::Online
            }
            Phase::Calibrating | Phase::Gating => Due::Nothing,
        }
    }

    /// The warm-up fit is in: on to distillation, the calibration window or the gate. Returns
    /// whether it moved (a fit outside warm-up, e.g. a host's refit, changes no phase).
    pub fn fitted(&mut self) -> bool {
        self.leave(Phase::Warmup)
    }

    /// The distillation's last round is installed: on to the calibration window or the gate.
    pub fn distilled(&mut self) -> bool {
        self.leave(Phase::Distilling)
    }

    /// The calibration window's reference is measured: the gate decides from now on.
    pub fn calibrated(&mut self) -> bool {
        self.leave(Phase::Calibrating)
    }

    /// Ends `phase` if the life is in it: on to the first later stage that applies (the
    /// stages run in the order of [`crate::lifecycle`]'s list). Returns whether it moved.
    fn leave(&mut self, phase: Phase) -> bool {
        if self.phase != phase {
            return false;
        }
        let s = self.stages;
        self.phase = match phase {
            Phase::Warmup if s.distil => Phase::Distilling,
            Phase::Warmup | Phase::Distilling if s.calibrate => Phase::Calibrating,
            _ => Phase::Gating,
        };
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn all(warmup_steps: usize, distil: bool, calibrate: bool) -> Stages {
        Stages {
            warmup_steps,
            distil,
            calibrate,
        }
    }

    #[test]
    fn the_daemons_full_life_runs_its_four_phases_in_order() {
        let mut l = Lifecycle::new(all(100, true, true), false);
        assert_eq!(l.phase(), Phase::Warmup);
        assert_eq!(l.training_due(99, 99, 10), Due::Nothing);
        assert_eq!(l.training_due(100, 100, 10), Due::Fit);
        assert!(
            !l.distilled() && !l.calibrated(),
            "events out of order are ignored"
        );
        assert!(l.fitted());
        assert_eq!(l.phase(), Phase::Distilling);
        assert_eq!(l.training_due(110, 110, 10), Due::DistilRound);
        assert!(l.distilled());
        assert_eq!(l.phase(), Phase::Calibrating);
        assert!(!l.measures_signals() || l.is_warming_up());
        assert_eq!(l.training_due(120, 120, 10), Due::Online);
        assert_eq!(l.training_due(121, 121, 10), Due::Nothing);
        assert!(l.calibrated());
        assert_eq!(l.phase(), Phase::Gating);
        assert!(!l.is_warming_up() && l.measures_signals());
        assert!(!l.fitted(), "a refit after warm-up changes no phase");
        assert_eq!(l.phase(), Phase::Gating);
    }

    #[test]
    fn stages_that_do_not_apply_are_skipped() {
        // The paper's pre-trained agent gates at once.
        assert_eq!(
            Lifecycle::new(all(0, false, false), true).phase(),
            Phase::Gating
        );
        // Warm-up, then straight to the gate (calibration = none).
        let mut l = Lifecycle::new(all(10, false, false), false);
        assert!(l.fitted());
        assert_eq!(l.phase(), Phase::Gating);
        // A fitted ensemble and a distillation: distil first.
        assert_eq!(
            Lifecycle::new(all(0, true, true), true).phase(),
            Phase::Distilling
        );
        // Warm-up then calibrate.
        let mut l = Lifecycle::new(all(10, false, true), false);
        assert!(l.fitted());
        assert_eq!(l.phase(), Phase::Calibrating);
    }

    proptest! {
        /// Resuming from the facts of any point of a life gives the phase the machine was in.
        #[test]
        fn resume_agrees_with_the_machine(
            warmup in 0usize..3, distil: bool, calibrate: bool, events in 0usize..4
        ) {
            let stages = all(warmup, distil, calibrate);
            let mut l = Lifecycle::new(stages, false);
            let (mut fitted, mut distilling, mut calibrated) = (warmup == 0, distil, false);
            for e in 0..events {
                match e {
                    0 => { l.fitted(); fitted = true; }
                    1 => { if l.phase() == Phase::Distilling { distilling = false; } l.distilled(); }
                    _ => { if l.phase() == Phase::Calibrating { calibrated = true; } l.calibrated(); }
                }
            }
            let r = Lifecycle::resume(stages, fitted, distilling, calibrated);
            prop_assert_eq!(r.phase(), l.phase());
        }
    }
}
