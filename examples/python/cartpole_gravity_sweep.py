"""gymnasium CartPole-v1 through the rsca daemon: the paper's gravity sweep (9.8 → 15 → 9.8
m/s²) for β = 0 and β = 0.9, written by rsca-lab's results code (summary.json, levels.csv and
the hysteresis loop PNG), and the hysteresis figures printed side by side.

    python examples/python/cartpole_gravity_sweep.py            # 27 levels, 3 episodes each
    python examples/python/cartpole_gravity_sweep.py --quick    # 3 levels, 1 episode: seconds

The L-layer is a hand-made linear controller (push toward where the pole falls); each session
warms up on its own transitions at g = 9.8 before the sweep (the daemon's pre-training).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import rsca
import rsca.gymnasium as rg
from rsca import _rsca

W = np.array([[0.0, -0.1, -1.0, -0.5], [0.0, 0.1, 1.0, 0.5]], np.float32)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 levels, 1 episode per level")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--out", default="results/python-cartpole-sweep")
    a = ap.parse_args()
    if a.quick:
        levels, episodes, warmup, cap = [9.8, 12.4, 15.0], 1, 300, 200
    else:
        levels, episodes, warmup, cap = (
            list(np.round(np.arange(9.8, 15.01, 0.2), 1)),
            3,
            1000,
            None,
        )
    env = gym.make("CartPole-v1")
    instance = _rsca.random_instance("sweep")
    rows = []
    with rsca.Daemon(instance):
        for beta in (0.0, 0.9):
            out = Path(a.out) / f"beta{beta}"
            res = rg.sweep(
                env,
                levels,
                seeds=list(range(a.seeds)),
                episodes_per_level=episodes,
                max_episode_steps=cap,
                failure_threshold=195.0 if cap is None else None,
                out=out,
                instance=instance,
                gate={"beta": beta, "tau": 0.5, "k": 10.0},
                l_layer=(W, np.zeros(2)),
                warmup_steps=warmup,
            )
            s = res.summary
            rows.append((beta, s, out))
    print(
        f"{'beta':>5} {'hyst. area':>11} {'act. load':>10} {'act. unload':>12} "
        f"{'chatter/ep':>11} {'return':>8}  loop"
    )
    for beta, s, out in rows:
        print(
            f"{beta:5.1f} {s['hysteresis_area']['mean']:11.4f} "
            f"{s['activation_rate_load']['mean']:10.4f} "
            f"{s['activation_rate_unload']['mean']:12.4f} "
            f"{s['chatter_per_episode']['mean']:11.2f} {s['mean_return']['mean']:8.1f}  "
            f"{out / 'hysteresis_loop.png'}"
        )


if __name__ == "__main__":
    main()
