"""Wire frames of the mesh (DESIGN.md "The mesh runtime"): key expressions, encode, decode.

Every message is a msgpack map ``{"v": WIRE_VERSION, "t": <type>, ...}`` followed by the
CRC-32 of those bytes (4 bytes, little-endian): a frame corrupted anywhere on its way -- by a
faulty relay, a bad buffer, a bit flip -- is rejected, not only a malformed one. (The CRC
detects accidents; a forged frame is kept out by mutual TLS and access control, deploy/.)
Arrays travel as
``{"dt": "f8"|"f4", "sh": [d0, d1, ...], "b": <raw little-endian bytes>}``. :func:`decode`
validates the frame type, its version, every field's type, array dtype, shape bounds and
finite values, and raises :class:`FrameError` on anything else; processes catch it, count
the frame as rejected and go on (a bad frame never crashes a process).

Frames (shapes per node; B = samples in the frame, F = values per sample):

* :class:`InputFrame` ``in/<node>``: driver -> node, input features x (B, F0).
* :class:`TxFrame` ``tx/<node>``: node -> emulator, round (inference, layer, shift), the
  frame z^(k)_i (B, F_in) the node transmits (paper eq. 4).
* :class:`RxFrame` ``rx/<node>``: emulator -> node, the normalized superposed sum
  [S_air z + n]_i (B, F_in) (eq. 5) and the senders missing from that round.
* :class:`OutFrame` ``out/<node>``: node -> driver, the node's output (B, C) or an error.
* :class:`WeightsFrame` ``weights``: versioned, checksummed model weights.
* :class:`TopologyFrame` ``topology``: versioned graph (and optionally channel and seed).
* :class:`RoundFrame` ``rounds``: emulator -> observers, how each round closed (missing
  senders, weights versions seen), for audits and the fault checks (``airgnn-mesh chaos``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

try:  # zlib-ng computes the very same CRC-32 as zlib, ~20x faster on a 128 KB frame (README)
    from zlib_ng.zlib_ng import crc32 as _crc32
except ImportError:  # pragma: no cover - the dependency is declared; the stdlib gives equal values
    from zlib import crc32 as _crc32

WIRE_VERSION = 2  # 2: CRC-32 trailer, InputFrame.weights_version, RoundFrame
MAX_BATCH = 1 << 16
MAX_FEATURES = 4096
MAX_NODES = 1 << 20
MAX_ELEMENTS = 1 << 26  # any one array
MAX_ID = 1 << 62
_DTYPES = {"f8": np.dtype("<f8"), "f4": np.dtype("<f4"), "i8": np.dtype("<i8")}
_F8 = _DTYPES["f8"]
_FLOAT_DTYPES = {"f8": _F8, "f4": _DTYPES["f4"]}
_add_reduce = np.add.reduce


class FrameError(ValueError):
    """A frame that fails to decode or validate (it is dropped and counted)."""


# ---- key expressions ---------------------------------------------------------------------
def key(mesh: str, kind: str, ident: Any = None) -> str:
    """``airgnn/<mesh>/<kind>[/<ident>]``, e.g. ``key("m", "tx", 3) == "airgnn/m/tx/3"``."""
    return f"airgnn/{mesh}/{kind}" if ident is None else f"airgnn/{mesh}/{kind}/{ident}"


def alive_key(mesh: str, role: str, ident: Any = "*") -> str:
    """Liveliness token key ``airgnn/<mesh>/alive/<role>/<id>`` (role: node, emulator, weights)."""
    return f"airgnn/{mesh}/alive/{role}/{ident}"


def node_of_key(key_expr: str) -> int:
    """The node id at the end of a per-node key; FrameError if it is not an integer."""
    tail = str(key_expr).rsplit("/", 1)[-1]
    try:
        node = int(tail)
    except ValueError:
        raise FrameError(f"key {key_expr!r} does not end in a node id") from None
    if not 0 <= node < MAX_NODES:
        raise FrameError(f"node id {node} out of range")
    return node


# ---- arrays ------------------------------------------------------------------------------
def pack_array(a: np.ndarray) -> dict:
    """Array -> wire map (float64, float32 or int64 only)."""
    if type(a) is np.ndarray and a.dtype is _F8:  # the frames' common case: no conversion
        return {"dt": "f8", "sh": list(a.shape), "b": a.tobytes()}
    arr = np.asarray(a)
    if arr.dtype.kind == "f" and arr.dtype.itemsize == 4:
        name = "f4"
    elif arr.dtype.kind in "iub":
        name = "i8"
    else:
        name = "f8"
    return {"dt": name, "sh": list(arr.shape), "b": np.ascontiguousarray(arr, dtype=_DTYPES[name]).tobytes()}


def unpack_array(obj: Any, what: str, ndim: int | None = None, float_only: bool = True) -> np.ndarray:
    """Wire map -> read-only array, validated (dtype, shape bounds, byte count, finite)."""
    if type(obj) is not dict or len(obj) != 3:
        raise FrameError(f"{what}: not an array record")
    name, shape, buf = obj.get("dt"), obj.get("sh"), obj.get("b")
    dt = _DTYPES.get(name) if type(name) is str else None
    if dt is None or (float_only and name == "i8"):
        raise FrameError(f"{what}: dtype {name!r} not allowed")
    if type(shape) is not list or len(shape) > 4 or (ndim is not None and len(shape) != ndim):
        raise FrameError(f"{what}: bad shape {shape!r} (expected {ndim} dimensions)")
    n = 1
    for d in shape:
        if type(d) is not int or d < 0:
            raise FrameError(f"{what}: bad shape {shape!r}")
        n *= d
    if n > MAX_ELEMENTS:
        raise FrameError(f"{what}: {n} elements exceed the bound {MAX_ELEMENTS}")
    if type(buf) is not bytes or len(buf) != n * dt.itemsize:
        raise FrameError(f"{what}: {len(buf) if isinstance(buf, bytes) else '?'} bytes for shape {shape} {name}")
    arr = np.frombuffer(buf, dtype=dt).reshape(shape)
    # all finite <=> the sum is finite, except when the sum overflows: then check exactly
    if dt.kind == "f" and not math.isfinite(float(arr.sum())) and not np.isfinite(arr).all():
        raise FrameError(f"{what}: non-finite values")
    return arr


def _frame_values(obj: Any, what: str, max_features: int = MAX_FEATURES) -> np.ndarray:
    arr = unpack_array(obj, what, ndim=2)
    if not (1 <= arr.shape[0] <= MAX_BATCH and 1 <= arr.shape[1] <= max_features):
        raise FrameError(f"{what}: shape {arr.shape} outside (1..{MAX_BATCH}, 1..{max_features})")
    return arr


def _int(d: dict, name: str, lo: int = 0, hi: int = MAX_ID) -> int:
    v = d.get(name)
    if type(v) is not int or not lo <= v <= hi:
        raise FrameError(f"field {name!r} must be an int in [{lo}, {hi}], got {v!r}")
    return v


def _str(d: dict, name: str, max_len: int = 4096, optional: bool = False) -> str | None:
    v = d.get(name)
    if v is None and optional:
        return None
    if not isinstance(v, str) or len(v) > max_len:
        raise FrameError(f"field {name!r} must be a string of at most {max_len} chars")
    return v


def _ids_below(values: list, bound: int) -> bool:
    for v in values:
        if type(v) is not int or not 0 <= v < bound:
            return False
    return True


def _node_list(d: dict, name: str) -> tuple[int, ...]:
    v = d.get(name, [])
    if type(v) is not list or len(v) > MAX_NODES or not _ids_below(v, MAX_NODES):
        raise FrameError(f"field {name!r} must be a list of node ids")
    return tuple(v)


def _hot_values(obj: Any) -> np.ndarray | None:
    """The (B, F) values of a round frame's array record when every check passes, else None.

    The same checks as :func:`_frame_values` in one flat function (a node runs it on every
    rx, the emulator on every tx: few Python calls keep a just-woken process's cold caches
    small). None sends the frame to the full validators, which accept it or say why not.
    """
    if type(obj) is not dict or len(obj) != 3:
        return None
    name, shape, buf = obj.get("dt"), obj.get("sh"), obj.get("b")
    if type(name) is not str or type(shape) is not list or len(shape) != 2 or type(buf) is not bytes:
        return None
    dt = _FLOAT_DTYPES.get(name)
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


def _ids_ok(*ids: Any) -> bool:
    for v in ids:
        if type(v) is not int or not 0 <= v <= 1024:
            return False
    return True


def _fast_round(d: dict, t: str) -> Any:
    """tx / rx frames without a Python call per field, or None (then the full path runs)."""
    i, n = d.get("i"), d.get("n")
    if type(i) is not int or not 0 <= i <= MAX_ID or type(n) is not int or not 0 <= n < MAX_NODES:
        return None
    if not _ids_ok(d.get("l"), d.get("k")):
        return None
    ver = d.get("w" if t == "tx" else "tv")
    if type(ver) is not int or not 0 <= ver <= MAX_ID:
        return None
    x = _hot_values(d.get("x"))
    if x is None:
        return None
    if t == "tx":
        return TxFrame(i, d["l"], d["k"], n, ver, x)
    miss = d.get("miss", [])
    if type(miss) is not list:
        return None
    return RxFrame(i, d["l"], d["k"], n, ver, x, tuple(miss) if not miss else _node_list(d, "miss"))


# ---- the round frames' canonical layout (a node's and the emulator's per-round cost) ------
def _fixstr(text: str) -> bytes:
    return bytes([0xA0 | len(text)]) + text.encode()


def _round_layout(t: str, version_key: str) -> tuple[struct.Struct, tuple[bytes, ...]]:
    """(struct, constants) of a tx/rx frame as :func:`encode` writes it: the msgpack map
    ``{"v", "t", "i", "l", "k", "n", <version_key>, "x": {"dt": "f8", "sh": [B, F], "b": ...}}``
    (rx: then ``"miss"``) with every integer at a fixed width (uint64 ``i`` and the version,
    uint16 ``l`` / ``k``, uint32 ``n``, ``B``, ``F``, bin32 ``b``). Any msgpack reader reads
    it as the same map; :func:`_canonical_round` reads it with one ``struct`` call."""
    consts = (
        bytes([0x88 if t == "tx" else 0x89])
        + _fixstr("v")
        + bytes([WIRE_VERSION])
        + _fixstr("t")
        + _fixstr(t)
        + _fixstr("i")
        + b"\xcf",
        _fixstr("l") + b"\xcd",
        _fixstr("k") + b"\xcd",
        _fixstr("n") + b"\xce",
        _fixstr(version_key) + b"\xcf",
        _fixstr("x") + b"\x83" + _fixstr("dt") + _fixstr("f8") + _fixstr("sh") + b"\x92\xce",
        b"\xce",
        _fixstr("b") + b"\xc6",
    )
    return struct.Struct(">" + "".join(f"{len(c)}s{code}" for c, code in zip(consts, "QHHIQIII"))), consts


_TX_LAYOUT, _TX_CONSTS = _round_layout("tx", "w")
_RX_LAYOUT, _RX_CONSTS = _round_layout("rx", "tv")
_MISS_KEY = _fixstr("miss")
_NO_MISSING = _MISS_KEY + b"\x90"  # "miss": []


def _encode_round(layout: struct.Struct, c: tuple, frame: Any, version: int, tail: bytes) -> bytes:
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
    return body + _crc32(body).to_bytes(4, "little")


def _canonical_round(body: memoryview, expect: str | None) -> Any:
    """A tx/rx frame in the canonical layout, validated as :func:`_fast_round` validates it;
    None for anything else (the msgpack path then accepts it or says why not)."""
    if not body:
        return None
    head = body[0]
    if head == 0x88:
        t, layout, consts = "tx", _TX_LAYOUT, _TX_CONSTS
    elif head == 0x89:
        t, layout, consts = "rx", _RX_LAYOUT, _RX_CONSTS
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
        or layer > 1024
        or k > 1024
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
    elif body[end:] != _NO_MISSING:
        if body[end : end + 5] != _MISS_KEY:
            return None
        try:  # the map's last value
            miss = msgpack.unpackb(body[end + 5 :])
        except Exception:  # noqa: BLE001 - any msgpack error: the full path says what is wrong
            return None
        if type(miss) is not list or not miss or len(miss) > MAX_NODES or not _ids_below(miss, MAX_NODES):
            return None
        missing = tuple(miss)
    data = body[size:end]
    total = sum(data.cast("d")) if nb <= 2048 else _add_reduce(np.frombuffer(data, _F8), None)
    if not math.isfinite(total):
        return None
    x = np.ndarray((b, f), _F8, data)  # read-only view of the payload
    return TxFrame(i, layer, k, n, ver, x) if t == "tx" else RxFrame(i, layer, k, n, ver, x, missing)


# ---- frames ------------------------------------------------------------------------------
@dataclass(slots=True)
class InputFrame:
    """Driver -> node: inputs of one inference.

    inference: inference id (keys the channel draws, DESIGN "Reproducible draws");
    node: receiving node; values: raw input features (B, F0); weights_version: the weights
    version every node must run this inference with (0: each node's newest), so that no
    inference mixes versions while a new one spreads.
    """

    inference: int
    node: int
    values: np.ndarray
    weights_version: int = 0
    TYPE = "in"


@dataclass(slots=True)
class TxFrame:
    """Node -> emulator: the values node ``node`` transmits in round (inference, layer, shift).

    weights_version: the weights the node runs this inference with; values (B, F_in).
    """

    inference: int
    layer: int
    shift: int
    node: int
    weights_version: int
    values: np.ndarray
    TYPE = "tx"

    @property
    def round_id(self) -> tuple[int, int, int]:
        return (self.inference, self.layer, self.shift)


@dataclass(slots=True)
class RxFrame:
    """Emulator -> node: receiver ``node``'s normalized superposed sum of a round (eq. 5).

    values (B, F_in); missing: senders of the round that contributed nothing (dead or late);
    topology_version: the topology the round used.
    """

    inference: int
    layer: int
    shift: int
    node: int
    topology_version: int
    values: np.ndarray
    missing: tuple[int, ...] = ()
    TYPE = "rx"

    @property
    def round_id(self) -> tuple[int, int, int]:
        return (self.inference, self.layer, self.shift)


@dataclass(slots=True)
class OutFrame:
    """Node -> driver: the node's output of one inference (B, C), or ``error`` (then values None).

    missing: union of the senders missing in any round of the inference.
    """

    inference: int
    node: int
    weights_version: int
    values: np.ndarray | None
    missing: tuple[int, ...] = ()
    error: str | None = None
    TYPE = "out"


@dataclass(slots=True)
class WeightsFrame:
    """Weights service -> nodes: model weights ``arrays`` + JSON-able ``header`` (see
    :func:`airgnn_mesh.checkpoint.weights_to_arrays`), ``version`` and ``sha256`` =
    :func:`airgnn_mesh.checkpoint.digest` (arrays, header). Checked by the receiver."""

    version: int
    sha256: str
    header: dict
    arrays: dict = field(default_factory=dict)
    TYPE = "weights"


@dataclass(slots=True)
class TopologyFrame:
    """Driver/config -> emulator: versioned graph (:meth:`Graph.to_arrays`), optional channel
    config dict (``ChannelConfig`` fields) and channel seed, applied to rounds opened later."""

    version: int
    graph: dict
    channel: dict | None = None
    seed: int | None = None
    TYPE = "topology"


@dataclass(slots=True)
class RoundFrame:
    """Emulator -> observers (``rounds``): how one round closed, for audits and fault checks.

    missing: senders that contributed nothing; weights_versions: the distinct weights versions
    of the round's transmissions (one, unless nodes mixed versions); topology_version.
    """

    inference: int
    layer: int
    shift: int
    topology_version: int
    missing: tuple[int, ...] = ()
    weights_versions: tuple[int, ...] = ()
    TYPE = "round"

    @property
    def round_id(self) -> tuple[int, int, int]:
        return (self.inference, self.layer, self.shift)


FRAME_TYPES = {c.TYPE: c for c in (InputFrame, TxFrame, RxFrame, OutFrame, WeightsFrame, TopologyFrame, RoundFrame)}


def seal(body: bytes) -> bytes:
    """msgpack bytes -> wire bytes: ``body`` + CRC-32(body), 4 bytes little-endian."""
    return body + _crc32(body).to_bytes(4, "little")


def unseal(payload: bytes) -> bytes:
    """Wire bytes -> the msgpack body, after checking its CRC-32 (FrameError if it fails)."""
    if len(payload) < 5:
        raise FrameError(f"frame of {len(payload)} bytes is too short")
    view = memoryview(payload)
    body = view[:-4]
    if _crc32(body) != int.from_bytes(view[-4:], "little"):
        raise FrameError("frame CRC-32 mismatch (corrupted or truncated)")
    return body


def encode(frame: Any) -> bytes:
    """Frame -> wire bytes (msgpack + CRC-32)."""
    cls = type(frame)
    if cls is RxFrame or cls is TxFrame:  # the hot frames first: canonical layout when float64 (B, F)
        x = frame.values
        if type(x) is np.ndarray and x.dtype is _F8 and x.ndim == 2:
            if cls is TxFrame:
                return _encode_round(_TX_LAYOUT, _TX_CONSTS, frame, frame.weights_version, b"")
            tail = _NO_MISSING if not frame.missing else _MISS_KEY + msgpack.packb([int(m) for m in frame.missing])
            return _encode_round(_RX_LAYOUT, _RX_CONSTS, frame, frame.topology_version, tail)
        if cls is RxFrame:
            return seal(
                msgpack.packb(
                    {
                        "v": WIRE_VERSION,
                        "t": "rx",
                        "i": frame.inference,
                        "l": frame.layer,
                        "k": frame.shift,
                        "n": frame.node,
                        "tv": frame.topology_version,
                        "x": pack_array(x),
                        "miss": [int(m) for m in frame.missing],
                    },
                    use_bin_type=True,
                )
            )
        return seal(
            msgpack.packb(
                {
                    "v": WIRE_VERSION,
                    "t": "tx",
                    "i": frame.inference,
                    "l": frame.layer,
                    "k": frame.shift,
                    "n": frame.node,
                    "w": frame.weights_version,
                    "x": pack_array(x),
                },
                use_bin_type=True,
            )
        )
    d: dict[str, Any] = {"v": WIRE_VERSION, "t": frame.TYPE}
    if isinstance(frame, InputFrame):
        d.update(i=frame.inference, n=frame.node, x=pack_array(frame.values), w=int(frame.weights_version))
    elif isinstance(frame, OutFrame):
        d.update(
            i=frame.inference,
            n=frame.node,
            w=frame.weights_version,
            x=None if frame.values is None else pack_array(frame.values),
            miss=[int(m) for m in frame.missing],
            err=frame.error,
        )
    elif isinstance(frame, RoundFrame):
        d.update(
            i=frame.inference,
            l=frame.layer,
            k=frame.shift,
            tv=frame.topology_version,
            miss=[int(m) for m in frame.missing],
            wv=[int(v) for v in frame.weights_versions],
        )
    elif isinstance(frame, WeightsFrame):
        d.update(
            ver=frame.version, sha=frame.sha256, hdr=frame.header, a={k: pack_array(v) for k, v in frame.arrays.items()}
        )
    elif isinstance(frame, TopologyFrame):
        d.update(
            ver=frame.version,
            g={k: pack_array(np.asarray(v)) for k, v in frame.graph.items()},
            ch=frame.channel,
            seed=frame.seed,
        )
    else:
        raise TypeError(f"not a frame: {type(frame).__name__}")
    return seal(msgpack.packb(d, use_bin_type=True))


def decode(payload: bytes, expect: str | None = None, fast: bool = True) -> Any:
    """msgpack bytes -> validated frame. Raises FrameError (never anything else).

    ``fast=False`` skips the canonical-layout reader of tx/rx frames (:func:`_canonical_round`)
    and their flat validator (:func:`_fast_round`) and runs the per-field validators only: all
    three accept the same frames (tests/test_fuzz.py checks it).
    """
    try:
        return _decode(payload, expect, fast)
    except FrameError:
        raise
    except Exception as exc:  # msgpack errors, odd types: all mean "bad frame"
        raise FrameError(f"undecodable frame ({type(exc).__name__}: {exc})") from None


def _decode(payload: bytes, expect: str | None, fast: bool = True) -> Any:
    if not isinstance(payload, (bytes, bytearray, memoryview)) or len(payload) > (1 << 30):
        raise FrameError("payload is not bytes")
    if type(payload) is not bytes:  # decoded arrays may be views of the payload: never of a mutable one
        payload = bytes(payload)
    body = unseal(payload)
    if fast:
        frame = _canonical_round(body, expect)
        if frame is not None:
            return frame
    d = msgpack.unpackb(body, raw=False, strict_map_key=True, max_bin_len=1 << 30)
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
        frame = _fast_round(d, t)
        if frame is not None:
            return frame
    if t == "in":
        return InputFrame(
            _int(d, "i"),
            _int(d, "n", hi=MAX_NODES - 1),
            _frame_values(d.get("x"), "in.x"),
            _int(d, "w") if "w" in d else 0,
        )
    if t == "tx":
        return TxFrame(
            _int(d, "i"),
            _int(d, "l", hi=1024),
            _int(d, "k", hi=1024),
            _int(d, "n", hi=MAX_NODES - 1),
            _int(d, "w"),
            _frame_values(d.get("x"), "tx.x"),
        )
    if t == "rx":
        return RxFrame(
            _int(d, "i"),
            _int(d, "l", hi=1024),
            _int(d, "k", hi=1024),
            _int(d, "n", hi=MAX_NODES - 1),
            _int(d, "tv"),
            _frame_values(d.get("x"), "rx.x"),
            _node_list(d, "miss"),
        )
    if t == "out":
        err = _str(d, "err", optional=True)
        x = d.get("x")
        values = None if x is None else _frame_values(x, "out.x")
        if (values is None) == (err is None):
            raise FrameError("out frame must carry exactly one of values and error")
        return OutFrame(_int(d, "i"), _int(d, "n", hi=MAX_NODES - 1), _int(d, "w"), values, _node_list(d, "miss"), err)
    if t == "round":
        wv = d.get("wv", [])
        if type(wv) is not list or len(wv) > 64 or any(type(v) is not int or not 0 <= v <= MAX_ID for v in wv):
            raise FrameError("field 'wv' must be a short list of weights versions")
        return RoundFrame(
            _int(d, "i"), _int(d, "l", hi=1024), _int(d, "k", hi=1024), _int(d, "tv"), _node_list(d, "miss"), tuple(wv)
        )
    if t == "weights":
        hdr = d.get("hdr")
        arrays = d.get("a")
        if not isinstance(hdr, dict) or not isinstance(arrays, dict) or len(arrays) > 1024:
            raise FrameError("weights frame needs a header map and an arrays map")
        sha = _str(d, "sha", max_len=64)
        if len(sha) != 64:
            raise FrameError("weights sha256 must be 64 hex chars")
        return WeightsFrame(
            _int(d, "ver", lo=1), sha, hdr, {str(k): unpack_array(v, f"weights.{k}") for k, v in arrays.items()}
        )
    # topology
    g = d.get("g")
    if not isinstance(g, dict) or not {"n_nodes", "senders", "receivers", "weights"} <= set(g):
        raise FrameError("topology frame needs graph arrays n_nodes, senders, receivers, weights")
    graph = {str(k): unpack_array(v, f"topology.{k}", float_only=False) for k, v in g.items()}
    ch = d.get("ch")
    if ch is not None and not isinstance(ch, dict):
        raise FrameError("topology channel must be a map")
    seed = d.get("seed")
    if seed is not None:
        seed = _int(d, "seed")
    return TopologyFrame(_int(d, "ver", lo=1), graph, ch, seed)
