"""``rsca.phases``: the gate's decisions counted per phase of a shift experiment.

A shift experiment runs in three phases: ``"nominal"``, ``"shifted"`` (the physics changed, a
step held through the middle) and ``"back"`` (nominal again). :class:`PhaseTally` counts, per
phase, the decisions after the session's warm-up, their Slow-Mode share and mean α, as
``rsca demo`` does per client, and gives them as a table or as the ``phases`` object of
``rsca demo --json``::

    tally = rsca.phases.PhaseTally()
    for tick in range(n):
        phase = rsca.phases.phase_at(tick, n)          # thirds: nominal, shifted, back
        ...                                            # set the knob at the boundaries
        action = client.step(obs, reward, terminated, truncated)
        tally.record(phase, client.last)
    print(tally.table())
    print(tally.to_json(shift={"knob": "gravity", "multiplier": 1.5306}))

A decision counts once the session no longer warms up: while it collects its warm-up
transitions, waits for its fit and, under nominal calibration, runs its calibration window,
the daemon flags every reply ``warming_up`` (the L-layer acts, the gate is not consulted), and
such decisions are counted apart (:attr:`PhaseTally.warmup`), as in ``rsca demo``. (U is not
the sign: it is already > 0 in the calibration window.)
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ._rsca import Reply
    from .gymnasium import Episode

__all__ = ["PHASES", "PhaseCounts", "PhaseTally", "phase_at"]

PHASES: tuple[str, str, str] = ("nominal", "shifted", "back")
"""The phases in time order."""


def phase_at(elapsed: float, total: float) -> str:
    """The phase at ``elapsed`` into a run of ``total`` (seconds, ticks or episodes): the first
    third is ``"nominal"``, the second ``"shifted"``, the rest ``"back"``, as ``rsca demo``
    splits its wall-clock time."""
    if not (math.isfinite(total) and total > 0):
        raise ValueError(f"total must be finite and > 0, got {total}")
    third = total / 3.0
    if elapsed < third:
        return "nominal"
    if elapsed < 2.0 * third:
        return "shifted"
    return "back"


@dataclass
class PhaseCounts:
    """One phase's decisions after the warm-up."""

    steps: int = 0
    slow: int = 0
    """Slow-Mode decisions among them"""
    alpha_sum: float = 0.0

    @property
    def slow_share(self) -> float | None:
        """Fraction of the decisions in Slow Mode (None without decisions)."""
        return self.slow / self.steps if self.steps else None

    @property
    def mean_alpha(self) -> float | None:
        """Mean α of the decisions (None without decisions)."""
        return self.alpha_sum / self.steps if self.steps else None

    def as_dict(self) -> dict[str, float | int | None]:
        """``{"slow_share", "mean_alpha", "steps"}``, as in ``rsca demo --json``."""
        return {"slow_share": self.slow_share, "mean_alpha": self.mean_alpha, "steps": self.steps}


class PhaseTally:
    """Per-phase counts of a session's decisions (see the module docstring)."""

    def __init__(self) -> None:
        self._counts = {p: PhaseCounts() for p in PHASES}
        self.warmup = 0
        """decisions seen while the session warmed up (``warming_up``), in no phase"""

    def _phase(self, phase: str) -> PhaseCounts:
        if phase not in self._counts:
            raise ValueError(f"unknown phase {phase!r} (phases: {', '.join(PHASES)})")
        return self._counts[phase]

    def add(self, phase: str, slow: bool, alpha: float, warming_up: bool = False) -> None:
        """Counts one decision in ``phase`` (one made while the session was warming up in
        :attr:`warmup` instead)."""
        c = self._phase(phase)
        if warming_up:
            self.warmup += 1
            return
        c.steps += 1
        c.slow += int(bool(slow))
        c.alpha_sum += float(alpha)

    def record(self, phase: str, reply: Reply | None) -> None:
        """Counts ``client.last`` in ``phase``; nothing for ``None`` or a DONE reply."""
        if reply is None or reply.done:
            return
        self.add(phase, reply.mode == "slow", reply.alpha, reply.warming_up)

    def record_episode(self, phase: str, episode: Episode) -> None:
        """Counts every decision of an :class:`rsca.gymnasium.Episode` in ``phase`` (an
        episode built by hand without ``warming_up`` counts as past the warm-up)."""
        warm = episode.warming_up or [False] * len(episode.modes)
        if not len(warm) == len(episode.modes) == len(episode.alphas):
            raise ValueError(
                f"the episode has {len(episode.modes)} modes, {len(episode.alphas)} alphas and "
                f"{len(warm)} warming_up flags: one of each per decision"
            )
        for m, a, w in zip(episode.modes, episode.alphas, warm):
            self.add(phase, bool(m), a, bool(w))

    def __getitem__(self, phase: str) -> PhaseCounts:
        return self._phase(phase)

    def summary(self) -> dict[str, dict[str, float | int | None]]:
        """The ``phases`` object of ``rsca demo --json``:
        ``{"nominal": {"slow_share", "mean_alpha", "steps"}, "shifted": …, "back": …}``."""
        return {p: c.as_dict() for p, c in self._counts.items()}

    def to_json(self, **fields: Any) -> str:
        """One JSON object: ``fields`` (e.g. ``shift=…``) and ``"phases"``: :meth:`summary`."""
        return json.dumps({**fields, "phases": self.summary()})

    def table(
        self,
        labels: Mapping[str, str] | None = None,
        extra: Mapping[str, Mapping[str, float | int | str]] | None = None,
    ) -> str:
        """A table, one row per phase: an optional ``labels[phase]`` column (what the phase
        was, e.g. ``"g 15"``), steps, Slow-Mode share in %, mean α (``-`` without decisions),
        then one column per ``extra`` entry (column name → phase → value; floats to 3
        decimals below 10, else 1)."""
        extra = extra or {}

        def cell(x: float | int | str | None, width: int) -> str:
            if x is None:
                s = "-"
            elif isinstance(x, float):
                s = f"{x:.{3 if abs(x) < 10 else 1}f}"
            else:
                s = str(x)
            return f"{s:>{width}}"

        widths = {k: max(len(k), 8) for k in extra}
        label_w = max([len("shift")] + [len(v) for v in (labels or {}).values()])
        head = f"{'phase':<8}"
        if labels is not None:
            head += f" {'shift':<{label_w}}"
        head += f" {'steps':>7} {'slow %':>7} {'mean α':>7}"
        head += "".join(f" {k:>{w}}" for k, w in widths.items())
        rows = [head]
        for p, c in self._counts.items():
            row = f"{p:<8}"
            if labels is not None:
                row += f" {labels.get(p, ''):<{label_w}}"
            share = "-" if c.slow_share is None else f"{100.0 * c.slow_share:.2f}"
            row += f" {c.steps:>7} {share:>7} {cell(c.mean_alpha, 7)}"
            row += "".join(f" {cell(extra[k].get(p), w)}" for k, w in widths.items())
            rows.append(row)
        return "\n".join(rows)
