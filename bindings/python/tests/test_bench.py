"""``python -m rsca.bench`` and its stall canary."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

import rsca
from rsca import _rsca


def test_the_canary_shares_pythons_clock_and_wakes_every_millisecond() -> None:
    c = _rsca._StallCanary()
    assert abs(_rsca._StallCanary.now_ns() - time.perf_counter_ns()) < 5_000_000
    with pytest.raises(rsca.RscaError, match="stop"):
        c.attribute([])
    t = time.perf_counter_ns()
    time.sleep(0.1)
    seen = c.stop()
    assert 20 <= seen["wakes"] <= 110, seen
    assert 0.0 <= seen["cpu_share"] < 0.05, seen
    assert seen["max_oversleep_us"] >= 0
    # Every window is sorted once; with no stall in it, a window is rsca's.
    host, own = c.attribute([(t, t + 1000), (t + 2000, t + 3000)])
    assert host + own == 2
    if seen["stalls_5ms"] == 0:
        assert (host, own) == (0, 2)


def test_bench_json_sorts_slow_round_trips() -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "rsca.bench",
            "-n",
            "2000",
            "--waits",
            "spin,hybrid",
            "--runs",
            "3",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    v = json.loads(out)
    assert v["canary"]["wakes"] > 100, v["canary"]
    for wait in ["spin", "hybrid"]:
        r = v[wait]
        assert r["n"] == 2000
        assert r["host_misses"] >= 0 and r["rsca_misses"] >= 0
        # A lapse is counted once over all runs' round trips.
        assert r["host_misses"] + r["rsca_misses"] <= 3 * r["n"]
        if r["max_us"] <= 1000:
            assert r["host_misses"] + r["rsca_misses"] == 0, r
        # Each ratio is taken within its run; the figure is their median.
        ratios = sorted(run["p50_us"] / run["raw_python_p50_us"] for run in r["runs"])
        assert len(ratios) == 3
        assert r["ratio_to_raw_python"] == pytest.approx(ratios[1])
        assert (r["ratio_to_raw_python_min"], r["ratio_to_raw_python_max"]) == pytest.approx(
            (ratios[0], ratios[2])
        )
