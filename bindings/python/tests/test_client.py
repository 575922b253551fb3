"""The client against a real daemon: round trips, input checks, failures, signals."""

from __future__ import annotations

import json
import signal
import threading
import time

import gymnasium as gym
import numpy as np
import pytest

import rsca
import rsca.gymnasium
import rsca.monitor
from rsca import _rsca
from rsca._client import build_spec

from conftest import serve_subprocess

# A hand-made CartPole L-layer: push toward where the pole falls (argmax of W·s + b).
W = np.array([[0.0, -0.1, -1.0, -0.5], [0.0, 0.1, 1.0, 0.5]], dtype=np.float32)
B = np.zeros(2, dtype=np.float32)


def expected(obs: np.ndarray) -> int:
    return int(np.argmax(W @ np.asarray(obs, dtype=np.float32) + B))


def cartpole_client(instance: str, **kw) -> rsca.Client:
    kw.setdefault("gate", "always_fast")
    kw.setdefault("warmup_steps", 1_000_000)
    return rsca.Client(4, 2, task="cartpole", l_layer=(W, B), instance=instance, **kw)


@pytest.mark.parametrize("wait", ["spin", "block", "hybrid"])
def test_round_trip_with_gymnasium_cartpole(daemon: rsca.Daemon, wait: str) -> None:
    env = gym.make("CartPole-v1")
    with cartpole_client(daemon.instance, wait=wait) as c:
        obs, _ = env.reset(seed=1)
        a = c.reset(obs)
        assert isinstance(a, int) and a == expected(obs)
        seq = c.last.seq
        steps = 0
        for _ in range(300):
            obs, r, term, trunc, _ = env.step(a)
            a = c.step(obs, r, term, trunc)
            steps += 1
            assert c.last.seq == seq + 1
            seq = c.last.seq
            if term or trunc:
                assert a is None and c.last.done
                obs, _ = env.reset()
                a = c.reset(obs)
                seq = c.last.seq
            else:
                assert a == expected(obs)
                assert c.last.mode == "fast" and c.last_slow is False
            assert c.last.round_trip_us > 0 and c.last.total_us >= 0
    assert c.closed
    report = daemon.stop()
    assert report["accepted"] == 1 and report["decisions"] >= steps


def test_float64_and_lists_are_cast_once(daemon: rsca.Daemon) -> None:
    rng = np.random.default_rng(0)
    with cartpole_client(daemon.instance) as c:
        c.reset(np.zeros(4, np.float32))
        for _ in range(50):
            x64 = rng.normal(size=4)
            a64 = c.step(x64, 1.0)
            a32 = c.step(x64.astype(np.float32), 1.0)
            alist = c.step(list(x64), 1.0)
            strided = np.repeat(x64.astype(np.float32), 2)[::2]  # non-contiguous float32
            astr = c.step(strided, 1.0)
            assert a64 == a32 == alist == astr == expected(x64.astype(np.float32))


def test_bad_inputs_raise_spec_error_before_anything_is_sent(daemon: rsca.Daemon) -> None:
    with cartpole_client(daemon.instance) as c:
        c.reset(np.zeros(4, np.float32))
        seq = c.last.seq
        bad = [
            np.zeros(3, np.float32),  # wrong length
            np.zeros((2, 2), np.float32),  # wrong shape
            np.zeros(4, np.int64),  # wrong dtype
            np.zeros(4, np.complex64),
            np.array([0, 0, np.nan, 0]),  # NaN
            np.array([0, np.inf, 0, 0], np.float32),
            np.array([0, 1e39, 0, 0]),  # finite float64, inf as float32
            "abcd",
            None,
        ]
        for obs in bad:
            with pytest.raises(rsca.SpecError):
                c.step(obs, 1.0)
        with pytest.raises(rsca.SpecError):
            c.step(np.zeros(4, np.float32), float("nan"))
        with pytest.raises(rsca.SpecError):
            c.step(np.zeros(4, np.float32), 1.0, difficulty=float("inf"))
        with pytest.raises(ValueError):  # SpecError is a ValueError
            c.reset(np.ones(5))
        # Nothing reached the daemon: the next message is the very next seq.
        c.step(np.zeros(4, np.float32), 1.0)
        assert c.last.seq == seq + 1


