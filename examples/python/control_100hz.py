"""A wall-clock paced 100 Hz control loop: gymnasium CartPole-v1 with the RSCA gate (β 0.9,
τ 0.5, the rest the project default: ``rsca.default_gate()``), the daemon deciding every tick,
gravity 9.8 → 98 → 9.8 m/s² (a step held through the middle third of the run; ×10, as in
``rsca demo``: a change that hurts a balancing policy, where the paper's 9.8 → 15 changes the
transition by less than the model's own error). Prints tick lateness and act latency
percentiles, ticks late by more than 2 ms, deadline misses (each sorted by a stall canary into
the host's and the rest), and per phase (nominal, shifted, back) the Slow-Mode share, mean α,
steps and the mean return per episode beside the control's (the same L-layer alone) and their
ratio; ``--json`` prints all of it as one JSON object (the ``phases`` of ``rsca demo --json``,
each with its ``return``, and ``control.<phase>.return``).

    python examples/python/control_100hz.py                # 60 s
    python examples/python/control_100hz.py --seconds 5    # a short run
    python examples/python/control_100hz.py --json         # one JSON object on stdout

Pacing: sleep to 1 ms before the tick, then spin to it (``time.sleep`` alone is late by
0.1–0.5 ms here); a tick's lateness is how late the loop started it. The session first warms up
at g = 9.8 (as fast as it can), then the paced loop runs its three phases with a 5 ms deadline
per decision (half the period). Measure on an idle machine: a parallel build makes any 100 Hz
loop late.

The control: the same linear L-layer alone (``argmax(W·obs)``, what the daemon computes as its
L-layer, here in numpy: no daemon, no planner) on a second CartPole-v1 stepped in lockstep, in
the same tick, after rsca's act has been timed; the same reset seed (then the same reset
sequence), the same gravity at the same ticks. Its step (printed) costs tens to a few hundred
µs of the 10 ms period, after rsca's act and before the sleep to the next tick: it takes
nothing from the pacing, and it stays out of the act latency. An episode's return counts in
the phase in which the episode ends (an episode begun before a phase boundary counts in the
later one); an episode still running when the run ends is not counted, and a phase in which a
side ended no episode prints ``—`` (JSON null). CartPole's episodes last up to 500 ticks
(5 s), so in a short run the nominal phase usually ends none. Measured here (the default 60 s,
another build sharing the 2 cores): return per episode rsca vs alone, nominal 500 vs 500,
shifted (g 98) 194.9 vs 119.7 (1.63×), back 500 vs 417.8; the control's step p50 122 µs.
"""

from __future__ import annotations

import argparse
import sys
import time

import gymnasium as gym
import numpy as np

import rsca
import rsca.gymnasium as rg
from rsca import _rsca, shift
from rsca.phases import PHASES, PhaseTally, phase_at

W = np.array([[0.0, -0.1, -1.0, -0.5], [0.0, 0.1, 1.0, 0.5]], np.float32)


