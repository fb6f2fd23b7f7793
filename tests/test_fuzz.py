"""Property-based fuzzing of everything that reads untrusted input.

tests/test_wire.py already throws random bytes (300 cases) and random small maps (200) at
``wire.decode``; this file goes further, per decoder and per loader:

* structure-aware mutations of valid frames of every type (drop a field, replace a field by
  anything msgpack can carry, break the array record), byte-level mutations of valid
  encodings, and round trips of random valid frames;
* topology frames fed to the emulator core, weights blobs to the receiver's verification,
  ``checkpoint.weights_from_arrays``, ``Graph.from_edges`` / ``from_arrays``,
  ``config.parse_set`` / ``resolve`` / ``RunConfig.from_dict``, ``wire.node_of_key``;
* the real node-agent and emulator loops (``node_agent.agent.run_node``,
  ``channel_emulator.service.run_emulator``) over an in-memory fake of the Zenoh session:
  every frame they cannot use is counted in the ``rejected`` figure of their stats query
  (the figure ``ZenohDriver.frames_rejected`` sums), exactly once.

Only the documented error types may come out (``FrameError``, ``ConfigError``,
``CheckpointError``, all ``ValueError``); anything else is a crash. ``N_CASES`` records the
generated cases per test (docs/mesh.md gives the total the suite runs); ``deadline=None`` because
timings vary from machine to machine, and each test carries pytest-timeout's limit against hangs.
"""

from __future__ import annotations

import dataclasses
import os
import queue
import threading

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from airgnn_mesh import wire
from airgnn_mesh.checkpoint import CheckpointError, weights_from_arrays, weights_to_arrays
from airgnn_mesh.config import ConfigError, RunConfig, parse_set, resolve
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
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")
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


def _arr(a) -> dict:
    return wire.pack_array(np.asarray(a))


def valid_raw(t: str) -> dict:
    """A valid frame of type ``t`` as the raw map the encoder writes."""
    x = np.linspace(0.0, 1.0, 6).reshape(3, 2)
    frames = {
        "in": wire.InputFrame(4, 2, x),
        "tx": wire.TxFrame(4, 1, 2, 3, 5, x.astype(np.float32)),
        "rx": wire.RxFrame(4, 1, 2, 3, 9, x, (0, 7)),
        "out": wire.OutFrame(4, 3, 5, x, (1,)),
        "round": wire.RoundFrame(4, 1, 2, 9, (0, 7), (3,)),
        "topology": wire.TopologyFrame(
            2, Graph.from_edges(3, [0, 1], [1, 0], [0.5, 0.5]).to_arrays(), {"fading": "ideal", "snr_db": "inf"}, 11
        ),
    }
    if t == "weights":
        from airgnn_mesh.weights import weights_frame

        frame = weights_frame(tiny_weights(), version=2)
    else:
        frame = frames[t]
    return msgpack.unpackb(wire.unseal(wire.encode(frame)), raw=False)


VALID = {t: valid_raw(t) for t in TYPES}
VALID_BYTES = {t: msgpack.packb(VALID[t], use_bin_type=True) for t in TYPES}


def _pack(d) -> bytes:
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


