//! Pendulum-v1, as `gymnasium/envs/classic_control/pendulum.py` (gymnasium 1.4.0) defines it.
//!
//! `u = clip(a, -2, 2)`, cost `angle_normalize(θ)² + 0.1·θ̇² + 0.001·u²` (reward `-cost`, on
//! the state *before* the step), semi-implicit Euler with `dt = 0.05`:
//! `θ̇' = clip(θ̇ + (3g/(2l)·sin θ + 3/(m l²)·u)·dt, ±8)`, `θ' = θ + θ̇'·dt` (θ not wrapped).
//! Never terminates; `gym.make`'s time limit of 200 steps truncates.
//!
//! Knobs ([`Pendulum::KNOBS`]): `gravity`, `mass`, `length`, multipliers of gymnasium's `g`,
//! `m`, `l`, and `torque`, a gain on the applied torque after the ±2 clip (see
//! [`Pendulum`]).

use std::f64::consts::PI;

use rsca_core::ActionSpace;

use crate::episode::{Episode, ResetRng, check_level, check_state, py_square, write_obs};
use crate::knob::{self, KnobInfo};
use crate::{Env, EnvError, StepOutcome};

const ID: &str = "Pendulum-v1";

// Positions in `Pendulum::KNOBS` (and in the `multipliers` array).
const GRAVITY: usize = 0;
const MASS: usize = 1;
const LENGTH: usize = 2;
const TORQUE: usize = 3;

/// Pendulum-v1 with gymnasium's exact dynamics. State `[θ, θ̇]` in f64; observation
/// `[cos θ, sin θ, θ̇]` computed in f64 and cast to f32 (gymnasium's `_get_obs`).
///
/// gymnasium's action is a float32 array, and NumPy 2 (NEP 50) keeps the two terms that
/// involve it in float32: `0.001 * u**2` and `3.0 / (m * l**2) * u`. They are computed in
/// f32 here too, so that states agree to the last bit. Rewards can still differ by one f32
/// ulp of `0.001·u²` (≤ 3e-10): NumPy's float32 `u**2` goes through a `pow` that is not
/// correctly rounded, where `u * u` here is.
///
/// Difficulty knob (SPEC §6): the level *is* `g` in m/s² (nominal 10.0, gymnasium's default;
/// read every step). The sweep range 10 → 15 is a project choice (see
/// [`crate::difficulty_range`]).
///
/// The `torque` knob is a *gain* `k` on the torque the dynamics receive: the action is still
/// clipped to ±2 (gymnasium's `max_torque`, the action space `Box(-2, 2)` unchanged), and
/// then `3/(m l²)·u` becomes `k·3/(m l²)·u`. The cost keeps the commanded `u` (so the reward
/// function is the same at every gain) and so does [`Pendulum::last_u`]. A gain is the shift
/// a controller cannot see in its own actions: every action has a different effect. Scaling
/// `max_torque` instead would act only on the actions beyond the new bound below ×1, and
/// above ×1 would need a wider action space than `Box(-2, 2)`.
#[derive(Debug, Clone)]
pub struct Pendulum {
    g: f64,
    m: f64,
    l: f64,
    /// The knobs' multipliers, in `KNOBS` order (`[TORQUE]` is the torque gain itself).
    multipliers: [f64; 4],
    state: [f64; 2],
    last_u: Option<f32>,
    episode: Episode,
    rng: ResetRng,
    space: ActionSpace,
}

