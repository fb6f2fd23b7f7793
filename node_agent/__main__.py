"""``python -m node_agent --mesh M --node I --connect tcp/127.0.0.1:PORT``, or a node host:
``python -m node_agent --mesh M --node-ids A-B --connect ...`` (nodes A..B in one process on
one Zenoh session, each with its own protocol state, keys, token and counters)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from airgnn_mesh.mesh.transport import zenoh_config
from airgnn_mesh.mesh.transport.entry import node_ids_arg, process_parser, stop_on_signals


def parser() -> argparse.ArgumentParser:
    """The node agent's flags (the fault-injecting entry point adds ``--inject`` to them)."""
    p = process_parser("node_agent", "one AirGNN node (or a block of nodes) of a Zenoh mesh")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--node", type=int, help="node id 0..N-1")
    which.add_argument(
        "--node-ids", type=node_ids_arg, help="a node host: these node ids in one process, e.g. 0-49 or 0,2,7"
    )
    p.add_argument("--rx-timeout", type=float, default=5.0, help="seconds to wait for one round's rx")
    p.add_argument("--weights-timeout", type=float, default=30.0, help="seconds to wait for the weights")
    return p


def node_list(args: argparse.Namespace) -> list[int]:
    """The node ids of ``--node`` or ``--node-ids``."""
    return [int(args.node)] if args.node is not None else list(args.node_ids)


def serve(args: argparse.Namespace, wrap_tx: Callable[[Any], Any] | None = None) -> int:
    """Open the session and run the node(s) until SIGINT/SIGTERM or the parent is gone."""
    import zenoh

    from .agent import run_nodes

    nodes = node_list(args)
    if min(nodes) < 0:
        raise SystemExit(f"node_agent: error: node ids must be >= 0, got {min(nodes)}")
    stop = stop_on_signals()
    conf = zenoh_config.from_args(args, "client")
    with zenoh.open(conf) as session:
        return run_nodes(
            session, args.mesh, nodes, stop, args.rx_timeout, args.weights_timeout, args.parent_pid, wrap_tx
        )


def main(argv: list[str] | None = None) -> int:
    return serve(parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
