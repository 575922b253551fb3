"""``rsca.gymnasium``: run an episode, or the paper's forward–backward sweep, on any gymnasium
env through the rsca daemon.

:func:`run_episode` plays one episode with a :class:`rsca.Client` and records every decision
(mode, α, U, latency). :func:`sweep` runs the sweep protocol of ``rsca sweep`` (difficulty
rising level by level from nominal to max, then falling back; E episodes per level and phase)
for one or more seeds, each seed one session; the session's own warm-up at the nominal level
plays the part of pre-training. Its records go to rsca-lab's aggregation and result files —
``config.toml``, ``levels.csv``, ``summary.json``, ``timing.json`` and the PNG plots (the
hysteresis loop among them) — the same metrics code as ``rsca sweep``.

Differences from ``rsca sweep``, by construction: the L-layer is the client's (or a linear
one), not one distilled from CEM; there is no pre-training report; the activation is the share
of decisions the planner executed (the daemon reports the executed mode).
"""

from __future__ import annotations

import collections
import concurrent.futures
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import _rsca
from ._client import Client
from ._errors import SpecError, Timeout

__all__ = ["Episode", "SweepResult", "run_episode", "sweep", "warm_up"]


@dataclass
class Episode:
    """One episode's outcome and its per-decision records (``modes[i]`` is 1 for Slow Mode)."""

    ret: float = 0.0
    steps: int = 0
    terminated: bool = False
    truncated: bool = False
    modes: list[int] = field(default_factory=list)
    alphas: list[float] = field(default_factory=list)
    alpha_raws: list[float] = field(default_factory=list)
    uncertainties: list[float] = field(default_factory=list)
    surprises: list[float] = field(default_factory=list)
    """S_t per decision (``client.last.surprise``)"""
    signals: list[float] = field(default_factory=list)
    """the gate input x_t per decision (``client.last.signal``)"""
    triggers: list[str] = field(default_factory=list)
    """which signal set x_t per decision (``client.last.trigger``)"""
    warming_up: list[bool] = field(default_factory=list)
    """per decision: the session was still warming up (``client.last.warming_up``: its
    warm-up transitions, its fit, its calibration window), so the gate was not consulted"""
    round_trip_us: list[float] = field(default_factory=list)
    total_us: list[float] = field(default_factory=list)
    plan_us: list[float] = field(default_factory=list)
    deadline_misses: int = 0

    @property
    def slow_share(self) -> float:
        """Fraction of decisions in Slow Mode."""
        return sum(self.modes) / max(len(self.modes), 1)

    @property
    def switches(self) -> int:
        """Mode changes within the episode (chatter)."""
        return sum(1 for a, b in zip(self.modes, self.modes[1:]) if a != b)


def _record(ep: Episode, client: Client) -> None:
    last = client.last
    if last is None or last.done:
        return
    ep.modes.append(1 if last.mode == "slow" else 0)
    ep.alphas.append(last.alpha)
    ep.alpha_raws.append(last.alpha_raw)
    ep.uncertainties.append(last.uncertainty)
    ep.surprises.append(last.surprise)
    ep.signals.append(last.signal)
    ep.triggers.append(last.trigger)
    ep.warming_up.append(last.warming_up)
    ep.round_trip_us.append(last.round_trip_us)
    ep.total_us.append(last.total_us)
    if last.mode == "slow":
        ep.plan_us.append(last.plan_us)
    ep.deadline_misses += int(last.deadline_missed)


