//! MountainCar-v0, as `gymnasium/envs/classic_control/mountain_car.py` (gymnasium 1.4.0)
//! defines it.
//!
//! `v += (a - 1)·force + cos(3p)·(-gravity)`, `v` clipped to ±0.07, `p += v` clipped to
//! [-1.2, 0.6], velocity reset to 0 against the left wall, termination at `p ≥ 0.5` with
//! `v ≥ 0`, reward -1 per step, `gym.make`'s time limit of 200 steps.

use rsca_core::ActionSpace;

use crate::episode::{Episode, ResetRng, check_level, check_state, discrete_index, write_obs};
use crate::{Env, EnvError, StepOutcome};

const ID: &str = "MountainCar-v0";

/// MountainCar-v0 with gymnasium's exact dynamics. State `[position, velocity]` in f64 (the
/// values gymnasium keeps are float64 throughout for this env); observation cast to f32.
///
/// Difficulty knob (SPEC §6, "gravity ×δ"): the level is δ (nominal 1.0), and
/// `gravity = 0.0025 · δ` (gymnasium's `unwrapped.gravity`, read on every step).
#[derive(Debug, Clone)]
pub struct MountainCar {
    level: f64,
    gravity: f64,
    state: [f64; 2],
    episode: Episode,
    rng: ResetRng,
    space: ActionSpace,
}

impl MountainCar {
    /// Left end of the track.
    pub const MIN_POSITION: f64 = -1.2;
    /// Right end of the track.
    pub const MAX_POSITION: f64 = 0.6;
    /// Speed limit.
    pub const MAX_SPEED: f64 = 0.07;
    /// Position of the flag.
    pub const GOAL_POSITION: f64 = 0.5;
    /// Minimum velocity at the flag (gymnasium's default `goal_velocity=0`).
    pub const GOAL_VELOCITY: f64 = 0.0;
    /// Engine force per unit action.
    pub const FORCE: f64 = 0.001;
    /// gymnasium's `gravity` at δ = 1.
    pub const NOMINAL_GRAVITY: f64 = 0.0025;
    /// `gym.make("MountainCar-v0")`'s `max_episode_steps`.
    pub const MAX_EPISODE_STEPS: usize = 200;
    /// Nominal δ.
    pub const NOMINAL_LEVEL: f64 = 1.0;

    /// The environment `gym.make("MountainCar-v0")` builds, not yet reset.
    pub fn new() -> Self {
        MountainCar {
            level: Self::NOMINAL_LEVEL,
            gravity: Self::NOMINAL_GRAVITY * Self::NOMINAL_LEVEL,
            state: [0.0; 2],
            episode: Episode::new(Self::MAX_EPISODE_STEPS),
            rng: ResetRng::new(),
            space: ActionSpace::Discrete { n: 3 },
        }
    }

    /// Like `gym.make("MountainCar-v0", max_episode_steps=n)`.
    pub fn with_max_episode_steps(mut self, n: std::num::NonZeroUsize) -> Self {
        self.episode.set_max_steps(n.get());
        self
    }

    /// The gravity term's coefficient, `0.0025 · δ`.
    pub fn gravity(&self) -> f64 {
        self.gravity
    }
    /// Engine force per unit action (`force`).
    pub fn force(&self) -> f64 {
        Self::FORCE
    }
    /// Steps taken since the last reset (`TimeLimit`'s `_elapsed_steps`).
    pub fn elapsed_steps(&self) -> usize {
        self.episode.elapsed()
    }

    fn observe(&self, obs: &mut [f32]) {
        write_obs(obs, &[self.state[0] as f32, self.state[1] as f32]);
    }
}

impl Default for MountainCar {
    fn default() -> Self {
        Self::new()
    }
}

impl Env for MountainCar {
    fn id(&self) -> &'static str {
        ID
    }
    fn obs_dim(&self) -> usize {
        2
    }
    fn action_space(&self) -> ActionSpace {
        self.space.clone()
    }
    fn max_episode_steps(&self) -> usize {
        self.episode.max_steps()
    }

    /// gymnasium: `np.array([self.np_random.uniform(low=-0.6, high=-0.4), 0])`.
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        self.rng.reseed(seed);
        self.state = [self.rng.uniform(-0.6, -0.4), 0.0];
        self.episode.begin();
        self.observe(obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.space.check(action)?;
        self.episode.ensure_active(ID)?;
        let a = discrete_index(action) as f64;
        let [mut position, mut velocity] = self.state;
        velocity += (a - 1.0) * Self::FORCE + (3.0 * position).cos() * (-self.gravity);
        velocity = velocity.clamp(-Self::MAX_SPEED, Self::MAX_SPEED);
        position += velocity;
        position = position.clamp(Self::MIN_POSITION, Self::MAX_POSITION);
        // The left wall is inelastic.
        if position == Self::MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        let terminated = position >= Self::GOAL_POSITION && velocity >= Self::GOAL_VELOCITY;
        self.state = [position, velocity];
        let truncated = self.episode.finish_step(terminated);
        self.observe(obs);
        Ok(StepOutcome {
            reward: -1.0,
            terminated,
            truncated,
        })
    }

    /// `[position, velocity]`.
    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }

    /// Like `env.unwrapped.state = np.array(state)`: replaces the physics state only.
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, 2, ID)?;
        self.state.copy_from_slice(state);
        Ok(())
    }

    /// `level` is δ, `gravity = 0.0025 · δ`.
    fn set_difficulty(&mut self, level: f64) -> Result<(), EnvError> {
        let delta = check_level(level, ID)?;
        self.level = delta;
        self.gravity = Self::NOMINAL_GRAVITY * delta;
        Ok(())
    }
    fn difficulty(&self) -> f64 {
        self.level
    }
    fn nominal_difficulty(&self) -> f64 {
        Self::NOMINAL_LEVEL
    }
    fn boxed_clone(&self) -> Box<dyn Env> {
        Box::new(self.clone())
    }
}
