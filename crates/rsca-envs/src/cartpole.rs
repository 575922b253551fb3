//! CartPole-v1, as `gymnasium/envs/classic_control/cartpole.py` (gymnasium 1.4.0) defines it.
//!
//! Explicit Euler (`kinematics_integrator = "euler"`) with `tau = 0.02`, force ±10 N,
//! termination at `|x| > 2.4` or `|θ| > 12°`, reward 1.0 on every step *including* the
//! terminating one, `gym.make`'s time limit of 500 steps.
//!
//! Knobs ([`CartPole::KNOBS`]): `gravity`, `force`, `pole_length`, `pole_mass`, `cart_mass`,
//! each a multiplier of gymnasium's nominal `gravity`, `force_mag`, `length`, `masspole`,
//! `masscart`; `total_mass` and `polemass_length` are recomputed after every change, as
//! gymnasium (which computes them once in `__init__`) would need by hand.

use rsca_core::ActionSpace;

use crate::episode::{Episode, ResetRng, check_level, check_state, discrete_index, write_obs};
use crate::knob::{self, KnobInfo};
use crate::{Env, EnvError, StepOutcome};

const ID: &str = "CartPole-v1";

// Positions in `CartPole::KNOBS` (and in the `multipliers` array).
const GRAVITY: usize = 0;
const FORCE: usize = 1;
const POLE_LENGTH: usize = 2;
const POLE_MASS: usize = 3;
const CART_MASS: usize = 4;

/// CartPole-v1 with gymnasium's exact dynamics. State `[x, ẋ, θ, θ̇]` in f64 (gymnasium's
/// `self.state` is a float64 array), observation the same four values cast to f32.
///
/// Difficulty knob (SPEC §6): the level *is* `gravity` in m/s² (nominal 9.8), read on every
/// step as in gymnasium. The other physical parameters have knobs ([`CartPole::KNOBS`]) and
/// setters that recompute `total_mass` and `polemass_length`, which gymnasium computes once
/// in `__init__`.
#[derive(Debug, Clone)]
pub struct CartPole {
    gravity: f64,
    force_mag: f64,
    masscart: f64,
    masspole: f64,
    total_mass: f64,
    length: f64,
    polemass_length: f64,
    /// The knobs' multipliers, in `KNOBS` order.
    multipliers: [f64; 5],
    state: [f64; 4],
    steps_beyond_terminated: Option<u32>,
    episode: Episode,
    rng: ResetRng,
    space: ActionSpace,
}

