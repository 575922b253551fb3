"""A wall-clock paced 100 Hz control loop: gymnasium CartPole-v1 at g = 15 m/s² with the RSCA
gate (β 0.9, τ 0.5), the daemon deciding every tick. Prints tick lateness and act latency
percentiles, ticks late by more than 2 ms, Slow-Mode share and deadline misses.

    python examples/python/control_100hz.py                # 60 s
    python examples/python/control_100hz.py --seconds 5    # a short run

Pacing: sleep to 1 ms before the tick, then spin to it (``time.sleep`` alone is late by
0.1–0.5 ms here); a tick's lateness is how late the loop started it. The session first warms up
at g = 9.8 (as fast as it can), then the loop runs at g = 15 with a 5 ms deadline per decision
(half the period). Measure on an idle machine: a parallel build makes any 100 Hz loop late.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import rsca
import rsca.gymnasium as rg
from rsca import _rsca, shift

W = np.array([[0.0, -0.1, -1.0, -0.5], [0.0, 0.1, 1.0, 0.5]], np.float32)


def pct(v: list[float], q: float) -> float:
    return float(np.percentile(v, q)) if v else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--g", type=float, default=15.0)
    ap.add_argument("--instance", default=None, help="attach to this rsca serve instead")
    a = ap.parse_args()
    period = 1.0 / a.rate
    env = gym.make("CartPole-v1")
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
        rg.warm_up(env, client, 1000, difficulty=9.8)
        shift.set_cartpole_gravity(env, a.g)
        late_ms: list[float] = []
        act_us: list[float] = []
        slow = misses = episodes = 0
        obs, _ = env.reset(seed=1)
        action = client.reset(obs)
        n = int(a.seconds * a.rate)
        start = time.perf_counter() + 0.05
        for tick in range(n):
            due = start + tick * period
            now = time.perf_counter()
            if due - now > 0.001:
                time.sleep(due - now - 0.001)
            while time.perf_counter() < due:
                pass
            late_ms.append((time.perf_counter() - due) * 1e3)
            t0 = time.perf_counter()
            obs, r, term, trunc, _ = env.step(action)
            action = client.step(obs, r, term, trunc, difficulty=a.g)
            if action is None:
                episodes += 1
                obs, _ = env.reset()
                action = client.reset(obs)
            act_us.append((time.perf_counter() - t0) * 1e6)
            last = client.last
            slow += last.mode == "slow"
            misses += last.deadline_missed
    print(f"{n} ticks at {a.rate:g} Hz over {a.seconds:g} s, g = {a.g}, {episodes} episodes ended")
    print(
        f"tick lateness ms: p50 {pct(late_ms, 50):.3f}  p99 {pct(late_ms, 99):.3f}  "
        f"max {max(late_ms):.3f}  late > 2 ms: {sum(x > 2.0 for x in late_ms)}"
    )
    print(
        f"act latency µs (env.step + client.step): p50 {pct(act_us, 50):.1f}  "
        f"p99 {pct(act_us, 99):.1f}  max {max(act_us):.1f}"
    )
    print(f"slow mode {100 * slow / n:.1f} % of ticks, deadline misses {misses}")


if __name__ == "__main__":
    main()
