"""The centralized model on the mesh's keyed draws (torch, float64; driver side only).

The trainer's AirGNN (eq. 7) with every shift computed by the emulator's own row function,
:func:`airgnn_mesh.round_channel.shift_rows`: round (layer l, shift k) of inference i is drawn
with key (seed, i, l, k) per sample and receiver block, exactly what the emulator draws, and
applied block by block in bounded chunks, with the mesh's missing senders silenced. Memory:
O(N B F (K + 1)) for one layer's taps plus the channel's chunk ceiling, never a realization
of the whole inference (the trainer's path holds L x K realizations of O(|E| B F) each). A
round whose silenced senders differ by receiver (emulator shards that disagreed,
:class:`airgnn_mesh.mesh.core.judge.PerReceiver`) gives each group of receivers its rows under
its own group's silenced senders.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from ... import channel as ch
from ...graph import Graph
from ...local import ModelWeights
from ..core.judge import PerReceiver


def model_config_of(weights: ModelWeights, dtype: str = "float64"):
    """The :class:`filters.ModelConfig` that ``weights`` fit (architecture read off shapes)."""
    from ...filters import ModelConfig

    ks = {layer.n_shifts for layer in weights.layers}
    nl = {layer.nonlinearity for layer in weights.layers}
    if len(ks) != 1 or len(nl) != 1:
        raise ValueError("the centralized reference needs one K and one nonlinearity for all layers")
    return ModelConfig(
        in_features=weights.n_inputs,
        hidden=tuple(layer.out_features for layer in weights.layers),
        n_shifts=ks.pop(),
        nonlinearity=nl.pop(),
        readout=None if weights.readout_weight is None else int(weights.readout_weight.shape[1]),
        output_nonlinearity=weights.output_nonlinearity,
        dtype=dtype,
    )


class CentralizedReference:
    """``outputs(inference, x, silenced)`` -> (B, N, C) numpy float64."""

    def __init__(self, weights: ModelWeights, graph: Graph, channel: ch.ChannelConfig, seed: int) -> None:
        import torch

        from ...filters import model_from_weights

        self.cfg = model_config_of(weights)
        self.model = model_from_weights(self.cfg, weights)
        self.graph, self.channel, self.seed = graph, channel, int(seed)
        self._torch = torch

    def with_channel(self, channel: ch.ChannelConfig, seed: int | None = None) -> CentralizedReference:
        out = object.__new__(CentralizedReference)
        out.__dict__.update(self.__dict__)
        out.channel = channel
        out.seed = self.seed if seed is None else int(seed)
        return out

    def outputs(self, inference: int, x: np.ndarray, silenced: Iterable[int] | Mapping = ()) -> np.ndarray:
        """Outputs (B, N, C) of inference ``inference`` on inputs x (B, N, F0).

        ``silenced``: senders silenced in every round, or a mapping ``(layer, shift) -> senders``
        (0-based; rounds not in it silence nobody), as the emulator's RoundFrames report them;
        a round's senders may be a :class:`PerReceiver` (emulator shards that disagreed)."""
        torch = self._torch
        n, n_layers = self.graph.n_nodes, len(self.cfg.feature_sizes())
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 3 or x.shape[1] != n or x.shape[2] != self.cfg.in_features:
            raise ValueError(f"inputs must have shape (B, {n}, {self.cfg.in_features}), got {x.shape}")

        def silent(layer: int, shift: int) -> list[int] | PerReceiver:
            nodes = silenced.get((layer, shift), ()) if isinstance(silenced, Mapping) else silenced
            return nodes if isinstance(nodes, PerReceiver) else sorted(set(nodes))

        shifts = [
            [self._shift(inference, layer, k, silent(layer, k)) for k in range(self.cfg.n_shifts)]
            for layer in range(n_layers)
        ]
        with torch.no_grad():
            y = self.model.forward_shifts(torch.as_tensor(x), shifts)
        return y.numpy()

    def _shift(self, inference: int, layer: int, shift: int, silent: list[int] | PerReceiver):
        """Shift k of layer l of the inference as a function (B, N, F) -> (B, N, F) (torch, float64)."""
        from ...round_channel import shift_rows

        torch = self._torch
        key = (self.seed, inference, layer, shift)
        groups = silent.groups if isinstance(silent, PerReceiver) else None

        def silenced(frames: np.ndarray, nodes) -> np.ndarray:
            nodes = sorted(nodes)
            if not nodes:
                return frames
            frames = frames.copy()
            frames[:, nodes, :] = 0.0  # a missing sender sends nothing (also nothing to rms(x))
            return frames

        def apply(h):
            frames = h.detach().numpy()
            if groups is None:
                rows = shift_rows(silenced(frames, silent), self.graph, self.channel, key)  # (N, B, F)
            else:  # each receiver group: its rows with its own silenced senders
                rows = np.zeros((self.graph.n_nodes, *frames.shape[::2]))  # nodes of no group: not answering
                for receivers, nodes in groups:
                    ids = sorted(receivers)
                    rows[ids] = shift_rows(silenced(frames, nodes), self.graph, self.channel, key, ids)
            return torch.from_numpy(np.ascontiguousarray(rows.transpose(1, 0, 2)))

        return apply
