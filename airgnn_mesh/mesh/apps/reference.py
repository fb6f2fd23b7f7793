"""The centralized model on the mesh's keyed draws (torch, float64; driver side only).

Re-draws round (layer l, shift k) of inference i with ``channel.round_rng(seed, i, l, k)``
per sample (:func:`airgnn_mesh.filters.keyed_realizations`, exactly what the emulator draws)
and runs the AirGNN (eq. 7) with the mesh's missing senders silenced (``tx_mask``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from ... import channel as ch
from ...graph import Graph
from ...local import ModelWeights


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
        (0-based; rounds not in it silence nobody), as the emulator's RoundFrames report them."""
        from ...filters import keyed_realizations

        torch = self._torch
        n = self.graph.n_nodes

        def mask_of(nodes) -> object:
            nodes = sorted(set(nodes))
            if not nodes:
                return None
            m = torch.ones(n, dtype=torch.float64)
            m[nodes] = 0.0
            return m

        if isinstance(silenced, Mapping):
            mask = [
                [mask_of(silenced.get((layer, shift), ())) for shift in range(self.cfg.n_shifts)]
                for layer in range(len(self.cfg.feature_sizes()))
            ]
        else:
            mask = mask_of(silenced)
        reals = keyed_realizations(self.cfg, self.graph, self.channel, self.seed, inference, x.shape[0])
        with torch.no_grad():
            y = self.model(
                torch.as_tensor(np.asarray(x, dtype=np.float64)), self.graph, realizations=reals, tx_mask=mask
            )
        return y.numpy()
