"""``rsca.ray`` — rsca's experiments, sweeps and many-client runs on a Ray cluster.

Needs the ``ray`` extra: ``pip install 'rsca[ray]'`` (from a checkout:
``pip install './bindings/python[ray]'``).

- :func:`experiment` — ``rsca experiment NAME|all`` with its work spread over the cluster. The
  unit of work is one pre-training (one protocol environment and seed) and every run that
  shares it, grouped exactly as ``rsca experiment`` shares them in one process; each unit runs
  rsca-lab's Rust engine inside one Ray task (the GIL released). The driver collects the
  results and writes the same directory layout as ``rsca experiment``; its ``summary.json``
  files are byte-identical to a local run's with the same seeds.
- :func:`sweep` — ``rsca sweep`` the same way (one unit per seed).
- :func:`multi_client` — one rsca daemon per node, as a Ray actor pinned to that node, and
  simulator clients (any gymnasium env factory) scheduled beside it: iceoryx2 is node-local.
  Returns one row per client: steps, Slow-Mode share, round-trip p50/p99, deadline misses.

Faults: a task whose worker process dies is retried (``max_retries``). A unit that fails for
good is named in the :class:`UnitsFailed` the driver raises; every protocol whose units all
came back is written first, and the finished units' results are kept under
``OUT/.rsca-units/`` so that calling again with the same arguments runs only what is missing.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import _rsca
from ._errors import RscaError, SpecError

__all__ = [
    "ExperimentRun",
    "UnitsFailed",
    "experiment",
    "format_table",
    "multi_client",
    "sweep",
]

#: Environment variable for fault-injection tests: a path. The first unit task that can create
#: this file kills its own worker process (SIGKILL) while the unit runs, once per path.
KILL_ONCE_ENV = "RSCA_RAY_KILL_ONCE"

_UNITS_DIR = ".rsca-units"


def _ray() -> Any:
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the installation
        raise ImportError(
            "rsca.ray needs Ray: pip install 'rsca[ray]' (or './bindings/python[ray]')"
        ) from e
    return ray


@contextlib.contextmanager
def _connected(address: str | None) -> Any:
    """Ray connected to ``address`` (``None``: a cluster started here, ``"auto"``: the running
    one, ``"ray://…"``: a Ray client); disconnects at the end only if it connected."""
    ray = _ray()
    if ray.is_initialized():
        yield ray
        return
    ray.init(address=address, logging_level="warning", log_to_driver=True)
    try:
        yield ray
    finally:
        ray.shutdown()


class UnitsFailed(RscaError):
    """Some work units failed for good; ``failed`` maps each one's label to its error,
    ``written`` lists what was written all the same."""

    def __init__(self, message: str, failed: dict[str, str], written: list[str]) -> None:
        super().__init__(message)
        self.failed = failed
        self.written = written


@dataclass
class ExperimentRun:
    """What :func:`experiment` or :func:`sweep` did."""

    out: Path
    """the results directory"""
    written: list[str]
    """protocols written (``["sweep"]`` for a sweep)"""
    units: int
    """work units of the command"""
    ran: int
    """units run as Ray tasks by this call (the rest came from ``OUT/.rsca-units/``)"""
    wall_s: float
    """wall time of the whole call, seconds"""
    timings: dict[str, Any] = field(default_factory=dict)
    """per protocol: its ``timing.json`` (for a sweep: the sweep's summary)"""


class _Bar:
    """One progress bar over the units, on the driver's stderr."""

    def __init__(self, total: int, count: int, enabled: bool) -> None:
        self.total = max(total, 1)
        self.count = count
        self.done_w = 0
        self.done = 0
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()

    def advance(self, weight: int, label: str, ok: bool) -> None:
        self.done_w += weight
        self.done += 1
        if not self.enabled:
            return
        frac = self.done_w / self.total
        n = 30
        filled = round(frac * n)
        bar = "#" * filled + "." * (n - filled)
        mark = "" if ok else " FAILED"
        line = (
            f"[{bar}] {self.done}/{self.count} units {frac:5.1%} "
            f"{time.monotonic() - self.t0:6.1f} s  {label}{mark}"
        )
        if self.tty:
            sys.stderr.write("\r" + line[:120].ljust(120))
            if self.done == self.count:
                sys.stderr.write("\n")
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _kill_hook() -> None:
    """The fault-injection switch of :data:`KILL_ONCE_ENV` (tests only)."""
    marker = os.environ.get(KILL_ONCE_ENV)
    if not marker:
        return
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return
    with os.fdopen(fd, "w") as f:
        f.write(str(os.getpid()))

    def die() -> None:
        time.sleep(0.5)  # well inside the unit's pre-training
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=die, daemon=True).start()


