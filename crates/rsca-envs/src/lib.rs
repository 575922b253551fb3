//! # rsca-envs — built-in simulators with gymnasium 1.4's exact dynamics
//!
//! CartPole-v1, Acrobot-v1, MountainCar-v0, MountainCarContinuous-v0 and Pendulum-v1, each
//! with gymnasium's equations, time step, integrator, bounds, termination, time-limit
//! truncation and reward, its state in `f64` where gymnasium keeps one, and the difficulty
//! knob of SPEC §6 that can be turned mid-episode.
//!
//! Every environment follows `gymnasium/envs/classic_control/*.py` of gymnasium 1.4.0
//! operation by operation: the same operation order, Python's `x ** 2` as libm `pow` (not
//! `x * x`), and NumPy 2's float32 promotion where a float32 action or state meets a Python
//! float. Against gymnasium 1.4.0 with NumPy 2.4 on x86-64 Linux (glibc libm), trajectories from
//! the same state and actions were bit-identical over 500 steps, difficulty changes included;
//! the one residue is Pendulum's reward, whose `0.001 * u**2` NumPy evaluates with a float32
//! `pow` that is not correctly rounded (≤ 3e-10 apart).
//!
//! Differences from `gym.make`, all deliberate: `step` after the end of an episode returns
//! [`EnvError::NeedsReset`] (gymnasium warns and goes on); reset draws come from `ChaCha8Rng`,
//! not NumPy's PCG64 (same distributions, different numbers), and an env never reset with a
//! seed starts from seed 0 rather than OS entropy; the difficulty level and the knobs survive
//! `reset`.
//!
//! | env | difficulty level | nominal → max |
//! |---|---|---|
//! | [`CartPole`] | gravity, m/s² | 9.8 → 15 |
//! | [`Acrobot`] | δ on link lengths, masses, COM positions (inertia δ³) | 1 → 2 |
//! | [`MountainCar`], [`MountainCarContinuous`] | δ on gravity 0.0025 | 1 → 3 |
//! | [`Pendulum`] | g, m/s² | 10 → 15 |
//!
//! ## Knobs
//!
//! Besides the difficulty level, every env has named knobs ([`Env::knobs`], [`knob_names`]),
//! each a multiplier of a nominal physical parameter ([`Env::set_knob`], [`Env::knob`]):
//! the parameter becomes nominal × multiplier from the next step on, and stays through
//! `reset`. The first knob of each env is the one the difficulty level moves, and the two
//! agree (CartPole `set_knob("gravity", m)` ⇔ `set_difficulty(9.8·m)`). Multiplier 1 gives
//! back gymnasium's dynamics bit for bit.
//!
//! | env | knob | multiplies (gymnasium name) | nominal |
//! |---|---|---|---|
//! | [`CartPole`] | `gravity` | `gravity` | 9.8 m/s² |
//! | | `force` | `force_mag` | 10 N |
//! | | `pole_length` | `length` (half the pole), `polemass_length` recomputed | 0.5 m |
//! | | `pole_mass` | `masspole`, `total_mass` and `polemass_length` recomputed | 0.1 kg |
//! | | `cart_mass` | `masscart`, `total_mass` recomputed | 1 kg |
//! | [`Acrobot`] | `links` | δ: `LINK_LENGTH_*`, `LINK_MASS_*`, `LINK_COM_POS_*` ×δ, `LINK_MOI` ×δ³ | 1 |
//! | | `link_mass` | `LINK_MASS_1`, `LINK_MASS_2` (on top of δ) | 1 kg |
//! | | `torque` | `AVAIL_TORQUE` (the applied ±1 N·m) | 1 N·m |
//! | | `gravity` | `g` (a local `9.8` in gymnasium's `_dsdt`) | 9.8 m/s² |
//! | [`MountainCar`] | `gravity` | `gravity` (δ) | 0.0025 |
//! | | `force` | `force` | 0.001 |
//! | [`MountainCarContinuous`] | `gravity` | the `0.0025` hard-coded in `step` (δ) | 0.0025 |
//! | | `power` | `power` | 0.0015 |
//! | [`Pendulum`] | `gravity` | `g` | 10 m/s² |
//! | | `mass` | `m` | 1 kg |
//! | | `length` | `l` | 1 m |
//! | | `torque` | gain on `u` after the ±2 clip (`max_torque` and the action space stay) | 1 |
#![deny(missing_docs)]

mod acrobot;
mod cartpole;
mod episode;
mod knob;
mod mountain_car;
mod mountain_car_continuous;
mod pendulum;

pub use acrobot::Acrobot;
pub use cartpole::CartPole;
pub use knob::KnobInfo;
pub use mountain_car::MountainCar;
pub use mountain_car_continuous::MountainCarContinuous;
pub use pendulum::{Pendulum, angle_normalize};

use std::num::NonZeroUsize;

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
    /// [`Env::set_knob`] or [`Env::knob`] with a name the environment has no knob for.
    #[error("unknown knob {name:?} for {env} (known: {known})", known = known.join(", "))]
    UnknownKnob {
        /// environment id
        env: &'static str,
        /// the name asked for
        name: String,
        /// the env's knob names, in [`Env::knobs`] order
        known: Vec<&'static str>,
    },
    /// A knob multiplier that is not finite and positive.
    #[error("invalid multiplier {multiplier} for knob {name} of {env} (must be finite and > 0)")]
    BadKnob {
        /// environment id
        env: &'static str,
        /// the knob
        name: &'static str,
        /// the rejected multiplier
        multiplier: f64,
    },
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

