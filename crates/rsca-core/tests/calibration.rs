//! The gate's signals end to end: nominal calibration puts the reference quantile at τ whatever
//! the environment's units, surprise sees a change of the dynamics at the states the ensemble
//! knows (where disagreement cannot), and the reference survives a checkpoint round trip.

use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rsca_core::ActionSpace;
use rsca_core::agent::{AgentConfig, AgentState, Phase, RscaAgent, StepInput};
use rsca_core::ensemble::{Ensemble, EnsembleConfig, EnsembleScratch, UncertaintySpace};
use rsca_core::gate::{GateConfig, GateKind, sigmoid};
use rsca_core::policy::LPolicy;
use rsca_core::replay::Replay;
use rsca_core::spec::Mode;
use rsca_core::uncertainty::{
    Calibration, Calibrator, Candidates, SURPRISE_WINDOW, Scales, Signal, SurpriseWindow, Trigger,
    quantile,
};

/// A damped oscillator with a push: x' = x + dt·v, v' = v + dt·(−x − 0.2v + gain·(a − ½)),
/// in units scaled by `unit` (positions and velocities both), a ∈ {0, 1}.
fn step(s: [f32; 2], a: f32, gain: f32, unit: f32) -> [f32; 2] {
    let (x, v) = (s[0] / unit, s[1] / unit);
    let dt = 0.05;
    let nx = x + dt * v;
    let nv = v + dt * (-x - 0.2 * v + gain * (a - 0.5));
    [nx * unit, nv * unit]
}

fn data(n: usize, gain: f32, unit: f32, seed: u64) -> Replay {
    let mut r = Replay::new(n, 2, 1).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..n {
        let s = [
            rng.random_range(-1.0..1.0f32) * unit,
            rng.random_range(-1.0..1.0f32) * unit,
        ];
        let a = rng.random_range(0..2) as f32;
        r.push(&s, &[a], &step(s, a, gain, unit), 0.0, false, 1.0)
            .unwrap();
    }
    r
}

fn ensemble_cfg(space: UncertaintySpace) -> EnsembleConfig {
    EnsembleConfig {
        max_epochs: 25,
        hidden: vec![32, 32],
        lr: 3e-3,
        uncertainty_space: space,
        ..EnsembleConfig::default()
    }
}

fn candidates() -> Candidates {
    AgentConfig::default().candidates()
}

fn fitted(unit: f32, space: UncertaintySpace) -> (Ensemble, Replay) {
    let d = data(2000, 1.0, unit, 1);
    let mut e = Ensemble::new(
        2,
        ActionSpace::Discrete { n: 2 },
        false,
        ensemble_cfg(space),
    )
    .unwrap();
    e.fit(&d).unwrap();
    let r = Calibrator::new(LPolicy::Client, candidates(), 0)
        .reference(&e, &d)
        .unwrap();
    e.set_reference(r).unwrap();
    (e, d)
}

