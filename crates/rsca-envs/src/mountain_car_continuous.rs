//! MountainCarContinuous-v0, as `gymnasium/envs/classic_control/continuous_mountain_car.py`
//! (gymnasium 1.4.0) defines it.
//!
//! `force = min(max(a, -1), 1)`, `v += force·0.0015 - 0.0025·cos(3p)`, `v` clipped to ±0.07,
//! `p += v` clipped to [-1.2, 0.6], velocity reset to 0 against the left wall, termination at
//! `p ≥ 0.45` with `v ≥ 0`, reward `100·[terminated] - 0.1·a²` with the *unclipped* action,
//! `gym.make`'s time limit of 999 steps.
//!
//! Knobs ([`MountainCarContinuous::KNOBS`]): `gravity` (the δ of the difficulty level, on
//! the `0.0025` gymnasium hard-codes) and `power`, a multiplier of gymnasium's `power =
//! 0.0015`. A scaled `power` enters the float32 arithmetic as gymnasium's attribute would
//! (rounded to float32 next to a float32 action).
//!
//! Precision, mirrored on purpose: gymnasium stores this env's state as a float32 array
//! after every step (`self.state = np.array([position, velocity], dtype=np.float32)`) while
//! `reset` leaves a float64 one, and NumPy 2's promotion rules (NEP 50: a Python float next to
//! a NumPy float32 becomes float32) make most of a step's arithmetic float32. [`step`] follows
//! the same types operation by operation, so the trajectories agree to the last bit rather
//! than drifting by float32 rounding.
//!
//! [`step`]: crate::Env::step

use rsca_core::ActionSpace;

use crate::episode::{Episode, ResetRng, check_level, check_state, write_obs};
use crate::knob::{self, KnobInfo};
use crate::{Env, EnvError, StepOutcome};

const ID: &str = "MountainCarContinuous-v0";

// Positions in `MountainCarContinuous::KNOBS`.
const GRAVITY: usize = 0;

/// MountainCarContinuous-v0 with gymnasium's exact dynamics. State `[position, velocity]`,
/// held as f64 values that are float32-representable after the first step (see the module
/// doc); observation cast to f32.
///
/// Difficulty knob (SPEC §6, "gravity ×δ"): the level is δ (nominal 1.0) and the gravity
/// coefficient is `0.0025 · δ`. gymnasium hard-codes `0.0025` in `step` (it has no `gravity`
/// attribute for this env); we scale it anyway so that both MountainCar variants share the
/// knob. At δ = 1 the dynamics are gymnasium's exactly.
#[derive(Debug, Clone)]
pub struct MountainCarContinuous {
    level: f64,
    gravity: f64,
    /// The `power` knob's multiplier.
    power_multiplier: f64,
    power: f64,
    state: [f64; 2],
    float32_state: bool,
    episode: Episode,
    rng: ResetRng,
    space: ActionSpace,
}

