//! CEM (Alg. 2) with the true CartPole dynamics in place of the ensemble balances the pole for
//! the whole 500-step episode at nominal gravity and at the sweep's hardest level.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rsca_core::planner::{CemConfig, Model, Planner};
use rsca_core::task::Task;
use rsca_envs::{CartPole, Env};

/// The simulator as a one-member "ensemble".
struct TrueCartPole {
    gravity: f64,
}

impl Model for TrueCartPole {
    type Scratch = Option<CartPole>;
    fn members(&self) -> usize {
        1
    }
    fn obs_dim(&self) -> usize {
        4
    }
    fn advance(
        &self,
        _k: usize,
        states: &mut [f32],
        actions: &[f32],
        n: usize,
        scratch: &mut Option<CartPole>,
        _rewards: &mut [f32],
    ) {
        let env = scratch.get_or_insert_with(|| {
            let mut e = CartPole::new();
            e.set_difficulty(self.gravity).expect("valid gravity");
            e
        });
        let mut obs = [0.0f32; 4];
        for i in 0..n {
            let s = &mut states[i * 4..(i + 1) * 4];
            env.reset(Some(0), &mut obs);
            let st: Vec<f64> = s.iter().map(|&x| x as f64).collect();
            env.set_state(&st).expect("finite state");
            // A rollout past a failure keeps integrating: the planner stops counting it.
            if env.step(&actions[i..i + 1], &mut obs).is_ok() {
                s.copy_from_slice(&obs);
            }
        }
    }
}

fn balance(gravity: f64, seed: u64) -> usize {
    let model = TrueCartPole { gravity };
    let space = rsca_core::ActionSpace::Discrete { n: 2 };
    let mut planner = Planner::new(CemConfig::default(), space, Task::Cartpole, 4).unwrap();
    let mut env = CartPole::new();
    env.set_difficulty(gravity).unwrap();
    let mut obs = [0.0f32; 4];
    env.reset(Some(seed), &mut obs);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut scratch = None;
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