fn nominal_gate(signal: Signal, q: f64) -> GateConfig {
    GateConfig {
        signal,
        calibration: Calibration::Nominal,
        quantile: q,
        ..GateConfig::default()
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 6, .. ProptestConfig::default() })]

    /// Whatever the units (×10⁻³ … ×10³) and whichever space U is measured in, the calibrated
    /// gate input of each signal is ≤ τ on a fraction q of the held-out nominal transitions
    /// (within one sample).
    #[test]
    fn calibration_puts_the_nominal_quantile_at_tau(
        log_unit in -3.0f64..3.0,
        raw in any::<bool>(),
        q in prop_oneof![Just(0.9), Just(0.99)],
    ) {
        let unit = 10f64.powf(log_unit) as f32;
        let space = if raw { UncertaintySpace::Raw } else { UncertaintySpace::Standardized };
        let (e, d) = fitted(unit, space);
        let mut rows = e.validation_rows(d.len()).unwrap();
        rows.sort_unstable();
        let n = rows.len();
        prop_assert_eq!(n, 200);
        for signal in [Signal::Disagreement, Signal::Surprise] {
            let gate = nominal_gate(signal, q);
            let scales = Scales::new(&gate, e.reference());
            let mut scratch = EnsembleScratch::new();
            // S is the median of a window rolled over the held-out transitions in order; the
            // reference counts full windows only.
            let mut window = SurpriseWindow::default();
            let inputs: Vec<f64> = rows
                .iter()
                .enumerate()
                .filter_map(|(j, &i)| {
                    let t = d.get(i).unwrap();
                    let sig = e.signals(t.obs, &[0.0, 1.0], 2, Some((t.obs, t.action, t.next_obs)), &mut scratch);
                    let s = window.push(sig.surprise.unwrap());
                    let (x, _) = scales.gate_input(signal, sig.disagreement, s, 0.0);
                    (signal == Signal::Disagreement || j + 1 >= SURPRISE_WINDOW).then_some(x)
                })
                .collect();
            // A window's median repeats from one window to the next, so S has ties: the
            // quantile lies between the share strictly below τ and the share at or below it.
            let m = inputs.len() as f64;
            let at_most = inputs.iter().filter(|&&x| x <= gate.tau * (1.0 + 1e-6)).count() as f64 / m;
            let below = inputs.iter().filter(|&&x| x < gate.tau * (1.0 - 1e-6)).count() as f64 / m;
            prop_assert!(below <= q + 1.0 / m + 1e-9 && at_most >= q - 1.0 / m - 1e-9,
                "{signal:?}: {below} < τ, {at_most} ≤ τ, q = {q}");
        }
    }

    /// With units that are powers of two every standardised number is the same bit for bit,
    /// so the calibrated gate input of a state is the same at any unit, while the raw
    /// disagreement moves with the units (each variance × σ²: unit²).
    #[test]
    fn the_calibrated_input_does_not_depend_on_the_units(k in -10i32..10, raw in any::<bool>()) {
        let unit = 2f32.powi(k);
        let space = if raw { UncertaintySpace::Raw } else { UncertaintySpace::Standardized };
        let gate = nominal_gate(Signal::Combined, 0.99);
        let input = |unit: f32| {
            let (e, _) = fitted(unit, space);
            let s = [0.3 * unit, -0.2 * unit];
            let sig = e.signals(&s, &[0.0, 1.0], 2, Some((&s, &[1.0], &step(s, 1.2, 1.0, unit))), &mut EnsembleScratch::new());
            let sc = Scales::new(&gate, e.reference());
            (
                sc.gate_input(Signal::Disagreement, sig.disagreement, 0.0, 0.0).0,
                sc.gate_input(Signal::Surprise, 0.0, sig.surprise.unwrap(), 0.0).0,
                sig.disagreement,
            )
        };
        let (xd, xs, d) = input(unit);
        let (xd1, xs1, d1) = input(1.0);
        prop_assert!((xd / xd1 - 1.0).abs() < 1e-9, "calibrated D {xd} at unit {unit} vs {xd1}");
        prop_assert!((xs / xs1 - 1.0).abs() < 1e-9, "calibrated S {xs} at unit {unit} vs {xs1}");
        let want = if raw { (unit as f64).powi(2) } else { 1.0 };
        prop_assert!((d / d1 / want - 1.0).abs() < 1e-9, "D ratio {} vs {want}", d / d1);
    }
}

#[test]
fn surprise_sees_changed_dynamics_that_disagreement_cannot() {
    let (e, _) = fitted(1.0, UncertaintySpace::Standardized);
    let r = e.reference().unwrap();
    let q99 = r.surprise_quantile(0.99);
    // S is a normalised innovation: about 1 at nominal.
    let median = rsca_core::uncertainty::quantile(&r.surprise, 0.5);
    assert!((0.3..1.5).contains(&median), "median S at nominal {median}");
    let shifted = data(500, 1.5, 1.0, 7);
    let mut scratch = EnsembleScratch::new();
    let (mut fired, mut same_d) = (0, 0);
    for i in 0..shifted.len() {
        let t = shifted.get(i).unwrap();
        let sig = e.signals(
            t.obs,
            &[0.0, 1.0],
            2,
            Some((t.obs, t.action, t.next_obs)),
            &mut scratch,
        );
        fired += usize::from(sig.surprise.unwrap() > q99);
        // D depends on the state and the candidates only, never on what happened.
        let d = e.uncertainty(t.obs, &[0.0, 1.0], 2, &mut scratch);
        same_d += usize::from(d == sig.disagreement);
    }
    assert_eq!(same_d, shifted.len());
    // The push is 50 % stronger: Δv moves by 0.025·|a − ½|·0.5, far above the model's error.
    assert!(
        fired as f64 > 0.9 * shifted.len() as f64,
        "{fired} of {} shifted transitions above the nominal q99 {q99}",
        shifted.len()
    );
}

/// An unfitted ensemble for the `learned` task (2 observations have no built-in task).
fn learned_ensemble() -> Ensemble {
    let cfg = ensemble_cfg(UncertaintySpace::Standardized);
    Ensemble::new(2, ActionSpace::Discrete { n: 2 }, true, cfg).unwrap()
}

fn agent_config(gate: GateConfig) -> AgentConfig {
    AgentConfig {
        gate,
        warmup_steps: 400,
        // The validation split's reference at once (the window has its own test).
        calibration_steps: 0,
        task: rsca_core::task::Task::Learned,
        ..AgentConfig::default()
    }
}

