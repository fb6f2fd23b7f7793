"""Strategies and helpers of the property-based fuzz tests of everything that reads untrusted input.

The fuzz tests sit with the tests of the module they fuzz and take their strategies from here.
tests/test_wire.py throws random bytes (300 cases) and random small maps (200) at ``wire.decode``;
the fuzz tests go further, per decoder and per loader:

* structure-aware mutations of valid frames of every type (drop a field, replace a field by
  anything msgpack can carry, break the array record), byte-level mutations of valid
  encodings, and round trips of random valid frames, ``wire.node_of_key``
  (tests/test_wire.py);
* topology frames fed to the emulator core (tests/test_node_protocol.py), weights blobs to the
  receiver's verification (tests/test_weights.py), ``checkpoint.weights_from_arrays`` and
  ``config.parse_set`` / ``resolve`` / ``RunConfig.from_dict`` (tests/test_config_checkpoint.py),
  ``Graph.from_edges`` / ``from_arrays`` (tests/test_graph.py);
* the real node-agent and emulator loops (``node_agent.agent.run_node`` in
  tests/test_node_agent.py, ``channel_emulator.service.run_emulator`` in
  tests/test_channel_emulator.py) over the in-memory fake of the Zenoh session in
  tests/fake_zenoh.py: every frame they cannot use is counted in the ``rejected`` figure of their
  stats query (the figure ``ZenohDriver.frames_rejected`` sums), exactly once.

Only the documented error types may come out (``FrameError``, ``ConfigError``,
``CheckpointError``, all ``ValueError``); anything else is a crash. ``N_CASES`` records the
generated cases per test (docs/mesh.md gives the total the suite runs); ``deadline=None`` because
timings vary from machine to machine, and each test carries pytest-timeout's limit against hangs.
"""

from __future__ import annotations

import os

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, assume
from hypothesis import strategies as st

from airgnn_mesh import wire
from airgnn_mesh.graph import Graph
from airgnn_mesh.local import LayerWeights, ModelWeights

N_CASES = {
    "mutated_frames": 7 * 400,
    "byte_mutations": 1000,
    "crc_flips": 500,
    "random_valid_frames": 500,
    "topology_into_emulator": 500,
    "weights_blobs": 600,
    "weights_from_arrays": 500,
    "graph_from_edges": 700,
    "graph_from_arrays": 500,
    "parse_set": 800,
    "resolve": 600,
    "run_config_from_dict": 500,
    "node_of_key": 1000,
    "node_agent_counts": 150,
    "emulator_counts": 150,
}
# AIRGNN_FUZZ_SCALE=10 runs ten times as many cases (a nightly / pre-release run)
SCALE = max(0.01, float(os.environ.get("AIRGNN_FUZZ_SCALE", "1")))
N_CASES = {k: max(1, int(v * SCALE)) for k, v in N_CASES.items()}
# numpy warns (does not raise) when the wire's finiteness check sums inf and -inf, and when a
# strategy casts huge floats to float32: expected on hostile input, not a failure
ignore_runtime_warnings = pytest.mark.filterwarnings("ignore::RuntimeWarning")
FUZZ = dict(
    deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]
)
TYPES = sorted(wire.FRAME_TYPES)

# ---- strategies -------------------------------------------------------------------------
# anything msgpack can carry (the wire's whole value space), kept small
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(1 << 63), (1 << 64) - 1),
    st.integers(-3, 1100),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.binary(max_size=16),
    st.sampled_from(["f8", "f4", "i8", "f2", "in", "tx", "rx", "out", "weights", "topology", "inf"]),
)
anything = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=4), inner, max_size=4)),
    max_leaves=5,
)


def tiny_weights(version: int = 1) -> ModelWeights:
    rng = np.random.default_rng(0)
    layers = [
        LayerWeights(rng.normal(size=(3, 1, 4)), rng.normal(size=4), "relu"),
        LayerWeights(rng.normal(size=(3, 4, 3)), rng.normal(size=3), "relu"),
    ]
    return ModelWeights(layers, rng.normal(size=(3, 2)), rng.normal(size=2), version=version)


