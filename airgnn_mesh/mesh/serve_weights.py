"""``python -m airgnn_mesh.mesh.serve_weights --mesh M --run DIR --connect ...``: the weights
service process (``airgnn-mesh weights serve``). numpy + zenoh only."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading


def serve(session, mesh: str, run_dir: str, stop: threading.Event, parent_pid: int | None = None,
          ident: str = "0") -> int:
    from ..checkpoint import load_checkpoint
    from ..weights import WeightsService, weights_frame

    service = WeightsService(session, mesh, weights_frame(load_checkpoint(run_dir).weights), ident=ident)
    while not stop.wait(0.2):
        if parent_pid is not None and os.getppid() != parent_pid:
            break
    del service
    return 0


def main(argv: list[str] | None = None) -> int:
    from .. import zenoh_config

    p = argparse.ArgumentParser(prog="serve_weights")
    p.add_argument("--mesh", required=True)
    p.add_argument("--run", required=True)
    p.add_argument("--parent-pid", type=int, default=None, help="exit when this parent process is gone")
    zenoh_config.add_arguments(p)
    args = p.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    import zenoh

    with zenoh.open(zenoh_config.build_config(args.mode or "client", args.listen, args.connect, args.zenoh_config,
                                         shared_memory=args.shared_memory)) as s:
        return serve(s, args.mesh, args.run, stop, args.parent_pid)


if __name__ == "__main__":
    sys.exit(main())