fn agent(gate: GateConfig) -> RscaAgent {
    let space = ActionSpace::Discrete { n: 2 };
    RscaAgent::new(
        agent_config(gate),
        2,
        space,
        learned_ensemble(),
        LPolicy::Client,
    )
    .unwrap()
}

/// One oscillator step at `gain` under the agent's action `a_t`, a random client action beside
/// it: the new state and the agent's decision (the episode ends past |x| = 1).
fn oscillate(
    a: &mut RscaAgent,
    s: [f32; 2],
    a_t: f32,
    gain: f32,
    rng: &mut ChaCha8Rng,
) -> ([f32; 2], rsca_core::agent::Decision) {
    let s = step(s, a_t, gain, 1.0);
    let d = a
        .step(&StepInput {
            obs: &s,
            reward: 0.0,
            terminated: s[0].abs() > 1.0,
            truncated: false,
            difficulty: gain as f64,
            client_action: Some(&[rng.random_range(0..2) as f32]),
        })
        .unwrap();
    (s, d)
}

/// Plays the oscillator with random client actions (the agent's action is what moves it);
/// the push's gain doubles from step `shift_at` on.
fn play(a: &mut RscaAgent, steps: usize, shift_at: usize, seed: u64) -> Vec<(f64, f64, Trigger)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s = [0.5f32, 0.0];
    let mut d = a.reset(&s, Some(&[rng.random_range(0..2) as f32])).unwrap();
    let mut out = vec![];
    for t in 0..steps {
        let gain = if t >= shift_at { 2.0 } else { 1.0 };
        (s, d) = oscillate(a, s, d.action()[0], gain, &mut rng);
        if d.done {
            s = [rng.random_range(-0.5..0.5), 0.0];
            d = a.reset(&s, Some(&[rng.random_range(0..2) as f32])).unwrap();
        }
        if !d.warming_up {
            out.push((d.surprise, d.signal, d.trigger));
        }
    }
    out
}

#[test]
fn the_warm_up_fit_calibrates_and_the_gate_reads_the_calibrated_surprise() {
    // 2000 warm-up transitions: a validation split of 200, since S's median over a window
    // needs more held-out transitions than a one-step quantile to place its tail.
    let cfg = AgentConfig {
        warmup_steps: 2000,
        ..agent_config(nominal_gate(Signal::Surprise, 0.99))
    };
    let space = ActionSpace::Discrete { n: 2 };
    let mut a = RscaAgent::new(cfg, 2, space, learned_ensemble(), LPolicy::Client).unwrap();
    assert_eq!(
        a.scales(),
        Scales::ONE,
        "nothing to calibrate with before the fit"
    );
    let trace = play(&mut a, 3000, 2600, 3);
    let r = a
        .ensemble()
        .reference()
        .expect("the warm-up fit measured a reference");
    assert_eq!(r.transitions, 200, "10 % of the 2000 warm-up transitions");
    let c = a.scales().surprise;
    assert!((c - 0.5 / r.surprise_quantile(0.99)).abs() < 1e-12);
    for &(s, x, trig) in &trace {
        assert_eq!(trig, Trigger::Surprise);
        assert!((x - c * s).abs() <= 1e-12 * x.abs().max(1.0));
    }
    // Nominal steps mostly below τ, shifted steps (the push doubled) mostly above.
    let (nominal, shifted) = trace.split_at(600);
    let above = |v: &[(f64, f64, Trigger)]| {
        v.iter().filter(|(_, x, _)| *x > 0.5).count() as f64 / v.len() as f64
    };
    assert!(above(nominal) < 0.1, "nominal above τ: {}", above(nominal));
    assert!(
        above(&shifted[20..]) > 0.5,
        "shifted above τ: {}",
        above(&shifted[20..])
    );
}

#[test]
fn the_cusum_gate_reads_tau_times_g_over_h_and_fires_on_the_shift_only() {
    let cfg = AgentConfig {
        warmup_steps: 2000,
        ..agent_config(nominal_gate(Signal::Cusum, 0.99))
    };
    let space = ActionSpace::Discrete { n: 2 };
    let mut a = RscaAgent::new(cfg, 2, space, learned_ensemble(), LPolicy::Client).unwrap();
    assert_eq!(
        a.cusum(),
        None,
        "no test before the warm-up fit's reference"
    );
    let trace = play(&mut a, 3000, 2600, 5);
    assert!(trace.iter().all(|t| t.2 == Trigger::Cusum));
    // The last decision's input is τ·G/h of the statistic it left behind.
    let (g, h) = a.cusum().expect("the reference carries the test");
    let last = trace.last().unwrap().1;
    assert!((last - 0.5 * g / h).abs() <= 1e-12, "{last} vs τ·{g}/{h}");
    let trace: Vec<f64> = trace.iter().map(|t| t.1).collect();
    let r = a.ensemble().reference().unwrap().cusum.unwrap();
    assert_eq!(r.transitions, 200);
    // At nominal the budget (1 decision in 10,000) leaves the input below τ; after the push
    // doubles, the test accumulates evidence and stays over τ.
    let (nominal, shifted) = trace.split_at(600);
    let above = |v: &[f64]| v.iter().filter(|&&x| x >= 0.5).count() as f64 / v.len() as f64;
    assert!(
        above(nominal) < 0.02,
        "nominal at or over τ: {}",
        above(nominal)
    );
    assert!(
        above(&shifted[20..]) > 0.8,
        "shifted: {}",
        above(&shifted[20..])
    );
}