def valid_raw(t: str) -> dict:
    """A valid frame of type ``t`` as the raw map the encoder writes."""
    x = np.linspace(0.0, 1.0, 6).reshape(3, 2)
    frames = {
        "in": wire.InputFrame(4, 2, x),
        "tx": wire.TxFrame(4, 1, 2, 3, 5, x.astype(np.float32)),
        "rx": wire.RxFrame(4, 1, 2, 3, 9, x, (0, 7)),
        "out": wire.OutFrame(4, 3, 5, x, (1,)),
        "round": wire.RoundFrame(4, 1, 2, 9, (0, 7), (3,)),
        "shard": wire.ShardFrame(4, 1, 2, 1, 9, (0, 7), np.stack([x, -x]), (3,)),
        "topology": wire.TopologyFrame(
            2, Graph.from_edges(3, [0, 1], [1, 0], [0.5, 0.5]).to_arrays(), {"fading": "ideal", "snr_db": "inf"}, 11
        ),
    }
    if t == "weights":
        from airgnn_mesh.mesh.transport.weights_codec import weights_frame

        frame = weights_frame(tiny_weights(), version=2)
    else:
        frame = frames[t]
    return msgpack.unpackb(wire.unseal(wire.encode(frame)), raw=False)


VALID = {t: valid_raw(t) for t in TYPES}
VALID_BYTES = {t: msgpack.packb(VALID[t], use_bin_type=True) for t in TYPES}


def pack(d) -> bytes:
    try:
        return wire.seal(msgpack.packb(d, use_bin_type=True))
    except (OverflowError, ValueError, TypeError):
        assume(False)  # the encoder side cannot write it: not a frame anybody can send


@st.composite
def mutated_frame(draw, t: str):
    """A valid frame of type ``t`` with 1-3 structural mutations (fields, array records)."""
    d = msgpack.unpackb(VALID_BYTES[t], raw=False)
    for _ in range(draw(st.integers(1, 3))):
        fields = sorted(d) + ["zz"]
        name = draw(st.sampled_from(fields))
        op = draw(st.sampled_from(["drop", "replace", "array"]))
        if op == "drop":
            d.pop(name, None)
        elif op == "replace":
            d[name] = draw(anything)
        else:  # break or reshape an array record somewhere in the frame
            recs = [(d, k) for k in d if isinstance(d[k], dict) and "dt" in d[k]]
            for k in ("a", "g"):
                if isinstance(d.get(k), dict):
                    recs += [(d[k], kk) for kk in d[k] if isinstance(d[k][kk], dict) and "dt" in d[k][kk]]
            if not recs:
                continue
            holder, k = draw(st.sampled_from(recs))
            rec = dict(holder[k])
            part = draw(st.sampled_from(["dt", "sh", "b", "extra", "values"]))
            if part == "dt":
                rec["dt"] = draw(st.one_of(st.sampled_from(["f8", "f4", "i8", "f2", "u1", ""]), anything))
            elif part == "sh":
                rec["sh"] = draw(
                    st.one_of(
                        st.lists(st.integers(-2, 1 << 20), max_size=6),
                        st.lists(st.integers(0, 5), max_size=3),
                        anything,
                    )
                )
            elif part == "b":
                b = rec.get("b") if isinstance(rec.get("b"), bytes) else b""
                rec["b"] = draw(st.one_of(st.binary(max_size=64), st.just(b[:-1]), st.just(b + b"\0")))
            elif part == "extra":
                rec[draw(st.text(max_size=3))] = draw(anything)
            else:  # same record, values that may be nan/inf/huge
                dt = {"f8": "<f8", "f4": "<f4", "i8": "<i8"}.get(
                    rec.get("dt") if isinstance(rec.get("dt"), str) else "", "<f8"
                )
                n = len(rec.get("b", b"")) // np.dtype(dt).itemsize if isinstance(rec.get("b"), bytes) else 0
                vals = draw(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=n, max_size=n))
                with np.errstate(all="ignore"):
                    rec["b"] = np.asarray(vals, dtype=np.float64).astype(dt).tobytes()
            holder[k] = rec
    return d


