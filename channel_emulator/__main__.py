"""``python -m channel_emulator --mesh M --run DIR --listen tcp/127.0.0.1:PORT``.

Runs as the Zenoh router of the local mesh by default (every other process connects to it),
so a round's tx and rx each take one hop. ``--shard S --shards E`` runs shard S of a sharded
emulator (:class:`airgnn_mesh.mesh.core.sharding.ShardCore`): the router of the nodes shard S
owns, linked to the other shards' routers by ``--connect`` (router to router).
"""

from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor

from airgnn_mesh.checkpoint import load_checkpoint
from airgnn_mesh.config import channel_from_dict
from airgnn_mesh.mesh.core.emulation import PREFETCH_MIN_VALUES, EmulatorCore, RoundDraws, Topology
from airgnn_mesh.mesh.core.partition import partition
from airgnn_mesh.mesh.core.sharding import ShardCore
from airgnn_mesh.mesh.transport import runinfo, zenoh_config
from airgnn_mesh.mesh.transport.entry import process_parser, stop_on_signals
from airgnn_mesh.mesh.transport.linger import LingerOff
from airgnn_mesh.round_channel import blocks_of


def main(argv: list[str] | None = None) -> int:

    p = process_parser("channel_emulator", "AirComp channel emulator of a Zenoh mesh")
    p.add_argument("--run", required=True, help="run directory (graph and test channel of its checkpoint)")
    p.add_argument("--seed", type=int, default=None, help="channel seed (default: the run's seed)")
    p.add_argument("--deadline-ms", type=float, default=1000.0, help="round deadline after its first tx")
    p.add_argument(
        "--draw-ahead-min",
        type=int,
        default=PREFETCH_MIN_VALUES,
        metavar="VALUES",
        help="draw a round's channel ahead, on a worker thread, when it has at least this many "
        f"values B x N x F (default {PREFETCH_MIN_VALUES}; smaller rounds are drawn when they close)",
    )
    p.add_argument("--shards", type=int, default=1, help="emulator shards of the mesh (default 1: one emulator)")
    p.add_argument("--shard", type=int, default=0, help="which shard this process is, 0..shards-1")
    args = p.parse_args(argv)
    if args.draw_ahead_min < 0:
        p.error(f"--draw-ahead-min must be >= 0, got {args.draw_ahead_min}")
    if not 0 <= args.shard < max(1, args.shards):
        p.error(f"--shard must be in 0..{max(1, args.shards) - 1}, got {args.shard}")
    stop = stop_on_signals()
    ckpt = load_checkpoint(args.run)
    seed = runinfo.channel_seed(ckpt) if args.seed is None else args.seed
    # the draw-ahead worker is the service's: started here, shut down when the service ends
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="emulator-draws") as draw_pool:
        blocks = None
        if args.shards > 1:
            try:
                blocks = partition(ckpt.graph, args.shards)
            except ValueError as exc:
                p.error(str(exc))
        kw = dict(
            alive=set(),
            report_rounds=True,  # published on `rounds`
            # a shard draws ahead only the receiver blocks of its own nodes
            draws=RoundDraws(
                draw_pool, args.draw_ahead_min, blocks=None if blocks is None else blocks_of(blocks[args.shard])
            ),
            parse_channel=channel_from_dict,  # a TopologyFrame's channel section
        )
        topo = Topology(1, ckpt.graph, runinfo.run_test_channel(ckpt), seed)
        if blocks is not None:
            core = ShardCore(topo, args.shard, blocks, args.deadline_ms / 1000.0, **kw)
        else:
            core = EmulatorCore(topo, args.deadline_ms / 1000.0, **kw)
        core.warm_up()
        import zenoh

        from .service import run_emulator

        conf = zenoh_config.from_args(args, "router")
        # linger off on the router's links: a cut peer's close must not block Zenoh's RX threads
        with zenoh.open(conf) as session, LingerOff():
            return run_emulator(session, args.mesh, core, stop, args.parent_pid)


if __name__ == "__main__":
    sys.exit(main())
