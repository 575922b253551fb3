"""``rsca.monitor``: the daemon's telemetry, one record per step per session.

    for rec in rsca.monitor.records("default", seconds=10):
        print(rec.session[:8], rec.step, rec.mode, rec.alpha, rec.surprise, rec.trigger)

A monitor that lags loses the oldest records (the daemon never waits for monitors).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import NamedTuple

from . import _rsca
from ._client import default_instance

__all__ = ["Monitor", "TelemetryRecord", "records"]


class TelemetryRecord(NamedTuple):
    """One decision of one session, as the daemon published it."""

    session: str
    """the session id (32 hex digits)"""
    step: int
    """the session's transition counter"""
    alpha: float
    """α_t after this step"""
    uncertainty: float
    """U(s_t), the ensemble's disagreement D_t"""
    mode: str
    """``"fast"`` or ``"slow"``"""
    latency_us: float
    """observation received → reply sent, inside the daemon"""
    difficulty: float
    """the client's difficulty tag (NaN if none)"""
    deadline_missed: bool
    surprise: float
    """S_t, the surprise of the transition that led here"""
    signal: float
    """x_t, the gate's input (the session's signal after calibration)"""
    trigger: str
    """which signal set x_t: ``"disagreement"``, ``"surprise"``, ``"entropy"`` or ``"none"``"""
    warming_up: bool
    """the session was still warming up (warm-up transitions, its fit, its calibration window):
    the L-layer acted and the gate was not consulted"""
    plan_iterations: int
    """CEM iterations this decision's plan ran (0 when the planner did not run); with
    ``deadline_missed``, the time budget cut the plan below the spec's ``iterations``"""


class Monitor:
    """A subscription to an instance's telemetry (works before the daemon starts)."""

    def __init__(self, instance: str | None = None) -> None:
        self._inner = _rsca._Monitor(instance or default_instance())

    def poll(self, max: int = 1024, timeout: float = 0.0) -> list[TelemetryRecord]:
        """Up to ``max`` pending records, waiting up to ``timeout`` s for the first."""
        out = self._inner.poll(max, timeout)
        return [
            TelemetryRecord(
                s, st, a, u, "slow" if slow else "fast", lat, d, miss, sp, x, trig, warm, it
            )
            for (s, st, a, u, slow, lat, d, miss, sp, x, trig, warm, it) in out
        ]

    def __iter__(self) -> Iterator[TelemetryRecord]:
        """Every record from now on (blocks between records; stop with ``break``)."""
        while True:
            yield from self.poll(timeout=0.5)


def records(
    instance: str | None = None,
    *,
    seconds: float | None = None,
    count: int | None = None,
) -> Iterator[TelemetryRecord]:
    """Iterates over the telemetry of ``instance`` for ``seconds`` and/or ``count`` records
    (forever when neither is given)."""
    mon = Monitor(instance)
    until = None if seconds is None else time.monotonic() + seconds
    n = 0
    while True:
        left = 0.5 if until is None else min(0.5, until - time.monotonic())
        if left <= 0:
            return
        for r in mon.poll(timeout=left):
            yield r
            n += 1
            if count is not None and n >= count:
                return
