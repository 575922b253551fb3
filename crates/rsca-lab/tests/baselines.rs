//! Every gate variant runs through the sweep protocol and does what its name says; observation
//! noise reaches the ensemble's U and nothing else.

mod common;

use common::tiny;
use rsca_core::gate::{GateKind, Selection};
use rsca_lab::results::summarise;
use rsca_lab::sweep::{NoProgress, run_records};

fn summary(
    kind: GateKind,
    tweak: impl FnOnce(&mut rsca_lab::SweepConfig),
) -> rsca_lab::results::Summary {
    let mut c = tiny();
    c.compare_full_ensemble = false;
    c.agent.gate.kind = kind;
    tweak(&mut c);
    summarise(&run_records(&c, &NoProgress).unwrap())
}

#[test]
fn gates_behave_as_named() {
    let fast = summary(GateKind::AlwaysFast, |_| {});
    assert_eq!(fast.h_layer_calls.mean, 0.0);
    assert_eq!(fast.activation_rate.mean, 0.0);

    let slow = summary(GateKind::AlwaysSlow, |_| {});
    assert_eq!(slow.activation_rate.mean, 1.0);
    assert_eq!(slow.h_layer_calls.mean, slow.decisions.mean);

    let random = summary(GateKind::Random, |c| c.agent.gate.random_p = 0.5);
    assert!(
        (random.activation_rate.mean - 0.5).abs() < 0.1,
        "{}",
        random.activation_rate.mean
    );

    // Frozen: the L-layer always acts while the gate's would-be choice is what is reported.
    // A threshold τ below every U makes the gate want Slow Mode; nothing is planned. (α carried
    // over episodes: the episode probe would spend 7 decisions of each short episode ramping.)
    let frozen = summary(GateKind::Frozen, |c| {
        c.agent.gate.episode_probe = false;
        c.agent.gate.signal = rsca_core::uncertainty::Signal::Disagreement;
        c.agent.gate.calibration = rsca_core::uncertainty::Calibration::None;
        c.agent.gate.tau = 1e-9;
        c.agent.gate.selection = Selection::Threshold;
    });
    assert_eq!(frozen.h_layer_calls.mean, 0.0);
    assert!(
        frozen.activation_rate.mean > 0.9,
        "{}",
        frozen.activation_rate.mean
    );

    // Entropy gating and the Schmitt trigger run the whole protocol.
    let ent = summary(GateKind::Entropy, |_| {});
    assert!(ent.decisions.mean > 0.0);
    let schmitt = summary(GateKind::Schmitt, |c| {
        c.agent.gate.schmitt_on = 1e-9;
        c.agent.gate.schmitt_off = 1e-10;
        c.agent.gate.beta = 0.0;
        c.agent.gate.tau = 1e-9;
    });
    assert!(schmitt.activation_rate.mean > 0.9);
    assert_eq!(
        schmitt.h_layer_calls.mean,
        schmitt.activation_rate.mean * schmitt.decisions.mean
    );
}

#[test]
fn observation_noise_raises_measured_uncertainty_only() {
    let clean = summary(GateKind::AlwaysFast, |_| {});
    let noisy = summary(GateKind::AlwaysFast, |c| c.agent.obs_noise = 0.3);
    // The L-layer acts on the true state: same returns; the ensemble sees noisy inputs: more U.
    assert_eq!(clean.mean_return.per_seed, noisy.mean_return.per_seed);
    assert!(noisy.u_nominal.mean > 2.0 * clean.u_nominal.mean);
}
