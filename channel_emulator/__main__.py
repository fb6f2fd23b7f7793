"""``python -m channel_emulator --mesh M --run DIR --listen tcp/127.0.0.1:PORT``.

Runs as the Zenoh router of the local mesh by default (every other process connects to it),
so a round's tx and rx each take one hop.
"""

from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor

from airgnn_mesh.checkpoint import load_checkpoint
from airgnn_mesh.config import channel_from_dict
from airgnn_mesh.mesh.core.emulation import PREFETCH_MIN_VALUES, EmulatorCore, RoundDraws, Topology
from airgnn_mesh.mesh.transport import runinfo, zenoh_config
from airgnn_mesh.mesh.transport.entry import process_parser, stop_on_signals
from airgnn_mesh.mesh.transport.linger import LingerOff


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
    args = p.parse_args(argv)
    if args.draw_ahead_min < 0:
        p.error(f"--draw-ahead-min must be >= 0, got {args.draw_ahead_min}")
    stop = stop_on_signals()
    ckpt = load_checkpoint(args.run)
    seed = runinfo.channel_seed(ckpt) if args.seed is None else args.seed
    # the draw-ahead worker is the service's: started here, shut down when the service ends
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="emulator-draws") as draw_pool:
        core = EmulatorCore(
            Topology(1, ckpt.graph, runinfo.run_test_channel(ckpt), seed),
            args.deadline_ms / 1000.0,
            alive=set(),
            report_rounds=True,  # published on `rounds`
            draws=RoundDraws(draw_pool, args.draw_ahead_min),
            parse_channel=channel_from_dict,  # a TopologyFrame's channel section
        )
        core.warm_up()
        import zenoh

        from .service import run_emulator

        conf = zenoh_config.from_args(args, "router")
        # linger off on the router's links: a cut peer's close must not block Zenoh's RX threads
        with zenoh.open(conf) as session, LingerOff():
            return run_emulator(session, args.mesh, core, stop, args.parent_pid)


if __name__ == "__main__":
    sys.exit(main())
