"""``rsca.phases``: thirds, warm-up decisions counted apart, the ``rsca demo --json`` shape,
the returns beside a control's."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

from rsca.gymnasium import Episode
from rsca.phases import PHASES, PhaseTally, alone_episode, phase_at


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
    ep = Episode(ret=7.5, modes=[1, 0], alphas=[0.5, 0.5], uncertainties=[1.0, 1.0])
    t.record_episode("shifted", ep)
    t.record("back", None)
    assert t.warmup == 2
    s = t.summary()
    assert list(s) == list(PHASES)
    assert s["nominal"] == {
        "slow_share": 0.0,
        "mean_alpha": pytest.approx(0.2),
        "steps": 1,
        "return": None,
        "episodes": 0,
    }
    assert s["shifted"]["steps"] == 4 and s["shifted"]["slow_share"] == 0.5
    assert s["shifted"]["mean_alpha"] == pytest.approx(0.6)
    # record_episode counts the episode's return too: it ended in the phase.
    assert s["shifted"]["return"] == 7.5 and s["shifted"]["episodes"] == 1
    assert s["back"] == {
        "slow_share": None,
        "mean_alpha": None,
        "steps": 0,
        "return": None,
        "episodes": 0,
    }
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


def test_returns_beside_the_control() -> None:
    """Mean return per episode that ended in the phase, ``—``/None where none did, the ratio
    only where both sides have one; the control's ``returns()`` is rsca demo's ``control``."""
    t, control = PhaseTally(), PhaseTally()
    t.add_return("nominal", 500.0)
    t.add_return("shifted", 200.0)
    t.add_return("shifted", 100.0)
    control.add_return("shifted", 100.0)
    control.add_return("back", 80.0)
    assert t["shifted"].mean_return == 150.0 and t["back"].mean_return is None
    assert control.returns() == {
        "nominal": {"return": None, "episodes": 0},
        "shifted": {"return": 100.0, "episodes": 1},
        "back": {"return": 80.0, "episodes": 1},
    }
    v = json.loads(t.to_json(control=control.returns()))
    assert v["phases"]["shifted"]["return"] == 150.0 and v["control"]["back"]["return"] == 80.0
    assert v["control"]["nominal"]["return"] is None
    lines = t.table(control=control).splitlines()
    assert lines[0].split()[-3:] == ["return", "alone", "ratio"]
    assert lines[1].split()[-3:] == ["500.0", "—", "—"]
    assert lines[2].split()[-3:] == ["150.0", "100.0", "1.500"]
    assert lines[3].split()[-3:] == ["—", "80.0", "—"]
    assert "rsca's and the same L-layer's alone" in lines[4]
    assert lines[5] == "ratio: return / alone; — where no episode ended"
    # Without a control the table is as before: no return columns.
    assert "alone" not in t.table()
    with pytest.raises(ValueError, match="finite"):
        t.add_return("back", math.nan)


def test_alone_episode_is_the_policy_alone_on_the_seeded_reset() -> None:
    """The control's episode: ``reset(seed)``, the policy until the episode ends or
    ``max_steps``; the return is the rewards' sum (CartPole: 1 per step)."""
    env = gym.make("CartPole-v1")
    w = np.array([[0.0, -0.1, -1.0, -0.5], [0.0, 0.1, 1.0, 0.5]], np.float32)

    def policy(obs: np.ndarray) -> int:
        return int(np.argmax(w @ obs))

    assert alone_episode(env, policy, seed=3) == 500.0  # balances until the time limit
    assert alone_episode(env, policy, seed=3, max_steps=40) == 40.0
    assert alone_episode(env, lambda obs: 0, seed=3) == alone_episode(env, lambda obs: 0, seed=3)
    assert 5.0 <= alone_episode(env, lambda obs: 0, seed=3) < 40.0  # pushing left: it falls
