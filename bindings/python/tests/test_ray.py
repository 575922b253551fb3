"""``rsca.ray`` on a real two-node Ray cluster on this machine (two raylets, one head).

The cluster is started once for the module and shut down by the fixture's finalizer whatever
the tests do. The reference for the byte-identical checks is a local ``rsca experiment``: the
``rsca`` binary at ``$RSCA_BIN`` if set (``scripts/test.sh`` sets it), else the same command
run in this process through the extension (``rsca_lab::experiment::run`` on one shared
cache, as the binary runs it).
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import gymnasium
import pytest

ray = pytest.importorskip("ray")
from ray.cluster_utils import Cluster  # noqa: E402

import rsca.ray as rray  # noqa: E402
from rsca import _rsca  # noqa: E402

# The byte-identical check runs the hysteresis protocol (3 envs, 6 units at 2 seeds, ~70 s
# locally); the fault tests run `frozen` (two variants sharing one pre-training per seed, 2
# units, ~10 s), where one killed unit is half the work.
PROTOCOL = os.environ.get("RSCA_RAY_TEST_PROTOCOL", "hysteresis")
FAULT_PROTOCOL = "frozen"
SEEDS = 2
GATE = '{"paper_gate": false}'


@pytest.fixture(scope="module")
def cluster(request: pytest.FixtureRequest) -> Iterator[Cluster]:
    """A head node and a second node (its own raylet), 2 CPUs each, under a temporary
    directory of their own; stopped by the finalizer however the tests end (registered
    before the first process starts)."""
    tmp = tempfile.mkdtemp(prefix="rsca-ray-")
    old_tmp = os.environ.get("RAY_TMPDIR")
    os.environ["RAY_TMPDIR"] = tmp  # Ray's session files and address file: not /tmp/ray
    c = Cluster(initialize_head=False)

    def stop() -> None:
        if ray.is_initialized():
            ray.shutdown()
        c.shutdown()
        if old_tmp is None:
            os.environ.pop("RAY_TMPDIR", None)
        else:
            os.environ["RAY_TMPDIR"] = old_tmp
        shutil.rmtree(tmp, ignore_errors=True)

    request.addfinalizer(stop)
    (Path(tmp) / "ray").mkdir()
    head = {"num_cpus": 2, "temp_dir": str(Path(tmp) / "ray"), "include_dashboard": False}
    c.add_node(**head, resources={"node_a": 1})
    c.add_node(num_cpus=2, resources={"node_b": 1})
    c.wait_for_nodes(timeout=60)
    yield c


@pytest.fixture
def connected(cluster: Cluster) -> Iterator[Cluster]:
    """The driver connected to the cluster for one test (and disconnected after it)."""
    ray.init(address=cluster.address, logging_level="warning")
    try:
        yield cluster
    finally:
        ray.shutdown()


def run_local(protocol: str, out: Path) -> Path:
    """``rsca experiment PROTOCOL --seeds 2 --quick`` run locally: the reference results."""
    exe = os.environ.get("RSCA_BIN")
    t0 = time.monotonic()
    if exe:
        cmd = [exe, "experiment", protocol, "--seeds", str(SEEDS), "--quick", "--out", str(out)]
        subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    else:
        _rsca.experiment_local(protocol, SEEDS, True, GATE, out)
    print(f"local {protocol}: {time.monotonic() - t0:.1f} s")
    return out


@pytest.fixture(scope="module")
def local(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The local reference of the byte-identical check (``PROTOCOL``)."""
    return run_local(PROTOCOL, tmp_path_factory.mktemp("local"))