def _run_unit(unit: bytes, threads: int) -> bytes:
    """The Ray task: one unit through rsca-lab's engine (GIL released inside)."""
    _kill_hook()
    return _rsca.run_unit(unit, threads)


def _unit_file(out: Path, unit: bytes) -> Path:
    return out / _UNITS_DIR / (hashlib.sha256(unit).hexdigest()[:24] + ".bin")


def _dispatch(
    ray: Any,
    units: list[tuple[str, bytes, int]],
    out: Path,
    *,
    cpus_per_unit: float,
    max_retries: int,
    timeout: float,
    progress: bool,
) -> tuple[list[bytes | None], dict[str, str], int]:
    """Runs every unit not kept under ``out/.rsca-units/`` as a Ray task; returns each unit's
    result (None if it failed), the failures by label, and how many tasks ran."""
    results: list[bytes | None] = [None] * len(units)
    for i, (_, u, _) in enumerate(units):
        kept = _unit_file(out, u)
        if kept.is_file():
            results[i] = kept.read_bytes()
    todo = [i for i, r in enumerate(results) if r is None]
    bar = _Bar(sum(units[i][2] for i in todo), len(todo), progress and bool(todo))
    threads = max(1, math.floor(cpus_per_unit))
    task = ray.remote(num_cpus=cpus_per_unit, max_retries=max_retries, retry_exceptions=False)(
        _run_unit
    )
    refs = {task.remote(units[i][1], threads): i for i in todo}
    pending = list(refs)
    failed: dict[str, str] = {}
    deadline = time.monotonic() + timeout
    while pending:
        left = deadline - time.monotonic()
        if left <= 0:
            for r in pending:
                ray.cancel(r, force=True)
                failed[units[refs[r]][0]] = f"not done within timeout={timeout} s"
            break
        ready, pending = ray.wait(pending, num_returns=1, timeout=min(left, 1.0))
        for r in ready:
            i = refs[r]
            label, _, weight = units[i]
            try:
                results[i] = ray.get(r, timeout=60.0)
            except Exception as e:  # a Ray error or the unit's own, for good
                failed[label] = f"{type(e).__name__}: {e}".splitlines()[0]
            bar.advance(weight, label, i not in failed and results[i] is not None)
    return results, failed, len(todo)


def _keep(out: Path, units: list[tuple[str, bytes, int]], results: list[bytes | None]) -> None:
    for (_, u, _), r in zip(units, results):
        if r is not None:
            p = _unit_file(out, u)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(r)


def _seed_count(seeds: int | range | None) -> int | None:
    if seeds is None:
        return None
    if isinstance(seeds, range):
        if seeds.start != 0 or seeds.step != 1 or len(seeds) == 0:
            raise SpecError(f"an experiment's seeds are 0..N: give an int or range(N), got {seeds}")
        return len(seeds)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise SpecError(f"seeds must be an int >= 1 or range(N), got {seeds!r}")
    return seeds


def _bool_arg(s: str) -> bool:
    """``--episode-probe``'s value, spelled as the CLI's (``true`` or ``false``)."""
    if s in ("true", "false"):
        return s == "true"
    import argparse

    raise argparse.ArgumentTypeError(f"expected true or false, got {s!r}")


