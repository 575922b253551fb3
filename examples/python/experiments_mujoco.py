"""The paper's MuJoCo rows (Table 1: Hopper-v5 and Ant-v5, torso mass ×δ ∈ [1, 3]) through the
Python client: the forward–backward sweep of ``rsca experiment hysteresis`` (δ 1 → 3 → 1 in
steps of 0.2, 3 episodes per level and phase, 10 seeds, SPEC.md's gate: β 0.9, τ 0.5, k 10;
its input and selection the project default's, or the paper's with ``--paper-gate``) beside the
Full Ensemble, written where ``rsca experiment report`` reads them: ``<out>/mujoco/{hopper,ant}/``
(summary.json, levels.csv, the hysteresis loop PNG …).

    python examples/python/experiments_mujoco.py                 # both envs, 10 seeds
    python examples/python/experiments_mujoco.py --env hopper    # one of them
    python examples/python/experiments_mujoco.py --quick         # 3 levels, 2 seeds: a minute
    rsca experiment report --results results                     # then the report

The L-layer is a hand-made PD controller (the paper's "manually constructed policies" of
§5.1; we have no SAC policy): it holds every joint at its initial angle. Pre-training is
SPEC.md §5's random-policy data at the nominal mass: each session's warm-up plays 10,000
uniformly random actions (seeded with the run's seed; the session's replay capacity, so the
warm-up fit sees all of them) before the sweep. A warm-up on the PD controller's own
transitions would not do: it stands still, the ensemble sees nearly constant data, and U in
the standardised space is in the thousands at the nominal mass. The sessions train inline, so
every run is a function of its seed and the result files do not depend on ``--workers``. The
planner's rewards are SPEC.md's Eq. 12 tasks ``hopper`` and ``ant``. Ant-v5 runs without the
contact forces in its observation (27 dimensions, the task's layout).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np

# id, gymnasium kwargs, PD gains (kp on the joint angle error, kd on the joint velocity).
ENVS = {
    "hopper": ("Hopper-v5", {}, 2.0, 0.2),
    "ant": ("Ant-v5", {"include_cfrc_ext_in_observation": False}, 1.0, 0.1),
}


def pd_layer(env: gym.Env, kp: float, kd: float) -> tuple[np.ndarray, np.ndarray]:
    """``(W, b)`` of a PD controller ``a = clip(W·obs + b)`` holding every actuated joint at
    its initial angle, found from the MuJoCo model: the observation is ``qpos`` without its
    first ``nq − (obs_dim − nv)`` entries (the excluded root position), then ``qvel``."""
    m = env.unwrapped.model
    obs_dim = env.observation_space.shape[0]
    skip = m.nq - (obs_dim - m.nv)
    q0 = env.unwrapped.init_qpos
    w = np.zeros((m.nu, obs_dim), np.float32)
    b = np.zeros(m.nu, np.float32)
    for i in range(m.nu):
        joint = m.actuator_trnid[i, 0]
        qa, da = m.jnt_qposadr[joint], m.jnt_dofadr[joint]
        w[i, qa - skip] = -kp
        w[i, obs_dim - m.nv + da] = -kd
        b[i] = kp * q0[qa]
    return w, b


def pd_controller(name: str) -> Callable[[np.ndarray], np.ndarray]:
    """The L-layer of ``ENVS[name]``: :func:`pd_layer` with that env's gains, clipped to its
    action space, as a ``policy(obs) -> float32 action``."""
    env_id, kwargs, kp, kd = ENVS[name]
    probe = gym.make(env_id, **kwargs)
    w, b = pd_layer(probe, kp, kd)
    lo, hi = probe.action_space.low, probe.action_space.high
    probe.close()

    def pd(obs: np.ndarray) -> np.ndarray:
        return np.clip(w @ obs + b, lo, hi).astype(np.float32)

    return pd


def main() -> None:
    # rsca only here: ENVS, pd_layer and pd_controller import without it (oracle_mujoco.py).
    import rsca
    import rsca.gymnasium as rg
    from rsca import _rsca

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", nargs="+", choices=sorted(ENVS), default=["hopper", "ant"])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=3, help="E, per level and phase")
    ap.add_argument("--out", default="results", help="results directory (mujoco/<env>/)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--quick", action="store_true", help="3 levels, 2 seeds, 1 short episode")
    ap.add_argument("--quiet", action="store_true", help="no per-level progress lines")
    ap.add_argument(
        "--paper-gate",
        action="store_true",
        help="the paper's gate input (rsca.paper_gate()) instead of the project default",
    )
    a = ap.parse_args()
    if a.quick:
        levels, seeds, episodes, cap, warmup = [1.0, 2.0, 3.0], 2, 1, 100, 1000
    else:
        levels = [round(1.0 + 0.2 * i, 1) for i in range(11)]
        seeds, episodes, cap, warmup = a.seeds, a.episodes, None, 10_000
    instance = _rsca.random_instance("mujoco")
    rows = []
    with rsca.Daemon(instance):
        for name in a.env:
            env_id, kwargs, _, _ = ENVS[name]
            pd = pd_controller(name)
            out = Path(a.out) / "mujoco" / name
            t0 = time.monotonic()
            res = rg.sweep(
                lambda env_id=env_id, kwargs=kwargs: gym.make(env_id, **kwargs),
                levels,
                seeds=list(range(seeds)),
                episodes_per_level=episodes,
                max_episode_steps=cap,
                compare_full_ensemble=True,
                out=out,
                env_id=env_id,
                workers=a.workers,
                progress=None if a.quiet else lambda line, n=name: print(f"{n}: {line}"),
                instance=instance,
                l_layer=pd,
                gate=rsca.paper_gate() if a.paper_gate else rsca.default_gate(),
                warmup_policy="random",
                # τ's reference on the PD controller's own states (the calibration window).
                calibration_policy="l_layer",
                warmup_steps=warmup,
                replay_capacity=10_000,
                inline_training=True,
                timeout=120.0,
            )
            rows.append((env_id, res.summary, out, time.monotonic() - t0))
    print(
        f"{'env':>10} {'hyst. area':>16} {'activation':>11} {'savings':>8} "
        f"{'return ratio':>13} {'wall s':>7}  files"
    )
    for env_id, s, out, wall in rows:
        area = s["hysteresis_area"]
        print(
            f"{env_id:>10} {num(area['mean']):>8} ± {num(area['sem']):<5} "
            f"{num(s['activation_rate']['mean']):>11} "
            f"{num((s['compute_savings'] or {}).get('mean')):>8} "
            f"{num((s['return_ratio_to_full_ensemble'] or {}).get('mean')):>13} "
            f"{wall:7.0f}  {out}"
        )


def num(x: float | None) -> str:
    """A summary figure (``null`` in summary.json when undefined, e.g. a zero-division)."""
    return "n/a" if x is None else f"{x:.4f}"


if __name__ == "__main__":
    main()
