"""The exceptions rsca raises (the Rust extension raises these very classes)."""

from __future__ import annotations

__all__ = [
    "DaemonUnavailable",
    "OnnxError",
    "ProtocolError",
    "RscaError",
    "SpecError",
    "Timeout",
]


class RscaError(Exception):
    """Base class of every rsca error (also raised for iceoryx2 failures)."""


class SpecError(RscaError, ValueError):
    """A session spec, an observation, an action or an argument is invalid.

    Raised before anything is sent: wrong shape or dtype, NaN/inf values, a space the protocol
    cannot carry, or a spec the daemon rejected (SPEC_INVALID).
    """


class OnnxError(SpecError):
    """The daemon refused the session's ONNX L-layer file (ONNX_INVALID).

    ``reason`` says which case: ``"missing"``, ``"unreadable"`` (a directory, a FIFO, no
    permission), ``"too_large"`` (over the daemon's ``max_onnx_bytes``), ``"malformed"`` (not
    a model the daemon can load), ``"input_shape"``, ``"output_shape"``, or ``"changed"`` (a
    resumed session whose file is not the one its checkpoint was made with).
    """

    reason: str | None = None


class DaemonUnavailable(RscaError):
    """No daemon serves the instance, it died, or it is shutting down."""


class ProtocolError(RscaError):
    """The daemon refused a message or broke the protocol.

    ``code`` is the protocol's error-code name (``"TooManySessions"``, ``"SessionClosed"``, …)
    when the daemon sent one, else ``None``.
    """

    code: str | None = None


class Timeout(RscaError, TimeoutError):
    """The daemon is alive but did not answer within the client's timeout."""
