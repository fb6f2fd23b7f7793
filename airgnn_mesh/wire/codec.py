"""Frames <-> wire bytes: ``seal`` / ``unseal`` (the CRC-32 trailer), ``encode``, ``decode``."""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from .arrays import field_int, field_str, frame_values, node_list, pack_array, unpack_array
from .bounds import (
    F8,
    MAX_ARRAYS,
    MAX_BATCH,
    MAX_FEATURES,
    MAX_ID,
    MAX_INDEX,
    MAX_NODES,
    MAX_PAYLOAD,
    MAX_ROUND_VERSIONS,
    WIRE_VERSION,
    FrameError,
)
from .crc import crc32
from .fast import (
    MISS_KEY,
    NO_MISSING,
    RX_CONSTS,
    RX_LAYOUT,
    TX_CONSTS,
    TX_LAYOUT,
    canonical_round,
    encode_round,
    fast_round,
)
from .frames import (
    FRAME_TYPES,
    InputFrame,
    OutFrame,
    RoundFrame,
    RxFrame,
    ShardFrame,
    TopologyFrame,
    TxFrame,
    WeightsFrame,
)


def seal(body: bytes) -> bytes:
    """msgpack bytes -> wire bytes: ``body`` + CRC-32(body), 4 bytes little-endian."""
    return body + crc32(body).to_bytes(4, "little")


def unseal(payload: bytes) -> bytes:
    """Wire bytes -> the msgpack body, after checking its CRC-32 (FrameError if it fails)."""
    if len(payload) < 5:
        raise FrameError(f"frame of {len(payload)} bytes is too short")
    view = memoryview(payload)
    body = view[:-4]
    if crc32(body) != int.from_bytes(view[-4:], "little"):
        raise FrameError("frame CRC-32 mismatch (corrupted or truncated)")
    return body


def _ints(values: Any) -> list[int]:
    return [int(v) for v in values]


# the msgpack map of each frame type after {"v", "t"}, in wire order (table-driven: one entry per type)
_FIELDS = {
    InputFrame: lambda f: {"i": f.inference, "n": f.node, "x": pack_array(f.values), "w": int(f.weights_version)},
    TxFrame: lambda f: {
        "i": f.inference, "l": f.layer, "k": f.shift, "n": f.node, "w": f.weights_version, "x": pack_array(f.values),
    },
    RxFrame: lambda f: {
        "i": f.inference, "l": f.layer, "k": f.shift, "n": f.node, "tv": f.topology_version,
        "x": pack_array(f.values), "miss": _ints(f.missing),
    },
    OutFrame: lambda f: {
        "i": f.inference, "n": f.node, "w": f.weights_version,
        "x": None if f.values is None else pack_array(f.values), "miss": _ints(f.missing), "err": f.error,
    },
    RoundFrame: lambda f: {
        "i": f.inference, "l": f.layer, "k": f.shift, "tv": f.topology_version, "miss": _ints(f.missing),
        "wv": _ints(f.weights_versions), **({"sh": int(f.shard)} if f.shard else {}),
    },
    ShardFrame: lambda f: {
        "i": f.inference, "l": f.layer, "k": f.shift, "sh": f.shard, "tv": f.topology_version,
        "nodes": _ints(f.nodes), "x": pack_array(f.values), "wv": _ints(f.weights_versions),
    },
    WeightsFrame: lambda f: {
        "ver": f.version, "sha": f.sha256, "hdr": f.header, "a": {k: pack_array(v) for k, v in f.arrays.items()},
    },
    TopologyFrame: lambda f: {
        "ver": f.version, "g": {k: pack_array(np.asarray(v)) for k, v in f.graph.items()}, "ch": f.channel,
        "seed": f.seed,
    },
}  # fmt: skip


