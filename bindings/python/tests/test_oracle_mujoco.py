"""examples/python/oracle_mujoco.py, the Hopper oracle (CEM with the true MuJoCo simulator as
its model): its model's step is ``env.step``'s bit for bit, at nominal and shifted gravity; the
project plan never predicts less than the PD controller's own rollout; a seed fixes the
actions. Imports nothing from rsca (runs without the extension: ``pytest --noconftest``)."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "examples" / "python"))

import oracle_mujoco as om

STATE = om.STATE


def started(gravity: float, seed: int = 3, steps: int = 30):
    """A Hopper-v5 env at gravity ×``gravity`` after ``steps`` PD steps (on the ground)."""
    env = om.make_env()
    om.set_gravity(env, gravity)
    obs, _ = env.reset(seed=seed)
    pd = om.pd_controller(om.ENV)
    for _ in range(steps):
        obs, *_ = env.step(pd(obs))
    return env, obs, pd


@pytest.mark.parametrize("gravity", [1.0, 3.5])
def test_the_model_reproduces_env_step_bit_for_bit(gravity: float) -> None:
    env, obs, _ = started(gravity)
    rng = np.random.default_rng(7)
    models = {task: om.TrueModel(env, 2, task) for task in om.TASKS}
    state = om.TrueModel.state_of(env)
    for m in models.values():
        m.start([1], state)
        assert np.array_equal(m.observe([1])[0], obs)
    for k in range(25):
        a = rng.uniform(-1.0, 1.0, 3)
        got = {task: m.advance([1], a[None]) for task, m in models.items()}
        obs, r, term, _, info = env.step(a)
        # Eq. 12's reward from the env's own terms: v_x − ctrl cost − 1[z < 0.7].
        r_paper = (info["x_velocity"] - (-info["reward_ctrl"])) - (obs[0] < 0.7)
        for task, want in (("hopper", r), ("hopper_paper", r_paper)):
            o, rr, t = got[task]
            assert o[0].tobytes() == obs.tobytes(), (task, k)
            assert rr[0] == want, (task, k, rr[0], want)
            assert bool(t[0]) == term, (task, k)
        if term:
            break


def test_the_project_plan_predicts_at_least_the_pd_rollout() -> None:
    env, obs, pd = started(3.0)
    agent = om.OracleAgent(env, "project", seed=1)
    agent.reset()
    state = om.TrueModel.state_of(env)
    agent.act(obs)
    out = agent.last
    assert out is not None and out.iterations == 3
    assert out.best_return >= out.prior_return
    # Prior row 0 is the PD controller closed-loop for H + T steps on the true simulator: its
    # predicted return is the env's own return of those steps.
    u = env.unwrapped
    om.mujoco.mj_setState(u.model, u.data, state, STATE)
    o, ret = obs, 0.0
    c = agent.config
    for _ in range(c.horizon + c.tail):
        o, r, term, _, _ = env.step(pd(o).astype(np.float64))  # as the planner acts
        ret += r
        if term:
            break
    assert out.prior_return == ret


def test_a_seed_fixes_the_actions() -> None:
    # Small CEMs (every code path of each planner: prior, tail, kept and carried elites) keep
    # the test fast; the actions must repeat to the bit for a seed, warm starts included.
    small = {
        "paper": replace(om.CemConfig.paper(), samples=12, elites=3, horizon=5),
        "project": replace(om.CemConfig.project(), samples=12, elites=3, horizon=5, tail=3),
    }
    small["project"] = replace(small["project"], policy_prior=2)

    def actions(planner: str, seed: int, steps: int = 3) -> list[bytes]:
        env, obs, _ = started(2.0)
        agent = om.OracleAgent(env, planner, seed, config=small[planner])
        agent.reset()
        out = []
        for _ in range(steps):
            a = agent.act(obs)
            out.append(a.tobytes())
            obs, *_ = env.step(a)
        return out

    for planner in ("paper", "project"):
        assert actions(planner, 5) == actions(planner, 5), planner
        assert actions(planner, 5) != actions(planner, 6), planner
