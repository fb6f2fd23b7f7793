"""The AirGNN layers as a library: the public torch API (one page: docs/api.md).

Graph neural networks over the air (paper Sec. II): every neighbour aggregation is one analog
over-the-air shift ``y = S_air x + n`` (eq. 5), and a filter of order K combines the shifted
signals locally at each node (eq. 4-7).

* :class:`AirGSO`: one shift over the air (no parameters).
* :class:`AirGF`: one layer, a bank of AirGFs and a pointwise nonlinearity.
* :class:`AirGNN`: L layers and a per-node readout (:class:`ModelConfig`).
* :class:`Graph` (``from_edge_index`` / ``to_edge_index`` in PyG's convention, ``from_dense``,
  ``normalized``), :class:`ChannelConfig` and :class:`ChannelDraw` (what the air does, and a
  generator to draw it from), :data:`IDEAL` (the identity channel, every layer's default).
* :func:`load_run`: a trained run's config, checkpoint and model; :func:`export_program` /
  :func:`export_onnx`: the model on the ideal channel as a ``torch.export`` program or ONNX.

Inputs are (B, N, F) or one sample (N, F); dtype and device follow ``.to()``.

Example:
    >>> import torch
    >>> from airgnn_mesh.nn import AirGNN, ChannelConfig, ChannelDraw, Graph, ModelConfig
    >>> edge_index = torch.tensor([[0, 1, 1, 2, 2, 3], [1, 0, 2, 1, 3, 2]])  # a path 0-1-2-3
    >>> graph = Graph.from_edge_index(edge_index, num_nodes=4).normalized()
    >>> model = AirGNN(ModelConfig(in_features=2, hidden=(8,), n_shifts=3, readout=3))
    >>> model(torch.randn(4, 2), graph).shape  # the ideal channel
    torch.Size([4, 3])
    >>> air = ChannelDraw(ChannelConfig(fading="rayleigh", beta=1.0, snr_db=20.0), torch.Generator().manual_seed(0))
    >>> model(torch.randn(16, 4, 2), graph, draw=air).shape  # Rayleigh fading, 20 dB
    torch.Size([16, 4, 3])
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .channel import (
    IDEAL,
    ChannelConfig,
    Realization,
    apply,
    draw_realization,
    draw_realization_torch,
    mean_effective_gain,
    round_rng,
)
from .export import IdealAirGNN, export_onnx, export_program
from .filters import (
    AirGF,
    AirGNN,
    AirGSO,
    ChannelDraw,
    ModelConfig,
    ShiftOperatorWarning,
    check_shift_operator,
    ideal_realizations,
    keyed_realizations,
    model_from_weights,
    realization_to_torch,
)
from .graph import Graph

__all__ = [
    "IDEAL",
    "AirGF",
    "AirGNN",
    "AirGSO",
    "ChannelConfig",
    "ChannelDraw",
    "Graph",
    "IdealAirGNN",
    "ModelConfig",
    "Realization",
    "ShiftOperatorWarning",
    "apply",
    "check_shift_operator",
    "draw_realization",
    "draw_realization_torch",
    "export_onnx",
    "export_program",
    "ideal_realizations",
    "keyed_realizations",
    "load_run",
    "mean_effective_gain",
    "model_from_weights",
    "realization_to_torch",
    "round_rng",
]


def load_run(run_dir: Path | str, dtype: str | None = None) -> tuple[Any, Any, AirGNN]:
    """A trained run directory (``airgnn-mesh train --out DIR``) as ``(run_config, checkpoint, model)``.

    The checkpoint (``DIR/model.npz``) is checksum-verified before use and a bad one raises
    ``CheckpointError``. ``checkpoint.graph`` is the run's graph, ``checkpoint.weights`` the
    numpy weights the mesh runs; ``model`` is the :class:`AirGNN` rebuilt from them (plain
    taps, no preconditioning), in ``dtype`` ("float32" | "float64", default: the run's).

    Example (a trained run in ``runs/csi``)::

        run_cfg, ckpt, model = load_run("runs/csi")
        y = model(x, ckpt.graph)                               # ideal channel
        program = export_program(model, ckpt.graph)            # torch.export
    """
    from .runs import load_run as load

    return load(run_dir, dtype)
