"""``python -m node_agent --mesh M --node I --connect tcp/127.0.0.1:PORT``."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    from airgnn_mesh import zenoh_config
    from airgnn_mesh.mesh.entry import process_parser, stop_on_signals

    p = process_parser("node_agent", "one AirGNN node of a Zenoh mesh")
    p.add_argument("--node", required=True, type=int, help="node id 0..N-1")
    p.add_argument("--rx-timeout", type=float, default=5.0, help="seconds to wait for one round's rx")
    p.add_argument("--weights-timeout", type=float, default=30.0, help="seconds to wait for the weights")
    p.add_argument(
        "--inject",
        default=None,
        metavar="SPEC",
        help='fault injection on this node\'s tx (testing), e.g. "drop=0.05,dup=0.05,seed=3"',
    )
    args = p.parse_args(argv)
    inject = None
    if args.inject:
        from airgnn_mesh.chaos.inject import FaultSpec

        try:
            inject = FaultSpec.parse(args.inject)
        except ValueError as exc:
            p.error(str(exc))
    stop = stop_on_signals()
    import zenoh

    from .agent import run_node

    conf = zenoh_config.from_args(args, "client")
    with zenoh.open(conf) as session:
        return run_node(
            session, args.mesh, args.node, stop, args.rx_timeout, args.weights_timeout, args.parent_pid, inject
        )


if __name__ == "__main__":
    sys.exit(main())
