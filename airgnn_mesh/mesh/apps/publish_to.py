"""The trainer side of weight distribution: ``airgnn-mesh train ... --publish-to RUN``.

While a training runs, every new best model (the training's validation criterion) is published
to the running mesh of ``RUN`` (a ``mesh up --run RUN`` directory: its ``mesh/state.json`` gives
endpoint, mesh name and, on a secure mesh, the weights service's identity, which alone may put
weights) as the next weights version. The weights service adopts it, the node agents switch
between inferences, and an inference keeps the version it was pinned to
(:meth:`airgnn_mesh.mesh.transport.driver.ZenohDriver.pin_weights`).

Nothing is sent for a model the mesh cannot run: before the first publication the training's
graph must equal the graph the mesh was started with (``RUN``'s checkpoint) and every layer's
shape the shape of the weights the mesh serves now; a mismatch raises ValueError naming it.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np

from ...checkpoint import load_checkpoint
from ...graph import Graph
from ...local import ModelWeights
from ..transport.run_state import read_state
from ..transport.session import open_client
from ..transport.weights_client import fetch_weights, publish_weights


def weights_shape(w: ModelWeights) -> dict:
    """What a mesh's node agents need to match: per layer the taps' shape (K+1, F_in, F_out),
    the bias' shape and the nonlinearity; the readout's shapes; the output nonlinearity."""
    return {
        "layers": [
            {
                "taps": tuple(np.shape(layer.taps)),
                "bias": tuple(np.shape(layer.bias)),
                "nonlinearity": layer.nonlinearity,
            }
            for layer in w.layers
        ],
        "readout_weight": None if w.readout_weight is None else tuple(np.shape(w.readout_weight)),
        "readout_bias": None if w.readout_bias is None else tuple(np.shape(w.readout_bias)),
        "output_nonlinearity": w.output_nonlinearity,
    }


def shape_mismatch(new: ModelWeights, running: ModelWeights) -> str | None:
    """A one-line description of how ``new`` differs in shape from ``running`` (None: it fits)."""
    a, b = weights_shape(new), weights_shape(running)
    if len(a["layers"]) != len(b["layers"]):
        return f"{len(a['layers'])} layers, the mesh runs {len(b['layers'])}"
    for i, (la, lb) in enumerate(zip(a["layers"], b["layers"])):
        for k in ("taps", "bias", "nonlinearity"):
            if la[k] != lb[k]:
                return f"layer {i} {k} {la[k]}, the mesh runs {lb[k]}"
    for k in ("readout_weight", "readout_bias", "output_nonlinearity"):
        if a[k] != b[k]:
            return f"{k} {a[k]}, the mesh runs {b[k]}"
    return None


def graph_mismatch(new: Graph, running: Graph) -> str | None:
    """How graph ``new`` differs from ``running`` (None: the same nodes, edges and weights)."""
    if new.n_nodes != running.n_nodes:
        return f"a graph of {new.n_nodes} nodes, the mesh runs {running.n_nodes}"
    if new.n_edges != running.n_edges:
        return f"a graph of {new.n_edges} edges, the mesh runs {running.n_edges}"
    if not np.array_equal(new.to_dense(), running.to_dense()):
        return "a graph with other edges or edge weights than the mesh's"
    return None


class MeshPublisher:
    """Publishes weights to the running mesh of run directory ``run`` (use as a context manager).

    ``timeout_s`` bounds every wait (opening the session, fetching the served weights, matching
    the weights subscriber). Raises ValueError at entry when no mesh of ``run`` is running or
    its weights service does not answer."""

    def __init__(self, run: str | Path, timeout_s: float = 10.0, connect: str | None = None) -> None:
        self.run, self.timeout_s = Path(run), float(timeout_s)
        state = read_state(self.run) or {}
        self.endpoint = connect or state.get("endpoint")
        if not self.endpoint:
            raise ValueError(f"--publish-to {run}: no running mesh (start 'airgnn-mesh mesh up --run {run}')")
        self.mesh = state.get("mesh") or "demo"
        self.config_file = state.get("weights_zenoh_config")  # a secure mesh: the weights service speaks
        self.graph = load_checkpoint(self.run).graph  # the graph the mesh was started with
        self.published: list[int] = []
        self._stack = contextlib.ExitStack()
        self.session: Any = None
        self.running: ModelWeights | None = None

    def __enter__(self) -> MeshPublisher:
        try:
            self.session = self._stack.enter_context(open_client(self.endpoint, self.config_file))
            got = fetch_weights(self.session, self.mesh, self.timeout_s)
            if got is None:
                raise ValueError(
                    f"--publish-to {self.run}: no weights service of mesh '{self.mesh}' answered at "
                    f"{self.endpoint} within {self.timeout_s:g} s"
                )
            self.running = got[1]
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._stack.close()

    def check(self, weights: ModelWeights, graph: Graph) -> None:
        """ValueError naming the first difference that keeps the mesh from running ``weights``."""
        why = graph_mismatch(graph, self.graph) or shape_mismatch(weights, self.running)
        if why is not None:
            raise ValueError(f"--publish-to {self.run}: refused, the model has {why}")

    def publish(self, weights: ModelWeights, graph: Graph) -> int:
        """Check, then publish ``weights`` as the served version + 1; returns that version."""
        self.check(weights, graph)
        version = publish_weights(self.session, self.mesh, weights, None, self.timeout_s)
        self.published.append(version)
        return version
