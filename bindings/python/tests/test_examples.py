"""Every example of examples/python runs in its short mode and prints what it measured
(sb3_l_layer.py needs the optional stable-baselines3 and is not run here); the shift examples
print the gate per phase (nominal, shifted, back) as a table and, with ``--json``, as one JSON
object of ``rsca demo --json``'s ``phases`` shape, and beside rsca's return per phase the
control's (the same L-layer alone): the table's ``return``, ``alone`` and ``ratio`` columns,
the JSON's ``phases.<phase>.return`` and ``control.<phase>.return``."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

EXAMPLES = Path(__file__).resolve().parents[3] / "examples" / "python"


def run_process(name: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    p = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    return p


def run(name: str, *args: str, timeout: float = 300) -> str:
    return run_process(name, *args, timeout=timeout).stdout


def run_json(name: str, *args: str) -> tuple[dict[str, Any], str]:
    """Runs with ``--json``: stdout is exactly one JSON object; returns it and stderr (where
    the human-readable output went)."""
    p = run_process(name, *args, "--json")
    return json.loads(p.stdout), p.stderr


PHASES = ["nominal", "shifted", "back"]


def check_return(ph: dict[str, Any]) -> float | None:
    """A phase's ``return`` and ``episodes``: the mean over the episodes that ended in it,
    finite, null exactly when none ended; returns the mean."""
    assert isinstance(ph["episodes"], int) and ph["episodes"] >= 0, ph
    if ph["episodes"] == 0:
        assert ph["return"] is None, ph
    else:
        assert isinstance(ph["return"], float) and math.isfinite(ph["return"]), ph
    return ph["return"]


def check_phases(phases: dict[str, Any]) -> list[int]:
    """``rsca demo --json``'s ``phases`` shape; returns the steps of each phase."""
    assert list(phases) == PHASES, phases
    steps = []
    for name, ph in phases.items():
        assert set(ph) == {"slow_share", "mean_alpha", "steps", "return", "episodes"}, ph
        assert isinstance(ph["steps"], int) and ph["steps"] >= 0, ph
        for k in ("slow_share", "mean_alpha"):
            if ph["steps"] == 0:
                assert ph[k] is None, (name, ph)
            else:
                assert 0.0 <= ph[k] <= 1.0, (name, ph)
        check_return(ph)
        steps.append(ph["steps"])
    return steps


def check_control(v: dict[str, Any]) -> list[float | None]:
    """``control.<phase>.{return, episodes}`` (``rsca demo --json``'s ``control``); returns
    the control's mean return per phase."""
    control = v["control"]
    assert [k for k in control if k in PHASES] == PHASES, control
    for name in PHASES:
        assert {"return", "episodes"} <= set(control[name]), control
    return [check_return(control[name]) for name in PHASES]


def table_steps(text: str) -> list[int]:
    """The steps column of rsca.phases' table (one row per phase, in order)."""
    rows = re.findall(r"^(nominal|shifted|back)\s+.*?\s(\d+)\s+(\d+\.\d+|-)\s+", text, re.M)
    assert [r[0] for r in rows] == PHASES, text
    return [int(r[1]) for r in rows]


def table_returns(text: str) -> list[tuple[float | None, float | None, float | None]]:
    """The last three columns of rsca.phases' table with a control: per phase rsca's return,
    the L-layer alone's and their ratio (None where the table prints ``—``)."""
    head = next(line for line in text.splitlines() if line.startswith("phase "))
    assert head.split()[-3:] == ["return", "alone", "ratio"], head
    assert "ratio: return / alone; — where no episode ended" in text, text
    num = r"(-?\d+\.\d+|—)"
    rows = re.findall(rf"^(nominal|shifted|back)\s.*\s{num}\s+{num}\s+{num}$", text, re.M)
    assert [r[0] for r in rows] == PHASES, text
    return [tuple(None if x == "—" else float(x) for x in r[1:]) for r in rows]  # type: ignore[misc]


def printed(x: float) -> Any:
    """``x`` as the table rounds it: 3 decimals below 10, else 1."""
    return pytest.approx(x, abs=0.00051 if abs(x) < 10 else 0.051)


def check_table_returns(text: str, v: dict[str, Any]) -> None:
    """The table's return columns are the JSON's figures and the ratio is return / alone
    (``—`` where a side ended no episode in the phase)."""
    rows = table_returns(text)
    for name, (ours, alone, ratio) in zip(PHASES, rows, strict=True):
        x, y = v["phases"][name]["return"], v["control"][name]["return"]
        assert (ours is None, alone is None) == (x is None, y is None), (name, rows, v)
        if x is not None:
            assert ours == printed(x), (name, rows)
        if y is not None:
            assert alone == printed(y), (name, rows)
        if x is None or y is None or y <= 0:
            assert ratio is None, (name, rows)
        else:
            assert ratio == printed(x / y), (name, rows)


