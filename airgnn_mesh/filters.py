"""AirGSO / AirGF / AirGNN layers in torch (paper Sec. II eq. 4-7; Sec. IV-B eq. 22-24).

An :class:`AirGF` with K shifts computes, for each input feature g, the shifted sequence
``z_g^(0) = x_g, z_g^(k) = S_air^(k) z_g^(k-1) + n^(k)`` (eq. 4, each shift one call of
:func:`airgnn_mesh.channel.apply` with a fresh realization), once, shared by all F_out
outputs, and combines the taps locally (``airgnn_mesh.local``): ``u_f = sum_g sum_k
alpha_k^{fg} z_g^(k) + b_f``, ``x_f = sigma(u_f)`` (eq. 6-7). With truncated inversion the
same code is the noisy stochastic GNN over RES(G, rho) (eq. 22-24), since the realization's
gains are then 0/1.

Bias (``model.bias``). Eq. 7 has no bias: ``x_f = sigma(sum_g H_fg x_g)``. By default every
filter bank and the readout carry one (``b_f``), a departure from the paper; with
``model.bias = false`` the layers and the readout have no bias parameter (a constant zero
buffer stands in its place, so the exported weights carry zero biases and node agents run
them unchanged).

Preconditioning by channel statistics (``tap_gain``; an optimization device, not a model
change). Over a channel whose links have mean effective gain ``c = E[g]``
(:func:`airgnn_mesh.channel.mean_effective_gain`: ``beta sqrt(pi/2)`` for Rayleigh without CSI,
``rho`` with truncated inversion, ``mu`` for Gaussian fading), the k-th shift ``z^(k)`` is on
average ``c^k`` times ``S^k x``: about 99x at k = 5 for beta = 2 and 0.007x with CSI at
beta = 0.5, gamma = 0.5. Adam's steps have about the same size for every parameter, so the
taps that must be ``c^-k`` times smaller are badly conditioned. A layer built with
``tap_gain = c`` therefore trains ``theta_k`` and uses ``alpha_k = theta_k / c^k``: the set of
functions it can represent is the same (any alpha is some theta), only the optimization
changes. Without noise, Rayleigh(beta) is exactly beta x Rayleigh(1), so with this
parametrization the beta = 0.5, 1 and 2 trainings of a seed are the same computation up to
powers of 2 (bitwise equal forward passes). Exported weights hold the plain taps ``alpha``:
node agents, the emulator and checkpoints never see ``theta``.

The layers work on an edge list (gather/scatter), O(|E| F B) per shift, on any device, in
float32 by default or float64. A shift uses either a realization drawn here from a
``torch.Generator`` (training; one draw per minibatch or per sample) or an explicit
realization given by the caller (the mesh's keyed draws), so both paths can be compared.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from . import channel as ch
from . import local
from .graph import Graph


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of an AirGNN."""

    in_features: int = 1  # F0: values per node per sample (1 for source localization)
    hidden: tuple[int, ...] = (32, 32)  # F per layer (L = len(hidden)); paper: two layers of 32
    n_shifts: int = 5  # K: shifts per filter (taps k = 0..K); paper: order 5
    nonlinearity: str = "relu"  # paper: ReLU (source localization), tanh (flocking)
    readout: int | None = 10  # C: per-node readout outputs (classes); None = last layer is output
    output_nonlinearity: str = "identity"  # after the readout
    dtype: str = "float32"  # "float32" | "float64"
    bias: bool = True  # a bias per filter bank and readout output; false = eq. 7's bias-free layers

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if self.in_features < 1 or not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"model sizes must be >= 1, got in_features={self.in_features}, hidden={self.hidden}")
        if self.n_shifts < 0:
            raise ValueError(f"model.n_shifts must be >= 0, got {self.n_shifts}")
        if self.nonlinearity not in local.NONLINEARITIES:
            raise ValueError(f"model.nonlinearity must be one of {local.NONLINEARITIES}, got {self.nonlinearity!r}")
        if self.output_nonlinearity not in local.NONLINEARITIES:
            raise ValueError(
                f"model.output_nonlinearity must be one of {local.NONLINEARITIES}, got {self.output_nonlinearity!r}"
            )
        if self.readout is not None and self.readout < 1:
            raise ValueError(f"model.readout must be >= 1 or None, got {self.readout}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"model.dtype must be 'float32' or 'float64', got {self.dtype!r}")

    @property
    def torch_dtype(self) -> torch.dtype:
        return torch.float64 if self.dtype == "float64" else torch.float32

    def feature_sizes(self) -> list[int]:
        """F_in of each layer: the frame size a node transmits in that layer's rounds."""
        return [self.in_features, *self.hidden[:-1]]


def realization_to_torch(real: ch.Realization, device: Any, dtype: torch.dtype) -> ch.Realization:
    """A numpy realization (e.g. the mesh's keyed draw) as torch tensors."""
    conv = lambda a: None if a is None else torch.as_tensor(np.asarray(a), device=device, dtype=dtype)  # noqa: E731
    return ch.Realization(conv(real.edge_gain), conv(real.noise), conv(real.noise_scale), real.noise_reference)


def precondition_gain(train_channel: ch.ChannelConfig, precondition: bool = True, graph: Graph | None = None) -> float:
    """The ``tap_gain`` of a training: the training channel's mean effective gain E[g]
    (:func:`airgnn_mesh.channel.mean_effective_gain`) with ``train.precondition``, else 1."""
    return ch.mean_effective_gain(train_channel, graph) if precondition else 1.0


def tap_divisors(tap_gain: float, n_shifts: int) -> np.ndarray:
    """``[1, c, c^2, ..., c^K]`` (float64) by repeated multiplication, so that doubling c
    multiplies entry k by exactly 2^k (the bitwise beta-invariance of the module doc)."""
    if not (tap_gain > 0 and np.isfinite(tap_gain)):
        raise ValueError(f"tap_gain must be a finite number > 0, got {tap_gain!r}")
    out = np.ones(n_shifts + 1)
    for k in range(1, n_shifts + 1):
        out[k] = out[k - 1] * float(tap_gain)
    return out


class AirGF(nn.Module):
    """A bank of AirGFs with a pointwise nonlinearity: one AirGNN layer (eq. 7).

    Args:
        in_features: F_in. out_features: F_out. n_shifts: K. nonlinearity: "relu" | "tanh" | "identity".
        tap_gain: c > 0, the training channel's mean effective gain; the trained parameter
            ``taps`` is theta and the filter uses ``alpha_k = theta_k / c^k`` (module doc).
        bias: False for eq. 7's bias-free bank (``bias`` is then a zero buffer, no parameter).
    Shapes:
        input (B, N, F_in) -> output (B, N, F_out); taps (K+1, F_in, F_out); bias (F_out,).
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        n_shifts: int,
        nonlinearity: str = "relu",
        dtype: torch.dtype = torch.float32,
        tap_gain: float = 1.0,
        bias: bool = True,
    ) -> None:
        super().__init__()
        self.nonlinearity = nonlinearity
        bound = 1.0 / np.sqrt(in_features * (n_shifts + 1))
        self.taps = nn.Parameter(
            torch.empty(n_shifts + 1, in_features, out_features, dtype=dtype).uniform_(-bound, bound)
        )
        _bias(self, "bias", out_features, dtype, bias)
        self.tap_gain = float(tap_gain)
        self.register_buffer(
            "tap_divisor",
            torch.as_tensor(tap_divisors(self.tap_gain, n_shifts), dtype=dtype)[:, None, None],
            persistent=False,
        )  # (K+1, 1, 1): c^k

    @property
    def effective_taps(self) -> torch.Tensor:
        """alpha = theta / c^k, shape (K+1, F_in, F_out): the filter taps the layer computes with."""
        return self.taps if self.tap_gain == 1.0 else self.taps / self.tap_divisor

    def set_effective_taps(self, alpha: Any) -> None:
        """Set theta so that :attr:`effective_taps` equals ``alpha`` (K+1, F_in, F_out)."""
        theta = np.array(alpha, dtype=np.float64)  # a copy: blob arrays are read-only buffers
        if self.tap_gain != 1.0:
            theta = theta * tap_divisors(self.tap_gain, self.n_shifts)[:, None, None]
        with torch.no_grad():
            self.taps.copy_(torch.from_numpy(theta))

    @property
    def n_shifts(self) -> int:
        return self.taps.shape[0] - 1

    def __repr__(self) -> str:
        gain = "" if self.tap_gain == 1.0 else f", tap_gain={self.tap_gain:.4g}"
        return f"AirGF({self.taps.shape[1]}, {self.taps.shape[2]}, K={self.n_shifts}, {self.nonlinearity}{gain})"

    def shifted(
        self, x: torch.Tensor, graph: Graph, realizations: Sequence[ch.Realization], tx_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Taps ``[z^(0), ..., z^(K)]`` stacked: (B, N, F_in) -> (B, N, K+1, F_in) (eq. 4).

        ``tx_mask``: (N,) 0/1 for every shift, or a list of K such masks (or None), one per shift.
        """
        if len(realizations) != self.n_shifts:
            raise ValueError(f"{self!r} needs {self.n_shifts} realizations, got {len(realizations)}")
        masks = list(tx_mask) if isinstance(tx_mask, (list, tuple)) else [tx_mask] * self.n_shifts
        if len(masks) != self.n_shifts:
            raise ValueError(f"{self!r} needs {self.n_shifts} per-shift masks, got {len(masks)}")
        z = [x]
        for real, mask in zip(realizations, masks):
            z.append(ch.apply(z[-1], real, graph, mask))  # (B, N, F_in)
        return torch.stack(z, dim=-2)  # (B, N, K+1, F_in)

    def forward(
        self, x: torch.Tensor, graph: Graph, realizations: Sequence[ch.Realization], tx_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        alpha = local.LayerWeights(self.effective_taps, self.bias, self.nonlinearity)
        return local.finish_layer(self.shifted(x, graph, realizations, tx_mask), alpha)  # (B, N, F_out)


@dataclass
class ChannelDraw:
    """How :class:`AirGNN` draws realizations when none are given.

    ``per_sample``: one draw per sample (evaluation) instead of one per minibatch (the
    paper's training: AirGSO batch size 1, Alg. 4).
    """

    channel: ch.ChannelConfig
    generator: torch.Generator
    per_sample: bool = False


class AirGNN(nn.Module):
    """L AirGF layers and a per-node readout shared by all nodes (eq. 7; decentralized).

    No layer gathers the graph at one node: every operation is a shift over the edges
    (``channel.apply``) or local to a node (``airgnn_mesh.local``).

    Shapes: input (B, N, F0) raw node values -> output (B, N, C) (C = readout or F_L).
    ``tap_gain``: every layer's preconditioning constant c (see :class:`AirGF`; 1 = none).
    """

    def __init__(
        self, cfg: ModelConfig, input_scale: float = 1.0, output_scale: float = 1.0, tap_gain: float = 1.0
    ) -> None:
        super().__init__()
        self.cfg = cfg
        dt = cfg.torch_dtype
        sizes = [cfg.in_features, *cfg.hidden]
        self.layers = nn.ModuleList(
            AirGF(sizes[i], sizes[i + 1], cfg.n_shifts, cfg.nonlinearity, dt, tap_gain, cfg.bias)
            for i in range(len(cfg.hidden))
        )
        if cfg.readout is not None:
            bound = 1.0 / np.sqrt(sizes[-1])
            self.readout_weight = nn.Parameter(torch.empty(sizes[-1], cfg.readout, dtype=dt).uniform_(-bound, bound))
            _bias(self, "readout_bias", cfg.readout, dt, cfg.bias)
        else:
            self.readout_weight = None
            self.readout_bias = None
        self.input_scale = float(input_scale)
        self.output_scale = float(output_scale)

    @property
    def dtype(self) -> torch.dtype:
        return self.cfg.torch_dtype

    def draw_realizations(self, draw: ChannelDraw, graph: Graph, batch: int, device: Any) -> list[list[ch.Realization]]:
        """Fresh realizations for every (layer, shift): a list of L lists of K."""
        out = []
        for f_in in self.cfg.feature_sizes():
            out.append(
                [
                    ch.draw_realization_torch(
                        draw.generator,
                        graph,
                        draw.channel,
                        batch,
                        f_in,
                        draw.per_sample,
                        device=device,
                        dtype=self.dtype,
                    )
                    for _ in range(self.cfg.n_shifts)
                ]
            )
        return out

    def forward(
        self,
        x: torch.Tensor,
        graph: Graph,
        draw: ChannelDraw | None = None,
        realizations: Sequence[Sequence[ch.Realization]] | None = None,
        tx_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Run the AirGNN over a drawn channel (``draw``) or explicit ``realizations[l][k]``.

        With neither, the channel is ideal (``S x``, no noise).
        """
        if x.dim() != 3 or x.shape[1] != graph.n_nodes or x.shape[2] != self.cfg.in_features:
            raise ValueError(
                f"input must have shape (B, {graph.n_nodes}, {self.cfg.in_features}), got {tuple(x.shape)}"
            )
        if realizations is None:
            if draw is None or draw.channel.is_ideal:
                realizations = ideal_realizations(self.cfg, graph, x.shape[0], x.device, self.dtype)
            else:
                realizations = self.draw_realizations(draw, graph, x.shape[0], x.device)
        if len(realizations) != len(self.layers):
            raise ValueError(f"need realizations for {len(self.layers)} layers, got {len(realizations)}")
        h = x.to(self.dtype) * self.input_scale
        masks = list(tx_mask) if isinstance(tx_mask, (list, tuple)) else [tx_mask] * len(self.layers)
        if len(masks) != len(self.layers):
            raise ValueError(f"need tx masks for {len(self.layers)} layers, got {len(masks)}")
        for layer, reals, mask in zip(self.layers, realizations, masks):
            h = layer(h, graph, reals, mask)  # (B, N, F_l)
        return local.finish_output(h, self)  # (B, N, C)

    # ---- export to the numpy form the nodes run -----------------------------------------
    def export_weights(self, version: int = 1, meta: dict | None = None) -> local.ModelWeights:
        arr = lambda t: t.detach().cpu().numpy().astype(np.float64)  # noqa: E731
        layers = [
            local.LayerWeights(arr(layer.effective_taps), arr(layer.bias), layer.nonlinearity) for layer in self.layers
        ]
        return local.ModelWeights(
            layers=layers,
            readout_weight=None if self.readout_weight is None else arr(self.readout_weight),
            readout_bias=None if self.readout_bias is None else arr(self.readout_bias),
            output_nonlinearity=self.cfg.output_nonlinearity,
            input_scale=self.input_scale,
            output_scale=self.output_scale,
            version=version,
            meta=dict(meta or {}),
        )

    @property
    def output_nonlinearity(self) -> str:  # read by local.finish_output
        return self.cfg.output_nonlinearity


def _bias(module: nn.Module, name: str, size: int, dtype: torch.dtype, trained: bool) -> None:
    """``module.<name>``: a trained zero-initialized bias (F,), or a constant zero buffer (no parameter)."""
    zeros = torch.zeros(size, dtype=dtype)
    if trained:
        setattr(module, name, nn.Parameter(zeros))
    else:
        module.register_buffer(name, zeros, persistent=False)


def ideal_realizations(
    cfg: ModelConfig, graph: Graph, batch: int, device: Any, dtype: torch.dtype
) -> list[list[ch.Realization]]:
    """The identity channel for every (layer, shift): gain 1 on every edge, no noise."""
    ones = torch.ones((1, graph.n_edges, 1), device=device, dtype=dtype)
    real = ch.Realization(ones, None, None)
    return [[real] * cfg.n_shifts for _ in cfg.hidden]


def keyed_realizations(
    cfg: ModelConfig,
    graph: Graph,
    channel: ch.ChannelConfig,
    seed: int,
    inference: int,
    batch: int,
    device: Any = "cpu",
) -> list[list[ch.Realization]]:
    """The mesh's realizations of one inference (``channel.round_rng`` keys), as torch tensors.

    Round (layer l, shift k) of inference ``inference`` is drawn with key
    ``[seed, inference, l, k]`` (0-based), per sample, exactly as the channel emulator does.
    """
    out = []
    for layer, f_in in enumerate(cfg.feature_sizes()):
        row = []
        for shift in range(cfg.n_shifts):
            real = ch.draw_realization(
                ch.round_rng(seed, inference, layer, shift), graph, channel, batch, f_in, per_sample=True
            )
            row.append(realization_to_torch(real, device, cfg.torch_dtype))
        out.append(row)
    return out


def model_from_weights(cfg: ModelConfig, weights: local.ModelWeights, tap_gain: float = 1.0) -> AirGNN:
    """Rebuild an :class:`AirGNN` from exported numpy weights (checkpoint or weights blob).

    ``tap_gain``: the preconditioning of the rebuilt model (for training on from the
    weights); its effective taps equal the weights' taps whatever the value. A bias-free
    ``cfg`` (``bias = false``) refuses weights with a nonzero bias.
    """
    if not cfg.bias:
        biases = [lw.bias for lw in weights.layers] + [weights.readout_bias]
        if any(b is not None and np.any(np.asarray(b) != 0) for b in biases):
            raise ValueError("weights carry a nonzero bias but model.bias=false (a bias-free model)")
    model = AirGNN(cfg, weights.input_scale, weights.output_scale, tap_gain)
    with torch.no_grad():
        for layer, lw in zip(model.layers, weights.layers):
            if tuple(layer.taps.shape) != lw.taps.shape:
                raise ValueError(f"weights taps shape {lw.taps.shape} does not fit {layer!r}")
            layer.set_effective_taps(lw.taps)
            layer.bias.copy_(torch.from_numpy(np.array(lw.bias)))
        if model.readout_weight is not None:
            if weights.readout_weight is None or tuple(model.readout_weight.shape) != weights.readout_weight.shape:
                raise ValueError("weights readout does not fit the model config")
            model.readout_weight.copy_(torch.from_numpy(np.array(weights.readout_weight)))
            model.readout_bias.copy_(torch.from_numpy(np.array(weights.readout_bias)))
    return model
