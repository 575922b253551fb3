"""``python -m rsca.bench``: the Python client's round trip through the daemon beside the raw
shared-memory floor, measured in the same run.

For each wait strategy (spin, block, hybrid) a daemon is hosted in this process with the same
session wait, one client (17 float32 up, Box(6) down, always-fast gate, a linear L-layer kept
in its warm-up so only the L-layer runs) times ``Client.step`` with ``time.perf_counter_ns``;
beside it, the same sizes over bare iceoryx2 publish-subscribe + events: Python → Rust (one
Rust call per round trip from this Python loop, a pong thread in Rust) and Rust ↔ Rust (both
loops in Rust). ``--json`` prints one object.

``--runs N`` (default 5) interleaves the raw Python→Rust floor and the client, raw then client,
N times per strategy; each ratio is taken within its run and the figure is their median, with
the spread (``ratio_to_raw_python_min``/``_max``) and every run (``runs``), so that a shared
host's drift moves both sides of a ratio alike.

A stall canary (a Rust thread waking every millisecond, ``_rsca._StallCanary``) runs
throughout. Each client round trip slower than 1 ms is a lapse; it is the host's when the canary
overslept by 5 ms or more within 5 ms of it, else rsca's (``host_misses``, ``rsca_misses``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

from . import _rsca
from ._client import Client
from ._daemon import Daemon

OBS, ACT = 17, 6
WARMUP = 2000
SLOW_NS = 1_000_000  # a client round trip slower than this is a lapse


def _quantiles(ns: list[int]) -> dict[str, float]:
    us = np.asarray(ns, dtype=np.float64) / 1e3
    return {
        "n": int(us.size),
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "p999_us": float(np.percentile(us, 99.9)),
        "max_us": float(us.max()),
    }


def client_round_trips(n: int, wait: str) -> tuple[dict[str, float], list[tuple[int, int]]]:
    """``Client.step`` round trips through a hosted daemon (session wait = ``wait``), and the
    ``(start_ns, end_ns)`` of those slower than ``SLOW_NS``."""
    inst = _rsca.random_instance("pb")
    with Daemon(inst, telemetry=False, session_wait=wait):
        weights = np.zeros((ACT, OBS), np.float32)
        with Client(
            OBS,
            ([-1.0] * ACT, [1.0] * ACT),
            gate="always_fast",
            l_layer=(weights, np.zeros(ACT)),
            warmup_steps=1_000_000,
            instance=inst,
            wait=wait,
        ) as c:
            obs = np.full(OBS, 0.25, np.float32)
            c.reset(obs)
            step = c.step
            clock = time.perf_counter_ns
            ns = []
            lapses = []
            for i in range(WARMUP + n):
                obs[0] = i
                t = clock()
                step(obs, 1.0)
                dt = clock() - t
                if i >= WARMUP:
                    ns.append(dt)
                    if dt > SLOW_NS:
                        lapses.append((t, t + dt))
    return _quantiles(ns), lapses


def raw_python(n: int, wait: str) -> dict[str, float]:
    """Bare iceoryx2 round trips driven one per call from this Python loop."""
    p = _rsca._RawPing(_rsca.random_instance("pr"), wait)
    try:
        rt = p.round_trip
        clock = time.perf_counter_ns
        ns = []
        for i in range(WARMUP + n):
            t = clock()
            rt()
            dt = clock() - t
            if i >= WARMUP:
                ns.append(dt)
    finally:
        p.close()
    return _quantiles(ns)


def raw_rust(n: int, wait: str) -> dict[str, Any]:
    """Bare iceoryx2 round trips, both loops in Rust."""
    return dict(_rsca.raw_ping_pong(_rsca.random_instance("rr"), n, wait))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rsca.bench", description=__doc__.split("\n")[0])
    ap.add_argument("-n", type=int, default=20_000, help="round trips per measurement")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--waits", default="spin,block,hybrid", help="comma-separated strategies")
    ap.add_argument("--runs", type=int, default=5, help="interleaved raw/client pairs per wait")
    a = ap.parse_args(argv)
    if not 1 <= a.runs <= 100:
        ap.error(f"--runs must be in 1..=100, got {a.runs}")
    result: dict[str, Any] = {}
    lapses: dict[str, list[tuple[int, int]]] = {}
    canary = _rsca._StallCanary()
    for wait in a.waits.split(","):
        runs = []
        all_ns: list[tuple[dict[str, float], list[tuple[int, int]]]] = []
        lapses[wait] = []
        for _ in range(a.runs):
            raw_py = raw_python(a.n, wait)
            client, slow = client_round_trips(a.n, wait)
            lapses[wait] += slow
            all_ns.append((client, slow))
            runs.append(
                {
                    "p50_us": client["p50_us"],
                    "raw_python_p50_us": raw_py["p50_us"],
                    "raw_python_p99_us": raw_py["p99_us"],
                    "ratio_to_raw_python": client["p50_us"] / raw_py["p50_us"],
                }
            )
        raw_rs = raw_rust(a.n, wait)
        ratios = [r["ratio_to_raw_python"] for r in runs]

        def med(k: str, runs: list[dict[str, float]] = runs) -> float:
            return float(np.median([r[k] for r in runs]))

        result[wait] = {
            "n": a.n,
            "p50_us": med("p50_us"),
            "p99_us": float(np.median([c["p99_us"] for c, _ in all_ns])),
            "p999_us": float(np.median([c["p999_us"] for c, _ in all_ns])),
            "max_us": max(c["max_us"] for c, _ in all_ns),
            "raw_python_p50_us": med("raw_python_p50_us"),
            "raw_python_p99_us": med("raw_python_p99_us"),
            "raw_rust_p50_us": raw_rs["p50_us"],
            "raw_rust_p99_us": raw_rs["p99_us"],
            "ratio_to_raw_python": float(np.median(ratios)),
            "ratio_to_raw_python_min": min(ratios),
            "ratio_to_raw_python_max": max(ratios),
            "runs": runs,
        }
    seen = canary.stop()
    for wait, slow in lapses.items():
        host, rsca = canary.attribute(slow)
        result[wait].update(host_misses=host, rsca_misses=rsca)
    if a.json:
        print(json.dumps({**result, "canary": seen}))
        return 0
    print(
        f"{'wait':7} {'p50 µs':>8} {'p99 µs':>8} {'p99.9 µs':>9} {'raw py p50':>11} "
        f"{'raw py p99':>11} {'raw rs p50':>11} {'ratio':>6} {'spread':>11}"
    )
    for wait, r in result.items():
        print(
            f"{wait:7} {r['p50_us']:8.2f} {r['p99_us']:8.2f} {r['p999_us']:9.2f} "
            f"{r['raw_python_p50_us']:11.2f} {r['raw_python_p99_us']:11.2f} "
            f"{r['raw_rust_p50_us']:11.2f} {r['ratio_to_raw_python']:6.2f} "
            f"{r['ratio_to_raw_python_min']:5.2f}–{r['ratio_to_raw_python_max']:.2f}"
        )
    for wait, r in result.items():
        print(
            f"{wait:7} round trips over 1 ms: {r['rsca_misses']} rsca's, "
            f"{r['host_misses']} the host's"
        )
    print(
        f"(stall canary: {seen['stalls_5ms']} oversleeps >= 5 ms, "
        f"max {seen['max_oversleep_us']} µs, {100 * seen['cpu_share']:.2f} % of a core)"
    )
    print(
        "(Client.step through a hosted daemon, always-fast gate; raw: bare iceoryx2, same "
        "sizes, 17 floats up, 6 down; ratio: client p50 / raw Python→Rust p50, the median of "
        f"{a.runs} interleaved runs, with its spread)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
