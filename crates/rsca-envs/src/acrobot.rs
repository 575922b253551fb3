//! Acrobot-v1, as `gymnasium/envs/classic_control/acrobot.py` (gymnasium 1.4.0) defines it.
//!
//! One RK4 step of `dt = 0.2` s over the "book" dynamics (`book_or_nips = "book"`), then
//! `wrap` of both angles into [-π, π] and `bound` of the velocities to ±4π, ±9π; torque
//! `AVAIL_TORQUE[a] = [-1, 0, +1]` without noise (`torque_noise_max = 0`); reward -1 per step,
//! 0 on the terminating one; termination when `-cos θ1 - cos(θ2 + θ1) > 1`; `gym.make`'s
//! time limit of 500 steps.
//!
//! Knobs ([`Acrobot::KNOBS`]): `links` (the δ of the difficulty level), `link_mass` (both
//! masses, on top of δ), `torque` (the magnitude of `AVAIL_TORQUE`) and `gravity` (the
//! `g = 9.8` that gymnasium hard-codes as a local of `_dsdt`, a field here).

use std::f64::consts::PI;

use rsca_core::ActionSpace;

use crate::episode::{
    Episode, ResetRng, check_level, check_state, discrete_index, py_cube, py_square as sq,
    write_obs,
};
use crate::knob::{self, KnobInfo};
use crate::{Env, EnvError, StepOutcome};

const ID: &str = "Acrobot-v1";

// Positions in `Acrobot::KNOBS` (and in the `multipliers` array).
const LINKS: usize = 0;
const LINK_MASS: usize = 1;
const TORQUE: usize = 2;
const GRAVITY: usize = 3;

/// Acrobot-v1 with gymnasium's exact dynamics. State `[θ1, θ2, θ̇1, θ̇2]` in f64; observation
/// `[cos θ1, sin θ1, cos θ2, sin θ2, θ̇1, θ̇2]` computed in f64 and cast to f32 (gymnasium's
/// `_get_ob`).
///
/// Difficulty knob (SPEC §6, "link lengths and masses ×δ"): the level is δ (nominal 1.0) and
/// sets `LINK_LENGTH_1 = LINK_LENGTH_2 = δ`, `LINK_MASS_1 = LINK_MASS_2 = δ`,
/// `LINK_COM_POS_1 = LINK_COM_POS_2 = 0.5 δ` and `LINK_MOI = δ³`. The moment of inertia scales
/// with δ³ because a rod's inertia goes as m·l² and both m and l scale by δ (project choice;
/// gymnasium has no such knob). Two gymnasium facts carry over unchanged: `LINK_LENGTH_2` does
/// not enter `_dsdt`, and `_terminal` tests `-cos θ1 - cos(θ1 + θ2) > 1` whatever the lengths.
///
/// The `link_mass` knob multiplies both masses on top of δ (`LINK_MASS_i = 1.0 · δ · k`), so
/// `links` and `link_mass` compose; `torque` scales the applied torque `AVAIL_TORQUE[a]`;
/// `gravity` scales `g`. The velocity bounds `MAX_VEL_1`, `MAX_VEL_2` stay as they are.
#[derive(Debug, Clone)]
pub struct Acrobot {
    /// The knobs' multipliers, in `KNOBS` order (`[LINKS]` is the difficulty level δ).
    multipliers: [f64; 4],
    gravity: f64,
    link_length_1: f64,
    link_length_2: f64,
    link_mass_1: f64,
    link_mass_2: f64,
    link_com_pos_1: f64,
    link_com_pos_2: f64,
    link_moi: f64,
    state: [f64; 4],
    episode: Episode,
    rng: ResetRng,
    space: ActionSpace,
}

