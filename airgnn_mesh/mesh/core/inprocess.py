"""The mesh without a network: node state machines and the emulator core in one process.

Every frame still goes through ``wire.encode``/``wire.decode``, so this runs the exact
protocol the Zenoh processes run, minus the transport; it is the fast variant of the
equivalence test (docs/design.md, "Processes"). Nodes in ``dead`` never run: the emulator
sees them as not alive, as after a liveliness DELETE. With ``n_shards`` > 1 the emulator is
sharded (:class:`airgnn_mesh.mesh.core.sharding.ShardCore`): a node's tx goes to the shard that
owns it, each shard's bundle to every other shard, as over Zenoh.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np

from ... import channel as ch
from ... import wire
from ...graph import Graph
from ...local import ModelWeights
from . import node_protocol as proto
from .emulation import EmulatorCore, Topology
from .partition import partition, shard_of
from .sharding import ShardCore


class InProcessMesh:
    """N node state machines + one emulator core, exchanging encoded frames through a queue.

    Shapes: :meth:`infer` takes x (B, N, F0) and returns outputs (B, N, C) (NaN rows for
    dead nodes) and the set of missing senders reported by the nodes. ``parse_channel``: how
    the emulator core reads a TopologyFrame's channel (:class:`EmulatorCore`).
    """

    def __init__(
        self,
        graph: Graph,
        weights: ModelWeights,
        channel: ch.ChannelConfig,
        seed: int,
        dead: set | None = None,
        deadline_s: float = 1.0,
        parse_channel: Callable[[dict], ch.ChannelConfig] | None = None,
        n_shards: int = 1,
    ) -> None:
        self.graph = graph
        self.dead = set(dead or ())
        self.nodes = {i: proto.NodeState(i) for i in range(graph.n_nodes) if i not in self.dead}
        for st in self.nodes.values():
            proto.step(st, proto.NewWeights(weights), 0.0)
        topo = Topology(1, graph, channel, seed)
        kw = dict(alive=set(self.nodes), report_rounds=True, parse_channel=parse_channel)
        if n_shards == 1:
            self.shards = [EmulatorCore(topo, deadline_s, **kw)]
            self.owner = np.zeros(graph.n_nodes, dtype=np.int64)
            self.blocks = [np.arange(graph.n_nodes)]
        else:
            self.blocks = partition(graph, n_shards)
            self.owner = shard_of(self.blocks, graph.n_nodes)
            self.shards = [ShardCore(topo, s, self.blocks, deadline_s, **kw) for s in range(n_shards)]
        self.reports: list[wire.RoundFrame] = []  # every shard's round reports, in the order they closed
        self.emulator = self.shards[0]
        self.n_outputs = weights.n_outputs
        self.now = 0.0

    def publish_weights(self, weights: ModelWeights) -> None:
        """Hand every node a new version (adopted between inferences)."""
        for st in self.nodes.values():
            proto.step(st, proto.NewWeights(weights), self.now)

    def infer(
        self, inference: int, x: np.ndarray, drop: Callable[[object, object], bool] | None = None
    ) -> tuple[np.ndarray, set]:
        """Run one inference on inputs x (B, N, F0); returns (outputs (B, N, C), missing).

        ``drop(dest, frame)``: True for a frame that is lost on its way to ``dest`` (a shard
        index, or ``"node"``). When nothing is in flight and nodes are still waiting, time
        passes to the next round deadline of the emulator (its shards), which closes what it
        can. The round reports of the inference are kept in :attr:`reports`."""
        b = x.shape[0]
        outputs = np.full((b, self.graph.n_nodes, self.n_outputs), np.nan)
        missing: set = set()
        queue: deque = deque()
        for i in self.nodes:
            queue.append(("node", wire.encode(wire.InputFrame(inference, i, np.asarray(x[:, i, :], dtype=np.float64)))))
        pending = set(self.nodes)
        while True:
            while queue:
                dest, payload = queue.popleft()
                frame = wire.decode(payload)
                if drop is not None and drop(dest, frame):
                    continue
                if dest == "node":
                    sent = proto.step(self.nodes[frame.node], frame, self.now)
                elif isinstance(frame, wire.ShardFrame):
                    sent = self.shards[dest].on_bundle(frame, self.now)
                else:
                    sent = self.shards[dest].on_tx(frame, self.now)
                self._route(sent, queue, outputs, missing, pending)
            due = [d for d in (shard.next_deadline() for shard in self.shards) if d is not None]
            if not pending or not due:
                break
            self.now = max(self.now, min(due))  # nothing in flight: time passes to the next deadline
            for shard in self.shards:
                self._route(shard.expire(self.now), queue, outputs, missing, pending)
        for shard in self.shards:
            self.reports.extend(shard.reports)
            shard.reports.clear()
        if pending:
            raise RuntimeError(f"inference {inference}: nodes {sorted(pending)[:10]} gave no output")
        return outputs, missing

    def _route(self, sent: list, queue: deque, outputs: np.ndarray, missing: set, pending: set) -> None:
        """Queue what was sent (a shard's bundles to every other shard first), take outputs."""
        for shard in self.shards:
            for bundle in getattr(shard, "outbox", ()):
                queue.extend((s, wire.encode(bundle)) for s in range(len(self.shards)) if s != bundle.shard)
            getattr(shard, "outbox", []).clear()
        for f in sent:
            if isinstance(f, wire.OutFrame):
                f = wire.decode(wire.encode(f))
                if f.error is not None:
                    raise RuntimeError(f.error)
                outputs[:, f.node, :] = f.values
                missing.update(f.missing)
                pending.discard(f.node)
            elif isinstance(f, wire.TxFrame):
                queue.append((int(self.owner[f.node]), wire.encode(f)))
            else:
                queue.append(("node", wire.encode(f)))
