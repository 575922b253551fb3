"""``rsca._rsca.write_detection`` (a Python detection experiment through rsca-lab's metrics,
rows and files) on hand-made records whose metrics are worked out here by the definitions of
``rsca_lab::detection`` (20-decision trailing window, detection at a Slow-Mode share of ½),
and ``rsca.paper_gate()``."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import pytest

import rsca
from rsca import _rsca

N = 40
"""decisions per segment"""


def played(slow_at: list[int], returns: list[list[float]], fired: list[int]) -> dict[str, Any]:
    slow = [False] * (3 * N)
    for i in slow_at:
        slow[i] = True
    return {
        "slow": slow,
        "segment_starts": [0, N, 2 * N],
        "returns": returns,
        "shifted_fired": fired,
        "oracle": [],
        "nominal_error": None,
    }


def records() -> dict[str, Any]:
    """One shift, the Single Policy and the paper's gate, seeds 0 and 1.

    Single Policy: never slow; return 100 nominal, 40 shifted (loss 0.6: it hurts), 100 back.
    Paper, seed 0: slow at 0–3 (false alarms 4/40 = 0.1), at 45–89 (shifted share 35/40,
    back share 10/40). The trailing 20-decision window first holds 10 slow decisions at
    decision 54: a delay of 54 − 40 + 1 = 15. It last holds 10 at decision 99 (45–89 slow:
    109 − i ≥ 10): recovery 99 − 80 + 1 = 20. Seed 1: slow at 0–7 only (false alarms 0.2),
    never detected, recovery 0 (the window never reached ½ in the back segment).
    """
    gate = {
        k: v for k, v in rsca.paper_gate().items() if not (isinstance(v, float) and math.isinf(v))
    }
    sp = played([], [[100.0, 100.0], [40.0], [100.0]], [0, 0])
    p0 = played(list(range(4)) + list(range(45, 90)), [[100.0], [70.0], [90.0]], [35, 0])
    p1 = played(list(range(8)), [[100.0], [50.0], [100.0]], [0, 0])
    return {
        "command": "test",
        "quick": True,
        "segment_steps": N,
        "shifts": [{"env": "Hopper-v5", "knob": "gravity", "multiplier": 5.0, "why": "test"}],
        "variants": [{"gate": {**gate, "kind": "always_fast"}}, {"gate": gate}],
        "runs": [
            {"shift": 0, "variant": 0, "seed": 0, "played": sp},
            {"shift": 0, "variant": 0, "seed": 1, "played": copy.deepcopy(sp)},
            {"shift": 0, "variant": 1, "seed": 0, "played": p0},
            {"shift": 0, "variant": 1, "seed": 1, "played": p1},
        ],
        "traces": [
            {
                "shift": 0,
                "variant": 1,
                "seed": 0,
                "alpha": [0.1] * (3 * N),
                "signal": [0.2] * (3 * N),
            }
        ],
    }


def test_write_detection_computes_the_metrics_by_rsca_labs_definitions(tmp_path: Path) -> None:
    text, files = _rsca.write_detection(json.dumps(records()), str(tmp_path / "d"))
    s = json.loads(text)
    assert json.loads((tmp_path / "d" / "summary.json").read_text()) == s
    names = sorted(Path(f).name for f in files)
    assert names == ["hopper.png", "summary.csv", "summary.json"], names
    assert (tmp_path / "d" / "hopper.png").stat().st_size > 0
    assert s["experiment"] == "detection" and s["seeds"] == [0, 1] and s["segment_steps"] == N
    assert s["window"] == 20

    [shift] = s["shifts"]
    assert shift["env"] == "Hopper-v5" and shift["shift"] == "gravity×5"
    assert shift["single_policy_loss"] == pytest.approx(0.6)
    assert shift["hurts"] is True
    # Unknown in the Python runs: no oracle, no nominal error.
    assert shift["oracle_shift"] is None and shift["nominal_error"] is None
    assert shift["visible"] is False

    rows = {r["variant"]: r for r in s["rows"]}
    assert list(rows) == ["single_policy", "disagreement-none-sample"], list(rows)
    sp, paper = rows["single_policy"], rows["disagreement-none-sample"]
    assert sp["signal"] is None and sp["false_alarm_rate"]["mean"] == 0.0
    assert sp["detection_delay"] == [None, None] and sp["detected_fraction"] == 0.0
    assert sp["shifted_loss"]["per_seed"] == pytest.approx([0.6, 0.6])

    assert paper["signal"] == "disagreement" and paper["calibration"] == "none"
    assert paper["false_alarm_rate"]["per_seed"] == pytest.approx([0.1, 0.2])
    assert paper["false_alarm_rate"]["mean"] == pytest.approx(0.15)
    assert paper["detection_delay"] == [15, None]
    assert paper["mean_delay"] == pytest.approx(15.0)
    assert paper["detected_fraction"] == pytest.approx(0.5)
    assert paper["recovery_steps"] == [20, 0]
    assert paper["shifted_slow_share"]["per_seed"] == pytest.approx([35 / 40, 0.0])
    assert paper["back_slow_share"]["per_seed"] == pytest.approx([0.25, 0.0])
    assert paper["nominal_return"]["mean"] == pytest.approx(100.0)
    assert paper["shifted_return"]["per_seed"] == pytest.approx([70.0, 50.0])
    # The loss is taken against the Single Policy's nominal return (100) to the floor (0).
    assert paper["shifted_loss"]["per_seed"] == pytest.approx([0.3, 0.5])
    assert paper["shifted_fired"] == [35, 0]
    assert paper["nominal_error"]["mean"] is None

    csv = (tmp_path / "d" / "summary.csv").read_text().splitlines()
    assert len(csv) == 1 + 2, csv
    [cand] = s["choice"]["candidates"]
    assert cand["variant"] == "disagreement-none-sample"
    assert cand["worst_false_alarm"] == pytest.approx(0.15) and cand["admissible"] is False
    assert (cand["hurting_detected"], cand["hurting"]) == (0, 1)
    # The rule counts an undetected seed as the whole segment: (15 + 40) / 2.
    assert cand["mean_delay"] == pytest.approx(27.5)
    assert cand["mean_shifted_loss"] == pytest.approx(0.4)


def malformed() -> list[tuple[str, dict[str, Any] | str]]:
    cases: list[tuple[str, dict[str, Any] | str]] = []

    def case(name: str, edit: Any) -> None:
        r = records()
        edit(r)
        cases.append((name, r))

    case("no single policy", lambda r: r.update(variants=r["variants"][1:], runs=r["runs"][2:]))
    case("a seed missing", lambda r: r["runs"].pop())
    case("a run twice", lambda r: r["runs"].append(copy.deepcopy(r["runs"][0])))
    case(
        "segment starts descending",
        lambda r: r["runs"][2]["played"].update(segment_starts=[0, 80, 40]),
    )
    case(
        "segment start past the end",
        lambda r: r["runs"][2]["played"].update(segment_starts=[0, 40, 500]),
    )
    case("more fired than slow", lambda r: r["runs"][2]["played"].update(shifted_fired=[36, 0]))
    case("variant index out of range", lambda r: r["runs"][3].update(variant=2))
    case("shift index out of range", lambda r: r["runs"][3].update(shift=1))
    case("unknown field", lambda r: r["runs"][0]["played"].update(oracle_shift=1.0))
    case("two returns lists", lambda r: r["runs"][0]["played"].update(returns=[[1.0], [1.0]]))
    case("no shifts", lambda r: r.update(shifts=[]))
    case("zero segment steps", lambda r: r.update(segment_steps=0))
    case("a bad gate", lambda r: r["variants"][1]["gate"].update(tau=-1.0))
    case("a bad multiplier", lambda r: r["shifts"][0].update(multiplier=0.0))
    case("trace lengths differ", lambda r: r["traces"][0].update(signal=[0.2]))
    cases.append(("not JSON", "{"))
    cases.append(("NaN return", json.dumps(records()).replace("40.0]", "NaN]", 1)))
    return cases


@pytest.mark.parametrize("name,rec", malformed(), ids=[c[0] for c in malformed()])
def test_malformed_detection_records_raise_spec_error(
    tmp_path: Path, name: str, rec: dict[str, Any] | str
) -> None:
    text = rec if isinstance(rec, str) else json.dumps(rec)
    with pytest.raises(rsca.SpecError, match="detection records"):
        _rsca.write_detection(text, str(tmp_path / "d"))
    assert not (tmp_path / "d").exists(), name


def test_paper_gate_is_the_papers_and_differs_from_the_default_only_in_the_gate_input() -> None:
    paper, default = rsca.paper_gate(), rsca.default_gate()
    assert paper["kind"] == "rsca"
    assert paper["signal"] == "disagreement" and paper["calibration"] == "none"
    # SPEC.md's gate: β 0.9, τ 0.5, k 10, sampled selection, no shock term.
    assert (paper["beta"], paper["tau"], paper["k"]) == (0.9, 0.5, 10.0)
    assert paper["selection"] == "sample" and math.isinf(paper["theta_shock"])
    assert set(paper) == set(default)
    differ = {k for k in paper if paper[k] != default[k]}
    assert differ <= {"signal", "calibration", "quantile", "selection", "episode_probe"}, differ
    # The paper carries α over episodes; the project's gate starts each one afresh.
    assert paper["episode_probe"] is False and default["episode_probe"] is True
    # Fresh dicts: changing one does not change the next.
    paper["tau"] = 9.0
    assert rsca.paper_gate()["tau"] == 0.5