/// `(warming_up, surprise, gate input)` of every decision.
fn play_flags(a: &mut RscaAgent, steps: usize, seed: u64) -> Vec<(bool, f64, f64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s = [0.5f32, 0.0];
    let mut d = a.reset(&s, Some(&[1.0])).unwrap();
    let mut out = vec![];
    for _ in 0..steps {
        s = step(s, d.action()[0], 1.0, 1.0);
        d = a
            .step(&StepInput {
                obs: &s,
                reward: 0.0,
                terminated: false,
                truncated: false,
                difficulty: 1.0,
                client_action: Some(&[rng.random_range(0..2) as f32]),
            })
            .unwrap();
        out.push((d.warming_up, d.surprise, d.signal));
    }
    out
}

#[test]
fn the_calibration_window_measures_the_reference_on_the_decisions_after_the_fit() {
    let cfg = AgentConfig {
        calibration_steps: 300,
        ..agent_config(nominal_gate(Signal::Surprise, 0.99))
    };
    let space = ActionSpace::Discrete { n: 2 };
    let mut a = RscaAgent::new(cfg, 2, space, learned_ensemble(), LPolicy::Client).unwrap();
    let trace = play_flags(&mut a, 1200, 4);
    // Warm-up (400 transitions, the fit on the 400th), then 300 recorded decisions in which
    // the L-layer acts, then gating.
    let warm = trace.iter().take_while(|t| t.0).count();
    assert_eq!(
        warm,
        400 + 300 - 1,
        "the fit's step and 299 more record the first 300"
    );
    assert!(trace[warm..].iter().all(|t| !t.0));
    let own = a.reference_in_force().unwrap();
    assert_eq!(own.transitions, 300);
    let val = a.ensemble().reference().unwrap();
    assert_eq!(
        val.transitions, 40,
        "the fit's validation split is the provisional one"
    );
    assert_ne!(own, val);
    // The gate reads the surprise calibrated with the window's reference.
    let c = a.scales().surprise;
    assert!((c - 0.5 / own.surprise_quantile(0.99)).abs() < 1e-12);
    for t in &trace[warm..] {
        assert!((t.2 - c * t.1).abs() <= 1e-12 * t.2.abs().max(1.0));
    }
    // It survives a checkpoint round trip mid-window and after it.
    let state = a.snapshot();
    let back: AgentState = postcard::from_bytes(&postcard::to_allocvec(&state).unwrap()).unwrap();
    assert_eq!(
        RscaAgent::restore(back).unwrap().reference_in_force(),
        Some(own)
    );
    let mut b = RscaAgent::new(
        AgentConfig {
            calibration_steps: 300,
            ..agent_config(nominal_gate(Signal::Surprise, 0.99))
        },
        2,
        ActionSpace::Discrete { n: 2 },
        learned_ensemble(),
        LPolicy::Client,
    )
    .unwrap();
    play_flags(&mut b, 500, 4);
    let mid = b.snapshot();
    assert_eq!(mid.calibration_disagreement.len(), 101);
    let mut c2 = RscaAgent::restore(mid).unwrap();
    assert_eq!(play_flags(&mut b, 700, 5), play_flags(&mut c2, 700, 5));
}

#[test]
fn a_shift_inside_the_calibration_window_stays_out_of_the_reference() {
    let new = || {
        let cfg = AgentConfig {
            calibration_steps: 2000,
            ..agent_config(nominal_gate(Signal::Surprise, 0.99))
        };
        RscaAgent::new(
            cfg,
            2,
            ActionSpace::Discrete { n: 2 },
            learned_ensemble(),
            LPolicy::Client,
        )
        .unwrap()
    };
    // Nominal throughout: the window is whole.
    let mut calm = new();
    play(&mut calm, 2600, usize::MAX, 6);
    assert_eq!(calm.counters().calibration_drifts, 0);
    assert_eq!(calm.take_calibration_drift(), None);
    assert_eq!(calm.reference_in_force().unwrap().transitions, 2000);
    // The push doubles three quarters into the window (warm-up 400, window 400..2400) and
    // stays doubled: the reference is measured on the decisions before the change point
    // (within a block of it), and the gate fires on the shift.
    let mut moved = new();
    let trace = play(&mut moved, 3000, 1900, 6);
    assert_eq!(moved.counters().calibration_drifts, 1);
    let d = moved
        .take_calibration_drift()
        .expect("the drift is reported once");
    assert!(d.size >= 2.0 && d.separation >= 3.0, "{d:?}");
    assert!(d.at.abs_diff(1500) <= 2000 / 8, "{d:?}");
    assert_eq!(moved.take_calibration_drift(), None);
    assert_eq!(moved.reference_in_force().unwrap().transitions, d.at);
    let above = trace.iter().filter(|(_, x, _)| *x > 0.5).count() as f64 / trace.len() as f64;
    assert!(above > 0.5, "after the window, shifted, above τ: {above}");
}

