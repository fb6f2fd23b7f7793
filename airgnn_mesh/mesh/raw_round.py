"""The bench's raw-Zenoh baseline: N client processes and one relay (the Zenoh router).

Each round every client puts one frame of ``size`` bytes on ``rawbench/tx/<i>``; when the relay
has all N it answers each on ``rawbench/rx/<i>``; a client waits for its answer, then puts the
next. This is the mesh's round with no protocol, no channel math and no decoding: the
per-message cost of Zenoh + Python on this machine, received the way the mesh's processes
receive (callback -> queue -> main thread). The relay prints the per-round seconds
(JSON) on stdout. ``python -m airgnn_mesh.mesh.raw_round relay|client ...``.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time


def relay(endpoint: str, n: int, rounds: int, warmup: int) -> int:
    import zenoh

    from ..zenoh_config import ROUTER_TX_QUEUE_DATA, build_config

    q: queue.SimpleQueue = queue.SimpleQueue()
    with zenoh.open(build_config("router", listen=[endpoint], tx_queue_data=ROUTER_TX_QUEUE_DATA)) as s:
        sub = s.declare_subscriber("rawbench/tx/*", lambda smp: q.put(smp.payload.to_bytes()))
        pubs = [s.declare_publisher(f"rawbench/rx/{i}", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
                for i in range(n)]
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


def client(endpoint: str, i: int, n_rounds: int, size: int) -> int:
    """Receives like a node agent: the callback queues the payload's bytes, the main thread
    takes them (a ``threading.Event`` client, the baseline until Run G, was 7-17% slower)."""
    import zenoh

    from ..zenoh_config import build_config
    from ..zenoh_wait import wait_matching

    q: queue.SimpleQueue = queue.SimpleQueue()
    with zenoh.open(build_config("client", connect=[endpoint])) as s:
        sub = s.declare_subscriber(f"rawbench/rx/{i}", lambda smp: q.put(smp.payload.to_bytes()))
        pub = s.declare_publisher(f"rawbench/tx/{i}", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        if not wait_matching(pub, 60.0):  # a put before the relay subscribes is lost
            return 1
        payload = b"\x00" * size
        for _ in range(n_rounds):
            pub.put(payload)
            try:
                q.get(timeout=60)
            except queue.Empty:
                return 1
        del sub
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=("relay", "client"))
    p.add_argument("--endpoint", required=True)
    p.add_argument("--n", type=int, default=1)
    p.add_argument("--id", type=int, default=0)
    p.add_argument("--rounds", type=int, default=50)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--size", type=int, default=300)
    a = p.parse_args(argv)
    if a.role == "relay":
        return relay(a.endpoint, a.n, a.rounds, a.warmup)
    return client(a.endpoint, a.id, a.rounds + a.warmup, a.size)


if __name__ == "__main__":
    sys.exit(main())
