"""``rsca.Daemon``: host the daemon in this process, or attach to a running ``rsca serve``."""

from __future__ import annotations

import atexit
import contextlib
import json
import time
import weakref
from typing import Any

from . import _rsca
from ._client import default_instance
from ._errors import DaemonUnavailable, SpecError

__all__ = ["Daemon", "services", "serving"]

_hosted: weakref.WeakSet[Daemon] = weakref.WeakSet()

_CONFIG_FIELDS = set(json.loads(_rsca.default_daemon_config()))


class Daemon:
    """The rsca daemon, hosted on a background thread of this process or attached to.

    ``Daemon(instance)`` starts ``rsca_daemon::Daemon::run`` on a thread and returns once it
    serves ``instance`` (sessions then run on their own threads, training on the trainer's);
    it is the same daemon as ``rsca serve``, sharing nothing with Python but the process.
    ``Daemon.attach(instance)`` waits for a daemon that another process serves (``rsca
    serve``) and owns nothing: its ``stop()`` does not stop that daemon.

    Use it as a context manager, or call :meth:`stop`; a hosted daemon still running at
    interpreter exit is stopped then. Keyword arguments are ``rsca.toml`` fields, e.g.
    ``trainer_threads``, ``trainer_queue``, ``max_sessions``, ``max_sessions_per_client``
    (other processes' sessions each; this process's own are not limited),
    ``cleanup_interval_ms``,
    ``telemetry``, ``counters_interval_ms``, ``default_deadline_us``, ``session_wait``
    (``"block"``, ``"spin"`` or ``"hybrid"``), ``state_dir``, ``checkpoint_every``,
    ``memory_budget_mb`` (the bound on all sessions' declared buffers together; default half
    the machine's memory), ``idle_timeout_s`` (a session never stepped this long after it
    opened is reclaimed; 300, 0 = never), ``max_onnx_bytes`` (the largest ONNX L-layer file
    a session may name; 64 MiB); an unknown one is a :class:`rsca.SpecError`.
    """

    def __init__(
        self,
        instance: str | None = None,
        *,
        ready_timeout: float = 10.0,
        **config: Any,
    ) -> None:
        unknown = set(config) - _CONFIG_FIELDS
        if unknown:
            raise SpecError(f"unknown daemon settings: {', '.join(sorted(unknown))}")
        config["instance"] = instance or default_instance()
        self._instance: str = config["instance"]
        self._inner: Any = _rsca._Daemon(json.dumps(config), ready_timeout)
        self._attached = False
        _hosted.add(self)

    @classmethod
    def attach(cls, instance: str | None = None, *, timeout: float = 5.0) -> Daemon:
        """A handle on the daemon another process serves on ``instance`` (``rsca serve``),
        waiting up to ``timeout`` seconds for it; ``DaemonUnavailable`` if none appears."""
        inst = instance or default_instance()
        if not _rsca.serving(inst, timeout):
            raise DaemonUnavailable(f"no rsca daemon serves instance {inst!r} (waited {timeout} s)")
        self = cls.__new__(cls)
        self._instance = inst
        self._inner = None
        self._attached = True
        return self

    @property
    def instance(self) -> str:
        """The instance it serves."""
        return self._instance

    @property
    def hosted(self) -> bool:
        """True for a daemon hosted by this process, False for an attached one."""
        return not self._attached

    @property
    def running(self) -> bool:
        """Whether the daemon serves (an attached one: whether its hello service is up)."""
        if self._attached:
            return bool(_rsca.serving(self._instance, 0.0))
        return bool(self._inner.running)

    def stop(self) -> dict[str, int] | None:
        """Stops a hosted daemon (clients are told SHUTDOWN) and returns its report:
        ``accepted``, ``rejected``, ``dead_clients``, ``decisions``, ``deadline_misses``.
        Idempotent; returns None for an attached daemon."""
        if self._attached:
            return None
        return self._inner.stop()

    def serve_forever(self, poll: float = 0.2) -> None:
        """Blocks until the daemon stops or Python is interrupted (Ctrl-C, or SIGTERM turned
        into an exception by the caller), then stops it."""
        try:
            while self.running:
                time.sleep(poll)
        finally:
            self.stop()

    def __enter__(self) -> Daemon:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        kind = "attached" if self._attached else "hosted"
        return f"<rsca.Daemon {kind} instance={self._instance!r} running={self.running}>"


def serving(instance: str | None = None, timeout: float = 0.0) -> bool:
    """Whether a daemon serves ``instance``, waiting up to ``timeout`` seconds for one."""
    return bool(_rsca.serving(instance or default_instance(), timeout))


def services(instance: str) -> list[str]:
    """The iceoryx2 services of ``instance`` that exist now (after removing dead processes'
    resources); empty once its daemon and clients are gone."""
    return list(_rsca.services(instance))


@atexit.register
def _stop_hosted() -> None:
    for d in list(_hosted):
        with contextlib.suppress(Exception):  # best effort at exit
            d.stop()