def test_cartpole_gravity_sweep(tmp_path: Path) -> None:
    out = run("cartpole_gravity_sweep.py", "--quick", "--out", str(tmp_path))
    assert re.search(r"^\s+0\.0\s+-?\d+\.\d+", out, re.M)
    assert re.search(r"^\s+0\.9\s+-?\d+\.\d+", out, re.M)
    for beta in ("0.0", "0.9"):
        assert (tmp_path / f"beta{beta}" / "hysteresis_loop.png").is_file()
        assert (tmp_path / f"beta{beta}" / "summary.json").is_file()


def test_mujoco_hopper_mass_prints_the_gate_per_phase() -> None:
    v, err = run_json("mujoco_hopper_mass.py", "--quick")
    assert "task hopper" in err
    steps = check_phases(v["phases"])
    # Two episodes per phase, all after the warm-up: every phase has decisions.
    assert all(s > 0 for s in steps), v
    assert table_steps(err) == steps
    assert re.search(r"^shifted\s+×3\s", err, re.M), err
    assert v["shift"]["parameter"] == "torso mass" and v["shift"]["multiplier"] == 3.0
    # rsca's return per phase beside the PD controller alone's: two episodes per phase on
    # each side, each ended inside its phase; Hopper's reward is > 0 while it is healthy.
    assert check_control(v) == [v["control"][p]["return"] for p in PHASES]
    for p in PHASES:
        assert v["phases"][p]["episodes"] == v["control"][p]["episodes"] == 2, v
        assert v["phases"][p]["return"] > 0 and v["control"][p]["return"] > 0, v
    check_table_returns(err, v)


def test_pybullet_cartpole_inline_is_a_function_of_its_seeds_and_takes_the_quantile() -> None:
    """``--inline --quantile``: the same phases and U twice; and the quantile reaches the gate
    (τ at the median of the nominal surprise puts about half the nominal decisions above it,
    where the default's q 0.999 puts none)."""
    args = ("--quick", "--inline", "--quantile", "0.5")
    (v1, _), (v2, _) = (
        run_json("pybullet_cartpole.py", *args),
        run_json("pybullet_cartpole.py", *args),
    )
    assert v1["phases"] == v2["phases"]
    assert v1["details"]["max_u"] == v2["details"]["max_u"]
    assert v1["control"] == v2["control"]
    assert v1["phases"]["nominal"]["slow_share"] > 0.2, v1["phases"]


def test_pybullet_cartpole_prints_the_gate_per_phase() -> None:
    v, err = run_json("pybullet_cartpole.py", "--quick")
    steps = check_phases(v["phases"])
    assert all(s > 0 for s in steps), v
    assert table_steps(err) == steps
    assert re.search(r"^shifted\s+g 25\s", err, re.M), err
    assert v["shift"] == {
        "parameter": "gravity",
        "multiplier": 25.0 / 9.8,
        "nominal": 9.8,
        "shifted": 25.0,
        "unit": "m/s²",
    }
    # rsca's return per phase beside the controller alone's, two episodes each; the reward is
    # 1 per step, so rsca's mean return is its mean episode length, and at most 300.
    check_control(v)
    for p in PHASES:
        assert v["phases"][p]["episodes"] == v["control"][p]["episodes"] == 2, v
        assert v["phases"][p]["return"] == pytest.approx(v["details"]["mean_len"][p]), v
        assert 1.0 <= v["control"][p]["return"] <= 300.0, v
    check_table_returns(err, v)


def test_control_100hz() -> None:
    out = run("control_100hz.py", "--seconds", "1")
    assert "100 ticks at 100 Hz" in out and "9.8 → 98.0 → 9.8" in out
    assert re.search(r"late > 2 ms: \d+", out) and "deadline misses" in out
    assert re.search(r"\d+ not explained by a host stall, \d+ in one", out)
    assert re.search(r"the control's step .*: p50 \d+\.\d  p99 \d+\.\d µs", out), out
    # One decision per tick, all after the warm-up, the ticks split in thirds.
    assert table_steps(out) == [34, 33, 33]
    # The L-layer alone balances at g 9.8 for 500 ticks: no episode of its ends in the first
    # 34, and the table says so rather than print the running episode's return.
    rows = table_returns(out)
    assert rows[0][1] is None and rows[0][2] is None, out


