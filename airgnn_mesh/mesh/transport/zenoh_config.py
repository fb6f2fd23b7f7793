"""The one helper that builds a ``zenoh.Config`` (only entry points call it; docs/zenoh.md).

``--mode/--listen/--connect/--config`` like the zenoh-python examples. Defaults fit the local
mesh: multicast scouting off, explicit ``tcp/127.0.0.1`` endpoints; the channel emulator runs
as the ``router`` every other process (``client``) connects to.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence

ROUTER_TX_QUEUE_DATA = 16  # batches per link for data (Zenoh 1.10's default: 2)


def build_config(
    mode: str = "client",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | None = None,
    lease_ms: int | None = None,
    shared_memory: bool | None = None,
    tx_queue_data: int | None = None,
):
    """A zenoh.Config: the file (json5) if given, then the explicit settings on top.

    ``shared_memory=False`` turns off Zenoh's shared-memory transport (a 16 MiB pool per
    session, counted in each process's resident memory once touched). ``tx_queue_data``: the
    transmit queue of each link for data, in batches (up to 64 KiB each); a put with
    congestion control BLOCK waits while its link's queue is full. A value set in the file
    (other than Zenoh's default) wins over it."""
    import zenoh

    if os.environ.get("RUST_LOG"):  # Zenoh's own log (e.g. RUST_LOG=zenoh=debug), on stdout: the process's log
        _init_zenoh_log(zenoh)
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode must be peer, client or router, got {mode!r}")
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if shared_memory is not None:
        conf.insert_json5("transport/shared_memory/enabled", "true" if shared_memory else "false")
    if lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    queue_key = "transport/link/tx/queue/size/data"
    if tx_queue_data is not None and (
        not config_file or conf.get_json(queue_key) == zenoh.Config().get_json(queue_key)
    ):
        conf.insert_json5(queue_key, str(int(tx_queue_data)))
    return conf


def _init_zenoh_log(zenoh) -> None:
    """Start Zenoh's logger once per process, at the level RUST_LOG names."""
    global _LOG_STARTED
    if not _LOG_STARTED:
        zenoh.init_log_from_env_or("error")
        _LOG_STARTED = True


_LOG_STARTED = False


def lease_ms_arg(text: str) -> int:
    """An argparse type: a Zenoh link lease in ms (an integer >= 100)."""

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 100:
        raise argparse.ArgumentTypeError(f"must be at least 100 ms, got {value}")
    return value


def add_arguments(parser) -> None:
    """``--mode --listen --connect --zenoh-config`` on an argparse parser."""
    parser.add_argument("--mode", default=None, choices=("peer", "client", "router"), help="Zenoh mode")
    parser.add_argument("--listen", action="append", default=[], help="Zenoh listen endpoint (repeatable)")
    parser.add_argument("--connect", action="append", default=[], help="Zenoh connect endpoint (repeatable)")
    parser.add_argument("--zenoh-config", default=None, help="Zenoh json5 config file")
    parser.add_argument(
        "--no-shm",
        dest="shared_memory",
        action="store_const",
        const=False,
        default=None,
        help="turn off Zenoh shared memory (smaller resident memory)",
    )
    parser.add_argument(
        "--lease-ms",
        type=lease_ms_arg,
        default=None,
        help="Zenoh link lease in ms: a hung peer is declared gone after about this long",
    )


def from_args(args, default_mode: str):
    """The config of an entry point whose parser has :func:`add_arguments`.

    A router gets a transmit queue of ``ROUTER_TX_QUEUE_DATA`` batches per link: the channel
    emulator sends every node its rx frame at once, and with Zenoh's default its puts of
    B = 500 frames (128 KB each) spent a quarter of its time waiting (docs/zenoh.md)."""
    mode = args.mode or default_mode
    queue = ROUTER_TX_QUEUE_DATA if mode == "router" else None
    return build_config(
        mode,
        args.listen,
        args.connect,
        args.zenoh_config,
        lease_ms=args.lease_ms,
        shared_memory=args.shared_memory,
        tx_queue_data=queue,
    )
