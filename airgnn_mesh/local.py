"""The per-node half of an AirGNN layer: combine taps, add bias, apply the nonlinearity.

Everything a node computes without communicating (paper Sec. II, "Decentralized
implementation"): given its own shifted values ``z^(0..K)`` of every input feature, node i
forms ``u_f = sum_g sum_k alpha_k^{fg} [z_g^(k)]_i + b_f`` (eq. 6-7 with the bank of filters
of eq. 7) and ``x_f = sigma(u_f)``; after the last layer a per-node readout (shared by all
nodes, no inter-node operation) maps its features to its own output.

The functions accept numpy arrays or torch tensors with any leading dimensions, so the torch
model (``airgnn_mesh.filters``) and the node agent (numpy only) run this one code path.
This module imports only numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

NONLINEARITIES = ("relu", "tanh", "identity")


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def combine_taps(taps: Any, weight: Any, bias: Any) -> Any:
    """Filter-bank output ``u = sum_k sum_g alpha_k^{fg} z_g^(k) + b`` (eq. 6-7).

    Shapes:
        taps: (..., K+1, F_in): a node's (or every node's) shifted values, k = 0..K.
        weight: (K+1, F_in, F_out): ``alpha_k^{fg}``; bias: (F_out,).
        returns: (..., F_out).
    """
    k1, f_in, f_out = weight.shape
    if tuple(taps.shape[-2:]) != (k1, f_in):
        raise ValueError(f"taps have shape {tuple(taps.shape)}, expected (..., {k1}, {f_in})")
    lead = tuple(taps.shape[:-2])
    flat = taps.reshape(lead + (k1 * f_in,))  # (..., (K+1) F_in)
    return flat @ weight.reshape(k1 * f_in, f_out) + bias


def activate(u: Any, nonlinearity: str) -> Any:
    """Pointwise nonlinearity sigma (ReLU or tanh satisfy Assumption 1: sigma(0) = 0, Lipschitz)."""
    if nonlinearity == "identity":
        return u
    if _is_torch(u):  # the tensor's own methods: this module never imports torch
        return u.relu() if nonlinearity == "relu" else u.tanh()
    if nonlinearity == "relu":
        return np.maximum(u, 0.0)
    if nonlinearity == "tanh":
        return np.tanh(u)
    raise ValueError(f"nonlinearity must be one of {NONLINEARITIES}, got {nonlinearity!r}")


def readout(features: Any, weight: Any, bias: Any) -> Any:
    """Per-node readout ``features @ W + b``: (..., F) -> (..., C), W (F, C), b (C,)."""
    return features @ weight + bias


@dataclass
class LayerWeights:
    """One AirGNN layer as numpy arrays: taps (K+1, F_in, F_out), bias (F_out,)."""

    taps: np.ndarray
    bias: np.ndarray
    nonlinearity: str

    @property
    def n_shifts(self) -> int:
        return int(self.taps.shape[0]) - 1

    @property
    def in_features(self) -> int:
        return int(self.taps.shape[1])

    @property
    def out_features(self) -> int:
        return int(self.taps.shape[2])


@dataclass
class ModelWeights:
    """Everything a node needs to run its part of a trained AirGNN (no graph, no torch).

    Attributes:
        layers: the L AirGF layers.
        readout_weight: (F_L, C) or None; readout_bias: (C,) or None.
        output_nonlinearity: applied after the readout ("identity" for class logits, "tanh"
            for bounded controls).
        input_scale: every node multiplies its raw input by this constant (local).
        output_scale: and its output by this one (e.g. acceleration units for flocking).
        version: weights version (monotone); meta: free-form description (task, mode, seed).
    """

    layers: list[LayerWeights]
    readout_weight: np.ndarray | None = None
    readout_bias: np.ndarray | None = None
    output_nonlinearity: str = "identity"
    input_scale: float = 1.0
    output_scale: float = 1.0
    version: int = 1
    meta: dict = field(default_factory=dict)

    @property
    def n_inputs(self) -> int:
        return self.layers[0].in_features

    @property
    def n_outputs(self) -> int:
        if self.readout_weight is not None:
            return int(self.readout_weight.shape[1])
        return self.layers[-1].out_features

    def validate(self) -> None:
        """Raise ValueError naming the first inconsistent shape, dtype or value."""
        if not self.layers:
            raise ValueError("model has no layers")
        prev = None
        for idx, layer in enumerate(self.layers):
            if layer.taps.ndim != 3:
                raise ValueError(f"layer {idx} taps must be 3-D (K+1, F_in, F_out), got shape {layer.taps.shape}")
            if layer.bias.shape != (layer.out_features,):
                raise ValueError(f"layer {idx} bias has shape {layer.bias.shape}, expected ({layer.out_features},)")
            if prev is not None and layer.in_features != prev:
                raise ValueError(f"layer {idx} takes {layer.in_features} features, previous layer gives {prev}")
            if layer.nonlinearity not in NONLINEARITIES:
                raise ValueError(f"layer {idx} nonlinearity {layer.nonlinearity!r} not in {NONLINEARITIES}")
            for name, arr in (("taps", layer.taps), ("bias", layer.bias)):
                if not np.all(np.isfinite(arr)):
                    raise ValueError(f"layer {idx} {name} has non-finite values")
            prev = layer.out_features
        if (self.readout_weight is None) != (self.readout_bias is None):
            raise ValueError("readout weight and bias must both be given or both be absent")
        if self.readout_weight is not None:
            if (
                self.readout_weight.ndim != 2
                or self.readout_weight.shape[0] != prev
                or self.readout_bias.shape != (self.readout_weight.shape[1],)
            ):
                raise ValueError(
                    f"readout shapes {self.readout_weight.shape}/{self.readout_bias.shape} do not fit {prev} features"
                )
            if not (np.all(np.isfinite(self.readout_weight)) and np.all(np.isfinite(self.readout_bias))):
                raise ValueError("readout has non-finite values")
        if self.output_nonlinearity not in NONLINEARITIES:
            raise ValueError(f"output nonlinearity {self.output_nonlinearity!r} not in {NONLINEARITIES}")
        if not (np.isfinite(self.input_scale) and np.isfinite(self.output_scale)):
            raise ValueError("input/output scale must be finite")


def finish_layer(taps: Any, layer: LayerWeights) -> Any:
    """``sigma(combine_taps(taps))`` for one layer: (..., K+1, F_in) -> (..., F_out)."""
    return activate(combine_taps(taps, layer.taps, layer.bias), layer.nonlinearity)


def finish_output(features: Any, model: ModelWeights) -> Any:
    """A node's output from its last-layer features: readout, output nonlinearity, scale."""
    out = features
    if model.readout_weight is not None:
        out = readout(out, model.readout_weight, model.readout_bias)
    out = activate(out, model.output_nonlinearity)
    return out * model.output_scale if model.output_scale != 1.0 else out