# ---- frame decoders ----------------------------------------------------------------------
@pytest.mark.parametrize("t", TYPES)
def test_mutated_frames_decode_or_frame_error(t):
    @settings(max_examples=N_CASES["mutated_frames"] // len(TYPES), **FUZZ)
    @given(mutated_frame(t), st.sampled_from([None, "same", "other"]))
    def prop(d, expect_kind):
        payload = _pack(d)
        expect = {None: None, "same": t, "other": TYPES[(TYPES.index(t) + 1) % len(TYPES)]}[expect_kind]
        try:
            frame = wire.decode(payload, expect=expect)
        except wire.FrameError:
            return
        check_accepted(frame, d["t"])
        if expect is not None:
            assert frame.TYPE == expect
        # what decodes re-encodes and decodes to the same thing (no half-valid state)
        again = wire.decode(wire.encode(frame))
        assert type(again) is type(frame)

    prop()


def _decoded(payload: bytes, fast: bool):
    try:
        f = wire.decode(payload, fast=fast)
    except wire.FrameError:
        return None
    values = getattr(f, "values", None)
    fields = {k: getattr(f, k) for k in f.__slots__ if k != "values"}
    return type(f), fields, None if values is None else (values.dtype, values.shape, values.tobytes())


@pytest.mark.parametrize("t", ["tx", "rx"])
def test_fast_round_validator_accepts_what_the_full_one_does(t):
    """tx/rx frames take a flat validator (a node's per-round cost): on mutated frames it must
    give exactly what the per-field validators give, frame for frame, rejection for rejection."""
    edge_ints = st.sampled_from(
        [-1, 0, 1, 1024, 1025, wire.MAX_NODES - 1, wire.MAX_NODES, wire.MAX_ID, wire.MAX_ID + 1, True, 1.0, None, "1"]
    )
    arrays = st.builds(
        lambda dt, shape, fill: {
            "dt": dt,
            "sh": list(shape),
            "b": np.full(shape, fill).astype(dt if dt in ("f8", "f4") else "f8").tobytes(),
        },
        st.sampled_from(["f8", "f4", "i8"]),
        st.sampled_from([(1, 1), (1, 32), (3, 2), (9, 40), (0, 3), (2,)]),
        st.sampled_from([0.5, -2.0, np.nan, np.inf, 1e308, 3e38]),
    )
    edges = st.fixed_dictionaries(
        {},
        optional={
            "i": edge_ints,
            "l": edge_ints,
            "k": edge_ints,
            "n": edge_ints,
            "w": edge_ints,
            "tv": edge_ints,
            "x": arrays,
            "miss": st.sampled_from([[], [0, 3], [-1], [True], "0"]),
        },
    )

    @settings(max_examples=N_CASES["mutated_frames"] // len(TYPES), **FUZZ)
    @given(st.one_of(mutated_frame(t), edges.map(lambda e: {**VALID[t], **e})))
    def prop(d):
        payload = _pack(d)
        assert _decoded(payload, fast=True) == _decoded(payload, fast=False)

    prop()


def mutate_bytes(data, buf: bytearray, lo: int, hi: int) -> bytearray:
    """``buf`` with ``lo``..``hi`` random flips, sets, cuts, insertions or deletions."""
    for _ in range(data.draw(st.integers(lo, hi))):
        op = data.draw(st.sampled_from(["flip", "set", "cut", "insert", "delete"]))
        i = data.draw(st.integers(0, max(0, len(buf) - 1)))
        if op == "flip" and buf:
            buf[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "set" and buf:
            buf[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del buf[i:]
        elif op == "insert":
            buf[i:i] = data.draw(st.binary(min_size=1, max_size=8))
        elif op == "delete" and buf:
            del buf[i : i + data.draw(st.integers(1, 8))]
    return buf


@settings(max_examples=N_CASES["byte_mutations"], **FUZZ)
@given(
    st.sampled_from(["tx", "rx"]),
    st.sampled_from([(1, 1), (1, 32), (3, 2), (40, 9)]),
    st.sampled_from([(), (0, 3)]),
    st.sampled_from([0.5, -2.0, np.nan, np.inf, 1e308]),
    st.data(),
)
def test_canonical_round_layout_reads_what_msgpack_reads(t, shape, missing, fill, data):
    """float64 tx/rx frames are written with fixed-width integers and read with one ``struct``
    call (``wire.fast.canonical_round``); byte mutations of such frames (sealed afresh, so the
    body itself is judged) must decode to exactly what the msgpack path gives, frame for
    frame, rejection for rejection."""
    x = np.full(shape, fill)
    ints = st.sampled_from([0, 1, 1024, wire.MAX_NODES - 1, wire.MAX_ID])
    ids = [data.draw(ints) for _ in range(5)]
    ids[1], ids[2], ids[3] = ids[1] % 1025, ids[2] % 1025, ids[3] % wire.MAX_NODES
    frame = wire.TxFrame(*ids[:5], x) if t == "tx" else wire.RxFrame(*ids[:5], x, missing)
    buf = mutate_bytes(data, bytearray(wire.unseal(wire.encode(frame))), 0, 3)
    payload = wire.seal(bytes(buf))
    assert _decoded(payload, fast=True) == _decoded(payload, fast=False)


CANONICAL_EDGES = {  # field -> values at and past its bound (the fixed widths allow all of these)
    "i": [0, wire.MAX_ID, wire.MAX_ID + 1, 2**64 - 1],
    "ver": [0, wire.MAX_ID, wire.MAX_ID + 1, 2**64 - 1],
    "l": [0, 1024, 1025, 2**16 - 1],
    "k": [0, 1024, 1025, 2**16 - 1],
    "n": [0, wire.MAX_NODES - 1, wire.MAX_NODES, 2**32 - 1],
    "b": [0, 1, 2, wire.MAX_BATCH + 1],
    "f": [0, 1, 64, wire.MAX_FEATURES + 1],
    "nb": [-8, -1, 1, 8],
    "fill": [np.nan, np.inf, -np.inf, 1e308],
    "tail": [b"", b"\x90", b"\xa4miss\x91\x07", b"\xa4miss\x03", b"\xa4miss\x91\xc3"],  # rx: "miss" and its list
}


@settings(max_examples=N_CASES["byte_mutations"], **FUZZ)
@given(
    st.sampled_from(["tx", "rx"]),
    st.lists(st.sampled_from(sorted(CANONICAL_EDGES)), max_size=2, unique=True),
    st.data(),
)
def test_canonical_round_layout_bounds_are_the_validators_bounds(t, fields, data):
    """One or two fixed-width fields of a canonical tx/rx frame at or past their bound (ids,
    batch, width, byte count, values, the rx tail): the ``struct`` reader must accept and
    reject exactly as msgpack + the per-field validators do."""
    v = {
        "i": 7,
        "ver": 3,
        "l": 1,
        "k": 2,
        "n": 5,
        "b": 2,
        "f": 3,
        "nb": 0,
        "fill": 0.25,
        "tail": b"" if t == "tx" else wire.fast.NO_MISSING,
    }
    for name in fields:
        v[name] = data.draw(st.sampled_from(CANONICAL_EDGES[name]), label=name)
    if t == "rx" and "tail" in fields and v["tail"] == b"":
        v["tail"] = wire.fast.MISS_KEY + msgpack.packb([wire.MAX_NODES])
    layout, c = (wire.fast.TX_LAYOUT, wire.fast.TX_CONSTS) if t == "tx" else (wire.fast.RX_LAYOUT, wire.fast.RX_CONSTS)
    count = v["b"] * v["f"] if v["b"] * v["f"] <= 1 << 14 else 1  # no 2**26-element payloads
    values = np.full(count, v["fill"]).tobytes()
    values = (values + b"\0" * 8)[: max(0, len(values) + v["nb"])]
    body = (
        layout.pack(
            c[0],
            v["i"],
            c[1],
            v["l"],
            c[2],
            v["k"],
            c[3],
            v["n"],
            c[4],
            v["ver"],
            c[5],
            v["b"],
            c[6],
            v["f"],
            c[7],
            len(values),
        )
        + values
        + v["tail"]
    )
    payload = wire.seal(body)
    assert _decoded(payload, fast=True) == _decoded(payload, fast=False)


@settings(max_examples=N_CASES["byte_mutations"], **FUZZ)
@given(st.sampled_from(TYPES), st.data())
def test_byte_mutations_of_valid_frames(t, data):
    buf = mutate_bytes(data, bytearray(VALID_BYTES[t]), 1, 4)
    try:  # sealed with a fresh CRC: the mutated body itself must be validated
        frame = wire.decode(wire.seal(bytes(buf)))
    except wire.FrameError:
        return
    check_accepted(frame, frame.TYPE)


@settings(max_examples=N_CASES["crc_flips"], **FUZZ)
@given(st.sampled_from(TYPES), st.data())
def test_any_bit_flip_or_cut_of_a_sealed_frame_is_rejected(t, data):
    sealed = bytearray(wire.seal(VALID_BYTES[t]))
    if data.draw(st.booleans()):
        i = data.draw(st.integers(0, len(sealed) - 1))
        sealed[i] ^= 1 << data.draw(st.integers(0, 7))  # CRC-32 detects every single-bit error
    else:
        del sealed[data.draw(st.integers(0, len(sealed) - 1)) :]
    with pytest.raises(wire.FrameError):
        wire.decode(bytes(sealed))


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


@settings(max_examples=N_CASES["random_valid_frames"], **FUZZ)
@given(random_valid_frame())
def test_random_valid_frames_round_trip(frame):
    got = wire.decode(wire.encode(frame), expect=frame.TYPE)
    for fld in dataclasses.fields(frame):
        want, have = getattr(frame, fld.name), getattr(got, fld.name)
        if isinstance(want, np.ndarray):
            assert have.dtype == want.dtype and np.array_equal(have, want)
        else:
            assert have == want


@settings(max_examples=N_CASES["node_of_key"], **FUZZ)
@given(st.one_of(st.text(max_size=30), st.integers(-5, 1 << 21).map(lambda i: f"airgnn/m/tx/{i}")))
def test_node_of_key_only_frame_errors(k):
    try:
        node = wire.node_of_key(k)
    except wire.FrameError:
        return
    assert 0 <= node < wire.MAX_NODES


# ---- topology frames into the emulator core ----------------------------------------------
def _emulator_core():
    from airgnn_mesh import channel as ch
    from airgnn_mesh.mesh.emulation import EmulatorCore, Topology

    return EmulatorCore(Topology(1, Graph.from_edges(2, [0, 1], [1, 0]), ch.IDEAL, 0), deadline_s=5.0)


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
channel_dicts = st.one_of(
    st.none(),
    st.dictionaries(
        st.sampled_from(
            ["fading", "snr_db", "beta", "csi", "gamma", "path_loss", "path_loss_exponent", "fading_block", "bogus"]
        ),
        st.one_of(anything, st.sampled_from(["ideal", "rayleigh", "inf", "frame", "feature"])),
        max_size=4,
    ),
)


@settings(max_examples=N_CASES["topology_into_emulator"], **FUZZ)
@given(
    st.dictionaries(
        st.sampled_from(["n_nodes", "senders", "receivers", "weights", "positions", "node_group", "x"]),
        graph_value,
        max_size=7,
    ),
    channel_dicts,
    st.one_of(st.none(), st.integers(-3, 1 << 62)),
    st.integers(-1, 5),
)
def test_topology_frames_into_emulator(graph, channel, seed, version):
    d = {
        "v": wire.WIRE_VERSION,
        "t": "topology",
        "ver": version,
        "g": {k: _arr(v) for k, v in graph.items()},
        "ch": channel,
        "seed": seed,
    }
    core = _emulator_core()
    try:
        frame = wire.decode(_pack(d), expect="topology")
        core.set_topology(frame)
    except ValueError:  # FrameError, ConfigError, "not newer", invalid graph: counted by the service
        assert core.topology.version == 1
        return
    assert core.topology.version == version and core.topology.graph.n_nodes <= wire.MAX_NODES


# ---- weights ------------------------------------------------------------------------------
@settings(max_examples=N_CASES["weights_blobs"], **FUZZ)
@given(mutated_frame("weights"), st.booleans())
def test_weights_blobs_rejected_with_value_errors(d, rehash):
    from airgnn_mesh.checkpoint import digest
    from airgnn_mesh.weights import decode_weights

    if rehash:  # a well-formed, correctly checksummed blob of bad contents: verification must still hold
        try:
            frame = wire.decode(_pack(d), expect="weights")
            d["sha"] = digest(frame.arrays, frame.header)
            d["hdr"] = {**frame.header, "version": frame.version} if isinstance(frame.header, dict) else frame.header
            d["sha"] = digest(frame.arrays, d["hdr"])
        except (wire.FrameError, TypeError, ValueError):
            pass
    try:
        _, w = decode_weights(_pack(d))
    except (wire.FrameError, CheckpointError):
        return
    w.validate()


weights_header = st.fixed_dictionaries(
    {},
    optional={
        "n_layers": st.one_of(st.integers(-1, 3), anything),
        "nonlinearities": st.one_of(
            st.lists(st.sampled_from(["relu", "tanh", "identity", "bogus"]), max_size=3), anything
        ),
        "output_nonlinearity": st.one_of(st.sampled_from(["identity", "tanh", "nope"]), anything),
        "input_scale": st.one_of(finite, anything),
        "output_scale": st.one_of(finite, anything),
        "version": st.one_of(st.integers(0, 5), anything),
        "meta": st.one_of(st.dictionaries(st.text(max_size=3), scalars, max_size=2), anything),
    },
)
shapes = st.lists(st.integers(0, 4), min_size=0, max_size=4).map(tuple)
weight_arrays = st.dictionaries(
    st.sampled_from(
        ["layer0/taps", "layer0/bias", "layer1/taps", "layer1/bias", "readout/weight", "readout/bias", "x"]
    ),
    st.one_of(
        shapes.map(lambda s: np.ones(s)),
        shapes.map(lambda s: np.full(s, np.nan)),
        st.just(np.array(["a", "b"])),
        anything,
    ),
    max_size=7,
)


@settings(max_examples=N_CASES["weights_from_arrays"], **FUZZ)
@given(weight_arrays, st.one_of(weights_header, anything), st.booleans())
def test_weights_from_arrays_only_checkpoint_errors(arrays, header, start_valid):
    if start_valid:  # perturb a valid set instead of starting from nothing
        good, ghdr = weights_to_arrays(tiny_weights())
        arrays = {**good, **arrays}
        header = {**ghdr, **header} if isinstance(header, dict) else header
    try:
        w = weights_from_arrays(arrays, header)
    except CheckpointError:
        return
    w.validate()


# ---- graphs -------------------------------------------------------------------------------
edge_ids = st.lists(
    st.one_of(st.integers(-2, 9), st.sampled_from([1.5, float("nan"), "3", None, 1 << 70])), max_size=10
)


@settings(max_examples=N_CASES["graph_from_edges"], **FUZZ)
@given(
    st.one_of(st.integers(-1, 10), st.sampled_from([0.5, "4", None, float("nan"), [3], 1 << 70])),
    edge_ids,
    edge_ids,
    st.one_of(st.none(), st.lists(st.floats(), max_size=10)),
    st.one_of(st.none(), st.lists(st.lists(st.floats(), min_size=2, max_size=2), max_size=10)),
    st.one_of(st.none(), st.lists(st.integers(-1, 4), max_size=10)),
)
def test_graph_from_edges_only_value_errors(n, s, r, w, pos, grp):
    try:
        g = Graph.from_edges(n, s, r, w, pos, grp)
    except ValueError:
        return
    assert g.senders.shape == g.receivers.shape == g.weights.shape
    assert np.all(g.senders != g.receivers) and np.all(g.receivers[:-1] <= g.receivers[1:])
    assert Graph.from_arrays(g.to_arrays()).n_edges == g.n_edges


@settings(max_examples=N_CASES["graph_from_arrays"], **FUZZ)
@given(
    st.dictionaries(
        st.sampled_from(["n_nodes", "senders", "receivers", "weights", "positions", "node_group"]),
        st.one_of(graph_value, st.just(np.array(["x"])), st.just(np.zeros((2, 2, 2)))),
        max_size=6,
    )
)
def test_graph_from_arrays_only_value_errors(arrays):
    try:
        Graph.from_arrays(arrays)
    except ValueError:
        pass


# ---- configs ------------------------------------------------------------------------------
@settings(max_examples=N_CASES["parse_set"], **FUZZ)
@given(
    st.lists(
        st.one_of(
            st.text(max_size=20),
            st.builds(
                "{}{}{}={}".format,
                st.sampled_from(["", "model", "channel", " x "]),
                st.sampled_from(["", ".", "..", "=", ". "]),
                st.text("ab.= ", max_size=4),
                st.text(max_size=6),
            ),
        ),
        max_size=5,
    )
)
def test_parse_set_only_config_errors(items):
    try:
        out = parse_set(items)
    except ConfigError:
        return
    assert all(isinstance(kv, dict) for kv in out.values())


SECTION_KEYS = {
    "model": ["hidden", "n_shifts", "readout", "dtype", "in_features", "bogus"],
    "channel": ["fading", "snr_db", "beta", "csi", "gamma", "path_loss", "fading_block"],
    "train": ["epochs", "lr", "batch_size", "train_draws", "device", "progress"],
    "data": ["n_nodes", "n_communities", "n_train", "n_test", "zz"],
}
override_value = st.one_of(
    st.integers(-2, 50),
    st.floats(),
    st.booleans(),
    st.text(max_size=6),
    st.lists(st.integers(-1, 8), max_size=3),
    st.sampled_from(["inf", "nan", "none", "1e999", "[2,3]"]),
)
overrides = st.dictionaries(
    st.sampled_from(list(SECTION_KEYS) + ["bogus", "seed"]),
    st.one_of(
        st.dictionaries(st.sampled_from(sum(SECTION_KEYS.values(), [])), override_value, max_size=3), override_value
    ),
    max_size=3,
)


@settings(max_examples=N_CASES["resolve"], **FUZZ)
@given(
    st.sampled_from(["source-localization", "flocking", "nope"]),
    st.sampled_from(["ideal", "gnn-air", "airgnn-nocsi", "airgnn-csi", "x"]),
    st.sampled_from(["quick", "paper", "huge"]),
    overrides,
)
def test_resolve_only_config_errors(task, mode, preset, ov):
    try:
        cfg = resolve(task, mode, preset=preset, overrides=ov)
    except ConfigError:
        return
    assert RunConfig.from_dict(cfg.to_dict()) == cfg


BASE = resolve("source-localization", "airgnn-nocsi").to_dict()


@settings(max_examples=N_CASES["run_config_from_dict"], **FUZZ)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["task", "mode", "seed", "preset", "model", "channel", "train", "data"]),
            st.one_of(st.none(), st.sampled_from(sum(SECTION_KEYS.values(), []))),
            st.one_of(override_value, anything, st.just("__drop__")),
        ),
        min_size=1,
        max_size=4,
    )
)
def test_run_config_from_dict_only_config_errors(edits):
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in BASE.items()}
    for section, name, value in edits:
        if name is None or not isinstance(d.get(section), dict):
            if value == "__drop__":
                d.pop(section, None)
            else:
                d[section] = value
        elif value == "__drop__":
            d[section].pop(name, None)
        else:
            d[section][name] = value
    try:
        RunConfig.from_dict(d)
    except ConfigError:
        pass


