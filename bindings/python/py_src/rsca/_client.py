"""``rsca.Client``: one session of one simulator with the rsca daemon."""

from __future__ import annotations

import json
import math
import numbers
import os
import warnings
from typing import Any, Callable

from . import _rsca
from ._errors import SpecError
from ._spaces import TASKS, action_of, l_layer_of, obs_dim_of, task_for_env

__all__ = ["Client", "default_gate", "default_instance", "paper_gate"]

_WAITS = ("spin", "block", "hybrid")


def default_instance() -> str:
    """The instance clients and daemons use when none is given: ``$RSCA_INSTANCE`` or
    ``"default"``."""
    return os.environ.get("RSCA_INSTANCE") or _rsca.DEFAULT_INSTANCE


def default_gate() -> dict[str, Any]:
    """The gate a session gets for every field ``gate=`` leaves out: this build's
    ``GateConfig::default()`` (kind, β, τ, k, ``signal``, ``calibration``, ``quantile``, …),
    read from the Rust core."""
    return dict(_rsca.default_gate())


def paper_gate() -> dict[str, Any]:
    """The paper's gate: this build's ``GateConfig::paper()`` (Eq. 6's disagreement against
    the absolute τ, ``calibration="none"``, sampled selection; every other field the
    default's), read from the Rust core. ``gate=rsca.paper_gate()`` plays it."""
    return dict(_rsca.paper_gate())


def _one_of(field: str, value: Any, allowed: list[str]) -> None:
    if not isinstance(value, str) or value not in allowed:
        names = ", ".join(repr(a) for a in allowed)
        raise SpecError(f"gate {field} must be one of {names}, got {value!r}")


def _gate_of(gate: Any) -> dict[str, Any] | None:
    if gate is None:
        return None
    if isinstance(gate, str):
        return {"kind": gate}
    if not isinstance(gate, dict):
        raise SpecError("gate must be a gate kind name or a dict of GateConfig fields")
    gate = dict(gate)
    # The gate input's settings, checked here so the message names the field and what it
    # accepts (serde's would only say "unknown variant"); the names come from the Rust core.
    if "signal" in gate:
        _one_of("signal", gate["signal"], _rsca.GATE_SIGNALS)
    if "calibration" in gate:
        _one_of("calibration", gate["calibration"], _rsca.GATE_CALIBRATIONS)
    if "quantile" in gate:
        q = gate["quantile"]
        if isinstance(q, bool) or not isinstance(q, numbers.Real) or not 0.0 < float(q) < 1.0:
            raise SpecError(
                f"gate quantile must be a number in (0, 1), both ends excluded, got {q!r}"
            )
        gate["quantile"] = float(q)
    if "episode_probe" in gate and not isinstance(gate["episode_probe"], bool):
        raise SpecError(f"gate episode_probe must be True or False, got {gate['episode_probe']!r}")
    # JSON has no infinity; the default θ_shock is +inf (A-RSCA off).
    if "theta_shock" in gate and math.isinf(gate["theta_shock"]) and gate["theta_shock"] > 0:
        del gate["theta_shock"]
    return gate


def _resume_of(resume: bool | str) -> str:
    """The spec's ``resume`` (``"no"``, ``"must"``, ``"auto"``); True means ``"must"``."""
    if resume is True:
        return "must"
    if resume is False:
        return "no"
    if resume in ("must", "auto"):
        return str(resume)
    raise SpecError(f"resume must be True, False, 'must' or 'auto', got {resume!r}")


