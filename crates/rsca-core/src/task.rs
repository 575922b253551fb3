//! Planning rewards and terminations (paper Eq. 12, SPEC §4): internal to the planner, never
//! used to evaluate an agent (evaluation always uses the environment's own reward).
//!
//! Each reward is computed on the predicted next state `s'` and the action `a` of a rollout
//! step. A terminal step contributes its reward and ends that rollout's accumulation.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::spec::ActionSpace;

/// Which planning reward the H-layer optimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// [project] CartPole-v1's own task: +1 for every step that does not end the episode
    /// (|x| < 2.4 and |θ| < 12°), 0 and terminal on failure; minus a small centring term
    /// 0.01·((x/2.4)² + (θ/12°)²) that only breaks ties between surviving sequences (gymnasium
    /// pays the same for every living step, so a planner could not otherwise prefer a cart
    /// that stays clear of its bounds). Observation `[x, ẋ, θ, θ̇]`, Discrete(2).
    Cartpole,
    /// [project] tip height −cos θ₁ − cos(θ₁+θ₂), no planning termination (reaching the goal
    /// must not cut off the reward that rewards it). Observation `[cos θ₁, sin θ₁, cos θ₂, sin θ₂, θ̇₁, θ̇₂]`.
    Acrobot,
    /// Eq. 12: −1 + 100·1[x > 0.5] + 10·|v|; the goal (x ≥ 0.5) is terminal.
    /// Observation `[x, v]`; Discrete(3) or Box(1).
    Mountaincar,
    /// [project] −(θ² + 0.1·θ̇² + 0.001·u²) with θ = atan2(sin θ, cos θ); never terminal.
    /// Observation `[cos θ, sin θ, θ̇]`, Box(1).
    Pendulum,
    /// [project] Hopper-v5's own reward: v_x + 1·healthy − 0.001·‖a‖² (its forward weight 1,
    /// healthy reward 1, control cost 10⁻³), terminal when unhealthy (z ≤ 0.7, |angle| ≥ 0.2,
    /// or |obs[1..]| ≥ 100), as `terminate_when_unhealthy`. Falling costs every healthy bonus
    /// after it, which is what the planner must see. Observation: Hopper-v5's 11 (z = obs[0],
    /// angle = obs[1], v_x = obs[5]), Box(3).
    Hopper,
    /// [project] v_x − 0.001·‖a‖² − 1[unhealthy], unhealthy = z ∉ [0.2, 1.0] (Ant-v5), terminal.
    /// Observation: Ant-v5's layout (z = obs[0], v_x = obs[13]), Box(8).
    Ant,
    /// [project] the ensemble has an extra reward output; the planner maximises it. Never terminal.
    Learned,
    /// Eq. 12 (the paper's CartPole reward): 1 − 0.1·|θ| while |x| < 2.4 and |θ| < 12°; −10
    /// and terminal on failure.
    CartpolePaper,
    /// Eq. 12 (the paper's Hopper reward): v_x − 0.001·‖a‖² − 1[height < 0.7], terminal when
    /// unhealthy as [`Task::Hopper`].
    HopperPaper,
}

/// The observation/action shapes do not fit the task.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("task {task:?} needs {needs}, got obs_dim {obs_dim} and action space {action:?}")]
pub struct TaskMismatch {
    /// the task
    pub task: Task,
    /// what it needs
    pub needs: &'static str,
    /// the observation dimension given
    pub obs_dim: usize,
    /// the action space given
    pub action: ActionSpace,
}

const CARTPOLE_THETA_LIMIT: f32 = 12.0 * 2.0 * std::f32::consts::PI / 360.0;

/// Hopper-v5's `is_healthy` on its observation: z > 0.7, |angle| < 0.2, |obs[1..]| < 100.
fn hopper_healthy(s: &[f32]) -> bool {
    let (z, angle) = (s[0], s[1]);
    z > 0.7 && angle.abs() < 0.2 && s[1..].iter().all(|v| v.abs() < 100.0)
}

impl Task {
    /// The paper's Eq. 12 reward of this task where it has one and the project's differs
    /// (CartPole, Hopper); otherwise the task itself.
    pub fn paper(self) -> Task {
        match self {
            Task::Cartpole => Task::CartpolePaper,
            Task::Hopper => Task::HopperPaper,
            t => t,
        }
    }