# ---- rejection counters of the real process loops ----------------------------------------
class _Payload:
    def __init__(self, b: bytes) -> None:
        self._b = b

    def to_bytes(self) -> bytes:
        return self._b


class _Sample:
    def __init__(self, key_expr: str, payload: bytes = b"", kind=None) -> None:
        self.key_expr, self.payload, self.kind = key_expr, _Payload(payload), kind


class _Query:
    def __init__(self) -> None:
        self.replies: list = []
        self.payload = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def reply(self, key_expr, payload) -> None:
        self.replies.append(msgpack.unpackb(payload))


class _Reply:
    def __init__(self, payload: bytes) -> None:
        self.ok, self.err = _Sample("w", payload), None


class FakeSession:
    """The part of ``zenoh.Session`` the node agent and the emulator use, in memory: puts
    on a declared publisher go to ``on_put(key, payload)``; ``deliver`` calls subscribers."""

    def __init__(self, weights_payload: bytes | None = None, on_put=None) -> None:
        import zenoh

        self._kind_put = zenoh.SampleKind.PUT
        self.subs: dict[str, list] = {}
        self.queryables: dict[str, object] = {}
        self.weights_payload = weights_payload
        self.on_put = on_put or (lambda k, p: None)

    # session API
    def declare_subscriber(self, key_expr, handler, **kw):
        self.subs.setdefault(key_expr, []).append(handler)
        return object()

    def declare_publisher(self, key_expr, **kw):
        session = self

        class Pub:
            def put(self, payload):
                session.on_put(key_expr, bytes(payload))

        return Pub()

    def declare_queryable(self, key_expr, handler, **kw):
        self.queryables[key_expr] = handler
        return object()

    def liveliness(self):
        session = self

        class Liveliness:
            def declare_subscriber(self, key_expr, handler, history=False):
                if "/alive/weights/" in key_expr:  # the weights service is up
                    handler(_Sample(key_expr.replace("*", "0"), kind=session._kind_put))
                return object()

            def declare_token(self, key_expr):
                return object()

        return Liveliness()

    def get(self, selector, timeout=None):
        return [_Reply(self.weights_payload)] if self.weights_payload else []

    # test side
    def deliver(self, key_expr: str, payload: bytes) -> None:
        for pattern, handlers in self.subs.items():
            if pattern == key_expr or (pattern.endswith("/*") and key_expr.rsplit("/", 1)[0] == pattern[:-2]):
                for h in handlers:
                    h(_Sample(key_expr, payload))

    def stats(self, key_expr: str) -> dict:
        q = _Query()
        self.queryables[key_expr](q)
        return q.replies[0]