def test_client_l_layer_actions_are_checked(daemon: rsca.Daemon) -> None:
    with rsca.Client(4, 2, task="cartpole", instance=daemon.instance, warmup_steps=100) as c:
        with pytest.raises(rsca.SpecError, match="action="):
            c.reset(np.zeros(4))
        for bad in (2, -1, 0.5, "x", np.array([0, 1])):
            with pytest.raises(rsca.SpecError):
                c.reset(np.zeros(4), action=bad)
        # During the warm-up the client's own action is the one played.
        assert c.reset(np.zeros(4), action=1) == 1
        assert c.step(np.zeros(4), 1.0, action=np.int64(0)) == 0
    with rsca.Client(3, ([-2.0], [2.0]), task="pendulum", instance=daemon.instance) as c:
        with pytest.raises(rsca.SpecError):
            c.reset(np.zeros(3), action=np.zeros(2))
        out = c.reset(np.zeros(3), action=np.array([0.75]))
        assert out.dtype == np.float32 and out.tolist() == [0.75]


def test_callable_policy_is_the_l_layer(daemon: rsca.Daemon) -> None:
    calls = []

    def policy(obs):
        calls.append(obs)
        return expected(obs)

    env = gym.make("CartPole-v1")
    c = rsca.Client.for_env(env, instance=daemon.instance, l_layer=policy, warmup_steps=10_000)
    with c:
        ep = rsca.gymnasium.run_episode(env, c, seed=2, max_steps=50)
    assert ep.steps == 50 and ep.truncated and len(calls) == 50  # the final step needs none
    assert ep.modes == [0] * 50


def test_bad_specs_raise_spec_error(instance: str) -> None:
    with pytest.raises(rsca.SpecError):
        rsca.Client(4, 2, task="hopper", instance=instance)  # hopper needs obs 11
    with pytest.raises(rsca.SpecError):
        rsca.Client(4, 2, gate={"beta": 2.0}, instance=instance)
    with pytest.raises(rsca.SpecError):
        rsca.Client(4, 2, gate={"nonsense": 1}, instance=instance)
    with pytest.raises(rsca.SpecError):
        rsca.Client(gym.spaces.Box(-1, 1, (2, 2)), 2, instance=instance)
    with pytest.raises(rsca.SpecError):
        rsca.Client(4, gym.spaces.Box(-np.inf, np.inf, (1,)), instance=instance)
    with pytest.raises(rsca.SpecError):
        rsca.Client(4, 2, l_layer=(np.zeros(7), np.zeros(2)), instance=instance)
    with pytest.raises(rsca.SpecError):
        rsca.Client(4, 2, instance="bad/name")
    with pytest.raises(rsca.SpecError):
        rsca.Client(4, 2, instance=instance, wait="sometimes")


def test_no_daemon_is_daemon_unavailable_within_the_timeout(instance: str) -> None:
    t0 = time.monotonic()
    with pytest.raises(rsca.DaemonUnavailable):
        rsca.Client(4, 2, instance=instance, timeout=1.0)
    assert time.monotonic() - t0 < 1.0
    with pytest.raises(rsca.DaemonUnavailable):
        rsca.Daemon.attach(instance, timeout=0.2)
    assert not rsca.serving(instance)


def test_stopped_daemon_tells_the_client(instance: str) -> None:
    d = rsca.Daemon(instance)
    c = cartpole_client(instance)
    c.reset(np.zeros(4))
    d.stop()
    t0 = time.monotonic()
    with pytest.raises(rsca.DaemonUnavailable):
        c.step(np.zeros(4), 1.0)
    assert time.monotonic() - t0 < 2.0
    c.close()  # nothing left to close: not an error


def test_killed_daemon_mid_episode_is_an_error_not_a_hang(instance: str) -> None:
    proc = serve_subprocess(instance)
    try:
        rsca.Daemon.attach(instance, timeout=5.0)
        env = gym.make("CartPole-v1")
        c = cartpole_client(instance, timeout=5.0)
        obs, _ = env.reset(seed=0)
        a = c.reset(obs)
        for _ in range(20):
            obs, r, _, _, _ = env.step(a)
            a = c.step(obs, r, False, False)
        proc.kill()
        proc.wait(timeout=10)
        t0 = time.monotonic()
        with pytest.raises(rsca.DaemonUnavailable):
            for _ in range(100):
                obs, r, _, _, _ = env.step(a)
                a = c.step(obs, r, False, False)
        assert time.monotonic() - t0 < 2.0  # well inside the 5 s timeout
        c.close()
        del c
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    # The killed daemon's resources go with the next dead-node cleanup (the fixture checks).
    _rsca.cleanup_dead_nodes()