/// A simulator as `gym.make(id)` gives it (the time limit included), plus the SPEC §6
/// difficulty level and named knobs on its physical parameters.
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
    /// The env's knobs (see [`KnobInfo`]); the first is the one [`Env::set_difficulty`]
    /// moves. The same table as [`knob_names`] gives for [`Env::id`].
    fn knobs(&self) -> &'static [KnobInfo];
    /// Sets the knob `name` (one of [`Env::knobs`]) to `multiplier`: its parameter becomes
    /// nominal × `multiplier`, effective from the next step, kept through `reset`;
    /// derived quantities are recomputed. 1 restores the nominal value exactly. An unknown
    /// name is [`EnvError::UnknownKnob`], a non-finite or non-positive multiplier
    /// [`EnvError::BadKnob`]; either way nothing changes.
    fn set_knob(&mut self, name: &str, multiplier: f64) -> Result<(), EnvError>;
    /// The current multiplier of the knob `name` (1 until changed; for the first knob, the
    /// difficulty level relative to its nominal), or [`EnvError::UnknownKnob`].
    fn knob(&self, name: &str) -> Result<f64, EnvError>;
    /// A boxed copy (for planning with the true model in tests).
    fn boxed_clone(&self) -> Box<dyn Env>;
}

/// The knobs of `id` (gymnasium id or short name), as [`Env::knobs`] lists them, for callers
/// without an env instance; [`EnvError::UnknownEnv`] for an unknown id.
pub fn knob_names(id: &str) -> Result<&'static [KnobInfo], EnvError> {
    match canonical_id(id) {
        Some("CartPole-v1") => Ok(CartPole::KNOBS),
        Some("Acrobot-v1") => Ok(Acrobot::KNOBS),
        Some("MountainCar-v0") => Ok(MountainCar::KNOBS),
        Some("MountainCarContinuous-v0") => Ok(MountainCarContinuous::KNOBS),
        Some("Pendulum-v1") => Ok(Pendulum::KNOBS),
        _ => Err(EnvError::UnknownEnv(id.to_string())),
    }
}

/// The lower-case short names [`make`] also accepts, in the order of [`KNOWN_IDS`].
pub const SHORT_NAMES: &[&str] = &[
    "cartpole",
    "acrobot",
    "mountaincar",
    "mountaincar_continuous",
    "pendulum",
];

/// The gymnasium id for a gymnasium id or a short name (see [`SHORT_NAMES`]); `None` when
/// neither.
pub fn canonical_id(name: &str) -> Option<&'static str> {
    KNOWN_IDS
        .iter()
        .zip(SHORT_NAMES)
        .find(|(id, short)| **id == name || **short == name)
        .map(|(id, _)| *id)
}

/// Creates a built-in environment by gymnasium id (or its lower-case short name:
/// `cartpole`, `acrobot`, `mountaincar`, `mountaincar_continuous`, `pendulum`), with the
/// time limit `gym.make(id)` applies.
pub fn make(id: &str) -> Result<Box<dyn Env>, EnvError> {
    let env: Box<dyn Env> = match canonical_id(id) {
        Some("CartPole-v1") => Box::new(CartPole::new()),
        Some("Acrobot-v1") => Box::new(Acrobot::new()),
        Some("MountainCar-v0") => Box::new(MountainCar::new()),
        Some("MountainCarContinuous-v0") => Box::new(MountainCarContinuous::new()),
        Some("Pendulum-v1") => Box::new(Pendulum::new()),
        _ => return Err(EnvError::UnknownEnv(id.to_string())),
    };
    Ok(env)
}

/// Like [`make`] with another time limit, as `gym.make(id, max_episode_steps=n)`.
pub fn make_with_limit(
    id: &str,
    max_episode_steps: NonZeroUsize,
) -> Result<Box<dyn Env>, EnvError> {
    let n = max_episode_steps;
    let env: Box<dyn Env> = match canonical_id(id) {
        Some("CartPole-v1") => Box::new(CartPole::new().with_max_episode_steps(n)),
        Some("Acrobot-v1") => Box::new(Acrobot::new().with_max_episode_steps(n)),
        Some("MountainCar-v0") => Box::new(MountainCar::new().with_max_episode_steps(n)),
        Some("MountainCarContinuous-v0") => {
            Box::new(MountainCarContinuous::new().with_max_episode_steps(n))
        }
        Some("Pendulum-v1") => Box::new(Pendulum::new().with_max_episode_steps(n)),
        _ => return Err(EnvError::UnknownEnv(id.to_string())),
    };
    Ok(env)
}

/// SPEC §6's sweep range `(nominal, max)` of the difficulty level for `id` (gymnasium id or
/// short name): CartPole gravity (9.8, 15.0), Acrobot δ (1.0, 2.0), MountainCar δ (1.0, 3.0)
/// for both variants, Pendulum g (10.0, 15.0). SPEC gives no Pendulum range; 10 → 15 m/s² is
/// the project's choice (+50 %, about CartPole's relative increase of +53 %).
pub fn difficulty_range(id: &str) -> Result<(f64, f64), EnvError> {
    match canonical_id(id) {
        Some("CartPole-v1") => Ok((9.8, 15.0)),
        Some("Acrobot-v1") => Ok((1.0, 2.0)),
        Some("MountainCar-v0" | "MountainCarContinuous-v0") => Ok((1.0, 3.0)),
        Some("Pendulum-v1") => Ok((10.0, 15.0)),
        _ => Err(EnvError::UnknownEnv(id.to_string())),
    }
}
