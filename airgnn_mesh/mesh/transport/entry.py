"""What every mesh process's entry point shares: common flags and a stop event on SIGINT/SIGTERM.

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


def stop_on_signals() -> threading.Event:
    """An event set by SIGTERM or SIGINT (installed in the main thread)."""
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return stop