def build_spec(
    obs_space: Any,
    action_space: Any,
    *,
    task: str | None = None,
    gate: Any = None,
    planner: dict[str, Any] | str | None = None,
    l_layer: Any = "client",
    seed: int = 0,
    name: str | None = None,
    model_group: str | None = None,
    deadline_us: int | None = None,
    warmup_steps: int = 1000,
    calibration_steps: int = 5000,
    train_every: int = 10,
    replay_capacity: int = 10_000,
    obs_noise: float = 0.0,
    inline_training: bool = False,
    resume: bool | str = False,
) -> dict[str, Any]:
    """The session spec (``rsca_ipc::SessionSpec`` as JSON) for these arguments; see
    :class:`Client` for their meaning."""
    obs_dim = obs_dim_of(obs_space)
    action = action_of(action_space)
    if task is None:
        task = "learned"
    if task not in TASKS:
        raise SpecError(f"task must be one of {', '.join(TASKS)}, got {task!r}")
    spec: dict[str, Any] = {
        "obs_dim": obs_dim,
        "action": action,
        "task": task,
        "l_layer": l_layer_of(l_layer, obs_dim, action),
        "seed": int(seed),
        "name": name,
        "model_group": model_group,
        "deadline_us": None if deadline_us is None else int(deadline_us),
        "warmup_steps": int(warmup_steps),
        "calibration_steps": int(calibration_steps),
        "train_every": int(train_every),
        "replay_capacity": int(replay_capacity),
        "obs_noise": float(obs_noise),
        "inline_training": bool(inline_training),
        "resume": _resume_of(resume),
    }
    g = _gate_of(gate)
    if g is not None:
        spec["gate"] = g
    if planner == "paper":
        # Alg. 2 exactly, on Eq. 12's reward where the task has one (CemConfig::paper()).
        spec["planner"] = dict(PAPER_PLANNER)
        if task in ("cartpole", "hopper"):
            spec["task"] = task + "_paper"
    elif isinstance(planner, str):
        raise SpecError(f"planner must be 'paper' or a dict of CEM fields, got {planner!r}")
    elif planner is not None:
        spec["planner"] = dict(planner)
    return spec


#: The paper's CEM (Alg. 2): the project planner's additions switched off.
PAPER_PLANNER = {
    "policy_prior": 0,
    "tail": 0,
    "keep_elites": False,
    "act": "mean",
    "max_iterations": 0,
}


