"""Wire frames: round trips, and every kind of bad frame is a FrameError (never a crash)."""

import dataclasses

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from airgnn_mesh import wire
from airgnn_mesh.weights import verify_frame, weights_frame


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