impl CartPole {
    /// Nominal magnitude of the push, N (gymnasium's `force_mag`; the `force` knob scales it,
    /// see [`CartPole::force_mag`]).
    pub const FORCE_MAG: f64 = 10.0;
    /// Seconds between state updates (gymnasium's `tau`).
    pub const TAU: f64 = 0.02;
    /// The cart position beyond which the episode terminates.
    pub const X_THRESHOLD: f64 = 2.4;
    /// The pole angle beyond which the episode terminates: gymnasium's
    /// `12 * 2 * math.pi / 360`, evaluated in the same order.
    pub const THETA_THRESHOLD_RADIANS: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
    /// Nominal gravity, m/s².
    pub const NOMINAL_GRAVITY: f64 = 9.8;
    /// Nominal cart mass, kg (`masscart`).
    pub const NOMINAL_MASSCART: f64 = 1.0;
    /// Nominal pole mass, kg (`masspole`).
    pub const NOMINAL_MASSPOLE: f64 = 0.1;
    /// Nominal half pole length, m (`length`).
    pub const NOMINAL_LENGTH: f64 = 0.5;
    /// The knobs, in this order: `gravity` (the difficulty level's), `force`, `pole_length`,
    /// `pole_mass`, `cart_mass`.
    pub const KNOBS: &'static [KnobInfo] = &[
        KnobInfo {
            name: "gravity",
            parameter: "gravity",
            nominal: Self::NOMINAL_GRAVITY,
            unit: "m/s²",
            description: "gravity; the difficulty level is gravity itself (9.8 × multiplier)",
        },
        KnobInfo {
            name: "force",
            parameter: "force_mag",
            nominal: Self::FORCE_MAG,
            unit: "N",
            description: "magnitude of the push of either action",
        },
        KnobInfo {
            name: "pole_length",
            parameter: "length",
            nominal: Self::NOMINAL_LENGTH,
            unit: "m",
            description: "half the pole's length; polemass_length recomputed",
        },
        KnobInfo {
            name: "pole_mass",
            parameter: "masspole",
            nominal: Self::NOMINAL_MASSPOLE,
            unit: "kg",
            description: "pole mass; total_mass and polemass_length recomputed",
        },
        KnobInfo {
            name: "cart_mass",
            parameter: "masscart",
            nominal: Self::NOMINAL_MASSCART,
            unit: "kg",
            description: "cart mass; total_mass recomputed",
        },
    ];
    /// `gym.make("CartPole-v1")`'s `max_episode_steps`.
    pub const MAX_EPISODE_STEPS: usize = 500;

    /// The environment `gym.make("CartPole-v1")` builds, not yet reset.
    pub fn new() -> Self {
        let masscart = Self::NOMINAL_MASSCART;
        let masspole = Self::NOMINAL_MASSPOLE;
        let length = Self::NOMINAL_LENGTH;
        CartPole {
            gravity: Self::NOMINAL_GRAVITY,
            force_mag: Self::FORCE_MAG,
            masscart,
            masspole,
            total_mass: masspole + masscart,
            length,
            polemass_length: masspole * length,
            multipliers: [1.0; 5],
            state: [0.0; 4],
            steps_beyond_terminated: None,
            episode: Episode::new(Self::MAX_EPISODE_STEPS),
            rng: ResetRng::new(),
            space: ActionSpace::Discrete { n: 2 },
        }
    }

    /// Like `gym.make("CartPole-v1", max_episode_steps=n)`.
    pub fn with_max_episode_steps(mut self, n: std::num::NonZeroUsize) -> Self {
        self.episode.set_max_steps(n.get());
        self
    }

    /// Gravity, m/s² (the difficulty level).
    pub fn gravity(&self) -> f64 {
        self.gravity
    }
    /// Magnitude of the push, N (`force_mag`: 10 × the `force` knob).
    pub fn force_mag(&self) -> f64 {
        self.force_mag
    }
    /// Cart mass, kg.
    pub fn masscart(&self) -> f64 {
        self.masscart
    }
    /// Pole mass, kg.
    pub fn masspole(&self) -> f64 {
        self.masspole
    }
    /// Half the pole's length, m (gymnasium's `length` is "actually half the pole's length").
    pub fn length(&self) -> f64 {
        self.length
    }
    /// `masspole + masscart`.
    pub fn total_mass(&self) -> f64 {
        self.total_mass
    }
    /// `masspole * length`.
    pub fn polemass_length(&self) -> f64 {
        self.polemass_length
    }
    /// gymnasium's `steps_beyond_terminated`: `None` until the terminating step, then `Some(0)`.
    /// (gymnasium counts further steps and gives them reward 0; here they return
    /// [`EnvError::NeedsReset`] instead.)
    pub fn steps_beyond_terminated(&self) -> Option<u32> {
        self.steps_beyond_terminated
    }
    /// Steps taken since the last reset (`TimeLimit`'s `_elapsed_steps`).
    pub fn elapsed_steps(&self) -> usize {
        self.episode.elapsed()
    }

    fn recompute_derived(&mut self) {
        self.total_mass = self.masspole + self.masscart;
        self.polemass_length = self.masspole * self.length;
    }

    /// Sets the cart mass and recomputes `total_mass`; effective from the next step. The
    /// `cart_mass` knob then reads `kg / 1.0`.
    /// Rejects non-finite or non-positive values with [`EnvError::BadDifficulty`].
    pub fn set_masscart(&mut self, kg: f64) -> Result<(), EnvError> {
        self.masscart = check_level(kg, ID)?;
        self.multipliers[CART_MASS] = kg / Self::NOMINAL_MASSCART;
        self.recompute_derived();
        Ok(())
    }
    /// Sets the pole mass and recomputes `total_mass` and `polemass_length`. The
    /// `pole_mass` knob then reads `kg / 0.1`.
    /// Rejects non-finite or non-positive values with [`EnvError::BadDifficulty`].
    pub fn set_masspole(&mut self, kg: f64) -> Result<(), EnvError> {
        self.masspole = check_level(kg, ID)?;
        self.multipliers[POLE_MASS] = kg / Self::NOMINAL_MASSPOLE;
        self.recompute_derived();
        Ok(())
    }
    /// Sets the (half) pole length and recomputes `polemass_length`. The `pole_length` knob
    /// then reads `m / 0.5`.
    /// Rejects non-finite or non-positive values with [`EnvError::BadDifficulty`].
    pub fn set_length(&mut self, m: f64) -> Result<(), EnvError> {
        self.length = check_level(m, ID)?;
        self.multipliers[POLE_LENGTH] = m / Self::NOMINAL_LENGTH;
        self.recompute_derived();
        Ok(())
    }

    fn observe(&self, obs: &mut [f32]) {
        let s = &self.state;
        write_obs(obs, &[s[0] as f32, s[1] as f32, s[2] as f32, s[3] as f32]);
    }
}

