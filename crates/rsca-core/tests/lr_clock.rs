//! The online learning rate's clock (App. C.7's lr_t = lr_0·0.99^(t/100)) counts from the
//! last fit or detected shift, not from the session's birth: a session 200,000 steps old
//! learns a shift exactly as fast as a fresh one.

use rsca_core::ActionSpace;
use rsca_core::agent::{AgentConfig, LrClock, RscaAgent, StepInput, TrainingKind};
use rsca_core::ensemble::{Ensemble, EnsembleConfig, EnsembleScratch};
use rsca_core::gate::{GateConfig, GateKind, Selection};
use rsca_core::policy::{LPolicy, LinearPolicy};
use rsca_core::uncertainty::{Calibration, Signal};

const NEAR: [f32; 4] = [0.01, 0.0, 0.01, 0.0];
const FAR: [f32; 4] = [40.0, -40.0, 40.0, -40.0];

fn ensemble() -> Ensemble {
    Ensemble::new(
        4,
        ActionSpace::Discrete { n: 2 },
        false,
        EnsembleConfig::default(),
    )
    .unwrap()
}

/// An agent whose gate fires exactly when the state moves from NEAR to FAR: τ between the
/// (untrained) members' disagreement at the two, a steep sigmoid, the host trains.
fn agent(clock: LrClock) -> RscaAgent {
    let ens = ensemble();
    let mut s = EnsembleScratch::new();
    let cands = [0.0, 1.0];
    let (near, far) = (
        ens.uncertainty(&NEAR, &cands, 2, &mut s),
        ens.uncertainty(&FAR, &cands, 2, &mut s),
    );
    assert!(
        far > 10.0 * near,
        "random members disagree more far out: {near} {far}"
    );
    let gate = GateConfig {
        kind: GateKind::Rsca,
        tau: (near * far).sqrt(),
        k: 100.0 / far,
        selection: Selection::Threshold,
        signal: Signal::Disagreement,
        calibration: Calibration::None,
        ..GateConfig::default()
    };
    let cfg = AgentConfig {
        gate,
        online_training: false,
        lr_clock: clock,
        planner: rsca_core::planner::CemConfig {
            samples: 12,
            elites: 2,
            iterations: 1,
            horizon: 2,
            tail: 1,
            policy_prior: 1,
            ..Default::default()
        },
        ..AgentConfig::default()
    };
    let space = ActionSpace::Discrete { n: 2 };
    let pol = LinearPolicy::new(vec![0.0; 8], vec![0.0, 1.0], 4, space.clone()).unwrap();
    RscaAgent::new(cfg, 4, space, ens, LPolicy::Linear(pol)).unwrap()
}

fn step(a: &mut RscaAgent, obs: &[f32]) -> rsca_core::agent::Decision {
    a.step(&StepInput {
        obs,
        reward: 1.0,
        terminated: false,
        truncated: false,
        difficulty: 1.0,
        client_action: None,
    })
    .unwrap()
}

/// Steps at FAR until the gate has detected the shift (α through 0.5); returns the steps.
fn until_detected(a: &mut RscaAgent) -> usize {
    for i in 1..=100 {
        let before = a.gate().alpha();
        let d = step(a, &FAR);
        if before < 0.5 && d.alpha >= 0.5 {
            return i;
        }
    }
    panic!("the shift was never detected");
}

#[test]
fn an_old_sessions_learning_rate_after_a_shift_is_a_fresh_ones() {
    let mut old = agent(LrClock::Shift);
    old.reset(&NEAR, None).unwrap();
    for _ in 0..200_000 {
        step(&mut old, &NEAR);
    }
    assert_eq!(old.counters().steps, 200_000);
    assert!(old.gate().alpha() < 0.5, "no false detection at NEAR");
    // Before the shift the clock has run the whole life (nothing was detected, no fit).
    assert_eq!(old.lr_clock(), 200_000);
    let mut fresh = agent(LrClock::Shift);
    fresh.reset(&NEAR, None).unwrap();
    // α may sit at a different level in the two before the shift, so the detections may
    // take different numbers of steps; each restarts its clock.
    until_detected(&mut old);
    until_detected(&mut fresh);
    assert_eq!(old.lr_clock(), 0);
    assert_eq!(fresh.lr_clock(), 0);
    // An update asked for before the shift (and never taken here) is superseded by the
    // next one; drop it.
    old.take_training_job();
    fresh.take_training_job();
    // From there both clocks, and so both learning rates, run in step: after i more steps
    // both read i, and every online update either asks for carries that t.
    for i in 1..=50u64 {
        for a in [&mut old, &mut fresh] {
            step(a, &FAR);
            assert_eq!(a.lr_clock(), i);
            if let Some(job) = a.take_training_job()
                && let TrainingKind::Online { t } = job.kind
            {
                assert_eq!(t, i);
            }
        }
    }
    let lr = |t: u64| ensemble().online_lr(t);
    assert_eq!(lr(old.lr_clock()), lr(fresh.lr_clock()));
    // The paper's clock would have left the old session at 0.99^2000 ≈ 2e-9 of lr_0.
    let mut paper = agent(LrClock::Session);
    paper.reset(&NEAR, None).unwrap();
    for _ in 0..20_000 {
        step(&mut paper, &NEAR);
    }
    until_detected(&mut paper);
    assert!(paper.lr_clock() > 20_000);
    assert!(lr(paper.lr_clock()) < 0.14 * lr(0));
}