impl Acrobot {
    /// Integration time step, s (gymnasium's `dt`).
    pub const DT: f64 = 0.2;
    /// Nominal gravity, m/s², hard-coded as a local `g = 9.8` in gymnasium's `_dsdt` (the
    /// `gravity` knob scales it, see [`Acrobot::gravity`]).
    pub const GRAVITY: f64 = 9.8;
    /// Velocity bound of joint 1 (`MAX_VEL_1 = 4 * pi`).
    pub const MAX_VEL_1: f64 = 4.0 * PI;
    /// Velocity bound of joint 2 (`MAX_VEL_2 = 9 * pi`).
    pub const MAX_VEL_2: f64 = 9.0 * PI;
    /// Nominal torque of each action, N·m (`AVAIL_TORQUE`; the `torque` knob scales it).
    pub const AVAIL_TORQUE: [f64; 3] = [-1.0, 0.0, 1.0];
    /// `gym.make("Acrobot-v1")`'s `max_episode_steps`.
    pub const MAX_EPISODE_STEPS: usize = 500;
    /// Nominal δ.
    pub const NOMINAL_LEVEL: f64 = 1.0;
    /// The knobs, in this order: `links` (δ, the difficulty level), `link_mass`, `torque`,
    /// `gravity`.
    pub const KNOBS: &'static [KnobInfo] = &[
        KnobInfo {
            name: "links",
            parameter: "LINK_LENGTH_1, LINK_LENGTH_2, LINK_MASS_1, LINK_MASS_2, \
                        LINK_COM_POS_1, LINK_COM_POS_2, LINK_MOI",
            nominal: 1.0,
            unit: "m",
            description: "δ, the difficulty level: link lengths, masses and centre-of-mass \
                          positions ×δ, moment of inertia ×δ³",
        },
        KnobInfo {
            name: "link_mass",
            parameter: "LINK_MASS_1, LINK_MASS_2",
            nominal: 1.0,
            unit: "kg",
            description: "both link masses, on top of δ (inertia unchanged)",
        },
        KnobInfo {
            name: "torque",
            parameter: "AVAIL_TORQUE",
            nominal: 1.0,
            unit: "N·m",
            description: "magnitude of the torque actions 0 and 2 apply (−1, +1 nominal)",
        },
        KnobInfo {
            name: "gravity",
            parameter: "g",
            nominal: Self::GRAVITY,
            unit: "m/s²",
            description: "gravity (a local 9.8 in gymnasium's _dsdt)",
        },
    ];

    /// The environment `gym.make("Acrobot-v1")` builds, not yet reset.
    pub fn new() -> Self {
        let mut env = Acrobot {
            multipliers: [1.0; 4],
            gravity: Self::GRAVITY,
            link_length_1: 1.0,
            link_length_2: 1.0,
            link_mass_1: 1.0,
            link_mass_2: 1.0,
            link_com_pos_1: 0.5,
            link_com_pos_2: 0.5,
            link_moi: 1.0,
            state: [0.0; 4],
            episode: Episode::new(Self::MAX_EPISODE_STEPS),
            rng: ResetRng::new(),
            space: ActionSpace::Discrete { n: 3 },
        };
        env.apply_links();
        env
    }

    /// Like `gym.make("Acrobot-v1", max_episode_steps=n)`.
    pub fn with_max_episode_steps(mut self, n: std::num::NonZeroUsize) -> Self {
        self.episode.set_max_steps(n.get());
        self
    }

    /// Sets the `LINK_*` parameters from the `links` (δ) and `link_mass` multipliers. At
    /// `link_mass` 1 the masses are `1.0 * δ` exactly as before the knob existed.
    fn apply_links(&mut self) {
        let delta = self.multipliers[LINKS];
        let mass = self.multipliers[LINK_MASS];
        self.link_length_1 = 1.0 * delta;
        self.link_length_2 = 1.0 * delta;
        self.link_mass_1 = 1.0 * delta * mass;
        self.link_mass_2 = 1.0 * delta * mass;
        self.link_com_pos_1 = 0.5 * delta;
        self.link_com_pos_2 = 0.5 * delta;
        self.link_moi = 1.0 * py_cube(delta);
    }

    /// Gravity `g`, m/s² (9.8 × the `gravity` knob).
    pub fn gravity(&self) -> f64 {
        self.gravity
    }
    /// The torque of `AVAIL_TORQUE`'s +1 action, N·m (1 × the `torque` knob).
    pub fn torque(&self) -> f64 {
        Self::AVAIL_TORQUE[2] * self.multipliers[TORQUE]
    }
    /// `LINK_LENGTH_1`, m.
    pub fn link_length_1(&self) -> f64 {
        self.link_length_1
    }
    /// `LINK_LENGTH_2`, m (unused by gymnasium's dynamics, kept for completeness).
    pub fn link_length_2(&self) -> f64 {
        self.link_length_2
    }
    /// `LINK_MASS_1`, kg.
    pub fn link_mass_1(&self) -> f64 {
        self.link_mass_1
    }
    /// `LINK_MASS_2`, kg.
    pub fn link_mass_2(&self) -> f64 {
        self.link_mass_2
    }
    /// `LINK_COM_POS_1`, m.
    pub fn link_com_pos_1(&self) -> f64 {
        self.link_com_pos_1
    }
    /// `LINK_COM_POS_2`, m.
    pub fn link_com_pos_2(&self) -> f64 {
        self.link_com_pos_2
    }
    /// `LINK_MOI`, kg·m² (both links).
    pub fn link_moi(&self) -> f64 {
        self.link_moi
    }
    /// Steps taken since the last reset (`TimeLimit`'s `_elapsed_steps`).
    pub fn elapsed_steps(&self) -> usize {
        self.episode.elapsed()
    }

    /// gymnasium's `_dsdt` on the augmented state `[θ1, θ2, θ̇1, θ̇2, torque]`, "book" branch,
    /// with its operation order and its `**2` (libm `pow`, see `py_square`).
    fn dsdt(&self, s: &[f64; 5]) -> [f64; 5] {
        let m1 = self.link_mass_1;
        let m2 = self.link_mass_2;
        let l1 = self.link_length_1;
        let lc1 = self.link_com_pos_1;
        let lc2 = self.link_com_pos_2;
        let i1 = self.link_moi;
        let i2 = self.link_moi;
        let g = self.gravity;
        let a = s[4];
        let [theta1, theta2, dtheta1, dtheta2, _] = *s;
        let d1 = m1 * sq(lc1) + m2 * (sq(l1) + sq(lc2) + 2.0 * l1 * lc2 * theta2.cos()) + i1 + i2;
        let d2 = m2 * (sq(lc2) + l1 * lc2 * theta2.cos()) + i2;
        let phi2 = m2 * lc2 * g * (theta1 + theta2 - PI / 2.0).cos();
        let phi1 = -m2 * l1 * lc2 * sq(dtheta2) * theta2.sin()
            - 2.0 * m2 * l1 * lc2 * dtheta2 * dtheta1 * theta2.sin()
            + (m1 * lc1 + m2 * l1) * g * (theta1 - PI / 2.0).cos()
            + phi2;
        let ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * sq(dtheta1) * theta2.sin() - phi2)
            / (m2 * sq(lc2) + i2 - sq(d2) / d1);
        let ddtheta1 = -(d2 * ddtheta2 + phi1) / d1;
        [dtheta1, dtheta2, ddtheta1, ddtheta2, 0.0]
    }

    /// gymnasium's `rk4(derivs, y0, [0, dt])`: a single classical Runge–Kutta step.
    fn rk4(&self, y0: [f64; 5]) -> [f64; 5] {
        let dt = Self::DT - 0.0;
        let dt2 = dt / 2.0;
        let axpy = |y: &[f64; 5], h: f64, k: &[f64; 5]| -> [f64; 5] {
            std::array::from_fn(|i| y[i] + h * k[i])
        };
        let k1 = self.dsdt(&y0);
        let k2 = self.dsdt(&axpy(&y0, dt2, &k1));
        let k3 = self.dsdt(&axpy(&y0, dt2, &k2));
        let k4 = self.dsdt(&axpy(&y0, dt, &k3));
        let h = dt / 6.0;
        std::array::from_fn(|i| y0[i] + h * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
    }

    fn terminal(&self) -> bool {
        let s = &self.state;
        -s[0].cos() - (s[1] + s[0]).cos() > 1.0
    }

    fn observe(&self, obs: &mut [f32]) {
        let s = &self.state;
        write_obs(
            obs,
            &[
                s[0].cos() as f32,
                s[0].sin() as f32,
                s[1].cos() as f32,
                s[1].sin() as f32,
                s[2] as f32,
                s[3] as f32,
            ],
        );
    }
}