def encode(frame: Any) -> bytes:
    """Frame -> wire bytes (msgpack + CRC-32); tx / rx frames of float64 (B, F) values in the
    canonical layout of :mod:`airgnn_mesh.wire.fast`."""
    cls = type(frame)
    if cls is TxFrame or cls is RxFrame:  # the hot frames first
        x = frame.values
        if type(x) is np.ndarray and x.dtype is F8 and x.ndim == 2:
            if cls is TxFrame:
                return encode_round(TX_LAYOUT, TX_CONSTS, frame, frame.weights_version, b"")
            tail = NO_MISSING if not frame.missing else MISS_KEY + msgpack.packb([int(m) for m in frame.missing])
            return encode_round(RX_LAYOUT, RX_CONSTS, frame, frame.topology_version, tail)
    fields = _FIELDS.get(cls)
    if fields is None:
        raise TypeError(f"not a frame: {cls.__name__}")
    return seal(msgpack.packb({"v": WIRE_VERSION, "t": frame.TYPE, **fields(frame)}, use_bin_type=True))


def decode(payload: bytes, expect: str | None = None, fast: bool = True) -> Any:
    """msgpack bytes -> validated frame. Raises FrameError (never anything else).

    ``fast=False`` skips the canonical-layout reader of tx/rx frames (:func:`canonical_round`)
    and their flat validator (:func:`fast_round`) and runs the per-field validators only: all
    three accept the same frames (the fuzz tests in tests/test_wire.py check it).
    """
    try:
        return _decode(payload, expect, fast)
    except FrameError:
        raise
    except Exception as exc:  # msgpack errors, odd types: all mean "bad frame"
        raise FrameError(f"undecodable frame ({type(exc).__name__}: {exc})") from None


def _decode(payload: bytes, expect: str | None, fast: bool = True) -> Any:
    if not isinstance(payload, (bytes, bytearray, memoryview)) or len(payload) > MAX_PAYLOAD:
        raise FrameError("payload is not bytes")
    if type(payload) is not bytes:  # decoded arrays may be views of the payload: never of a mutable one
        payload = bytes(payload)
    body = unseal(payload)
    if fast:
        frame = canonical_round(body, expect)
        if frame is not None:
            return frame
    d = msgpack.unpackb(body, raw=False, strict_map_key=True, max_bin_len=MAX_PAYLOAD)
    if not isinstance(d, dict):
        raise FrameError("frame is not a map")
    if d.get("v") != WIRE_VERSION:
        raise FrameError(f"wire version {d.get('v')!r}, this code speaks {WIRE_VERSION}")
    t = d.get("t")
    if t not in FRAME_TYPES:
        raise FrameError(f"unknown frame type {t!r}")
    if expect is not None and t != expect:
        raise FrameError(f"expected a {expect!r} frame, got {t!r}")
    if fast and (t == "rx" or t == "tx"):
        frame = fast_round(d, t)
        if frame is not None:
            return frame
    return _DECODERS[t](d)


def _decode_input(d: dict) -> InputFrame:
    w = field_int(d, "w") if "w" in d else 0
    return InputFrame(field_int(d, "i"), field_int(d, "n", hi=MAX_NODES - 1), frame_values(d.get("x"), "in.x"), w)


def _decode_tx(d: dict) -> TxFrame:
    return TxFrame(
        field_int(d, "i"),
        field_int(d, "l", hi=MAX_INDEX),
        field_int(d, "k", hi=MAX_INDEX),
        field_int(d, "n", hi=MAX_NODES - 1),
        field_int(d, "w"),
        frame_values(d.get("x"), "tx.x"),
    )


def _decode_rx(d: dict) -> RxFrame:
    return RxFrame(
        field_int(d, "i"),
        field_int(d, "l", hi=MAX_INDEX),
        field_int(d, "k", hi=MAX_INDEX),
        field_int(d, "n", hi=MAX_NODES - 1),
        field_int(d, "tv"),
        frame_values(d.get("x"), "rx.x"),
        node_list(d, "miss"),
    )


