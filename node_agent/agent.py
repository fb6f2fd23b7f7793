"""The node agent's Zenoh loop around :func:`airgnn_mesh.mesh.core.node_protocol.step`.

One process runs one node or a block of them (a *node host*, ``--node-ids A-B``) on one Zenoh
session; every node keeps its own protocol state, keys, liveliness token and counters (the
protocol core stays per node: :class:`NodeEndpoint`), so a killed host looks to the rest of the
mesh like K radios that died at once.

Declares per node ``i`` (``<m>`` = mesh): subscribers ``in/<i>``, ``rx/<i>``; publishers
``tx/<i>``, ``out/<i>`` (congestion control BLOCK, express); queryable ``stats/node/<i>``;
and, once the host holds verified weights, the liveliness token ``alive/node/<i>``. Per host:
one subscriber on ``weights`` (a blob is verified once and handed to every node's state).

The shape every mesh service has: named callbacks that only enqueue ``(node, kind, payload)``
events (docs/zenoh.md: drain promptly, never block in callbacks), and one
:meth:`NodeHost.run` loop that decodes, dispatches each frame by its key's node to that node's
state, steps it and publishes. A frame that fails to decode is counted by the node it was
addressed to. Fault injection, if any, is passed in by the entry point (``wrap_tx``); this
package never imports it.
"""

from __future__ import annotations

import functools
import gc
import os
import queue
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import msgpack
import zenoh

from airgnn_mesh import wire
from airgnn_mesh.mesh.core import node_protocol as proto
from airgnn_mesh.mesh.transport.weights_client import decode_weights, fetch_weights

TICK = proto.Tick()
PARENT_CHECK_S = 0.1  # how often the parent is looked at (a syscall: not on every frame)
IDLE_WAIT_S = 0.2  # the longest the loop sleeps with nothing to do
ALL_NODES = -1  # the node field of a host-wide event (a weights blob)