def test_sigterm_stops_python_serve_cleanly(instance: str) -> None:
    proc = serve_subprocess(instance)
    c = cartpole_client(instance)
    c.reset(np.zeros(4))
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0
    assert '"accepted": 1' in out
    with pytest.raises(rsca.DaemonUnavailable):
        c.step(np.zeros(4), 1.0)
    c.close()


def test_python_keeps_its_signal_handlers(daemon: rsca.Daemon) -> None:
    assert _rsca.signals_preserved()
    # Python's own SIGINT handler, whatever this process inherited (a job started in the
    # background of a non-interactive shell inherits SIGINT ignored).
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with cartpole_client(daemon.instance) as c:
            c.reset(np.zeros(4))
            assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
            got = []
            old = signal.signal(signal.SIGUSR1, lambda s, f: got.append(s))
            try:
                signal.raise_signal(signal.SIGUSR1)
                with pytest.raises(KeyboardInterrupt):
                    signal.raise_signal(signal.SIGINT)
            finally:
                signal.signal(signal.SIGUSR1, old)
            assert got == [signal.SIGUSR1]
            c.step(np.zeros(4), 1.0)
    finally:
        signal.signal(signal.SIGINT, inherited)


def test_the_gil_is_released_while_waiting(daemon: rsca.Daemon) -> None:
    """A slow decision (always-slow gate, a large CEM) leaves other Python threads running."""
    planner = {"samples": 2000, "elites": 50, "iterations": 4, "horizon": 60}
    with rsca.Client(
        4,
        2,
        task="cartpole",
        l_layer=(W, B),
        gate="always_slow",
        planner=planner,
        warmup_steps=30,
        inline_training=True,
        instance=daemon.instance,
        wait="block",
        timeout=60.0,
    ) as c:
        env = gym.make("CartPole-v1")
        obs, _ = env.reset(seed=0)
        a = c.reset(obs)
        for _ in range(40):  # through the warm-up fit
            obs, r, term, trunc, _ = env.step(a)
            a = c.step(obs, r, term, trunc)
            if a is None:
                obs, _ = env.reset()
                a = c.reset(obs)
        ticks = [0]
        stop = threading.Event()

        def count() -> None:
            while not stop.is_set():
                ticks[0] += 1

        th = threading.Thread(target=count)
        th.start()
        try:
            before = ticks[0]
            obs, r, term, trunc, _ = env.step(a)
            c.step(obs, r, False, False)
            during = ticks[0] - before
        finally:
            stop.set()
            th.join()
        assert c.last.mode == "slow" and c.last.plan_us > 5_000
        assert during > 1000, (during, c.last.plan_us)


def test_telemetry_monitor_sees_every_step(daemon: rsca.Daemon) -> None:
    mon = rsca.monitor.Monitor(daemon.instance)
    with cartpole_client(daemon.instance) as c:
        c.reset(np.zeros(4))
        for i in range(100):
            c.step(np.full(4, 0.01 * i), 1.0, difficulty=9.8 + i)
        sid = c.session_id
    got: list[rsca.monitor.TelemetryRecord] = []
    t0 = time.monotonic()
    while len(got) < 101 and time.monotonic() - t0 < 5:
        got += mon.poll(timeout=0.5)
    mine = [r for r in got if r.session == sid]
    assert len(mine) == 101
    assert [r.mode for r in mine] == ["fast"] * 101
    assert [r.difficulty for r in mine[1:]] == pytest.approx([9.8 + i for i in range(100)])
    del mon


def test_a_step_after_the_episode_ended_is_a_protocol_error(daemon: rsca.Daemon) -> None:
    with cartpole_client(daemon.instance) as c:
        c.reset(np.zeros(4))
        assert c.step(np.zeros(4), 1.0, terminated=True) is None
        with pytest.raises(rsca.ProtocolError) as e:
            c.step(np.zeros(4), 1.0)
        assert e.value.code == "StepBeforeReset"
        assert c.reset(np.zeros(4)) == expected(np.zeros(4))  # the session goes on


