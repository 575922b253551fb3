"""N simulator processes, each with its own gymnasium CartPole-v1 and gravity schedule, on one
daemon (hosted by this process); prints each client's results: steps, Slow-Mode share, mean
α, round-trip percentiles, mean return.

    python examples/python/multi_client.py                       # 4 clients, 10 s
    python examples/python/multi_client.py --clients 8 --seconds 3
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np

W = np.array([[0.0, -0.1, -1.0, -0.5], [0.0, 0.1, 1.0, 0.5]], np.float32)


def client(i: int, instance: str, seconds: float, g_max: float, q: mp.Queue) -> None:
    """One process: its own simulator and session; gravity 9.8 → g_max at half time."""
    import gymnasium as gym

    import rsca
    from rsca import shift

    env = gym.make("CartPole-v1")
    res = {"client": i, "steps": 0, "slow": 0, "alpha": 0.0, "rtt": [], "returns": []}
    with rsca.Client.for_env(
        env, instance=instance, seed=i, l_layer=(W, np.zeros(2)), warmup_steps=500
    ) as c:
        t_end = time.monotonic() + seconds
        shifted = False
        ep = 0
        while time.monotonic() < t_end:
            obs, _ = env.reset(seed=1000 * i + ep)
            ep += 1
            a, ret = c.reset(obs), 0.0
            while a is not None:
                if not shifted and time.monotonic() > t_end - seconds / 2:
                    shift.set_cartpole_gravity(env, g_max)
                    shifted = True
                obs, r, term, trunc, _ = env.step(a)
                ret += r
                a = c.step(obs, r, term, trunc)
                last = c.last
                if a is not None:
                    res["steps"] += 1
                    res["slow"] += last.mode == "slow"
                    res["alpha"] += last.alpha
                    res["rtt"].append(last.round_trip_us)
            res["returns"].append(ret)
    q.put(res)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args()
    import rsca
    from rsca import _rsca

    instance = _rsca.random_instance("multi")
    ctx = mp.get_context("spawn")
    q: mp.Queue = ctx.Queue()
    with rsca.Daemon(instance) as daemon:
        procs = [
            ctx.Process(target=client, args=(i, instance, a.seconds, 9.8 + 0.8 * i, q))
            for i in range(a.clients)
        ]
        for p in procs:
            p.start()
        results = sorted((q.get(timeout=a.seconds + 60) for _ in procs), key=lambda r: r["client"])
        for p in procs:
            p.join(timeout=30)
        report = daemon.stop()
    print(
        f"{'client':>6} {'g max':>6} {'steps':>7} {'slow %':>7} {'mean α':>7} "
        f"{'rtt p50 µs':>11} {'rtt p99 µs':>11} {'return':>7}"
    )
    for r in results:
        n = max(r["steps"], 1)
        print(
            f"{r['client']:6d} {9.8 + 0.8 * r['client']:6.1f} {r['steps']:7d} "
            f"{100 * r['slow'] / n:7.2f} {r['alpha'] / n:7.3f} "
            f"{np.percentile(r['rtt'], 50):11.1f} {np.percentile(r['rtt'], 99):11.1f} "
            f"{np.mean(r['returns']):7.1f}"
        )
    print(
        f"daemon: {report['accepted']} sessions, {report['decisions']} decisions, "
        f"{report['deadline_misses']} deadline misses"
    )


if __name__ == "__main__":
    main()