@pytest.fixture(scope="module")
def local_fault(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The local reference of the fault tests (``FAULT_PROTOCOL``)."""
    return run_local(FAULT_PROTOCOL, tmp_path_factory.mktemp("local_fault"))


def summaries(root: Path) -> dict[str, bytes]:
    """Every ``summary.json`` under ``root``, by relative path."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("summary.json"))}


def test_experiment_on_two_nodes_is_byte_identical_to_local(
    connected: Cluster, local: Path, tmp_path: Path
) -> None:
    t0 = time.monotonic()
    run = rray.experiment(PROTOCOL, seeds=range(SEEDS), out=tmp_path, quick=True)
    print(f"ray {PROTOCOL}: {time.monotonic() - t0:.1f} s, {run.units} units")
    units = _rsca.experiment_units(PROTOCOL, SEEDS, True, GATE)
    assert run.written == [PROTOCOL] and run.units == len(units) == run.ran
    got, want = summaries(tmp_path), summaries(local)
    # The experiment's and each variant's.
    assert set(got) == set(want) and len(want) >= 2
    for k in want:
        assert got[k] == want[k], k
    # The same layout: every file the local run wrote.
    files = lambda r: sorted(str(p.relative_to(r)) for p in r.rglob("*") if p.is_file())  # noqa: E731
    assert files(tmp_path) == files(local)


def test_a_killed_worker_is_retried_and_changes_nothing(
    cluster: Cluster, local_fault: Path, tmp_path: Path
) -> None:
    marker = tmp_path / "killed"
    ray.init(
        address=cluster.address,
        logging_level="warning",
        runtime_env={"env_vars": {rray.KILL_ONCE_ENV: str(marker)}},
    )
    try:
        run = rray.experiment(FAULT_PROTOCOL, seeds=SEEDS, out=tmp_path / "out", quick=True)
    finally:
        ray.shutdown()
    assert marker.is_file(), "no worker was killed"
    pid = int(marker.read_text())
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # that worker is gone; its unit ran again elsewhere
    assert run.written == [FAULT_PROTOCOL]
    assert summaries(tmp_path / "out") == summaries(local_fault)


def test_a_unit_failing_for_good_is_named_and_the_rest_kept(
    cluster: Cluster, local_fault: Path, tmp_path: Path
) -> None:
    marker = tmp_path / "killed"
    out = tmp_path / "out"
    ray.init(
        address=cluster.address,
        logging_level="warning",
        runtime_env={"env_vars": {rray.KILL_ONCE_ENV: str(marker)}},
    )
    try:
        with pytest.raises(rray.UnitsFailed) as e:
            rray.experiment(FAULT_PROTOCOL, seeds=SEEDS, out=out, quick=True, max_retries=0)
    finally:
        ray.shutdown()
    n_units = len(_rsca.experiment_units(FAULT_PROTOCOL, SEEDS, True, GATE))
    assert len(e.value.failed) == 1 and e.value.written == []
    (label,) = e.value.failed
    assert label in str(e.value) and " seed " in label
    kept = list((out / ".rsca-units").glob("*.bin"))
    assert len(kept) == n_units - 1, "every other unit is kept"
    # Again, without the fault: only the failed unit runs, and the results are the local ones.
    ray.init(address=cluster.address, logging_level="warning")
    try:
        run = rray.experiment(FAULT_PROTOCOL, seeds=SEEDS, out=out, quick=True)
    finally:
        ray.shutdown()
    assert run.ran == 1 and run.written == [FAULT_PROTOCOL]
    assert summaries(out) == summaries(local_fault)
    assert not (out / ".rsca-units").exists()


def test_multi_client_two_nodes_two_clients_each(connected: Cluster) -> None:
    # A factory Ray can ship by reference (this test module is not importable on workers).
    rows = rray.multi_client(
        functools.partial(gymnasium.make, "CartPole-v1"),
        clients_per_node=2,
        nodes=2,
        seconds=6.0,
        client_kwargs={"warmup_steps": 200, "calibration_steps": 0},
    )
    assert len(rows) == 4
    nodes = {r["node"] for r in rows}
    assert len(nodes) == 2, "one daemon per node, its clients beside it"
    assert {r["instance"] for r in rows if r["node"] == rows[0]["node"]} == {rows[0]["instance"]}
    for r in rows:
        assert r["steps"] > 200 and r["episodes"] >= 1
        assert 0.0 <= r["slow_share"] <= 1.0
        assert 0 < r["rtt_p50_us"] <= r["rtt_p99_us"]
        assert r["misses"] >= 0
    table = rray.format_table(rows)
    assert "rtt p99" in table and len(table.splitlines()) == 5


TINY_SWEEP = """\
env = "CartPole-v1"
levels = [9.8, 12.4, 15.0]
max_episode_steps = 80

[pretrain]
transitions = 1500
distill_steps = 150
dagger_rounds = 0

[agent.ensemble]
max_epochs = 5
"""


@pytest.mark.skipif(not os.environ.get("RSCA_BIN"), reason="needs the rsca binary (RSCA_BIN)")
def test_sweep_on_two_nodes_equals_rsca_sweep(connected: Cluster, tmp_path: Path) -> None:
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_SWEEP)
    local_out, ray_out = tmp_path / "local", tmp_path / "ray"
    cmd = [os.environ["RSCA_BIN"], "sweep", "--config", str(cfg), "--quick"]
    cmd += ["--seeds", "2", "--first-seed", "1", "--out", str(local_out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    run = rray.sweep(cfg, seeds=range(1, 3), out=ray_out, quick=True, progress=False)
    assert run.units == run.ran == 2 and run.timings["sweep"]["seeds"] == [1, 2]
    for name in ("summary.json", "levels.csv", "config.toml"):
        assert (ray_out / name).read_bytes() == (local_out / name).read_bytes(), name
