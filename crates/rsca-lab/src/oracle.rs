//! [project] The oracle: the planner with the *true* simulator as its model, the yardstick of
//! what planning can do at a level (issue "Slow Mode earns its cost", part 1).
//!
//! [`TrueModel`] implements rsca-core's [`Model`] with one member, the built-in environment at
//! the episode's physics: a model state is the observation, mapped to the simulator's state
//! (CartPole and both MountainCars: the same vector; Acrobot: θᵢ = atan2(sin θᵢ, cos θᵢ);
//! Pendulum: θ = atan2(sin θ, cos θ)), set with [`Env::set_state`] and stepped. Where the
//! observation is the state, the oracle's step is the simulator's own, bit for bit.
//!
//! [`OracleAgent`] plans every step with it: `oracle_paper` with the paper's CEM (Alg. 2 and
//! Eq. 12's rewards), `oracle` with the project planner (policy prior and tail from the
//! sweep's L-layer). Its return against the RSCA agent's splits a miss: below the oracle
//! with the same planner is the model's fault; the oracle itself below the Single Policy is
//! the planner's.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rsca_core::Mode;
use rsca_core::agent::{Decision, StepInput};
use rsca_core::planner::{CemConfig, Model, Planner, RowPolicy};
use rsca_core::policy::{LPolicy, PolicyScratch};
use rsca_core::spec::ActionSpace;
use rsca_core::task::Task;
use rsca_envs::Env;

use crate::LabError;
use crate::protocol::Controller;

/// The simulator's state for an observation of the built-in `id` (see the module doc);
/// `None` for an id without a mapping.
pub fn state_from_obs(id: &str, obs: &[f32], state: &mut Vec<f64>) -> Option<()> {
    state.clear();
    let f = |x: f32| x as f64;
    match id {
        "CartPole-v1" | "MountainCar-v0" | "MountainCarContinuous-v0" => {
            state.extend(obs.iter().map(|&x| f(x)));
        }
        "Acrobot-v1" => {
            let (c1, s1, c2, s2) = (f(obs[0]), f(obs[1]), f(obs[2]), f(obs[3]));
            state.extend([s1.atan2(c1), s2.atan2(c2), f(obs[4]), f(obs[5])]);
        }
        "Pendulum-v1" => state.extend([f(obs[1]).atan2(f(obs[0])), f(obs[2])]),
        _ => return None,
    }
    Some(())
}

/// The true simulator as a one-member model (see the module doc).
pub struct TrueModel {
    env: Box<dyn Env>,
}

impl TrueModel {
    /// The model of `env`'s physics as they are now (knobs included); `None` for an
    /// environment without an observation-to-state mapping.
    pub fn new(env: &dyn Env) -> Option<Self> {
        let mut probe = vec![0.0f32; env.obs_dim()];
        let mut e = env.boxed_clone();
        e.reset(Some(0), &mut probe);
        let mut st = Vec::new();
        state_from_obs(env.id(), &probe, &mut st)?;
        Some(TrueModel { env: e })
    }
}

/// A [`TrueModel`]'s working copy of the simulator and its buffers.
#[derive(Default)]
pub struct TrueScratch {
    env: Option<Box<dyn Env>>,
    state: Vec<f64>,
    obs: Vec<f32>,
}

impl Model for TrueModel {
    type Scratch = TrueScratch;
    fn members(&self) -> usize {
        1
    }
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }
    fn advance(
        &self,
        _k: usize,
        states: &mut [f32],
        actions: &[f32],
        n: usize,
        scratch: &mut TrueScratch,
        rewards: &mut [f32],
        _terminal: &mut [f32],
    ) {
        let o = self.env.obs_dim();
        let ad = self.env.action_space().dim();
        let TrueScratch { env, state, obs } = scratch;
        let env = env.get_or_insert_with(|| self.env.boxed_clone());
        obs.resize(o, 0.0);
        for i in 0..n {
            let s = &mut states[i * o..(i + 1) * o];
            // A fresh episode each row: the time limit and a past termination do not apply.
            env.reset(Some(0), obs);
            if state_from_obs(env.id(), s, state).is_none() || env.set_state(state).is_err() {
                s.fill(f32::NAN);
                continue;
            }
            match env.step(&actions[i * ad..(i + 1) * ad], obs) {
                Ok(out) => {
                    s.copy_from_slice(obs);
                    rewards[i] = out.reward as f32;
                }
                // A non-finite state (a diverged rollout): the planner scores NaN as the worst.
                Err(_) => s.fill(f32::NAN),
            }
        }
    }
}

/// The oracle agent: CEM over [`TrueModel`] at every decision (Slow Mode always).
pub struct OracleAgent {
    planner: Planner,
    policy: LPolicy,
    action: ActionSpace,
    model: Option<TrueModel>,
    scratch: TrueScratch,
    pol_scratch: PolicyScratch,
    rng: ChaCha8Rng,
    l_action: Vec<f32>,
    out: Vec<f32>,
    decisions: u64,
}

