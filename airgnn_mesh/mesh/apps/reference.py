"""The centralized model on the mesh's keyed draws (torch, float64; driver side only).

Re-draws round (layer l, shift k) of inference i with ``channel.round_rng(seed, i, l, k)``
per sample (:func:`airgnn_mesh.filters.keyed_realizations`, exactly what the emulator draws)
and runs the AirGNN (eq. 7) with the mesh's missing senders silenced (``tx_mask``). A round
whose silenced senders differ by receiver (emulator shards that disagreed,
:class:`airgnn_mesh.mesh.core.judge.PerReceiver`) gives each group of receivers its rows of
``channel.apply`` with that group's mask.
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
        from ...filters import keyed_realizations

        if isinstance(silenced, Mapping) and any(isinstance(v, PerReceiver) for v in silenced.values()):
            return self._outputs_per_receiver(inference, x, silenced)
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

    def _mask(self, nodes) -> object:
        """(N,) float64 0/1 torch mask with ``nodes`` silenced (None: nobody)."""
        nodes = sorted(set(nodes))
        if not nodes:
            return None
        m = self._torch.ones(self.graph.n_nodes, dtype=self._torch.float64)
        m[nodes] = 0.0
        return m

    def _outputs_per_receiver(self, inference: int, x: np.ndarray, silenced: Mapping) -> np.ndarray:
        """:meth:`outputs` where some rounds silence different senders for different receivers:
        the model with explicit shift functions (``AirGNN.forward_shifts``), each such round's
        rows assembled from ``channel.apply`` under each receiver group's mask."""
        import functools

        from ...filters import keyed_realizations

        torch, graph = self._torch, self.graph
        reals = keyed_realizations(self.cfg, graph, self.channel, self.seed, inference, x.shape[0])

        def shift_of(real: ch.Realization, spec: object):
            if not isinstance(spec, PerReceiver):
                return functools.partial(ch.apply, realization=real, graph=graph, tx_mask=self._mask(spec))
            groups = [(torch.as_tensor(rows, dtype=torch.long), self._mask(nodes)) for rows, nodes in spec.groups]

            def shift(z):
                out = torch.zeros_like(z)
                for rows, mask in groups:
                    out[:, rows, :] = ch.apply(z, real, graph, mask)[:, rows, :]
                return out

            return shift

        shifts = [
            [shift_of(real, silenced.get((layer, k), ())) for k, real in enumerate(row)]
            for layer, row in enumerate(reals)
        ]
        with torch.no_grad():
            y = self.model.forward_shifts(torch.as_tensor(np.asarray(x, dtype=np.float64)), shifts)
        return y.numpy()