def test_a_named_session_resumes_from_its_checkpoint(instance: str, tmp_path) -> None:
    with rsca.Daemon(instance, state_dir=str(tmp_path)) as d:
        with cartpole_client(instance, name="cart-1") as c:
            c.reset(np.zeros(4))
            for i in range(20):
                c.step(np.full(4, 0.01 * i), 1.0)
        # The daemon lets a closed session go once it sees the client's ports gone (its
        # cleanup runs every ≤ 100 ms): until then the name is still live.
        t0 = time.monotonic()
        refused = 0
        while True:
            try:
                c = cartpole_client(instance, name="cart-1", resume=True)
                break
            except rsca.SpecError as e:
                assert "already live" in str(e) and time.monotonic() - t0 < 3.0
                refused += 1
                time.sleep(0.02)
        with c:
            assert c.resumed
            assert c.reset(np.zeros(4)) == expected(np.zeros(4))
        with pytest.raises(rsca.SpecError, match="no checkpoint"):
            cartpole_client(instance, name="never-seen", resume=True)
        report = d.stop()
    assert report["accepted"] == 2 and report["rejected"] == refused + 1


def test_resume_auto_starts_a_new_name_fresh_and_then_continues_it(instance: str, tmp_path) -> None:
    # One script, run twice against daemons sharing a state_dir: the same code both times.
    def run() -> tuple[bool, list]:
        with (
            rsca.Daemon(instance, state_dir=str(tmp_path)),
            cartpole_client(instance, name="auto-1", resume="auto", seed=3) as c,
        ):
            resumed = c.resumed
            actions = [c.reset(np.zeros(4))]
            actions += [c.step(np.full(4, 0.01 * i), 1.0) for i in range(20)]
        return resumed, actions

    first, _ = run()
    second, _ = run()
    assert (first, second) == (False, True)
    with pytest.raises(rsca.SpecError, match="resume must be"):
        cartpole_client(instance, name="x", resume="sometimes")


def test_the_gate_vocabulary_and_defaults_come_from_the_core() -> None:
    assert _rsca.GATE_SIGNALS == ["disagreement", "surprise", "combined", "cusum"]
    assert _rsca.GATE_CALIBRATIONS == ["none", "nominal"]
    g = rsca.default_gate()
    assert g["signal"] in _rsca.GATE_SIGNALS and g["calibration"] in _rsca.GATE_CALIBRATIONS
    assert 0.0 < g["quantile"] < 1.0 and g["theta_shock"] == float("inf")
    # A spec without gate= carries exactly these defaults (JSON writes the +inf as null).
    spec = json.loads(_rsca.validate_spec(json.dumps(build_spec(4, 2, task="cartpole"))))
    assert {k: v for k, v in spec["gate"].items() if k != "theta_shock"} == {
        k: v for k, v in g.items() if k != "theta_shock"
    }


@pytest.mark.parametrize(
    ("gate", "field"),
    [
        ({"signal": "variance"}, "signal"),
        ({"signal": 1}, "signal"),
        ({"signal": None}, "signal"),
        ({"calibration": "quantile"}, "calibration"),
        ({"calibration": "Nominal"}, "calibration"),
        ({"quantile": 0.0}, "quantile"),
        ({"quantile": 1.0}, "quantile"),
        ({"quantile": 1.5}, "quantile"),
        ({"quantile": -0.1}, "quantile"),
        ({"quantile": float("nan")}, "quantile"),
        ({"quantile": "0.9"}, "quantile"),
        ({"quantile": True}, "quantile"),
        ({"episode_probe": 1}, "episode_probe"),
        ({"episode_probe": "false"}, "episode_probe"),
    ],
)
def test_bad_gate_input_settings_raise_spec_error_before_anything_is_sent(
    instance: str, gate: dict, field: str
) -> None:
    # No daemon serves the instance: a SpecError (not DaemonUnavailable) means the check ran
    # before any connection was tried.
    with pytest.raises(rsca.SpecError) as e:
        rsca.Client(4, 2, task="cartpole", gate=gate, instance=instance)
    msg = str(e.value)
    assert f"gate {field}" in msg, msg
    allowed = {"signal": _rsca.GATE_SIGNALS, "calibration": _rsca.GATE_CALIBRATIONS}
    for name in allowed.get(field, []):
        assert repr(name) in msg, msg
    if field == "quantile":
        assert "(0, 1)" in msg, msg