def _gate_json(
    paper_gate: bool,
    signal: str | None,
    calibration: str | None,
    quantile: float | None,
    selection: str | None,
    episode_probe: bool | None = None,
) -> str:
    return json.dumps(
        {
            "paper_gate": bool(paper_gate),
            "signal": signal,
            "calibration": calibration,
            "quantile": quantile,
            "selection": selection,
            "episode_probe": episode_probe,
        }
    )


def experiment(
    name_or_all: str,
    *,
    seeds: int | range | None = None,
    out: str | os.PathLike[str] = "results",
    quick: bool = False,
    address: str | None = None,
    paper_gate: bool = False,
    signal: str | None = None,
    calibration: str | None = None,
    quantile: float | None = None,
    selection: str | None = None,
    episode_probe: bool | None = None,
    cpus_per_unit: float = 1.0,
    max_retries: int = 3,
    timeout: float = 24 * 3600.0,
    progress: bool = True,
) -> ExperimentRun:
    """``rsca experiment NAME|all --seeds N --out OUT [--quick]`` on a Ray cluster.

    The options are the command's, under the same names (``paper_gate``, ``signal``,
    ``calibration``, ``quantile``, ``selection``, ``episode_probe`` as ``--paper-gate`` …);
    ``seeds`` is the count
    (or ``range(N)``). ``address``: ``None`` starts a Ray instance here (or uses the one
    ``ray.init`` already connected), ``"auto"`` joins the running cluster, ``"ray://HOST:10001"``
    connects as a Ray client. Each unit's task asks for ``cpus_per_unit`` CPUs and runs on that
    many threads; a task whose worker dies is retried ``max_retries`` times; ``timeout`` bounds
    the whole call. Raises :class:`UnitsFailed` (after writing what it can) if a unit fails for
    good.
    """
    t0 = time.monotonic()
    n = _seed_count(seeds)
    gate = _gate_json(paper_gate, signal, calibration, quantile, selection, episode_probe)
    outp = Path(out)
    units = [
        (str(lb), bytes(u), int(w))
        for lb, u, w in _rsca.experiment_units(name_or_all, n, quick, gate)
    ]
    with _connected(address) as ray:
        results, failed, ran = _dispatch(
            ray,
            units,
            outp,
            cpus_per_unit=cpus_per_unit,
            max_retries=max_retries,
            timeout=timeout,
            progress=progress,
        )
    done = [r for r in results if r is not None]
    rows = _rsca.write_experiment(name_or_all, n, quick, gate, outp, done)
    written = [p for p, t in rows if t is not None]
    timings = {p: json.loads(t) for p, t in rows if t is not None}
    wall = time.monotonic() - t0
    if len(rows) > 1 and not failed:
        all_t = {
            "wall_time_s": wall,
            "cpu_s": None,
            "runner": "ray",
            "protocols": [{"timing": timings[p], "cpu_s": None} for p in written],
        }
        (outp / "timing.json").write_text(json.dumps(all_t, indent=2) + "\n")
    if failed:
        _keep(outp, units, results)
        missing = [p for p, t in rows if t is None]
        raise UnitsFailed(
            f"{len(failed)} of {len(units)} work units failed: "
            + "; ".join(f"{k}: {v}" for k, v in failed.items())
            + f". Written: {', '.join(written) or 'nothing'}; not written: {', '.join(missing)}."
            f" The other units' results are kept in {outp / _UNITS_DIR}: the same call runs"
            " only the failed ones.",
            failed,
            written,
        )
    shutil.rmtree(outp / _UNITS_DIR, ignore_errors=True)
    return ExperimentRun(outp, written, len(units), ran, wall, timings)