class NodeEndpoint:
    """Node ``node`` on ``session``: its protocol state, counters, declarations and publishers.

    Its callbacks put ``(node, kind, payload)`` on the host's queue ``q``. ``direct``: they run
    on Zenoh's network thread (``indirect=False``) instead of a Python thread of their own each:
    a host of K nodes would otherwise run 2 K callback threads, and its frames would pay a
    thread switch each (measured: 54 against 32 us of CPU per frame with 500 subscribers).
    They only enqueue bytes, so they never block that thread."""

    def __init__(
        self,
        session: Any,
        mesh: str,
        node: int,
        q: queue.SimpleQueue,
        rx_timeout_s: float = 5.0,
        wrap_tx: Callable[[Any], Any] | None = None,
        direct: bool = False,
    ) -> None:
        self.session, self.mesh, self.node, self.q = session, mesh, node, q
        self.state = proto.NodeState(node, rx_timeout_s=rx_timeout_s)
        self.counters = {"decode_rejected": 0, "weights_rejected": 0}
        self.token = None

        def handler(kind: str) -> Any:
            cb = functools.partial(self._enqueue, kind)
            return zenoh.handlers.Callback(cb, indirect=False) if direct else cb

        self._declared = [  # referenced until close: a dropped declaration stops delivering
            session.declare_subscriber(wire.key(mesh, "in", node), handler("in")),
            session.declare_subscriber(wire.key(mesh, "rx", node), handler("rx")),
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
    def _enqueue(self, kind: str, sample: Any) -> None:
        self.q.put((self.node, kind, sample.payload.to_bytes()))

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

    # ---- the loop's work ----------------------------------------------------------------------
    def event_of(self, kind: str | None, payload: bytes | None) -> Any:
        """The protocol event of a queued frame for this node (a Tick when it is rejected)."""
        if kind is not None:
            try:
                return wire.decode(payload, expect=kind)
            except wire.FrameError:
                self.counters["decode_rejected"] += 1
        return TICK

    def step(self, event: Any, now: float) -> None:
        """Step the state with ``event`` (and a Tick when a deadline is past) and publish."""
        state = self.state
        frames = proto.step(state, event, now)
        if event is not TICK and proto.tick_due(state, now):  # a busy queue must not postpone deadlines
            frames.extend(proto.step(state, TICK, now))
        pubs = self.pubs
        for f in frames:
            pubs["tx" if isinstance(f, wire.TxFrame) else "out"].put(wire.encode(f))

    def next_deadline(self) -> float | None:
        """When a Tick would next do something for this node (its round's or held input's deadline)."""
        run, hold = self.state.running, self.state.hold_deadline
        times = [t for t in (None if run is None else run.deadline, hold) if t is not None]
        return min(times) if times else None

    def declare_token(self) -> None:
        self.token = self.session.liveliness().declare_token(wire.alive_key(self.mesh, "node", self.node))

    def close(self) -> None:
        self.token = None
        self._declared.clear()


class NodeHost:
    """Nodes ``nodes`` of mesh ``mesh`` on one ``session``: the endpoints, one queue, one loop."""

    def __init__(
        self,
        session: Any,
        mesh: str,
        nodes: Sequence[int],
        rx_timeout_s: float = 5.0,
        wrap_tx: Callable[[Any], Any] | None = None,
    ) -> None:
        if not nodes or len(set(nodes)) != len(nodes):
            raise ValueError(f"a node host needs distinct node ids, got {list(nodes)}")
        self.session, self.mesh = session, mesh
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        direct = len(nodes) > 1  # one node: its two callbacks on their own threads, as always
        self.nodes = {int(i): NodeEndpoint(session, mesh, int(i), self.q, rx_timeout_s, wrap_tx, direct) for i in nodes}
        self._weights_sub = session.declare_subscriber(wire.key(mesh, "weights"), self._on_weights)

    def _on_weights(self, sample: Any) -> None:
        self.q.put((ALL_NODES, "weights", sample.payload.to_bytes()))

    @property
    def label(self) -> str:
        ids = sorted(self.nodes)
        return f"node {ids[0]}" if len(ids) == 1 else f"nodes {ids[0]}-{ids[-1]}"

    # ---- start: the weights first --------------------------------------------------------------
    def fetch_initial_weights(self, stop: threading.Event, timeout_s: float) -> bool:
        """Wait for the weights service's token, fetch and verify its blob, hand it to every node.
        False when ``stop`` was set first; raises TimeoutError after ``timeout_s``."""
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
                    raise TimeoutError(f"{self.label}: no weights from the weights service within {timeout_s:g} s")
        finally:
            del service_sub
        if got is None:
            return False
        now = time.monotonic()
        for ep in self.nodes.values():
            proto.step(ep.state, proto.NewWeights(got[1]), now)
        return True

    # ---- the loop ---------------------------------------------------------------------------------
    def on_weights(self, payload: bytes, now: float) -> None:
        """A published blob: verified once, then every node's state gets it (or counts it rejected)."""
        try:
            event = proto.NewWeights(decode_weights(payload)[1])
        except ValueError:
            for ep in self.nodes.values():
                ep.counters["weights_rejected"] += 1
            return
        for ep in self.nodes.values():
            ep.step(event, now)

    def tick_due(self, now: float) -> float:
        """Step every node whose deadline is past with a Tick; the earliest deadline left (or
        ``now + IDLE_WAIT_S``)."""
        nearest = now + IDLE_WAIT_S
        for ep in self.nodes.values():
            due = ep.next_deadline()
            if due is not None and now > due:
                ep.step(TICK, now)
                due = ep.next_deadline()
            if due is not None:
                nearest = min(nearest, due)
        return nearest

    def run(self, stop: threading.Event, parent_pid: int | None = None) -> int:
        """Serve (the weights held) until ``stop`` is set or ``parent_pid`` is gone. Returns 0."""
        gc.freeze()
        for ep in self.nodes.values():
            ep.declare_token()
        parent_check = 0.0
        next_tick = time.monotonic()
        nodes = self.nodes
        while not stop.is_set():
            now = time.monotonic()
            if parent_pid is not None and now >= parent_check:
                if os.getppid() != parent_pid:
                    break
                parent_check = now + PARENT_CHECK_S
            if now >= next_tick:
                next_tick = self.tick_due(now)
            try:
                node, kind, payload = self.q.get(timeout=max(0.0, min(IDLE_WAIT_S, next_tick - now)))
            except queue.Empty:
                continue
            now = time.monotonic()
            if kind == "weights":
                self.on_weights(payload, now)
                next_tick = now  # an input held for this version may start: look at every node
                continue
            ep = nodes[node]
            ep.step(ep.event_of(kind, payload), now)
            due = ep.next_deadline()
            if due is not None and due < next_tick:
                next_tick = due
        return 0

    def close(self) -> None:
        for ep in self.nodes.values():
            ep.close()
        self._weights_sub = None


def run_nodes(
    session: Any,
    mesh: str,
    nodes: Sequence[int],
    stop: threading.Event,
    rx_timeout_s: float = 5.0,
    weights_timeout_s: float = 30.0,
    parent_pid: int | None = None,
    wrap_tx: Callable[[Any], Any] | None = None,
) -> int:
    """Serve as the nodes ``nodes`` until ``stop`` is set (or, with ``parent_pid``, until that
    parent is gone: a supervisor killed with -9 leaves no orphan). Returns an exit code: 0, or
    3 when no weights came within ``weights_timeout_s``. ``wrap_tx``: wraps each node's own tx
    publisher (the fault scenarios pass a fault-injecting one from their entry point,
    ``python -m airgnn_mesh.chaos.faulty_node``); None in production."""
    host = NodeHost(session, mesh, nodes, rx_timeout_s, wrap_tx)
    try:
        try:
            if not host.fetch_initial_weights(stop, weights_timeout_s):
                return 0
        except TimeoutError as exc:
            print(exc, flush=True)
            return 3
        return host.run(stop, parent_pid)
    finally:
        host.close()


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
    """:func:`run_nodes` for the one node ``node`` (one process per node)."""
    return run_nodes(session, mesh, [node], stop, rx_timeout_s, weights_timeout_s, parent_pid, wrap_tx)
