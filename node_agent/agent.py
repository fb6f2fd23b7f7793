"""The node agent's Zenoh loop around :func:`airgnn_mesh.mesh.core.node_protocol.step`.

Declares (``<m>`` = mesh): subscribers ``in/<i>``, ``rx/<i>``, ``weights``; publishers
``tx/<i>``, ``out/<i>`` (congestion control BLOCK, express); queryable ``stats/node/<i>``;
and, once it holds verified weights, the liveliness token ``alive/node/<i>``.

The shape every mesh service has: named callbacks that only enqueue ``(kind, payload)``
events (docs/zenoh.md: drain promptly, never block in callbacks), and one
:meth:`NodeService.run` loop that decodes, steps the state machine and publishes. A frame that
fails to decode is counted. Fault injection, if any, is passed in by the entry point
(``wrap_tx``); this package never imports it.
"""

from __future__ import annotations

import gc
import os
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import msgpack
import zenoh

from airgnn_mesh import wire
from airgnn_mesh.mesh.core import node_protocol as proto
from airgnn_mesh.mesh.transport.weights_client import decode_weights, fetch_weights

TICK = proto.Tick()
PARENT_CHECK_S = 0.1  # how often the parent is looked at (a syscall: not on every frame)


class NodeService:
    """Node ``node`` of mesh ``mesh`` on ``session``: declarations, event queue, loop."""

    def __init__(
        self,
        session: Any,
        mesh: str,
        node: int,
        rx_timeout_s: float = 5.0,
        wrap_tx: Callable[[Any], Any] | None = None,
    ) -> None:
        self.session, self.mesh, self.node = session, mesh, node
        self.state = proto.NodeState(node, rx_timeout_s=rx_timeout_s)
        self.counters = {"decode_rejected": 0, "weights_rejected": 0}
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self._declared = [  # referenced until close: a dropped declaration stops delivering
            session.declare_subscriber(wire.key(mesh, "in", node), self._on_input),
            session.declare_subscriber(wire.key(mesh, "rx", node), self._on_rx),
            session.declare_subscriber(wire.key(mesh, "weights"), self._on_weights),
            session.declare_queryable(wire.key(mesh, "stats/node", node), self._on_stats, complete=True),
        ]
        zenoh_pubs = {
            kind: session.declare_publisher(
                wire.key(mesh, kind, node), congestion_control=zenoh.CongestionControl.BLOCK, express=True
            )
            for kind in ("tx", "out")
        }
        self._declared.extend(zenoh_pubs.values())
        self.pubs = dict(zenoh_pubs)
        if wrap_tx is not None:
            self.pubs["tx"] = wrap_tx(self.pubs["tx"])

    # ---- callbacks: enqueue only (stats replies from a snapshot of the counters) ------------
    def _on_input(self, sample: Any) -> None:
        self.q.put(("in", sample.payload.to_bytes()))

    def _on_rx(self, sample: Any) -> None:
        self.q.put(("rx", sample.payload.to_bytes()))

    def _on_weights(self, sample: Any) -> None:
        self.q.put(("weights", sample.payload.to_bytes()))

    def _on_stats(self, query: Any) -> None:
        c = dict(self.state.counters)
        stats = {
            "role": "node",
            "id": self.node,
            "weights_version": self.state.weights_version,
            "last_done": self.state.last_done,  # the largest inference id this node finished
            "injected": dict(getattr(self.pubs["tx"], "counts", {})),
            "rejected": c.pop("rejected") + self.counters["decode_rejected"] + self.counters["weights_rejected"],
            **c,
            **self.counters,
        }
        with query:
            query.reply(wire.key(self.mesh, "stats/node", self.node), msgpack.packb(stats))

    # ---- start: the weights first --------------------------------------------------------------
    def fetch_initial_weights(self, stop: threading.Event, timeout_s: float) -> bool:
        """Wait for the weights service's token, fetch and verify its blob, adopt it. False when
        ``stop`` was set first; raises TimeoutError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        service_up = threading.Event()
        service_sub = self.session.liveliness().declare_subscriber(
            wire.alive_key(self.mesh, "weights", "*"),
            lambda s: service_up.set() if s.kind == zenoh.SampleKind.PUT else None,
            history=True,
        )
        try:
            got = None
            while got is None and not stop.is_set():
                if service_up.wait(min(0.5, max(0.0, deadline - time.monotonic()))):
                    got = fetch_weights(
                        self.session, self.mesh, timeout_s=min(2.0, max(0.1, deadline - time.monotonic()))
                    )
                    if got is None:
                        stop.wait(0.05)  # the service is going away or sent a bad blob: back off, don't spin
                if got is None and time.monotonic() > deadline:
                    raise TimeoutError(f"node {self.node}: no weights from the weights service within {timeout_s:g} s")
        finally:
            del service_sub
        if got is None:
            return False
        proto.step(self.state, proto.NewWeights(got[1]), time.monotonic())
        return True

    # ---- the loop ---------------------------------------------------------------------------------
    def event_of(self, kind: str | None, payload: bytes | None) -> Any:
        """The protocol event of a queued payload (a Tick when there is none or it is rejected)."""
        if kind == "weights":
            try:
                return proto.NewWeights(decode_weights(payload)[1])
            except ValueError:
                self.counters["weights_rejected"] += 1
        elif kind is not None:
            try:
                return wire.decode(payload, expect=kind)
            except wire.FrameError:
                self.counters["decode_rejected"] += 1
        return TICK

    def run(self, stop: threading.Event, parent_pid: int | None = None) -> int:
        """Serve (the weights held) until ``stop`` is set or ``parent_pid`` is gone. Returns 0."""
        state, pubs = self.state, self.pubs
        gc.freeze()
        token = self.session.liveliness().declare_token(wire.alive_key(self.mesh, "node", self.node))
        parent_check = 0.0
        try:
            while not stop.is_set():
                if parent_pid is not None and time.monotonic() >= parent_check:
                    if os.getppid() != parent_pid:
                        break
                    parent_check = time.monotonic() + PARENT_CHECK_S
                run = state.running
                wait = 0.2 if run is None else max(0.0, min(0.2, run.deadline - time.monotonic()))
                try:
                    kind, payload = self.q.get(timeout=wait)
                except queue.Empty:
                    kind, payload = None, None
                now = time.monotonic()
                frames = proto.step(state, self.event_of(kind, payload), now)
                if kind is not None and proto.tick_due(state, now):  # a busy queue must not postpone deadlines
                    more = proto.step(state, proto.Tick(), now)
                    frames.extend(more)
                for f in frames:
                    pubs["tx" if isinstance(f, wire.TxFrame) else "out"].put(wire.encode(f))
        finally:
            del token
        return 0

    def close(self) -> None:
        self._declared.clear()


def run_node(
    session: Any,
    mesh: str,
    node: int,
    stop: threading.Event,
    rx_timeout_s: float = 5.0,
    weights_timeout_s: float = 30.0,
    parent_pid: int | None = None,
    wrap_tx: Callable[[Any], Any] | None = None,
) -> int:
    """Serve as node ``node`` until ``stop`` is set (or, with ``parent_pid``, until that
    parent is gone: a supervisor killed with -9 leaves no orphan). Returns an exit code: 0, or
    3 when no weights came within ``weights_timeout_s``. ``wrap_tx``: wraps the node's own tx
    publisher (the fault scenarios pass a fault-injecting one from their entry point,
    ``python -m airgnn_mesh.chaos.faulty_node``); None in production."""
    service = NodeService(session, mesh, node, rx_timeout_s, wrap_tx)
    try:
        try:
            if not service.fetch_initial_weights(stop, weights_timeout_s):
                return 0
        except TimeoutError as exc:
            print(exc, flush=True)
            return 3
        return service.run(stop, parent_pid)
    finally:
        service.close()
