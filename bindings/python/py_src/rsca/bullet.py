"""``rsca.bullet``: pybullet simulators as gymnasium envs (pybullet_envs needs the old gym).

:class:`CartPoleBullet` is ``pybullet_data``'s ``cartpole.urdf`` (fixed base; joint 0
``slider_to_cart``, joint 1 ``cart_to_pole``) under force control of the cart: the default
velocity motors are switched off (``VELOCITY_CONTROL``, force 0) before ``TORQUE_CONTROL``,
as pybullet needs. Observation ``[x, ẋ, θ, θ̇]`` (float32, CartPole's layout, so the planner's
``cartpole`` task fits); action ``Box(-force_max, force_max, (1,))``; reward 1 per step; the
episode terminates at ``|x| > 2.4`` or ``|θ| > 0.4`` rad and is truncated after
``max_episode_steps``. Shift it with :func:`rsca.shift.set_pybullet_gravity` /
:func:`rsca.shift.set_pybullet_link_mass` (``physics_client=env.physics_client``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["CartPoleBullet"]


class CartPoleBullet(gym.Env):
    """pybullet's cart-pole with force control (see the module doc)."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's API

    SLIDER, HINGE = 0, 1
    X_LIMIT, THETA_LIMIT = 2.4, 0.4

    def __init__(
        self,
        *,
        force_max: float = 10.0,
        dt: float = 0.02,
        substeps: int = 4,
        max_episode_steps: int = 500,
        gravity: float = 9.8,
    ) -> None:
        import pybullet as p
        import pybullet_data

        self._p = p
        self.physics_client = p.connect(p.DIRECT)
        cid = self.physics_client
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        self.body = p.loadURDF("cartpole.urdf", useFixedBase=True, physicsClientId=cid)
        p.setGravity(0, 0, -gravity, physicsClientId=cid)
        p.setTimeStep(dt / substeps, physicsClientId=cid)
        for j in (self.SLIDER, self.HINGE):
            p.changeDynamics(self.body, j, linearDamping=0, angularDamping=0, physicsClientId=cid)
            p.setJointMotorControl2(self.body, j, p.VELOCITY_CONTROL, force=0, physicsClientId=cid)
        self.substeps = substeps
        self.force_max = float(force_max)
        self.max_episode_steps = max_episode_steps
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float32)
        self.action_space = gym.spaces.Box(-self.force_max, self.force_max, (1,), np.float32)
        self._t = 0

    def _obs(self) -> np.ndarray:
        p, cid = self._p, self.physics_client
        (x, xd, *_), (th, thd, *_) = p.getJointStates(
            self.body, [self.SLIDER, self.HINGE], physicsClientId=cid
        )
        return np.array([x, xd, th, thd], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        s = self.np_random.uniform(-0.05, 0.05, size=4)
        p, cid = self._p, self.physics_client
        p.resetJointState(self.body, self.SLIDER, s[0], s[1], physicsClientId=cid)
        p.resetJointState(self.body, self.HINGE, s[2], s[3], physicsClientId=cid)
        self._t = 0
        return self._obs(), {}

    def step(self, action: Any):
        p, cid = self._p, self.physics_client
        u = float(
            np.clip(
                np.asarray(action, dtype=np.float64).reshape(-1)[0], -self.force_max, self.force_max
            )
        )
        for _ in range(self.substeps):
            p.setJointMotorControl2(
                self.body, self.SLIDER, p.TORQUE_CONTROL, force=u, physicsClientId=cid
            )
            p.stepSimulation(physicsClientId=cid)
        self._t += 1
        obs = self._obs()
        terminated = bool(abs(obs[0]) > self.X_LIMIT or abs(obs[2]) > self.THETA_LIMIT)
        truncated = self._t >= self.max_episode_steps and not terminated
        return obs, 1.0, terminated, truncated, {}

    def close(self) -> None:
        if self.physics_client is not None and self._p.isConnected(self.physics_client):
            self._p.disconnect(self.physics_client)
        self.physics_client = None
