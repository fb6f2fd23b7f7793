"""The emulator's Zenoh loop (docs/mesh.md, "The channel emulator") around :class:`EmulatorCore`.

Declares: subscriber ``tx/*``; subscriber ``in/*`` (the driver's inputs: which node may
transmit in which inference, :mod:`airgnn_mesh.mesh.core.admission`); liveliness subscriber
``alive/node/*`` (history, so nodes that joined earlier count) -- a node's DELETE removes it
from the expected senders at once; subscriber + queryable ``topology`` (a query with a
TopologyFrame payload is a put with an acknowledgement); publishers ``rx/<i>`` and ``rounds``
(a RoundFrame per closed round); queryable ``stats/emulator/0``; liveliness ``alive/emulator/0``.

A shard (:class:`airgnn_mesh.mesh.core.sharding.ShardCore`, ``--shard S --shards E``)
subscribes to ``tx/<i>`` and ``in/<i>`` of the nodes it owns only (one subscriber per node) and to
``shard/<t>`` of every peer t (their bundles), publishes its own bundles on ``shard/<S>``, watches
``alive/emulator/*`` (a peer's DELETE: its bundles are not waited for), and answers as
``stats/emulator/<S>`` with ``alive/emulator/<S>``.

The shape every mesh service has: named callbacks that only enqueue ``(kind, key, item)``
events, and one :meth:`EmulatorService.run` loop that owns the core (decodes, steps it with
the time, publishes). The core arrives configured from the entry point: its round reports on,
its channel parser, and its draw-ahead :class:`RoundDraws` on the service's executor (started
and shut down by the entry point, around the session).
"""

from __future__ import annotations

import gc
import os
import queue
import threading
import time
from typing import Any

import msgpack
import zenoh

from airgnn_mesh import wire
from airgnn_mesh.mesh.core.emulation import EmulatorCore
from airgnn_mesh.mesh.core.sharding import ShardCore

MAX_BURST = 100_000  # events handled before the deadlines are looked at again


