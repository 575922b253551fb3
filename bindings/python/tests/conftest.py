"""Shared fixtures: every test gets its own daemon instance name, and no iceoryx2 service of
that instance may outlive the test."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

import rsca
from rsca import _rsca

HERE = Path(__file__).resolve().parent


@pytest.fixture
def instance() -> Iterator[str]:
    """A fresh instance name; after the test, its services must all be gone."""
    inst = _rsca.random_instance("t")
    yield inst
    left: list[str] = []
    for _ in range(50):  # a session thread may take a cleanup period to let go
        left = rsca.services(inst)
        if not left:
            break
        time.sleep(0.05)
    assert left == [], f"shared memory left behind: {left}"


@pytest.fixture
def daemon(instance: str) -> Iterator[rsca.Daemon]:
    """A daemon hosted in this process on the test's instance."""
    d = rsca.Daemon(instance)
    try:
        yield d
    finally:
        d.stop()


def spawn_python(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    """A Python child process of this interpreter (stdout piped, text mode)."""
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.Popen(
        [sys.executable, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=e,
        cwd=str(HERE),
    )


def serve_subprocess(inst: str) -> subprocess.Popen[str]:
    """``python -m rsca serve`` on ``inst``, once it serves."""
    p = spawn_python("-m", "rsca", "serve", "--instance", inst)
    if not rsca.serving(inst, timeout=20.0):
        p.kill()
        out, err = p.communicate(timeout=10)
        raise AssertionError(f"rsca serve did not come up: {out} {err}")
    return p
