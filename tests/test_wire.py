"""Wire frames: round trips, and every kind of bad frame is a FrameError (never a crash).

Then the fuzz tests of the decoders (strategies in fuzz_strategies.py, which says how the fuzzing
works): mutated frames of every type, the fast validator and the canonical round layout against the
per-field validators, byte mutations, CRC flips, random valid round trips, ``node_of_key``.
"""

import dataclasses

import msgpack
import numpy as np
import pytest
from fuzz_strategies import (
    FUZZ,
    N_CASES,
    SCALE,
    TYPES,
    VALID,
    VALID_BYTES,
    check_accepted,
    ignore_runtime_warnings,
    mutated_frame,
    pack,
    random_valid_frame,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from airgnn_mesh import wire
from airgnn_mesh.mesh.transport.weights_codec import verify_frame, weights_frame


def frames():
    x = np.arange(6, dtype=np.float64).reshape(3, 2) / 7
    yield wire.InputFrame(4, 2, x)
    yield wire.TxFrame(4, 1, 2, 3, 5, x.astype(np.float32))
    yield wire.TxFrame(4, 1, 2, 3, 5, x)  # float64 tx / rx: the canonical layout
    yield wire.RxFrame(4, 1, 2, 3, 9, x, (0, 7))
    yield wire.RxFrame(wire.MAX_ID, 1024, 0, wire.MAX_NODES - 1, 0, x)
    yield wire.OutFrame(4, 3, 5, x, (1,))
    yield wire.OutFrame(4, 3, 5, None, (), "timeout: something")
    yield wire.TopologyFrame(
        2,
        {
            "n_nodes": np.array(3),
            "senders": np.array([0, 1]),
            "receivers": np.array([1, 0]),
            "weights": np.array([0.5, 0.5]),
        },
        {"fading": "ideal", "snr_db": "inf"},
        11,
    )


@pytest.mark.parametrize("frame", list(frames()), ids=lambda f: f.TYPE)
def test_round_trip(frame):
    got = wire.decode(wire.encode(frame), expect=frame.TYPE)
    assert type(got) is type(frame)
    for fld in dataclasses.fields(frame):
        want, have = getattr(frame, fld.name), getattr(got, fld.name)
        if isinstance(want, np.ndarray):
            assert have.dtype == want.dtype and np.array_equal(have, want)
        elif isinstance(want, dict):
            assert set(have) == set(want)
        else:
            assert have == want


@pytest.mark.parametrize(
    "frame",
    [f for f in frames() if f.TYPE in ("tx", "rx") and f.values.dtype == np.float64],
    ids=lambda f: f"{f.TYPE}-{len(f.missing) if f.TYPE == 'rx' else ''}",
)
def test_round_frames_are_plain_msgpack_maps(frame):
    """The canonical layout of float64 tx / rx frames (fixed-width integers, read with one
    ``struct`` call) is still the documented msgpack map: any msgpack reader reads the same
    fields, and the per-field validators (``fast=False``) give the same frame."""
    payload = wire.encode(frame)
    d = msgpack.unpackb(wire.unseal(payload), raw=False)
    ver = "w" if frame.TYPE == "tx" else "tv"
    want = {
        "v": wire.WIRE_VERSION,
        "t": frame.TYPE,
        "i": frame.inference,
        "l": frame.layer,
        "k": frame.shift,
        "n": frame.node,
        ver: getattr(frame, "weights_version" if ver == "w" else "topology_version"),
        "x": {"dt": "f8", "sh": list(frame.values.shape), "b": frame.values.tobytes()},
    }
    if frame.TYPE == "rx":
        want["miss"] = list(frame.missing)
    assert d == want and list(d) == list(want)
    fast, full = wire.decode(payload), wire.decode(payload, fast=False)
    for got in (fast, full):
        assert type(got) is type(frame) and got.round_id == frame.round_id and np.array_equal(got.values, frame.values)
    assert wire.decode(wire.seal(msgpack.packb(d, use_bin_type=True))).round_id == frame.round_id  # smallest ints too


def test_weights_blob_round_trip():
    from mesh_fixtures import tiny_weights

    _, w = tiny_weights()
    frame = wire.decode(wire.encode(weights_frame(w, version=3)), expect="weights")
    got = verify_frame(frame)
    assert got.version == 3
    assert np.array_equal(got.layers[1].taps, w.layers[1].taps)


def _raw(**fields):
    d = {
        "v": wire.WIRE_VERSION,
        "t": "tx",
        "i": 0,
        "l": 0,
        "k": 0,
        "n": 1,
        "w": 1,
        "x": {"dt": "f8", "sh": [1, 2], "b": np.zeros(2).tobytes()},
    }
    d.update(fields)
    return wire.seal(msgpack.packb(d, use_bin_type=True))


@pytest.mark.parametrize(
    "payload,why",
    [
        (b"", "empty"),
        (b"\xc1garbage", "bad crc"),
        (wire.seal(b"\xc1garbage"), "not msgpack"),
        (wire.seal(msgpack.packb([1, 2, 3])), "not a map"),
        (_raw()[:-1], "truncated"),
        (_raw()[:20] + bytes([_raw()[20] ^ 1]) + _raw()[21:], "one bit flipped"),
        (_raw(v=1), "wire version"),
        (_raw(t="nope"), "unknown type"),
        (_raw(i=-1), "negative id"),
        (_raw(i=True), "bool id"),
        (_raw(l="0"), "string field"),
        (_raw(x={"dt": "f2", "sh": [1, 2], "b": np.zeros(2, np.float16).tobytes()}), "dtype"),
        (_raw(x={"dt": "i8", "sh": [1, 2], "b": np.zeros(2, np.int64).tobytes()}), "int values"),
        (_raw(x={"dt": "f8", "sh": [1, 3], "b": np.zeros(2).tobytes()}), "byte count"),
        (_raw(x={"dt": "f8", "sh": [2], "b": np.zeros(2).tobytes()}), "ndim"),
        (_raw(x={"dt": "f8", "sh": [0, 2], "b": b""}), "empty batch"),
        (_raw(x={"dt": "f8", "sh": [1, 2], "b": np.array([1.0, np.nan]).tobytes()}), "nan"),
        (_raw(x={"dt": "f8", "sh": [1, 2], "b": np.array([1.0, np.inf]).tobytes()}), "inf"),
        (_raw(x={"dt": "f8", "sh": [1 << 20, 1 << 20], "b": b""}), "huge shape"),
        (_raw(x=None), "no values"),
    ],
)
def test_bad_frames_are_frame_errors(payload, why):
    with pytest.raises(wire.FrameError):
        wire.decode(payload)


def test_expect_mismatch():
    with pytest.raises(wire.FrameError, match="expected"):
        wire.decode(wire.encode(next(frames())), expect="rx")


def test_bad_weights_blob_rejected():
    from mesh_fixtures import tiny_weights

    from airgnn_mesh.checkpoint import CheckpointError

    _, w = tiny_weights()
    good = weights_frame(w, version=2)
    tampered = wire.WeightsFrame(
        2, good.sha256, good.header, {**good.arrays, "layer0/bias": good.arrays["layer0/bias"] + 1}
    )
    with pytest.raises(CheckpointError, match="checksum"):
        verify_frame(wire.decode(wire.encode(tampered)))
    wrong_version = wire.WeightsFrame(3, good.sha256, good.header, good.arrays)
    with pytest.raises(CheckpointError, match="version"):
        verify_frame(wrong_version)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=256))
