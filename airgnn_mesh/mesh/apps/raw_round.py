"""The bench's raw-Zenoh baseline: N clients and one relay (the Zenoh router).

Each round every client puts one frame of ``size`` bytes on ``rawbench/tx/<i>``; when the relay
has all N it answers each on ``rawbench/rx/<i>``; a client waits for its answer, then puts the
next. This is the mesh's round with no protocol, no channel math and no decoding: the
per-message cost of Zenoh + Python on this machine, received the way the mesh's processes
receive (callback -> queue -> main thread). The relay prints the per-round seconds
(JSON) on stdout. Clients run one per process, or K per process on one session
(``--count``), as node hosts run K nodes. ``python -m airgnn_mesh.mesh.apps.raw_round relay|client ...``.

``node``: the *floor* of a mesh round -- a node agent that costs nothing, against the real
``channel_emulator``. It declares the node's liveliness token, waits until all N tokens are
up, then per round puts the mesh's own tx frame for that round (encoded before the run, the
shapes of the model's layers) on ``airgnn/<mesh>/tx/<i>`` and takes its rx frame the way a
node agent does, without decoding it. With ``--report`` it prints the seconds between its
timed rounds (JSON). The round period of N such nodes is what the emulator's work (decode, draw,
channel, encode) alone adds to the raw round: no node implementation can go below it.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import threading
import time

import numpy as np

from ... import wire
from ..transport.waiting import wait_matching
from ..transport.zenoh_config import ROUTER_TX_QUEUE_DATA, build_config

WARM_ROUNDS = 5  # rounds not timed


def relay(endpoint: str, n: int, rounds: int, warmup: int) -> int:
    import zenoh

    q: queue.SimpleQueue = queue.SimpleQueue()
    with zenoh.open(build_config("router", listen=[endpoint], tx_queue_data=ROUTER_TX_QUEUE_DATA)) as s:
        sub = s.declare_subscriber("rawbench/tx/*", lambda smp: q.put(smp.payload.to_bytes()))
        pubs = [
            s.declare_publisher(f"rawbench/rx/{i}", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
            for i in range(n)
        ]
        token = s.liveliness().declare_token("rawbench/alive/relay")
        times = []
        t_prev = None
        for r in range(rounds + warmup):
            for _ in range(n):
                payload = q.get(timeout=60)
            for p in pubs:
                p.put(payload)
            now = time.perf_counter()
            if t_prev is not None and r > warmup:
                times.append(now - t_prev)
            t_prev = now
        print(json.dumps(times), flush=True)
        del sub, token
    return 0


def client(endpoint: str, i: int, n_rounds: int, size: int, count: int = 1) -> int:
    """Receives like a node agent: the callback queues the payload's bytes, the main thread
    takes them (measured 7-17% faster than a client that waits on a ``threading.Event``).
    ``count`` > 1: clients ``i .. i + count - 1`` on one session, as a node host runs its nodes
    (each round: every client's frame out, then every answer in)."""
    import zenoh

    q: queue.SimpleQueue = queue.SimpleQueue()
    ids = range(i, i + count)
    with zenoh.open(build_config("client", connect=[endpoint])) as s:
        subs = [s.declare_subscriber(f"rawbench/rx/{j}", lambda smp: q.put(smp.payload.to_bytes())) for j in ids]
        pubs = [
            s.declare_publisher(f"rawbench/tx/{j}", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
            for j in ids
        ]
        if not all(wait_matching(pub, 60.0) for pub in pubs):  # a put before the relay subscribes is lost
            return 1
        payload = b"\x00" * size
        for _ in range(n_rounds):
            for pub in pubs:
                pub.put(payload)
            try:
                for _ in ids:
                    q.get(timeout=60)
            except queue.Empty:
                return 1
        del subs
    return 0


def node(
    endpoint: str,
    mesh: str,
    i: int,
    n: int,
    n_rounds: int,
    features: list[int],
    shifts: int,
    report: bool,
    decode: bool = False,
) -> int:
    """One floor node (module doc). ``decode``: also decode every rx (``wire.decode``, all its
    checks) and encode the next tx from its values, the least a real node does per round."""

    import zenoh

    lk = len(features) * shifts
    round_ids = [(r // lk, (r % lk) // shifts, r % shifts) for r in range(n_rounds)]
    frames = [
        wire.encode(wire.TxFrame(*rid, i, 1, np.full((1, features[rid[1]]), 0.01)))  # (1, F_in of the layer)
        for rid in round_ids
    ]
    q: queue.SimpleQueue = queue.SimpleQueue()
    alive: set = set()
    all_alive = threading.Event()

    def on_alive(smp) -> None:
        if smp.kind == zenoh.SampleKind.PUT:
            alive.add(str(smp.key_expr))
            if len(alive) >= n:
                all_alive.set()

    with zenoh.open(build_config("client", connect=[endpoint])) as s:
        sub = s.declare_subscriber(wire.key(mesh, "rx", i), lambda smp: q.put(smp.payload.to_bytes()))
        pub = s.declare_publisher(
            wire.key(mesh, "tx", i), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        token = s.liveliness().declare_token(wire.alive_key(mesh, "node", i))
        watch = s.liveliness().declare_subscriber(wire.alive_key(mesh, "node", "*"), on_alive, history=True)
        if not all_alive.wait(60.0) or not wait_matching(pub, 60.0):
            return 1
        # a node the emulator had not yet seen alive when a round closed gets that round's rx
        # in answer to its late frame (EmulatorCore), so all nodes stay in step from round 0
        times = []
        for r, frame in enumerate(frames):
            pub.put(frame)
            try:
                payload = q.get(timeout=60)
                if decode and r + 1 < len(frames):  # the next tx carries what this rx brought, if it fits
                    rx = wire.decode(payload, expect="rx")
                    if rx.values.shape[1] == features[round_ids[r + 1][1]]:
                        frames[r + 1] = wire.encode(wire.TxFrame(*round_ids[r + 1], i, 1, rx.values))
            except (queue.Empty, wire.FrameError):
                return 1
            if r >= WARM_ROUNDS:
                times.append(time.perf_counter())
        if report:
            print(json.dumps([b - a for a, b in zip(times, times[1:])]), flush=True)
        del sub, token, watch
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=("relay", "client", "node"))
    p.add_argument("--endpoint", required=True)
    p.add_argument("--n", type=int, default=1)
    p.add_argument("--id", type=int, default=0)
    p.add_argument("--count", type=int, default=1, help="client: ids --id .. --id + count - 1 on one session")
    p.add_argument("--rounds", type=int, default=50)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--size", type=int, default=300)
    p.add_argument("--mesh", default="floor")
    p.add_argument("--features", default="1,32", help="node: F_in of each layer, comma-separated")
    p.add_argument("--shifts", type=int, default=5, help="node: rounds per layer")
    p.add_argument("--report", action="store_true", help="node: print the round periods")
    p.add_argument("--decode", action="store_true", help="node: decode each rx, encode the next tx from it")
    a = p.parse_args(argv)
    if a.role == "node":
        return node(
            a.endpoint,
            a.mesh,
            a.id,
            a.n,
            a.rounds + WARM_ROUNDS + 1,
            [int(f) for f in a.features.split(",")],
            a.shifts,
            a.report,
            a.decode,
        )
    if a.role == "relay":
        return relay(a.endpoint, a.n, a.rounds, a.warmup)
    return client(a.endpoint, a.id, a.rounds + a.warmup, a.size, a.count)


if __name__ == "__main__":
    sys.exit(main())
