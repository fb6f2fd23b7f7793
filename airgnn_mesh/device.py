"""The torch device a training or evaluation runs on (``train.device``: cpu, cuda, cuda:N)."""

from __future__ import annotations

import torch

from .config import ConfigError


def resolve_device(name: str) -> torch.device:
    """``torch.device(name)``; ConfigError naming the value when it asks for CUDA and none is available."""
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"train.device={name!r} but no CUDA device is available")
    return torch.device(name)
