"""The client against a real daemon: round trips, input checks, failures, signals."""

from __future__ import annotations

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
            assert c.reset(np.zeros(4)) == expected(np.zeros(4))
        with pytest.raises(rsca.SpecError, match="no checkpoint"):
            cartpole_client(instance, name="never-seen", resume=True)
        report = d.stop()
    assert report["accepted"] == 2 and report["rejected"] == refused + 1
