"""The mesh without a network: node state machines and the emulator core in one process.

Every frame still goes through ``wire.encode``/``wire.decode``, so this runs the exact
protocol the Zenoh processes run, minus the transport; it is the fast variant of the
equivalence test (docs/design.md, "Processes"). Nodes in ``dead`` never run: the emulator
sees them as not alive, as after a liveliness DELETE.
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
    ) -> None:
        self.graph = graph
        self.dead = set(dead or ())
        self.nodes = {i: proto.NodeState(i) for i in range(graph.n_nodes) if i not in self.dead}
        for st in self.nodes.values():
            proto.step(st, proto.NewWeights(weights), 0.0)
        self.emulator = EmulatorCore(
            Topology(1, graph, channel, seed), deadline_s, alive=set(self.nodes), parse_channel=parse_channel
        )
        self.n_outputs = weights.n_outputs
        self.now = 0.0

    def publish_weights(self, weights: ModelWeights) -> None:
        """Hand every node a new version (adopted between inferences)."""
        for st in self.nodes.values():
            proto.step(st, proto.NewWeights(weights), self.now)

    def infer(self, inference: int, x: np.ndarray) -> tuple[np.ndarray, set]:
        """Run one inference on inputs x (B, N, F0); returns (outputs (B, N, C), missing)."""
        b = x.shape[0]
        outputs = np.full((b, self.graph.n_nodes, self.n_outputs), np.nan)
        missing: set = set()
        queue: deque = deque()
        for i in self.nodes:
            queue.append(("node", wire.encode(wire.InputFrame(inference, i, np.asarray(x[:, i, :], dtype=np.float64)))))
        pending = set(self.nodes)
        while queue:
            dest, payload = queue.popleft()
            frame = wire.decode(payload)
            if dest == "node":
                sent = proto.step(self.nodes[frame.node], frame, self.now)
            else:
                sent = self.emulator.on_tx(frame, self.now)
            for f in sent:
                if isinstance(f, wire.OutFrame):
                    f = wire.decode(wire.encode(f))
                    if f.error is not None:
                        raise RuntimeError(f.error)
                    outputs[:, f.node, :] = f.values
                    missing.update(f.missing)
                    pending.discard(f.node)
                else:
                    queue.append(("emulator" if isinstance(f, wire.TxFrame) else "node", wire.encode(f)))
        if pending:
            raise RuntimeError(f"inference {inference}: nodes {sorted(pending)[:10]} gave no output")
        return outputs, missing
