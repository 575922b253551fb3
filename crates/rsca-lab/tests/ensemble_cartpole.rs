//! The dynamics ensemble on real CartPole data: held-out accuracy after pre-training, and U
//! larger out of distribution (g = 15) than in (g = 9.8).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rsca_core::ActionSpace;
use rsca_core::ensemble::{Ensemble, EnsembleConfig, EnsembleScratch};
use rsca_core::replay::Replay;
use rsca_envs::{CartPole, Env};

fn random_policy_data(n: usize, gravity: f64, seed: u64) -> Replay {
    let mut env = CartPole::new();
    env.set_difficulty(gravity).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut r = Replay::new(n, 4, 1).unwrap();
    let (mut obs, mut next) = ([0.0f32; 4], [0.0f32; 4]);
    env.reset(Some(seed), &mut obs);
    while r.len() < n {
        let a = [rng.random_range(0..2) as f32];
        let o = env.step(&a, &mut next).unwrap();
        r.push(&obs, &a, &next, 1.0, o.terminated, gravity).unwrap();
        if o.terminated || o.truncated {
            env.reset(None, &mut obs);
        } else {
            obs = next;
        }
    }
    r
}

fn mean_u(e: &Ensemble, data: &Replay) -> f64 {
    let mut s = EnsembleScratch::new();
    let total: f64 = (0..data.len())
        .map(|i| e.uncertainty(data.get(i).unwrap().obs, &[0.0, 1.0], 2, &mut s))
        .sum();
    total / data.len() as f64
}

#[test]
fn fitted_ensemble_predicts_held_out_and_flags_ood() {
    let cfg = EnsembleConfig {
        max_epochs: 40,
        ..EnsembleConfig::default()
    };
    let mut e = Ensemble::new(4, ActionSpace::Discrete { n: 2 }, false, cfg).unwrap();
    let train = random_policy_data(20_000, 9.8, 1);
    let report = e.fit(&train).unwrap();
    assert!(report.epochs.iter().all(|&n| n >= 2));

    // A predictor of the mean has standardised MSE 1. CartPole's Euler step is smooth and
    // nearly linear over the random policy's states, so an MLP should explain > 99% of the
    // variance of Δs on fresh episodes: MSE < 0.01.
    let held_out = random_policy_data(3_000, 9.8, 2);
    let mse = e.standardized_mse(&held_out).unwrap();
    assert!(mse < 0.01, "held-out standardised MSE {mse}");

    // Out of distribution = beyond the support of the pre-training data. At g = 15 the pole
    // falls faster, so the random policy reaches angular velocities that nominal data (almost)
    // never has: take the states whose |θ̇| exceeds the 99th percentile of the training data.
    let mut w: Vec<f32> = (0..train.len())
        .map(|i| train.get(i).unwrap().obs[3].abs())
        .collect();
    w.sort_by(f32::total_cmp);
    let p99 = w[w.len() * 99 / 100];
    let hard = random_policy_data(5_000, 15.0, 3);
    let mut ood = Replay::new(hard.len(), 4, 1).unwrap();
    for i in 0..hard.len() {
        let t = hard.get(i).unwrap();
        if t.obs[3].abs() > p99 {
            ood.push(t.obs, t.action, t.next_obs, 0.0, false, 15.0)
                .unwrap();
        }
    }
    // The termination box is the same at every g, so such states stay rare (~1%) …
    assert!(ood.len() > 20, "only {} OOD states", ood.len());
    let u_in = mean_u(&e, &held_out);
    let u_out = mean_u(&e, &ood);
    // … and the members disagree more there.
    assert!(
        u_out > 2.0 * u_in,
        "U at g=15 OOD states {u_out} vs g=9.8 {u_in}"
    );
}