def sweep(
    config: str | os.PathLike[str] | None = None,
    *,
    seeds: int | range | None = None,
    out: str | os.PathLike[str] | None = None,
    quick: bool = False,
    address: str | None = None,
    cpus_per_unit: float = 1.0,
    max_retries: int = 3,
    timeout: float = 24 * 3600.0,
    progress: bool = True,
) -> ExperimentRun:
    """``rsca sweep --config CONFIG --seeds N --out OUT [--quick]`` on a Ray cluster: one unit
    per seed (its pre-training, the agent's run and the Full Ensemble's).

    ``config`` is a TOML file (a full or partial sweep configuration; ``None``: the defaults);
    ``seeds`` a count or ``range(first, end)``; ``out`` defaults to the command's
    ``results/sweep-<env>-<gate>``. The other arguments are :func:`experiment`'s. The
    directory holds what ``rsca sweep`` writes; ``summary.json`` is byte-identical to it.
    """
    t0 = time.monotonic()
    text = "" if config is None else Path(config).read_text()
    first: int | None = None
    count: int | None = None
    if isinstance(seeds, range):
        if seeds.step != 1 or len(seeds) == 0:
            raise SpecError(f"seeds must be a non-empty range with step 1, got {seeds}")
        first, count = seeds.start, len(seeds)
    elif seeds is not None:
        count = _seed_count(seeds)
    resolved, default_out = _rsca.sweep_config(text, count, first, quick)
    outp = Path(default_out if out is None else out)
    units = [(str(lb), bytes(u), int(w)) for lb, u, w in _rsca.sweep_units(resolved)]
    with _connected(address) as ray:
        results, failed, ran = _dispatch(
            ray,
            units,
            outp,
            cpus_per_unit=cpus_per_unit,
            max_retries=max_retries,
            timeout=timeout,
            progress=progress,
        )
    if failed:
        _keep(outp, units, results)
        raise UnitsFailed(
            f"{len(failed)} of {len(units)} work units failed: "
            + "; ".join(f"{k}: {v}" for k, v in failed.items())
            + f". Nothing written; the other units' results are kept in {outp / _UNITS_DIR}.",
            failed,
            [],
        )
    summary = _rsca.write_sweep_units(resolved, outp, [r for r in results if r is not None])
    shutil.rmtree(outp / _UNITS_DIR, ignore_errors=True)
    return ExperimentRun(
        outp, ["sweep"], len(units), ran, time.monotonic() - t0, {"sweep": json.loads(summary)}
    )


# ---- many clients, one daemon per node ---------------------------------------------------


class _DaemonHost:
    """The Ray actor behind :func:`multi_client`: an rsca daemon hosted in the actor's process,
    on its node."""

    def __init__(self, instance: str, config: dict[str, Any]) -> None:
        from ._daemon import Daemon

        self.instance = instance
        self.daemon = Daemon(instance, **config)

    def node(self) -> tuple[str, str]:
        """(instance, node id) once the daemon serves."""
        ray = _ray()
        return self.instance, ray.get_runtime_context().get_node_id()

    def stop(self) -> dict[str, int] | None:
        """Stops the daemon; its report."""
        return self.daemon.stop()


def _percentile(xs: Sequence[float], q: float) -> float:
    if not xs:
        return float("nan")
    s = sorted(xs)
    k = min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))
    return float(s[k])


def _client_run(
    env_fn: Callable[[], Any],
    instance: str,
    seconds: float,
    seed: int,
    client_kwargs: dict[str, Any],
    max_steps: int | None,
) -> dict[str, Any]:
    """One simulator client's task: episodes of ``env_fn()`` through the node's daemon for
    ``seconds``; its counts and round trips."""
    from ._client import Client

    ray = _ray()
    env = env_fn()
    kw = dict(client_kwargs)
    kw.setdefault("seed", seed)
    rtt: list[float] = []
    slow = steps = misses = episodes = 0
    phase = ""
    try:
        with Client.for_env(env, instance=instance, **kw) as client:
            end = time.monotonic() + seconds
            ep = 0
            while time.monotonic() < end:
                obs, _ = env.reset(seed=seed * 100_003 + ep)
                ep += 1
                action = client.reset(obs)
                t = 0
                while True:
                    last = client.last
                    if last is not None and not last.done:
                        steps += 1
                        slow += last.mode == "slow"
                        misses += int(last.deadline_missed)
                        rtt.append(last.round_trip_us)
                        phase = last.phase
                    obs, reward, term, trunc, _ = env.step(action)
                    t += 1
                    if max_steps is not None and t >= max_steps:
                        trunc = True
                    if time.monotonic() >= end:
                        trunc = True
                    action = client.step(obs, float(reward), bool(term), bool(trunc))
                    if term or trunc:
                        episodes += 1
                        break
    finally:
        with contextlib.suppress(Exception):
            env.close()
    return {
        "node": ray.get_runtime_context().get_node_id(),
        "instance": instance,
        "steps": steps,
        "episodes": episodes,
        "slow_share": slow / max(steps, 1),
        "rtt_p50_us": _percentile(rtt, 0.50),
        "rtt_p99_us": _percentile(rtt, 0.99),
        "misses": misses,
        "phase": phase,
    }