impl MountainCarContinuous {
    /// Lower action bound (`min_action`).
    pub const MIN_ACTION: f64 = -1.0;
    /// Upper action bound (`max_action`).
    pub const MAX_ACTION: f64 = 1.0;
    /// Left end of the track.
    pub const MIN_POSITION: f64 = -1.2;
    /// Right end of the track.
    pub const MAX_POSITION: f64 = 0.6;
    /// Speed limit.
    pub const MAX_SPEED: f64 = 0.07;
    /// Position of the flag (0.45 in this variant).
    pub const GOAL_POSITION: f64 = 0.45;
    /// Minimum velocity at the flag (gymnasium's default `goal_velocity=0`).
    pub const GOAL_VELOCITY: f64 = 0.0;
    /// Nominal engine power per unit action (gymnasium's `power`; the `power` knob scales
    /// it, see [`MountainCarContinuous::power`]).
    pub const POWER: f64 = 0.0015;
    /// The gravity coefficient gymnasium hard-codes.
    pub const NOMINAL_GRAVITY: f64 = 0.0025;
    /// `gym.make("MountainCarContinuous-v0")`'s `max_episode_steps`.
    pub const MAX_EPISODE_STEPS: usize = 999;
    /// Nominal δ.
    pub const NOMINAL_LEVEL: f64 = 1.0;
    /// The knobs, in this order: `gravity` (δ, the difficulty level), `power`.
    pub const KNOBS: &'static [KnobInfo] = &[
        KnobInfo {
            name: "gravity",
            parameter: "gravity",
            nominal: Self::NOMINAL_GRAVITY,
            unit: "",
            description: "δ, the difficulty level: the gravity coefficient 0.0025 × δ \
                          (a literal in gymnasium's step, no attribute)",
        },
        KnobInfo {
            name: "power",
            parameter: "power",
            nominal: Self::POWER,
            unit: "",
            description: "engine power per unit action",
        },
    ];

    /// The environment `gym.make("MountainCarContinuous-v0")` builds, not yet reset.
    pub fn new() -> Self {
        MountainCarContinuous {
            level: Self::NOMINAL_LEVEL,
            gravity: Self::NOMINAL_GRAVITY * Self::NOMINAL_LEVEL,
            power_multiplier: 1.0,
            power: Self::POWER,
            state: [0.0; 2],
            float32_state: false,
            episode: Episode::new(Self::MAX_EPISODE_STEPS),
            rng: ResetRng::new(),
            space: ActionSpace::uniform_box(Self::MIN_ACTION as f32, Self::MAX_ACTION as f32, 1),
        }
    }

    /// Like `gym.make("MountainCarContinuous-v0", max_episode_steps=n)`.
    pub fn with_max_episode_steps(mut self, n: std::num::NonZeroUsize) -> Self {
        self.episode.set_max_steps(n.get());
        self
    }

    /// The gravity coefficient, `0.0025 · δ`.
    pub fn gravity(&self) -> f64 {
        self.gravity
    }
    /// Engine power per unit action (`power`: 0.0015 × the `power` knob).
    pub fn power(&self) -> f64 {
        self.power
    }
    /// Whether gymnasium would hold the current state as float32 (true after any step,
    /// false after `reset` or [`Env::set_state`]).
    pub fn state_is_float32(&self) -> bool {
        self.float32_state
    }
    /// Steps taken since the last reset (`TimeLimit`'s `_elapsed_steps`).
    pub fn elapsed_steps(&self) -> usize {
        self.episode.elapsed()
    }

    /// Like `env.unwrapped.state = np.array(state, dtype=np.float32)`: the next step then
    /// computes in float32 as gymnasium does after its own steps. (`set_state` mirrors a
    /// float64 assignment instead.) Rejects non-finite values with [`EnvError::BadState`].
    pub fn set_state_f32(&mut self, state: [f32; 2]) -> Result<(), EnvError> {
        check_state(&[state[0] as f64, state[1] as f64], 2, ID)?;
        self.state = [state[0] as f64, state[1] as f64];
        self.float32_state = true;
        Ok(())
    }

    fn observe(&self, obs: &mut [f32]) {
        write_obs(obs, &[self.state[0] as f32, self.state[1] as f32]);
    }

    /// The step on a float64 state (right after `reset`): NumPy float64 arithmetic except for
    /// the acceleration term, which is float32 when the action was not clipped.
    fn advance_f64(&self, a: f32) -> (f64, f64, bool) {
        let [mut position, mut velocity] = self.state;
        let gterm = self.gravity * (3.0 * position).cos();
        velocity += accel(a, self.power, gterm);
        velocity = velocity.clamp(-Self::MAX_SPEED, Self::MAX_SPEED);
        position += velocity;
        position = position.clamp(Self::MIN_POSITION, Self::MAX_POSITION);
        if position == Self::MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        let terminated = position >= Self::GOAL_POSITION && velocity >= Self::GOAL_VELOCITY;
        (position, velocity, terminated)
    }

    /// The step on a float32 state: every NumPy operation is float32, with gymnasium's Python
    /// float constants rounded to float32 (NEP 50); only `math.cos` runs in double.
    fn advance_f32(&self, a: f32) -> (f64, f64, bool) {
        let mut position = self.state[0] as f32;
        let mut velocity = self.state[1] as f32;
        let gterm = self.gravity * ((3.0f32 * position) as f64).cos();
        velocity += accel(a, self.power, gterm) as f32;
        let max_speed = Self::MAX_SPEED as f32;
        velocity = velocity.clamp(-max_speed, max_speed);
        position += velocity;
        let (min_p, max_p) = (Self::MIN_POSITION as f32, Self::MAX_POSITION as f32);
        position = position.clamp(min_p, max_p);
        if position == min_p && velocity < 0.0 {
            velocity = 0.0;
        }
        // The goal test too is a float32 comparison: `p >= 0.45` holds at p = f32(0.45).
        let terminated = position >= Self::GOAL_POSITION as f32 && velocity >= 0.0;
        (position as f64, velocity as f64, terminated)
    }
}

