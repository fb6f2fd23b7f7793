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
float32 by default or float64 (the parameters' dtype and device follow ``.to()``). A shift
uses either a realization drawn here from a ``torch.Generator`` (training; one draw per
minibatch or per sample), an explicit realization given by the caller (the mesh's keyed
draws), so both paths can be compared, or, with neither, the ideal channel (``S x``). Inputs
are (B, N, F) or a single sample (N, F). The public API of these layers is
``airgnn_mesh.nn`` (docs/api.md).

The shift operator should have spectral norm ``||S||_2 <= 1`` (the paper's ``S = A /
lambda_max(A)``, :meth:`Graph.normalized`): otherwise tap k grows as ``||S||^k``. A forward on
a graph whose norm is above 1 warns once per graph (:class:`ShiftOperatorWarning`).
"""

from __future__ import annotations

import functools
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from . import channel as ch
from . import local, round_channel
from .config import ModelConfig  # re-exported: `from airgnn_mesh.filters import ModelConfig` keeps working
from .graph import Graph


def realization_to_torch(real: ch.Realization, device: Any, dtype: torch.dtype) -> ch.Realization:
    """A numpy realization (e.g. the mesh's keyed draw) as torch tensors."""
    conv = lambda a: None if a is None else torch.as_tensor(np.asarray(a), device=device, dtype=dtype)  # noqa: E731
    return ch.Realization(conv(real.edge_gain), conv(real.noise), conv(real.noise_scale), real.noise_reference)


class ShiftOperatorWarning(UserWarning):
    """A layer ran on a shift operator with spectral norm above 1 (module doc)."""


SHIFT_NORM_TOLERANCE = 1e-6  # ||S||_2 <= 1 + this passes (a normalized graph is 1 up to rounding)


def check_shift_operator(graph: Graph) -> float:
    """Warn (:class:`ShiftOperatorWarning`, once per graph) when ``||S||_2 > 1``.

    Uses the lower bound of :meth:`Graph.spectral_norm_bounds` (O(|E|) per power-iteration
    step): a warning is never a false alarm. Returns that bound.
    """
    return graph.derived(("shift_operator_check",), lambda: _warn_if_norm_above_one(graph))


def _warn_if_norm_above_one(graph: Graph) -> float:
    lower, _ = graph.spectral_norm_bounds()
    if lower > 1.0 + SHIFT_NORM_TOLERANCE:
        warnings.warn(
            f"shift operator has spectral norm ||S||_2 >= {lower:.4g} > 1: the k-th shift grows as ||S||^k; "
            "normalize the graph: graph = graph.normalized() (S / lambda_max)",
            ShiftOperatorWarning,
            stacklevel=_caller_stacklevel(),
        )
    return lower


def _caller_stacklevel() -> int:
    """The ``stacklevel`` of the first frame outside this package and torch (the user's call)."""
    frame, level = sys._getframe(1), 1  # frame 1: the function that calls warnings.warn (level 1)
    while frame is not None and frame.f_globals.get("__name__", "").startswith(("airgnn_mesh", "torch")):
        frame, level = frame.f_back, level + 1
    return level


def _unbatched(x: torch.Tensor, name: str = "input") -> bool:
    """True for a single sample (N, F) (the caller adds and removes the batch dimension)."""
    if x.dim() not in (2, 3):
        raise ValueError(f"{name} must have shape (B, N, F) or (N, F), got {tuple(x.shape)}")
    return x.dim() == 2


def ideal_realization(graph: Graph, device: Any, dtype: torch.dtype) -> ch.Realization:
    """The identity channel of one shift: gain 1 on every edge, no noise (``S x``)."""
    ones = torch.ones((1, graph.n_edges, 1), device=device, dtype=dtype)
    return ch.Realization(ones, None, None)


def draw_shift_realizations(
    draw: ChannelDraw, graph: Graph, batch: int, n_features: int, n_shifts: int, device: Any, dtype: torch.dtype
) -> list[ch.Realization]:
    """``n_shifts`` fresh realizations of ``draw`` for frames of ``n_features`` values, in draw order."""
    return [
        ch.draw_realization_torch(
            draw.generator, graph, draw.channel, batch, n_features, draw.per_sample, device=device, dtype=dtype
        )
        for _ in range(n_shifts)
    ]


def shift_realizations(
    draw: ChannelDraw | None, graph: Graph, batch: int, n_features: int, n_shifts: int, device: Any, dtype: torch.dtype
) -> list[ch.Realization]:
    """The realizations of one filter's K shifts: drawn from ``draw``, or ideal when it is None or ideal."""
    if draw is None or draw.channel.is_ideal:
        return [ideal_realization(graph, device, dtype)] * n_shifts
    return draw_shift_realizations(draw, graph, batch, n_features, n_shifts, device, dtype)


def shift_taps(x: torch.Tensor, shifts: Sequence[Any]) -> torch.Tensor:
    """Taps ``[z^(0), ..., z^(K)]`` with ``z^(0) = x``, ``z^(k) = shifts[k-1](z^(k-1))`` (eq. 4),
    stacked: (B, N, F) -> (B, N, K+1, F). A shift is any function (B, N, F) -> (B, N, F)."""
    z = [x]
    for shift in shifts:
        z.append(shift(z[-1]))
    return torch.stack(z, dim=-2)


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


class AirGSO(nn.Module):
    """One graph shift over the air (AirGSO, eq. 5): ``y = S_air x + n``, no parameters.

    ``[S_air x]_i = sum_{j -> i} w_ij g_ij x_j`` (node i's AirComp sum of its neighbours' frames;
    ``g`` the realized effective gains), ``n_i = noise_std_i z_i`` at the channel's SNR
    (:mod:`airgnn_mesh.channel`). Ideal channel (the default): ``y = S x``.

    Args of ``forward(x, graph, realization=None, tx_mask=None, draw=None)``:
        x: the frames every node transmits, (B, N, F) or (N, F).
        graph: :class:`Graph`, the shift operator S (its weights ``w``).
        realization: an explicit :class:`airgnn_mesh.channel.Realization` (torch tensors), or
        draw: a :class:`ChannelDraw` to draw one from; neither: the ideal channel.
        tx_mask: optional (N,) 0/1, 0 for a node that does not transmit.
    Shapes:
        (B, N, F) -> (B, N, F); (N, F) -> (N, F).

    Example:
        >>> g = Graph.from_edge_index([[0, 1], [1, 0]], num_nodes=2)
        >>> AirGSO()(torch.tensor([[1.0], [2.0]]), g).tolist()
        [[2.0], [1.0]]
    """

    def forward(
        self,
        x: torch.Tensor,
        graph: Graph,
        realization: ch.Realization | None = None,
        tx_mask: torch.Tensor | None = None,
        draw: ChannelDraw | None = None,
    ) -> torch.Tensor:
        single = _unbatched(x)
        xb = x[None] if single else x
        if xb.shape[1] != graph.n_nodes:
            raise ValueError(f"input has {xb.shape[1]} nodes, the graph {graph.n_nodes}")
        check_shift_operator(graph)
        if realization is None:
            (realization,) = shift_realizations(draw, graph, xb.shape[0], xb.shape[2], 1, xb.device, xb.dtype)
        y = ch.apply(xb, realization, graph, tx_mask)
        return y[0] if single else y


class AirGF(nn.Module):
    """A bank of AirGFs with a pointwise nonlinearity: one AirGNN layer (eq. 4, 6-7).

    ``z^(0) = x``, ``z^(k) = S_air^(k) z^(k-1) + n^(k)`` (K shifts, :class:`AirGSO`), then per node
    ``x'_f = sigma(sum_g sum_k alpha_k^{fg} z_g^(k) + b_f)``.

    Args:
        in_features: F_in. out_features: F_out. n_shifts: K. nonlinearity: "relu" | "tanh" | "identity".
        dtype: of the parameters at construction (``.to()`` changes it; inputs are cast to it).
        tap_gain: c > 0, the training channel's mean effective gain; the trained parameter
            ``taps`` is theta and the filter uses ``alpha_k = theta_k / c^k`` (module doc).
        bias: False for eq. 7's bias-free bank (``bias`` is then a zero buffer, no parameter).
    Args of ``forward(x, graph, realizations=None, tx_mask=None, draw=None)``:
        realizations: K explicit realizations, one per shift; or draw: a :class:`ChannelDraw`;
        neither: the ideal channel. tx_mask: (N,) 0/1, or a list of K such masks.
    Shapes:
        input (B, N, F_in) -> output (B, N, F_out), or (N, F_in) -> (N, F_out);
        taps (K+1, F_in, F_out); bias (F_out,).

    Example:
        >>> g = Graph.from_edge_index([[0, 1, 1, 2], [1, 0, 2, 1]], num_nodes=3).normalized()
        >>> AirGF(2, 8, n_shifts=3)(torch.randn(3, 2), g).shape
        torch.Size([3, 8])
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

    def shift_functions(
        self, graph: Graph, realizations: Sequence[ch.Realization], tx_mask: Any = None
    ) -> list[functools.partial]:
        """The K shifts of this layer as functions (B, N, F_in) -> (B, N, F_in): shift k is
        ``channel.apply`` with ``realizations[k]`` (eq. 4-5).

        ``tx_mask``: (N,) 0/1 for every shift, or a list of K such masks (or None), one per shift.
        """
        if len(realizations) != self.n_shifts:
            raise ValueError(f"{self!r} needs {self.n_shifts} realizations, got {len(realizations)}")
        masks = list(tx_mask) if isinstance(tx_mask, (list, tuple)) else [tx_mask] * self.n_shifts
        if len(masks) != self.n_shifts:
            raise ValueError(f"{self!r} needs {self.n_shifts} per-shift masks, got {len(masks)}")
        return [functools.partial(ch.apply, realization=r, graph=graph, tx_mask=m) for r, m in zip(realizations, masks)]

    def shifted(
        self, x: torch.Tensor, graph: Graph, realizations: Sequence[ch.Realization], tx_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Taps ``[z^(0), ..., z^(K)]`` stacked: (B, N, F_in) -> (B, N, K+1, F_in) (eq. 4).

        ``tx_mask``: (N,) 0/1 for every shift, or a list of K such masks (or None), one per shift.
        """
        return shift_taps(x, self.shift_functions(graph, realizations, tx_mask))

    def forward(
        self,
        x: torch.Tensor,
        graph: Graph,
        realizations: Sequence[ch.Realization] | None = None,
        tx_mask: torch.Tensor | None = None,
        draw: ChannelDraw | None = None,
    ) -> torch.Tensor:
        single = _unbatched(x)
        xb = (x[None] if single else x).to(self.taps.dtype)
        if xb.shape[1:] != (graph.n_nodes, self.taps.shape[1]):
            raise ValueError(
                f"input must have shape (B, {graph.n_nodes}, {self.taps.shape[1]}) or "
                f"({graph.n_nodes}, {self.taps.shape[1]}), got {tuple(x.shape)}"
            )
        check_shift_operator(graph)
        if realizations is None:
            realizations = shift_realizations(draw, graph, xb.shape[0], xb.shape[2], self.n_shifts, xb.device, xb.dtype)
        out = self.combine(self.shifted(xb, graph, realizations, tx_mask))  # (B, N, F_out)
        return out[0] if single else out

    def combine(self, taps: torch.Tensor) -> torch.Tensor:
        """The local half (eq. 6-7): ``sigma(sum_g sum_k alpha_k^{fg} z_g^(k) + b_f)``,
        (B, N, K+1, F_in) -> (B, N, F_out)."""
        alpha = local.LayerWeights(self.effective_taps, self.bias, self.nonlinearity)
        return local.finish_layer(taps, alpha)


@dataclass
class ChannelDraw:
    """How a layer draws its channel realizations when none are given.

    Args:
        channel: the :class:`airgnn_mesh.channel.ChannelConfig` to draw from.
        generator: a ``torch.Generator`` on the input's device (the draws' only randomness).
        per_sample: one draw per sample (evaluation) instead of one per minibatch (the
            paper's training: AirGSO batch size 1, Alg. 4).

    Example:
        >>> draw = ChannelDraw(ch.ChannelConfig(beta=1.0, snr_db=20.0), torch.Generator().manual_seed(0))
    """

    channel: ch.ChannelConfig
    generator: torch.Generator
    per_sample: bool = False


class AirGNN(nn.Module):
    """L AirGF layers and a per-node readout shared by all nodes (eq. 7; decentralized).

    ``x_l = sigma(sum_k sum_g alpha_{l,k}^{fg} z_{l,g}^(k) + b_l)``, with ``z_l^(k)`` the k-th
    over-the-air shift of ``x_{l-1}`` (eq. 4, 7; :class:`AirGF`), from ``x_0 = input_scale * x``;
    then every node applies the readout ``y_i = rho(x_{L,i} W + b) * output_scale`` (rho the
    output nonlinearity). No layer gathers the graph at one node: every operation is a shift
    over the edges (``channel.apply``) or local to a node (``airgnn_mesh.local``).

    Args:
        cfg: the :class:`ModelConfig`.
        input_scale, output_scale: local constants every node multiplies its input / output by.
        tap_gain: every layer's preconditioning constant c (see :class:`AirGF`; 1 = none).
    Args of ``forward(x, graph, draw=None, realizations=None, tx_mask=None)``: see :meth:`forward`.
    Shapes:
        input (B, N, F0) raw node values -> output (B, N, C) (C = readout or F_L); (N, F0) -> (N, C).

    Example:
        >>> g = Graph.from_edge_index([[0, 1, 1, 2], [1, 0, 2, 1]], num_nodes=3).normalized()
        >>> model = AirGNN(ModelConfig(in_features=2, hidden=(8, 8), n_shifts=3, readout=4))
        >>> model(torch.randn(5, 3, 2), g).shape
        torch.Size([5, 3, 4])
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
        """The parameters' dtype: ``cfg.dtype`` at construction, then whatever ``.to()`` made it."""
        return self.layers[0].taps.dtype

    def draw_realizations(self, draw: ChannelDraw, graph: Graph, batch: int, device: Any) -> list[list[ch.Realization]]:
        """Fresh realizations for every (layer, shift): a list of L lists of K."""
        return [
            draw_shift_realizations(draw, graph, batch, f_in, self.cfg.n_shifts, device, self.dtype)
            for f_in in self.cfg.feature_sizes()
        ]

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

        Args:
            x: raw node values, (B, N, F0) or one sample (N, F0); cast to :attr:`dtype`.
            graph: :class:`Graph` (the shift operator S, ``||S||_2 <= 1``).
            draw: a :class:`ChannelDraw` (fresh realizations for every layer and shift).
            realizations: explicit realizations, L lists of K (e.g. :func:`keyed_realizations`).
            tx_mask: (N,) 0/1, 0 for a node silenced in every round; or one per layer (a list of
                L masks, each (N,) or a list of K).
        Returns:
            (B, N, C), or (N, C) for an (N, F0) input.
        """
        single = _unbatched(x)
        xb = x[None] if single else x
        if xb.shape[1] != graph.n_nodes or xb.shape[2] != self.cfg.in_features:
            raise ValueError(
                f"input must have shape (B, {graph.n_nodes}, {self.cfg.in_features}) or "
                f"({graph.n_nodes}, {self.cfg.in_features}), got {tuple(x.shape)}"
            )
        check_shift_operator(graph)
        if realizations is None:
            if draw is None or draw.channel.is_ideal:
                realizations = ideal_realizations(self.cfg, graph, xb.shape[0], xb.device, self.dtype)
            else:
                realizations = self.draw_realizations(draw, graph, xb.shape[0], xb.device)
        if len(realizations) != len(self.layers):
            raise ValueError(f"need realizations for {len(self.layers)} layers, got {len(realizations)}")
        masks = list(tx_mask) if isinstance(tx_mask, (list, tuple)) else [tx_mask] * len(self.layers)
        if len(masks) != len(self.layers):
            raise ValueError(f"need tx masks for {len(self.layers)} layers, got {len(masks)}")
        shifts = [
            layer.shift_functions(graph, reals, mask) for layer, reals, mask in zip(self.layers, realizations, masks)
        ]
        out = self.forward_shifts(xb, shifts)  # (B, N, C)
        return out[0] if single else out

    def forward_shifts(self, x: torch.Tensor, shifts: Sequence[Sequence[Any]]) -> torch.Tensor:
        """The model with explicit shift functions: ``shifts[l][k]`` maps (B, N, F_l) to
        ``z^(k+1)`` of layer l (eq. 4); the rest is :meth:`forward`'s computation.
        (B, N, F0) -> (B, N, C). :class:`airgnn_mesh.export.IdealAirGNN` passes an ideal shift."""
        h = x.to(self.dtype) * self.input_scale
        for layer, layer_shifts in zip(self.layers, shifts):
            h = layer.combine(shift_taps(h, layer_shifts))  # (B, N, F_l)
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
    real = ideal_realization(graph, device, dtype)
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
    """The mesh's realizations of one inference, as torch tensors.

    Round (layer l, shift k) of inference ``inference`` is drawn with key
    ``(seed, inference, l, k)`` (0-based) per sample and receiver block, exactly as the
    channel emulator does (:func:`airgnn_mesh.round_channel.keyed_realization`; a graph of at
    most 256 nodes is one block, keyed ``channel.round_rng(seed, inference, l, k)``). Each is a
    whole realization, O(|E| B F): the mesh's centralized reference streams instead
    (:class:`airgnn_mesh.mesh.apps.reference.CentralizedReference`).
    """
    out = []
    for layer, f_in in enumerate(cfg.feature_sizes()):
        row = []
        for shift in range(cfg.n_shifts):
            real = round_channel.keyed_realization(graph, channel, (seed, inference, layer, shift), batch, f_in)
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
