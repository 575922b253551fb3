"""The ONNX L-layer: small MLP files built here with the ``onnx`` package (no torch), run by
the daemon, checked against numpy's evaluation of the same weights; and every bad file gets
a typed error while the daemon goes on serving."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from onnx import TensorProto, helper, numpy_helper, save_model

import rsca
from rsca._client import build_spec

Layers = list[tuple[np.ndarray, np.ndarray]]


def make_layers(sizes: list[int], seed: int) -> Layers:
    """Weights ``[out, in]`` and biases ``[out]``, float32."""
    rng = np.random.default_rng(seed)
    return [
        (
            rng.normal(0.0, 1.0 / np.sqrt(i), (o, i)).astype(np.float32),
            rng.normal(0.0, 0.1, o).astype(np.float32),
        )
        for i, o in zip(sizes[:-1], sizes[1:], strict=True)
    ]


def write_mlp(
    path: Path,
    layers: Layers,
    *,
    act: str = "Tanh",
    op: str = "Gemm",
    batch: int | str = 1,
    in_shape: list[Any] | None = None,
) -> Path:
    """An MLP as ONNX: ``Gemm`` (transB) or ``MatMul`` + ``Add`` per layer, ``act`` between
    layers. ``in_shape`` overrides the declared input shape (for the wrong-shape cases)."""
    nodes, inits = [], []
    h = "obs"
    for k, (w, b) in enumerate(layers):
        out = "out" if k == len(layers) - 1 else f"z{k}"
        if op == "Gemm":
            inits += [numpy_helper.from_array(w, f"w{k}"), numpy_helper.from_array(b, f"b{k}")]
            nodes.append(helper.make_node("Gemm", [h, f"w{k}", f"b{k}"], [out], transB=1))
        else:
            inits += [
                numpy_helper.from_array(np.ascontiguousarray(w.T), f"w{k}"),
                numpy_helper.from_array(b, f"b{k}"),
            ]
            nodes.append(helper.make_node("MatMul", [h, f"w{k}"], [f"m{k}"]))
            nodes.append(helper.make_node("Add", [f"m{k}", f"b{k}"], [out]))
        h = out
        if k < len(layers) - 1:
            nodes.append(helper.make_node(act, [h], [f"a{k}"]))
            h = f"a{k}"
    n_in, n_out = layers[0][0].shape[1], layers[-1][0].shape[0]
    graph = helper.make_graph(
        nodes,
        "mlp",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, in_shape or [batch, n_in])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, [batch, n_out])],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    save_model(model, str(path))
    return path


def numpy_mlp(layers: Layers, act: str, x: np.ndarray) -> np.ndarray:
    h = x.astype(np.float32)
    for k, (w, b) in enumerate(layers):
        h = w @ h + b
        if k < len(layers) - 1:
            h = np.tanh(h) if act == "Tanh" else np.maximum(h, 0.0)
    return h


def fast(**kw: Any) -> dict[str, Any]:
    """Session settings in which the L-layer answers every step (no planner)."""
    kw.setdefault("gate", "always_fast")
    kw.setdefault("warmup_steps", 1_000_000)
    return kw


@pytest.mark.parametrize(("act", "op", "batch"), [("Tanh", "Gemm", 1), ("Relu", "MatMul", "N")])
def test_a_discrete_onnx_l_layer_is_numpys_argmax(
    daemon: rsca.Daemon, tmp_path: Path, act: str, op: str, batch: int | str
) -> None:
    layers = make_layers([4, 32, 32, 2], seed=1)
    path = write_mlp(tmp_path / "pi.onnx", layers, act=act, op=op, batch=batch)
    rng = np.random.default_rng(2)
    with rsca.Client(4, 2, task="cartpole", l_layer=path, instance=daemon.instance, **fast()) as c:
        obs = rng.uniform(-1, 1, 4).astype(np.float32)
        assert c.reset(obs) == int(np.argmax(numpy_mlp(layers, act, obs)))
        seen = set()
        for _ in range(300):
            obs = rng.uniform(-1, 1, 4).astype(np.float32)
            a = c.step(obs, 1.0, False, False)
            want = int(np.argmax(numpy_mlp(layers, act, obs)))
            assert a == want, (obs, numpy_mlp(layers, act, obs))
            assert c.last.mode == "fast"
            seen.add(a)
        assert seen == {0, 1}, "the test's weights should use both actions"


def test_a_box_onnx_l_layer_matches_numpy_within_1e_5_and_is_clipped(
    daemon: rsca.Daemon, tmp_path: Path
) -> None:
    layers = make_layers([3, 16, 16, 2], seed=3)
    path = write_mlp(tmp_path / "box.onnx", layers, act="Relu", op="MatMul", batch="batch")
    low, high = [-0.3, -10.0], [0.3, 10.0]
    rng = np.random.default_rng(4)
    clipped = 0
    with rsca.Client(
        3, (low, high), task="learned", l_layer=str(path), instance=daemon.instance, **fast()
    ) as c:
        obs = rng.uniform(-1, 1, 3).astype(np.float32)
        a = c.reset(obs)
        for _ in range(200):
            raw = numpy_mlp(layers, "Relu", obs)
            want = np.clip(raw, low, high)
            np.testing.assert_allclose(np.asarray(a, dtype=np.float32), want, rtol=0, atol=1e-5)
            clipped += int(np.any(raw != want))
            obs = rng.uniform(-1, 1, 3).astype(np.float32)
            a = c.step(obs, 0.0, False, False)
    assert clipped > 0, "some actions should have hit the bounds"


def test_a_relative_path_is_made_absolute_by_the_client(
    daemon: rsca.Daemon, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    layers = make_layers([4, 8, 2], seed=5)
    write_mlp(tmp_path / "rel.onnx", layers)
    monkeypatch.chdir(tmp_path)
    spec = build_spec(4, 2, l_layer="rel.onnx")
    assert spec["l_layer"] == {"onnx": str(tmp_path / "rel.onnx")}
    assert build_spec(4, 2, l_layer={"onnx": Path("rel.onnx")})["l_layer"] == spec["l_layer"]
    with rsca.Client(4, 2, task="cartpole", l_layer="rel.onnx", instance=daemon.instance) as c:
        obs = np.zeros(4, dtype=np.float32)
        assert c.reset(obs) == int(np.argmax(numpy_mlp(layers, "Tanh", obs)))


def _bad_files(tmp_path: Path) -> dict[str, tuple[Any, str]]:
    """Each bad case: (l_layer, the OnnxError reason it must give) for a 4 → Discrete(2)
    session."""
    cases: dict[str, tuple[Any, str]] = {}
    cases["missing"] = (tmp_path / "nope.onnx", "missing")
    (tmp_path / "dir.onnx").mkdir()
    cases["directory"] = (tmp_path / "dir.onnx", "unreadable")
    fifo = tmp_path / "fifo.onnx"
    os.mkfifo(fifo)  # the daemon must refuse it without opening it (an open would block)
    cases["fifo"] = (fifo, "unreadable")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x08\x07garbage that is not a protobuf model\xff\xfe" * 10)
    cases["malformed"] = (junk, "malformed")
    empty = tmp_path / "empty.onnx"
    empty.write_bytes(b"")
    cases["empty"] = (empty, "malformed")
    cases["input width"] = (
        write_mlp(tmp_path / "in5.onnx", make_layers([5, 8, 2], 6)),
        "input_shape",
    )
    cases["input rank"] = (
        write_mlp(tmp_path / "in3d.onnx", make_layers([4, 8, 2], 6), in_shape=[1, 1, 4]),
        "input_shape",
    )
    cases["output width"] = (
        write_mlp(tmp_path / "out3.onnx", make_layers([4, 8, 3], 7)),
        "output_shape",
    )
    return cases


def good_session_works(instance: str, path: Path) -> None:
    with rsca.Client(4, 2, task="cartpole", l_layer=path, instance=instance, **fast()) as c:
        assert c.reset(np.zeros(4, dtype=np.float32)) in (0, 1)
        assert c.step(np.full(4, 0.1, dtype=np.float32), 1.0, False, False) in (0, 1)


def test_every_bad_file_is_a_typed_rejection_and_the_daemon_serves_on(
    daemon: rsca.Daemon, tmp_path: Path
) -> None:
    good = write_mlp(tmp_path / "good.onnx", make_layers([4, 8, 2], 8))
    cases = _bad_files(tmp_path)
    for case, (l_layer, reason) in cases.items():
        with pytest.raises(rsca.OnnxError) as e:
            rsca.Client(4, 2, task="cartpole", l_layer=l_layer, instance=daemon.instance)
        assert e.value.reason == reason, (case, str(e.value))
        assert isinstance(e.value, rsca.SpecError)
        assert f"onnx {reason.replace('_', ' ')}" in str(e.value), (case, str(e.value))
        good_session_works(daemon.instance, good)
    report = daemon.stop()
    assert report["rejected"] == len(cases) and report["accepted"] == len(cases)


def test_a_box_model_for_a_discrete_space_is_an_output_shape_error(
    daemon: rsca.Daemon, tmp_path: Path
) -> None:
    path = write_mlp(tmp_path / "b1.onnx", make_layers([4, 8, 1], 9))
    with pytest.raises(rsca.OnnxError) as e:
        rsca.Client(4, ([-1.0, -1.0], [1.0, 1.0]), l_layer=path, instance=daemon.instance)
    assert e.value.reason == "output_shape"


def test_a_path_the_daemon_cannot_read_is_unreadable(daemon: rsca.Daemon, tmp_path: Path) -> None:
    good = write_mlp(tmp_path / "locked.onnx", make_layers([4, 8, 2], 10))
    # Through a regular file (ENOTDIR): unreadable for every user, root included.
    with pytest.raises(rsca.OnnxError) as e:
        rsca.Client(4, 2, l_layer=good / "inner.onnx", instance=daemon.instance)
    assert e.value.reason == "unreadable", str(e.value)
    # No permission: root reads a chmod 000 file, so this part needs another user.
    if os.geteuid() != 0:
        good.chmod(0)
        try:
            with pytest.raises(rsca.OnnxError) as e:
                rsca.Client(4, 2, l_layer=good, instance=daemon.instance)
            assert e.value.reason == "unreadable"
        finally:
            good.chmod(0o600)
    good_session_works(daemon.instance, good)


def test_a_file_over_the_daemons_limit_is_too_large(instance: str, tmp_path: Path) -> None:
    path = write_mlp(tmp_path / "big.onnx", make_layers([4, 64, 2], 11))
    assert path.stat().st_size > 1024
    with rsca.Daemon(instance, max_onnx_bytes=1024) as d:
        with pytest.raises(rsca.OnnxError) as e:
            rsca.Client(4, 2, l_layer=path, instance=d.instance)
        assert e.value.reason == "too_large"
        assert "limit is 1024" in str(e.value)
        good_session_works(
            d.instance, write_mlp(tmp_path / "small.onnx", make_layers([4, 4, 2], 1))
        )


def test_a_resumed_onnx_session_reloads_its_file_and_refuses_a_changed_one(
    instance: str, tmp_path: Path
) -> None:
    path = write_mlp(tmp_path / "pi.onnx", make_layers([4, 16, 2], 12))
    kw = fast(task="cartpole", l_layer=path, name="onnx-resume")
    obs = np.array([0.1, -0.2, 0.3, -0.4], dtype=np.float32)
    with rsca.Daemon(instance, state_dir=str(tmp_path / "state")) as d:
        with rsca.Client(4, 2, instance=d.instance, **kw) as c:
            first = c.reset(obs)
            for _ in range(5):
                c.step(obs, 1.0, False, False)
        with rsca.Client(4, 2, instance=d.instance, resume="must", **kw) as c:
            assert c.resumed
            assert c.reset(obs) == first
        # The same path, other weights: the checkpoint's hash no longer matches.
        write_mlp(path, make_layers([4, 16, 2], 13))
        with pytest.raises(rsca.OnnxError) as e:
            rsca.Client(4, 2, instance=d.instance, resume="must", **kw)
        assert e.value.reason == "changed", str(e.value)
        path.unlink()
        with pytest.raises(rsca.OnnxError) as e:
            rsca.Client(4, 2, instance=d.instance, resume="must", **kw)
        assert e.value.reason == "missing"
