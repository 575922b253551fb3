"""``rsca.phases``: thirds, warm-up decisions counted apart, the ``rsca demo --json`` shape."""

from __future__ import annotations

import json

import pytest

from rsca.gymnasium import Episode
from rsca.phases import PHASES, PhaseTally, phase_at


def test_phases_are_thirds() -> None:
    assert [phase_at(t, 9) for t in range(9)] == ["nominal"] * 3 + ["shifted"] * 3 + ["back"] * 3
    assert phase_at(2.999, 9.0) == "nominal" and phase_at(3.0, 9.0) == "shifted"
    assert phase_at(100, 9) == "back"
    with pytest.raises(ValueError, match="total"):
        phase_at(0, 0)


def test_tally_counts_post_warmup_decisions_per_phase() -> None:
    t = PhaseTally()
    t.add("nominal", slow=False, alpha=0.0, warming_up=True)  # before the fit
    t.add("nominal", slow=False, alpha=0.1, warming_up=True)  # the calibration window
    t.add("nominal", slow=False, alpha=0.2)
    t.add("shifted", slow=True, alpha=0.8, warming_up=False)
    t.add("shifted", slow=False, alpha=0.6)
    # An episode built by hand, without warming_up flags: every decision past the warm-up.
    ep = Episode(modes=[1, 0], alphas=[0.5, 0.5], uncertainties=[1.0, 1.0])
    t.record_episode("shifted", ep)
    t.record("back", None)
    assert t.warmup == 2
    s = t.summary()
    assert list(s) == list(PHASES)
    assert s["nominal"] == {"slow_share": 0.0, "mean_alpha": pytest.approx(0.2), "steps": 1}
    assert s["shifted"]["steps"] == 4 and s["shifted"]["slow_share"] == 0.5
    assert s["shifted"]["mean_alpha"] == pytest.approx(0.6)
    assert s["back"] == {"slow_share": None, "mean_alpha": None, "steps": 0}
    v = json.loads(t.to_json(shift={"parameter": "gravity"}))
    assert v == {"shift": {"parameter": "gravity"}, "phases": s}
    table = t.table(labels={"shifted": "g 15"}, extra={"return": {"nominal": 12.5}})
    lines = table.splitlines()
    assert len(lines) == 4 and "slow %" in lines[0] and "return" in lines[0]
    assert lines[2].split()[:5] == ["shifted", "g", "15", "4", "50.00"]
    assert lines[3].split()[1:4] == ["0", "-", "-"]
    with pytest.raises(ValueError, match="unknown phase"):
        t.add("later", slow=True, alpha=1.0)


def test_the_warming_up_flag_not_u_decides_what_counts() -> None:
    # In the calibration window U > 0 already: such decisions are warm-up ones all the same.
    t = PhaseTally()
    ep = Episode(
        modes=[0, 0, 0, 1],
        alphas=[0.0, 0.1, 0.2, 0.9],
        uncertainties=[0.0, 0.3, 0.3, 0.4],
        warming_up=[True, True, False, False],
    )
    t.record_episode("nominal", ep)
    assert t.warmup == 2
    assert t["nominal"].steps == 2 and t["nominal"].slow == 1
    assert t["nominal"].mean_alpha == pytest.approx(0.55)
    with pytest.raises(ValueError, match="one of each per decision"):
        t.record_episode("back", Episode(modes=[0, 0], alphas=[0.0, 0.0], warming_up=[True]))
