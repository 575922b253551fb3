"""A stable-baselines3 policy as the client-supplied L-layer: PPO trained briefly on
gymnasium CartPole-v1 acts in Fast Mode, the daemon's planner takes over when the ensemble is
unsure (gravity 9.8 → 15). Prints the Slow-Mode share and return per phase.

Optional dependency, not installed by the tests: ``pip install stable-baselines3``.

    python examples/python/sb3_l_layer.py [--timesteps 20000]
"""

from __future__ import annotations

import argparse
import sys

import gymnasium as gym
import numpy as np

import rsca
import rsca.gymnasium as rg
from rsca import _rsca, shift


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--timesteps", type=int, default=20_000)
    ap.add_argument("--episodes", type=int, default=5)
    a = ap.parse_args()
    try:
        from stable_baselines3 import PPO
    except ImportError:
        print(
            "this example needs stable-baselines3: pip install stable-baselines3",
            file=sys.stderr,
        )
        return 1
    env = gym.make("CartPole-v1")
    model = PPO("MlpPolicy", env, seed=0, verbose=0).learn(total_timesteps=a.timesteps)

    def policy(obs: np.ndarray) -> int:
        return int(model.predict(obs, deterministic=True)[0])

    instance = _rsca.random_instance("sb3")
    with (
        rsca.Daemon(instance),
        rsca.Client.for_env(env, instance=instance, l_layer=policy, warmup_steps=1000) as c,
    ):
        rg.warm_up(env, c, 1000, difficulty=9.8)
        for g in (9.8, 15.0):
            shift.set_cartpole_gravity(env, g)
            eps = [rg.run_episode(env, c, seed=100 + k, difficulty=g) for k in range(a.episodes)]
            print(
                f"g = {g:4.1f}: slow {100 * np.mean([m for e in eps for m in e.modes]):.1f} %,"
                f" return {np.mean([e.ret for e in eps]):.1f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
