"""Sender dropout: training an AirGNN to survive dead nodes (beyond the paper; docs/node-loss.md).

With ``train.sender_dropout = p > 0`` every training minibatch draws its own set of dead
senders: each node independently dead with probability p. A dead node is what the mesh sees
when a node agent is killed: it transmits nothing in any round, so it is silenced in every
shift of every layer with the same ``tx_mask`` the emulator and the centralized reference use
(``channel.apply``: its value is 0 in the superposition of eq. 5 and it does not count in the
rms(x) that sets the noise level), and it produces no output, so its own outputs are left
out of the loss. The masks come from their own generator (``train.make_generator(device,
seed, 5)``), so the channel draws of a seed are the same with or without dropout; with p = 0
nothing is drawn and the training is the one made without the option.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

SENDER_DROPOUT_KEY = 5  # train.make_generator(device, seed, SENDER_DROPOUT_KEY): the masks' generator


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
    """Mean cross-entropy over (sample, node) pairs of the nodes that are alive.

    logits (B, N, C), labels (B,) (every node predicts its sample's label), alive (N,) 0/1 or
    None (every node: exactly ``F.cross_entropy`` over all B N pairs, the training without
    dropout). A minibatch in which every node is dead has loss 0 (nothing to learn from).
    """
    b, n, c = logits.shape
    flat, target = logits.reshape(-1, c), labels.repeat_interleave(n)  # (B N, C), (B N,)
    if alive is None:
        return F.cross_entropy(flat, target)
    per_pair = F.cross_entropy(flat, target, reduction="none").reshape(b, n)  # (B, N)
    return (per_pair * alive[None, :]).sum() / (b * alive.sum().clamp(min=1.0))