impl Pendulum {
    /// Velocity limit (`max_speed`).
    pub const MAX_SPEED: f64 = 8.0;
    /// Torque limit (`max_torque`).
    pub const MAX_TORQUE: f64 = 2.0;
    /// Time step, s (`dt`).
    pub const DT: f64 = 0.05;
    /// gymnasium's default `g`.
    pub const NOMINAL_G: f64 = 10.0;
    /// Nominal mass `m`, kg.
    pub const NOMINAL_M: f64 = 1.0;
    /// Nominal length `l`, m.
    pub const NOMINAL_L: f64 = 1.0;
    /// The knobs, in this order: `gravity` (the difficulty level's), `mass`, `length`,
    /// `torque`.
    pub const KNOBS: &'static [KnobInfo] = &[
        KnobInfo {
            name: "gravity",
            parameter: "g",
            nominal: Self::NOMINAL_G,
            unit: "m/s²",
            description: "gravity; the difficulty level is g itself (10 × multiplier)",
        },
        KnobInfo {
            name: "mass",
            parameter: "m",
            nominal: Self::NOMINAL_M,
            unit: "kg",
            description: "pendulum mass (enters the torque term 3/(m l²)·u only)",
        },
        KnobInfo {
            name: "length",
            parameter: "l",
            nominal: Self::NOMINAL_L,
            unit: "m",
            description: "pendulum length (3g/(2l)·sin θ and 3/(m l²)·u)",
        },
        KnobInfo {
            name: "torque",
            parameter: "u",
            nominal: 1.0,
            unit: "",
            description: "gain on the applied torque after the ±2 clip; max_torque, the \
                          action space and the cost's u unchanged",
        },
    ];
    /// `gym.make("Pendulum-v1")`'s `max_episode_steps`.
    pub const MAX_EPISODE_STEPS: usize = 200;

    /// The environment `gym.make("Pendulum-v1")` builds, not yet reset.
    pub fn new() -> Self {
        Pendulum {
            g: Self::NOMINAL_G,
            m: Self::NOMINAL_M,
            l: Self::NOMINAL_L,
            multipliers: [1.0; 4],
            state: [0.0; 2],
            last_u: None,
            episode: Episode::new(Self::MAX_EPISODE_STEPS),
            rng: ResetRng::new(),
            space: ActionSpace::uniform_box(-Self::MAX_TORQUE as f32, Self::MAX_TORQUE as f32, 1),
        }
    }

    /// Like `gym.make("Pendulum-v1", max_episode_steps=n)`.
    pub fn with_max_episode_steps(mut self, n: std::num::NonZeroUsize) -> Self {
        self.episode.set_max_steps(n.get());
        self
    }

    /// Gravity `g`, m/s² (the difficulty level).
    pub fn g(&self) -> f64 {
        self.g
    }
    /// Mass `m`, kg.
    pub fn m(&self) -> f64 {
        self.m
    }
    /// Length `l`, m.
    pub fn l(&self) -> f64 {
        self.l
    }
    /// The gain on the applied torque (the `torque` knob, 1 nominal).
    pub fn torque_gain(&self) -> f64 {
        self.multipliers[TORQUE]
    }
    /// The clipped torque of the last step (gymnasium's `last_u`); `None` after `reset`.
    pub fn last_u(&self) -> Option<f32> {
        self.last_u
    }
    /// Steps taken since the last reset (`TimeLimit`'s `_elapsed_steps`).
    pub fn elapsed_steps(&self) -> usize {
        self.episode.elapsed()
    }

    fn observe(&self, obs: &mut [f32]) {
        let [th, thdot] = self.state;
        write_obs(obs, &[th.cos() as f32, th.sin() as f32, thdot as f32]);
    }
}

/// gymnasium's `angle_normalize(x) = ((x + pi) % (2 * pi)) - pi`, with NumPy's `%` (the result
/// takes the divisor's sign).
pub fn angle_normalize(x: f64) -> f64 {
    let b = 2.0 * PI;
    let mut r = (x + PI) % b;
    if r != 0.0 {
        if (r < 0.0) != (b < 0.0) {
            r += b;
        }
    } else {
        r = 0.0;
    }
    r - PI
}

impl Default for Pendulum {
    fn default() -> Self {
        Self::new()
    }
}

