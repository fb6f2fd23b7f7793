"""A node agent with a fault-injecting tx: ``python -m airgnn_mesh.chaos.faulty_node --inject SPEC ...``.

The flags of ``python -m node_agent`` plus ``--inject SPEC`` (:class:`~airgnn_mesh.chaos.inject.FaultSpec`,
e.g. ``"drop=0.05,dup=0.05,seed=3"``): the node's own tx publications go through a
:class:`~airgnn_mesh.chaos.inject.FaultyPublisher`. The mesh spawns this entry point for the
nodes of ``MeshSpec.inject`` only, so the production node agent never imports this package.
"""

from __future__ import annotations

import sys

from node_agent.__main__ import parser, serve

from .inject import FaultSpec, FaultyPublisher


def main(argv: list[str] | None = None) -> int:
    p = parser()
    p.prog = "airgnn_mesh.chaos.faulty_node"
    p.add_argument(
        "--inject",
        required=True,
        metavar="SPEC",
        help='fault injection on this node\'s tx, e.g. "drop=0.05,dup=0.05,seed=3"',
    )
    args = p.parse_args(argv)
    try:
        spec = FaultSpec.parse(args.inject)
    except ValueError as exc:
        p.error(str(exc))
    return serve(args, wrap_tx=lambda pub: FaultyPublisher(pub, spec))


if __name__ == "__main__":
    sys.exit(main())
