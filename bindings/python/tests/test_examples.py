"""Every example of examples/python runs in its short mode and prints what it measured
(sb3_l_layer.py needs the optional stable-baselines3 and is not run here)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[3] / "examples" / "python"


def run(name: str, *args: str, timeout: float = 300) -> str:
    p = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    return p.stdout


def test_cartpole_gravity_sweep(tmp_path: Path) -> None:
    out = run("cartpole_gravity_sweep.py", "--quick", "--out", str(tmp_path))
    assert re.search(r"^\s+0\.0\s+-?\d+\.\d+", out, re.M)
    assert re.search(r"^\s+0\.9\s+-?\d+\.\d+", out, re.M)
    for beta in ("0.0", "0.9"):
        assert (tmp_path / f"beta{beta}" / "hysteresis_loop.png").is_file()
        assert (tmp_path / f"beta{beta}" / "summary.json").is_file()


def test_mujoco_hopper_mass() -> None:
    out = run("mujoco_hopper_mass.py", "--quick")
    assert "task hopper" in out
    assert len(re.findall(r"^\s+×\S+( again)?\s+2\s+\d+", out, re.M)) == 3


def test_pybullet_cartpole() -> None:
    out = run("pybullet_cartpole.py", "--quick")
    assert len(re.findall(r"^\s+(9\.8|25\.0)\s+2\s+\d+\.\d", out, re.M)) == 3


def test_control_100hz() -> None:
    out = run("control_100hz.py", "--seconds", "1")
    assert "100 ticks at 100 Hz" in out
    assert re.search(r"late > 2 ms: \d+", out) and "deadline misses" in out


def test_multi_client() -> None:
    out = run("multi_client.py", "--clients", "2", "--seconds", "2")
    assert len(re.findall(r"^\s+[01]\s+\d+\.\d\s+\d+", out, re.M)) == 2
    assert "daemon: 2 sessions" in out


@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*.py")))
def test_every_example_says_how_to_run_it(name: str) -> None:
    text = (EXAMPLES / name).read_text()
    assert text.startswith('"""') and f"python examples/python/{name}" in text


def test_experiments_mujoco_writes_the_report_rows_and_ignores_workers(tmp_path: Path) -> None:
    """Both MuJoCo rows in rsca sweep's format where `rsca experiment report` reads them, the
    same files from one worker as from two (inline training: each run a function of its
    seed)."""
    for workers in ("1", "2"):
        out = run(
            "experiments_mujoco.py",
            "--quick",
            "--quiet",
            "--workers",
            workers,
            "--out",
            str(tmp_path / workers),
        )
        assert re.search(r"^\s+Hopper-v5\s+\d+\.\d+ ± \d+\.\d+", out, re.M), out
        assert re.search(r"^\s+Ant-v5\s+\d+\.\d+ ± \d+\.\d+", out, re.M), out
    for env in ("hopper", "ant"):
        d1, d2 = tmp_path / "1" / "mujoco" / env, tmp_path / "2" / "mujoco" / env
        for f in ("summary.json", "levels.csv", "config.toml", "hysteresis_loop.png"):
            assert (d1 / f).is_file(), f
        s = json.loads((d1 / "summary.json").read_text())
        assert s["levels"] == [1.0, 2.0, 3.0] and len(s["seeds"]) == 2
        assert s["full_ensemble"] is not None and s["compute_savings"] is not None
        # The Full Ensemble plans every step; RSCA, with U ≪ τ here, almost never.
        assert s["full_ensemble"]["h_layer_calls"]["mean"] > 10 * s["h_layer_calls"]["mean"]
        assert (d1 / "summary.json").read_bytes() == (d2 / "summary.json").read_bytes()
        assert (d1 / "levels.csv").read_bytes() == (d2 / "levels.csv").read_bytes()
