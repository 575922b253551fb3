"""Type stubs of the Rust extension ``rsca._rsca`` (the pure-Python modules carry their own
annotations)."""

from collections.abc import Sequence
from os import PathLike
from typing import Any

import numpy as np
import numpy.typing as npt

PROTOCOL_VERSION: int
DEFAULT_INSTANCE: str
ENV_IDS: list[str]
GATE_SIGNALS: list[str]
"""The names ``gate["signal"]`` accepts (rsca-core's ``Signal``)."""
GATE_CALIBRATIONS: list[str]
"""The names ``gate["calibration"]`` accepts (rsca-core's ``Calibration``)."""

Obs = npt.NDArray[np.float32] | npt.NDArray[np.float64] | Sequence[float]
Action = int | npt.NDArray[np.float32]

class Reply:
    """What the daemon answered to one ``reset``/``step`` (``Client.last``)."""

    seq: int
    done: bool
    mode: str
    alpha: float
    alpha_raw: float
    """σ(k(x − τ)) of this step (x: ``signal``)"""
    uncertainty: float
    """U(s_t), the ensemble's disagreement D_t (Eq. 6)"""
    surprise: float
    """S_t, the surprise of the transitions that led here: the median of the last 15 one-step
    standardised residuals (0 before the first fit)"""
    signal: float
    """x_t, the gate's input: the session's signal after calibration"""
    trigger: str
    """which signal set x_t: ``"disagreement"``, ``"surprise"``, ``"entropy"`` or ``"none"``"""
    plan_iterations: int
    deadline_missed: bool
    trained: bool
    """an online ensemble update ran inside this step (``inline_training`` sessions)"""
    warming_up: bool
    """the session is still warming up: collecting its warm-up transitions, waiting for its
    warm-up fit, or in its calibration window (``calibration_steps``, nominal calibration);
    the L-layer acted and the gate was not consulted"""
    phase: str
    """where the session is: ``"warmup"`` (its warm-up transitions and fit),
    ``"distilling"`` (``l_layer="distill"``: CEM acts while the daemon distils the L-layer from
    it), ``"calibrating"`` (the calibration window) or ``"gating"`` (the gate decides)"""
    policy_us: float
    uncertainty_us: float
    plan_us: float
    train_us: float
    total_us: float
    round_trip_us: float
    action: list[float]
    @property
    def timings(self) -> dict[str, float]: ...

class _Client:
    """One session with the daemon; ``rsca.Client`` builds the spec and subclasses this."""

    def __new__(
        cls,
        spec_json: str,
        instance: str = "default",
        wait: str = "hybrid",
        spin_us: int = 20,
        timeout: float = 5.0,
    ) -> Any: ...
    def reset(self, obs: Obs, action: Any | None = None) -> Action:
        """Starts an episode at ``obs``; returns the first action. ``action`` is your
        policy's action for ``obs``: required by the ``"client"`` L-layer, used by a
        ``"distill"`` session's warm-up if given (else it acts at random), ignored otherwise."""
    def step(
        self,
        obs: Obs,
        reward: float,
        terminated: bool = False,
        truncated: bool = False,
        action: Any | None = None,
        difficulty: float | None = None,
    ) -> Action | None:
        """One control step; the next action, or None when the step ended the episode."""
    @property
    def last(self) -> Reply | None: ...
    @property
    def last_slow(self) -> bool | None: ...
    @property
    def last_alpha(self) -> float | None: ...
    def close(self) -> None: ...
    @property
    def closed(self) -> bool: ...
    @property
    def resumed(self) -> bool:
        """Whether the daemon continued a checkpoint for this session."""
    @property
    def instance(self) -> str: ...
    @property
    def session_id(self) -> str: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def spec_json(self) -> str: ...
    def set_wait(self, wait: str, spin_us: int = 20, timeout: float | None = None) -> None: ...

class _Daemon:
    """``rsca_daemon::Daemon::run`` on a background thread."""

    def __init__(self, config_json: str, ready_timeout: float = 10.0) -> None: ...
    def stop(self) -> dict[str, int] | None: ...
    @property
    def running(self) -> bool: ...
    @property
    def instance(self) -> str: ...
    @property
    def report(self) -> dict[str, int] | None: ...

class _Monitor:
    """A telemetry subscription."""

    def __init__(self, instance: str) -> None: ...
    def poll(
        self, max: int = 1024, timeout: float = 0.0
    ) -> list[
        tuple[str, int, float, float, bool, float, float, bool, float, float, str, bool, int]
    ]: ...

class _Env:
    """A built-in simulator (rsca-envs)."""

    def __init__(self, id: str, max_episode_steps: int | None = None) -> None: ...
    @property
    def id(self) -> str: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def max_episode_steps(self) -> int: ...
    def reset(self, seed: int | None = None) -> npt.NDArray[np.float32]: ...
    def step(self, action: Any) -> tuple[npt.NDArray[np.float32], float, bool, bool]: ...
    @property
    def state(self) -> list[float]: ...
    def set_state(self, state: Sequence[float]) -> None: ...
    def set_difficulty(self, level: float) -> None: ...
    @property
    def difficulty(self) -> float: ...
    @property
    def nominal_difficulty(self) -> float: ...

