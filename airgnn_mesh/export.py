"""A trained AirGNN on the ideal channel as a plain torch program: ``torch.export`` and ONNX.

The model's shift (``channel.apply``) is a sparse CSR product, which ``torch.export`` cannot
trace, and it takes the graph as a Python object. :class:`IdealAirGNN` keeps one graph in the
module (as buffers) and shifts by a gather and an ``index_add`` over the edge list (O(|E| B F),
``method="index_add"``) or by a dense product with S (O(N^2 B F), ``method="dense"``):

    [S x]_i = sum_{e = (j -> i)} w_e x_j        (eq. 4-5 with g = 1, no noise)

Everything else is :meth:`AirGNN.forward_shifts`, the trained model's own computation (taps,
bias, nonlinearity, readout, input and output scales). The outputs equal the model's on the
ideal channel up to the summation order of floating point (a few ulps; tests check 1e-12 in
float64). The exported program runs one graph: a new topology is a new export.

ONNX (:func:`export_onnx`) goes through ``torch.onnx.export(..., dynamo=True)``, which needs
the ``onnx`` and ``onnxscript`` packages (``pip install 'airgnn-mesh[onnx]'``).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from .filters import AirGNN, check_shift_operator
from .graph import Graph

SHIFT_METHODS = ("index_add", "dense")


class IdealAirGNN(nn.Module):
    """An :class:`AirGNN` with its graph built in, on the ideal channel: ``forward(x)`` only.

    Args:
        model: the trained model (its parameters are shared, not copied).
        graph: the shift operator S the program runs on (``||S||_2 <= 1``, see
            :meth:`Graph.normalized`).
        method: "index_add" (gather/scatter over the E edges) or "dense" (an N x N product).
    Shapes:
        input (B, N, F0) -> output (B, N, C).

    Example:
        >>> g = Graph.from_edge_index([[0, 1, 1, 2], [1, 0, 2, 1]], num_nodes=3).normalized()
        >>> model = AirGNN(ModelConfig(in_features=2, hidden=(4,), n_shifts=2, readout=3))
        >>> x = torch.randn(5, 3, 2)
        >>> torch.allclose(IdealAirGNN(model, g)(x), model(x, g), atol=1e-6)
        True
    """

    def __init__(self, model: AirGNN, graph: Graph, method: str = "index_add") -> None:
        super().__init__()
        if method not in SHIFT_METHODS:
            raise ValueError(f"method must be one of {SHIFT_METHODS}, got {method!r}")
        check_shift_operator(graph)
        self.model = model
        self.method = method
        self.n_nodes = graph.n_nodes
        dtype, device = model.dtype, model.layers[0].taps.device
        if method == "dense":
            self.register_buffer("shift_matrix", torch.as_tensor(graph.to_dense(), dtype=dtype, device=device))
        else:
            self.register_buffer("senders", torch.as_tensor(graph.senders.copy(), device=device))
            self.register_buffer("receivers", torch.as_tensor(graph.receivers.copy(), device=device))
            self.register_buffer("edge_weights", torch.as_tensor(graph.weights.copy(), dtype=dtype, device=device))

    def shift(self, x: torch.Tensor) -> torch.Tensor:
        """``S x`` on the built-in graph: (B, N, F) -> (B, N, F)."""
        if self.method == "dense":
            return torch.matmul(self.shift_matrix, x)
        sent = x.index_select(1, self.senders) * self.edge_weights[None, :, None]  # (B, E, F)
        return torch.zeros_like(x).index_add(1, self.receivers, sent)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shifts = [[self.shift] * layer.n_shifts for layer in self.model.layers]
        return self.model.forward_shifts(x, shifts)


def example_input(model: AirGNN, graph: Graph, batch: int = 2) -> torch.Tensor:
    """Zeros of shape (batch, N, F0) in the model's dtype and device (a tracing input)."""
    device = model.layers[0].taps.device
    return torch.zeros((batch, graph.n_nodes, model.cfg.in_features), dtype=model.dtype, device=device)


def export_program(
    model: AirGNN, graph: Graph, method: str = "index_add", dynamic_batch: bool = True
) -> torch.export.ExportedProgram:
    """``torch.export`` of the model on ``graph`` over the ideal channel (:class:`IdealAirGNN`).

    Args:
        model: a trained :class:`AirGNN` (e.g. from :func:`airgnn_mesh.nn.load_run`).
        graph: the graph it runs on (a run's checkpoint holds it: ``load_run(d)[1].graph``).
        method: the shift, "index_add" or "dense".
        dynamic_batch: export the batch size B as a symbolic dimension (any B >= 1 at run time).
    Returns:
        the ``torch.export.ExportedProgram``; ``.module()(x)`` runs it, ``torch.export.save``
        writes it to a ``.pt2`` file.

    Example:
        >>> g = Graph.from_edge_index([[0, 1, 1, 2], [1, 0, 2, 1]], num_nodes=3).normalized()
        >>> model = AirGNN(ModelConfig(in_features=2, hidden=(4,), n_shifts=2, readout=3))
        >>> export_program(model, g).module()(torch.randn(7, 3, 2)).shape
        torch.Size([7, 3, 3])
    """
    module = IdealAirGNN(model, graph, method).eval()
    dynamic = {"x": {0: torch.export.Dim("batch", min=1)}} if dynamic_batch else None
    return torch.export.export(module, (example_input(model, graph),), dynamic_shapes=dynamic)


def export_onnx(model: AirGNN, graph: Graph, path: Path | str, method: str = "index_add") -> Path:
    """Write the model on ``graph`` over the ideal channel as an ONNX file (dynamic batch size).

    Needs ``onnx`` and ``onnxscript`` (the ``onnx`` extra); without them an ImportError says so.
    Input ``x`` (B, N, F0), output ``y`` (B, N, C), in the model's dtype.
    """
    import importlib.util

    missing = [name for name in ("onnx", "onnxscript") if importlib.util.find_spec(name) is None]
    if missing:
        raise ImportError(f"ONNX export needs {' and '.join(missing)}: pip install 'airgnn-mesh[onnx]'")
    path = Path(path)
    module = IdealAirGNN(model, graph, method).eval()
    torch.onnx.export(
        module,
        (example_input(model, graph),),
        str(path),
        input_names=["x"],
        output_names=["y"],
        dynamic_shapes={"x": {0: torch.export.Dim("batch", min=1)}},
        dynamo=True,
    )
    return path
