"""The Hopper row of ``rsca experiment stress`` through the Python client: gravity ×1 → ×5 → ×1
(step 0.5, 9 levels), a range where the PD controller alone loses at least half of its return,
forward–backward with 3 episodes per level and phase and 10 seeds, for the agents of the
built-in stress sweeps (the Single Policy, the oracle with the paper's planner and with the
project planner, the Full Ensemble, RSCA with the paper's gate, RSCA with the project default),
written in ``rsca sweep``'s layout where the report's stress section reads them:
``<out>/stress/hopper-<agent>/`` (summary.json, levels.csv, PNGs), ``<agent>`` one of
:data:`AGENTS`.

    python examples/python/stress_mujoco.py                  # 9 levels, 3 episodes, 10 seeds
    python examples/python/stress_mujoco.py --quick          # 3 levels, 1 seed: seconds
    python examples/python/stress_mujoco.py --agents oracle,oracle_paper --seeds 1 --episodes 1
    python examples/python/stress_mujoco.py --scan           # the PD controller alone per ×
    rsca experiment report --results results                 # then the report

The range comes from ``--scan`` (the PD controller of experiments_mujoco.py alone, 5 episodes
per multiplier, no daemon): Hopper-v5 keeps ~984 of its ~999 nominal return up to gravity ×3,
then falls off a cliff (×3.2: ~200, ×4: ~84, ×5: ~64, a loss of 0.94 of the way to the floor
0); the torso mass does not hurt until ×5 (×3: ~997, ×4.5: ~985, ×5: ~268). The sessions are
experiments_mujoco.py's: each warms up on 10,000 uniformly random actions (its replay capacity)
at nominal physics, then plays its calibration window (if its gate calibrates) with the PD
controller, training inline, so every run is a function of its seed. The Full Ensemble
(always-slow) runs once per seed: it is the comparison of the project default's sweep, and its
runs are also written as ``hopper-full_ensemble``. Levels multiply the nominal gravity (9.81).
One seed of the four daemon agents took ~140 s of wall time on 2 busy cores; the default 10
seeds, two workers, take roughly 12–25 minutes.

The oracles (``oracle_paper``: Alg. 2's CEM and Eq. 12's reward; ``oracle``: the project
planner and Hopper-v5's reward; both with the true simulator, shifted physics included, as their
model: oracle_mujoco.py) run in this process with no daemon: the same levels, episodes, seeds
and reset seeds (``seed * 100_000 + i``), no warm-up, their runs a function of their seed
(``--workers`` seeds in processes). They plan at every step: median ~0.19 s (paper) and
~0.29 s (project) per decision on 2 busy cores. Their episodes end early (they fall after
40–140 steps), so one seed's 54 episodes are ~3,400 decisions each: ~11 and ~17 minutes, 10
seeds about 5 hours on one worker; ``--quick`` leaves them out unless ``--agents`` names them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import oracle_mujoco
import rsca
import rsca.gymnasium as rg
from experiments_mujoco import ENVS, num, pd_controller
from rsca import _rsca, shift

ENV = "hopper"
KNOB = "gravity"
"""the stress knob; the levels multiply its nominal value"""
TOP = 5.0
STEP = 0.5
LEVELS = [round(1.0 + STEP * i, 6) for i in range(round((TOP - 1.0) / STEP) + 1)]
AGENTS = ("single_policy", "oracle_paper", "oracle", "full_ensemble", "rsca_paper", "rsca_default")
"""in the report's order (rsca-lab's ``STRESS_AGENTS``, without its ``full_ensemble_paper``)"""
ORACLES = {"oracle_paper": "paper", "oracle": "project"}
"""the in-process agents: oracle_mujoco.py's planner for each"""
SCAN = {
    "gravity": [1.0, 2.0, 3.0, 3.2, 3.5, 4.0, 4.5, 5.0, 6.0],
    "torso_mass": [1.0, 2.0, 3.0, 4.0, 4.5, 5.0, 8.0],
}


def set_knob(env: Any, knob: str, multiplier: float) -> None:
    """Hopper's two knobs as multipliers of their nominal values: ``torso_mass`` (the torso's
    mass, its inertia along) and ``gravity``."""
    if knob == "torso_mass":
        shift.set_mujoco_body_mass(env, "torso", scale=multiplier)
    elif knob == "gravity":
        shift.set_mujoco_gravity(env, scale=multiplier)
    else:
        raise ValueError(f"Hopper has no knob {knob!r} (torso_mass, gravity)")


