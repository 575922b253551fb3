"""pybullet's cartpole.urdf through the rsca daemon, torque (force) control of the cart, with
a gravity shift 9.8 → 25 → 9.8 m/s² (nominal, shifted, back: a step held through the middle
phase); prints per phase the Slow-Mode share, mean α, steps, max U, episode length, the round
trip and the mean return per episode beside the control's (the same L-layer alone) and their
ratio; ``--json`` prints one JSON object (the ``phases`` of ``rsca demo --json``, each with its
``return``, and ``control.<phase>.return``).

    python examples/python/pybullet_cartpole.py            # 10 episodes per phase
    python examples/python/pybullet_cartpole.py --quick    # 2 episodes per phase
    python examples/python/pybullet_cartpole.py --json     # one JSON object on stdout
    python examples/python/pybullet_cartpole.py --episodes 20 --inline --quantile 0.99

``--quantile`` sets the gate's reference quantile (default: the project's); ``--inline``
trains inside the steps, so the run is a function of its seeds (how docs/deviations.md
compares quantiles on the daemon's path).

The L-layer is a linear balancing controller with seeded noise; it holds the pole at 9.8 m/s²
and loses it at 25, which takes the states where the session's ensemble has not been.

The control: after each phase's rsca episodes, the same controller alone (no daemon, no
planner; its own noise stream from the same seed) plays the phase again on the same env, the
same gravity and the same reset seeds. Every episode ends inside its phase (the pole falls, the
cart leaves the track, or 300 steps), so each phase's mean is over all of its episodes; the
reward is 1 per step, so a return is the episode's length. Measured here (10 episodes per
phase): rsca vs alone 298.8 vs 295.1 nominal, 268.3 vs 84.2 at g 25 (3.19×), 299.3 vs 296.7
back.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

import numpy as np

import rsca
import rsca.gymnasium as rg
from rsca import _rsca, shift
from rsca.bullet import CartPoleBullet
from rsca.phases import PHASES, PhaseTally, alone_episode


def balancer(seed: int) -> Callable[[np.ndarray], np.ndarray]:
    """The L-layer: a linear balancing controller (force on the cart), plus seeded noise."""
    k = np.array([0.5, 1.0, 15.0, 2.0])
    rng = np.random.default_rng(seed)

    def balance(obs: np.ndarray) -> np.ndarray:
        return np.array([k @ obs + rng.normal(0.0, 0.5)], np.float32)

    return balance


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--g", type=float, default=25.0, help="gravity of the shifted phase")
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    ap.add_argument("--quantile", type=float, default=None, help="the gate's reference q")
    ap.add_argument("--inline", action="store_true", help="train inside the steps")
    a = ap.parse_args()
    out = sys.stderr if a.json else sys.stdout
    episodes = 2 if a.quick else a.episodes
    env = CartPoleBullet()
    balance, balance_alone = balancer(0), balancer(0)  # rsca's L-layer; the control's
    g0 = 9.8
    gravity = {"nominal": g0, "shifted": a.g, "back": g0}
    tally = PhaseTally()
    control = PhaseTally()  # the same controller alone: only its returns
    extra: dict[str, dict[str, float | int | str]] = {
        "episodes": {},
        "mean len": {},
        "max U": {},
        "rtt p50 µs": {},
    }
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
                inline_training=a.inline,
                gate={"beta": 0.5, "tau": 0.3, "selection": "threshold"}
                | ({} if a.quantile is None else {"quantile": a.quantile}),
            ) as client,
        ):
            done = rg.warm_up(env, client, 1000, max_steps=300, difficulty=g0)
            print(f"warm-up: {done} transitions at g = {g0}, ensemble fitted", file=out)
            for phase in PHASES:
                g = gravity[phase]
                shift.set_pybullet_gravity(g, physics_client=env.physics_client)
                eps = [
                    rg.run_episode(env, client, seed=10_000 + j, max_steps=300, difficulty=g)
                    for j in range(episodes)
                ]
                for e in eps:
                    tally.record_episode(phase, e)  # its decisions and its return
                # The control: the policy alone on the same seeds and gravity.
                for j in range(episodes):
                    ret = alone_episode(env, balance_alone, seed=10_000 + j, max_steps=300)
                    control.add_return(phase, ret)
                extra["episodes"][phase] = episodes
                extra["mean len"][phase] = float(np.mean([e.steps for e in eps]))
                extra["max U"][phase] = max(x for e in eps for x in e.uncertainties)
                rtts = [x for e in eps for x in e.round_trip_us]
                extra["rtt p50 µs"][phase] = float(np.median(rtts))
    finally:
        env.close()
    labels = {p: f"g {g:g}" for p, g in gravity.items()}
    print(tally.table(labels=labels, extra=extra, control=control), file=out)
    if a.json:
        print(
            tally.to_json(
                shift={
                    "parameter": "gravity",
                    "multiplier": a.g / g0,
                    "nominal": g0,
                    "shifted": a.g,
                    "unit": "m/s²",
                },
                episodes_per_phase=episodes,
                details={
                    "mean_len": extra["mean len"],
                    "max_u": extra["max U"],
                    "rtt_p50_us": extra["rtt p50 µs"],
                },
                control=control.returns(),
            )
        )


if __name__ == "__main__":
    main()
