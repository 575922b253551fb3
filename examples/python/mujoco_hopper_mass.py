"""MuJoCo Hopper-v5 through the rsca daemon: torso mass ×1 → ×3 → ×1 (nominal, shifted, back:
a step held through the middle phase) with continuous actions and the planner's ``hopper`` task
(Hopper-v5's own reward: forward velocity, healthy bonus, control cost; terminal when unhealthy;
Eq. 12 is ``hopper_paper``); prints, per phase, the
Slow-Mode share, mean α, steps, mean U and the mean return per episode beside the control's
(the same L-layer alone) and their ratio; ``--json`` prints one JSON object (the ``phases`` of
``rsca demo --json``, each with its ``return``, and ``control.<phase>.return``).

    python examples/python/mujoco_hopper_mass.py            # 10 episodes per phase
    python examples/python/mujoco_hopper_mass.py --quick    # 2 episodes per phase
    python examples/python/mujoco_hopper_mass.py --json     # one JSON object on stdout

The L-layer is a PD controller on the three joints (toward straight legs) plus seeded
exploration noise; the session warms up on 1000 of its transitions at the nominal mass. Gate:
β 0.5, τ 1.0, threshold selection (``--beta``, ``--tau``). (Hopper starts in the air: a mass
change shows once it lands.)

The control: after each phase's rsca episodes, the same PD controller alone (no daemon, no
planner; its own noise stream from the same seed) plays the phase again on the same env, the
same physics and the same reset seeds. Every episode ends inside its phase (it terminates or
is truncated at 1000 steps), so each phase's mean is over all of its episodes. The returns are
gymnasium's Hopper reward, summed, on both sides.

What it shows, measured here: this controller holds the hopper upright at ×3 too, in states
the ensemble knows, so U stays low and the gate stays in Fast Mode; ``--gravity 50`` shifts
gravity instead (9.81 → 50 m/s²), under which the legs buckle, U jumps and the planner acts
(bindings/python/tests/test_sims.py asserts that case). The control shows what the planner's
decisions cost here: in two default runs on a loaded machine, the planner acted on 0.5 % of
the decisions after the way back and rsca's return there was 0.91–0.92 of the controller
alone's; in one of the two, U rose at ×3 too (mean 13.7), the planner acted on 15 % of the
shifted decisions and the return fell to 434 against the controller alone's 996.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import rsca
import rsca.gymnasium as rg
from rsca import _rsca, shift
from rsca.phases import PHASES, PhaseTally, alone_episode


def pd_controller(seed: int) -> Callable[[np.ndarray], np.ndarray]:
    """The L-layer: PD toward straight legs on the three joints, plus seeded noise."""
    rng = np.random.default_rng(seed)

    def pd(obs: np.ndarray) -> np.ndarray:
        u = -2.0 * obs[2:5] - 0.2 * obs[8:11] + rng.normal(0.0, 0.1, 3)
        return np.clip(u, -1.0, 1.0).astype(np.float32)

    return pd


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--scale", type=float, default=3.0, help="torso mass factor of phase 2")
    ap.add_argument("--beta", type=float, default=0.5, help="gate memory β")
    ap.add_argument("--tau", type=float, default=1.0, help="gate threshold τ on U")
    ap.add_argument("--gravity", type=float, default=None, help="shift gravity instead")
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    a = ap.parse_args()
    out = sys.stderr if a.json else sys.stdout
    episodes = 2 if a.quick else a.episodes
    warmup = 400 if a.quick else 1000
    env = gym.make("Hopper-v5", terminate_when_unhealthy=a.gravity is None)
    pd, pd_alone = pd_controller(0), pd_controller(0)  # rsca's L-layer; the control's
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
        m0 = float(env.unwrapped.model.body_mass[1])
        print(
            f"task {json.loads(client.spec_json)['task']}, torso mass {m0:.3f} kg",
            file=out,
        )
        done = rg.warm_up(env, client, warmup, max_steps=300)
        print(f"warm-up: {done} transitions at the nominal mass, ensemble fitted", file=out)
        # Per phase: (label, torso mass factor, gravity); the shift is held through "shifted".
        if a.gravity is None:
            what = {"parameter": "torso mass", "multiplier": a.scale, "unit": "kg"}
            what.update(nominal=m0, shifted=m0 * a.scale)
            phases = {"nominal": ("×1", 1.0, 9.81), "shifted": (f"×{a.scale:g}", a.scale, 9.81)}
        else:
            what = {"parameter": "gravity", "multiplier": a.gravity / 9.81, "unit": "m/s²"}
            what.update(nominal=9.81, shifted=a.gravity)
            phases = {
                "nominal": ("g 9.81", 1.0, 9.81),
                "shifted": (f"g {a.gravity:g}", 1.0, a.gravity),
            }
        phases["back"] = phases["nominal"]
        tally = PhaseTally()
        control = PhaseTally()  # the same PD controller alone: only its returns
        details: dict[str, dict[str, float]] = {"mean_u": {}, "rtt_p50_us": {}}
        for phase in PHASES:
            _, scale, g = phases[phase]
            shift.set_mujoco_body_mass(env, "torso", scale=scale)
            shift.set_mujoco_gravity(env, g)
            eps = [
                rg.run_episode(env, client, seed=10_000 + k, max_steps=1000)
                for k in range(episodes)
            ]
            for e in eps:
                tally.record_episode(phase, e)  # its decisions and its return
            # The control: the policy alone on the same seeds and physics.
            for k in range(episodes):
                ret = alone_episode(env, pd_alone, seed=10_000 + k, max_steps=1000)
                control.add_return(phase, ret)
            details["mean_u"][phase] = float(np.mean([x for e in eps for x in e.uncertainties]))
            rtts = [x for e in eps for x in e.round_trip_us]
            details["rtt_p50_us"][phase] = float(np.median(rtts))
    columns: dict[str, dict[str, float | int | str]] = {
        "episodes": dict.fromkeys(PHASES, episodes),
        "mean U": details["mean_u"],
        "rtt p50 µs": details["rtt_p50_us"],
    }
    labels = {p: v[0] for p, v in phases.items()}
    print(tally.table(labels=labels, extra=columns, control=control), file=out)
    if a.json:
        print(
            tally.to_json(
                shift=what,
                episodes_per_phase=episodes,
                details=details,
                control=control.returns(),
            )
        )


if __name__ == "__main__":
    main()
