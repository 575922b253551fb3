//! Acrobot-v1, as `gymnasium/envs/classic_control/acrobot.py` (gymnasium 1.4.0) defines it.
//!
//! One RK4 step of `dt = 0.2` s over the "book" dynamics (`book_or_nips = "book"`), then
//! `wrap` of both angles into [-π, π] and `bound` of the velocities to ±4π, ±9π; torque
//! `AVAIL_TORQUE[a] = [-1, 0, +1]` without noise (`torque_noise_max = 0`); reward -1 per step,
//! 0 on the terminating one; termination when `-cos θ1 - cos(θ2 + θ1) > 1`; `gym.make`'s
//! time limit of 500 steps.

use std::f64::consts::PI;

use rsca_core::ActionSpace;

use crate::episode::{
    Episode, ResetRng, check_level, check_state, discrete_index, py_cube, py_square as sq,
    write_obs,
};
use crate::{Env, EnvError, StepOutcome};

const ID: &str = "Acrobot-v1";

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
#[derive(Debug, Clone)]
pub struct Acrobot {
    level: f64,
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
    /// Gravity, hard-coded as a local `g = 9.8` in gymnasium's `_dsdt`.
    pub const GRAVITY: f64 = 9.8;
    /// Velocity bound of joint 1 (`MAX_VEL_1 = 4 * pi`).
    pub const MAX_VEL_1: f64 = 4.0 * PI;
    /// Velocity bound of joint 2 (`MAX_VEL_2 = 9 * pi`).
    pub const MAX_VEL_2: f64 = 9.0 * PI;
    /// Torque of each action (`AVAIL_TORQUE`).
    pub const AVAIL_TORQUE: [f64; 3] = [-1.0, 0.0, 1.0];
    /// `gym.make("Acrobot-v1")`'s `max_episode_steps`.
    pub const MAX_EPISODE_STEPS: usize = 500;
    /// Nominal δ.
    pub const NOMINAL_LEVEL: f64 = 1.0;

    /// The environment `gym.make("Acrobot-v1")` builds, not yet reset.
    pub fn new() -> Self {
        let mut env = Acrobot {
            level: Self::NOMINAL_LEVEL,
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
        env.apply_level(Self::NOMINAL_LEVEL);
        env
    }

    /// Like `gym.make("Acrobot-v1", max_episode_steps=n)`.
    pub fn with_max_episode_steps(mut self, n: std::num::NonZeroUsize) -> Self {
        self.episode.set_max_steps(n.get());
        self
    }

    fn apply_level(&mut self, delta: f64) {
        self.level = delta;
        self.link_length_1 = 1.0 * delta;
        self.link_length_2 = 1.0 * delta;
        self.link_mass_1 = 1.0 * delta;
        self.link_mass_2 = 1.0 * delta;
        self.link_com_pos_1 = 0.5 * delta;
        self.link_com_pos_2 = 0.5 * delta;
        self.link_moi = 1.0 * py_cube(delta);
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
        let g = Self::GRAVITY;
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
        let torque = Self::AVAIL_TORQUE[discrete_index(action)];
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
    fn set_difficulty(&mut self, level: f64) -> Result<(), EnvError> {
        let delta = check_level(level, ID)?;
        self.apply_level(delta);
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
