"""Seeded randomness of a training: keyed generators and the model's initialization."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..config import ModelConfig
from ..filters import AirGNN


def make_generator(device: torch.device, *key: int) -> torch.Generator:
    """A torch.Generator seeded from ``key`` (mixed through numpy's SeedSequence).

    The keys in use, with the run seed first: 1 training channel draws, 3 validation draws, 4
    test draws (source localization and own data), 5 dead-node masks (``dead_nodes``).
    """
    seed = int(np.random.SeedSequence([int(k) for k in key]).generate_state(1, dtype=np.uint64)[0] >> 1)
    return torch.Generator(device=device).manual_seed(seed)


def build_model(
    model_cfg: ModelConfig,
    seed: int,
    input_scale: float = 1.0,
    output_scale: float = 1.0,
    device: Any = "cpu",
    tap_gain: float = 1.0,
) -> AirGNN:
    """A freshly initialized AirGNN; init draws from a forked RNG seeded by ``seed`` only.

    ``tap_gain``: the preconditioning constant c (``filters.precondition_gain``); the init draws
    theta, the same numbers whatever c.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(np.random.SeedSequence([int(seed), 7]).generate_state(1)[0]))
        model = AirGNN(model_cfg, input_scale, output_scale, tap_gain)
    return model.to(device)
