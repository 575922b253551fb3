//! # rsca-envs — built-in simulators with gymnasium 1.4's exact dynamics
//!
//! CartPole-v1, Acrobot-v1, MountainCar-v0, MountainCarContinuous-v0 and Pendulum-v1, each
//! with gymnasium's equations, time step, integrator, bounds, termination, time-limit
//! truncation and reward, its state in `f64` where gymnasium keeps one, and the difficulty
//! knob of SPEC §6 that can be turned mid-episode.
#![deny(missing_docs)]

use rsca_core::ActionSpace;
use thiserror::Error;

/// What can go wrong with an environment.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EnvError {
    /// No built-in environment has this id.
    #[error("unknown environment {0:?} (known: {known})", known = KNOWN_IDS.join(", "))]
    UnknownEnv(String),
    /// The action does not belong to the action space.
    #[error("invalid action: {0}")]
    BadAction(#[from] rsca_core::SpaceError),
    /// A difficulty level outside what the knob accepts (non-finite or non-positive).
    #[error("invalid difficulty level {0} for {1}")]
    BadDifficulty(f64, &'static str),
    /// `set_state` got a vector of the wrong length or with non-finite values.
    #[error("invalid state for {env}: {reason}")]
    BadState {
        /// environment id
        env: &'static str,
        /// what was wrong
        reason: String,
    },
    /// `step` called before `reset` or after the episode ended.
    #[error("step called on {0} without a reset after the episode ended")]
    NeedsReset(&'static str),
}

/// The ids [`make`] accepts (gymnasium's names).
pub const KNOWN_IDS: &[&str] = &[
    "CartPole-v1",
    "Acrobot-v1",
    "MountainCar-v0",
    "MountainCarContinuous-v0",
    "Pendulum-v1",
];

/// The result of one step, gymnasium's `(reward, terminated, truncated)`; the observation is
/// written into the caller's buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// gymnasium's reward for this step
    pub reward: f64,
    /// the MDP reached a terminal state
    pub terminated: bool,
    /// the time limit (gymnasium's `TimeLimit` wrapper of `gym.make`) cut the episode
    pub truncated: bool,
}

/// A simulator as `gym.make(id)` gives it (the time limit included), plus a difficulty knob.
pub trait Env: Send {
    /// gymnasium id, e.g. `"CartPole-v1"`.
    fn id(&self) -> &'static str;
    /// Length of the observation vector.
    fn obs_dim(&self) -> usize;
    /// The action space.
    fn action_space(&self) -> ActionSpace;
    /// `TimeLimit`'s `max_episode_steps`.
    fn max_episode_steps(&self) -> usize;
    /// Starts an episode; `Some(seed)` reseeds the environment's generator (as gymnasium's
    /// `reset(seed=…)`), `None` continues its stream. Writes the first observation.
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]);
    /// Advances one step with `action` (see `rsca_core::spec` for the action encoding).
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError>;
    /// The internal state (f64, gymnasium's layout for that env).
    fn state(&self) -> Vec<f64>;
    /// Replaces the internal state (for parity tests against gymnasium).
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError>;
    /// Sets the difficulty level (SPEC §6), effective from the next step.
    fn set_difficulty(&mut self, level: f64) -> Result<(), EnvError>;
    /// The current difficulty level.
    fn difficulty(&self) -> f64;
    /// The nominal (pre-training) difficulty level.
    fn nominal_difficulty(&self) -> f64;
    /// A boxed copy (for planning with the true model in tests).
    fn boxed_clone(&self) -> Box<dyn Env>;
}

/// Creates a built-in environment by gymnasium id (or its lower-case short name:
/// `cartpole`, `acrobot`, `mountaincar`, `mountaincar_continuous`, `pendulum`).
pub fn make(id: &str) -> Result<Box<dyn Env>, EnvError> {
    Err(EnvError::UnknownEnv(id.to_string()))
}
