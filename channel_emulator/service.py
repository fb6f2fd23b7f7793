"""The emulator's Zenoh loop (DESIGN.md "The mesh runtime").

Declares: subscriber ``tx/*``; liveliness subscriber ``alive/node/*`` (history, so nodes that
joined earlier count) -- a node's DELETE removes it from the expected senders at once;
subscriber + queryable ``topology`` (a query with a TopologyFrame payload is a put with an
acknowledgement); publishers ``rx/<i>`` and ``rounds`` (a RoundFrame per closed round);
queryable ``stats/emulator/0``; liveliness ``alive/emulator/0``. One loop owns the core; callbacks only enqueue.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from typing import Any

import msgpack
import zenoh

from airgnn_mesh import wire
from airgnn_mesh.mesh.emulation import EmulatorCore, RoundDraws


def run_emulator(
    session: Any,
    mesh: str,
    core: EmulatorCore,
    stop: threading.Event,
    parent_pid: int | None = None,
    draws: RoundDraws | None = None,
) -> int:
    """Serve until ``stop`` is set or the ``parent_pid`` process is gone. ``draws``: large
    rounds' realizations are drawn ahead on its worker thread (closed on return)."""
    q: queue.SimpleQueue = queue.SimpleQueue()
    counters = {"decode_rejected": 0, "topology_rejected": 0}
    alive_prefix = wire.alive_key(mesh, "node", "")
    subs = [
        session.declare_subscriber(
            wire.key(mesh, "tx", "*"), lambda s: q.put(("tx", str(s.key_expr), s.payload.to_bytes()))
        ),
        session.declare_subscriber(
            wire.key(mesh, "topology"), lambda s: q.put(("topology", None, s.payload.to_bytes()))
        ),
        session.liveliness().declare_subscriber(
            wire.alive_key(mesh, "node", "*"),
            lambda s: q.put(("alive", str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
            history=True,
        ),
    ]
    topo_q = session.declare_queryable(
        wire.key(mesh, "topology"), lambda query: q.put(("topology-query", None, query)), complete=True
    )

    def on_stats(query: Any) -> None:
        c = dict(core.counters)
        stats = {
            "role": "emulator",
            **c,
            **(draws.counters if draws else {}),
            "rejected": c["rejected"] + counters["decode_rejected"] + counters["topology_rejected"],
            "topology_version": core.topology.version,
            "alive": len(core.alive),
            "open_rounds": len(core.rounds),
            "suspect": sorted(core.suspect),
        }
        with query:
            query.reply(wire.key(mesh, "stats/emulator", 0), msgpack.packb(stats))

    stats_q = session.declare_queryable(wire.key(mesh, "stats/emulator", 0), on_stats, complete=True)
    pubs: dict[int, Any] = {}
    core.report_rounds = True  # this loop publishes them
    rounds_pub = session.declare_publisher(wire.key(mesh, "rounds"), congestion_control=zenoh.CongestionControl.BLOCK)

    def publish(frames: list) -> None:
        for f in frames:  # the nodes wait for these: before the round reports
            pub = pubs.get(f.node)
            if pub is None:
                pub = pubs[f.node] = session.declare_publisher(
                    wire.key(mesh, "rx", f.node), congestion_control=zenoh.CongestionControl.BLOCK, express=True
                )
            pub.put(wire.encode(f))
        if core.reports:
            for r in core.reports:
                rounds_pub.put(wire.encode(r))
            core.reports.clear()

    def topology(payload: bytes) -> str | None:
        try:
            core.set_topology(wire.decode(payload, expect="topology"))
            return None
        except ValueError as exc:
            counters["topology_rejected"] += 1
            return str(exc)

    tx_keys: dict[int, str] = {}  # node -> its tx key, as the subscriber reports it

    def handle(kind: str, k: Any, item: Any, now: float) -> None:
        if kind == "tx":
            try:
                frame = wire.decode(item, expect="tx")
                if tx_keys.get(frame.node) != k:
                    if frame.node != wire.node_of_key(k):
                        raise wire.FrameError("tx frame node differs from its key")
                    if frame.node < core.topology.graph.n_nodes:  # bounded by the graph
                        tx_keys[frame.node] = k
            except wire.FrameError:
                counters["decode_rejected"] += 1
            else:
                publish(core.on_tx(frame, now))
        elif kind == "alive":
            try:
                node = int(k[len(alive_prefix) :])
            except ValueError:
                return
            publish(core.on_alive(node, item, now))
        elif kind == "topology":
            topology(item)
        elif kind == "topology-query":
            query = item
            err = topology(query.payload.to_bytes()) if query.payload is not None else "no payload"
            with query:
                query.reply(
                    wire.key(mesh, "topology"),
                    msgpack.packb({"ok": err is None, "error": err, "version": core.topology.version}),
                )

    core.draws = draws
    import gc

    gc.freeze()
    token = session.liveliness().declare_token(wire.alive_key(mesh, "emulator", 0))
    try:
        while not stop.is_set():
            if parent_pid is not None and os.getppid() != parent_pid:
                break
            nd = core.next_deadline()
            wait = 0.2 if nd is None else max(0.0, min(0.2, nd - time.monotonic()))
            try:
                kind, k, item = q.get(timeout=wait)
            except queue.Empty:
                kind = None
            # handle everything already queued before expiring rounds: a busy emulator must not
            # declare senders late whose frames are waiting in its own queue
            for _ in range(100_000):
                if kind is None:
                    break
                handle(kind, k, item, time.monotonic())
                try:
                    kind, k, item = q.get_nowait()
                except queue.Empty:
                    kind = None
            now = time.monotonic()
            publish(core.expire(now))
    finally:
        if draws is not None:
            draws.close()
        del token, subs, topo_q, stats_q
    return 0
