//! `--lifecycle daemon`: an agent lives through the daemon's session lifecycle (warm-up fit,
//! calibration window, online updates) before the plan, deterministically, and the plan's
//! counts are its own.

mod common;

use common::tiny;
use rsca_core::agent::Phase;
use rsca_lab::config::LabLifecycle;
use rsca_lab::{NoProgress, pretrain};

fn daemon_tiny() -> rsca_lab::SweepConfig {
    let mut c = tiny();
    c.lifecycle = LabLifecycle::Daemon;
    c.agent.warmup_steps = 300;
    c.agent.calibration_steps = 200;
    c
}

#[test]
fn a_session_agent_warms_up_calibrates_itself_and_then_gates() {
    let c = daemon_tiny().resolved().unwrap();
    let pre = pretrain::pretrain(&c, 0).unwrap();
    let env = pretrain::make_env(&c).unwrap();
    let a = pretrain::lab_agent(&c, c.agent.clone(), env.as_ref(), &pre).unwrap();
    assert_eq!(a.phase(), Phase::Gating);
    let n = a.counters();
    // 300 warm-up transitions, then 200 calibration decisions with a measured surprise (the
    // first decision of each episode has none).
    assert!(
        (500..=560).contains(&n.steps),
        "lifecycle took {} steps",
        n.steps
    );
    assert!(a.ensemble().is_fitted());
    assert!(n.online_updates > 0, "online updates run during the window");
    // Its reference and nominal model are its own, not pre-training's.
    let r = a
        .reference_in_force()
        .expect("the window measured a reference");
    assert_ne!(Some(r), pre.ensemble.reference());
    let nominal = a
        .nominal_model()
        .expect("the warm-up fit is the nominal model");
    assert!(!std::ptr::eq(nominal, &*pre.nominal));
    // The pre-trained lifecycle gates at once, around pre-training's models.
    let mut p = c.clone();
    p.lifecycle = LabLifecycle::Pretrained;
    p.agent.warmup_steps = 0;
    let b = pretrain::lab_agent(&p, p.agent.clone(), env.as_ref(), &pre).unwrap();
    assert_eq!((b.phase(), b.counters().steps), (Phase::Gating, 0));
}

#[test]
fn the_daemon_lifecycle_is_deterministic_and_the_plan_counts_only_its_own_decisions() {
    let base = std::env::temp_dir().join(format!("rsca-lifecycle-{}", std::process::id()));
    let (x, y) = (base.join("a"), base.join("b"));
    rsca_lab::sweep::run(&daemon_tiny(), &x, &NoProgress).unwrap();
    rsca_lab::sweep::run(&daemon_tiny(), &y, &NoProgress).unwrap();
    for f in ["summary.json", "levels.csv"] {
        let a = std::fs::read(x.join(f)).unwrap();
        assert!(a == std::fs::read(y.join(f)).unwrap(), "{f} differs");
    }
    let records = rsca_lab::sweep::run_records(&daemon_tiny(), &NoProgress).unwrap();
    for r in &records.main {
        let steps: u64 = r
            .levels
            .iter()
            .flat_map(|l| &l.episodes)
            .map(|e| e.steps as u64)
            .sum();
        // One decision per step (the last observation of an episode gets none): the
        // lifecycle's ~500 decisions before the plan are not the plan's.
        assert_eq!(r.decisions, steps, "plan decisions vs plan steps");
        assert!(r.h_calls <= r.decisions);
    }
    let _ = std::fs::remove_dir_all(&base);
}

/// `rsca experiment adaptation`'s session: the aged one plays exactly `age` more nominal
/// decisions before the change, and both measure a finite error in every window after it.
#[test]
fn an_adaptation_curve_has_every_window_and_ages_by_its_decisions() {
    let c = daemon_tiny().resolved().unwrap();
    let shared = rsca_lab::sweep::Shared::default();
    let fresh = rsca_lab::adaptation::run_one(&c, &shared, 0, 0, 200, 50).unwrap();
    let aged = rsca_lab::adaptation::run_one(&c, &shared, 0, 300, 200, 50).unwrap();
    assert_eq!(
        aged.decisions_at_change - fresh.decisions_at_change,
        300,
        "the age is in decisions"
    );
    for x in [&fresh, &aged] {
        assert_eq!(x.errors.len(), 4);
        assert!(x.errors.iter().all(|e| e.is_finite() && *e >= 0.0), "{x:?}");
        assert!(x.nominal_error.is_finite());
    }
    // The same seed and age: the same curve.
    let again = rsca_lab::adaptation::run_one(&c, &shared, 0, 0, 200, 50).unwrap();
    assert_eq!(again, fresh);
}