def test_random_bytes_never_crash(data):
    try:
        wire.decode(data)
    except wire.FrameError:
        pass


@settings(max_examples=200, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(["v", "t", "i", "l", "k", "n", "w", "x", "tv", "miss", "err", "ver", "g"]),
        st.one_of(
            st.integers(-3, 3),
            st.text(max_size=4),
            st.none(),
            st.binary(max_size=8),
            st.lists(st.integers(-2, 2), max_size=3),
            st.sampled_from(list(wire.FRAME_TYPES)),
        ),
    )
)
def test_random_maps_never_crash(d):
    try:
        wire.decode(wire.seal(msgpack.packb(d, use_bin_type=True)))
    except wire.FrameError:
        pass


def test_node_of_key():
    assert wire.node_of_key("airgnn/m/tx/17") == 17
    with pytest.raises(wire.FrameError):
        wire.node_of_key("airgnn/m/tx/x")


def test_decoded_values_do_not_alias_a_mutable_payload():
    """Round frames' values are views of the payload (no copy); a bytearray payload is copied
    first, so changing it afterwards cannot change a decoded frame."""
    x = np.arange(4, dtype=np.float64).reshape(1, 4)
    for frame in (wire.TxFrame(1, 0, 0, 2, 1, x), wire.RxFrame(1, 0, 0, 2, 1, x)):
        buf = bytearray(wire.encode(frame))
        got = wire.decode(buf)
        buf[-12:-4] = np.float64(99.0).tobytes()
        assert np.array_equal(got.values, x) and not got.values.flags.writeable


# ---- fuzzing: hypothesis over every frame decoder ---------------------------------------
@ignore_runtime_warnings
@pytest.mark.parametrize("t", TYPES)
def test_mutated_frames_decode_or_frame_error(t):
    @settings(max_examples=N_CASES["mutated_frames"] // len(TYPES), **FUZZ)
    @given(mutated_frame(t), st.sampled_from([None, "same", "other"]))
    def prop(d, expect_kind):
        payload = pack(d)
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


@ignore_runtime_warnings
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
        payload = pack(d)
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


@ignore_runtime_warnings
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


@ignore_runtime_warnings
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


@ignore_runtime_warnings
@settings(max_examples=N_CASES["byte_mutations"], **FUZZ)
@given(st.sampled_from(TYPES), st.data())
def test_byte_mutations_of_valid_frames(t, data):
    buf = mutate_bytes(data, bytearray(VALID_BYTES[t]), 1, 4)
    try:  # sealed with a fresh CRC: the mutated body itself must be validated
        frame = wire.decode(wire.seal(bytes(buf)))
    except wire.FrameError:
        return
    check_accepted(frame, frame.TYPE)


@ignore_runtime_warnings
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


@ignore_runtime_warnings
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


@ignore_runtime_warnings
@settings(max_examples=N_CASES["node_of_key"], **FUZZ)
@given(st.one_of(st.text(max_size=30), st.integers(-5, 1 << 21).map(lambda i: f"airgnn/m/tx/{i}")))
def test_node_of_key_only_frame_errors(k):
    try:
        node = wire.node_of_key(k)
    except wire.FrameError:
        return
    assert 0 <= node < wire.MAX_NODES


def test_case_budget_is_at_least_10000():
    """The fuzz tests of all files generate at least 10,000 cases by default (N_CASES, fuzz_strategies.py)."""
    assert sum(N_CASES.values()) >= 10_000 * min(SCALE, 1.0)
