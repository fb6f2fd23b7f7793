"""One shard of a sharded channel emulator (``mesh up --emulators E``), without I/O.

The nodes are partitioned among E shards (:func:`airgnn_mesh.mesh.core.partition.partition`);
shard s *owns* its block R_s: it collects the TxFrames of R_s only, and sends R_s their rx.
Every rx depends on the whole round's signal -- the sums on the senders adjacent to the
receiver, the noise on rms(x) over all transmitting nodes (``channel``'s convention) -- so
the shards exchange what their nodes sent: once shard s has the frames of its expected
senders (or at the round's deadline), it sends one :class:`airgnn_mesh.wire.ShardFrame` with
them to the other shards. When it holds the bundles of every expected peer shard (the peers
whose liveliness token is up, minus suspects), or at the deadline plus ``bundle_grace_s``,
the round closes: the shard assembles the full signal x (B, N, F) -- the very frames one
emulator would have -- and computes its own receivers' rows only with the one-emulator
function (``emulation.apply_round(..., receivers=R_s)``: the channel is keyed per receiver
block, :mod:`airgnn_mesh.round_channel`, so it draws only the blocks of its receivers), and
rms(x) comes from the whole signal: its rx are bitwise those of one emulator.

Missing senders. A sender's presence in a round is decided by its owner alone: it is in the
round iff its frame reached its owner before the owner closed its part. So every shard that
holds all bundles sees the same signal and reports the same missing senders. A bundle that
does not reach a shard in time (its shard is dead, cut off or too slow) makes all that peer's
nodes missing *for this shard's receivers only*; this shard's RoundFrame then lists them and
the others' do not: the judge (:mod:`airgnn_mesh.mesh.core.judge`) checks each receiver
against the centralized model with the senders its own shard reported missing silenced.
A peer whose bundle missed a deadline is *suspect*: later rounds do not wait for it until a
bundle of it arrives again or its liveliness changes (as for senders).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ... import channel as ch
from ...graph import Graph
from ...wire import RxFrame, ShardFrame, TopologyFrame, TxFrame
from .emulation import EmulatorCore, RoundDraws, Topology, apply_round
from .emulation import Round as EmulatorRound
from .partition import shard_of

BUNDLE_GRACE = 0.5  # a round waits for late peer bundles this fraction of its deadline after the deadline


@dataclass
class ShardRound(EmulatorRound):
    """A round as a shard sees it: its own senders' frames, the peers' bundles."""

    peers_pending: set = field(default_factory=set)  # peer shards expected, bundle not here yet
    bundles: dict = field(default_factory=dict)  # peer shard -> ShardFrame
    bundle_sent: bool = False  # this shard's part closed and sent
    final_deadline: float = 0.0


class ShardCore(EmulatorCore):
    """Shard ``shard`` of ``blocks`` (the nodes of each shard, as :func:`partition` gives them).

    Its methods update the core in place and return the rx frames to send; the bundles for
    the other shards collect in :attr:`outbox` and the round reports in :attr:`reports` (the
    caller drains both)."""

    def __init__(
        self,
        topology: Topology,
        shard: int,
        blocks: list,
        deadline_s: float = 1.0,
        bundle_grace_s: float | None = None,
        alive: set | None = None,
        peers_alive: set | None = None,
        report_rounds: bool = False,
        draws: RoundDraws | None = None,
        parse_channel: Callable[[dict], ch.ChannelConfig] | None = None,
    ) -> None:
        super().__init__(topology, deadline_s, alive, report_rounds, draws, parse_channel)
        n = topology.graph.n_nodes
        if not 0 <= shard < len(blocks) or sum(len(b) for b in blocks) != n:
            raise ValueError(f"shard {shard} of {len(blocks)} blocks that do not cover the {n} nodes")
        self.shard, self.n_shards = int(shard), len(blocks)
        self.owner = shard_of([np.asarray(b) for b in blocks], n)
        if (self.owner < 0).any():
            raise ValueError("the shard blocks leave nodes without an owner")
        self.owned = frozenset(int(i) for i in blocks[shard])
        self._owned_sorted = sorted(self.owned)
        self.bundle_grace_s = BUNDLE_GRACE * self.deadline_s if bundle_grace_s is None else float(bundle_grace_s)
        peers = set(range(self.n_shards)) - {self.shard}
        self.peers_alive: set[int] = set(peers) if peers_alive is None else set(peers_alive) & peers
        self.peer_suspect: set[int] = set()
        self.outbox: list[ShardFrame] = []
        self.counters.update({"foreign": 0, "bundles_sent": 0, "bundles_late": 0, "bundles_missed": 0})

    # ---- events -----------------------------------------------------------------------
    def set_topology(self, frame: TopologyFrame) -> None:
        """A newer topology (the nodes keep their owners: ValueError if the node count changes)."""
        n = Graph.from_arrays(frame.graph).n_nodes
        if n != len(self.owner):
            raise ValueError(f"a sharded emulator keeps its {len(self.owner)} nodes, the topology has {n}")
        super().set_topology(frame)

    def on_tx(self, frame: TxFrame, now: float) -> list[RxFrame]:
        """A transmission of an owned node (any other node's is counted ``foreign`` and dropped)."""
        if frame.node not in self.owned:
            self.counters["foreign"] += 1
            self.counters["rejected"] += 1
            return []
        return super().on_tx(frame, now) + self._progress(frame.round_id)

    def on_bundle(self, frame: ShardFrame, now: float) -> list[RxFrame]:
        """A peer shard's bundle of round ``frame.round_id``."""
        peer, rid = int(frame.shard), frame.round_id
        if peer == self.shard:
            return []  # our own, delivered back by the session
        if not 0 <= peer < self.n_shards or any(self.owner[i] != peer for i in frame.nodes if i < len(self.owner)):
            self.counters["rejected"] += 1
            return []
        self.peer_suspect.discard(peer)
        rnd = self.rounds.get(rid)
        if rnd is None:
            if self.admission.is_closed(rid):
                self.counters["bundles_late"] += 1
                return []
            rnd = self._open(rid, tuple(frame.values.shape[1:]), now)
            if rnd is None:
                return []
        if (
            peer in rnd.bundles
            or tuple(frame.values.shape[1:]) != rnd.shape
            or max(frame.nodes, default=-1) >= len(self.owner)
        ):
            self.counters["rejected"] += 1
            return []
        rnd.bundles[peer] = frame
        rnd.weights_versions.update(int(v) for v in frame.weights_versions)
        rnd.peers_pending.discard(peer)
        self.counters["max_inference"] = max(self.counters["max_inference"], frame.inference)
        return self._progress(rid)

    def on_alive(self, node: int, alive: bool, now: float) -> list[RxFrame]:
        """Liveliness change of a node (only owned ones are waited for)."""
        out = super().on_alive(node, alive, now)
        return out + self._progress_all()

    def on_peer(self, peer: int, alive: bool, now: float) -> list[RxFrame]:
        """Liveliness change of peer shard ``peer``: a gone peer is not waited for."""
        if peer == self.shard or not 0 <= peer < self.n_shards:
            return []
        self.peer_suspect.discard(peer)
        if alive:
            self.peers_alive.add(peer)
            return []
        self.peers_alive.discard(peer)
        for rnd in self.rounds.values():
            rnd.peers_pending.discard(peer)
        return self._progress_all()

    def expire(self, now: float) -> list[RxFrame]:
        """Close this shard's part of every round past its deadline (its late senders missing),
        then every round past its final deadline (the peers without a bundle missing)."""
        out: list[RxFrame] = []
        for rnd in list(self.rounds.values()):
            if not rnd.bundle_sent and rnd.deadline <= now:
                self.suspect |= rnd.pending  # alive but silent past the deadline
                rnd.pending.clear()
                self._send_bundle(rnd)
            if rnd.bundle_sent and (rnd.final_deadline <= now or not rnd.peers_pending):
                if rnd.peers_pending:
                    self.counters["bundles_missed"] += len(rnd.peers_pending)
                    self.peer_suspect |= rnd.peers_pending
                    rnd.peers_pending.clear()
                out.extend(self._close(rnd))
        return out

    def next_deadline(self) -> float | None:
        return min((r.final_deadline if r.bundle_sent else r.deadline for r in self.rounds.values()), default=None)

    # ---- internals ------------------------------------------------------------------------
    def _open(self, rid: tuple[int, int, int], shape: tuple[int, int], now: float) -> ShardRound | None:
        base = super()._open(rid, shape, now)
        if base is None:
            return None
        rnd = ShardRound(**{f: getattr(base, f) for f in EmulatorRound.__dataclass_fields__})
        rnd.pending &= self.owned
        rnd.peers_pending = self.peers_alive - self.peer_suspect
        rnd.final_deadline = rnd.deadline + self.bundle_grace_s
        self.rounds[rid] = rnd
        return rnd

    def _complete(self, rnd: EmulatorRound) -> bool:
        return not rnd.pending and rnd.bundle_sent and not rnd.peers_pending

    def _progress(self, rid: tuple[int, int, int]) -> list[RxFrame]:
        """Send the bundle of round ``rid`` once its own senders are in; close it once complete."""
        rnd = self.rounds.get(rid)
        if rnd is None:
            return []
        if not rnd.bundle_sent and not rnd.pending:
            self._send_bundle(rnd)
        return self._close(rnd) if self._complete(rnd) else []

    def _progress_all(self) -> list[RxFrame]:
        out: list[RxFrame] = []
        for rid in list(self.rounds):
            out.extend(self._progress(rid))
        return out

    def _send_bundle(self, rnd: ShardRound) -> None:
        nodes = tuple(sorted(rnd.values))
        b, f = rnd.shape
        values = np.stack([rnd.values[i] for i in nodes]) if nodes else np.zeros((0, b, f))
        versions = tuple(sorted(rnd.weights_versions))
        self.outbox.append(ShardFrame(*rnd.round_id, self.shard, rnd.topology.version, nodes, values, versions))
        rnd.bundle_sent = True
        self.counters["bundles_sent"] += 1

    def _signal(self, rnd: ShardRound) -> dict:
        values = dict(rnd.values)
        for frame in rnd.bundles.values():
            values.update(zip(frame.nodes, frame.values))
        return values

    def _receivers(self, rnd: EmulatorRound) -> set:
        return set(self.owned)

    def _rows(self, rnd: EmulatorRound, values: dict, drawn: object) -> tuple[dict, tuple[int, ...]]:
        """Only this shard's receivers' rows (their receiver blocks drawn), bitwise one emulator's:
        ``values`` holds the whole round's signal, so rms(x) is the one emulator's too."""
        receivers = self._owned_sorted
        rows, missing = apply_round(rnd.topology, rnd.round_id, values, rnd.shape, drawn, receivers=receivers)
        return dict(zip(receivers, rows)), missing
