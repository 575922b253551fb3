"""MuJoCo Hopper-v5 and pybullet's cart-pole through the daemon: after a gravity shift the
gate leaves Fast Mode; and a whole Python sweep written by rsca-lab's results code.

The runs are deterministic: MuJoCo and pybullet are, the L-layers' noise is seeded, and the
sessions train inline (``inline_training``: the ensemble's warm-up fit and online updates run
inside the steps, so decisions depend on the messages alone). The gate (β 0.5, threshold
selection) and τ sit well above the nominal U (Hopper: max 0.39 vs τ 1.0; cart-pole: max 0.11
vs τ 0.3), and the shifted regimes make the controllers fail (the hopper buckles under 5 g,
the pole falls at 2.5 g), which takes the states where the ensemble has never been.
"""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import rsca
import rsca.gymnasium as rg
from rsca import shift
from rsca.bullet import CartPoleBullet


def modes(env, client, episodes, max_steps):
    out = []
    for k in range(episodes):
        out += rg.run_episode(env, client, seed=1000 + k, max_steps=max_steps).modes
    return out


def test_hopper_gate_leaves_fast_mode_after_a_gravity_shift(daemon: rsca.Daemon) -> None:
    env = gym.make("Hopper-v5", terminate_when_unhealthy=False)
    rng = np.random.default_rng(0)

    def stand(obs):  # PD on the three joints toward straight legs, plus exploration noise
        a = -1.0 * obs[2:5] - 0.1 * obs[8:11] + rng.normal(0, 0.1, 3)
        return np.clip(a, -1, 1).astype(np.float32)

    with rsca.Client.for_env(
        env,
        instance=daemon.instance,
        l_layer=stand,
        seed=1,
        warmup_steps=600,
        inline_training=True,
        timeout=60.0,
        gate={"beta": 0.5, "tau": 1.0, "selection": "threshold"},
    ) as c:
        assert json.loads(c.spec_json)["task"] == "hopper"
        assert rg.warm_up(env, c, 600, max_steps=120) >= 600
        nominal = modes(env, c, 3, 120)
        shift.set_mujoco_gravity(env, 50.0)
        shifted = modes(env, c, 3, 120)
    assert len(nominal) == 360 and sum(nominal) == 0
    assert sum(shifted) >= 20, f"{sum(shifted)} Slow-Mode decisions of {len(shifted)}"


def test_pybullet_cartpole_gate_leaves_fast_mode_after_a_gravity_shift(
    daemon: rsca.Daemon,
) -> None:
    env = CartPoleBullet()
    rng = np.random.default_rng(0)
    k = np.array([0.5, 1.0, 15.0, 2.0])

    def balance(obs):
        return np.array([k @ obs + rng.normal(0, 0.5)], np.float32)

    try:
        with rsca.Client(
            env.observation_space,
            env.action_space,
            task="cartpole",
            l_layer=balance,
            seed=1,
            warmup_steps=1000,
            inline_training=True,
            gate={"beta": 0.5, "tau": 0.3, "selection": "threshold"},
            instance=daemon.instance,
            timeout=60.0,
        ) as c:
            assert rg.warm_up(env, c, 1000, max_steps=300) >= 1000
            nominal = modes(env, c, 4, 300)
            shift.set_pybullet_gravity(25.0, physics_client=env.physics_client)
            shifted = modes(env, c, 4, 300)
    finally:
        env.close()
    assert len(nominal) > 1000 and sum(nominal) == 0
    assert sum(shifted) >= 10, f"{sum(shifted)} Slow-Mode decisions of {len(shifted)}"