/// `force * self.power - gterm`. Unclipped, `force` is the action's NumPy float32, so the
/// product and the difference are float32; clipped, it is the Python float ±1.0 and the
/// whole expression is double.
fn accel(a: f32, power: f64, gterm: f64) -> f64 {
    if (a as f64) < MountainCarContinuous::MIN_ACTION {
        MountainCarContinuous::MIN_ACTION * power - gterm
    } else if (a as f64) > MountainCarContinuous::MAX_ACTION {
        MountainCarContinuous::MAX_ACTION * power - gterm
    } else {
        (a * power as f32 - gterm as f32) as f64
    }
}

impl Default for MountainCarContinuous {
    fn default() -> Self {
        Self::new()
    }
}

impl Env for MountainCarContinuous {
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

    /// gymnasium: `np.array([self.np_random.uniform(low=-0.6, high=-0.4), 0])` (float64).
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        self.rng.reseed(seed);
        self.state = [self.rng.uniform(-0.6, -0.4), 0.0];
        self.float32_state = false;
        self.episode.begin();
        self.observe(obs);
    }

    /// Out-of-range actions are clipped to [-1, 1] for the force (as gymnasium's
    /// `min(max(action[0], min_action), max_action)`), while the 0.1·a² cost uses the action
    /// as given, as gymnasium's reward does.
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.space.check(action)?;
        self.episode.ensure_active(ID)?;
        let a = action[0];
        let (position, velocity, terminated) = if self.float32_state {
            self.advance_f32(a)
        } else {
            self.advance_f64(a)
        };
        let bonus = if terminated { 100.0 } else { 0.0 };
        let a = a as f64;
        let reward = bonus - a * a * 0.1;
        self.state = [position as f32 as f64, velocity as f32 as f64];
        self.float32_state = true;
        let truncated = self.episode.finish_step(terminated);
        self.observe(obs);
        Ok(StepOutcome {
            reward,
            terminated,
            truncated,
        })
    }

    /// `[position, velocity]`.
    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }

    /// Like `env.unwrapped.state = np.array(state)` (float64): replaces the physics state
    /// only; the next step computes as right after `reset`.
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, 2, ID)?;
        self.state.copy_from_slice(state);
        self.float32_state = false;
        Ok(())
    }

    /// `level` is δ, gravity coefficient `0.0025 · δ`.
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
            self.power_multiplier = m;
            self.power = Self::POWER * m;
            Ok(())
        }
    }
    fn knob(&self, name: &str) -> Result<f64, EnvError> {
        if knob::find(Self::KNOBS, ID, name)? == GRAVITY {
            Ok(self.level)
        } else {
            Ok(self.power_multiplier)
        }
    }
    fn boxed_clone(&self) -> Box<dyn Env> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn started(state: [f64; 2]) -> MountainCarContinuous {
        let mut env = MountainCarContinuous::new();
        env.reset(Some(0), &mut [0.0; 2]);
        env.set_state(&state).unwrap();
        env
    }

    #[test]
    fn steps_follow_the_equations() {
        let mut env = started([-0.5, 0.01]);
        let mut obs = [0.0; 2];
        let out = env.step(&[0.5], &mut obs).unwrap();
        let v1 = 0.01 + 0.5 * 0.0015 - 0.0025 * (-1.5f64).cos();
        let p1 = -0.5 + v1;
        // float32 arithmetic and storage: agreement to float32 precision.
        assert!((env.state()[1] - v1).abs() < 1e-9);
        assert!((env.state()[0] - p1).abs() < 1e-7);
        assert!((out.reward - (-0.1 * 0.25)).abs() < 1e-12);
        assert!(env.state_is_float32());
        // gymnasium 1.4.0 (NumPy 2.4), same state and actions [0.5] then [-2.0].
        assert_eq!(env.state(), [-0.489426851272583, 0.010573157109320164]);
        assert_eq!(out.reward, -0.025);
        let out = env.step(&[-2.0], &mut obs).unwrap();
        assert_eq!(env.state(), [-0.4806095361709595, 0.00881731603294611]);
        // The force was clipped to -1, the cost uses the action as given.
        assert_eq!(out.reward, -0.4);
        let v2 = env.state()[1];
        let expected_v2 =
            0.010573157109320164 - 0.0015 - 0.0025 * (3.0 * -0.489426851272583f64).cos();
        assert!((v2 - expected_v2).abs() < 1e-9);
        assert_eq!(obs, [env.state()[0] as f32, env.state()[1] as f32]);
    }

    #[test]
    fn gravity_change_mid_episode() {
        let mut env = started([-0.5, 0.01]);
        let mut obs = [0.0; 2];
        env.step(&[0.0], &mut obs).unwrap();
        let [p1, v1] = [env.state()[0], env.state()[1]];
        env.set_difficulty(2.0).unwrap();
        assert_eq!(env.gravity(), 0.005);
        env.step(&[0.0], &mut obs).unwrap();
        let v2 = v1 - 0.005 * (3.0 * p1).cos();
        assert!((env.state()[1] - v2).abs() < 1e-9);
        assert!((env.state()[0] - (p1 + v2)).abs() < 1e-7);
    }

    #[test]
    fn goal_bonus_and_boundary() {
        let mut obs = [0.0; 2];
        let mut env = started([0.44, 0.02]);
        let out = env.step(&[1.0], &mut obs).unwrap();
        assert!(out.terminated && !out.truncated);
        assert!((out.reward - (100.0 - 0.1)).abs() < 1e-12);
        assert!(env.step(&[1.0], &mut obs).is_err());
        let mut env = started([0.40, 0.02]);
        let out = env.step(&[1.0], &mut obs).unwrap();
        assert!(!out.terminated);
        // On a float32 state the goal test compares with f32(0.45) < 0.45, as NumPy does:
        // gymnasium 1.4.0 terminates this step at p = 0.44999998807907104 (reward 99.98667…).
        let mut env = started([0.0, 0.0]);
        env.set_state_f32([0.45, 0.0]).unwrap();
        let a = 0.365_011_3_f32; // cancels gravity exactly in float32: v stays 0
        let out = env.step(&[a], &mut obs).unwrap();
        assert_eq!(env.state(), [0.45f32 as f64, 0.0]);
        assert!(env.state()[0] < 0.45);
        assert!(out.terminated);
        assert_eq!(out.reward, 100.0 - (a as f64) * (a as f64) * 0.1);
    }

    #[test]
    fn left_wall_and_speed_limit() {
        let mut obs = [0.0; 2];
        let mut env = started([-1.19, -0.06]);
        env.step(&[-1.0], &mut obs).unwrap();
        assert_eq!(env.state(), [-1.2f32 as f64, 0.0]);
        let mut env = started([-std::f64::consts::PI / 6.0, 0.0695]);
        env.step(&[1.0], &mut obs).unwrap();
        assert_eq!(env.state()[1], 0.07f32 as f64);
    }

    #[test]
    fn truncates_at_999() {
        let mut env = MountainCarContinuous::new();
        let mut obs = [0.0; 2];
        env.reset(Some(4), &mut obs);
        for t in 1..=999 {
            let out = env.step(&[0.0], &mut obs).unwrap();
            assert!(!out.terminated);
            assert_eq!(out.truncated, t == 999);
        }
        assert!(env.step(&[0.0], &mut obs).is_err());
    }
}