#[test]
fn a_fitted_ensemble_without_reference_is_refused_under_nominal_calibration() {
    let space = ActionSpace::Discrete { n: 2 };
    let mut e = learned_ensemble();
    e.fit(&data(500, 1.0, 1.0, 2)).unwrap();
    let cfg = agent_config(nominal_gate(Signal::Combined, 0.99));
    let err = RscaAgent::new(cfg.clone(), 2, space.clone(), e.clone(), LPolicy::Client)
        .unwrap_err()
        .to_string();
    assert!(err.contains("nominal"), "{err}");
    // The paper's configuration does not need one.
    let paper = AgentConfig {
        gate: GateConfig::paper(),
        ..cfg
    };
    assert!(RscaAgent::new(paper, 2, space, e, LPolicy::Client).is_ok());
}

#[test]
fn a_checkpoint_round_trip_keeps_the_reference_and_the_decisions() {
    let mut a = agent(nominal_gate(Signal::Combined, 0.95));
    play(&mut a, 700, usize::MAX, 5);
    let state = a.snapshot();
    let bytes = postcard::to_allocvec(&state).unwrap();
    let back: AgentState = postcard::from_bytes(&bytes).unwrap();
    assert_eq!(back, state);
    assert_eq!(back.ensemble.reference(), a.ensemble().reference());
    assert!(
        state.nominal_model.is_some(),
        "online learning moved the ensemble away from the nominal model, which travels along"
    );
    let mut b = RscaAgent::restore(back).unwrap();
    assert_eq!(b.scales(), a.scales());
    assert_eq!(b.nominal_model(), a.nominal_model());
    // The same inputs give the same decisions, surprise and trigger included.
    let ta = play_on(&mut a, 9);
    let tb = play_on(&mut b, 9);
    assert_eq!(ta, tb);
}

fn play_on(a: &mut RscaAgent, seed: u64) -> Vec<(u64, u64, Trigger, u64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s = [0.1f32, 0.0];
    let act = [1.0f32];
    a.reset(&s, Some(&act)).unwrap();
    (0..100)
        .map(|_| {
            s = step(s, act[0], 1.0, 1.0);
            let act = [rng.random_range(0..2) as f32];
            let d = a
                .step(&StepInput {
                    obs: &s,
                    reward: 0.0,
                    terminated: false,
                    truncated: false,
                    difficulty: 1.0,
                    client_action: Some(&act),
                })
                .unwrap();
            (
                d.surprise.to_bits(),
                d.signal.to_bits(),
                d.trigger,
                d.alpha.to_bits(),
            )
        })
        .collect()
}

#[test]
fn surprise_is_measured_against_the_nominal_model_while_the_ensemble_learns() {
    let mut a = agent(nominal_gate(Signal::Surprise, 0.99));
    assert!(a.nominal_model().is_none(), "nothing fitted yet");
    play(&mut a, 400, usize::MAX, 7);
    let fitted = a
        .nominal_model()
        .expect("the warm-up fit is the nominal model")
        .clone();
    assert_eq!(fitted.reference(), a.ensemble().reference());
    // A long run in a changed world (the push doubled): online learning moves the ensemble
    // towards it, the nominal model stays as fitted, and S, measured against it, stays up.
    let trace = play(&mut a, 3000, 0, 8);
    assert!(a.ensemble().online_updates() > 0);
    assert_ne!(a.ensemble(), &fitted, "the ensemble learned online");
    assert_eq!(
        a.nominal_model(),
        Some(&fitted),
        "the nominal model did not"
    );
    let late = &trace[trace.len() - 500..];
    let above = late.iter().filter(|t| t.1 > 0.5).count() as f64 / late.len() as f64;
    assert!(above > 0.5, "late shifted steps above τ: {above}");
    // S is the nominal model's: its one-step residual on a transition, through the window.
    let (s0, a0) = ([0.2f32, 0.1], [1.0f32]);
    let s1 = step(s0, a0[0], 2.0, 1.0);
    let mut scratch = EnsembleScratch::new();
    let frozen = fitted
        .signals(&s1, &[], 0, Some((&s0, &a0, &s1)), &mut scratch)
        .surprise
        .unwrap();
    let learned = a
        .ensemble()
        .signals(&s1, &[], 0, Some((&s0, &a0, &s1)), &mut scratch)
        .surprise
        .unwrap();
    assert!(
        frozen > learned,
        "the learning ensemble has caught up: {frozen} vs {learned}"
    );
}

