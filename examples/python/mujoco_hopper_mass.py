"""MuJoCo Hopper-v5 through the rsca daemon: torso mass ×1 → ×3 → ×1 with continuous actions
and the planner's hopper task reward (Eq. 12: forward velocity, control cost, height
penalty); prints, per phase, the Slow-Mode share, mean α and U, and the mean return.

    python examples/python/mujoco_hopper_mass.py            # 10 episodes per phase
    python examples/python/mujoco_hopper_mass.py --quick    # 2 episodes per phase

The L-layer is a PD controller on the three joints (toward straight legs) plus seeded
exploration noise; the session warms up on 1000 of its transitions at the nominal mass. Gate:
β 0.5, τ 1.0, threshold selection (``--beta``, ``--tau``). (Hopper starts in the air: a mass
change shows once it lands.)

What it shows, measured here: this controller holds the hopper upright at ×3 too, in states
the ensemble knows, so U stays low and the gate stays in Fast Mode; ``--gravity 50`` shifts
gravity instead (9.81 → 50 m/s²), under which the legs buckle, U jumps and the planner acts
(bindings/python/tests/test_sims.py asserts that case).
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np

import rsca
import rsca.gymnasium as rg
from rsca import _rsca, shift


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--scale", type=float, default=3.0, help="torso mass factor of phase 2")
    ap.add_argument("--beta", type=float, default=0.5, help="gate memory β")
    ap.add_argument("--tau", type=float, default=1.0, help="gate threshold τ on U")
    ap.add_argument("--gravity", type=float, default=None, help="shift gravity instead")
    a = ap.parse_args()
    episodes = 2 if a.quick else a.episodes
    warmup = 400 if a.quick else 1000
    env = gym.make("Hopper-v5", terminate_when_unhealthy=a.gravity is None)
    rng = np.random.default_rng(0)

    def pd(obs: np.ndarray) -> np.ndarray:
        u = -2.0 * obs[2:5] - 0.2 * obs[8:11] + rng.normal(0.0, 0.1, 3)
        return np.clip(u, -1.0, 1.0).astype(np.float32)

    instance = _rsca.random_instance("hop")
    with (
        rsca.Daemon(instance),
        rsca.Client.for_env(
            env,
            instance=instance,
            l_layer=pd,
            warmup_steps=warmup,
            timeout=60.0,
            gate={"beta": a.beta, "tau": a.tau, "selection": "threshold"},
        ) as client,
    ):
        print(
            f"task {json.loads(client.spec_json)['task']}, "
            f"torso mass {env.unwrapped.model.body_mass[1]:.3f} kg"
        )
        done = rg.warm_up(env, client, warmup, max_steps=300)
        print(f"warm-up: {done} transitions at the nominal mass, ensemble fitted")
        print(
            f"{'phase':>10} {'episodes':>9} {'steps':>6} {'slow %':>7} {'mean α':>7} "
            f"{'mean U':>7} {'return':>8} {'rtt p50 µs':>11}"
        )
        if a.gravity is None:
            phases = [("×1", 1.0, 9.81), (f"×{a.scale:g}", a.scale, 9.81), ("×1 again", 1.0, 9.81)]
        else:
            phases = [
                ("g 9.81", 1.0, 9.81),
                (f"g {a.gravity:g}", 1.0, a.gravity),
                ("g 9.81", 1.0, 9.81),
            ]
        for name, scale, g in phases:
            shift.set_mujoco_body_mass(env, "torso", scale=scale)
            shift.set_mujoco_gravity(env, g)
            eps = [
                rg.run_episode(env, client, seed=10_000 + k, max_steps=1000)
                for k in range(episodes)
            ]
            modes = [m for e in eps for m in e.modes]
            print(
                f"{name:>10} {episodes:9d} {sum(e.steps for e in eps):6d} "
                f"{100 * np.mean(modes):7.2f} "
                f"{np.mean([x for e in eps for x in e.alphas]):7.3f} "
                f"{np.mean([x for e in eps for x in e.uncertainties]):7.3f} "
                f"{np.mean([e.ret for e in eps]):8.1f} "
                f"{np.median([x for e in eps for x in e.round_trip_us]):11.1f}"
            )


if __name__ == "__main__":
    main()
