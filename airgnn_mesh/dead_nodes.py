"""Dead nodes: what a dead node is, in training and in evaluation (beyond the paper; docs/dead-nodes.md).

A dead node is what the mesh sees when a node agent is killed: it transmits nothing in any
round, so it is silenced in every shift of every layer with the same ``tx_mask`` the emulator
and the centralized reference use (``channel.apply``: its value is 0 in the superposition of
eq. 5 and it does not count in the rms(x) that sets the noise level), and it produces no
output, so its outputs are left out of the loss and of the accuracy.

* Training (``train.dead_node_probability = p > 0``): every minibatch draws its own dead
  nodes, each node independently dead with probability p (:func:`draw_alive_mask`), from its
  own generator ``make_generator(device, seed, DEAD_NODE_MASK_KEY)``, so the channel draws of
  a seed are the same with or without them; with p = 0 nothing is drawn.
* Evaluation (``airgnn-mesh evaluate-dead-nodes``): seeded dead sets (:func:`dead_set`), and
  the accuracy of the surviving nodes (:func:`surviving_accuracy`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from .config import ConfigError

DEAD_NODE_MASK_KEY = 5  # make_generator(device, seed, DEAD_NODE_MASK_KEY): the training masks' generator
DEAD_SET_KEY = 11  # numpy key of the evaluation's dead-set permutations: default_rng([seed, 11, r])


# ---- training ---------------------------------------------------------------------------------
def draw_alive_mask(
    generator: torch.Generator, n_nodes: int, dead_probability: float, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """One minibatch's tx mask: (N,) with 0 for a dead node, 1 for a live one.

    Node i is dead when ``u_i < dead_probability``, ``u ~ U[0, 1)^N`` drawn from ``generator``
    (N draws per call, on the generator's device). Passed as ``AirGNN.forward(tx_mask=...)``
    as one mask, it silences the same nodes in every shift of every layer.
    """
    if not 0.0 <= dead_probability < 1.0:
        raise ValueError(f"dead_probability must be in [0, 1), got {dead_probability!r}")
    u = torch.rand(n_nodes, generator=generator, device=generator.device)  # (N,)
    return (u >= dead_probability).to(dtype)  # (N,) 1 = transmits


def surviving_cross_entropy(logits: torch.Tensor, labels: torch.Tensor, alive: Any = None) -> torch.Tensor:
    """Mean cross-entropy over the (sample, node) pairs of the nodes that are alive.

    logits (B, N, C); labels (B,) (every node predicts its sample's label, source
    localization) or (B, N) (a label per node); alive (N,) 0/1 or None (every node: exactly
    ``F.cross_entropy`` over all B N pairs). A minibatch in which every node is dead has loss 0.
    """
    b, n, c = logits.shape
    target = labels.repeat_interleave(n) if labels.dim() == 1 else labels.reshape(-1)  # (B N,)
    flat = logits.reshape(-1, c)  # (B N, C)
    if alive is None:
        return F.cross_entropy(flat, target)
    per_pair = F.cross_entropy(flat, target, reduction="none").reshape(b, n)  # (B, N)
    return (per_pair * alive[None, :]).sum() / (b * alive.sum().clamp(min=1.0))


def surviving_mse(out: torch.Tensor, target: torch.Tensor, alive: Any = None) -> torch.Tensor:
    """Mean squared error over the (sample, node, output) entries of the live nodes.

    out, target (B, N, C); alive (N,) 0/1 or None (every node: exactly ``((out - target)^2).mean()``).
    A minibatch in which every node is dead has loss 0.
    """
    sq = (out - target) ** 2  # (B, N, C)
    if alive is None:
        return sq.mean()
    b, _, c = sq.shape
    return (sq * alive[None, :, None]).sum() / (b * c * alive.sum().clamp(min=1.0))


# ---- evaluation -------------------------------------------------------------------------------
def check_fraction(fraction: float) -> None:
    """A dead fraction is a number in [0, 1); ConfigError naming it otherwise."""
    if isinstance(fraction, bool) or not (isinstance(fraction, (int, float)) and 0.0 <= fraction < 1.0):
        raise ConfigError(f"dead fraction must be in [0, 1), got {fraction!r}")


def dead_count(n_nodes: int, fraction: float) -> int:
    """round(fraction N) dead nodes (halves round up); at least one node must survive."""
    check_fraction(fraction)
    count = int(math.floor(fraction * n_nodes + 0.5))
    if count >= n_nodes:
        raise ConfigError(f"dead fraction {fraction!r} kills all {n_nodes} nodes")
    return count


def dead_set(n_nodes: int, fraction: float, seed: int = 0, index: int = 0) -> list[int]:
    """Dead set ``index`` at ``fraction``: the first round(f N) nodes of permutation ``index``, sorted ids."""
    order = np.random.default_rng([int(seed), DEAD_SET_KEY, int(index)]).permutation(n_nodes)  # (N,)
    return sorted(int(i) for i in order[: dead_count(n_nodes, fraction)])


def alive_mask(n_nodes: int, dead: Sequence[int], device: torch.device, dtype: torch.dtype) -> torch.Tensor | None:
    """tx mask (N,) with 0 at the dead nodes (None when none is dead: the healthy forward)."""
    if not dead:
        return None
    mask = torch.ones(n_nodes, device=device, dtype=dtype)
    mask[list(dead)] = 0.0
    return mask


def surviving(logits: np.ndarray, dead: Sequence[int]) -> np.ndarray:
    """The outputs of the surviving nodes: logits (M, N, C) -> (M, N - len(dead), C)."""
    live = np.ones(logits.shape[1], dtype=bool)
    live[list(dead)] = False
    return logits[:, live]


def surviving_accuracy(logits: np.ndarray, labels: np.ndarray, dead: Sequence[int]) -> float:
    """Per-node accuracy over the surviving nodes: the mean over samples and surviving nodes of
    ``argmax_c logits[m, i, c] == label``; logits (M, N, C), labels (M,) (one per sample) or (M, N)."""
    live = np.ones(logits.shape[1], dtype=bool)
    live[list(dead)] = False
    target = labels[:, None] if labels.ndim == 1 else labels[:, live]
    return float(np.mean(np.argmax(logits[:, live], axis=-1) == target))