impl Default for Acrobot {
    fn default() -> Self {
        Self::new()
    }
}

/// gymnasium's `wrap(x, m, M)`: repeated shifts by `M - m` (same rounding as its loops).
/// Non-finite values are returned as they are, where gymnasium's loop would never end on an
/// infinity; values many periods away are first reduced so that the loop stays short.
fn wrap(x: f64, m: f64, big_m: f64) -> f64 {
    if !x.is_finite() {
        return x;
    }
    let diff = big_m - m;
    let mut x = x;
    if (x - m).abs() > 64.0 * diff {
        x = m + (x - m).rem_euclid(diff);
    }
    while x > big_m {
        x -= diff;
    }
    while x < m {
        x += diff;
    }
    x
}

/// gymnasium's `bound(x, m, M) = min(max(x, m), M)`; NaN passes through as in Python.
fn bound(x: f64, m: f64, big_m: f64) -> f64 {
    x.clamp(m, big_m)
}

impl Env for Acrobot {
    fn id(&self) -> &'static str {
        ID
    }
    fn obs_dim(&self) -> usize {
        6
    }
    fn action_space(&self) -> ActionSpace {
        self.space.clone()
    }
    fn max_episode_steps(&self) -> usize {
        self.episode.max_steps()
    }

    /// gymnasium: `uniform(low=-0.1, high=0.1, size=(4,)).astype(np.float32)`, so the drawn
    /// values are rounded to f32 before they become the (f64) state.
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        self.rng.reseed(seed);
        for v in &mut self.state {
            *v = self.rng.uniform(-0.1, 0.1) as f32 as f64;
        }
        self.episode.begin();
        self.observe(obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.space.check(action)?;
        self.episode.ensure_active(ID)?;
        let torque = Self::AVAIL_TORQUE[discrete_index(action)] * self.multipliers[TORQUE];
        let s = self.state;
        let ns = self.rk4([s[0], s[1], s[2], s[3], torque]);
        self.state = [
            wrap(ns[0], -PI, PI),
            wrap(ns[1], -PI, PI),
            bound(ns[2], -Self::MAX_VEL_1, Self::MAX_VEL_1),
            bound(ns[3], -Self::MAX_VEL_2, Self::MAX_VEL_2),
        ];
        let terminated = self.terminal();
        let reward = if terminated { 0.0 } else { -1.0 };
        let truncated = self.episode.finish_step(terminated);
        self.observe(obs);
        Ok(StepOutcome {
            reward,
            terminated,
            truncated,
        })
    }

    /// `[θ1, θ2, θ̇1, θ̇2]`.
    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }

    /// Like `env.unwrapped.state = np.array(state)` (float64): replaces the physics state only.
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, 4, ID)?;
        self.state.copy_from_slice(state);
        Ok(())
    }

    /// `level` is δ: lengths, masses and centre-of-mass positions ×δ, inertia ×δ³.
    /// The `links` knob reads the same δ.
    fn set_difficulty(&mut self, level: f64) -> Result<(), EnvError> {
        let delta = check_level(level, ID)?;
        self.multipliers[LINKS] = delta;
        self.apply_links();
        Ok(())
    }
    fn difficulty(&self) -> f64 {
        self.multipliers[LINKS]
    }
    fn nominal_difficulty(&self) -> f64 {
        Self::NOMINAL_LEVEL
    }
    fn knobs(&self) -> &'static [KnobInfo] {
        Self::KNOBS
    }
    fn set_knob(&mut self, name: &str, multiplier: f64) -> Result<(), EnvError> {
        let (i, m) = knob::resolve(Self::KNOBS, ID, name, multiplier)?;
        self.multipliers[i] = m;
        match i {
            LINKS | LINK_MASS => self.apply_links(),
            GRAVITY => self.gravity = Self::GRAVITY * m,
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

    /// The same dynamics written independently as the 2×2 mass-matrix system
    /// `M(θ2) q̈ = [-φ1, τ - h - φ2]` solved by Cramer's rule (algebraically equal to the
    /// book form), integrated by one classical RK4 step of 0.2 s.
    fn expected_step(s: [f64; 4], torque: f64, delta: f64) -> [f64; 4] {
        let (m1, m2, l1) = (delta, delta, delta);
        let (lc1, lc2, i) = (0.5 * delta, 0.5 * delta, delta.powi(3));
        let g = 9.8;
        let f = |y: [f64; 4]| -> [f64; 4] {
            let [t1, t2, w1, w2] = y;
            let d1 =
                m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * t2.cos()) + 2.0 * i;
            let d2 = m2 * (lc2 * lc2 + l1 * lc2 * t2.cos()) + i;
            let m22 = m2 * lc2 * lc2 + i;
            // With θ measured from hanging down, cos(θ - π/2) = sin θ.
            let phi2 = m2 * lc2 * g * (t1 + t2).sin();
            let phi1 = -m2 * l1 * lc2 * w2 * w2 * t2.sin()
                - 2.0 * m2 * l1 * lc2 * w2 * w1 * t2.sin()
                + (m1 * lc1 + m2 * l1) * g * t1.sin()
                + phi2;
            let h = m2 * l1 * lc2 * w1 * w1 * t2.sin();
            let (b1, b2) = (-phi1, torque - h - phi2);
            let det = d1 * m22 - d2 * d2;
            [
                w1,
                w2,
                (b1 * m22 - d2 * b2) / det,
                (d1 * b2 - d2 * b1) / det,
            ]
        };
        let add = |y: [f64; 4], h: f64, k: [f64; 4]| std::array::from_fn(|j| y[j] + h * k[j]);
        let k1 = f(s);
        let k2 = f(add(s, 0.1, k1));
        let k3 = f(add(s, 0.1, k2));
        let k4 = f(add(s, 0.2, k3));
        let mut n: [f64; 4] =
            std::array::from_fn(|j| s[j] + 0.2 / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]));
        for a in &mut n[..2] {
            *a = (*a + PI).rem_euclid(2.0 * PI) - PI;
        }
        n[2] = n[2].clamp(-4.0 * PI, 4.0 * PI);
        n[3] = n[3].clamp(-9.0 * PI, 9.0 * PI);
        n
    }

    fn started(state: [f64; 4]) -> Acrobot {
        let mut env = Acrobot::new();
        env.reset(Some(0), &mut [0.0; 6]);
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
        let s0 = [0.1, -0.2, 0.3, -0.4];
        let mut env = started(s0);
        let mut obs = [0.0; 6];
        let out = env.step(&[2.0], &mut obs).unwrap();
        let s1 = expected_step(s0, 1.0, 1.0);
        assert_close(&env.state(), &s1, 1e-12);
        assert_eq!(out.reward, -1.0);
        let want = [
            s1[0].cos(),
            s1[0].sin(),
            s1[1].cos(),
            s1[1].sin(),
            s1[2],
            s1[3],
        ];
        for (o, w) in obs.iter().zip(want) {
            assert!((*o as f64 - w).abs() < 1e-7);
        }
        env.step(&[0.0], &mut obs).unwrap();
        assert_close(&env.state(), &expected_step(s1, -1.0, 1.0), 1e-12);
        // Action 1 is no torque.
        let mut env = started(s0);
        env.step(&[1.0], &mut obs).unwrap();
        assert_close(&env.state(), &expected_step(s0, 0.0, 1.0), 1e-12);
    }

    #[test]
    fn matches_gymnasium_literals() {
        // gymnasium 1.4.0: state [0.1, -0.2, 0.3, -0.4], actions 2 then 0.
        let mut env = started([0.1, -0.2, 0.3, -0.4]);
        let mut obs = [0.0; 6];
        env.step(&[2.0], &mut obs).unwrap();
        assert_eq!(
            env.state(),
            [
                0.1282116312891261,
                -0.211840321026976,
                -0.023484731535001357,
                0.28679521459777013
            ]
        );
        env.step(&[0.0], &mut obs).unwrap();
        assert_eq!(
            env.state(),
            [
                0.11784404947450917,
                -0.15731524450506706,
                -0.07632067137914837,
                0.24745843481895552
            ]
        );
        assert_eq!(
            obs.map(f64::from),
            [
                0.9930644035339355,
                0.11757148802280426,
                0.9876514673233032,
                -0.15666717290878296,
                -0.07632067054510117,
                0.24745842814445496
            ]
        );
    }

    #[test]
    fn delta_change_mid_episode() {
        let s0 = [0.1, -0.2, 0.3, -0.4];
        let mut env = started(s0);
        let mut obs = [0.0; 6];
        env.step(&[2.0], &mut obs).unwrap();
        let s1: [f64; 4] = env.state().try_into().unwrap();
        env.set_difficulty(2.0).unwrap();
        assert_eq!(env.link_length_1(), 2.0);
        assert_eq!(env.link_length_2(), 2.0);
        assert_eq!(env.link_mass_1(), 2.0);
        assert_eq!(env.link_mass_2(), 2.0);
        assert_eq!(env.link_com_pos_1(), 1.0);
        assert_eq!(env.link_com_pos_2(), 1.0);
        assert_eq!(env.link_moi(), 8.0);
        env.step(&[2.0], &mut obs).unwrap();
        assert_close(&env.state(), &expected_step(s1, 1.0, 2.0), 1e-12);
        // gymnasium 1.4.0 with the LINK_* attributes set as above before the second step.
        assert_eq!(
            env.state(),
            [
                0.11225211782060618,
                -0.1342647061452305,
                -0.1333487414805396,
                0.48123525247937216
            ]
        );
        env.set_difficulty(1.37).unwrap();
        let s2: [f64; 4] = env.state().try_into().unwrap();
        env.step(&[0.0], &mut obs).unwrap();
        assert_close(&env.state(), &expected_step(s2, -1.0, 1.37), 1e-12);
    }

    #[test]
    fn terminal_height_ignores_lengths() {
        let mut env = Acrobot::new();
        for delta in [1.0, 2.0] {
            env.set_difficulty(delta).unwrap();
            env.state = [PI / 2.0 + 0.01, PI / 2.0, 0.0, 0.0];
            assert!(env.terminal(), "height 1.0100 > 1");
            env.state = [PI / 2.0 - 0.01, PI / 2.0, 0.0, 0.0];
            assert!(!env.terminal(), "height 0.9900 < 1");
            env.state = [0.0; 4];
            assert!(!env.terminal());
        }
    }

    #[test]
    fn terminates_at_the_top_with_reward_zero() {
        let mut obs = [0.0; 6];
        let mut env = started([PI, 0.0, 0.0, 0.0]);
        let out = env.step(&[1.0], &mut obs).unwrap();
        assert!(out.terminated && !out.truncated);
        assert_eq!(out.reward, 0.0);
        assert_eq!(
            env.step(&[1.0], &mut obs),
            Err(EnvError::NeedsReset("Acrobot-v1"))
        );
    }

    #[test]
    fn truncates_at_500() {
        let mut env = Acrobot::new();
        let mut obs = [0.0; 6];
        env.reset(Some(1), &mut obs);
        for t in 1..=500 {
            let out = env.step(&[1.0], &mut obs).unwrap();
            assert!(!out.terminated);
            assert_eq!(out.truncated, t == 500);
        }
        assert!(env.step(&[1.0], &mut obs).is_err());
    }

    #[test]
    fn wrap_and_bound_mirror_gymnasium() {
        assert_eq!(wrap(PI + 0.5, -PI, PI), PI + 0.5 - 2.0 * PI);
        assert_eq!(wrap(-PI - 0.5, -PI, PI), -PI - 0.5 + 2.0 * PI);
        assert_eq!(wrap(PI, -PI, PI), PI);
        assert_eq!(wrap(0.3, -PI, PI), 0.3);
        let far = wrap(1e9, -PI, PI);
        assert!((-PI..=PI).contains(&far));
        assert!(wrap(f64::NAN, -PI, PI).is_nan());
        assert_eq!(wrap(f64::INFINITY, -PI, PI), f64::INFINITY);
        assert_eq!(bound(100.0, -1.0, 1.0), 1.0);
        assert!(bound(f64::NAN, -1.0, 1.0).is_nan());
    }

    #[test]
    fn reset_state_is_float32_rounded() {
        let mut env = Acrobot::new();
        env.reset(Some(7), &mut [0.0; 6]);
        for v in env.state() {
            assert_eq!(v, v as f32 as f64);
            assert!((-0.1..0.1).contains(&v));
        }
    }
}