impl OracleAgent {
    /// An oracle with `planner` and `task` for `env`'s spaces; `policy` (the sweep's L-layer)
    /// feeds the project planner's policy prior and tail (the paper's planner only uses its
    /// first action to initialise μ).
    pub fn new(
        planner: CemConfig,
        task: Task,
        env: &dyn Env,
        policy: LPolicy,
        seed: u64,
    ) -> Result<Self, LabError> {
        let action = env.action_space();
        task.check(env.obs_dim(), &action)
            .map_err(|e| LabError::Invalid(e.to_string()))?;
        if TrueModel::new(env).is_none() {
            return Err(LabError::Invalid(format!(
                "no oracle model for {}: its observation does not map to its state",
                env.id()
            )));
        }
        let ad = action.dim();
        Ok(OracleAgent {
            planner: Planner::new(planner, action.clone(), task, env.obs_dim())
                .map_err(|e| LabError::Invalid(e.to_string()))?,
            policy,
            action,
            model: None,
            scratch: TrueScratch::default(),
            pol_scratch: PolicyScratch::new(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x0ac1e),
            l_action: vec![0.0; ad],
            out: vec![0.0; ad],
            decisions: 0,
        })
    }

    fn decide(&mut self, obs: &[f32]) -> Result<Decision, LabError> {
        let Some(model) = self.model.as_ref() else {
            return Err(LabError::Invalid(
                "oracle stepped before its episode began".into(),
            ));
        };
        let (policy, space, ps) = (&self.policy, &self.action, &mut self.pol_scratch);
        policy.act_rows(space, obs, 1, ps, &mut self.l_action);
        let mut rows =
            |st: &[f32], n: usize, out: &mut [f32]| policy.act_rows(space, st, n, ps, out);
        let prior: Option<&mut dyn RowPolicy> = policy.acts_on_states().then_some(&mut rows);
        let o = self.planner.plan(
            model,
            &mut self.scratch,
            obs,
            &self.l_action,
            prior,
            &mut self.rng,
            &mut self.out,
        );
        self.decisions += 1;
        Ok(Decision::external(
            &self.out,
            Mode::Slow,
            o.iterations as u32,
            false,
        ))
    }
}

impl Controller for OracleAgent {
    fn begin_episode(&mut self, env: &dyn Env) -> Result<(), LabError> {
        self.model = TrueModel::new(env);
        self.scratch = TrueScratch::default();
        self.planner.reset();
        Ok(())
    }
    fn reset(&mut self, obs: &[f32]) -> Result<Decision, LabError> {
        self.decide(obs)
    }
    fn step(&mut self, input: &StepInput<'_>) -> Result<Decision, LabError> {
        if input.terminated || input.truncated {
            return Ok(Decision::external(&self.out, Mode::Slow, 0, true));
        }
        self.decide(input.obs)
    }
    fn calls(&self) -> (u64, u64) {
        (self.decisions, self.decisions)
    }
    fn buffer_mean_difficulty(&self) -> f64 {
        f64::NAN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// From the state an observation stands for, the oracle's step is the simulator's own,
    /// bit for bit, at changed physics too.
    #[test]
    fn the_oracle_model_reproduces_the_simulators_step() {
        for id in rsca_envs::KNOWN_IDS {
            let mut env = rsca_envs::make(id).unwrap();
            env.set_knob(env.knobs()[0].name, 1.7).unwrap();
            let o = env.obs_dim();
            let space = env.action_space();
            let mut obs = vec![0.0f32; o];
            env.reset(Some(3), &mut obs);
            let model = TrueModel::new(env.as_ref()).unwrap();
            let mut scratch = TrueScratch::default();
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            for t in 0..40 {
                // The simulator's state as the observation carries it.
                let mut st = Vec::new();
                state_from_obs(id, &obs, &mut st).unwrap();
                env.set_state(&st).unwrap();
                let mut a = vec![0.0f32; space.dim()];
                rsca_core::dagger::random_action(&space, &mut rng, &mut a);
                let mut predicted = obs.clone();
                let mut r = [0.0f32];
                model.advance(0, &mut predicted, &a, 1, &mut scratch, &mut r, &mut [0.0]);
                let out = env.step(&a, &mut obs).unwrap();
                for (p, x) in predicted.iter().zip(&obs) {
                    assert_eq!(p.to_bits(), x.to_bits(), "{id} step {t}: {p} vs {x}");
                }
                assert_eq!(r[0], out.reward as f32, "{id} reward");
                if out.terminated || out.truncated {
                    env.reset(Some(t), &mut obs);
                }
            }
        }
    }

    #[test]
    fn the_oracle_balances_cartpole_where_the_physics_changed() {
        // g × 3: the oracle plans with the changed physics and keeps the pole up.
        let mut env = rsca_envs::make("CartPole-v1").unwrap();
        env.set_knob("gravity", 3.0).unwrap();
        let mut a = OracleAgent::new(
            CemConfig::paper(),
            Task::CartpolePaper,
            env.as_ref(),
            LPolicy::Client,
            0,
        );
        // The paper's planner needs no L-layer that acts on states: Client gives π_L = 0.
        let a = a.as_mut().unwrap();
        let mut obs = vec![0.0f32; 4];
        env.reset(Some(0), &mut obs);
        a.begin_episode(env.as_ref()).unwrap();
        let mut d = a.reset(&obs).unwrap();
        let mut steps = 0;
        loop {
            let out = env.step(d.action(), &mut obs).unwrap();
            steps += 1;
            if out.terminated || out.truncated {
                assert!(!out.terminated, "fell after {steps} steps");
                break;
            }
            d = a
                .step(&StepInput {
                    obs: &obs,
                    reward: 1.0,
                    terminated: false,
                    truncated: false,
                    difficulty: 3.0,
                    client_action: None,
                })
                .unwrap();
        }
        assert_eq!(steps, 500);
    }
}