def check_accepted(frame, t: str) -> None:
    """A frame decode accepted satisfies the documented bounds."""
    assert frame.TYPE == t
    for name in ("inference", "node", "layer", "shift", "weights_version", "topology_version", "version"):
        v = getattr(frame, name, 0)
        assert type(v) is int and 0 <= v <= wire.MAX_ID
    if getattr(frame, "node", 0) is not None:
        assert getattr(frame, "node", 0) < wire.MAX_NODES
    values = getattr(frame, "values", None)
    if values is not None and t == "shard":  # (n, B, F): the frames of the n senders listed
        assert values.shape[0] == len(frame.nodes) == len(set(frame.nodes)) and all(
            n < wire.MAX_NODES for n in frame.nodes
        )
        values = values.reshape(-1, values.shape[2]) if values.shape[0] else np.zeros((1, values.shape[2]))
    if values is not None:
        assert values.ndim == 2 and 1 <= values.shape[0] <= wire.MAX_BATCH and 1 <= values.shape[1] <= wire.MAX_FEATURES
        assert values.dtype.kind == "f" and np.isfinite(values).all()
    for arr in list(getattr(frame, "arrays", {}).values()) + list(getattr(frame, "graph", {}).values()):
        assert arr.size <= wire.MAX_ELEMENTS
        if arr.dtype.kind == "f":
            assert np.isfinite(arr).all()
    for m in getattr(frame, "missing", ()):
        assert 0 <= m < wire.MAX_NODES
    for v in getattr(frame, "weights_versions", ()):
        assert type(v) is int and 0 <= v <= wire.MAX_ID


finite = st.floats(-1e300, 1e300, allow_nan=False)


@st.composite
def random_valid_frame(draw):
    b, f, f32 = draw(st.integers(1, 4)), draw(st.integers(1, 5)), draw(st.booleans())
    elements = st.floats(-1e30, 1e30, allow_nan=False) if f32 else finite  # cast to float32 stays finite
    x = np.asarray(draw(st.lists(elements, min_size=b * f, max_size=b * f)), dtype=np.float32 if f32 else np.float64)
    x = x.reshape(b, f)
    ids = st.integers(0, wire.MAX_ID)
    node, small = st.integers(0, wire.MAX_NODES - 1), st.integers(0, 1024)
    miss = st.lists(node, max_size=4).map(tuple)
    kind = draw(st.sampled_from(["in", "tx", "rx", "out", "out-err"]))
    if kind == "in":
        return wire.InputFrame(draw(ids), draw(node), x)
    if kind == "tx":
        return wire.TxFrame(draw(ids), draw(small), draw(small), draw(node), draw(ids), x)
    if kind == "rx":
        return wire.RxFrame(draw(ids), draw(small), draw(small), draw(node), draw(ids), x, draw(miss))
    if kind == "out":
        return wire.OutFrame(draw(ids), draw(node), draw(ids), x, draw(miss))
    return wire.OutFrame(draw(ids), draw(node), draw(ids), None, draw(miss), draw(st.text(max_size=50)))


# graph arrays of any dtype, shape and values (topology frames, Graph.from_arrays)
int_arrays = st.lists(st.integers(-3, 12), max_size=12).map(lambda v: np.asarray(v, dtype=np.int64))
float_arrays = st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=12).map(
    lambda v: np.asarray(v, dtype=np.float64)
)
graph_value = st.one_of(
    int_arrays,
    float_arrays,
    st.integers(-2, 1 << 40).map(lambda n: np.asarray(n, dtype=np.int64)),
    st.lists(st.lists(st.integers(-1, 12), min_size=2, max_size=2), max_size=6).map(
        lambda v: np.asarray(v, dtype=np.int64).reshape(-1, 2)
    ),
)
