"""``l_layer="distill"``, the default of ``Client.for_env``: the daemon learns the L-layer
itself. A session with no policy at all warms up at random, distils an MLP from CEM (on the
daemon's trainer thread), then gates with it; ``client.last.phase`` says where it is.

The budgets are small (the suite runs on 2 cores): warm-up, distillation rounds and epochs
well below the defaults, which a CartPole still balances with. The sessions train inline
(``inline_training``: every fit inside a step, so the run is a function of its seeds, and a
loaded machine cannot starve the SCHED_IDLE trainer thread); the trainer's path is covered
by the Rust tests (crates/rsca-daemon/tests/distill.rs).
"""

from __future__ import annotations

import json
import time
import warnings

import gymnasium as gym
import numpy as np
import pytest

import rsca
from rsca._client import build_spec

SMALL = {"distill": {"distill_steps": 1000, "dagger_rounds": 1, "epochs": 20}}


def drive(env, client, until, max_steps, seed=0, bound_s=50.0):
    """Steps ``env`` through ``client`` (no action ever sent) until ``until(client)``; returns
    the phases of the decisions, deduplicated, and the episode returns."""
    phases: list[str] = []
    returns: list[float] = []
    t0 = time.monotonic()
    obs, _ = env.reset(seed=seed)
    a = client.reset(obs)
    ret, steps = 0.0, 0
    while not until(client) and steps < max_steps and time.monotonic() - t0 < bound_s:
        if not phases or phases[-1] != client.last.phase:
            phases.append(client.last.phase)
        obs, r, term, trunc, _ = env.step(a)
        ret += float(r)
        steps += 1
        a = client.step(obs, r, term, trunc)
        if a is None:
            returns.append(ret)
            ret = 0.0
            obs, _ = env.reset()
            a = client.reset(obs)
    if not phases or phases[-1] != client.last.phase:
        phases.append(client.last.phase)
    return phases, returns


def gating(c):
    return c.last is not None and c.last.phase == "gating"


def test_for_env_with_no_policy_distils_then_gates_and_balances(daemon: rsca.Daemon) -> None:
    env = gym.make("CartPole-v1")
    t0 = time.monotonic()
    with rsca.Client.for_env(
        env,
        instance=daemon.instance,
        seed=3,
        warmup_steps=1500,
        calibration_steps=0,
        l_layer=SMALL,
        inline_training=True,
        timeout=60.0,
    ) as c:
        assert json.loads(c.spec_json)["l_layer"] == SMALL
        phases, _ = drive(env, c, gating, max_steps=20_000)
        took = time.monotonic() - t0
        assert phases == ["warmup", "distilling", "gating"], (phases, took)
        # Gated now: three nominal episodes with the distilled L-layer (and the gate).
        returns, modes = [], []
        for k in range(3):
            obs, _ = env.reset(seed=100 + k)
            a, ret = c.reset(obs), 0.0
            while a is not None:
                modes.append(c.last.mode)
                obs, r, term, trunc, _ = env.step(a)
                ret += float(r)
                if k == 0 and len(modes) <= 2:
                    # An action= sent to the gating distill session is ignored: said once.
                    with warnings.catch_warnings(record=True) as w:
                        warnings.simplefilter("always")
                        a = c.step(obs, r, term, trunc, action=a)
                    said = [x for x in w if "l_layer='client'" in str(x.message)]
                    assert len(said) == (1 if len(modes) == 1 else 0), [str(x.message) for x in w]
                else:
                    a = c.step(obs, r, term, trunc)
            returns.append(ret)
            assert c.last.phase == "gating"
    slow = modes.count("slow") / len(modes)
    print(f"CartPole distill: gating after {took:.1f} s; returns {returns}; slow {slow:.1%}")
    assert np.mean(returns) >= 450, returns


def test_for_env_defaults_to_distill_and_needs_no_action(daemon: rsca.Daemon) -> None:
    env = gym.make("CartPole-v1")
    with rsca.Client.for_env(env, instance=daemon.instance, warmup_steps=50) as c:
        assert json.loads(c.spec_json)["l_layer"] == {
            "distill": {"distill_steps": 3000, "dagger_rounds": 2, "epochs": 40}
        }
        obs, _ = env.reset(seed=0)
        a = c.reset(obs)  # no action: the warm-up acts at random
        assert a in (0, 1) and c.last.phase == "warmup" and c.last.warming_up
        obs, r, term, trunc, _ = env.step(a)
        assert c.step(obs, r, term, trunc) in (0, 1)
    # An explicit L-layer still wins, and a plain Client keeps "client".
    with rsca.Client.for_env(env, instance=daemon.instance, l_layer="client") as c:
        assert json.loads(c.spec_json)["l_layer"] == "client"
    # planner="paper": Alg. 2 on Eq. 12's reward.
    paper = build_spec(4, 2, task="cartpole", planner="paper")
    assert paper["task"] == "cartpole_paper"
    assert paper["planner"]["policy_prior"] == 0 and paper["planner"]["act"] == "mean"
    assert json.loads(rsca._rsca.validate_spec(json.dumps(paper)))["planner"]["tail"] == 0
    with pytest.raises(rsca.SpecError, match="planner"):
        build_spec(4, 2, task="cartpole", planner="fast")
    spec = build_spec(4, 2, task="cartpole", l_layer={"distill": {"epochs": 5}})
    assert spec["l_layer"]["distill"] == {"distill_steps": 3000, "dagger_rounds": 2, "epochs": 5}
    with pytest.raises(rsca.SpecError, match="distill"):
        build_spec(4, 2, task="cartpole", l_layer={"distill": {"rounds": 5}})
    with pytest.raises(rsca.SpecError, match="distill_steps"):
        rsca.Client(
            4,
            2,
            task="cartpole",
            instance=daemon.instance,
            l_layer={"distill": {"distill_steps": 0}},
        )


def test_hopper_reaches_the_distillation_through_the_python_client(daemon: rsca.Daemon) -> None:
    env = gym.make("Hopper-v5", terminate_when_unhealthy=False)
    t0 = time.monotonic()
    with rsca.Client.for_env(
        env,
        instance=daemon.instance,
        seed=1,
        warmup_steps=300,
        calibration_steps=0,
        l_layer={"distill": {"distill_steps": 100, "dagger_rounds": 1, "epochs": 5}},
        planner={"samples": 20, "elites": 4, "iterations": 2, "horizon": 5},
        inline_training=True,
        timeout=60.0,
    ) as c:
        assert json.loads(c.spec_json)["task"] == "hopper"
        phases, _ = drive(env, c, gating, max_steps=3000, bound_s=45.0)
    took = time.monotonic() - t0
    print(f"Hopper distill: phases {phases} in {took:.1f} s")
    assert phases[:2] == ["warmup", "distilling"], phases
    assert phases[-1] in ("distilling", "gating"), phases