class _Loop:
    """Runs a process loop in a thread over a FakeSession; stopped and joined at teardown."""

    def __init__(self, target, session, *args, **kw) -> None:
        self.stop = threading.Event()
        self.session = session
        self.thread = threading.Thread(target=target, args=(session, *args, self.stop), kwargs=kw, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        assert not self.thread.is_alive(), "process loop did not stop"


def _wait(q: queue.Queue, what: str, timeout_s: float = 10.0):
    try:
        return q.get(timeout=timeout_s)
    except queue.Empty:
        raise AssertionError(f"timed out waiting for {what}") from None


@pytest.fixture(scope="module")
def node_loop():
    """``run_node`` as node 0 of mesh "fz": every tx it sends is answered at once with an rx
    of the same round (an echoing emulator), so an input completes an inference and its out
    frame marks that everything queued before it was handled."""
    from airgnn_mesh.weights import weights_frame
    from node_agent.agent import run_node

    outs: queue.Queue = queue.Queue()
    session: FakeSession

    def on_put(k, payload):
        if k == wire.key("fz", "tx", 0):
            tx = wire.decode(payload, expect="tx")
            session.deliver(
                wire.key("fz", "rx", 0),
                wire.encode(wire.RxFrame(tx.inference, tx.layer, tx.shift, 0, 1, np.asarray(tx.values), ())),
            )
        elif k == wire.key("fz", "out", 0):
            outs.put(wire.decode(payload, expect="out"))

    session = FakeSession(wire.encode(weights_frame(tiny_weights())), on_put)
    loop = _Loop(run_node, session, "fz", 0, rx_timeout_s=30.0, weights_timeout_s=10.0)
    loop.outs = outs
    loop.next_inference = 0
    yield loop
    loop.close()


def _bad(payload: bytes, kind: str) -> bool:
    from airgnn_mesh.weights import decode_weights

    try:
        decode_weights(payload) if kind == "weights" else wire.decode(payload, expect=kind)
    except ValueError:
        return True
    return False


bad_node_frames = st.lists(
    st.one_of(
        st.tuples(
            st.just("in"),
            st.one_of(mutated_frame("in").map(_pack), st.binary(max_size=40), mutated_frame("rx").map(_pack)),
        ),
        st.tuples(st.just("rx"), st.one_of(mutated_frame("rx").map(_pack), st.binary(max_size=40))),
        st.tuples(st.just("weights"), st.one_of(mutated_frame("weights").map(_pack), st.binary(max_size=40))),
    ),
    min_size=1,
    max_size=6,
)


@settings(max_examples=N_CASES["node_agent_counts"], **FUZZ)
@given(bad_node_frames)
def test_node_agent_counts_every_rejected_frame(node_loop, frames):
    frames = [(k, p) for k, p in frames if _bad(p, k)]
    assume(frames)
    s = node_loop.session
    before = s.stats(wire.key("fz", "stats/node", 0))
    for kind, payload in frames:
        s.deliver(wire.key("fz", kind, 0) if kind != "weights" else wire.key("fz", "weights"), payload)
    inf = node_loop.next_inference = node_loop.next_inference + 1
    s.deliver(wire.key("fz", "in", 0), wire.encode(wire.InputFrame(inf, 0, np.ones((1, 1)))))
    out = _wait(node_loop.outs, f"the out frame of inference {inf}")
    assert out.inference == inf and out.error is None and np.isfinite(out.values).all()
    after = s.stats(wire.key("fz", "stats/node", 0))
    assert after["rejected"] - before["rejected"] == len(frames)
    n_weights = sum(k == "weights" for k, _ in frames)
    assert after["weights_rejected"] - before["weights_rejected"] == n_weights
    assert after["decode_rejected"] - before["decode_rejected"] == len(frames) - n_weights
    assert after["weights_version"] == 1  # a bad blob never replaces the weights


@pytest.fixture(scope="module")
def emulator_loop():
    """``run_emulator`` of mesh "fz" on a 1-node graph: a valid tx closes its round at once,
    and the rx it publishes marks that everything queued before it was handled."""
    from airgnn_mesh import channel as ch
    from airgnn_mesh.mesh.emulation import EmulatorCore, Topology
    from channel_emulator.service import run_emulator

    rxs: queue.Queue = queue.Queue()
    session = FakeSession(on_put=lambda k, p: rxs.put(wire.decode(p, expect="rx")) if "/rx/" in k else None)
    core = EmulatorCore(
        Topology(5, Graph.from_edges(1, [], []), ch.IDEAL, 0), deadline_s=30.0, alive={0}, report_rounds=True
    )
    loop = _Loop(run_emulator, session, "fz", core)
    loop.rxs, loop.next_inference = rxs, 0
    yield loop
    loop.close()


def _stale_topology(version: int) -> bytes:
    return wire.encode(wire.TopologyFrame(version, Graph.from_edges(2, [0], [1]).to_arrays()))


bad_emulator_frames = st.lists(
    st.one_of(
        st.tuples(
            st.sampled_from(["tx/0", "tx/1", "tx/x"]), st.one_of(mutated_frame("tx").map(_pack), st.binary(max_size=40))
        ),
        st.tuples(st.just("tx/7"), st.just(wire.encode(wire.TxFrame(0, 0, 0, 3, 1, np.ones((1, 1)))))),  # node != key
        st.tuples(
            st.just("topology"),
            st.one_of(
                mutated_frame("topology").map(_pack), st.binary(max_size=40), st.integers(1, 5).map(_stale_topology)
            ),
        ),
    ),  # not newer: rejected
    min_size=1,
    max_size=6,
)


@settings(max_examples=N_CASES["emulator_counts"], **FUZZ)
@given(bad_emulator_frames)
def test_emulator_counts_every_rejected_frame(emulator_loop, frames):
    def rejected(k, p):
        if k == "topology":
            try:
                f = wire.decode(p, expect="topology")
            except wire.FrameError:
                return True
            return f.version <= 5  # a newer valid one would be adopted: not sent (drawn rarely)
        try:
            f = wire.decode(p, expect="tx")
            return f.node != wire.node_of_key(k)
        except wire.FrameError:
            return True

    frames = [(k, p) for k, p in frames if rejected(k, p)]
    assume(frames)
    s = emulator_loop.session
    before = s.stats(wire.key("fz", "stats/emulator", 0))
    for k, payload in frames:
        s.deliver(wire.key("fz", k), payload)
    inf = emulator_loop.next_inference = emulator_loop.next_inference + 1
    s.deliver(wire.key("fz", "tx/0"), wire.encode(wire.TxFrame(inf, 0, 0, 0, 1, np.full((1, 2), 0.5))))
    rx = _wait(emulator_loop.rxs, f"the rx of inference {inf}")
    assert rx.round_id == (inf, 0, 0) and rx.node == 0
    after = s.stats(wire.key("fz", "stats/emulator", 0))
    assert after["rejected"] - before["rejected"] == len(frames)
    assert after["topology_version"] == 5


def test_case_budget_is_at_least_10000():
    assert sum(N_CASES.values()) >= 10_000 * min(SCALE, 1.0)
