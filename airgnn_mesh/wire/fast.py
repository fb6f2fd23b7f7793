"""The hot path of tx / rx frames: every node decodes an rx and encodes a tx per round.

Two readers that accept exactly the frames the full validators accept (the fuzz tests in
tests/test_wire.py check all three agree): :func:`fast_round`, a flat validator of a decoded
msgpack map, and :func:`canonical_round`, which reads the fixed-width layout
:func:`encode_round` writes with one ``struct`` call. Either returns None for anything it does
not take; the full path then accepts the frame or says why not.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import msgpack
import numpy as np

from .arrays import ids_below, node_list
from .bounds import F8, FLOAT_DTYPES, MAX_BATCH, MAX_ELEMENTS, MAX_FEATURES, MAX_ID, MAX_INDEX, MAX_NODES, WIRE_VERSION
from .crc import crc32
from .frames import RxFrame, TxFrame

_add_reduce = np.add.reduce


def hot_values(obj: Any) -> np.ndarray | None:
    """The (B, F) values of a round frame's array record when every check passes, else None.

    The same checks as :func:`frame_values` in one flat function (a node runs it on every
    rx, the emulator on every tx: few Python calls keep a just-woken process's cold caches
    small). None sends the frame to the full validators, which accept it or say why not.
    """
    if type(obj) is not dict or len(obj) != 3:
        return None
    name, shape, buf = obj.get("dt"), obj.get("sh"), obj.get("b")
    if type(name) is not str or type(shape) is not list or len(shape) != 2 or type(buf) is not bytes:
        return None
    dt = FLOAT_DTYPES.get(name)
    b, f = shape
    if (
        dt is None
        or type(b) is not int
        or type(f) is not int
        or not 1 <= b <= MAX_BATCH
        or not 1 <= f <= MAX_FEATURES
        or b * f > MAX_ELEMENTS
        or len(buf) != b * f * dt.itemsize
    ):
        return None
    # all finite <=> the sum is finite (an overflowing sum: the full check decides); small frames
    # are summed by the builtin, which wakes far less code than a numpy reduction
    total = (
        sum(memoryview(buf).cast("d" if name == "f8" else "f"))
        if b * f <= 256
        else _add_reduce(np.frombuffer(buf, dt), None)
    )
    if not math.isfinite(total):
        return None
    return np.ndarray((b, f), dt, buf)  # read-only view of the payload's bytes


def ids_ok(*ids: Any) -> bool:
    for v in ids:
        if type(v) is not int or not 0 <= v <= MAX_INDEX:
            return False
    return True


def fast_round(d: dict, t: str) -> Any:
    """tx / rx frames without a Python call per field, or None (then the full path runs)."""
    i, n = d.get("i"), d.get("n")
    if type(i) is not int or not 0 <= i <= MAX_ID or type(n) is not int or not 0 <= n < MAX_NODES:
        return None
    if not ids_ok(d.get("l"), d.get("k")):
        return None
    ver = d.get("w" if t == "tx" else "tv")
    if type(ver) is not int or not 0 <= ver <= MAX_ID:
        return None
    x = hot_values(d.get("x"))
    if x is None:
        return None
    if t == "tx":
        return TxFrame(i, d["l"], d["k"], n, ver, x)
    miss = d.get("miss", [])
    if type(miss) is not list:
        return None
    return RxFrame(i, d["l"], d["k"], n, ver, x, tuple(miss) if not miss else node_list(d, "miss"))


# ---- the round frames' canonical layout (a node's and the emulator's per-round cost) ------
def fixstr(text: str) -> bytes:
    return bytes([0xA0 | len(text)]) + text.encode()


def round_layout(t: str, version_key: str) -> tuple[struct.Struct, tuple[bytes, ...]]:
    """(struct, constants) of a tx/rx frame as :func:`encode` writes it: the msgpack map
    ``{"v", "t", "i", "l", "k", "n", <version_key>, "x": {"dt": "f8", "sh": [B, F], "b": ...}}``
    (rx: then ``"miss"``) with every integer at a fixed width (uint64 ``i`` and the version,
    uint16 ``l`` / ``k``, uint32 ``n``, ``B``, ``F``, bin32 ``b``). Any msgpack reader reads
    it as the same map; :func:`canonical_round` reads it with one ``struct`` call."""
    consts = (
        bytes([0x88 if t == "tx" else 0x89])
        + fixstr("v")
        + bytes([WIRE_VERSION])
        + fixstr("t")
        + fixstr(t)
        + fixstr("i")
        + b"\xcf",
        fixstr("l") + b"\xcd",
        fixstr("k") + b"\xcd",
        fixstr("n") + b"\xce",
        fixstr(version_key) + b"\xcf",
        fixstr("x") + b"\x83" + fixstr("dt") + fixstr("f8") + fixstr("sh") + b"\x92\xce",
        b"\xce",
        fixstr("b") + b"\xc6",
    )
    return struct.Struct(">" + "".join(f"{len(c)}s{code}" for c, code in zip(consts, "QHHIQIII"))), consts


TX_LAYOUT, TX_CONSTS = round_layout("tx", "w")
RX_LAYOUT, RX_CONSTS = round_layout("rx", "tv")
MISS_KEY = fixstr("miss")
NO_MISSING = MISS_KEY + b"\x90"  # "miss": []


def encode_round(layout: struct.Struct, c: tuple, frame: Any, version: int, tail: bytes) -> bytes:
    x = frame.values
    b, f = x.shape
    data = x.tobytes()
    body = (
        layout.pack(
            c[0],
            frame.inference,
            c[1],
            frame.layer,
            c[2],
            frame.shift,
            c[3],
            frame.node,
            c[4],
            version,
            c[5],
            b,
            c[6],
            f,
            c[7],
            len(data),
        )
        + data
        + tail
    )
    return body + crc32(body).to_bytes(4, "little")


def canonical_round(body: memoryview, expect: str | None) -> Any:
    """A tx/rx frame in the canonical layout, validated as :func:`fast_round` validates it;
    None for anything else (the msgpack path then accepts it or says why not)."""
    if not body:
        return None
    head = body[0]
    if head == 0x88:
        t, layout, consts = "tx", TX_LAYOUT, TX_CONSTS
    elif head == 0x89:
        t, layout, consts = "rx", RX_LAYOUT, RX_CONSTS
    else:
        return None
    size = layout.size
    if (expect is not None and expect != t) or len(body) < size:
        return None
    h = layout.unpack_from(body)
    if h[0::2] != consts:
        return None
    i, layer, k, n, ver, b, f, nb = h[1::2]
    end = size + nb
    if (
        i > MAX_ID
        or layer > MAX_INDEX
        or k > MAX_INDEX
        or n >= MAX_NODES
        or ver > MAX_ID
        or not 1 <= b <= MAX_BATCH
        or not 1 <= f <= MAX_FEATURES
        or b * f > MAX_ELEMENTS
        or nb != 8 * b * f
        or len(body) < end
    ):
        return None
    missing: tuple = ()
    if t == "tx":
        if len(body) != end:
            return None
    elif body[end:] != NO_MISSING:
        if body[end : end + 5] != MISS_KEY:
            return None
        try:  # the map's last value
            miss = msgpack.unpackb(body[end + 5 :])
        except Exception:  # noqa: BLE001 - any msgpack error: the full path says what is wrong
            return None
        if type(miss) is not list or not miss or len(miss) > MAX_NODES or not ids_below(miss, MAX_NODES):
            return None
        missing = tuple(miss)
    data = body[size:end]
    total = sum(data.cast("d")) if nb <= 2048 else _add_reduce(np.frombuffer(data, F8), None)
    if not math.isfinite(total):
        return None
    x = np.ndarray((b, f), F8, data)  # read-only view of the payload
    return TxFrame(i, layer, k, n, ver, x) if t == "tx" else RxFrame(i, layer, k, n, ver, x, missing)