    /// Checks that observations and actions have the layout the reward reads.
    pub fn check(&self, obs_dim: usize, action: &ActionSpace) -> Result<(), TaskMismatch> {
        let (ok, needs) = match self {
            Task::Cartpole | Task::CartpolePaper => (obs_dim == 4, "obs_dim 4"),
            Task::Acrobot => (obs_dim == 6, "obs_dim 6"),
            Task::Mountaincar => (obs_dim == 2, "obs_dim 2"),
            Task::Pendulum => (obs_dim == 3 && action.dim() == 1, "obs_dim 3, 1 action"),
            Task::Hopper | Task::HopperPaper => (obs_dim == 11, "obs_dim 11 (Hopper-v5 layout)"),
            Task::Ant => (obs_dim >= 27, "obs_dim >= 27 (Ant-v5 layout)"),
            Task::Learned => (true, ""),
        };
        if ok {
            Ok(())
        } else {
            Err(TaskMismatch {
                task: *self,
                needs,
                obs_dim,
                action: action.clone(),
            })
        }
    }

    /// Whether the ensemble must predict the reward (an extra output).
    pub fn needs_learned_reward(&self) -> bool {
        matches!(self, Task::Learned)
    }

    /// Planning reward of reaching `s` (= s') with action `a`, and whether `s` is terminal.
    /// `learned` is the model's predicted reward (used only by [`Task::Learned`]).
    /// `a` is the action as it travels (Discrete: the index, which no reward here uses).
    #[inline]
    pub fn reward(&self, s: &[f32], a: &[f32], learned: f32) -> (f32, bool) {
        let sq = |a: &[f32]| a.iter().map(|x| x * x).sum::<f32>();
        match self {
            Task::Cartpole => {
                let (x, th) = (s[0], s[2]);
                if x.abs() < 2.4 && th.abs() < CARTPOLE_THETA_LIMIT {
                    let (u, v) = (x / 2.4, th / CARTPOLE_THETA_LIMIT);
                    (1.0 - 0.01 * (u * u + v * v), false)
                } else {
                    (0.0, true)
                }
            }
            Task::CartpolePaper => {
                let (x, th) = (s[0], s[2]);
                if x.abs() < 2.4 && th.abs() < CARTPOLE_THETA_LIMIT {
                    (1.0 - 0.1 * th.abs(), false)
                } else {
                    (-10.0, true)
                }
            }
            Task::Acrobot => {
                let (c1, s1, c2, s2) = (s[0], s[1], s[2], s[3]);
                // cos(θ₁+θ₂) = c1·c2 − s1·s2
                (-c1 - (c1 * c2 - s1 * s2), false)
            }
            Task::Mountaincar => {
                let (x, v) = (s[0], s[1]);
                let goal = x > 0.5;
                (
                    -1.0 + if goal { 100.0 } else { 0.0 } + 10.0 * v.abs(),
                    x >= 0.5,
                )
            }
            Task::Pendulum => {
                let th = s[1].atan2(s[0]);
                let u = a[0];
                (-(th * th + 0.1 * s[2] * s[2] + 0.001 * u * u), false)
            }
            Task::Hopper => {
                let healthy = hopper_healthy(s);
                let bonus = if healthy { 1.0 } else { 0.0 };
                (s[5] + bonus - 0.001 * sq(a), !healthy)
            }
            Task::HopperPaper => {
                let low = if s[0] < 0.7 { 1.0 } else { 0.0 };
                (s[5] - 0.001 * sq(a) - low, !hopper_healthy(s))
            }
            Task::Ant => {
                let z = s[0];
                let healthy = (0.2..=1.0).contains(&z) && s.iter().all(|v| v.is_finite());
                let pen = if healthy { 0.0 } else { 1.0 };
                (s[13] - 0.001 * sq(a) - pen, !healthy)
            }
            Task::Learned => (learned, false),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cartpole_reward_eq12() {
        let t = Task::CartpolePaper;
        let (r, term) = t.reward(&[0.0, 0.0, 0.1, 0.0], &[1.0], 0.0);
        assert!((r - 0.99).abs() < 1e-7);
        assert!(!term);
        // 12° = 0.2094 rad: just beyond fails.
        assert_eq!(t.reward(&[0.0, 0.0, 0.21, 0.0], &[0.0], 0.0), (-10.0, true));
        assert_eq!(t.reward(&[2.4, 0.0, 0.0, 0.0], &[0.0], 0.0), (-10.0, true));
        assert_eq!(Task::Cartpole.paper(), Task::CartpolePaper);
    }

    #[test]
    fn cartpole_reward_is_gymnasiums_plus_a_tie_break() {
        let t = Task::Cartpole;
        // Centred and upright: gymnasium's 1.
        assert_eq!(t.reward(&[0.0, 0.3, 0.0, -0.2], &[1.0], 0.0), (1.0, false));
        // x = 1.2 (half the bound), θ = 6° (half the limit): 1 − 0.01·(¼ + ¼).
        let half = 6.0f32.to_radians();
        let (r, term) = t.reward(&[1.2, 0.0, half, 0.0], &[0.0], 0.0);
        assert!((r - 0.995).abs() < 1e-6, "{r}");
        assert!(!term);
        // Failure pays nothing and ends the rollout, whichever bound.
        assert_eq!(t.reward(&[0.0, 0.0, -0.21, 0.0], &[0.0], 0.0), (0.0, true));
        assert_eq!(t.reward(&[-2.4, 0.0, 0.0, 0.0], &[0.0], 0.0), (0.0, true));
    }

    #[test]
    fn mountaincar_reward_eq12() {
        let (r, t) = Task::Mountaincar.reward(&[-0.5, 0.02], &[2.0], 0.0);
        assert!((r - (-1.0 + 0.2)).abs() < 1e-6);
        assert!(!t);
        let (r, t) = Task::Mountaincar.reward(&[0.51, -0.01], &[0.0], 0.0);
        assert!((r - (99.0 + 0.1)).abs() < 1e-4);
        assert!(t);
    }

    #[test]
    fn hopper_reward_eq12() {
        let mut s = [0.0f32; 11];
        s[0] = 1.25;
        s[5] = 0.8;
        let (r, t) = Task::HopperPaper.reward(&s, &[0.5, -0.5, 1.0], 0.0);
        assert!((r - (0.8 - 0.001 * 1.5)).abs() < 1e-6);
        assert!(!t);
        s[0] = 0.6;
        let (r, t) = Task::HopperPaper.reward(&s, &[0.0; 3], 0.0);
        assert!((r - (0.8 - 1.0)).abs() < 1e-6);
        assert!(t);
    }

    #[test]
    fn hopper_reward_is_hopper_v5s() {
        let mut s = [0.0f32; 11];
        s[0] = 1.25;
        s[5] = 0.8;
        // forward 0.8 + healthy 1 − 0.001·1.5
        let (r, t) = Task::Hopper.reward(&s, &[0.5, -0.5, 1.0], 0.0);
        assert!((r - (0.8 + 1.0 - 0.0015)).abs() < 1e-6, "{r}");
        assert!(!t);
        // Unhealthy by angle (z fine): no bonus, terminal.
        s[1] = 0.25;
        let (r, t) = Task::Hopper.reward(&s, &[0.0; 3], 0.0);
        assert!((r - 0.8).abs() < 1e-6);
        assert!(t);
        // Unhealthy by height.
        s[1] = 0.0;
        s[0] = 0.6;
        assert!(Task::Hopper.reward(&s, &[0.0; 3], 0.0).1);
    }

    #[test]
    fn acrobot_and_pendulum_rewards() {
        // θ₁ = π (pointing up), θ₂ = 0: tip height = 2.
        let (r, _) = Task::Acrobot.reward(&[-1.0, 0.0, 1.0, 0.0, 0.0, 0.0], &[0.0], 0.0);
        assert!((r - 2.0).abs() < 1e-6);
        // θ = π/2, θ̇ = 1, u = 2.
        let (r, t) = Task::Pendulum.reward(&[0.0, 1.0, 1.0], &[2.0], 0.0);
        let th = std::f32::consts::FRAC_PI_2;
        assert!((r + (th * th + 0.1 + 0.004)).abs() < 1e-6);
        assert!(!t);
        assert_eq!(Task::Learned.reward(&[0.0], &[0.0], 3.5), (3.5, false));
    }

    #[test]
    fn shape_checks() {
        let d2 = ActionSpace::Discrete { n: 2 };
        assert!(Task::Cartpole.check(4, &d2).is_ok());
        assert!(Task::Cartpole.check(5, &d2).is_err());
        assert!(
            Task::Hopper
                .check(11, &ActionSpace::uniform_box(-1.0, 1.0, 3))
                .is_ok()
        );
        assert!(Task::Pendulum.check(3, &d2).is_ok());
    }
}
