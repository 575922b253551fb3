//! MountainCar-v0, as `gymnasium/envs/classic_control/mountain_car.py` (gymnasium 1.4.0)
//! defines it.
//!
//! `v += (a - 1)·force + cos(3p)·(-gravity)`, `v` clipped to ±0.07, `p += v` clipped to
//! [-1.2, 0.6], velocity reset to 0 against the left wall, termination at `p ≥ 0.5` with
//! `v ≥ 0`, reward -1 per step, `gym.make`'s time limit of 200 steps.
//!
//! Knobs ([`MountainCar::KNOBS`]): `gravity` (the δ of the difficulty level) and `force`,
//! multipliers of gymnasium's `gravity = 0.0025` and `force = 0.001`.

use rsca_core::ActionSpace;

use crate::episode::{Episode, ResetRng, check_level, check_state, discrete_index, write_obs};
use crate::knob::{self, KnobInfo};
use crate::{Env, EnvError, StepOutcome};

const ID: &str = "MountainCar-v0";

// Positions in `MountainCar::KNOBS`.
const GRAVITY: usize = 0;

/// MountainCar-v0 with gymnasium's exact dynamics. State `[position, velocity]` in f64 (the
/// values gymnasium keeps are float64 throughout for this env); observation cast to f32.
///
/// Difficulty knob (SPEC §6, "gravity ×δ"): the level is δ (nominal 1.0), and
/// `gravity = 0.0025 · δ` (gymnasium's `unwrapped.gravity`, read on every step).
#[derive(Debug, Clone)]
pub struct MountainCar {
    level: f64,
    gravity: f64,
    /// The `force` knob's multiplier.
    force_multiplier: f64,
    force: f64,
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
    /// Nominal engine force per unit action (gymnasium's `force`; the `force` knob scales
    /// it, see [`MountainCar::force`]).
    pub const FORCE: f64 = 0.001;
    /// gymnasium's `gravity` at δ = 1.
    pub const NOMINAL_GRAVITY: f64 = 0.0025;
    /// `gym.make("MountainCar-v0")`'s `max_episode_steps`.
    pub const MAX_EPISODE_STEPS: usize = 200;
    /// Nominal δ.
    pub const NOMINAL_LEVEL: f64 = 1.0;
    /// The knobs, in this order: `gravity` (δ, the difficulty level), `force`.
    pub const KNOBS: &'static [KnobInfo] = &[
        KnobInfo {
            name: "gravity",
            parameter: "gravity",
            nominal: Self::NOMINAL_GRAVITY,
            unit: "",
            description: "δ, the difficulty level: the gravity coefficient 0.0025 × δ",
        },
        KnobInfo {
            name: "force",
            parameter: "force",
            nominal: Self::FORCE,
            unit: "",
            description: "engine force per unit action",
        },
    ];

    /// The environment `gym.make("MountainCar-v0")` builds, not yet reset.
    pub fn new() -> Self {
        MountainCar {
            level: Self::NOMINAL_LEVEL,
            gravity: Self::NOMINAL_GRAVITY * Self::NOMINAL_LEVEL,
            force_multiplier: 1.0,
            force: Self::FORCE,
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
    /// Engine force per unit action (`force`: 0.001 × the `force` knob).
    pub fn force(&self) -> f64 {
        self.force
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
        velocity += (a - 1.0) * self.force + (3.0 * position).cos() * (-self.gravity);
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
    fn knobs(&self) -> &'static [KnobInfo] {
        Self::KNOBS
    }
    /// `gravity` is the difficulty level δ itself ([`Env::set_difficulty`] with the same
    /// value).
    fn set_knob(&mut self, name: &str, multiplier: f64) -> Result<(), EnvError> {
        let (i, m) = knob::resolve(Self::KNOBS, ID, name, multiplier)?;
        if i == GRAVITY {
            self.set_difficulty(m)
        } else {
            self.force_multiplier = m;
            self.force = Self::FORCE * m;
            Ok(())
        }
    }
    fn knob(&self, name: &str) -> Result<f64, EnvError> {
        if knob::find(Self::KNOBS, ID, name)? == GRAVITY {
            Ok(self.level)
        } else {
            Ok(self.force_multiplier)
        }
    }
    fn boxed_clone(&self) -> Box<dyn Env> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn started(state: [f64; 2]) -> MountainCar {
        let mut env = MountainCar::new();
        env.reset(Some(0), &mut [0.0; 2]);
        env.set_state(&state).unwrap();
        env
    }

    #[test]
    fn steps_follow_the_equations() {
        let mut env = started([-0.5, 0.01]);
        let mut obs = [0.0; 2];
        let out = env.step(&[2.0], &mut obs).unwrap();
        let v1 = 0.01 + 0.001 - 0.0025 * (-1.5f64).cos();
        let p1 = -0.5 + v1;
        assert!((env.state()[1] - v1).abs() < 1e-15);
        assert!((env.state()[0] - p1).abs() < 1e-15);
        assert_eq!(out.reward, -1.0);
        assert!(!out.terminated);
        assert_eq!(obs, [p1 as f32, v1 as f32]);
        // gymnasium 1.4.0, same state and actions 2 then 0.
        assert_eq!(env.state(), [-0.48917684300416925, 0.010823156995830743]);
        env.step(&[0.0], &mut obs).unwrap();
        assert_eq!(env.state(), [-0.47961139191054886, 0.009565451093620416]);
        let v2 = v1 - 0.001 - 0.0025 * (3.0 * p1).cos();
        assert!((env.state()[1] - v2).abs() < 1e-15);
    }

    #[test]
    fn gravity_change_mid_episode() {
        let mut env = started([-0.5, 0.01]);
        let mut obs = [0.0; 2];
        env.step(&[1.0], &mut obs).unwrap();
        let [p1, v1] = [env.state()[0], env.state()[1]];
        env.set_difficulty(3.0).unwrap();
        assert!((env.gravity() - 0.0075).abs() < 1e-18);
        env.step(&[1.0], &mut obs).unwrap();
        let v2 = v1 - 0.0075 * (3.0 * p1).cos();
        assert!((env.state()[1] - v2).abs() < 1e-15);
        assert!((env.state()[0] - (p1 + v2)).abs() < 1e-15);
    }

    #[test]
    fn clips_velocity_and_stops_at_the_left_wall() {
        let mut obs = [0.0; 2];
        // 3p = -π/2: no gravity term, so v = 0.0695 + 0.001 is clipped to 0.07.
        let mut env = started([-std::f64::consts::PI / 6.0, 0.0695]);
        env.step(&[2.0], &mut obs).unwrap();
        assert_eq!(env.state()[1], 0.07);
        let mut env = started([-1.19, -0.05]);
        env.step(&[0.0], &mut obs).unwrap();
        assert_eq!(env.state(), [-1.2, 0.0]);
        // At the wall but moving right: velocity kept.
        let mut env = started([-1.2, 0.01]);
        env.step(&[2.0], &mut obs).unwrap();
        assert!(env.state()[1] > 0.0);
    }

    #[test]
    fn goal_at_half() {
        let mut obs = [0.0; 2];
        let mut env = started([0.49, 0.02]);
        let out = env.step(&[1.0], &mut obs).unwrap();
        assert!(env.state()[0] >= 0.5);
        assert!(out.terminated && !out.truncated);
        assert_eq!(out.reward, -1.0);
        assert!(env.step(&[1.0], &mut obs).is_err());
        let mut env = started([0.47, 0.02]);
        let out = env.step(&[1.0], &mut obs).unwrap();
        assert!(env.state()[0] < 0.5 && !out.terminated);
        // At the flag but rolling back: not a goal (goal_velocity = 0).
        let mut env = started([0.52, -0.001]);
        let out = env.step(&[1.0], &mut obs).unwrap();
        assert!(env.state()[0] >= 0.5 && env.state()[1] < 0.0 && !out.terminated);
    }

    #[test]
    fn truncates_at_200() {
        let mut env = MountainCar::new();
        let mut obs = [0.0; 2];
        env.reset(Some(2), &mut obs);
        for t in 1..=200 {
            let out = env.step(&[1.0], &mut obs).unwrap();
            assert!(!out.terminated);
            assert_eq!(out.truncated, t == 200);
        }
        assert!(matches!(
            env.step(&[1.0], &mut obs),
            Err(EnvError::NeedsReset(_))
        ));
    }
}