def _alive_nodes(ray: Any) -> list[str]:
    ids = [n["NodeID"] for n in ray.nodes() if n.get("Alive")]
    return sorted(ids)


def multi_client(
    env_fn: Callable[[], Any],
    *,
    clients_per_node: int = 1,
    nodes: int | Iterable[str] | None = None,
    seconds: float = 10.0,
    address: str | None = None,
    client_kwargs: dict[str, Any] | None = None,
    daemon_kwargs: dict[str, Any] | None = None,
    max_steps: int | None = None,
    client_cpus: float = 0.0,
    daemon_cpus: float = 0.0,
    ready_timeout: float = 60.0,
    print_table: bool = True,
) -> list[dict[str, Any]]:
    """Many simulator clients against one rsca daemon per node, for ``seconds``.

    On each of ``nodes`` (a count of the cluster's alive nodes, in node-id order, or a list of
    node ids; ``None``: all of them) one rsca daemon runs as a Ray actor pinned to that node
    (``NodeAffinitySchedulingStrategy``, not soft), on an instance of its own, and
    ``clients_per_node`` client tasks are pinned beside it: iceoryx2's shared memory is
    node-local. Each client builds its env with ``env_fn()`` (any gymnasium env), opens
    ``rsca.Client.for_env(env, instance=…, seed=i, **client_kwargs)`` and plays episodes until
    ``seconds`` have passed (``max_steps`` truncates an episode). Placement is by affinity;
    ``client_cpus`` / ``daemon_cpus`` are what each task and actor reserve (0: none, so a
    node's clients all start at once). Every wait is bounded (``ready_timeout`` for startup,
    ``seconds + ready_timeout`` for the clients).

    Returns one row per client (``node``, ``client``, ``steps``, ``episodes``, ``slow_share``,
    ``rtt_p50_us``, ``rtt_p99_us``, ``misses``, ``phase``: the session's last phase), and
    prints them as a table (:func:`format_table`) with ``print_table``.
    """
    if clients_per_node < 1:
        raise SpecError(f"clients_per_node must be >= 1, got {clients_per_node}")
    if not seconds > 0:
        raise SpecError(f"seconds must be > 0, got {seconds}")
    with _connected(address) as ray:
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        alive = _alive_nodes(ray)
        if nodes is None:
            chosen = alive
        elif isinstance(nodes, int):
            if not 1 <= nodes <= len(alive):
                raise SpecError(f"nodes={nodes}, but the cluster has {len(alive)} alive nodes")
            chosen = alive[:nodes]
        else:
            chosen = list(nodes)
            unknown = set(chosen) - set(alive)
            if unknown:
                raise SpecError(f"not alive nodes of this cluster: {sorted(unknown)}")
        host = ray.remote(_DaemonHost)
        actors = []
        try:
            for i, node in enumerate(chosen):
                inst = _rsca.random_instance(f"ray{i}-")
                pin = NodeAffinitySchedulingStrategy(node_id=node, soft=False)
                actors.append(
                    host.options(num_cpus=daemon_cpus, scheduling_strategy=pin).remote(
                        inst, dict(daemon_kwargs or {})
                    )
                )
            placed = ray.get([a.node.remote() for a in actors], timeout=ready_timeout)
            for (inst, got), want in zip(placed, chosen):
                if got != want:
                    raise RscaError(f"daemon {inst} runs on node {got}, not {want}")
            task = ray.remote(_client_run)
            refs = []
            for n_i, ((inst, node), _) in enumerate(zip(placed, actors)):
                pin = NodeAffinitySchedulingStrategy(node_id=node, soft=False)
                for c in range(clients_per_node):
                    refs.append(
                        task.options(
                            num_cpus=client_cpus, scheduling_strategy=pin, max_retries=0
                        ).remote(
                            env_fn,
                            inst,
                            float(seconds),
                            n_i * clients_per_node + c,
                            dict(client_kwargs or {}),
                            max_steps,
                        )
                    )
            rows = ray.get(refs, timeout=seconds + ready_timeout)
        finally:
            for a in actors:
                with contextlib.suppress(Exception):
                    ray.get(a.stop.remote(), timeout=ready_timeout)
                with contextlib.suppress(Exception):
                    ray.kill(a)
    for i, r in enumerate(rows):
        r["client"] = i
    if print_table:
        print(format_table(rows))
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """:func:`multi_client`'s rows as a text table (node ids shortened to 8 hex digits)."""
    head = (
        f"{'node':<10}{'client':>7}{'steps':>9}{'episodes':>10}{'slow %':>8}"
        f"{'rtt p50 µs':>12}{'rtt p99 µs':>12}{'misses':>8}  phase"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"{r['node'][:8]:<10}{r['client']:>7}{r['steps']:>9}{r['episodes']:>10}"
            f"{100 * r['slow_share']:>7.1f}%{r['rtt_p50_us']:>12.0f}{r['rtt_p99_us']:>12.0f}"
            f"{r['misses']:>8}  {r['phase']}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rsca.ray experiment NAME|all …`` / ``… sweep [CONFIG] …``: the driver on the
    command line, with ``rsca experiment``'s and ``rsca sweep``'s option names (``rsca
    experiment … --ray ADDRESS`` hands off to it)."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m rsca.ray", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("experiment", help="rsca experiment NAME|all on a Ray cluster")
    e.add_argument("name")
    s = sub.add_parser("sweep", help="rsca sweep on a Ray cluster")
    s.add_argument("--config", default=None)
    s.add_argument("--first-seed", type=int, default=None)
    for a in (e, s):
        a.add_argument("--seeds", type=int, default=None)
        a.add_argument("--out", default=None)
        a.add_argument("--quick", action="store_true")
        a.add_argument("--address", default=None, help="None: start Ray here; auto; ray://…")
        a.add_argument("--cpus-per-unit", type=float, default=1.0)
        a.add_argument("--max-retries", type=int, default=3)
    e.add_argument("--paper-gate", action="store_true")
    e.add_argument("--signal", default=None)
    e.add_argument("--calibration", default=None)
    e.add_argument("--quantile", type=float, default=None)
    e.add_argument("--selection", default=None)
    e.add_argument(
        "--episode-probe", type=_bool_arg, default=None, metavar="BOOL", help="true or false"
    )
    a = p.parse_args(argv)
    try:
        if a.command == "experiment":
            run = experiment(
                a.name,
                seeds=a.seeds,
                out=a.out or "results",
                quick=a.quick,
                address=a.address,
                paper_gate=a.paper_gate,
                signal=a.signal,
                calibration=a.calibration,
                quantile=a.quantile,
                selection=a.selection,
                episode_probe=a.episode_probe,
                cpus_per_unit=a.cpus_per_unit,
                max_retries=a.max_retries,
            )
        else:
            seeds: int | range | None = a.seeds
            if a.first_seed is not None:
                seeds = range(a.first_seed, a.first_seed + (a.seeds or 1))
            run = sweep(
                a.config,
                seeds=seeds,
                out=a.out,
                quick=a.quick,
                address=a.address,
                cpus_per_unit=a.cpus_per_unit,
                max_retries=a.max_retries,
            )
    except (RscaError, ValueError) as err:
        print(f"rsca.ray: {err}", file=sys.stderr)
        return 1
    print(
        f"written: {', '.join(run.written)} into {run.out} ({run.units} units, {run.ran} run as "
        f"Ray tasks, {run.wall_s:.1f} s wall)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