def run_episode(
    env: Any,
    client: Client,
    *,
    seed: int | None = None,
    max_steps: int | None = None,
    difficulty: float | None = None,
    policy: Callable[[Any], Any] | None = None,
    on_step: Callable[[int, Episode], None] | None = None,
) -> Episode:
    """Plays one episode of ``env`` with the actions ``client`` returns.

    ``seed`` goes to ``env.reset``; ``max_steps`` truncates the episode (sent to the daemon as
    a truncation); ``difficulty`` tags every transition; ``policy(obs)`` is your L-layer's
    action, sent with every observation (needed when the client's L-layer is ``"client"``
    and not a callable given to the client); ``on_step(t, episode)`` runs after each step
    (e.g. to shift the difficulty mid-episode).
    """
    obs, _ = env.reset(seed=seed)
    ep = Episode()
    action = client.reset(obs, None if policy is None else policy(obs))
    _record(ep, client)
    while True:
        obs, reward, terminated, truncated, _ = env.step(action)
        ep.ret += float(reward)
        ep.steps += 1
        if max_steps is not None and ep.steps >= max_steps:
            truncated = True
        final = bool(terminated or truncated)
        own = None if (policy is None or final) else policy(obs)
        action = client.step(obs, float(reward), bool(terminated), bool(truncated), own, difficulty)
        if final:
            ep.terminated, ep.truncated = bool(terminated), bool(truncated)
            return ep
        _record(ep, client)
        if on_step is not None:
            on_step(ep.steps, ep)


@dataclass
class SweepResult:
    """A finished sweep: the parsed ``summary.json``, the files written, the raw records."""

    summary: dict[str, Any]
    files: list[str]
    records: dict[str, Any]


def warm_up(
    env: Any,
    client: Client,
    steps: int,
    *,
    seed: int = 0,
    max_steps: int | None = None,
    difficulty: float | None = None,
    policy: Callable[[Any], Any] | None = None,
    calibration_policy: Callable[[Any], Any] | None = None,
    patience: float = 60.0,
) -> int:
    """Plays episodes until the session no longer warms up: it has ``steps`` transitions (its
    ``warmup_steps``), its ensemble's first fit is in (on the daemon's trainer thread unless
    ``inline_training``) and, under ``calibration="nominal"``, its calibration window
    (``calibration_steps`` more decisions, the L-layer acting while τ's reference is measured)
    is over: ``client.last.warming_up`` is False at the end of an episode. Gives up with
    :class:`rsca.Timeout` when the fit has not arrived ``patience`` seconds after the
    transitions were collected, or the window has not ended ``patience`` seconds after the fit
    arrived. Returns the transitions played. Episode ``i`` resets with ``seed + i``.

    ``policy(obs)`` acts (the client's own L-layer when None); with ``calibration_policy``,
    ``policy`` acts for the first ``steps`` transitions only and ``calibration_policy`` from
    then on, mid-episode: e.g. random actions for the warm-up fit's data, then the L-layer
    through the calibration window, so that τ's reference is measured on the L-layer's own
    states."""
    if calibration_policy is not None:
        first = policy if policy is not None else getattr(client, "_policy", None)
        if first is None:
            raise SpecError("calibration_policy needs policy= or a client with a callable L-layer")
        taken = 0

        def acting(obs: Any) -> Any:
            # One call per action, so the call count is the transitions played so far.
            nonlocal taken
            taken += 1
            return first(obs) if taken <= steps else calibration_policy(obs)

        policy = acting
    done = 0
    i = 0
    waiting_since = None
    fitted = False
    while True:
        ep = run_episode(
            env, client, seed=seed + i, max_steps=max_steps, difficulty=difficulty, policy=policy
        )
        i += 1
        done += ep.steps
        last = client.last
        if last is not None and not last.warming_up:
            return done
        if done < steps:
            continue
        # U is exactly 0 until the fit is in; from then on the calibration window runs.
        fit_in = any(u > 0 for u in ep.uncertainties)
        if waiting_since is None or (fit_in and not fitted):
            waiting_since = time.monotonic()
        fitted = fitted or fit_in
        if time.monotonic() - waiting_since > patience:
            what = (
                "its calibration window had not ended" if fitted else "its ensemble was not fitted"
            )
            raise Timeout(
                f"the session was still warming up after {done} transitions: {what} "
                f"{patience} s after its {'fit' if fitted else 'warm-up transitions'}"
            )


