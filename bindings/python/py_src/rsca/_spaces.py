"""gymnasium spaces (or plain values) → the session spec's shapes."""

from __future__ import annotations

import math
import os
from typing import Any

from ._errors import SpecError

# gymnasium ids → the planner's task (rsca_core::task::Task); anything else plans on a learned
# reward.
_TASKS = {
    "CartPole": "cartpole",
    "Acrobot": "acrobot",
    "MountainCar": "mountaincar",
    "MountainCarContinuous": "mountaincar",
    "Pendulum": "pendulum",
    "Hopper": "hopper",
    "Ant": "ant",
}

TASKS = (
    "cartpole",
    "acrobot",
    "mountaincar",
    "pendulum",
    "hopper",
    "ant",
    "learned",
    "cartpole_paper",
    "hopper_paper",
)


def obs_dim_of(space: Any) -> int:
    """The observation length of a gymnasium ``Box`` (1-D), a shape tuple, or an int."""
    if isinstance(space, bool):
        raise SpecError("obs_space must be a gymnasium Box, a shape or an int")
    if isinstance(space, int):
        dim = space
    else:
        shape = getattr(space, "shape", space)
        try:
            shape = tuple(int(s) for s in shape)
        except TypeError as e:
            raise SpecError(f"obs_space must be a gymnasium Box, a shape or an int: {e}") from None
        if len(shape) != 1:
            raise SpecError(f"observations must be 1-D, the space has shape {shape}")
        dim = shape[0]
    if not 1 <= dim <= 1024:
        raise SpecError(f"obs_dim must be in 1..=1024, got {dim}")
    return dim


def action_of(space: Any) -> dict[str, Any]:
    """The spec's ``action`` for a gymnasium ``Discrete``/``Box``, an int n, or (low, high)."""
    if isinstance(space, dict):
        return space
    if isinstance(space, bool):
        raise SpecError("action_space must be a gymnasium Discrete or Box")
    if isinstance(space, int):
        return {"kind": "discrete", "n": space}
    n = getattr(space, "n", None)
    if n is not None:
        start = int(getattr(space, "start", 0))
        if start != 0:
            raise SpecError(f"Discrete spaces must start at 0, this one starts at {start}")
        return {"kind": "discrete", "n": int(n)}
    if hasattr(space, "low") and hasattr(space, "high"):
        low, high = space.low, space.high
    elif isinstance(space, (tuple, list)) and len(space) == 2:
        low, high = space
    else:
        raise SpecError(f"unsupported action space {space!r}: use Discrete or Box")
    low = [float(x) for x in _flat(low)]
    high = [float(x) for x in _flat(high)]
    if len(low) != len(high) or not low:
        raise SpecError("a Box action space needs matching, non-empty low and high")
    for i, (lo, hi) in enumerate(zip(low, high)):
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise SpecError(f"Box action bounds must be finite with low < high (component {i})")
    return {"kind": "box", "low": low, "high": high}


def _flat(x: Any) -> list[Any]:
    if hasattr(x, "ravel"):
        return list(x.ravel().tolist())
    if isinstance(x, (int, float)):
        return [x]
    return list(x)


def task_for_env(env: Any) -> str:
    """The planning task for a gymnasium env, from its spec id (``learned`` when unknown)."""
    spec = getattr(env, "spec", None)
    env_id = getattr(spec, "id", None) or ""
    name = env_id.split("/")[-1].split("-")[0]
    return _TASKS.get(name, "learned")


#: The fields of ``l_layer={"distill": {...}}`` and their defaults (``rsca_ipc::LLayerSpec``).
DISTILL_DEFAULTS = {"distill_steps": 3000, "dagger_rounds": 2, "epochs": 40}


def _onnx_path(p: Any) -> str:
    """An ONNX path as the daemon will open it: absolute, resolved here (the daemon would
    resolve a relative path against its own working directory, not the client's)."""
    text = os.fspath(p)
    if not isinstance(text, str) or not text:
        raise SpecError(f"an ONNX L-layer path must be a non-empty str or path, got {p!r}")
    return os.path.abspath(os.path.expanduser(text))


def l_layer_of(l_layer: Any, obs_dim: int, action: dict[str, Any]) -> dict[str, Any] | str:
    """The spec's ``l_layer``: ``"client"``, the daemon-distilled L-layer ``{"distill": {...}}``,
    a linear L-layer ``{"linear": {"weights", "bias"}}``, or an ONNX file
    ``{"onnx": "/abs/policy.onnx"}`` (from a ``pathlib.Path``, a str ending in ``.onnx``, or
    ``{"onnx": path}``)."""
    if l_layer is None or l_layer == "client" or callable(l_layer):
        return "client"
    if isinstance(l_layer, os.PathLike) or (
        isinstance(l_layer, str) and l_layer.lower().endswith(".onnx")
    ):
        return {"onnx": _onnx_path(l_layer)}
    if isinstance(l_layer, dict) and "onnx" in l_layer:
        return {"onnx": _onnx_path(l_layer["onnx"])}
    if l_layer == "distill" or (isinstance(l_layer, dict) and "distill" in l_layer):
        given = {} if l_layer == "distill" else dict(l_layer["distill"] or {})
        unknown = set(given) - set(DISTILL_DEFAULTS)
        if unknown:
            raise SpecError(
                f"l_layer['distill'] takes {', '.join(DISTILL_DEFAULTS)}; got {sorted(unknown)}"
            )
        fields = {**DISTILL_DEFAULTS, **given}
        try:
            return {"distill": {k: int(v) for k, v in fields.items()}}
        except (TypeError, ValueError) as e:
            raise SpecError(f"l_layer['distill'] fields must be integers: {e}") from None
    if isinstance(l_layer, dict) and "linear" in l_layer:
        l_layer = l_layer["linear"]
    if isinstance(l_layer, dict):
        weights, bias = l_layer.get("weights"), l_layer.get("bias")
    elif isinstance(l_layer, (tuple, list)) and len(l_layer) == 2:
        weights, bias = l_layer
    else:
        raise SpecError(
            "l_layer must be 'client', 'distill', a callable policy, (weights, bias), "
            "or an ONNX file (a path ending in .onnx)"
        )
    rows = action["n"] if action["kind"] == "discrete" else len(action["low"])
    w = [float(x) for x in _flat(weights)]
    b = [float(x) for x in _flat(bias)]
    if len(w) != rows * obs_dim or len(b) != rows:
        raise SpecError(
            f"a linear L-layer needs {rows}x{obs_dim} weights and {rows} biases, "
            f"got {len(w)} and {len(b)}"
        )
    return {"linear": {"weights": w, "bias": b}}
