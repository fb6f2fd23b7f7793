"""The frame types (shapes per node; B = samples in the frame, F = values per sample)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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
    of the round's transmissions (one, unless nodes mixed versions); topology_version; shard:
    the emulator shard that closed it for its receivers (0 with one emulator; with E shards a
    round is closed once every shard reported it).
    """

    inference: int
    layer: int
    shift: int
    topology_version: int
    missing: tuple[int, ...] = ()
    weights_versions: tuple[int, ...] = ()
    shard: int = 0
    TYPE = "round"

    @property
    def round_id(self) -> tuple[int, int, int]:
        return (self.inference, self.layer, self.shift)


@dataclass(slots=True)
class ShardFrame:
    """Emulator shard -> the other shards (``shard/<s>``): what the nodes shard ``shard`` owns
    sent in round (inference, layer, shift), so that every shard holds the round's whole signal.

    nodes: the owned senders heard, ascending; values (len(nodes), B, F): their frames in that
    order; weights_versions: the distinct weights versions of those frames; topology_version:
    the topology the round uses. An owned sender not in ``nodes`` is missing from the round.
    """

    inference: int
    layer: int
    shift: int
    shard: int
    topology_version: int
    nodes: tuple[int, ...]
    values: np.ndarray
    weights_versions: tuple[int, ...] = ()
    TYPE = "shard"

    @property
    def round_id(self) -> tuple[int, int, int]:
        return (self.inference, self.layer, self.shift)


FRAME_TYPES = {
    c.TYPE: c for c in (InputFrame, TxFrame, RxFrame, OutFrame, WeightsFrame, TopologyFrame, RoundFrame, ShardFrame)
}
