"""What every mesh process's entry point shares: common flags, node-id lists, a stop event on SIGINT/SIGTERM.

Numpy-free and torch-free, so node agents stay light. Each process turns SIGINT/SIGTERM into
a normal exit (its ``with zenoh.open(...)`` block then closes the session: docs/zenoh.md).
"""

from __future__ import annotations

import argparse
import signal
import threading

from . import zenoh_config


def process_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """A parser with ``--mesh``, ``--parent-pid`` and the Zenoh flags of ``zenoh_config``."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--mesh", required=True, help="mesh name (key prefix airgnn/<mesh>/...)")
    p.add_argument("--parent-pid", type=int, default=None, help="exit when this parent process is gone")
    zenoh_config.add_arguments(p)
    return p


def node_ids_arg(text: str) -> tuple:
    """An argparse type: ``0-5``, ``0,2,7``, ``0-3,8-11`` -> node ids (sorted, unique)."""
    ids: set = set()
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
            if a < 0 or b < a:
                raise ValueError
            ids.update(range(a, b + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must look like 0-5 or 0,2,7, got {text!r}") from None
    return tuple(sorted(ids))


def format_node_ids(ids) -> str:
    """``[0, 1, 2, 3]`` -> ``"0-3"``; ids that are not one range: comma-separated (what
    :func:`node_ids_arg` reads back)."""
    ids = sorted(int(i) for i in ids)
    if ids and ids == list(range(ids[0], ids[-1] + 1)):
        return f"{ids[0]}-{ids[-1]}" if len(ids) > 1 else str(ids[0])
    return ",".join(map(str, ids))


def stop_on_signals() -> threading.Event:
    """An event set by SIGTERM or SIGINT (installed in the main thread)."""
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return stop
