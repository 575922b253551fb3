"""Several client processes on one daemon: each gets its own, correct answers."""

from __future__ import annotations

import json

import rsca

from conftest import spawn_python


def test_two_client_processes_on_one_daemon_get_independent_results(daemon: rsca.Daemon) -> None:
    children = [spawn_python("_child_client.py", daemon.instance, str(s)) for s in (0, 1)]
    results = []
    for p in children:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
        results.append(json.loads(out.strip().splitlines()[-1]))
    a, b = results
    assert a["session"] != b["session"]
    for r in results:
        assert r["mismatches"] == 0 and r["steps"] == sum(r["returns"])
    # The mirrored L-layers play differently: the two children's episodes differ.
    assert a["returns"] != b["returns"]
    report = daemon.stop()
    assert report["accepted"] == 2
    assert report["decisions"] == a["steps"] + b["steps"] + 2 * 5  # + one reset per episode