def test_python_sweep_writes_rsca_sweep_files(daemon: rsca.Daemon, tmp_path: Path) -> None:
    env = gym.make("CartPole-v1")
    w = np.array([[0.0, -0.1, -1.0, -0.5], [0.0, 0.1, 1.0, 0.5]], np.float32)
    levels = [9.8, 12.0, 15.0]
    res = rg.sweep(
        env,
        levels,
        seeds=[0],
        episodes_per_level=1,
        max_episode_steps=60,
        failure_threshold=50.0,
        out=tmp_path / "run",
        instance=daemon.instance,
        gate={"beta": 0.9},
        l_layer=(w, np.zeros(2)),
        warmup_steps=200,
        inline_training=True,
        compare_full_ensemble=True,
    )
    names = {Path(f).name for f in res.files}
    assert {
        "config.toml",
        "levels.csv",
        "summary.json",
        "timing.json",
        "hysteresis_loop.png",
        "alpha_trace.png",
    } <= names
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s == res.summary
    assert s["env"] == "CartPole-v1" and s["levels"] == levels and s["beta"] == 0.9
    run = res.records["main"][0]
    assert [lv["level"] for lv in run["levels"]] == levels + levels[::-1]
    decisions = sum(lv["decisions"] for lv in run["levels"])
    assert s["decisions"]["per_seed"] == [decisions] and decisions == 6 * 60
    slow = sum(e["slow_executed"] for lv in run["levels"] for e in lv["episodes"])
    assert s["activation_rate"]["per_seed"][0] == slow / decisions
    # The Full-Ensemble baseline (always-slow gate) plans every decision.
    full = res.records["full"][0]
    full_decisions = sum(lv["decisions"] for lv in full["levels"])
    assert full["h_calls"] == full_decisions > 0
    assert s["full_ensemble"]["h_layer_calls"]["per_seed"] == [full_decisions]
    assert s["compute_savings"]["per_seed"][0] == pytest.approx(1 - slow / full_decisions)
    rows = (tmp_path / "run" / "levels.csv").read_text().splitlines()
    assert rows[0].startswith("variant,phase,level,activation_mean") and len(rows) == 13
    assert sum(r.startswith("full_ensemble,") for r in rows) == 6
    png = (tmp_path / "run" / "hysteresis_loop.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_python_sweep_random_warmup_and_workers(daemon: rsca.Daemon, tmp_path: Path) -> None:
    """A random-policy warm-up (SPEC §5's pre-training data) with the L-layer the client
    sends: the warm-up's transitions are the random ones (the replay holds them when the
    sweep starts), and a factory with two workers gives the files one worker gives."""
    w = np.array([[0.0, -0.1, -1.0, -0.5], [0.0, 0.1, 1.0, 0.5]], np.float32)

    def policy(obs):
        return int(np.argmax(w @ obs))

    samples = []

    def make():
        env = gym.make("CartPole-v1")
        sample = env.action_space.sample
        env.action_space.sample = lambda: samples.append(1) or sample()
        return env

    def go(workers: int, out: Path) -> dict:
        return rg.sweep(
            make,
            [9.8, 15.0],
            seeds=[0, 1],
            episodes_per_level=1,
            max_episode_steps=40,
            out=out,
            workers=workers,
            warmup_policy="random",
            instance=daemon.instance,
            l_layer=policy,
            warmup_steps=300,
            inline_training=True,
        ).summary

    one, two = go(1, tmp_path / "one"), go(2, tmp_path / "two")
    assert one == two
    assert (tmp_path / "one" / "levels.csv").read_text() == (
        tmp_path / "two" / "levels.csv"
    ).read_text()
    # Every warm-up transition of the 2 × 2 runs was a random action; then the controller
    # (which holds the pole) acted: every sweep episode ran to the cap.
    assert len(samples) >= 2 * 2 * 300
    assert one["mean_return"]["mean"] == 40.0
    with pytest.raises(rsca.SpecError, match="env factory"):
        rg.sweep(gym.make("CartPole-v1"), [9.8], workers=2)
    with pytest.raises(rsca.SpecError, match="warmup_policy"):
        rg.sweep(gym.make("CartPole-v1"), [9.8], warmup_policy="random", l_layer=(w, np.zeros(2)))