impl Default for CartPole {
    fn default() -> Self {
        Self::new()
    }
}

impl Env for CartPole {
    fn id(&self) -> &'static str {
        ID
    }
    fn obs_dim(&self) -> usize {
        4
    }
    fn action_space(&self) -> ActionSpace {
        self.space.clone()
    }
    fn max_episode_steps(&self) -> usize {
        self.episode.max_steps()
    }

    /// gymnasium: `self.state = self.np_random.uniform(low=-0.05, high=0.05, size=(4,))`.
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        self.rng.reseed(seed);
        for v in &mut self.state {
            *v = self.rng.uniform(-0.05, 0.05);
        }
        self.steps_beyond_terminated = None;
        self.episode.begin();
        self.observe(obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.space.check(action)?;
        self.episode.ensure_active(ID)?;
        let [x, x_dot, theta, theta_dot] = self.state;
        let force = if discrete_index(action) == 1 {
            self.force_mag
        } else {
            -self.force_mag
        };
        let costheta = theta.cos();
        let sintheta = theta.sin();
        // Operation order as in cartpole.py, so that results agree to the last bit.
        let temp =
            (force + self.polemass_length * (theta_dot * theta_dot) * sintheta) / self.total_mass;
        let thetaacc = (self.gravity * sintheta - costheta * temp)
            / (self.length * (4.0 / 3.0 - self.masspole * (costheta * costheta) / self.total_mass));
        let xacc = temp - self.polemass_length * thetaacc * costheta / self.total_mass;
        // kinematics_integrator == "euler": positions advance with the old velocities.
        let x = x + Self::TAU * x_dot;
        let x_dot = x_dot + Self::TAU * xacc;
        let theta = theta + Self::TAU * theta_dot;
        let theta_dot = theta_dot + Self::TAU * thetaacc;
        self.state = [x, x_dot, theta, theta_dot];

        // gymnasium's four comparisons, not `!range.contains(..)`, which would call a NaN
        // state terminated where gymnasium does not.
        #[allow(clippy::manual_range_contains)]
        let terminated = x < -Self::X_THRESHOLD
            || x > Self::X_THRESHOLD
            || theta < -Self::THETA_THRESHOLD_RADIANS
            || theta > Self::THETA_THRESHOLD_RADIANS;
        let reward = if !terminated {
            1.0
        } else if self.steps_beyond_terminated.is_none() {
            self.steps_beyond_terminated = Some(0);
            1.0
        } else {
            // Unreachable through `step` (the episode is over), kept to mirror gymnasium.
            self.steps_beyond_terminated = self.steps_beyond_terminated.map(|n| n + 1);
            0.0
        };
        let truncated = self.episode.finish_step(terminated);
        self.observe(obs);
        Ok(StepOutcome {
            reward,
            terminated,
            truncated,
        })
    }

    /// `[x, ẋ, θ, θ̇]`.
    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }

    /// Like `env.unwrapped.state = np.array(state)`: replaces the physics state only, leaving
    /// the step count and episode status alone.
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, 4, ID)?;
        self.state.copy_from_slice(state);
        Ok(())
    }

    /// `level` is the gravity in m/s²; the `gravity` knob then reads `level / 9.8`.
    fn set_difficulty(&mut self, level: f64) -> Result<(), EnvError> {
        self.gravity = check_level(level, ID)?;
        self.multipliers[GRAVITY] = level / Self::NOMINAL_GRAVITY;
        Ok(())
    }
    fn difficulty(&self) -> f64 {
        self.gravity
    }
    fn nominal_difficulty(&self) -> f64 {
        Self::NOMINAL_GRAVITY
    }
    fn knobs(&self) -> &'static [KnobInfo] {
        Self::KNOBS
    }
    fn set_knob(&mut self, name: &str, multiplier: f64) -> Result<(), EnvError> {
        let (i, m) = knob::resolve(Self::KNOBS, ID, name, multiplier)?;
        self.multipliers[i] = m;
        match i {
            GRAVITY => self.gravity = Self::NOMINAL_GRAVITY * m,
            FORCE => self.force_mag = Self::FORCE_MAG * m,
            POLE_LENGTH => self.length = Self::NOMINAL_LENGTH * m,
            POLE_MASS => self.masspole = Self::NOMINAL_MASSPOLE * m,
            // CART_MASS, the last one (`resolve` returned a valid position).
            _ => self.masscart = Self::NOMINAL_MASSCART * m,
        }
        self.recompute_derived();
        Ok(())
    }
    fn knob(&self, name: &str) -> Result<f64, EnvError> {
        Ok(self.multipliers[knob::find(Self::KNOBS, ID, name)?])
    }
    fn boxed_clone(&self) -> Box<dyn Env> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One Euler step of the Barto–Sutton–Anderson equations, written out independently.
    fn expected_step(s: [f64; 4], force: f64, g: f64) -> ([f64; 4], f64) {
        let (mc, mp, l, tau) = (1.0, 0.1, 0.5, 0.02);
        let (sin, cos) = s[2].sin_cos();
        let m = mc + mp;
        let temp = (force + mp * l * s[3].powi(2) * sin) / m;
        let th_acc = (g * sin - cos * temp) / (l * (4.0 / 3.0 - mp * cos.powi(2) / m));
        let x_acc = temp - mp * l * th_acc * cos / m;
        (
            [
                s[0] + tau * s[1],
                s[1] + tau * x_acc,
                s[2] + tau * s[3],
                s[3] + tau * th_acc,
            ],
            th_acc,
        )
    }

    fn started(state: [f64; 4]) -> CartPole {
        let mut env = CartPole::new();
        env.reset(Some(0), &mut [0.0; 4]);
        env.set_state(&state).unwrap();
        env
    }

    fn assert_close(a: &[f64], b: &[f64], tol: f64) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= tol, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn steps_follow_the_equations() {
        let s0 = [0.0, 0.0, 0.1, 0.0];
        let mut env = started(s0);
        let mut obs = [0.0; 4];
        let out = env.step(&[1.0], &mut obs).unwrap();
        let (s1, _) = expected_step(s0, 10.0, 9.8);
        assert_close(&env.state(), &s1, 1e-12);
        assert_eq!(out.reward, 1.0);
        assert!(!out.terminated && !out.truncated);
        assert_eq!(obs, s1.map(|v| v as f32));
        // Action 0 pushes left.
        env.step(&[0.0], &mut obs).unwrap();
        let (s2, _) = expected_step(s1, -10.0, 9.8);
        assert_close(&env.state(), &s2, 1e-12);
    }

    #[test]
    fn matches_gymnasium_literals() {
        // gymnasium 1.4.0: state [0, 0, 0.1, 0], actions 1 then 0.
        let mut env = started([0.0, 0.0, 0.1, 0.0]);
        let mut obs = [0.0; 4];
        env.step(&[1.0], &mut obs).unwrap();
        assert_eq!(
            env.state(),
            [0.0, 0.19355619172742766, 0.1, -0.25953280098204656]
        );
        env.step(&[0.0], &mut obs).unwrap();
        assert_eq!(
            env.state(),
            [
                0.0038711238345485533,
                -0.0028405768928003727,
                0.09480934398035908,
                0.06294162774852824
            ]
        );
        // The f32 observation, written as the f64 values gymnasium prints.
        assert_eq!(
            obs.map(f64::from),
            [
                0.0038711237721145153,
                -0.0028405769262462854,
                0.09480934590101242,
                0.06294162571430206
            ]
        );
    }

    #[test]
    fn gravity_change_mid_episode_changes_theta_acc_as_the_formula_says() {
        let mut env = started([0.0, 0.0, 0.1, 0.0]);
        let mut obs = [0.0; 4];
        env.step(&[1.0], &mut obs).unwrap();
        let s1: [f64; 4] = env.state().try_into().unwrap();
        env.set_difficulty(15.0).unwrap();
        assert_eq!(env.gravity(), 15.0);
        env.step(&[1.0], &mut obs).unwrap();
        let (s2, acc15) = expected_step(s1, 10.0, 15.0);
        let (_, acc98) = expected_step(s1, 10.0, 9.8);
        assert_close(&env.state(), &s2, 1e-12);
        // θ̈ is linear in g: the change is Δg·sinθ / (l(4/3 - mp cos²θ / M)).
        let (sin, cos) = s1[2].sin_cos();
        let dacc = (15.0 - 9.8) * sin / (0.5 * (4.0 / 3.0 - 0.1 * cos * cos / 1.1));
        assert!((acc15 - acc98 - dacc).abs() < 1e-12);
        let observed = (env.state()[3] - s1[3]) / 0.02;
        assert!((observed - acc15).abs() < 1e-9);
        // gymnasium 1.4.0 with `unwrapped.gravity = 15.0` before the second step.
        assert_eq!(
            env.state(),
            [
                0.0038711238345485533,
                0.38636357745656763,
                0.09480934398035908,
                -0.5023739913362658
            ]
        );
    }

    #[test]
    fn mass_and_length_setters_recompute_derived_terms() {
        let mut env = CartPole::new();
        env.set_masspole(0.2).unwrap();
        env.set_masscart(2.0).unwrap();
        env.set_length(0.75).unwrap();
        assert_eq!(env.total_mass(), 0.2 + 2.0);
        assert_eq!(env.polemass_length(), 0.2 * 0.75);
        assert!(env.set_length(0.0).is_err());
        assert!(env.set_masspole(f64::NAN).is_err());
        assert_eq!(env.length(), 0.75);
        assert_eq!(env.masspole(), 0.2);
    }

    #[test]
    fn termination_thresholds_are_strict() {
        let mut obs = [0.0; 4];
        // Exactly on the thresholds (zero velocities keep the state): not terminated.
        for s in [
            [2.4, 0.0, 0.0, 0.0],
            [-2.4, 0.0, 0.0, 0.0],
            [0.0, 0.0, CartPole::THETA_THRESHOLD_RADIANS, 0.0],
            [0.0, 0.0, -CartPole::THETA_THRESHOLD_RADIANS, 0.0],
        ] {
            let mut env = started(s);
            let out = env.step(&[1.0], &mut obs).unwrap();
            assert_eq!(env.state()[0], s[0]);
            assert_eq!(env.state()[2], s[2]);
            assert!(!out.terminated, "{s:?}");
        }
        // Just beyond: terminated, still reward 1.0, then NeedsReset.
        for s in [
            [2.39, 1.0, 0.0, 0.0],
            [-2.39, -1.0, 0.0, 0.0],
            [0.0, 0.0, 0.2, 0.5],
            [0.0, 0.0, -0.2, -0.5],
        ] {
            let mut env = started(s);
            let out = env.step(&[0.0], &mut obs).unwrap();
            assert!(out.terminated && !out.truncated, "{s:?}");
            assert_eq!(out.reward, 1.0);
            assert_eq!(env.steps_beyond_terminated(), Some(0));
            assert_eq!(
                env.step(&[0.0], &mut obs),
                Err(EnvError::NeedsReset("CartPole-v1"))
            );
        }
        assert!((CartPole::THETA_THRESHOLD_RADIANS - 12f64.to_radians()).abs() < 1e-15);
    }

    #[test]
    fn truncates_at_500() {
        let mut env = CartPole::new();
        let mut obs = [0.0; 4];
        env.reset(Some(3), &mut obs);
        for t in 1..=500 {
            let push = obs[2] + 0.5 * obs[3] + 0.05 * obs[0] + 0.1 * obs[1] > 0.0;
            let out = env.step(&[if push { 1.0 } else { 0.0 }], &mut obs).unwrap();
            assert!(!out.terminated, "fell at {t}");
            assert_eq!(out.truncated, t == 500, "step {t}");
        }
        assert_eq!(env.elapsed_steps(), 500);
        assert!(matches!(
            env.step(&[0.0], &mut obs),
            Err(EnvError::NeedsReset(_))
        ));
        env.reset(None, &mut obs);
        assert!(env.step(&[0.0], &mut obs).is_ok());
    }
}