def _decode_out(d: dict) -> OutFrame:
    err = field_str(d, "err", optional=True)
    x = d.get("x")
    values = None if x is None else frame_values(x, "out.x")
    if (values is None) == (err is None):
        raise FrameError("out frame must carry exactly one of values and error")
    i, n, w = field_int(d, "i"), field_int(d, "n", hi=MAX_NODES - 1), field_int(d, "w")
    return OutFrame(i, n, w, values, node_list(d, "miss"), err)


def _versions(d: dict) -> tuple[int, ...]:
    wv = d.get("wv", [])
    if (
        type(wv) is not list
        or len(wv) > MAX_ROUND_VERSIONS
        or any(type(v) is not int or not 0 <= v <= MAX_ID for v in wv)
    ):
        raise FrameError("field 'wv' must be a short list of weights versions")
    return tuple(wv)


def _decode_round(d: dict) -> RoundFrame:
    wv = _versions(d)
    layer, shift = field_int(d, "l", hi=MAX_INDEX), field_int(d, "k", hi=MAX_INDEX)
    shard = field_int(d, "sh", hi=MAX_INDEX) if "sh" in d else 0
    return RoundFrame(field_int(d, "i"), layer, shift, field_int(d, "tv"), node_list(d, "miss"), wv, shard)


def _decode_shard(d: dict) -> ShardFrame:
    nodes = node_list(d, "nodes")
    if any(a >= b for a, b in zip(nodes, nodes[1:])):
        raise FrameError("field 'nodes' must be ascending node ids")
    x = unpack_array(d.get("x"), "shard.x", ndim=3)
    if x.shape[0] != len(nodes) or not (1 <= x.shape[1] <= MAX_BATCH and 1 <= x.shape[2] <= MAX_FEATURES):
        raise FrameError(
            f"shard.x: shape {x.shape} for {len(nodes)} nodes, outside (n, 1..{MAX_BATCH}, 1..{MAX_FEATURES})"
        )
    layer, shift = field_int(d, "l", hi=MAX_INDEX), field_int(d, "k", hi=MAX_INDEX)
    return ShardFrame(
        field_int(d, "i"), layer, shift, field_int(d, "sh", hi=MAX_INDEX), field_int(d, "tv"), nodes, x, _versions(d)
    )


def _decode_weights(d: dict) -> WeightsFrame:
    hdr = d.get("hdr")
    arrays = d.get("a")
    if not isinstance(hdr, dict) or not isinstance(arrays, dict) or len(arrays) > MAX_ARRAYS:
        raise FrameError("weights frame needs a header map and an arrays map")
    sha = field_str(d, "sha", max_len=64)
    if len(sha) != 64:
        raise FrameError("weights sha256 must be 64 hex chars")
    arrays = {str(k): unpack_array(v, f"weights.{k}") for k, v in arrays.items()}
    return WeightsFrame(field_int(d, "ver", lo=1), sha, hdr, arrays)


def _decode_topology(d: dict) -> TopologyFrame:
    g = d.get("g")
    if not isinstance(g, dict) or not {"n_nodes", "senders", "receivers", "weights"} <= set(g):
        raise FrameError("topology frame needs graph arrays n_nodes, senders, receivers, weights")
    graph = {str(k): unpack_array(v, f"topology.{k}", float_only=False) for k, v in g.items()}
    ch = d.get("ch")
    if ch is not None and not isinstance(ch, dict):
        raise FrameError("topology channel must be a map")
    seed = d.get("seed")
    if seed is not None:
        seed = field_int(d, "seed")
    return TopologyFrame(field_int(d, "ver", lo=1), graph, ch, seed)


_DECODERS = {
    "in": _decode_input,
    "tx": _decode_tx,
    "rx": _decode_rx,
    "out": _decode_out,
    "round": _decode_round,
    "weights": _decode_weights,
    "topology": _decode_topology,
    "shard": _decode_shard,
}
assert set(_DECODERS) == set(FRAME_TYPES), "a frame type without a decoder"
