"""rsca-envs' simulators against gymnasium 1.4.0: same seed-derived initial state, same
actions, a difficulty change mid-episode; observations, rewards and terminations agree
within 1e-5 for 500 steps."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rsca.envs
from rsca import shift

STEPS = 500
TOL = 1e-5

# env id → (level after the change, gymnasium setter of rsca-envs' knob)
CASES = {
    "CartPole-v1": (12.0, lambda env, x: shift.set_cartpole_gravity(env, x)),
    "Acrobot-v1": (1.4, lambda env, x: shift.set_acrobot_scale(env, x)),
    "MountainCar-v0": (2.0, lambda env, x: shift.set_mountaincar_gravity(env, x)),
    "MountainCarContinuous-v0": (
        2.0,
        lambda env, x: shift.set_mountaincar_continuous_gravity(env, x),
    ),
    "Pendulum-v1": (14.0, lambda env, x: shift.set_pendulum(env, g=x)),
}


def actions(space: gym.Space, rng: np.random.Generator, n: int) -> list:
    if isinstance(space, gym.spaces.Discrete):
        return [int(a) for a in rng.integers(0, space.n, size=n)]
    # Box: 10 % beyond the bounds, to cover the clipping paths as well.
    lo, hi = space.low * 1.1, space.high * 1.1
    return [rng.uniform(lo, hi).astype(np.float32) for _ in range(n)]


@pytest.mark.parametrize("env_id", sorted(CASES))
def test_matches_gymnasium_for_500_steps_with_a_difficulty_change(env_id: str) -> None:
    level, gym_set = CASES[env_id]
    genv = gym.make(env_id)
    renv = rsca.envs.make(env_id)
    rng = np.random.default_rng(7)
    acts = actions(genv.action_space, rng, STEPS)
    episode_seed = 100

    def start() -> None:
        nonlocal episode_seed
        gobs, _ = genv.reset(seed=episode_seed)
        episode_seed += 1
        renv.reset(seed=0)
        # gymnasium's reset draws with NumPy's PCG64, rsca-envs with ChaCha8: hand over the state.
        renv.set_state(np.asarray(genv.unwrapped.state, dtype=np.float64).tolist())
        if env_id == "Pendulum-v1":
            # Pendulum's observation is [cos, sin, θ̇] of the state: compare it once here.
            th, thdot = genv.unwrapped.state
            np.testing.assert_allclose(gobs, [np.cos(th), np.sin(th), thdot], atol=TOL)

    changed_at = None
    episodes = 1
    start()
    elapsed = 0
    try:
        for t in range(STEPS):
            if changed_at is None and t >= STEPS // 2 and elapsed >= 1:
                gym_set(genv, level)  # mid-episode: this episode has taken steps already
                renv.set_difficulty(level)
                changed_at = t
            gobs, grew, gterm, gtrunc, _ = genv.step(acts[t])
            robs, rrew, rterm, rtrunc = renv.step(acts[t])
            elapsed += 1
            np.testing.assert_allclose(robs, gobs, atol=TOL, rtol=0, err_msg=f"step {t}")
            assert abs(rrew - float(grew)) <= TOL, (t, rrew, grew)
            assert (rterm, rtrunc) == (bool(gterm), bool(gtrunc)), t
            if gterm or gtrunc:
                start()
                episodes += 1
                elapsed = 0
    finally:
        if env_id == "MountainCarContinuous-v0":
            shift.set_mountaincar_continuous_gravity(genv, 1.0)  # the knob is process-wide
    assert changed_at is not None and changed_at < STEPS - 10
    assert renv.difficulty == level


@pytest.mark.parametrize("env_id", sorted(CASES))
def test_the_difficulty_change_is_felt(env_id: str) -> None:
    """The knob changes gymnasium's trajectory: a change on one side only breaks the parity."""
    level = CASES[env_id][0]
    genv = gym.make(env_id)
    renv = rsca.envs.make(env_id)
    genv.reset(seed=3)
    renv.reset(seed=0)
    renv.set_state(np.asarray(genv.unwrapped.state, dtype=np.float64).tolist())
    renv.set_difficulty(level)  # rsca-envs only
    acts = actions(genv.action_space, np.random.default_rng(1), 30)
    gap = 0.0
    for a in acts:
        gobs, _, gterm, gtrunc, _ = genv.step(a)
        robs, _, rterm, rtrunc = renv.step(a)
        gap = max(gap, float(np.max(np.abs(np.asarray(robs) - gobs))))
        if gterm or gtrunc or rterm or rtrunc:
            break
    assert gap > 10 * TOL