def test_the_gate_input_reaches_the_daemon_and_comes_back_in_last(daemon: rsca.Daemon) -> None:
    # Past a short warm-up fit (inline: deterministic), the L-layer keeps acting (always_fast)
    # while the gate's signals are measured at every step.
    gates = [
        {"kind": "always_fast", "signal": "surprise", "calibration": "none"},
        {"kind": "always_fast", "signal": "combined", "calibration": "nominal", "quantile": 0.9},
        {"kind": "always_fast", "signal": "disagreement", "calibration": "none"},
    ]
    for gate in gates:
        c = cartpole_client(daemon.instance, gate=gate, warmup_steps=40, inline_training=True)
        with c:
            sent = json.loads(c.spec_json)["gate"]
            assert (sent["signal"], sent["calibration"]) == (gate["signal"], gate["calibration"])
            assert sent["quantile"] == gate.get("quantile", rsca.default_gate()["quantile"])
            obs = np.zeros(4, np.float32)
            c.reset(obs)
            assert c.last.trigger == "none" and c.last.surprise == 0.0  # warming up
            for i in range(80):
                obs = np.array([0.01 * i, 0.0, 0.02 * np.sin(i / 5), 0.0], np.float32)
                c.step(obs, 1.0)
            last = c.last
            assert last.surprise > 0.0 and last.uncertainty > 0.0 and last.signal > 0.0
            if gate["signal"] == "combined":
                assert last.trigger in ("disagreement", "surprise")
            else:
                assert last.trigger == gate["signal"]
            if gate == gates[0]:
                assert last.signal == last.surprise  # uncalibrated: x = S
            if gate == gates[2]:
                assert last.signal == last.uncertainty  # the paper's input: x = U
            assert f"trigger='{last.trigger}'" in repr(last)


def test_the_cusum_gate_reads_its_statistic_over_its_threshold(daemon: rsca.Daemon) -> None:
    # 700 warm-up transitions: a validation split of 70, enough for the test's reference
    # (64); calibration "none" so that the split is the reference (no window to wait for).
    gate = {"kind": "always_fast", "signal": "cusum", "calibration": "none"}
    c = cartpole_client(daemon.instance, gate=gate, warmup_steps=700, inline_training=True)
    with c:
        assert json.loads(c.spec_json)["gate"]["signal"] == "cusum"
        c.reset(np.zeros(4, np.float32))
        signals = []
        for i in range(760):
            obs = np.array([0.01 * (i % 50), 0.0, 0.02 * np.sin(i / 5), 0.0], np.float32)
            c.step(obs, 1.0)
            if c.last.phase == "gating":
                assert c.last.trigger == "cusum"
                signals.append(c.last.signal)
        # τ·G/h: never negative, capped at twice τ (G ≤ 2h).
        tau = rsca.default_gate()["tau"]
        assert signals and all(0.0 <= x <= 2.0 * tau + 1e-12 for x in signals)
        assert c.last.surprise > 0.0


def test_a_daemon_refuses_bad_gate_specs_from_a_raw_client_and_serves_on(
    daemon: rsca.Daemon,
) -> None:
    good = build_spec(4, 2, task="cartpole", l_layer=(W, B), gate={"kind": "always_fast"})
    good_bytes = _rsca.encode_spec(json.dumps(good))
    _rsca.raw_hello(daemon.instance, good_bytes)  # accepted (and closed): the control

    # q outside (0, 1), which Client would refuse locally: the daemon refuses it too.
    bad = json.loads(json.dumps(good))
    bad["gate"]["quantile"] = 1.5
    with pytest.raises(rsca.SpecError, match="quantile"):
        _rsca.raw_hello(daemon.instance, _rsca.encode_spec(json.dumps(bad)))

    # A signal the daemon does not know can only travel as an index past the last one: find
    # the signal's byte by encoding two signals, then write the first unknown index there.
    other = json.loads(json.dumps(good))
    other["gate"]["signal"] = "combined"
    other_bytes = _rsca.encode_spec(json.dumps(other))
    diff = [i for i, (a, b) in enumerate(zip(good_bytes, other_bytes)) if a != b]
    assert len(diff) == 1
    unknown = bytearray(good_bytes)
    unknown[diff[0]] = len(_rsca.GATE_SIGNALS)
    with pytest.raises(rsca.SpecError, match="undecodable"):
        _rsca.raw_hello(daemon.instance, bytes(unknown))

    # A client of the previous protocol version gets the typed version rejection.
    old = rsca.PROTOCOL_VERSION - 1
    with pytest.raises(rsca.ProtocolError) as e:
        _rsca.raw_hello(daemon.instance, good_bytes, protocol_version=old)
    assert e.value.code == "WrongProtocolVersion"
    assert f"protocol version {old}, this daemon speaks {rsca.PROTOCOL_VERSION}" in str(e.value)

    # The daemon serves on.
    with cartpole_client(daemon.instance) as c:
        assert c.reset(np.zeros(4, np.float32)) == expected(np.zeros(4, np.float32))
        c.step(np.zeros(4, np.float32), 1.0)
    report = daemon.stop()
    assert (report["accepted"], report["rejected"]) == (2, 3)


