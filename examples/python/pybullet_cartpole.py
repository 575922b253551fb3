"""pybullet's cartpole.urdf through the rsca daemon, torque (force) control of the cart, with
a gravity shift 9.8 → 25 → 9.8 m/s²; prints per phase the Slow-Mode share, mean α and U,
episode length, and the round trip.

    python examples/python/pybullet_cartpole.py            # 10 episodes per phase
    python examples/python/pybullet_cartpole.py --quick    # 2 episodes per phase

The L-layer is a linear balancing controller with seeded noise; it holds the pole at 9.8 m/s²
and loses it at 25, which takes the states where the session's ensemble has not been.
"""

from __future__ import annotations

import argparse

import numpy as np

import rsca
import rsca.gymnasium as rg
from rsca import _rsca, shift
from rsca.bullet import CartPoleBullet


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--g", type=float, default=25.0, help="gravity of the shifted phase")
    a = ap.parse_args()
    episodes = 2 if a.quick else a.episodes
    env = CartPoleBullet()
    k = np.array([0.5, 1.0, 15.0, 2.0])
    rng = np.random.default_rng(0)

    def balance(obs: np.ndarray) -> np.ndarray:
        return np.array([k @ obs + rng.normal(0.0, 0.5)], np.float32)

    instance = _rsca.random_instance("pb")
    try:
        with (
            rsca.Daemon(instance),
            rsca.Client(
                env.observation_space,
                env.action_space,
                task="cartpole",
                l_layer=balance,
                warmup_steps=1000,
                instance=instance,
                timeout=60.0,
                gate={"beta": 0.5, "tau": 0.3, "selection": "threshold"},
            ) as client,
        ):
            done = rg.warm_up(env, client, 1000, max_steps=300, difficulty=9.8)
            print(f"warm-up: {done} transitions at g = 9.8, ensemble fitted")
            print(
                f"{'g':>6} {'episodes':>9} {'mean len':>9} {'slow %':>7} {'mean α':>7} "
                f"{'max U':>7} {'rtt p50 µs':>11}"
            )
            for g in (9.8, a.g, 9.8):
                shift.set_pybullet_gravity(g, physics_client=env.physics_client)
                eps = [
                    rg.run_episode(env, client, seed=10_000 + j, max_steps=300, difficulty=g)
                    for j in range(episodes)
                ]
                modes = [m for e in eps for m in e.modes]
                print(
                    f"{g:6.1f} {episodes:9d} {np.mean([e.steps for e in eps]):9.1f} "
                    f"{100 * np.mean(modes):7.2f} "
                    f"{np.mean([x for e in eps for x in e.alphas]):7.3f} "
                    f"{max(x for e in eps for x in e.uncertainties):7.3f} "
                    f"{np.median([x for e in eps for x in e.round_trip_us]):11.1f}"
                )
    finally:
        env.close()


if __name__ == "__main__":
    main()
