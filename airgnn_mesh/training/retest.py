"""The channel a re-evaluation tests a saved run on (``evaluate --test-channel``)."""

from __future__ import annotations

import dataclasses

from ..channel import IDEAL, ChannelConfig
from ..config import ConfigError, RunConfig, channels_for_mode

TEST_CHANNELS = ("mode", "ideal", "nocsi", "csi")


def retest_channel(run_cfg: RunConfig, test_channel: str) -> ChannelConfig:
    """ "mode": the mode's test channel; "ideal"; "nocsi" / "csi": the run's channel without / with CSI."""
    if test_channel not in TEST_CHANNELS:
        raise ConfigError(f"test channel must be one of {TEST_CHANNELS}, got {test_channel!r}")
    if test_channel == "mode":
        return channels_for_mode(run_cfg)[1]
    if test_channel == "ideal":
        return IDEAL
    return dataclasses.replace(run_cfg.channel, csi=test_channel == "csi")
