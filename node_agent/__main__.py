"""``python -m node_agent --mesh M --node I --connect tcp/127.0.0.1:PORT``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from airgnn_mesh.mesh.transport import zenoh_config
from airgnn_mesh.mesh.transport.entry import process_parser, stop_on_signals


def parser() -> argparse.ArgumentParser:
    """The node agent's flags (the fault-injecting entry point adds ``--inject`` to them)."""
    p = process_parser("node_agent", "one AirGNN node of a Zenoh mesh")
    p.add_argument("--node", required=True, type=int, help="node id 0..N-1")
    p.add_argument("--rx-timeout", type=float, default=5.0, help="seconds to wait for one round's rx")
    p.add_argument("--weights-timeout", type=float, default=30.0, help="seconds to wait for the weights")
    return p


def serve(args: argparse.Namespace, wrap_tx: Callable[[Any], Any] | None = None) -> int:
    """Open the session and run the node until SIGINT/SIGTERM or its parent is gone."""
    import zenoh

    from .agent import run_node

    stop = stop_on_signals()
    conf = zenoh_config.from_args(args, "client")
    with zenoh.open(conf) as session:
        return run_node(
            session, args.mesh, args.node, stop, args.rx_timeout, args.weights_timeout, args.parent_pid, wrap_tx
        )


def main(argv: list[str] | None = None) -> int:
    return serve(parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