impl Env for Pendulum {
    fn id(&self) -> &'static str {
        ID
    }
    fn obs_dim(&self) -> usize {
        3
    }
    fn action_space(&self) -> ActionSpace {
        self.space.clone()
    }
    fn max_episode_steps(&self) -> usize {
        self.episode.max_steps()
    }

    /// gymnasium: `uniform(low=[-pi, -1], high=[pi, 1])`, θ drawn first.
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        self.rng.reseed(seed);
        let th = self.rng.uniform(-PI, PI);
        let thdot = self.rng.uniform(-1.0, 1.0);
        self.state = [th, thdot];
        self.last_u = None;
        self.episode.begin();
        self.observe(obs);
    }

    /// Out-of-range torques are clipped to ±2 before use, cost included (gymnasium clips `u`
    /// first); the `torque` gain applies after the clip, to the dynamics only.
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.space.check(action)?;
        self.episode.ensure_active(ID)?;
        let [th, thdot] = self.state;
        let (g, m, l, dt) = (self.g, self.m, self.l, Self::DT);
        let max_torque = Self::MAX_TORQUE as f32;
        let u = action[0].clamp(-max_torque, max_torque);
        self.last_u = Some(u);
        // `** 2` on float64 is libm's pow (see `py_square`); on the float32 `u` it is exact.
        let costs =
            py_square(angle_normalize(th)) + 0.1 * py_square(thdot) + (0.001f32 * (u * u)) as f64;
        // The gain multiplies the float32 term in f64: at gain 1 the term is gymnasium's.
        let torque_term = ((3.0 / (m * (l * l))) as f32 * u) as f64 * self.multipliers[TORQUE];
        let newthdot = thdot + (3.0 * g / (2.0 * l) * th.sin() + torque_term) * dt;
        let newthdot = newthdot.clamp(-Self::MAX_SPEED, Self::MAX_SPEED);
        let newth = th + newthdot * dt;
        self.state = [newth, newthdot];
        let truncated = self.episode.finish_step(false);
        self.observe(obs);
        Ok(StepOutcome {
            reward: -costs,
            terminated: false,
            truncated,
        })
    }

    /// `[θ, θ̇]`.
    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }

    /// Like `env.unwrapped.state = np.array(state)`: replaces the physics state only.
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, 2, ID)?;
        self.state.copy_from_slice(state);
        Ok(())
    }

    /// `level` is `g` in m/s²; the `gravity` knob then reads `level / 10`.
    fn set_difficulty(&mut self, level: f64) -> Result<(), EnvError> {
        self.g = check_level(level, ID)?;
        self.multipliers[GRAVITY] = level / Self::NOMINAL_G;
        Ok(())
    }
    fn difficulty(&self) -> f64 {
        self.g
    }
    fn nominal_difficulty(&self) -> f64 {
        Self::NOMINAL_G
    }
    fn knobs(&self) -> &'static [KnobInfo] {
        Self::KNOBS
    }
    fn set_knob(&mut self, name: &str, multiplier: f64) -> Result<(), EnvError> {
        let (i, k) = knob::resolve(Self::KNOBS, ID, name, multiplier)?;
        self.multipliers[i] = k;
        match i {
            GRAVITY => self.g = Self::NOMINAL_G * k,
            MASS => self.m = Self::NOMINAL_M * k,
            LENGTH => self.l = Self::NOMINAL_L * k,
            // TORQUE: read from `multipliers` in `step`.
            _ => {}
        }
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

    fn started(state: [f64; 2]) -> Pendulum {
        let mut env = Pendulum::new();
        env.reset(Some(0), &mut [0.0; 3]);
        env.set_state(&state).unwrap();
        env
    }

    #[test]
    fn steps_follow_the_equations() {
        let mut env = started([1.0, -0.5]);
        let mut obs = [0.0; 3];
        let out = env.step(&[1.5], &mut obs).unwrap();
        let cost = 1.0 + 0.1 * 0.25 + 0.001 * 2.25;
        let thdot = -0.5 + (3.0 * 10.0 / 2.0 * 1f64.sin() + 3.0 * 1.5) * 0.05;
        let th = 1.0 + thdot * 0.05;
        assert!((out.reward + cost).abs() < 1e-9);
        assert!((env.state()[1] - thdot).abs() < 1e-7);
        assert!((env.state()[0] - th).abs() < 1e-8);
        assert!(!out.terminated && !out.truncated);
        assert_eq!(obs, [th.cos() as f32, th.sin() as f32, thdot as f32]);
        // gymnasium 1.4.0 (NumPy 2.4): same state, actions [1.5] then [3.0].
        assert_eq!(env.state(), [1.0178051619302961, 0.3561032386059225]);
        assert_eq!(out.reward, -1.027250000135973);
        // 3.0 is clipped to the 2.0 limit, in the dynamics and in the cost.
        let out = env.step(&[3.0], &mut obs).unwrap();
        assert_eq!(env.last_u(), Some(2.0));
        assert_eq!(env.state(), [1.0825212213701767, 1.2943211887976127]);
        assert_eq!(out.reward, -1.0526082994965085);
        let (th1, w1) = (1.0178051619302961f64, 0.3561032386059225f64);
        let cost = th1 * th1 + 0.1 * w1 * w1 + 0.001 * 4.0;
        assert!((out.reward + cost).abs() < 1e-9);
    }

    #[test]
    fn g_change_mid_episode() {
        let mut env = started([1.0, -0.5]);
        let mut obs = [0.0; 3];
        env.step(&[1.5], &mut obs).unwrap();
        let [th1, w1] = [env.state()[0], env.state()[1]];
        env.set_difficulty(15.0).unwrap();
        assert_eq!(env.g(), 15.0);
        env.step(&[1.5], &mut obs).unwrap();
        let w2 = w1 + (3.0 * 15.0 / 2.0 * th1.sin() + 3.0 * 1.5) * 0.05;
        assert!((env.state()[1] - w2).abs() < 1e-7);
        assert!((env.state()[0] - (th1 + w2 * 0.05)).abs() < 1e-8);
        // gymnasium 1.4.0 with `unwrapped.g = 15.0` before the second step.
        assert_eq!(env.state(), [1.094726670124969, 1.5384301638934579]);
    }

    #[test]
    fn velocity_is_clipped_and_angle_normalized_in_the_cost() {
        let mut obs = [0.0; 3];
        let mut env = started([PI / 2.0, 7.9]);
        env.step(&[2.0], &mut obs).unwrap();
        assert_eq!(env.state()[1], 8.0);
        assert_eq!(env.state()[0], PI / 2.0 + 8.0 * 0.05);
        // θ = 2π + 0.5 costs like 0.5 (plus the float error of the shift).
        let mut env = started([2.0 * PI + 0.5, 0.0]);
        let out = env.step(&[0.0], &mut obs).unwrap();
        assert!((out.reward + 0.25).abs() < 1e-12);
        assert!((angle_normalize(-0.5) + 0.5).abs() < 1e-15);
        assert!((angle_normalize(3.0 * PI) - (-PI)).abs() < 1e-12);
        assert!((angle_normalize(-7.0) - (-7.0 + 2.0 * PI)).abs() < 1e-12);
    }

    #[test]
    fn truncates_at_200_never_terminates() {
        let mut env = Pendulum::new();
        let mut obs = [0.0; 3];
        env.reset(Some(5), &mut obs);
        for t in 1..=200 {
            let a = if t % 7 < 3 { 2.0 } else { -2.0 };
            let out = env.step(&[a], &mut obs).unwrap();
            assert!(!out.terminated);
            assert!(out.reward <= 0.0);
            assert_eq!(out.truncated, t == 200);
        }
        assert!(matches!(
            env.step(&[0.0], &mut obs),
            Err(EnvError::NeedsReset(_))
        ));
    }
}