class EmulatorService:
    """The emulator of mesh ``mesh`` on ``session``: declarations, event queue, loop."""

    def __init__(self, session: Any, mesh: str, core: EmulatorCore) -> None:
        if not core.report_rounds:
            raise ValueError("the emulator service publishes round reports: make the core with report_rounds=True")
        self.session, self.mesh, self.core = session, mesh, core
        self.sharded = isinstance(core, ShardCore)
        self.ident = core.shard
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.counters = {"decode_rejected": 0, "topology_rejected": 0, "frames_in": 0, "frames_out": 0}
        self.tx_keys: dict[int, str] = {}  # node -> its tx key, as the subscriber reports it
        self.rx_pubs: dict[int, Any] = {}
        self._alive_prefix = wire.alive_key(mesh, "node", "")
        self._peer_prefix = wire.alive_key(mesh, "emulator", "")
        if self.sharded:  # one subscriber per owned node, its callback on the network thread (node_agent.agent)
            on_tx = zenoh.handlers.Callback(self._on_tx, indirect=False)
            tx_subs = [session.declare_subscriber(wire.key(mesh, "tx", i), on_tx) for i in sorted(core.owned)]
            in_subs = [session.declare_subscriber(wire.key(mesh, "in", i), self._on_input) for i in sorted(core.owned)]
        else:
            tx_subs = [session.declare_subscriber(wire.key(mesh, "tx", "*"), self._on_tx)]
            in_subs = [session.declare_subscriber(wire.key(mesh, "in", "*"), self._on_input)]
        self._declared = [  # referenced until close: a dropped declaration stops delivering
            *tx_subs,
            *in_subs,  # the driver's inputs: who may transmit when
            session.declare_subscriber(wire.key(mesh, "topology"), self._on_topology),
            session.liveliness().declare_subscriber(wire.alive_key(mesh, "node", "*"), self._on_alive, history=True),
            session.declare_queryable(wire.key(mesh, "topology"), self._on_topology_query, complete=True),
            session.declare_queryable(wire.key(mesh, "stats/emulator", self.ident), self._on_stats, complete=True),
        ]
        self.rounds_pub = session.declare_publisher(
            wire.key(mesh, "rounds"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.bundle_pub = None
        if self.sharded:
            peers = [t for t in range(core.n_shards) if t != self.ident]  # not our own bundles back
            self._declared += [
                *(session.declare_subscriber(wire.key(mesh, "shard", t), self._on_bundle) for t in peers),
                session.liveliness().declare_subscriber(
                    wire.alive_key(mesh, "emulator", "*"), self._on_peer, history=True
                ),
            ]
            self.bundle_pub = session.declare_publisher(
                wire.key(mesh, "shard", self.ident), congestion_control=zenoh.CongestionControl.BLOCK, express=True
            )

    # ---- callbacks: enqueue only (stats replies from a snapshot of the counters) ------------
    def _on_tx(self, sample: Any) -> None:
        self.q.put(("tx", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_input(self, sample: Any) -> None:
        self.q.put(("in", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_topology(self, sample: Any) -> None:
        self.q.put(("topology", None, sample.payload.to_bytes()))

    def _on_alive(self, sample: Any) -> None:
        self.q.put(("alive", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def _on_bundle(self, sample: Any) -> None:
        self.q.put(("shard", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_peer(self, sample: Any) -> None:
        self.q.put(("peer", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def _on_topology_query(self, query: Any) -> None:
        self.q.put(("topology-query", None, query))

    def _on_stats(self, query: Any) -> None:
        core, c = self.core, dict(self.core.counters)
        stats = {
            "role": "emulator",
            **c,
            **(core.draws.counters if core.draws else {}),
            **core.admission.counters,  # replayed, future, held (docs/faults.md, "Replayed frames")
            "rejected": c["rejected"] + self.counters["decode_rejected"] + self.counters["topology_rejected"],
            "frames_in": self.counters["frames_in"],  # tx (and peer bundles) handled
            "frames_out": self.counters["frames_out"],  # rx (and own bundles) published
            "topology_version": core.topology.version,
            "alive": len(core.alive),
            "open_rounds": len(core.rounds),
            "suspect": sorted(core.suspect),
            "shard": self.ident,
            "shards": core.n_shards if self.sharded else 1,
        }
        if self.sharded:
            stats.update(owned=sorted(core.owned), peers_alive=sorted(core.peers_alive))
            stats["peer_suspect"] = sorted(core.peer_suspect)
        with query:
            query.reply(wire.key(self.mesh, "stats/emulator", self.ident), msgpack.packb(stats))

    # ---- the loop's work ------------------------------------------------------------------------
    def publish(self, frames: list) -> None:
        """A shard's bundles first (its peers wait for them), each rx frame to its node, then the
        round reports (the nodes wait for the rx)."""
        outbox = getattr(self.core, "outbox", None)
        if outbox:
            for b in outbox:
                self.bundle_pub.put(wire.encode(b))
            self.counters["frames_out"] += len(outbox)
            outbox.clear()
        self.counters["frames_out"] += len(frames)
        for f in frames:
            pub = self.rx_pubs.get(f.node)
            if pub is None:
                pub = self.rx_pubs[f.node] = self.session.declare_publisher(
                    wire.key(self.mesh, "rx", f.node), congestion_control=zenoh.CongestionControl.BLOCK, express=True
                )
            pub.put(wire.encode(f))
        reports = self.core.reports
        if reports:
            for r in reports:
                self.rounds_pub.put(wire.encode(r))
            reports.clear()

    def set_topology(self, payload: bytes) -> str | None:
        """Adopt a TopologyFrame; the reason it was rejected, or None."""
        try:
            self.core.set_topology(wire.decode(payload, expect="topology"))
            return None
        except ValueError as exc:
            self.counters["topology_rejected"] += 1
            return str(exc)

    def handle(self, kind: str, key: Any, item: Any, now: float) -> None:
        if kind in ("tx", "shard"):
            self.counters["frames_in"] += 1
        if kind == "tx":
            try:
                frame = wire.decode(item, expect="tx")
                if self.tx_keys.get(frame.node) != key:
                    if frame.node != wire.node_of_key(key):
                        raise wire.FrameError("tx frame node differs from its key")
                    if frame.node < self.core.topology.graph.n_nodes:  # bounded by the graph
                        self.tx_keys[frame.node] = key
            except wire.FrameError:
                self.counters["decode_rejected"] += 1
            else:
                self.publish(self.core.on_tx(frame, now))
        elif kind == "in":  # the driver's input to a node: that node may now transmit in its inference
            try:
                frame = wire.decode(item, expect="in")
                if frame.node != wire.node_of_key(key):
                    return
            except wire.FrameError:
                return  # the node it is for counts it; the emulator only watches inputs
            self.publish(self.core.on_input(frame.inference, frame.node, now))
        elif kind == "alive":
            try:
                node = int(key[len(self._alive_prefix) :])
            except ValueError:
                return
            self.publish(self.core.on_alive(node, item, now))
        elif kind == "shard":
            try:
                frame = wire.decode(item, expect="shard")
                if frame.shard != wire.node_of_key(key):
                    raise wire.FrameError("shard frame's shard differs from its key")
            except wire.FrameError:
                self.counters["decode_rejected"] += 1
            else:
                self.publish(self.core.on_bundle(frame, now))
        elif kind == "peer":
            tail = key[len(self._peer_prefix) :]
            if tail.isdigit():
                self.publish(self.core.on_peer(int(tail), item, now))
        elif kind == "topology":
            self.set_topology(item)
        elif kind == "topology-query":
            query = item
            err = self.set_topology(query.payload.to_bytes()) if query.payload is not None else "no payload"
            with query:
                query.reply(
                    wire.key(self.mesh, "topology"),
                    msgpack.packb({"ok": err is None, "error": err, "version": self.core.topology.version}),
                )

    def run(self, stop: threading.Event, parent_pid: int | None = None) -> int:
        """Serve until ``stop`` is set or the ``parent_pid`` process is gone. Returns 0."""
        gc.freeze()
        token = self.session.liveliness().declare_token(wire.alive_key(self.mesh, "emulator", self.ident))
        try:
            while not stop.is_set():
                if parent_pid is not None and os.getppid() != parent_pid:
                    break
                nd = self.core.next_deadline()
                wait = 0.2 if nd is None else max(0.0, min(0.2, nd - time.monotonic()))
                try:
                    kind, key, item = self.q.get(timeout=wait)
                except queue.Empty:
                    kind = None
                # handle everything already queued before expiring rounds: a busy emulator must not
                # declare senders late whose frames are waiting in its own queue
                for _ in range(MAX_BURST):
                    if kind is None:
                        break
                    self.handle(kind, key, item, time.monotonic())
                    try:
                        kind, key, item = self.q.get_nowait()
                    except queue.Empty:
                        kind = None
                self.publish(self.core.expire(time.monotonic()))
        finally:
            del token
        return 0

    def close(self) -> None:
        if self.core.draws is not None:
            self.core.draws.close()
        self._declared.clear()


def run_emulator(
    session: Any, mesh: str, core: EmulatorCore, stop: threading.Event, parent_pid: int | None = None
) -> int:
    """Serve ``core`` on ``session`` until ``stop`` is set or ``parent_pid`` is gone; the draws
    pending ahead (``core.draws``) are cancelled on return. ``core.report_rounds`` should be on:
    the round reports are published on ``rounds``."""
    service = EmulatorService(session, mesh, core)
    try:
        return service.run(stop, parent_pid)
    finally:
        service.close()
