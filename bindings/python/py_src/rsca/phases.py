"""``rsca.phases``: the gate's decisions and the returns counted per phase of a shift
experiment, beside a control's.

A shift experiment runs in three phases: ``"nominal"``, ``"shifted"`` (the physics changed, a
step held through the middle) and ``"back"`` (nominal again). :class:`PhaseTally` counts, per
phase, the decisions after the session's warm-up, their Slow-Mode share and mean α, and the
return per episode that ended in the phase, as ``rsca demo`` does per client, and gives them
as a table or as the ``phases`` object of ``rsca demo --json``::

    tally = rsca.phases.PhaseTally()
    for tick in range(n):
        phase = rsca.phases.phase_at(tick, n)          # thirds: nominal, shifted, back
        ...                                            # set the knob at the boundaries
        action = client.step(obs, reward, terminated, truncated)
        tally.record(phase, client.last)
    print(tally.table())
    print(tally.to_json(shift={"knob": "gravity", "multiplier": 1.5306}))

The control is the same L-layer alone (no daemon, no planner: ``rsca demo``'s
``always_fast`` clients) on the same reset seeds and shift schedule, its returns in a second
tally (:meth:`PhaseTally.add_return`; :func:`alone_episode` plays one such episode);
``table(control=…)`` puts its mean return per episode beside rsca's, with their ratio, and
``control.returns()`` is the ``control`` object of ``rsca demo --json``
(``control.<phase>.return``)::

    control = rsca.phases.PhaseTally()
    for phase in rsca.phases.PHASES:
        ...                                            # the phase's physics, rsca's episodes
        for k in range(episodes):
            control.add_return(phase, rsca.phases.alone_episode(env, policy, seed=k))
    print(tally.table(control=control))
    print(tally.to_json(control=control.returns()))

An episode's return counts in the phase in which it ends; an episode still running when the
run ends is not counted, and a phase in which no episode ended has no mean return (``None``,
``—`` in the table), never a figure made of unfinished episodes.

A decision counts once the session no longer warms up: while it collects its warm-up
transitions, waits for its fit and, under nominal calibration, runs its calibration window,
the daemon flags every reply ``warming_up`` (the L-layer acts, the gate is not consulted), and
such decisions are counted apart (:attr:`PhaseTally.warmup`), as in ``rsca demo``. (U is not
the sign: it is already > 0 in the calibration window.)
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ._rsca import Reply
    from .gymnasium import Episode

__all__ = ["PHASES", "PhaseCounts", "PhaseTally", "alone_episode", "phase_at"]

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


def alone_episode(
    env: Any,
    policy: Callable[[Any], Any],
    *,
    seed: int | None = None,
    max_steps: int | None = None,
) -> float:
    """Plays one episode of ``env`` with ``policy(obs)`` alone (no daemon: the control) and
    returns its return: ``env.reset(seed=seed)``, then steps until the episode terminates, is
    truncated, or has ``max_steps`` steps, as :func:`rsca.gymnasium.run_episode` plays it with
    a client."""
    obs, _ = env.reset(seed=seed)
    ret, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        ret += float(reward)
        steps += 1
        if terminated or truncated or (max_steps is not None and steps >= max_steps):
            return ret


@dataclass
class PhaseCounts:
    """One phase's decisions after the warm-up and the episodes that ended in it."""

    steps: int = 0
    slow: int = 0
    """Slow-Mode decisions among them"""
    alpha_sum: float = 0.0
    episodes: int = 0
    """episodes that ended in the phase"""
    returns: float = 0.0
    """their returns, summed"""

    @property
    def slow_share(self) -> float | None:
        """Fraction of the decisions in Slow Mode (None without decisions)."""
        return self.slow / self.steps if self.steps else None

    @property
    def mean_alpha(self) -> float | None:
        """Mean α of the decisions (None without decisions)."""
        return self.alpha_sum / self.steps if self.steps else None

    @property
    def mean_return(self) -> float | None:
        """Mean return per episode that ended in the phase (None without one)."""
        return self.returns / self.episodes if self.episodes else None

    def as_dict(self) -> dict[str, float | int | None]:
        """``{"slow_share", "mean_alpha", "steps", "return", "episodes"}``, as in
        ``rsca demo --json`` (``return``: :attr:`mean_return`)."""
        return {
            "slow_share": self.slow_share,
            "mean_alpha": self.mean_alpha,
            "steps": self.steps,
            "return": self.mean_return,
            "episodes": self.episodes,
        }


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

    def add_return(self, phase: str, ret: float) -> None:
        """Counts one episode that ended in ``phase`` with return ``ret``."""
        ret = float(ret)
        if not math.isfinite(ret):
            raise ValueError(f"an episode's return must be finite, got {ret}")
        c = self._phase(phase)
        c.episodes += 1
        c.returns += ret

    def record(self, phase: str, reply: Reply | None) -> None:
        """Counts ``client.last`` in ``phase``; nothing for ``None`` or a DONE reply."""
        if reply is None or reply.done:
            return
        self.add(phase, reply.mode == "slow", reply.alpha, reply.warming_up)

    def record_episode(self, phase: str, episode: Episode) -> None:
        """Counts every decision of an :class:`rsca.gymnasium.Episode` in ``phase`` (an
        episode built by hand without ``warming_up`` counts as past the warm-up) and the
        episode's return (:meth:`add_return`: it ended in ``phase``)."""
        warm = episode.warming_up or [False] * len(episode.modes)
        if not len(warm) == len(episode.modes) == len(episode.alphas):
            raise ValueError(
                f"the episode has {len(episode.modes)} modes, {len(episode.alphas)} alphas and "
                f"{len(warm)} warming_up flags: one of each per decision"
            )
        for m, a, w in zip(episode.modes, episode.alphas, warm):
            self.add(phase, bool(m), a, bool(w))
        self.add_return(phase, episode.ret)

    def __getitem__(self, phase: str) -> PhaseCounts:
        return self._phase(phase)

    def summary(self) -> dict[str, dict[str, float | int | None]]:
        """The ``phases`` object of ``rsca demo --json``: ``{"nominal": {"slow_share",
        "mean_alpha", "steps", "return", "episodes"}, "shifted": …, "back": …}``."""
        return {p: c.as_dict() for p, c in self._counts.items()}

    def returns(self) -> dict[str, dict[str, float | int | None]]:
        """Only the returns: ``{"nominal": {"return", "episodes"}, "shifted": …, "back": …}``
        (``return`` None without an episode), the ``control`` object of ``rsca demo --json``."""
        return {
            p: {"return": c.mean_return, "episodes": c.episodes} for p, c in self._counts.items()
        }

    def to_json(self, **fields: Any) -> str:
        """One JSON object: ``fields`` (e.g. ``shift=…``) and ``"phases"``: :meth:`summary`."""
        return json.dumps({**fields, "phases": self.summary()})

    def table(
        self,
        labels: Mapping[str, str] | None = None,
        extra: Mapping[str, Mapping[str, float | int | str]] | None = None,
        control: PhaseTally | None = None,
    ) -> str:
        """A table, one row per phase: an optional ``labels[phase]`` column (what the phase
        was, e.g. ``"g 15"``), steps, Slow-Mode share in %, mean α (``-`` without decisions),
        then one column per ``extra`` entry (column name → phase → value; floats to 3
        decimals below 10, else 1).

        With ``control`` (the same L-layer alone, see the module docstring), three columns
        more: ``return`` (this tally's mean return per episode that ended in the phase),
        ``alone`` (the control's) and ``ratio`` (return / alone), each ``—`` where a side
        ended no episode in the phase (the ratio also where the control's mean is not
        positive), and two closing lines that say so."""
        extra = dict(extra or {})
        if control is not None:

            def ratio(x: float | None, y: float | None) -> float | str:
                return x / y if x is not None and y is not None and y > 0 else "—"

            ours = {p: self._counts[p].mean_return for p in PHASES}
            theirs = {p: control[p].mean_return for p in PHASES}
            extra["return"] = {p: "—" if x is None else x for p, x in ours.items()}
            extra["alone"] = {p: "—" if x is None else x for p, x in theirs.items()}
            extra["ratio"] = {p: ratio(ours[p], theirs[p]) for p in PHASES}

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
        if control is not None:
            rows.append(
                "return, alone: mean return per episode that ended in the phase, rsca's and the "
                "same L-layer's alone (no daemon)\nratio: return / alone; — where no episode ended"
            )
        return "\n".join(rows)