#[test]
fn a_gate_that_ignores_the_signal_opens_no_calibration_window() {
    for kind in [GateKind::AlwaysSlow, GateKind::AlwaysFast, GateKind::Random] {
        let cfg = AgentConfig {
            calibration_steps: 300,
            ..agent_config(GateConfig {
                kind,
                ..nominal_gate(Signal::Surprise, 0.99)
            })
        };
        let space = ActionSpace::Discrete { n: 2 };
        let mut a = RscaAgent::new(cfg, 2, space, learned_ensemble(), LPolicy::Client).unwrap();
        let trace = play_flags(&mut a, 500, 4);
        // The warm-up alone: 400 transitions, the fit on the 400th.
        let warm = trace.iter().take_while(|t| t.0).count();
        assert_eq!(warm, 400 - 1, "{kind:?}");
        assert!(a.reference_in_force().is_some_and(|r| r.transitions == 40));
    }
}

/// A learned-reward ensemble fitted on the oscillator with push `gain`, its reference measured
/// on its own data.
fn fitted_learned(gain: f32) -> Ensemble {
    let d = data(2000, gain, 1.0, 3);
    let mut e = learned_ensemble();
    e.fit(&d).unwrap();
    let r = Calibrator::new(LPolicy::Client, candidates(), 0)
        .reference(&e, &d)
        .unwrap();
    e.set_reference(r).unwrap();
    e
}

fn lab_agent(ensemble: &Ensemble) -> RscaAgent {
    let cfg = AgentConfig {
        warmup_steps: 0,
        ..agent_config(nominal_gate(Signal::Surprise, 0.99))
    };
    let space = ActionSpace::Discrete { n: 2 };
    RscaAgent::new(cfg, 2, space, ensemble.clone(), LPolicy::Client).unwrap()
}

#[test]
fn a_nominal_model_fitted_apart_is_what_the_surprise_reads() {
    // The learning ensemble knows the push at gain 1; the world (and the model given as the
    // nominal one) has gain 2. S against the learning ensemble is high, against the given
    // nominal model it is about what a fit's own held-out data shows.
    let learning = fitted_learned(1.0);
    let nominal = std::sync::Arc::new(fitted_learned(2.0));
    let mut own = lab_agent(&learning);
    let mut apart = lab_agent(&learning);
    apart.set_nominal_model(nominal.clone()).unwrap();
    assert_eq!(apart.nominal_model(), Some(&*nominal));
    let median = |a: &mut RscaAgent| {
        let mut s: Vec<f64> = play(a, 600, 0, 11).iter().skip(100).map(|t| t.0).collect();
        s.sort_by(f64::total_cmp);
        s[s.len() / 2]
    };
    let (s_own, s_apart) = (median(&mut own), median(&mut apart));
    let q99 = nominal.reference().unwrap().surprise_quantile(0.99);
    assert!(
        s_apart < q99,
        "S against the gain-2 model {s_apart} vs its q99 {q99}"
    );
    assert!(
        s_own > 3.0 * s_apart,
        "S against the gain-1 ensemble {s_own} vs the gain-2 model {s_apart}"
    );
    // And it travels through a checkpoint.
    let state = apart.snapshot();
    assert_eq!(state.nominal_model.as_ref(), Some(&*nominal));
    let b = RscaAgent::restore(state).unwrap();
    assert_eq!(b.nominal_model(), Some(&*nominal));
}

#[test]
fn a_nominal_model_of_another_shape_or_without_reference_is_refused() {
    let learning = fitted_learned(1.0);
    let mut a = lab_agent(&learning);
    let unfitted = std::sync::Arc::new(learned_ensemble());
    let other_shape = std::sync::Arc::new(
        Ensemble::new(
            3,
            ActionSpace::Discrete { n: 2 },
            true,
            ensemble_cfg(UncertaintySpace::Standardized),
        )
        .unwrap(),
    );
    for bad in [unfitted, other_shape] {
        let err = a.set_nominal_model(bad.clone()).unwrap_err();
        assert!(
            matches!(err, rsca_core::agent::AgentError::Config(_)),
            "{err:?}"
        );
        // The same model inside a checkpoint is refused by restore, with the same error.
        let mut state = a.snapshot();
        state.nominal_model = Some((*bad).clone());
        let Err(err) = RscaAgent::restore(state) else {
            panic!("restored")
        };
        assert!(
            matches!(err, rsca_core::agent::AgentError::Config(_)),
            "{err:?}"
        );
    }
    assert_eq!(
        a.nominal_model(),
        Some(&learning),
        "the refusals changed nothing"
    );
}