class _RawPing:
    """The raw iceoryx2 floor, one round trip per call."""

    def __init__(self, instance: str, wait: str = "spin", spin_us: int = 20) -> None: ...
    def round_trip(self) -> None: ...
    def close(self) -> int: ...

class _StallCanary:
    """A Rust thread waking every millisecond; sorts slow windows into the host's and rsca's."""

    def __init__(self) -> None: ...
    @staticmethod
    def now_ns() -> int: ...
    def stop(self) -> dict[str, float]: ...
    def attribute(self, lapses: list[tuple[int, int]]) -> tuple[int, int]: ...

def serving(instance: str, timeout: float = 0.0) -> bool: ...
def services(instance: str) -> list[str]: ...
def cleanup_dead_nodes() -> int: ...
def validate_spec(spec_json: str) -> str: ...
def default_daemon_config() -> str: ...
def default_gate() -> dict[str, Any]:
    """``GateConfig::default()`` as a dict of its fields."""

def paper_gate() -> dict[str, Any]:
    """``GateConfig::paper()`` as a dict of its fields."""

def encode_spec(spec_json: str) -> bytes:
    """The postcard bytes of a spec (JSON), not validated: for ``raw_hello``."""

def raw_hello(
    instance: str, spec: bytes, protocol_version: int = ..., timeout: float = 5.0
) -> None:
    """Sends one hello exactly as given; raises the daemon's rejection (conformance tests)."""

def write_sweep(records_json: str, out: str | PathLike[str]) -> tuple[str, list[str]]: ...

# rsca-lab's work units, for rsca.ray: bytes in, bytes out; (label, unit, weight) rows.
def experiment_units(
    name: str, seeds: int | None, quick: bool, gate_json: str
) -> list[tuple[str, bytes, int]]:
    """The work units of ``rsca experiment NAME`` (a protocol or ``all``): one pre-training
    and every run sharing it each, in the command's order; ``gate_json`` holds
    ``paper_gate``, ``signal``, ``calibration``, ``quantile``, ``selection``,
    ``episode_probe``."""

def sweep_units(config_toml: str) -> list[tuple[str, bytes, int]]:
    """The work units of ``rsca sweep`` of a resolved configuration: one per seed."""

def sweep_config(
    config_toml: str, seeds: int | None = None, first_seed: int | None = None, quick: bool = False
) -> tuple[str, str]:
    """The resolved sweep configuration (TOML) with the command's overrides, and the
    command's default results directory for it."""

def run_unit(unit: bytes, threads: int = 0) -> bytes:
    """Pre-trains and plays one unit on ``threads`` threads (0: all), the GIL released."""

def write_experiment(
    name: str,
    seeds: int | None,
    quick: bool,
    gate_json: str,
    out: str | PathLike[str],
    results: list[bytes],
) -> list[tuple[str, str | None]]:
    """Writes each protocol whose units' results are all there, as ``rsca experiment`` does;
    per protocol its ``timing.json`` text, or None when results are missing."""

def write_sweep_units(config_toml: str, out: str | PathLike[str], results: list[bytes]) -> str:
    """Writes the sweep from every unit's result as ``rsca sweep`` does; ``summary.json``'s
    text."""

def experiment_local(
    name: str, seeds: int | None, quick: bool, gate_json: str, out: str | PathLike[str]
) -> None:
    """``rsca experiment NAME`` in this process, as the command runs it."""

def write_detection(records_json: str, out: str | PathLike[str]) -> tuple[str, list[str]]:
    """A detection experiment's records through rsca-lab (``rsca experiment detection``'s
    definitions): ``records_json`` is one JSON object with ``command`` (str), ``quick``
    (bool), ``segment_steps`` (int), ``shifts`` (``{"env", "knob", "multiplier", "why"}``),
    ``variants`` (``{"name"?, "gate": {GateConfig fields}}``; the name defaults to
    ``single_policy`` for the always-fast gate, which must be there, and to rsca-lab's
    ``variant_name`` otherwise), ``runs`` (``{"shift": index, "variant": index, "seed",
    "played": {"slow": [bool per decision], "segment_starts": [3 ints], "returns": [3 lists],
    "shifted_fired": [disagreement, surprise], "oracle": [float], "nominal_error": float |
    null}}``, one per (shift, variant, seed)) and optionally ``traces`` (``{"shift",
    "variant", "seed", "alpha": [...], "signal": [...]}``, for the PNG). Writes
    ``out/summary.json`` (``DetectionSummary``), ``out/summary.csv`` and, with the traces of
    the paper's or the default gate, ``out/<env>.png``; returns ``summary.json``'s text and
    the files. Malformed records raise :class:`rsca.SpecError`."""

def difficulty_range(id: str) -> tuple[float, float]: ...
def raw_ping_pong(
    instance: str, iterations: int = 20000, wait: str = "spin", spin_us: int = 20
) -> dict[str, float]: ...
def random_instance(prefix: str = "py") -> str: ...
def signals_preserved() -> bool: ...