class Client(_rsca._Client):
    """One session with the rsca daemon: observations in, gated actions out.

    ``Client(obs_space, action_space, task=…, gate=…, l_layer=…, …)`` announces the session to
    the daemon serving ``instance`` and waits for its answer (``DaemonUnavailable`` if none
    serves it, within ``timeout``). Then, per episode::

        a = client.reset(obs)                 # first action
        obs, r, term, trunc, _ = env.step(a)
        a = client.step(obs, r, term, trunc)  # next action, None when the episode ended

    Actions are ``int`` for ``Discrete`` spaces and float32 arrays for ``Box``. Observations
    are 1-D float32 (read in place) or float64 (cast once) arrays, or sequences of numbers;
    a wrong shape, dtype or a non-finite value raises :class:`rsca.SpecError` before anything
    is sent. ``client.last`` holds the last reply: ``mode`` (``"fast"``/``"slow"``), ``alpha``,
    ``uncertainty`` (the disagreement D), ``surprise`` (S), ``signal`` (the gate's input after
    calibration), ``trigger`` (which signal set it: ``"disagreement"``, ``"surprise"`` or
    ``"none"``), ``warming_up`` (the session's warm-up: its transitions, its fit, a
    distillation and, under nominal calibration, its calibration window; the gate waits),
    ``phase`` (``"warmup"``, ``"distilling"``, ``"calibrating"`` or ``"gating"``), timings,
    ``round_trip_us``. The GIL is released while a reply is awaited.

    Args:
        obs_space: a gymnasium ``Box`` (1-D), a shape tuple or the observation length.
        action_space: a gymnasium ``Discrete``/``Box``, an int n, or ``(low, high)``.
        task: the planner's reward: ``cartpole``, ``acrobot``, ``mountaincar``, ``pendulum``,
            ``hopper``, ``ant`` or ``learned`` (default).
        gate: a gate kind (``"rsca"``, ``"schmitt"``, ``"always_fast"``, ``"always_slow"``,
            ``"random"``, ``"frozen"``) or a dict of gate fields (``kind``, ``beta``, ``tau``,
            ``k``, ``selection``, …) including the gate's input: ``signal``
            (``"disagreement"``: Eq. 6, ``"surprise"``: the residuals of the observed
            transitions, median of the last 15, ``"combined"``: the larger of both,
            ``"cusum"``: a CUSUM on the log one-step surprise whose threshold a false-alarm
            budget of 1 nominal decision in 10,000 sets; ``client.last.signal`` is then
            τ·G/h),
            ``calibration`` (``"none"``: the signal against τ as it is, ``"nominal"``:
            scaled so that τ sits at the ``quantile`` of the signal on held-out nominal
            transitions) and ``quantile``
            (in (0, 1)). An unknown name or a quantile outside (0, 1) raises
            :class:`rsca.SpecError` before anything is sent. Every field left out takes
            :func:`rsca.default_gate` (this build's ``GateConfig::default()``).
        planner: CEM fields (``samples``, ``elites``, ``iterations``, ``horizon``,
            ``policy_prior``, ``tail``, ``keep_elites``, ``act``, ``max_iterations``, …) over
            the project planner's defaults (the L-layer's own rollout is a candidate of every
            plan, continued ``tail`` steps past the horizon); ``"paper"``: the paper's CEM
            (Alg. 2) on Eq. 12's reward (``cartpole_paper``, ``hopper_paper``).
        l_layer: ``"client"`` (you pass ``action=`` with every reset/step: your policy's
            action for that observation), a callable ``policy(obs) -> action`` (called for
            you), a linear policy ``(weights, bias)`` that the daemon evaluates,
            ``"distill"``: the daemon learns the L-layer itself. Its warm-up acts with your
            ``action=`` if you pass one, else at random; then CEM acts while an MLP is
            distilled from it (``distill_steps`` labelled steps, then ``dagger_rounds``
            DAgger rounds of as many steps in which the MLP acts and CEM labels, each round's
            fit ``epochs`` epochs), then the gate starts with the MLP (after the calibration
            window under nominal calibration). ``{"distill": {"distill_steps": 3000,
            "dagger_rounds": 2, "epochs": 40}}`` sets them (those are the defaults);
            ``client.last.phase`` says where the session is. :meth:`for_env`'s default. Or an
            ONNX policy file (a ``pathlib.Path`` or a str ending in ``.onnx``) that the daemon
            loads once and evaluates itself: one f32 input ``[1, obs_dim]`` (a symbolic batch
            is fixed to 1), first output ``[1, n]`` logits for Discrete ``n`` (argmax) or
            ``[1, d]`` for a Box of dimension ``d`` (clipped to the bounds). The path is made
            absolute here and the daemon opens it; a file it cannot use raises
            :class:`rsca.OnnxError` (a :class:`rsca.SpecError`) whose ``reason`` says why.
        seed: the session's random streams.
        name: a label for monitors and checkpoints.
        model_group: sessions with the same group share one ensemble.
        deadline_us: per-step time budget inside the daemon.
        warmup_steps: transitions the L-layer acts alone before the ensemble's first fit.
        calibration_steps: under ``calibration="nominal"``, decisions after that fit in which
            the L-layer keeps acting while the gate's signals are recorded: the calibration
            window. τ's reference is measured on them (the states the gate will see, the model
            as it learns online), and only then does the gate start; ``client.last.warming_up``
            stays True until then. 0: the reference of the fit's validation split, at once.
            Ignored under ``calibration="none"``.
        train_every: online ensemble update every this many steps.
        replay_capacity: the session's replay buffer.
        obs_noise: std of noise on the ensemble's inputs.
        inline_training: train inside the step (deterministic decisions, slower steps).
        resume: continue the named session (``name``) from the daemon's last checkpoint of
            it: ``"must"`` (or True: the daemon refuses the session if it keeps none),
            ``"auto"`` (start fresh if it keeps none; ``client.resumed`` says which) or False.
        instance: the daemon instance (default ``$RSCA_INSTANCE`` or ``"default"``).
        wait: how to wait for replies: ``"spin"``, ``"block"`` or ``"hybrid"`` (default:
            spin ``spin_us`` µs, then block).
        spin_us: the hybrid wait's spin phase.
        timeout: the longest wait for any reply, seconds.
    """

    _policy: Callable[[Any], Any] | None

    def __new__(
        cls,
        obs_space: Any,
        action_space: Any,
        *,
        task: str | None = None,
        gate: Any = None,
        planner: dict[str, Any] | str | None = None,
        l_layer: Any = "client",
        seed: int = 0,
        name: str | None = None,
        model_group: str | None = None,
        deadline_us: int | None = None,
        warmup_steps: int = 1000,
        calibration_steps: int = 5000,
        train_every: int = 10,
        replay_capacity: int = 10_000,
        obs_noise: float = 0.0,
        inline_training: bool = False,
        resume: bool | str = False,
        instance: str | None = None,
        wait: str = "hybrid",
        spin_us: int = 20,
        timeout: float = 5.0,
    ) -> Client:
        spec = build_spec(
            obs_space,
            action_space,
            task=task,
            gate=gate,
            planner=planner,
            l_layer=l_layer,
            seed=seed,
            name=name,
            model_group=model_group,
            deadline_us=deadline_us,
            warmup_steps=warmup_steps,
            calibration_steps=calibration_steps,
            train_every=train_every,
            replay_capacity=replay_capacity,
            obs_noise=obs_noise,
            inline_training=inline_training,
            resume=resume,
        )
        if wait not in _WAITS:
            raise SpecError(f"wait must be one of {_WAITS}, got {wait!r}")
        if callable(l_layer) and cls is Client:
            cls = _PolicyClient
        self = super().__new__(
            cls,
            json.dumps(spec),
            instance or default_instance(),
            wait,
            int(spin_us),
            float(timeout),
        )
        self._policy = l_layer if callable(l_layer) else None
        return self

    @classmethod
    def for_env(cls, env: Any, **kw: Any) -> Client:
        """A client for a gymnasium env: its observation and action spaces, and the planning
        task guessed from its id (``CartPole-v1`` → ``cartpole``, ``Hopper-v5`` → ``hopper``,
        anything unknown → ``learned``). Keyword arguments are :class:`Client`'s.

        Without an ``l_layer`` the daemon learns one (``l_layer="distill"``), so
        ``Client.for_env(env)`` then ``reset(obs)`` / ``step(obs, r, term, trunc)`` works with
        no policy at all: the session warms up at random, distils its L-layer from CEM, then
        gates (``client.last.phase``). Actions passed with ``action=`` to such a session only
        steer its warm-up; once it gates, its own distilled L-layer acts and yours is
        ignored, which the client says once with a :class:`UserWarning` naming
        ``l_layer="client"`` (your policy as the L-layer: pass that, or a callable)."""
        kw.setdefault("task", task_for_env(env))
        if kw.get("l_layer") is None:
            kw["l_layer"] = "distill"
        distill = kw["l_layer"] == "distill" or (
            isinstance(kw["l_layer"], dict) and "distill" in kw["l_layer"]
        )
        if distill and cls is Client:
            cls = _DistillClient
        return cls(env.observation_space, env.action_space, **kw)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return f"<rsca.Client {state} instance={self.instance!r} session={self.session_id[:8]}>"


