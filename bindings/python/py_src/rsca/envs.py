"""``rsca.envs``: the daemon's built-in simulators (rsca-envs), gymnasium 1.4's exact dynamics
plus a difficulty knob, e.g. to check them against gymnasium.

    env = rsca.envs.make("CartPole-v1")
    obs = env.reset(seed=0)
    obs, reward, terminated, truncated = env.step(1)
    env.set_difficulty(15.0)   # CartPole: gravity
"""

from __future__ import annotations

from . import _rsca

__all__ = ["IDS", "Env", "difficulty_range", "make"]

IDS: tuple[str, ...] = tuple(_rsca.ENV_IDS)
"""gymnasium ids of the built-in simulators."""

Env = _rsca._Env


def make(env_id: str, max_episode_steps: int | None = None) -> _rsca._Env:
    """A built-in simulator as ``gym.make(env_id)`` builds it (time limit included)."""
    return _rsca._Env(env_id, max_episode_steps)


def difficulty_range(env_id: str) -> tuple[float, float]:
    """SPEC §6's sweep range ``(nominal, max)`` of the difficulty level."""
    return tuple(_rsca.difficulty_range(env_id))  # type: ignore[return-value]