def pct(v: list[float], q: float) -> float:
    return float(np.percentile(v, q)) if v else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--g", type=float, default=98.0, help="gravity of the shifted phase")
    ap.add_argument("--instance", default=None, help="attach to this rsca serve instead")
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    a = ap.parse_args()
    out = sys.stderr if a.json else sys.stdout
    g0 = 9.8
    period = 1.0 / a.rate
    env = gym.make("CartPole-v1")
    env_alone = gym.make("CartPole-v1")  # the control's
    instance = a.instance or _rsca.random_instance("hz")
    daemon = rsca.Daemon.attach(instance) if a.instance else rsca.Daemon(instance)
    with (
        daemon,
        rsca.Client.for_env(
            env,
            instance=instance,
            l_layer=(W, np.zeros(2)),
            warmup_steps=1000,
            deadline_us=int(period * 1e6 / 2),
            gate={"beta": 0.9, "tau": 0.5},
        ) as client,
    ):
        rg.warm_up(env, client, 1000, difficulty=g0)
        # The stall canary (a Rust thread waking every ms) tells the host's stalls from ours.
        canary = rsca._rsca._StallCanary()
        lapses: list[tuple[int, int]] = []
        late_ms: list[float] = []
        act_us: list[float] = []
        control_us: list[float] = []
        tally = PhaseTally()
        control = PhaseTally()  # the L-layer alone: only its returns
        misses = episodes = 0
        obs, _ = env.reset(seed=1)
        action = client.reset(obs)
        obs_alone, _ = env_alone.reset(seed=1)
        ret = ret_alone = 0.0  # the running episodes' returns
        n = int(a.seconds * a.rate)
        start = time.perf_counter() + 0.05
        g = g0
        for tick in range(n):
            # Ticks are paced, so thirds of the ticks are thirds of the wall-clock time.
            phase = phase_at(tick, n)
            want = a.g if phase == "shifted" else g0
            if want != g:
                g = want
                shift.set_cartpole_gravity(env, g)
                shift.set_cartpole_gravity(env_alone, g)
            due = start + tick * period
            now = time.perf_counter()
            if due - now > 0.001:
                time.sleep(due - now - 0.001)
            while time.perf_counter() < due:
                pass
            late_ms.append((time.perf_counter() - due) * 1e3)
            if late_ms[-1] > 2.0:
                lapses.append((int(due * 1e9), int(time.perf_counter() * 1e9)))
            t0 = time.perf_counter()
            obs, r, term, trunc, _ = env.step(action)
            action = client.step(obs, r, term, trunc, difficulty=g)
            ret += float(r)
            if action is None:  # the episode ended: its return counts in this phase
                tally.add_return(phase, ret)
                ret = 0.0
                episodes += 1
                obs, _ = env.reset()
                action = client.reset(obs)
            act_us.append((time.perf_counter() - t0) * 1e6)
            last = client.last
            tally.record(phase, last)
            misses += last.deadline_missed
            if last.deadline_missed:
                lapses.append((int(t0 * 1e9), int(time.perf_counter() * 1e9)))
            # The control's step, in the same tick.
            t1 = time.perf_counter()
            obs_alone, r, term, trunc, _ = env_alone.step(int(np.argmax(W @ obs_alone)))
            ret_alone += float(r)
            if term or trunc:
                control.add_return(phase, ret_alone)
                ret_alone = 0.0
                obs_alone, _ = env_alone.reset()
            control_us.append((time.perf_counter() - t1) * 1e6)
        seen = canary.stop()
        host, own = canary.attribute(lapses)
    late = sum(x > 2.0 for x in late_ms)
    control_episodes = sum(control[p].episodes for p in PHASES)
    print(
        f"{n} ticks at {a.rate:g} Hz over {a.seconds:g} s, g = {g0} → {a.g} → {g0}, "
        f"{episodes} episodes ended (the L-layer alone: {control_episodes})",
        file=out,
    )
    print(
        f"tick lateness ms: p50 {pct(late_ms, 50):.3f}  p99 {pct(late_ms, 99):.3f}  "
        f"max {max(late_ms):.3f}  late > 2 ms: {late}",
        file=out,
    )
    print(
        f"act latency µs (env.step + client.step): p50 {pct(act_us, 50):.1f}  "
        f"p99 {pct(act_us, 99):.1f}  max {max(act_us):.1f}",
        file=out,
    )
    print(
        f"the control's step (env.step + the L-layer in numpy): p50 {pct(control_us, 50):.1f}  "
        f"p99 {pct(control_us, 99):.1f} µs",
        file=out,
    )
    print(f"deadline misses {misses}", file=out)
    print(
        f"late ticks and misses: {own} not explained by a host stall, {host} in one "
        f"(stall canary: {seen['stalls_5ms']} oversleeps >= 5 ms, max "
        f"{seen['max_oversleep_us'] / 1e3:.1f} ms)",
        file=out,
    )
    g_of = {"nominal": f"g {g0:g}", "shifted": f"g {a.g:g}", "back": f"g {g0:g}"}
    print(tally.table(labels=g_of, control=control), file=out)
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
                ticks=n,
                rate=a.rate,
                seconds=a.seconds,
                episodes=episodes,
                tick_lateness_ms={"p50": pct(late_ms, 50), "p99": pct(late_ms, 99)},
                act_latency_us={"p50": pct(act_us, 50), "p99": pct(act_us, 99)},
                late_ticks=late,
                deadline_misses=misses,
                host_misses=host,
                rsca_misses=own,
                canary=seen,
                control={
                    **control.returns(),
                    "episodes": control_episodes,
                    "step_us": {"p50": pct(control_us, 50), "p99": pct(control_us, 99)},
                },
            )
        )


if __name__ == "__main__":
    main()
