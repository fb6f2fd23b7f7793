"""Wire frames of the mesh (docs/design.md, "Keys"): key expressions, encode, decode.

Modules: ``bounds`` (version, limits, FrameError), ``keys``, ``arrays`` (array records and
field validators), ``frames`` (the types), ``fast`` (the tx/rx hot path), ``codec``.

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
  senders, weights versions seen; with emulator shards, per shard), for audits and the fault
  checks (``airgnn-mesh chaos``).
* :class:`ShardFrame` ``shard/<s>``: emulator shard -> the other shards, the frames its own
  nodes sent in a round (values (n, B, F)).
"""

from .arrays import pack_array, unpack_array
from .bounds import (
    MAX_ARRAYS,
    MAX_BATCH,
    MAX_ELEMENTS,
    MAX_FEATURES,
    MAX_ID,
    MAX_INDEX,
    MAX_NODES,
    MAX_PAYLOAD,
    MAX_ROUND_VERSIONS,
    WIRE_VERSION,
    FrameError,
)
from .codec import decode, encode, seal, unseal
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
from .keys import alive_key, key, node_of_key

__all__ = [
    "FRAME_TYPES", "MAX_ARRAYS", "MAX_BATCH", "MAX_ELEMENTS", "MAX_FEATURES", "MAX_ID", "MAX_INDEX", "MAX_NODES",
    "MAX_PAYLOAD", "MAX_ROUND_VERSIONS", "WIRE_VERSION", "FrameError", "InputFrame", "OutFrame", "RoundFrame",
    "RxFrame", "ShardFrame", "TopologyFrame", "TxFrame", "WeightsFrame", "alive_key", "decode", "encode", "key",
    "node_of_key", "pack_array", "seal", "unpack_array", "unseal",
]  # fmt: skip
