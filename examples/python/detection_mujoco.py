"""The external-simulator rows of ``rsca experiment detection`` through the Python client: does
the gate notice when the physics of a MuJoCo simulator change, with the user's own controller as
the L-layer (``l_layer=<callable>``, a client-side L-layer) on the daemon's lifecycle? One run is
three segments of whole episodes: *nominal*, then one knob stepped and held (*shifted*), then
*back* at nominal; each segment lasts until it holds at least ``--segment-steps`` decisions and
its episode in progress has ended. The environments and their controllers (:data:`ENVS`):

- ``hopper`` (Hopper-v5, locomotion): the PD controller of experiments_mujoco.py holding every
  joint at its initial angle; shifts gravity ×5 and torso mass ×5 (both cost the controller
  alone at least ½ of its return, see ``stress_mujoco.py --scan``);
- ``inverted_pendulum`` (InvertedPendulum-v5, balancing): a hand-tuned state feedback
  ``a = clip(x + 10·θ + ẋ + θ̇, ±3)`` that balances for the whole 1,000 steps at nominal and
  at gravity ×2, and falls at gravity ×4 (~85) and with its motor at 0.2× its strength (~114);
  shifts gravity ×4 and actuator strength ×0.2 (``rsca.shift.set_mujoco_actuator_strength``).

The gates are the Single Policy (always fast), the paper's gate (``rsca.paper_gate()``), the
project default (``rsca.default_gate()``, once if it is the paper's) and the sequential test
(``signal="cusum"`` on the default's other settings). Written where the report's detection
section reads it: ``<out>/detection_mujoco/`` (summary.json, summary.csv, one PNG per
environment), by rsca-lab's own definitions (``rsca._rsca.write_detection``: false alarms,
detection delay, recovery, returns, the rule's table).

    python examples/python/detection_mujoco.py               # 4 shifts × 4 gates × 3 seeds
    python examples/python/detection_mujoco.py --quick       # 1 seed, 100-step segments
    python examples/python/detection_mujoco.py --envs hopper # one environment
    rsca experiment report --results results                 # then the report

Every run is a fresh session, as in stress_mujoco.py: it warms up on 10,000 uniformly random
actions (its replay capacity) at nominal physics, then plays its calibration window (if its
gate calibrates) with the controller, training inline, so a run is a function of its seed and
the files do not depend on ``--workers``. Every gate plays the same episodes (the same reset
seeds per seed). The oracle shift (the built-in experiment steps its simulator at nominal
physics beside the shifted one) and the ensemble's nominal error are not known here: the
summary has them as ``null``. A full-size Hopper run takes ~16 s per (shift, gate, seed) on 2
busy cores.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np

import rsca
import rsca.gymnasium as rg
from experiments_mujoco import ENVS as PD_ENVS
from experiments_mujoco import num, pd_controller
from rsca import _rsca, shift


def balance_controller(_name: str) -> Callable[[np.ndarray], np.ndarray]:
    """InvertedPendulum-v5's L-layer: state feedback on (cart x, pole θ, ẋ, θ̇), clipped to
    the action space; found by hand (balances 1,000 steps at nominal and gravity ×2)."""
    k = np.array([1.0, 10.0, 1.0, 1.0])

    def act(obs: np.ndarray) -> np.ndarray:
        return np.clip(np.array([k @ obs], np.float32), -3.0, 3.0)

    return act


# name: (gymnasium id, kwargs, the controller's factory, the shifts).
ENVS: dict[str, tuple[str, dict[str, Any], Callable[[str], Any], list[dict[str, Any]]]] = {
    "hopper": (
        PD_ENVS["hopper"][0],
        PD_ENVS["hopper"][1],
        pd_controller,
        [
            {
                "knob": "gravity",
                "multiplier": 5.0,
                "why": "the top of the stress range: the PD controller alone keeps ~64 of ~999",
            },
            {
                "knob": "torso_mass",
                "multiplier": 5.0,
                "why": "the torso mass's cliff: the PD controller alone keeps ~268 of ~999",
            },
        ],
    ),
    "inverted_pendulum": (
        "InvertedPendulum-v5",
        {},
        balance_controller,
        [
            {
                "knob": "gravity",
                "multiplier": 4.0,
                "why": "the controller alone keeps ~85 of 1,000 (×2: all of it)",
            },
            {
                "knob": "actuator",
                "multiplier": 0.2,
                "why": "a motor at a fifth of its strength: the controller alone keeps ~114",
            },
        ],
    ),
}


def set_knob(env: Any, knob: str, multiplier: float) -> None:
    """A knob as a multiplier of its nominal value: ``gravity``, ``torso_mass`` (the torso's
    mass, its inertia along) or ``actuator`` (every actuator's gear)."""
    if knob == "gravity":
        shift.set_mujoco_gravity(env, scale=multiplier)
    elif knob == "torso_mass":
        shift.set_mujoco_body_mass(env, "torso", scale=multiplier)
    elif knob == "actuator":
        shift.set_mujoco_actuator_strength(env, multiplier)
    else:
        raise ValueError(f"no knob {knob!r} (gravity, torso_mass, actuator)")


def gates() -> list[tuple[str, dict[str, Any]]]:
    """(label, gate) of every variant: the Single Policy, the paper's, the default's (left out
    when it is the paper's, which would be the same variant twice), the sequential test."""
    paper, default = rsca.paper_gate(), rsca.default_gate()
    out = [("single_policy", {**paper, "kind": "always_fast"}), ("paper", paper)]
    if default != paper:
        out.append(("default", default))
    cusum = {**default, "signal": "cusum", "calibration": "nominal"}
    if cusum != default:
        out.append(("cusum", cusum))
    return out


def json_gate(g: dict[str, Any]) -> dict[str, Any]:
    """A gate as JSON can hold it: the default shock threshold (+inf, off) left out."""
    return {k: v for k, v in g.items() if not (isinstance(v, float) and math.isinf(v))}


def play(
    instance: str,
    env_name: str,
    knob: dict[str, Any],
    gate: dict[str, Any],
    seed: int,
    segment_steps: int,
    cap: int | None,
    warmup: int,
    window: int,
) -> dict[str, Any]:
    """One run: a fresh session warmed up, then nominal → shifted → back. Returns ``Played``'s
    fields (``oracle`` empty, ``nominal_error`` unknown) and the per-decision trace."""
    env_id, kwargs, controller, _ = ENVS[env_name]
    env = gym.make(env_id, **kwargs)
    pd = controller(env_name)
    space = env.action_space
    space.seed(seed)
    slow: list[bool] = []
    alpha: list[float] = []
    signal: list[float] = []
    starts: list[int] = []
    returns: list[list[float]] = [[], [], []]
    fired = [0, 0]
    try:
        with rsca.Client.for_env(
            env,
            seed=seed,
            instance=instance,
            gate=gate,
            l_layer=pd,
            warmup_steps=warmup,
            calibration_steps=window,
            replay_capacity=10_000,
            inline_training=True,
            timeout=120.0,
        ) as client:
            set_knob(env, knob["knob"], 1.0)
            rg.warm_up(
                env,
                client,
                warmup,
                seed=seed * 100_000 + 50_000,
                max_steps=cap,
                policy=lambda _obs: space.sample(),
                calibration_policy=pd,
                patience=300.0,
            )
            episode = 0
            episode_seed = seed * 100_003 + 29
            for seg in range(3):
                m = knob["multiplier"] if seg == 1 else 1.0
                set_knob(env, knob["knob"], m)
                starts.append(len(slow))
                played = 0
                while played < segment_steps:
                    ep = rg.run_episode(
                        env, client, seed=episode_seed + episode, max_steps=cap, difficulty=m
                    )
                    episode += 1
                    modes = [bool(x) for x in ep.modes]
                    slow += modes
                    alpha += ep.alphas
                    signal += ep.signals
                    played += len(modes)
                    returns[seg].append(ep.ret)
                    if seg == 1:
                        for s, trig in zip(modes, ep.triggers):
                            if s and trig == "disagreement":
                                fired[0] += 1
                            elif s and trig in ("surprise", "cusum"):
                                fired[1] += 1
    finally:
        env.close()
    return {
        "played": {
            "slow": slow,
            "segment_starts": starts,
            "returns": returns,
            "shifted_fired": fired,
            "oracle": [],
            "nominal_error": None,
        },
        "alpha": alpha,
        "signal": signal,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=None, help="seeds (default 3; 1 with --quick)")
    ap.add_argument(
        "--segment-steps",
        type=int,
        default=None,
        help="decisions per segment at least (default 1000; 100 with --quick)",
    )
    ap.add_argument("--out", default="results", help="results directory (detection_mujoco/)")
    ap.add_argument(
        "--envs",
        default=",".join(ENVS),
        help=f"environments, comma-separated (default {','.join(ENVS)})",
    )
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument(
        "--quick",
        action="store_true",
        help="1 seed, 100-step segments, episodes of ≤ 100 steps, a 1,000-step warm-up",
    )
    a = ap.parse_args()
    if a.quick:
        seeds, segment_steps, cap, warmup, window = 1, 100, 100, 1000, 200
    else:
        seeds, segment_steps, cap, warmup, window = 3, 1000, None, 10_000, 1000
    seeds = a.seeds if a.seeds is not None else seeds
    segment_steps = a.segment_steps if a.segment_steps is not None else segment_steps
    if seeds < 1 or segment_steps < 1:
        ap.error("--seeds and --segment-steps must be at least 1")
    names = [e for e in a.envs.split(",") if e]
    unknown = [e for e in names if e not in ENVS]
    if unknown or not names:
        ap.error(f"--envs: unknown {unknown} (known: {', '.join(ENVS)})")
    shifts = [(e, sh) for e in names for sh in ENVS[e][3]]
    variants = gates()
    jobs = [
        (si, vi, s)
        for si in range(len(shifts))
        for vi in range(len(variants))
        for s in range(seeds)
    ]
    instance = _rsca.random_instance("detect")
    print(
        f"{', '.join(ENVS[e][0] for e in names)}: {len(shifts)} shifts × {len(variants)} gates "
        f"({', '.join(v[0] for v in variants)}) × {seeds} seeds, segments ≥ {segment_steps} "
        f"decisions, {a.workers} workers",
        flush=True,
    )
    t0 = time.monotonic()

    def one(job: tuple[int, int, int]) -> dict[str, Any]:
        si, vi, s = job
        t = time.monotonic()
        env_name, sh = shifts[si]
        r = play(instance, env_name, sh, variants[vi][1], s, segment_steps, cap, warmup, window)
        p = r["played"]
        b, c = p["segment_starts"][1:]
        share = [
            sum(p["slow"][lo:hi]) / max(hi - lo, 1)
            for lo, hi in ((0, b), (b, c), (c, len(p["slow"])))
        ]
        rets = [sum(x) / len(x) for x in p["returns"]]
        print(
            f"{env_name} {sh['knob']}×{sh['multiplier']:g} {variants[vi][0]:>13} seed {s}: "
            "Slow-Mode share "
            f"{share[0]:.3f} / {share[1]:.3f} / {share[2]:.3f}, return "
            f"{rets[0]:.1f} / {rets[1]:.1f} / {rets[2]:.1f} "
            f"(nominal / shifted / back), {time.monotonic() - t:.0f} s",
            flush=True,
        )
        return r

    with rsca.Daemon(instance):
        if a.workers <= 1:
            results = [one(j) for j in jobs]
        else:
            with concurrent.futures.ThreadPoolExecutor(max_workers=a.workers) as pool:
                results = list(pool.map(one, jobs))
    wall = time.monotonic() - t0
    runs = [
        {"shift": si, "variant": vi, "seed": s, "played": r["played"]}
        for (si, vi, s), r in zip(jobs, results)
    ]
    traces = [
        {"shift": si, "variant": vi, "seed": s, "alpha": r["alpha"], "signal": r["signal"]}
        for (si, vi, s), r in zip(jobs, results)
        if s == 0 and variants[vi][0] != "single_policy"
    ]
    records = {
        "command": " ".join(["python", "examples/python/detection_mujoco.py", *sys.argv[1:]]),
        "quick": a.quick,
        "segment_steps": segment_steps,
        "shifts": [{"env": ENVS[e][0], **sh} for e, sh in shifts],
        "variants": [{"gate": json_gate(g)} for _, g in variants],
        "runs": runs,
        "traces": traces,
    }
    out = Path(a.out) / "detection_mujoco"
    text, files = _rsca.write_detection(json.dumps(records), str(out))
    summary = json.loads(text)
    print(f"\nnominal → shifted → back ({seeds} seeds)")
    print(
        f"{'env':>20} {'shift':>14} {'L loss':>7} {'hurts':>5} {'variant':>34} "
        f"{'false alarms':>12} {'detected':>8} {'delay':>7} {'shifted return':>14}"
    )
    for x in summary["shifts"]:
        rows = (r for r in summary["rows"] if r["env"] == x["env"] and r["shift"] == x["shift"])
        for row in rows:
            print(
                f"{x['env']:>20} {x['shift']:>14} {num(x['single_policy_loss']):>7} "
                f"{'yes' if x['hurts'] else 'no':>5} {row['variant']:>34} "
                f"{num(row['false_alarm_rate']['mean']):>12} "
                f"{num(row['detected_fraction']):>8} {num(row['mean_delay']):>7} "
                f"{num(row['shifted_return']['mean']):>14}"
            )
    print(f"wall {wall:.0f} s; files: {', '.join(Path(f).name for f in files)} in {out}/")


if __name__ == "__main__":
    main()
