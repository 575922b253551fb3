"""``python -m rsca serve [--instance NAME]``: the rsca daemon in a Python process, until
Ctrl-C or SIGTERM (the same daemon as ``rsca serve``, for machines without the Rust binary).
``python -m rsca bench …`` is ``python -m rsca.bench``."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from typing import Any

from ._client import default_instance
from ._daemon import Daemon


def _serve(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m rsca serve")
    ap.add_argument(
        "--instance", default=None, help="service instance (default: $RSCA_INSTANCE or 'default')"
    )
    ap.add_argument("--session-wait", choices=["block", "spin", "hybrid"], default=None)
    ap.add_argument("--no-telemetry", action="store_true")
    a = ap.parse_args(argv)

    def _term(signum: int, frame: Any) -> None:
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, _term)
    cfg: dict[str, Any] = {}
    if a.session_wait:
        cfg["session_wait"] = a.session_wait
    if a.no_telemetry:
        cfg["telemetry"] = False
    daemon = Daemon(a.instance or default_instance(), **cfg)
    print(f"rsca daemon serving instance {daemon.instance!r}", flush=True)
    try:
        daemon.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        report = daemon.stop()
        print(f"rsca daemon stopped: {json.dumps(report)}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    if argv[0] == "serve":
        return _serve(argv[1:])
    if argv[0] == "bench":
        from .bench import main as bench_main

        return bench_main(argv[1:])
    print(f"unknown command {argv[0]!r}\n{__doc__}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