#[test]
fn a_checkpoint_with_a_malformed_surprise_window_is_refused() {
    let learning = fitted_learned(1.0);
    let a = lab_agent(&learning);
    // postcard: 15 f64 values, then the length and the next slot as varints.
    let mut bytes = vec![0u8; 8 * SURPRISE_WINDOW];
    bytes.extend([99, 0]);
    let window: SurpriseWindow = postcard::from_bytes(&bytes).unwrap();
    assert!(!window.is_valid());
    let mut state = a.snapshot();
    state.surprise_window = window;
    let Err(err) = RscaAgent::restore(state) else {
        panic!("restored")
    };
    assert!(
        matches!(err, rsca_core::agent::AgentError::Config(_)),
        "{err:?}"
    );
}

#[test]
fn a_checkpoint_with_a_malformed_cusum_is_refused() {
    let learning = fitted_learned(1.0);
    let a = lab_agent(&learning);
    // postcard: G is one f64, here negative, then NaN; G ≥ 0 and finite is all that is valid.
    for g in [-1.0f64, f64::NAN] {
        let cusum: rsca_core::detector::Cusum = postcard::from_bytes(&g.to_le_bytes()).unwrap();
        assert!(!cusum.is_valid());
        let mut state = a.snapshot();
        state.cusum = cusum;
        let Err(err) = RscaAgent::restore(state) else {
            panic!("restored with G = {g}")
        };
        assert!(
            matches!(&err, rsca_core::agent::AgentError::Config(m) if m.contains("CUSUM")),
            "{err:?}"
        );
    }
}

/// Episode boundaries, as documented in the README: the transition into a terminal (or
/// time-limit) state is stored for training but measured by neither signal, and no transition
/// is measured across a reset (the first one measured starts at the reset state). An episode
/// that ends in a state no model predicts (a fall) leaves the one-step surprise's statistics
/// exactly where an episode cut one step earlier leaves them.
#[test]
fn falls_and_resets_stay_out_of_the_signal() {
    let cfg = AgentConfig {
        warmup_steps: 2000,
        ..agent_config(nominal_gate(Signal::Cusum, 0.99))
    };
    let space = ActionSpace::Discrete { n: 2 };
    let mut a = RscaAgent::new(cfg, 2, space, learned_ensemble(), LPolicy::Client).unwrap();
    play(&mut a, 2600, usize::MAX, 8);
    assert_eq!(a.phase(), Phase::Gating);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for done in [(true, false), (false, true)] {
        let before = a.snapshot();
        let statistics = |a: &RscaAgent, d: &rsca_core::agent::Decision| (a.cusum(), d.surprise);
        // With the fall: a terminal (or truncated) step into [40, −40], then a reset.
        let mut with = RscaAgent::restore(before.clone()).unwrap();
        let fell = with
            .step(&StepInput {
                obs: &[40.0, -40.0],
                reward: 0.0,
                terminated: done.0,
                truncated: done.1,
                difficulty: 1.0,
                client_action: None,
            })
            .unwrap();
        assert!(fell.done);
        assert_eq!(
            with.replay().len(),
            a.replay().len() + 1,
            "stored for training"
        );
        // Without it: the same reset right away.
        let mut without = RscaAgent::restore(before).unwrap();
        let s0 = [rng.random_range(-0.5..0.5), 0.0];
        let act = [rng.random_range(0..2) as f32];
        let mut dw = with.reset(&s0, Some(&act)).unwrap();
        let mut dn = without.reset(&s0, Some(&act)).unwrap();
        assert_eq!(statistics(&with, &dw), statistics(&without, &dn));
        let mut s = s0;
        for _ in 0..20 {
            s = step(s, dw.action()[0], 1.0, 1.0);
            let input = StepInput {
                obs: &s,
                reward: 0.0,
                terminated: false,
                truncated: false,
                difficulty: 1.0,
                client_action: Some(&act),
            };
            dw = with.step(&input).unwrap();
            dn = without.step(&input).unwrap();
            assert_eq!(statistics(&with, &dw), statistics(&without, &dn));
        }
        a = with;
    }
}

