"""What the processes of one mesh agree on, read from a run directory (numpy only).

* the graph: the checkpoint's graph;
* the channel: the run's *test* channel (``config.channels_for_mode``);
* the channel seed: the run's seed unless overridden, keying ``round_rng`` (docs/design.md,
  "Reproducible draws").
Where a running mesh is (``<run>/mesh/state.json``) is :mod:`airgnn_mesh.mesh.transport.run_state`.
"""

from __future__ import annotations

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
