"""rsca — uncertainty-gated control decisions for simulators.

The Python client of the rsca daemon: a simulator sends its observation over iceoryx2 shared
memory and gets back an action from either its cheap reactive policy (the L-layer) or a
model-predictive planner (the H-layer), chosen by a gate on what a dynamics ensemble that the
daemon keeps learning online does not know: its members' disagreement, or its surprise at the
transition just observed (``gate={"signal": …}``; :func:`default_gate` gives the defaults,
:func:`paper_gate` the paper's gate).

- :class:`Client` — one session: ``reset(obs)``, ``step(obs, reward, terminated, truncated)``,
  ``last``, ``close()``; ``Client.for_env(env)`` for a gymnasium env (with no policy of
  your own the daemon learns the L-layer: ``l_layer="distill"``, ``client.last.phase``).
- :class:`Daemon` — host the daemon on a background thread of this process, or
  ``Daemon.attach()`` to a running ``rsca serve``.
- :mod:`rsca.shift` — difficulty setters that are right for each simulator.
- :mod:`rsca.gymnasium` — run an episode, or the forward–backward sweep, on any gymnasium env.
- :mod:`rsca.monitor` — the daemon's per-step telemetry.
- :mod:`rsca.phases` — the gate's Slow-Mode share and mean α per phase (nominal, shifted,
  back) of a shift experiment, and the return per episode beside a control's (the same
  L-layer alone), as ``rsca demo`` prints them.
- :mod:`rsca.envs` — the daemon's built-in simulators (gymnasium-exact), e.g. for parity checks.
- :mod:`rsca.ray` — ``rsca experiment`` / ``rsca sweep`` as Ray tasks, and one daemon per node
  with its clients beside it (the ``ray`` extra; not imported by ``import rsca``).
- ``python -m rsca.bench`` — round-trip latency beside the raw shared-memory floor;
  ``python -m rsca serve`` — a daemon in a Python process.
"""

from __future__ import annotations

from ._client import Client, default_gate, default_instance, paper_gate
from ._daemon import Daemon, services, serving
from ._errors import (
    DaemonUnavailable,
    OnnxError,
    ProtocolError,
    RscaError,
    SpecError,
    Timeout,
)
from ._rsca import PROTOCOL_VERSION, Reply

__version__ = "0.1.0"

__all__ = [
    "PROTOCOL_VERSION",
    "Client",
    "Daemon",
    "DaemonUnavailable",
    "OnnxError",
    "ProtocolError",
    "Reply",
    "RscaError",
    "SpecError",
    "Timeout",
    "default_gate",
    "default_instance",
    "paper_gate",
    "services",
    "serving",
]