class _DistillClient(Client):
    """A :meth:`Client.for_env` session whose L-layer the daemon distils: an ``action=`` sent
    once the session gates is ignored there, so it warns once."""

    _warned = False

    def step(  # type: ignore[override]
        self,
        obs: Any,
        reward: float,
        terminated: bool = False,
        truncated: bool = False,
        action: Any = None,
        difficulty: float | None = None,
    ) -> Any:
        if action is not None and not self._warned:
            last = self.last
            if last is not None and last.phase == "gating":
                self._warned = True
                warnings.warn(
                    "this session's L-layer is the one the daemon distilled "
                    "(l_layer='distill', for_env's default): the action= you pass only "
                    "steered its warm-up and is ignored now; to gate your own policy, "
                    "connect with l_layer='client' (or l_layer=your_policy)",
                    UserWarning,
                    stacklevel=2,
                )
        return super().step(obs, reward, terminated, truncated, action, difficulty)


class _PolicyClient(Client):
    """A client whose L-layer is a Python callable: its action is computed and sent for you."""

    def reset(self, obs: Any, action: Any = None) -> Any:  # type: ignore[override]
        if action is None:
            action = self._policy(obs)  # type: ignore[misc]
        return super().reset(obs, action)

    def step(  # type: ignore[override]
        self,
        obs: Any,
        reward: float,
        terminated: bool = False,
        truncated: bool = False,
        action: Any = None,
        difficulty: float | None = None,
    ) -> Any:
        if action is None and not (terminated or truncated):
            action = self._policy(obs)  # type: ignore[misc]
        return super().step(obs, reward, terminated, truncated, action, difficulty)