def test_the_monitor_shows_surprise_gate_input_and_trigger(daemon: rsca.Daemon) -> None:
    mon = rsca.monitor.Monitor(daemon.instance)
    gate = {"kind": "always_fast", "signal": "surprise", "calibration": "none"}
    seen = []
    with cartpole_client(daemon.instance, gate=gate, warmup_steps=30, inline_training=True) as c:
        c.reset(np.zeros(4, np.float32))
        for i in range(60):
            c.step(np.array([0.01 * i, 0.0, 0.02 * np.sin(i / 5), 0.0], np.float32), 1.0)
            seen.append((c.last.surprise, c.last.signal, c.last.trigger))
        sid = c.session_id
    got: list[rsca.monitor.TelemetryRecord] = []
    t0 = time.monotonic()
    while len(got) < 61 and time.monotonic() - t0 < 5:
        got += [r for r in mon.poll(timeout=0.5) if r.session == sid]
    assert len(got) == 61
    # Record for record what the client was told (the first record answers the RESET).
    assert [(r.surprise, r.signal, r.trigger) for r in got[1:]] == seen
    assert got[0].trigger == "none" and got[-1].trigger == "surprise"
    assert got[-1].surprise > 0.0 and got[-1].signal == got[-1].surprise
    assert [r.plan_iterations for r in got] == [0] * 61  # always_fast: CEM never ran
    del mon


def test_the_monitor_shows_each_plan_s_iterations(daemon: rsca.Daemon) -> None:
    mon = rsca.monitor.Monitor(daemon.instance)
    told = []
    with cartpole_client(
        daemon.instance, gate="always_slow", warmup_steps=20, inline_training=True
    ) as c:
        c.reset(np.zeros(4, np.float32))
        for i in range(40):
            c.step(np.array([0.01 * i, 0.0, 0.01, 0.0], np.float32), 1.0)
            told.append(c.last.plan_iterations)
        sid = c.session_id
    got: list[rsca.monitor.TelemetryRecord] = []
    t0 = time.monotonic()
    while len(got) < 41 and time.monotonic() - t0 < 5:
        got += [r for r in mon.poll(timeout=0.5) if r.session == sid]
    assert len(got) == 41
    # Record for record what the client was told: 0 while warming up, then I = 3 (no budget).
    assert [r.plan_iterations for r in got[1:]] == told
    assert told[0] == 0 and told[-1] == 3
    assert all(r.plan_iterations == 3 for r in got if r.mode == "slow")
    del mon


def window_client(instance: str, **kw) -> rsca.Client:
    """A CartPole session whose gate calibrates on its own nominal data: 40 warm-up
    transitions, the fit inside the step (inline: the window opens at a known step), then a
    calibration window of 60 decisions."""
    gate = {"kind": "rsca", "signal": "surprise", "calibration": "nominal"}
    kw.setdefault("calibration_steps", 60)
    return cartpole_client(instance, gate=gate, warmup_steps=40, inline_training=True, **kw)