def test_control_100hz_json() -> None:
    # 5 s: the L-layer alone loses the pole at g 98 within the shifted phase's 167 ticks.
    v, err = run_json("control_100hz.py", "--seconds", "5")
    assert "500 ticks at 100 Hz" in err
    assert check_phases(v["phases"]) == [167, 167, 166]
    assert v["ticks"] == 500 and v["shift"]["shifted"] == 98.0
    check_control(v)
    c = v["control"]
    # The episode it begins at tick 0 lasts up to 500 ticks: none of its ends at nominal.
    assert c["nominal"]["episodes"] == 0 and c["nominal"]["return"] is None, c
    assert c["shifted"]["episodes"] >= 1 and 1.0 <= c["shifted"]["return"] <= 500.0, c
    assert c["episodes"] == sum(c[p]["episodes"] for p in PHASES), c
    assert sum(v["phases"][p]["episodes"] for p in PHASES) == v["episodes"], v
    assert 0.0 < c["step_us"]["p50"] < 1000.0, c
    check_table_returns(err, v)
    assert isinstance(v["late_ticks"], int) and isinstance(v["deadline_misses"], int)
    # Each late tick and each miss is sorted once, into the host's or the rest.
    lapses = v["host_misses"] + v["rsca_misses"]
    assert lapses == v["late_ticks"] + v["deadline_misses"], v
    assert v["canary"]["wakes"] > 500, v["canary"]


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


def test_detection_mujoco_writes_the_report_rows_and_ignores_workers(tmp_path: Path) -> None:
    """The MuJoCo detection rows (Hopper and InvertedPendulum, each with its controller as a
    client-side L-layer) where the report's detection section reads them
    (``detection_mujoco/summary.json``, rsca-lab's ``DetectionSummary``, a PNG per
    environment), the same from one worker as from two apart from the command line."""
    summaries = []
    for workers in ("1", "2"):
        out = run(
            "detection_mujoco.py", "--quick", "--workers", workers, "--out", str(tmp_path / workers)
        )
        for env, sh in (("Hopper-v5", "gravity×5"), ("InvertedPendulum-v5", "actuator×0.2")):
            line = rf"^\s+{env}\s+{sh}\s+-?\d+\.\d+\s+(yes|no)\s+single_policy\s"
            assert re.search(line, out, re.M), out
        d = tmp_path / workers / "detection_mujoco"
        for f in ("summary.json", "summary.csv", "hopper.png", "invertedpendulum.png"):
            assert (d / f).is_file(), f
        s = json.loads((d / "summary.json").read_text())
        assert s["experiment"] == "detection" and s["quick"] is True and s["seeds"] == [0]
        assert s["segment_steps"] == 100
        assert [(x["env"], x["shift"]) for x in s["shifts"]] == [
            ("Hopper-v5", "gravity×5"),
            ("Hopper-v5", "torso_mass×5"),
            ("InvertedPendulum-v5", "gravity×4"),
            ("InvertedPendulum-v5", "actuator×0.2"),
        ]
        variants = {r["variant"] for r in s["rows"]}
        expected = {"single_policy", "disagreement-none-sample", "cusum-threshold"}
        assert expected <= variants, variants
        for x in s["shifts"]:
            # The Python side knows neither the oracle shift nor the model's nominal error.
            assert x["oracle_shift"] is None and x["nominal_error"] is None
        for r in s["rows"]:
            assert r["shifted_return"]["per_seed"][0] is not None
            assert 0.0 <= r["false_alarm_rate"]["mean"] <= 1.0
            if r["variant"] == "single_policy":
                assert r["false_alarm_rate"]["mean"] == 0.0
        s.pop("command")
        summaries.append(s)
    assert summaries[0] == summaries[1]


def test_stress_mujoco_writes_the_four_agents_sweeps(tmp_path: Path) -> None:
    """Hopper's stress rows in rsca sweep's layout: one directory per agent, levels ×1, ×3,
    ×5 of the gravity, the knob recorded."""
    out = run("stress_mujoco.py", "--quick", "--quiet", "--out", str(tmp_path))
    assert re.search(r"^\s+5\s+-?\d+\.\d+\s+-?\d+\.\d+\s+-?\d+\.\d+\s+-?\d+\.\d+\s", out, re.M), out
    for agent in ("single_policy", "full_ensemble", "rsca_paper", "rsca_default"):
        d = tmp_path / "stress" / f"hopper-{agent}"
        for f in ("summary.json", "levels.csv", "config.toml"):
            assert (d / f).is_file(), (agent, f)
        s = json.loads((d / "summary.json").read_text())
        assert s["levels"] == [1.0, 3.0, 5.0], (agent, s["levels"])
        assert s["knob"] == "gravity", (agent, s["knob"])
        calls, decisions = s["h_layer_calls"]["mean"], s["decisions"]["mean"]
        assert (
            s["gate"]
            == {
                "single_policy": "alwaysfast",
                "full_ensemble": "alwaysslow",
                "rsca_paper": "rsca",
                "rsca_default": "rsca",
            }[agent]
        )
        if agent == "single_policy":
            assert calls == 0, calls
        if agent == "full_ensemble":
            # The planner at every decision; its runs are rsca_default's comparison.
            assert s["full_ensemble"] is None and calls == decisions > 0
        if agent == "rsca_default":
            assert s["full_ensemble"] is not None