def scan(episodes: int) -> None:
    """The PD controller alone per multiplier of each knob: mean return and the loss of the
    way to the floor (0), as ``rsca_lab::detection::normalised_loss`` defines it."""
    env_id, kwargs, _, _ = ENVS[ENV]
    env = gym.make(env_id, **kwargs)
    pd = pd_controller(ENV)
    print(f"{env_id}, PD controller alone, {episodes} episodes (reset seeds 0..) per multiplier")
    print(f"{'knob':>10} {'×':>5} {'return':>8} {'min':>7} {'max':>7} {'steps':>6} {'loss':>6}")
    for knob, multipliers in SCAN.items():
        nominal = None
        for m in multipliers:
            set_knob(env, knob, m)
            rets, steps = [], []
            for i in range(episodes):
                obs, _ = env.reset(seed=i)
                ret, n, done = 0.0, 0, False
                while not done:
                    obs, r, term, trunc, _ = env.step(pd(obs))
                    ret, n, done = ret + float(r), n + 1, term or trunc
                rets.append(ret)
                steps.append(n)
            mean = float(np.mean(rets))
            nominal = mean if nominal is None else nominal
            loss = (nominal - mean) / nominal
            print(
                f"{knob:>10} {m:>5g} {mean:>8.1f} {min(rets):>7.1f} {max(rets):>7.1f} "
                f"{np.mean(steps):>6.0f} {loss:>6.2f}{'  hurts' if loss >= 0.5 else ''}"
            )
        set_knob(env, knob, 1.0)
    env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=3, help="E, per level and phase")
    ap.add_argument("--out", default="results", help="results directory (stress/hopper-*/)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument(
        "--quick", action="store_true", help="levels ×1, ×3, ×5, 1 seed, 1 episode of ≤ 100 steps"
    )
    ap.add_argument("--scan", action="store_true", help="only the PD controller per multiplier")
    ap.add_argument("--quiet", action="store_true", help="no per-level progress lines")
    ap.add_argument(
        "--agents",
        default=None,
        help=f"comma-separated, of {','.join(AGENTS)} (default: all; with --quick: no oracles)",
    )
    a = ap.parse_args()
    if a.scan:
        scan(5)
        return
    if a.agents is None:
        agents = [g for g in AGENTS if not (a.quick and g in ORACLES)]
    else:
        agents = [g.strip() for g in a.agents.split(",")]
        unknown = sorted(set(agents) - set(AGENTS))
        if unknown:
            ap.error(f"unknown agents {unknown}; known: {', '.join(AGENTS)}")
        agents = [g for g in AGENTS if g in agents]
    if a.quick:
        levels, seeds, episodes, cap, warmup, window = [1.0, 3.0, 5.0], 1, 1, 100, 1000, 200
    else:
        levels, seeds, episodes, cap = LEVELS, a.seeds, a.episodes, None
        warmup, window = 10_000, 1000
    env_id, kwargs, _, _ = ENVS[ENV]
    pd = pd_controller(ENV)
    paper, default = rsca.paper_gate(), rsca.default_gate()
    gates = {
        "single_policy": {**paper, "kind": "always_fast"},
        "rsca_paper": paper,
        "rsca_default": default,
    }
    # full_ensemble is rsca_default's comparison run: asking for it runs rsca_default.
    wanted = set(agents) | ({"rsca_default"} if "full_ensemble" in agents else set())
    gates = {g: gate for g, gate in gates.items() if g in wanted}
    instance = _rsca.random_instance("stress")
    root = Path(a.out) / "stress"
    summaries: dict[str, dict[str, Any]] = {}
    t0 = time.monotonic()
    with rsca.Daemon(instance) if gates else contextlib.nullcontext():
        for agent, gate in gates.items():
            res = rg.sweep(
                lambda: gym.make(env_id, **kwargs),
                levels,
                setter=lambda env, lv: set_knob(env, KNOB, lv),
                seeds=list(range(seeds)),
                episodes_per_level=episodes,
                max_episode_steps=cap,
                compare_full_ensemble=agent == "rsca_default",
                out=root / f"{ENV}-{agent}",
                env_id=env_id,
                workers=a.workers,
                progress=None if a.quiet else lambda line, g=agent: print(f"{g}: {line}"),
                instance=instance,
                gate=gate,
                l_layer=pd,
                warmup_policy="random",
                calibration_policy="l_layer",
                warmup_steps=warmup,
                calibration_steps=window,
                replay_capacity=10_000,
                inline_training=True,
                timeout=120.0,
                knob=KNOB,
            )
            summaries[agent] = res.summary
            if agent == "rsca_default":
                # The Full Ensemble's runs of this sweep are the full_ensemble agent: the same
                # records, written as a sweep of their own (rsca-lab's aggregation).
                rec = dict(res.records)
                config = dict(rec["config"], compare_full_ensemble=False)
                config["agent"] = dict(config["agent"], gate={"kind": "always_slow"})
                rec.update(config=config, main=rec["full"], full=None)
                text, _ = _rsca.write_sweep(json.dumps(rec), str(root / f"{ENV}-full_ensemble"))
                summaries["full_ensemble"] = json.loads(text)
    for agent, planner in ORACLES.items():
        if agent not in agents:
            continue
        res = oracle_mujoco.sweep(
            planner,
            levels,
            seeds=list(range(seeds)),
            episodes_per_level=episodes,
            max_episode_steps=cap,
            knob=KNOB,
            out=root / f"{ENV}-{agent}",
            label=None if a.quiet else agent,
            workers=a.workers,
        )
        summaries[agent] = res["summary"]
    agents = [g for g in agents if g in summaries]
    wall = time.monotonic() - t0
    print(f"\n{env_id}, {KNOB} ×{levels[0]:g} → ×{levels[-1]:g}, mean return while loading")
    print(f"{'×':>5} " + " ".join(f"{g:>15}" for g in agents) + "   planner share (rsca)")
    for level in levels:
        cells, shares = [], []
        for g in agents:
            row = next(
                x for x in summaries[g]["per_level"] if x["phase"] == "load" and x["level"] == level
            )
            cells.append(f"{num(row['mean_return']['mean']):>15}")
            if g.startswith("rsca"):
                shares.append(num(row["h_rate"]["mean"]))
        print(f"{level:>5g} " + " ".join(cells) + "   " + " / ".join(shares))
    print(f"wall {wall:.0f} s; files under {root}/{ENV}-{{{','.join(agents)}}}/")


if __name__ == "__main__":
    main()
