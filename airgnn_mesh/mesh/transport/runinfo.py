"""What the processes of one mesh agree on, read from a run directory (numpy only).

* the graph: the checkpoint's graph;
* the channel: the run's *test* channel (``config.channels_for_mode``);
* the channel seed: the run's seed unless overridden, keying ``round_rng`` (DESIGN.md
  "Reproducible draws").
A running mesh writes ``<run>/mesh/state.json`` (endpoint, mesh name, seed, pids) so that
``mesh infer`` can find it.
"""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path
from types import SimpleNamespace

from ... import channel as ch
from ...checkpoint import Checkpoint
from ...config import channel_from_dict, channels_for_mode


def run_test_channel(ckpt: Checkpoint) -> ch.ChannelConfig:
    """The test channel of the checkpoint's mode (no torch: only mode and channel are read)."""

    cfg = ckpt.config
    return channels_for_mode(SimpleNamespace(mode=cfg["mode"], channel=channel_from_dict(cfg["channel"])))[1]


def channel_seed(ckpt: Checkpoint) -> int:
    return int(ckpt.config.get("seed", 0))


def state_path(run_dir: str | os.PathLike) -> Path:
    return Path(run_dir) / "mesh" / "state.json"


def write_state(run_dir: str | os.PathLike, state: dict) -> Path:
    p = state_path(run_dir)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(".tmp")
    tmp.write_text(json.dumps(state, indent=1))
    os.replace(tmp, p)
    return p


def read_state(run_dir: str | os.PathLike) -> dict | None:
    p = state_path(run_dir)
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def free_port() -> int:
    """A TCP port on 127.0.0.1 free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
