"""The one helper that builds a ``zenoh.Config`` (only entry points call it; ZENOH-NOTES.md).

``--mode/--listen/--connect/--config`` like the zenoh-python examples. Defaults fit the local
mesh: multicast scouting off, explicit ``tcp/127.0.0.1`` endpoints; the channel emulator runs
as the ``router`` every other process (``client``) connects to.
"""

from __future__ import annotations

import json
from typing import Sequence


def build_config(mode: str = "client", listen: Sequence[str] = (), connect: Sequence[str] = (),
                 config_file: str | None = None, lease_ms: int | None = None, shared_memory: bool | None = None):
    """A zenoh.Config: the file (json5) if given, then the explicit settings on top.

    ``shared_memory=False`` turns off Zenoh's shared-memory transport (a 16 MiB pool per
    session, counted in each process's resident memory once touched)."""
    import zenoh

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
    return conf


def add_arguments(parser) -> None:
    """``--mode --listen --connect --zenoh-config`` on an argparse parser."""
    parser.add_argument("--mode", default=None, choices=("peer", "client", "router"), help="Zenoh mode")
    parser.add_argument("--listen", action="append", default=[], help="Zenoh listen endpoint (repeatable)")
    parser.add_argument("--connect", action="append", default=[], help="Zenoh connect endpoint (repeatable)")
    parser.add_argument("--zenoh-config", default=None, help="Zenoh json5 config file")
    parser.add_argument("--no-shm", dest="shared_memory", action="store_const", const=False, default=None,
                        help="turn off Zenoh shared memory (smaller resident memory)")