def sweep(
    env: Any,
    levels: Sequence[float],
    *,
    setter: Callable[..., None] | None = None,
    seeds: Sequence[int] = (0,),
    episodes_per_level: int = 3,
    max_episode_steps: int | None = None,
    failure_threshold: float | None = None,
    policy: Callable[[Any], Any] | None = None,
    out: str | Path | None = None,
    env_id: str | None = None,
    compare_full_ensemble: bool = False,
    keep_trace: bool = True,
    warmup_patience: float = 60.0,
    progress: Callable[[str], None] | None = None,
    workers: int = 1,
    warmup_policy: str | Callable[[Any], Any] | None = None,
    calibration_policy: str | Callable[[Any], Any] | None = None,
    knob: str | None = None,
    **client_kw: Any,
) -> SweepResult:
    """The forward–backward sweep on ``env`` through the daemon; writes ``out`` like
    ``rsca sweep`` and returns its summary.

    Args:
        env: a gymnasium env (one instance, reused by every run), or a zero-argument factory
            of envs (each run makes its own and closes it; needed for ``workers > 1``).
        levels: ascending difficulty levels, the first one nominal.
        setter: shifts the env to a level: ``setter(level)`` for an env instance,
            ``setter(env, level)`` for a factory (default: :func:`rsca.shift.for_env`).
        seeds: one session per seed (the client's ``seed``; episodes reset with
            ``seed * 100_000 + i``).
        episodes_per_level: E, per level and phase.
        max_episode_steps: cap per episode (default: the env's own limit).
        failure_threshold: an episode with a lower return failed (default: none).
        policy: your L-layer ``policy(obs)`` when the client's L-layer is ``"client"``.
        out: the run directory (default: ``results/<env id>-python``).
        env_id: the name in the files (default ``env.spec.id``).
        compare_full_ensemble: also run each seed with the always-slow gate (compute savings,
            return ratio), at the cost of a planner call per step.
        keep_trace: keep the first seed's α trace (``alpha_trace.png``).
        warmup_patience: seconds to wait for the warm-up fit, and then for the end of the
            calibration window (see :func:`warm_up`).
        progress: called with a line of text after each level (from the worker threads
            when ``workers > 1``).
        workers: runs (one session each: every seed, and every Full Ensemble run) played
            at once on threads. The client releases the GIL while the daemon computes, so
            sessions plan in parallel. The results do not depend on it when the sessions
            train inline (``inline_training=True``): each run is then a function of its
            seed alone.
        warmup_policy: who acts in the warm-up episodes: ``None``, the L-layer; ``"random"``,
            uniformly random actions of the env's action space seeded with the run's seed
            (SPEC.md §5's random-policy pre-training data); or a ``policy(obs)``. Needs an
            L-layer the client sends (``"client"`` or a callable): the daemon ignores the
            client's action under a linear one.
        calibration_policy: who acts once the warm-up transitions are in (the calibration
            window, see :func:`warm_up`): ``None``, the warm-up policy; ``"l_layer"``, the
            L-layer (``policy``, or the client's callable ``l_layer``); or a ``policy(obs)``.
        knob: the physical parameter the levels multiply, written as the summary's ``knob``
            (e.g. ``"gravity"`` with a setter that sets ``level ×`` the nominal gravity);
            ``None``: the levels are the env's difficulty level.
        **client_kw: :class:`rsca.Client` arguments (``gate``, ``l_layer``, ``task``,
            ``warmup_steps``, ``instance``, …).
    """
    from . import shift

    levels = [float(x) for x in levels]
    if not levels or any(not b > a for a, b in zip(levels, levels[1:])):
        raise SpecError("levels must be non-empty and strictly ascending")
    if episodes_per_level < 1:
        raise SpecError("episodes_per_level must be >= 1")
    if workers < 1:
        raise SpecError("workers must be >= 1")
    if warmup_policy is not None:
        own_l = client_kw.get("l_layer", "client")
        if not (own_l == "client" or callable(own_l)):
            raise SpecError("warmup_policy needs l_layer='client' or a callable L-layer")
        if not (warmup_policy == "random" or callable(warmup_policy)):
            raise SpecError("warmup_policy must be None, 'random' or a callable")
    if calibration_policy is not None:
        if warmup_policy is None:
            raise SpecError("calibration_policy needs a warmup_policy")
        if calibration_policy == "l_layer":
            own_l = client_kw.get("l_layer", "client")
            calibration_policy = policy if policy is not None else own_l
            if not callable(calibration_policy):
                raise SpecError("calibration_policy='l_layer' needs policy= or a callable l_layer")
        elif not callable(calibration_policy):
            raise SpecError("calibration_policy must be None, 'l_layer' or a callable")
    factory = env if callable(env) and not hasattr(env, "step") else None
    if factory is None and workers > 1:
        raise SpecError("workers > 1 needs an env factory: every concurrent session its own env")
    probe = factory() if factory is not None else env
    env_id = env_id or getattr(getattr(probe, "spec", None), "id", None) or type(probe).__name__
    if factory is not None:
        probe.close()
    out = Path(out) if out is not None else Path("results") / f"{env_id}-python"
    warmup = int(client_kw.get("warmup_steps", 1000))
    schedule = [("load", lv) for lv in levels] + [("unload", lv) for lv in reversed(levels)]
    t_start = time.monotonic()

    def one_run(seed: int, gate: Any, trace: bool) -> dict[str, Any]:
        kw = dict(client_kw)
        if gate is not None:
            kw["gate"] = gate
        kw.setdefault("timeout", 30.0)
        if factory is None:
            return play(env, setter or shift.for_env(env), seed, kw, trace)
        own = factory()
        try:
            set_level = (lambda lv: setter(own, lv)) if setter is not None else shift.for_env(own)
            return play(own, set_level, seed, kw, trace)
        finally:
            own.close()

    def play(
        env: Any, set_level: Callable[[float], None], seed: int, kw: dict[str, Any], trace: bool
    ) -> dict[str, Any]:
        label = "" if kw.get("gate") != "always_slow" else "Full Ensemble "
        run: dict[str, Any] = {
            "levels": [],
            "h_calls": 0,
            "decisions": 0,
            "trace": None,
            "plan_us": [],
            "step_us": [],
        }
        tr: dict[str, list[Any]] = {
            "alpha": [],
            "alpha_raw": [],
            "uncertainty": [],
            "surprise": [],
            "signal": [],
            "slow": [],
            "level_index": [],
        }
        tags: collections.deque[float] = collections.deque(
            maxlen=int(kw.get("replay_capacity", 10_000))
        )
        warm_policy: Callable[[Any], Any] | None
        if warmup_policy == "random":
            space = env.action_space
            space.seed(seed)
            warm_policy = lambda _obs: space.sample()  # noqa: E731
        else:
            warm_policy = policy if warmup_policy is None else warmup_policy

        with Client.for_env(env, seed=seed, **kw) as client:
            set_level(levels[0])
            warm_up(
                env,
                client,
                warmup,
                seed=seed * 100_000 + 50_000,
                max_steps=max_episode_steps,
                difficulty=levels[0],
                policy=warm_policy,
                calibration_policy=calibration_policy,
                patience=warmup_patience,
            )
            episode_index = 0
            for li, (phase, level) in enumerate(schedule):
                set_level(level)
                rec = {
                    "phase": phase,
                    "level": level,
                    "episodes": [],
                    "u_sum": 0.0,
                    "surprise_sum": 0.0,
                    "signal_sum": 0.0,
                    "alpha_sum": 0.0,
                    "decisions": 0,
                    "buffer_mean_difficulty": None,
                }
                for _ in range(episodes_per_level):
                    ep = run_episode(
                        env,
                        client,
                        seed=seed * 100_000 + episode_index,
                        max_steps=max_episode_steps,
                        difficulty=level,
                        policy=policy,
                    )
                    episode_index += 1
                    slow = sum(ep.modes)
                    rec["episodes"].append(
                        {
                            "ret": ep.ret,
                            "steps": ep.steps,
                            "switches": ep.switches,
                            "slow_proposed": slow,
                            "slow_executed": slow,
                        }
                    )
                    rec["u_sum"] += float(sum(ep.uncertainties))
                    rec["surprise_sum"] += float(sum(ep.surprises))
                    rec["signal_sum"] += float(sum(ep.signals))
                    rec["alpha_sum"] += float(sum(ep.alphas))
                    rec["decisions"] += len(ep.modes)
                    run["h_calls"] += slow
                    run["decisions"] += len(ep.modes)
                    run["plan_us"] += ep.plan_us
                    run["step_us"] += ep.total_us
                    tags.extend([level] * ep.steps)
                    if trace:
                        tr["alpha"] += ep.alphas
                        tr["alpha_raw"] += ep.alpha_raws
                        tr["uncertainty"] += ep.uncertainties
                        tr["surprise"] += ep.surprises
                        tr["signal"] += ep.signals
                        tr["slow"] += ep.modes
                        tr["level_index"] += [li] * len(ep.modes)
                rec["buffer_mean_difficulty"] = float(np.mean(tags)) if tags else None
                run["levels"].append(rec)
                if progress is not None:
                    act = sum(e["slow_executed"] for e in rec["episodes"]) / max(
                        rec["decisions"], 1
                    )
                    ret = np.mean([e["ret"] for e in rec["episodes"]])
                    progress(
                        f"{label}seed {seed} {phase:6} level {level:g}: "
                        f"activation {act:.3f}, return {ret:.1f}"
                    )
        if trace:
            run["trace"] = tr
        return run

    gate_kind = client_kw.get("gate")
    jobs = [(s, None, keep_trace and i == 0) for i, s in enumerate(seeds)]
    if compare_full_ensemble:
        jobs += [(s, "always_slow", False) for s in seeds]
    if workers == 1:
        runs = [one_run(*j) for j in jobs]
    else:
        with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as pool:
            runs = list(pool.map(lambda j: one_run(*j), jobs))
    main = runs[: len(seeds)]
    full = runs[len(seeds) :] if compare_full_ensemble else None
    gate_cfg: dict[str, Any] = {}
    if isinstance(gate_kind, str):
        gate_cfg = {"kind": gate_kind}
    elif isinstance(gate_kind, dict):
        gate_cfg = {
            k: v for k, v in gate_kind.items() if not (k == "theta_shock" and math.isinf(v))
        }
    agent: dict[str, Any] = {"gate": gate_cfg}
    for k in ("replay_capacity", "obs_noise", "train_every", "warmup_steps", "seed"):
        if k in client_kw:
            agent[k] = client_kw[k]
    config: dict[str, Any] = {
        "env": env_id,
        "seeds": len(seeds),
        "first_seed": int(seeds[0]) if seeds else 0,
        "knob": knob,
        "levels": levels,
        "episodes_per_level": episodes_per_level,
        "max_episode_steps": max_episode_steps,
        "failure_threshold": failure_threshold,
        "compare_full_ensemble": compare_full_ensemble,
        "pretrain": {"transitions": 0},
        "agent": agent,
    }
    payload = {
        "config": config,
        "levels": levels,
        "main": main,
        "full": full,
        "wall_seconds": time.monotonic() - t_start,
    }
    text, files = _rsca.write_sweep(json.dumps(payload), str(out))
    return SweepResult(summary=json.loads(text), files=list(files), records=payload)
