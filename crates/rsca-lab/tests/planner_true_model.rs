//! CEM with the true CartPole dynamics (the oracle's `TrueModel`) in place of the ensemble
//! balances the pole for the whole 500-step episode at nominal gravity and at the sweep's
//! hardest level.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rsca_core::planner::{CemConfig, Planner};
use rsca_core::task::Task;
use rsca_envs::{CartPole, Env};
use rsca_lab::oracle::{TrueModel, TrueScratch};

fn balance(gravity: f64, seed: u64) -> usize {
    let mut sim = CartPole::new();
    sim.set_difficulty(gravity).unwrap();
    let model = TrueModel::new(&sim).expect("CartPole maps observations to states");
    let space = rsca_core::ActionSpace::Discrete { n: 2 };
    let mut planner = Planner::new(CemConfig::default(), space, Task::Cartpole, 4).unwrap();
    let mut env = CartPole::new();
    env.set_difficulty(gravity).unwrap();
    let mut obs = [0.0f32; 4];
    env.reset(Some(seed), &mut obs);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut scratch = TrueScratch::default();
    let mut a = [0.0f32];
    for t in 0..500 {
        planner.plan(&model, &mut scratch, &obs, &[0.0], None, &mut rng, &mut a);
        let out = env.step(&a, &mut obs).unwrap();
        if out.terminated {
            return t + 1;
        }
        if out.truncated {
            return 500;
        }
    }
    500
}

#[test]
fn cem_with_true_model_balances_at_nominal_gravity() {
    for seed in 0..2 {
        assert_eq!(balance(9.8, seed), 500, "seed {seed}");
    }
}

#[test]
fn cem_with_true_model_balances_at_g15() {
    for seed in 0..2 {
        assert_eq!(balance(15.0, seed), 500, "seed {seed}");
    }
}
