"""A driver that runs inferences until SIGTERM and reports each one as a JSON line (tests/test_netns.py).

Run as a fresh process inside the router's network namespace (``ip netns exec NS python
tests/netns_driver.py ...``): it opens its own Zenoh session there (never a forked copy of the
test's). Each inference is one call of :func:`airgnn_mesh.mesh.apps.evaluate.run_test_set` (the
judgement of ``mesh infer``: per round, against the centralized model with the senders the
emulator reported missing silenced) on one batch of test samples, so every report is one
inference. Lines on stdout, each one JSON object with ``t`` (``time.monotonic()``, the same
clock as the test's):

* ``{"event": "ready", "alive": [...]}`` once every node, the emulator and the weights
  service are up;
* ``{"event": "alive", "node": i, "up": bool}`` on every liveliness change of a node;
* ``{"event": "inference", "inference": k, "t_submit": ..., "alive_at_submit": [...],
  "rounds_missing": [...], "report": {...}}`` per inference: ``rounds_missing`` is what the
  emulator's round reports (``rounds``) list as missing senders of it (with ``--emulators E``:
  of every shard's reports that came; ``rounds_missing_by_shard`` keeps each shard's),
  ``report`` the ``run_test_set`` report;
* ``{"event": "stopped"}`` after SIGTERM (the inference in flight is finished first), or when
  the parent process is gone.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import threading
import time

import zenoh

from airgnn_mesh import wire
from airgnn_mesh.checkpoint import load_checkpoint
from airgnn_mesh.mesh.apps.evaluate import run_test_set
from airgnn_mesh.mesh.apps.infer import load_test_set
from airgnn_mesh.mesh.deploy.launch import stop_on_signals
from airgnn_mesh.mesh.transport.driver import ZenohDriver
from airgnn_mesh.mesh.transport.round_log import RoundLog
from airgnn_mesh.mesh.transport.runinfo import channel_seed, run_test_channel
from airgnn_mesh.mesh.transport.session import open_client
from airgnn_mesh.tasks.source_localization import per_node_accuracy


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True)
    p.add_argument("--mesh", required=True)
    p.add_argument("--connect", required=True)
    p.add_argument("--zenoh-config", default=None)
    p.add_argument("--lease-ms", type=int, default=None)
    p.add_argument("--batch", type=int, default=2, help="samples per inference")
    p.add_argument("--timeout", type=float, default=15.0, help="seconds any one wait may take")
    p.add_argument("--emulators", type=int, default=1, help="emulator shards of the mesh (all waited for at start)")
    args = p.parse_args(argv)
    parent = os.getppid()
    lines: queue.SimpleQueue = queue.SimpleQueue()

    def emit(obj: dict) -> None:
        lines.put(json.dumps({"t": time.monotonic(), **obj}, default=float))

    def printer() -> None:  # Zenoh callbacks only enqueue; this thread writes
        while True:
            line = lines.get()
            if line is None:
                return
            print(line, flush=True)

    out = threading.Thread(target=printer, daemon=True)
    out.start()
    ckpt = load_checkpoint(args.run)
    x, y = load_test_set(ckpt, None)
    seed = channel_seed(ckpt)
    n = ckpt.graph.n_nodes
    alive_prefix = wire.alive_key(args.mesh, "node", "")  # airgnn/<m>/alive/node/

    def on_alive(sample) -> None:
        ident = str(sample.key_expr)[len(alive_prefix) :]
        if ident.isdigit():
            emit({"event": "alive", "node": int(ident), "up": sample.kind == zenoh.SampleKind.PUT})

    try:
        with stop_on_signals() as stop, open_client(args.connect, args.zenoh_config, args.lease_ms) as session:
            drv = ZenohDriver(session, args.mesh, n, ckpt.weights.n_outputs)
            n_rounds = sum(layer.n_shifts for layer in ckpt.weights.layers)
            drv.wait_ready(n, args.timeout, n_emulators=args.emulators)
            shards = drv.emulator_shards() if args.emulators > 1 else None
            rounds = RoundLog(session, args.mesh, shards)  # the emulator's round reports, by inference
            alive_sub = session.liveliness().declare_subscriber(alive_prefix + "*", on_alive)  # noqa: F841 - kept
            emit({"event": "ready", "alive": sorted(drv.alive_nodes())})
            inference = drv.next_inference()
            k = 0
            while not stop.is_set() and os.getppid() == parent:
                s = (k * args.batch) % (x.shape[0] - args.batch + 1)
                t_submit, alive = time.monotonic(), sorted(drv.alive_nodes())
                report = run_test_set(
                    drv,
                    ckpt,
                    run_test_channel(ckpt),
                    seed,
                    x[s : s + args.batch],
                    y[s : s + args.batch],
                    batch=args.batch,
                    window=1,
                    timeout_s=args.timeout,
                    base=inference,
                    accuracy=per_node_accuracy,
                )
                got = rounds.wait(inference, n_rounds, timeout_s=5.0 if shards is None else 1.0)
                frames = rounds.pop(inference) if got is None else [f for r in got.values() for f in _frames(r)]
                by_shard: dict = {}
                for f in frames:
                    by_shard.setdefault(str(f.shard), set()).update(f.missing)
                emit(
                    {
                        "event": "inference",
                        "inference": inference,
                        "t_submit": t_submit,
                        "alive_at_submit": alive,
                        "rounds_missing": sorted({i for f in frames for i in f.missing}),
                        "rounds_missing_by_shard": {s: sorted(m) for s, m in by_shard.items()},
                        "rounds_reported": len(frames),
                        "report": report,
                    }
                )
                inference += 1
                k += 1
    finally:
        emit({"event": "stopped"})
        lines.put(None)
        out.join(timeout=5)
    return 0


def _frames(report) -> list:
    """The RoundFrames of one round's report (a RoundFrame, or every shard's)."""
    return list(report.frames.values()) if hasattr(report, "frames") else [report]


if __name__ == "__main__":
    sys.exit(main())