def test_last_says_warming_up_through_the_fit_and_the_calibration_window(
    daemon: rsca.Daemon,
) -> None:
    mon = rsca.monitor.Monitor(daemon.instance)
    env = gym.make("CartPole-v1")
    seen: list[tuple[bool, bool, float]] = []  # (a STEP's decision, warming_up, U)
    with window_client(daemon.instance) as c:
        assert json.loads(c.spec_json)["calibration_steps"] == 60
        obs, _ = env.reset(seed=3)
        action = c.reset(obs)
        seen.append((False, c.last.warming_up, c.last.uncertainty))
        while len(seen) < 200:
            obs, r, term, trunc, _ = env.step(action)
            action = c.step(obs, float(r), term, trunc)
            if action is None:
                obs, _ = env.reset()
                action = c.reset(obs)
                seen.append((False, c.last.warming_up, c.last.uncertainty))
            else:
                seen.append((True, c.last.warming_up, c.last.uncertainty))
        assert "warming_up=False" in repr(c.last)
        sid = c.session_id
    warm = next(i for i, s in enumerate(seen) if not s[1])
    assert all(not s[1] for s in seen[warm:]), seen
    # Before the fit U = 0; in the window U > 0 and the replies still say warming up: 60 STEP
    # decisions, one recorded transition each.
    window = [s for s in seen[:warm] if s[2] > 0]
    assert sum(1 for s in window if s[0]) == 60, seen
    assert all(s[2] == 0.0 for s in seen[: warm - len(window)]), seen
    # The telemetry carries the flag too.
    got: list[rsca.monitor.TelemetryRecord] = []
    t0 = time.monotonic()
    while len(got) < 100 and time.monotonic() - t0 < 5:
        got += [r for r in mon.poll(timeout=0.5) if r.session == sid]
    assert got and got[0].warming_up
    del mon


def test_warm_up_plays_until_the_calibration_window_is_over(daemon: rsca.Daemon) -> None:
    env = gym.make("CartPole-v1")
    with window_client(daemon.instance, calibration_steps=150) as c:
        played = rsca.gymnasium.warm_up(env, c, 40, max_steps=60)
        # The fit (after 40) and the window (150 more transitions) are both behind it.
        assert played >= 40 + 150
        assert c.last is not None and not c.last.warming_up
        ep = rsca.gymnasium.run_episode(env, c, seed=9, max_steps=30)
        assert ep.warming_up == [False] * 30
    # Without a window (calibration none: the paper's gate) the fit alone ends the warm-up.
    with cartpole_client(
        daemon.instance, gate=rsca.paper_gate(), warmup_steps=40, inline_training=True
    ) as c:
        played = rsca.gymnasium.warm_up(env, c, 40, max_steps=60)
        assert 40 <= played < 40 + 60 and not c.last.warming_up


def test_warm_up_hands_over_to_the_calibration_policy_after_its_steps(
    daemon: rsca.Daemon,
) -> None:
    """``policy`` acts for the warm-up transitions, ``calibration_policy`` from then on (the
    calibration window), mid-episode; one call per transition played."""
    env = gym.make("CartPole-v1")
    calls: list[str] = []

    def warm(_obs: object) -> int:
        calls.append("warm")
        return 0

    def calibrate(obs: object) -> int:
        calls.append("calibrate")
        return 1

    gate = {"kind": "rsca", "signal": "surprise", "calibration": "nominal"}
    with rsca.Client.for_env(
        env,
        instance=daemon.instance,
        gate=gate,
        l_layer=calibrate,
        warmup_steps=40,
        inline_training=True,
        calibration_steps=60,
    ) as c:
        played = rsca.gymnasium.warm_up(
            env, c, 40, max_steps=25, policy=warm, calibration_policy=calibrate
        )
        assert c.last is not None and not c.last.warming_up
    assert len(calls) == played >= 40 + 60
    assert calls[:40] == ["warm"] * 40 and set(calls[40:]) == {"calibrate"}


def test_bad_calibration_steps_raise_spec_error(daemon: rsca.Daemon) -> None:
    with pytest.raises(rsca.SpecError, match="invalid value"):
        window_client(daemon.instance, calibration_steps=-1)  # not a u32
    with pytest.raises(rsca.SpecError, match="calibration_steps is 2000000, the limit"):
        window_client(daemon.instance, calibration_steps=2_000_000)
    # Past the limit from a raw client: the daemon refuses it with its typed rejection.
    spec = build_spec(4, 2, task="cartpole", l_layer=(W, B), calibration_steps=1_000_001)
    with pytest.raises(rsca.SpecError, match="calibration_steps"):
        _rsca.raw_hello(daemon.instance, _rsca.encode_spec(json.dumps(spec)))
    # for_env passes it through.
    env = gym.make("CartPole-v1")
    with rsca.Client.for_env(
        env, instance=daemon.instance, l_layer=(W, B), calibration_steps=0
    ) as c:
        assert json.loads(c.spec_json)["calibration_steps"] == 0