/// Plays `episodes` episodes of the oscillator at `gain` from `a`'s state: per episode, the
/// `(mode, α, S)` of each decision (the reset's first).
fn episodes_at(
    a: &mut RscaAgent,
    episodes: usize,
    gain: f32,
    seed: u64,
) -> Vec<Vec<(Mode, f64, f64)>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..episodes)
        .map(|_| {
            let mut s = [rng.random_range(-0.5..0.5), 0.0];
            let mut d = a.reset(&s, Some(&[rng.random_range(0..2) as f32])).unwrap();
            let mut out = vec![];
            for _ in 0..200 {
                out.push((d.mode, d.alpha, d.surprise));
                (s, d) = oscillate(a, s, d.action()[0], gain, &mut rng);
                if d.done {
                    break;
                }
            }
            out
        })
        .collect()
}

/// An agent gated on the shifted world (the push doubled) with `probe`, played until α is
/// over ½ in the middle of an episode; with that last decision.
fn slow_mid_episode(probe: bool) -> (RscaAgent, rsca_core::agent::Decision) {
    let mut gate = nominal_gate(Signal::Surprise, 0.99);
    gate.episode_probe = probe;
    let cfg = AgentConfig {
        warmup_steps: 2000,
        ..agent_config(gate)
    };
    let space = ActionSpace::Discrete { n: 2 };
    let mut a = RscaAgent::new(cfg, 2, space, learned_ensemble(), LPolicy::Client).unwrap();
    play(&mut a, 2600, 2300, 3);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut s = [0.0f32, 0.0];
    let mut d = a.reset(&s, Some(&[1.0])).unwrap();
    for _ in 0..10_000 {
        if d.alpha >= 0.5 && !d.done {
            break;
        }
        if d.done {
            s = [rng.random_range(-0.5..0.5), 0.0];
            d = a.reset(&s, Some(&[1.0])).unwrap();
            continue;
        }
        (s, d) = oscillate(&mut a, s, d.action()[0], 2.0, &mut rng);
    }
    assert!(d.alpha >= 0.5 && d.mode == Mode::Slow, "α {}", d.alpha);
    (a, d)
}

#[test]
fn the_episode_probe_starts_each_episode_fast_and_a_shift_that_persists_fires_again() {
    assert!(GateConfig::default().episode_probe, "the default");
    assert!(!GateConfig::paper().episode_probe, "the paper's");
    // Without the probe the next episode starts where the last one left α.
    let (mut off, d) = slow_mid_episode(false);
    let first = off.reset(&[0.1, 0.0], Some(&[1.0])).unwrap();
    assert_eq!(first.mode, Mode::Slow);
    assert!(
        first.alpha >= 0.9 * d.alpha,
        "{} from {}",
        first.alpha,
        d.alpha
    );

    // With it: α restarts at 0 and S at the reference's median, so the first decision's α is
    // (1 − β)·σ(k(c_S·S − τ)) exactly, in Fast Mode; the CUSUM's G is held at most at h.
    let (mut on, _) = slow_mid_episode(true);
    let (g_before, h) = on.cusum().unwrap();
    let nominal_s = quantile(&on.ensemble().reference().unwrap().surprise, 0.5);
    let first = on.reset(&[0.1, 0.0], Some(&[1.0])).unwrap();
    let g = GateConfig::default();
    let x = on.scales().surprise * nominal_s;
    assert_eq!(first.surprise, nominal_s);
    assert!((first.signal - x).abs() <= 1e-12 * x.max(1.0));
    let want = (1.0 - g.beta) * sigmoid(g.k * (x - g.tau));
    assert!(
        (first.alpha - want).abs() <= 1e-12,
        "{} vs {want}",
        first.alpha
    );
    assert_eq!(first.mode, Mode::Fast);
    assert_eq!(on.cusum(), Some((g_before.min(h), h)));

    // Still shifted. S reads the reference's median until W/2 + 1 = 8 of its values are this
    // episode's, then α needs 7 decisions over τ to reach ½ (1 − β^7 > ½ > 1 − β^6): no episode
    // leaves Fast Mode before its 14th decision (13 allows for α_raw > 0 before), and the shift
    // fires again soon after in nearly every episode long enough to tell.
    let shifted = episodes_at(&mut on, 40, 2.0, 5);
    let first_slow: Vec<Option<usize>> = shifted
        .iter()
        .map(|e| e.iter().position(|t| t.0 == Mode::Slow))
        .collect();
    let long = shifted.iter().filter(|e| e.len() > 20).count();
    let fired = first_slow
        .iter()
        .filter(|f| f.is_some_and(|i| i <= 20))
        .count();
    assert!(
        first_slow.iter().all(|f| f.is_none_or(|i| i >= 13)),
        "{first_slow:?}"
    );
    assert!(long >= 10, "{long} episodes over 20 decisions");
    assert!(
        fired as f64 >= 0.9 * long as f64,
        "fired again by the 20th decision in {fired} of {long}: {first_slow:?}"
    );
}
