"""The node agent's Zenoh loop around :func:`airgnn_mesh.mesh.node_protocol.step`.

Declares (``<m>`` = mesh): subscribers ``in/<i>``, ``rx/<i>``, ``weights``; publishers
``tx/<i>``, ``out/<i>`` (congestion control BLOCK, express); queryable ``stats/node/<i>``;
and, once it holds verified weights, the liveliness token ``alive/node/<i>``. Callbacks only
enqueue payloads; one loop decodes, steps the state machine and publishes (ZENOH-NOTES.md:
drain promptly, never block in callbacks). A frame that fails to decode is counted.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import msgpack
import zenoh

from airgnn_mesh import wire
from airgnn_mesh.mesh import node_protocol as proto
from airgnn_mesh.weights import decode_weights, fetch_weights

TICK = proto.Tick()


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
    parent is gone: a supervisor killed with -9 leaves no orphan). Returns an exit code.
    ``wrap_tx``: wraps the node's own tx publisher (the fault scenarios pass a fault-injecting
    one from their entry point, ``python -m airgnn_mesh.chaos.faulty_node``); None in production."""
    state = proto.NodeState(node, rx_timeout_s=rx_timeout_s)
    counters = {"decode_rejected": 0, "weights_rejected": 0}
    q: queue.SimpleQueue = queue.SimpleQueue()
    subs = [
        session.declare_subscriber(wire.key(mesh, kind, node), lambda s, k=kind: q.put((k, s.payload.to_bytes())))
        for kind in ("in", "rx")
    ]
    subs.append(
        session.declare_subscriber(wire.key(mesh, "weights"), lambda s: q.put(("weights", s.payload.to_bytes())))
    )
    pubs = {
        kind: session.declare_publisher(
            wire.key(mesh, kind, node), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        for kind in ("tx", "out")
    }
    zenoh_pubs = dict(pubs)  # keep the declared publishers referenced
    if wrap_tx is not None:
        pubs["tx"] = wrap_tx(pubs["tx"])

    def on_stats(query: Any) -> None:
        c = dict(state.counters)
        stats = {
            "role": "node",
            "id": node,
            "weights_version": state.weights_version,
            "injected": dict(getattr(pubs["tx"], "counts", {})),
            "rejected": c.pop("rejected") + counters["decode_rejected"] + counters["weights_rejected"],
            **c,
            **counters,
        }
        with query:
            query.reply(wire.key(mesh, "stats/node", node), msgpack.packb(stats))

    stats_q = session.declare_queryable(wire.key(mesh, "stats/node", node), on_stats, complete=True)
    deadline = time.monotonic() + weights_timeout_s
    service_up = threading.Event()  # wait for the weights service's token, then query it
    service_sub = session.liveliness().declare_subscriber(
        wire.alive_key(mesh, "weights", "*"),
        lambda s: service_up.set() if s.kind == zenoh.SampleKind.PUT else None,
        history=True,
    )
    got = None
    while got is None and not stop.is_set():
        if service_up.wait(min(0.5, max(0.0, deadline - time.monotonic()))):
            got = fetch_weights(session, mesh, timeout_s=min(2.0, max(0.1, deadline - time.monotonic())))
            if got is None:
                stop.wait(0.05)  # the service is going away or sent a bad blob: back off, don't spin
        if got is None and time.monotonic() > deadline:
            print(f"node {node}: no weights from the weights service within {weights_timeout_s:g} s", flush=True)
            return 3
    del service_sub
    if got is None:
        return 0
    proto.step(state, proto.NewWeights(got[1]), time.monotonic())
    import gc

    gc.freeze()
    token = session.liveliness().declare_token(wire.alive_key(mesh, "node", node))
    parent_check = 0.0  # when to look at the parent next (a syscall: not on every frame)
    try:
        while not stop.is_set():
            if parent_pid is not None and time.monotonic() >= parent_check:
                if os.getppid() != parent_pid:
                    break
                parent_check = time.monotonic() + 0.1
            run = state.running
            wait = 0.2 if run is None else max(0.0, min(0.2, run.deadline - time.monotonic()))
            try:
                kind, payload = q.get(timeout=wait)
            except queue.Empty:
                kind, payload = None, None
            now = time.monotonic()
            event: Any = TICK
            if kind == "weights":
                try:
                    event = proto.NewWeights(decode_weights(payload)[1])
                except ValueError:
                    counters["weights_rejected"] += 1
            elif kind is not None:
                try:
                    event = wire.decode(payload, expect=kind)
                except wire.FrameError:
                    counters["decode_rejected"] += 1
            _, frames = proto.step(state, event, now)
            if kind is not None and proto.tick_due(state, now):  # a busy queue must not postpone deadlines
                _, more = proto.step(state, proto.Tick(), now)
                frames.extend(more)
            for f in frames:
                pubs["tx" if isinstance(f, wire.TxFrame) else "out"].put(wire.encode(f))
    finally:
        del token, subs, stats_q, zenoh_pubs
    return 0
