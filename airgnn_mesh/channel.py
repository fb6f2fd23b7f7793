"""The one channel model: fading, path loss, noise at an SNR, truncated channel inversion.

Every process that shifts a signal over the air -- the torch trainer (``filters``), the
centralized reference and the mesh's channel emulator -- calls the functions of this module;
no other module re-implements any of this math.

Conventions (paper Sec. II eq. 2-5 and Sec. IV-A eq. 8-14; docs/design.md, "The channel, defined once")
--------------------------------------------------------------------------------------------
One channel use carries one real scalar over the directed edge ``e = (j -> i)``. Receiver ``i``
gets the AirComp superposition and divides by the nominal amplitude, so that

    y_i = sum_{e=(j->i)} w_e * g_e * x_j  +  noise_std_i * z_i,     z_i ~ N(0, 1)      (eq. 5)

where ``w_e`` is the graph-shift weight ``[S]_ij`` (e.g. ``1/lambda_max``) and ``g_e`` the
*effective gain* of the link in that channel use:

* ``ideal``: ``g = 1``.
* ``rayleigh(beta)``, no CSI (Alg. 3): ``g = h`` with pdf ``h/b^2 exp(-h^2/(2 b^2))``,
  ``E[h^2] = 2 b^2`` (not normalized: ``beta`` is the paper's knob). With path loss the link's
  scale is ``b_e = beta * dist_e^(-xi/2)`` (distance in the units of the node positions, km
  for source localization).
* ``gaussian(mu, delta)``: ``g = h ~ N(mu, delta^2)`` (stability experiment, Sec. VII-C).
* truncated channel inversion, with CSI (Alg. 1/2): the link transmits only if
  ``h^2 >= gamma`` and then cancels the fading, so ``g = 1{h^2 >= gamma}``: random edge
  sampling RES(G, rho) with ``rho = exp(-gamma/(2 b^2))`` (eq. 14, Def. 1).

Noise (``snr_db``): the received signal power at unit gain and full power budget over the
noise power. What "the signal" is, the paper does not say; ``noise_reference`` picks one of
two conventions. Both use the per-receiver factor

    noise_scale_i = 10^(-snr_db/20) * sqrt(P / P0_i)

with ``P0_i = P`` (``sqrt(P/P0) = 1``) without CSI and, with truncated inversion,
``P0 = P * 2 b^2 / E1(gamma / (2 b^2))`` (eq. 12-13). With per-link scales (path loss) a
receiver can only normalize one common amplitude, so it uses ``P0_i = min_e P0_e`` over its
incoming links: every transmitter then meets its long-term budget ``E[p^2] <= P`` (eq. 8).
``snr_db = inf`` means no noise.

* ``"signal"`` (default): the signal power is measured on the values the transmitting nodes
  hold in that channel use, ``rms(x)`` over the nodes of the graph (per sample and per
  feature, before any edge weight; a silent node counts as 0), so
  ``noise_std_i = noise_scale_i * rms(x)``: a gain control that keeps the SNR of every
  channel use at ``snr_db`` whatever the size of x. ``rms(x)`` is a constant for gradients
  (detached).
* ``"budget"``: the signal power is the transmit power budget. A node sends its value x as
  the symbol ``p x`` (``p = sqrt(P)`` without CSI, ``p(h) = sqrt(P0) / h`` with truncated
  inversion, Alg. 1) with ``|x| <= 1``: its amplifier clips a value beyond +-1 to +-1, so
  every channel use meets ``p^2 x^2 <= p^2`` and the budget ``E[p^2 x^2] <= P`` of eq. 8
  holds for any signal. The receiver noise power is ``P / 10^(snr_db/10)`` (the SNR of a
  full-amplitude value at unit gain and full power), and after the receiver divides by the
  nominal amplitude (``sqrt(P)``, resp. ``sqrt(P0_i)``: eq. 3 and Sec. IV-B)
  ``noise_std_i = noise_scale_i``: a constant, in the units of x. A model can then gain SNR
  only by transmitting values closer to the +-1 limit, and loses information to the clip
  beyond it. ``P`` itself cancels in both conventions.

Draws
-----
Independent per link and per transmission (per sample, layer and shift). ``fading_block``
says whether the F values of one frame share one coefficient (``"frame"``, the paper's slow
fading "fixed during a single transmission") or each feature gets its own (``"feature"``).
Noise is always independent per receiver, feature and sample. ``reciprocal=True`` draws
``h_ij = h_ji`` (the symmetric fading of the paper's Appendix lemma). A realization is drawn
by :func:`draw_realization` from a generator keyed by the round (:func:`round_rng`), in the
canonical edge order of :class:`airgnn_mesh.graph.Graph`, so the emulator and the
centralized reference draw the same numbers; :func:`draw_realization_torch` samples the same
distribution from a ``torch.Generator`` for fast training.

A realization is then applied by :func:`apply`, which accepts numpy arrays or torch tensors.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")

FADINGS = ("ideal", "rayleigh", "gaussian")
FADING_BLOCKS = ("frame", "feature")
NOISE_REFERENCES = ("signal", "budget")  # what snr_db is relative to (module doc)
BUDGET_AMPLITUDE = 1.0  # "budget": the largest |x| a node transmits (the value sent at full power)
DENSE_MAX_NODES = 256  # apply() on numpy with one draw block: dense (N, N) product up to this N


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ChannelConfig:
    """What one AirGSO channel use does to a signal (eq. 2-5, 8-14; the module docstring):
    ``y_i = sum_{j -> i} w_ij g_ij x_j + noise_std_i z_i``.

    Every field is documented where it is declared: the fading (``"ideal"``, ``"rayleigh"``
    with scale ``beta``, ``"gaussian"`` with ``mu``, ``delta``), the noise (``snr_db``, inf:
    none), truncated channel inversion (``csi``, ``gamma``, ``power``), path loss and how draws
    are shared (``fading_block``, ``reciprocal``). :data:`IDEAL` is the identity channel.

    Example:
        >>> ChannelConfig(beta=2.0, snr_db=20.0, csi=True).describe()
        'rayleigh(beta=2) csi(gamma=0.5) snr=20dB'
    """

    fading: str = "rayleigh"  # "ideal" | "rayleigh" | "gaussian"
    beta: float = 1.0  # Rayleigh scale (paper's beta); E[h^2] = 2 beta^2
    mu: float = 0.9  # Gaussian-fading mean (Sec. VII-C default)
    delta: float = 0.1  # Gaussian-fading standard deviation (Sec. VII-C default)
    snr_db: float = 40.0  # received SNR at unit gain and full power; inf = noiseless
    csi: bool = False  # True: truncated channel-inversion power control (Alg. 1/2)
    gamma: float = 0.5  # power-cutoff threshold on h^2 (Sec. IV-A)
    power: float = 1.0  # long-term power budget P (eq. 8)
    path_loss: bool = False  # scale becomes beta * dist^(-xi/2) (Sec. VII-A)
    path_loss_exponent: float = 2.0  # xi
    fading_block: str = "frame"  # "frame": one h per frame; "feature": one h per value
    reciprocal: bool = False  # h_ij = h_ji (symmetric fading)
    # "signal": noise std relative to the rms of the transmitted values; "budget": relative to
    # the transmit power budget, values clipped to +-1 (module doc)
    noise_reference: str = "signal"

    def __post_init__(self) -> None:
        if self.noise_reference not in NOISE_REFERENCES:
            raise ValueError(f"channel.noise_reference must be one of {NOISE_REFERENCES}, got {self.noise_reference!r}")
        if self.fading not in FADINGS:
            raise ValueError(f"channel.fading must be one of {FADINGS}, got {self.fading!r}")
        if self.fading_block not in FADING_BLOCKS:
            raise ValueError(f"channel.fading_block must be one of {FADING_BLOCKS}, got {self.fading_block!r}")
        if not self.beta > 0:
            raise ValueError(f"channel.beta must be > 0, got {self.beta!r}")
        if not self.delta >= 0:
            raise ValueError(f"channel.delta must be >= 0, got {self.delta!r}")
        if not self.gamma >= 0:
            raise ValueError(f"channel.gamma must be >= 0, got {self.gamma!r}")
        if not self.power > 0:
            raise ValueError(f"channel.power must be > 0, got {self.power!r}")
        if math.isnan(self.snr_db):
            raise ValueError(f"channel.snr_db must be a number or inf, got {self.snr_db!r}")
        if self.csi and self.fading == "gaussian":
            raise ValueError(
                "channel.csi (truncated inversion) is defined for rayleigh or ideal fading, got fading='gaussian'"
            )

    @property
    def is_ideal(self) -> bool:
        """True when the channel is the identity (no fading, no noise, no truncation; not the power
        limit's clip of ``noise_reference = "budget"``)."""
        return (
            self.fading == "ideal" and math.isinf(self.snr_db) and self.snr_db > 0 and self.noise_reference == "signal"
        )

    def describe(self) -> str:
        """A short human label, e.g. ``rayleigh(beta=1) csi(gamma=0.5) snr=40dB``."""
        parts = [self.fading]
        if self.fading == "rayleigh":
            parts[0] = f"rayleigh(beta={self.beta:g}{', path loss' if self.path_loss else ''})"
        elif self.fading == "gaussian":
            parts[0] = f"gaussian(mu={self.mu:g}, delta={self.delta:g})"
        if self.csi:
            parts.append(f"csi(gamma={self.gamma:g})")
        parts.append("noiseless" if math.isinf(self.snr_db) else f"snr={self.snr_db:g}dB")
        if self.noise_reference != "signal":
            parts.append(f"noise re {self.noise_reference}")
        return " ".join(parts)


IDEAL = ChannelConfig(fading="ideal", snr_db=math.inf)


# --------------------------------------------------------------------------------------------
# Truncated channel inversion (paper eq. 12-14)
# --------------------------------------------------------------------------------------------
def _check_gamma_beta(gamma: Any, beta: Any) -> tuple[np.ndarray, np.ndarray]:
    gamma_arr = np.asarray(gamma, dtype=np.float64)
    beta_arr = np.asarray(beta, dtype=np.float64)
    if np.any(~(gamma_arr >= 0)):
        raise ValueError(f"gamma must be >= 0, got {gamma!r}")
    if np.any(~(beta_arr > 0)):
        raise ValueError(f"beta must be > 0, got {beta!r}")
    return gamma_arr, beta_arr


def _like(value: np.ndarray, *inputs: Any) -> Any:
    """Return a Python float when every input was a scalar, else the array."""
    if all(np.ndim(x) == 0 for x in inputs):
        return float(value)
    return value


def non_truncation_probability(gamma: Any, beta: Any) -> Any:
    """rho = Pr(h^2 >= gamma) = exp(-gamma / (2 beta^2)) for Rayleigh(beta) fading (eq. 14).

    Args:
        gamma: power-cutoff threshold on the channel gain h^2, >= 0 (scalar or array).
        beta: Rayleigh scale, > 0 (scalar or array of per-link scales with path loss).
    Returns:
        rho, broadcast over the inputs (a float for scalar inputs).
    """
    gamma_arr, beta_arr = _check_gamma_beta(gamma, beta)
    return _like(np.exp(-gamma_arr / (2.0 * beta_arr**2)), gamma, beta)


def power_scale(gamma: Any, beta: Any, power: float = 1.0) -> Any:
    """P0 = P * 2 beta^2 / E1(gamma / (2 beta^2)) (eq. 12-13).

    The scaling factor of the truncated inversion ``p(h) = sqrt(P0)/h`` for ``h^2 >= gamma``
    that meets the long-term budget ``E[p(h)^2] = P`` (eq. 8). ``E1`` is the exponential
    integral; ``gamma = 0`` gives ``P0 = 0`` (inverting deep fades needs unbounded power).

    Args:
        gamma: threshold >= 0; beta: Rayleigh scale > 0 (scalars or arrays); power: P > 0.
    """
    gamma_arr, beta_arr = _check_gamma_beta(gamma, beta)
    if not power > 0:
        raise ValueError(f"power must be > 0, got {power!r}")
    from scipy.special import exp1

    two_b2 = 2.0 * beta_arr**2
    with np.errstate(divide="ignore"):
        p0 = power * two_b2 / exp1(gamma_arr / two_b2)  # exp1(0) = inf -> P0 = 0
    return _like(p0, gamma, beta)


# --------------------------------------------------------------------------------------------
# Per-link and per-receiver constants of a channel on a graph
# --------------------------------------------------------------------------------------------
def _per_graph(graph: Any, name: str, cfg: ChannelConfig, make: Any) -> np.ndarray:
    """A channel constant of (graph, cfg), computed once per graph (``Graph.memo``)."""
    return graph.memo(("channel", name, cfg), make)


def link_scale(graph: Any, cfg: ChannelConfig) -> np.ndarray:
    """Per-edge Rayleigh scale b_e, shape (E,): ``beta`` or ``beta * dist_e^(-xi/2)``."""
    return _per_graph(graph, "link_scale", cfg, lambda: _link_scale(graph, cfg))


def _link_scale(graph: Any, cfg: ChannelConfig) -> np.ndarray:
    scale = np.full(graph.n_edges, cfg.beta, dtype=np.float64)
    if cfg.path_loss and cfg.fading == "rayleigh":
        if graph.positions is None:
            raise ValueError("channel.path_loss=true needs node positions in the graph")
        dist = graph.edge_lengths()
        if np.any(dist <= 0):
            raise ValueError("channel.path_loss=true needs distinct node positions (a link has length 0)")
        scale = scale * dist ** (-cfg.path_loss_exponent / 2.0)
    return scale


def noise_scale(graph: Any, cfg: ChannelConfig) -> np.ndarray:
    """Per-receiver ``noise_scale_i``, shape (N,) (cached): the normalized noise std is this
    times rms(x) (``noise_reference = "signal"``) or this itself (``"budget"``)."""
    return _per_graph(graph, "noise_scale", cfg, lambda: _noise_scale(graph, cfg))


def _noise_scale(graph: Any, cfg: ChannelConfig) -> np.ndarray:
    """Per-receiver ``noise_scale_i``, shape (N,) (see :func:`noise_scale`).

    ``10^(-snr_db/20)`` without CSI; ``10^(-snr_db/20) * sqrt(P / P0_i)`` with truncated
    inversion, ``P0_i = min`` of :func:`power_scale` over receiver i's incoming links.
    """
    n = graph.n_nodes
    if math.isinf(cfg.snr_db) and cfg.snr_db > 0:
        return np.zeros(n)
    base = 10.0 ** (-cfg.snr_db / 20.0)
    if not cfg.csi or cfg.fading == "ideal":
        return np.full(n, base)
    p0_link = np.asarray(power_scale(cfg.gamma, link_scale(graph, cfg), cfg.power))
    p0_recv = np.full(n, np.inf)
    if graph.n_edges:
        np.minimum.at(p0_recv, graph.receivers, p0_link)
    p0_recv[np.isinf(p0_recv)] = float(power_scale(cfg.gamma, cfg.beta, cfg.power))  # no in-links
    with np.errstate(divide="ignore"):
        return base * np.sqrt(cfg.power / p0_recv)


def mean_effective_gain(cfg: ChannelConfig, graph: Any = None) -> float:
    """E[g]: the mean effective gain of one link in one channel use (a channel statistic, no CSI).

    * ideal: 1 (with truncation, ``1{1 >= gamma}``);
    * rayleigh(b), no CSI: ``E[h] = b sqrt(pi/2)`` (the Rayleigh mean);
    * rayleigh(b), truncated inversion: ``E[1{h^2 >= gamma}] = rho = exp(-gamma / (2 b^2))`` (eq. 14);
    * gaussian(mu, delta): ``mu``.

    With path loss each link has its own scale ``b_e`` (:func:`link_scale`), and the result is
    the mean over the graph's links weighted by the shift weights ``|w_e|`` (``graph`` is then
    required). A k-shifted signal ``z^(k)`` has on average about ``E[g]^k`` times the size of the
    ideal ``S^k x``; the trainer divides tap k by this power (``filters.AirGF``'s ``tap_gain``).
    Returns a float > 0 (1.0 when the mean is 0, e.g. a threshold that cuts every link).
    """
    if cfg.fading == "gaussian":
        mean = float(cfg.mu)
    elif cfg.fading == "ideal":
        mean = float(1.0 >= cfg.gamma) if cfg.csi else 1.0
    else:
        if cfg.path_loss:
            if graph is None:
                raise ValueError("mean_effective_gain with channel.path_loss=true needs the graph")
            scale = link_scale(graph, cfg)
            weight = np.abs(np.asarray(graph.weights, dtype=np.float64))
        else:
            scale, weight = np.array([cfg.beta]), np.ones(1)
        per_link = non_truncation_probability(cfg.gamma, scale) if cfg.csi else scale * math.sqrt(math.pi / 2.0)
        mean = float(np.sum(weight * per_link) / np.sum(weight)) if np.sum(weight) > 0 else 1.0
    return mean if mean > 0 and math.isfinite(mean) else 1.0


# --------------------------------------------------------------------------------------------
# Realizations
# --------------------------------------------------------------------------------------------
@dataclass
class Realization:
    """One channel use over every edge of a graph (one AirGSO shift).

    Attributes:
        edge_gain: effective gain g_e after power control, shape (D, E, Fg) with D = 1
            (one draw shared by the batch) or D = B (per sample), Fg = 1 (``frame``) or F
            (``feature``). numpy array or torch tensor.
        noise: standard-normal draws z, shape (B, N, F), or None when noiseless.
        noise_scale: per-receiver ``noise_scale_i``, shape (N,) (see :func:`noise_scale`).
        noise_reference: the channel's ``noise_reference``: ``"signal"`` (noise std
            ``noise_scale_i * rms(x)``) or ``"budget"`` (values clipped to +-1, noise std
            ``noise_scale_i``).
    """

    edge_gain: Any
    noise: Any
    noise_scale: Any = field(default=None)
    noise_reference: str = "signal"


def round_rng(seed: int, inference: int, layer: int, shift: int) -> np.random.Generator:
    """The keyed generator of one round: ``default_rng([seed, inference, layer, shift])``.

    Any process can re-draw round (inference, layer, shift) of a run with this key.
    """
    for name, value in (("seed", seed), ("inference", inference), ("layer", layer), ("shift", shift)):
        if int(value) < 0:
            raise ValueError(f"round key {name} must be >= 0, got {value!r}")
    return np.random.default_rng([int(seed), int(inference), int(layer), int(shift)])


def _gain_shape(cfg: ChannelConfig, n_draws: int, n_edges: int, n_features: int) -> tuple[int, int, int]:
    return (n_draws, n_edges, n_features if cfg.fading_block == "feature" else 1)


def draw_realization(
    rng: np.random.Generator,
    graph: Any,
    cfg: ChannelConfig,
    batch: int,
    n_features: int,
    per_sample: bool = True,
    dtype: Any = np.float64,
) -> Realization:
    """Draw one shift's realization with numpy from ``rng`` (e.g. :func:`round_rng`).

    Order of draws (canonical, so any process reproduces it): the fading of every edge in the
    graph's canonical edge order, shape (D, E, Fg); then the noise, shape (B, N, F).

    Args:
        graph: :class:`airgnn_mesh.graph.Graph`.
        batch: B samples; per_sample: D = B if True else 1.
        n_features: F values per frame.
    """
    n_draws = batch if per_sample else 1
    shape = _gain_shape(cfg, n_draws, graph.n_edges, n_features)
    h = draw_fading(rng, cfg, link_scale(graph, cfg), shape)
    if cfg.reciprocal:
        h = h[:, graph.reciprocal_index(), :]
    gain = effective_gain(h, cfg).astype(dtype, copy=False)
    scale_n = noise_scale(graph, cfg)
    noise = None
    if np.any(scale_n > 0):
        noise = rng.standard_normal(size=(batch, graph.n_nodes, n_features)).astype(dtype, copy=False)
    return Realization(
        edge_gain=gain, noise=noise, noise_scale=scale_n.astype(dtype), noise_reference=cfg.noise_reference
    )


def draw_fading(
    rng: np.random.Generator, cfg: ChannelConfig, scale: np.ndarray, shape: tuple[int, int, int]
) -> np.ndarray:
    """Raw fading ``h`` of ``shape`` (D, E, Fg) from ``rng``, before truncation: ones (ideal, no
    draws), ``rayleigh(1) * scale[e]`` (``scale``: the edges' :func:`link_scale`, shape (E,)) or
    ``mu + delta * N(0, 1)``. Each call continues ``rng``'s stream in C order, so drawing a
    stream's D rows in consecutive calls gives the numbers of one call."""
    if cfg.fading == "ideal":
        return np.ones(shape)
    if cfg.fading == "rayleigh":
        return rng.rayleigh(1.0, size=shape) * scale[None, :, None]
    return cfg.mu + cfg.delta * rng.standard_normal(size=shape)


def effective_gain(h: np.ndarray, cfg: ChannelConfig) -> np.ndarray:
    """The effective gain g of raw fading ``h`` (numpy): ``1{h^2 >= gamma}`` with truncated
    inversion (eq. 14), else ``h`` itself."""
    if cfg.csi:
        return (h * h >= cfg.gamma).astype(h.dtype)
    return h


def draw_realization_torch(
    generator: Any,
    graph: Any,
    cfg: ChannelConfig,
    batch: int,
    n_features: int,
    per_sample: bool,
    device: Any = "cpu",
    dtype: Any = None,
) -> Realization:
    """Draw one shift's realization with torch (same distribution as :func:`draw_realization`).

    Used by training (speed, GPU). ``generator`` is a ``torch.Generator`` on ``device``.

    Args:
        graph: :class:`airgnn_mesh.graph.Graph`; cfg: the channel.
        batch: B samples; n_features: F values per frame; per_sample: D = B if True else 1.
        dtype: the tensors' dtype (default float32).
    Returns:
        a :class:`Realization` of torch tensors: gains (D, E, Fg), noise (B, N, F) or None.
    """
    import torch

    dtype = dtype or torch.float32
    n_draws = batch if per_sample else 1
    shape = _gain_shape(cfg, n_draws, graph.n_edges, n_features)
    kw = dict(generator=generator, device=device, dtype=dtype)
    if cfg.fading == "ideal":
        h = torch.ones(shape, device=device, dtype=dtype)
    elif cfg.fading == "rayleigh":
        scale = _torch_cached(graph, "link_scale", lambda: link_scale(graph, cfg), device, dtype, key=cfg)
        u = torch.rand(shape, **kw)
        h = torch.sqrt(-2.0 * torch.log1p(-u)) * scale[None, :, None]  # inverse CDF, u in [0, 1)
    else:
        h = cfg.mu + cfg.delta * torch.randn(shape, **kw)
    if cfg.reciprocal:
        h = h[:, _torch_cached(graph, "reciprocal", graph.reciprocal_index, device, None), :]
    gain = (h * h >= cfg.gamma).to(dtype) if cfg.csi else h
    scale_n = _torch_cached(graph, "noise_scale", lambda: noise_scale(graph, cfg), device, dtype, key=cfg)
    noise = None
    if np.any(noise_scale(graph, cfg) > 0):  # numpy (cached): no device sync
        noise = torch.randn((batch, graph.n_nodes, n_features), **kw)
    return Realization(edge_gain=gain, noise=noise, noise_scale=scale_n, noise_reference=cfg.noise_reference)


# --------------------------------------------------------------------------------------------
# Apply: the AirGSO of eq. 5 as a deterministic function of (signal, realization)
# --------------------------------------------------------------------------------------------
def _torch_cached(graph: Any, name: str, make: Callable[[], Any], device: Any, dtype: Any, key: Any = None) -> Any:
    """A torch copy (on ``device``, of ``dtype``; None: int64) of the per-graph numpy array ``make()``,
    made once per (name, device, dtype, key) and kept with the graph."""
    import torch

    def to_tensor() -> Any:
        arr = np.array(make())  # a writable copy: torch warns on read-only arrays
        return torch.as_tensor(arr, device=device, dtype=dtype if dtype is not None else torch.long)

    return graph.derived(("torch", name, str(device), dtype, key), to_tensor)


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def signal_rms(signal: Any, graph: Any, tx_mask: Any = None) -> Any:
    """rms over the nodes of each group of the values being transmitted, shape (B, G, F).

    ``graph.node_group`` (N,) splits a disjoint union of graphs (one per sample) into groups;
    a single graph is one group. Silent nodes (``tx_mask`` False) count as 0.
    """
    x2 = signal * signal
    if tx_mask is not None:
        x2 = x2 * tx_mask[None, :, None]
    if graph.n_groups == 1:
        return (x2.mean(1, keepdims=True) if not _is_torch(x2) else x2.mean(1, keepdim=True)) ** 0.5
    if _is_torch(x2):
        import torch

        group = _torch_cached(graph, "node_group", lambda: graph.node_group, x2.device, None)
        sums = torch.zeros((x2.shape[0], graph.n_groups, x2.shape[2]), dtype=x2.dtype, device=x2.device)
        sums.index_add_(1, group, x2)
        counts = _torch_cached(graph, "group_size", graph.group_sizes, x2.device, x2.dtype)
        return (sums / counts[None, :, None]) ** 0.5
    sums = np.zeros((x2.shape[0], graph.n_groups, x2.shape[2]), dtype=x2.dtype)
    np.add.at(sums, (slice(None), graph.node_group), x2)
    return np.sqrt(sums / graph.group_sizes()[None, :, None])


def _permute(x: Any, axes: tuple[int, ...]) -> Any:
    return x.permute(*axes) if _is_torch(x) else x.transpose(axes)


def _shift_operator(graph: Any, edge_gain: Any, like: Any) -> Any:
    """The realized S_air of every draw block as one block-diagonal sparse CSR matrix (torch).

    ``edge_gain`` (D, E, Fg) gives G = D * Fg blocks; block g has entries
    ``[S_air]_{r_e, s_e} = w_e * g_e`` in canonical (receiver, sender) order, which is CSR
    order. Shape (G*N, G*N), torch sparse CSR (numpy: :func:`superpose`).
    """
    import torch

    d, e, fg = edge_gain.shape
    n_blocks, n = d * fg, graph.n_nodes
    weights = _torch_cached(graph, "weights", lambda: graph.weights, like.device, like.dtype)
    values = (_permute(edge_gain, (0, 2, 1)) * weights).reshape(-1)  # (G*E,) block-major
    crow = _torch_cached(graph, "csr_rows", lambda: graph.block_csr(n_blocks)[0], like.device, None, key=n_blocks)
    cols = _torch_cached(graph, "csr_cols", lambda: graph.block_csr(n_blocks)[1], like.device, None, key=n_blocks)
    return torch.sparse_csr_tensor(
        crow, cols, values.to(like.dtype), (n_blocks * n, n_blocks * n), check_invariants=False
    )


def apply(signal: Any, realization: Realization, graph: Any, tx_mask: Any = None) -> Any:
    """Received normalized sums of one AirGSO shift (eq. 5): ``S_air x + n``.

    ``[S_air x]_i = sum_{e=(j->i)} w_e g_e x_j`` is one sparse (edge-list, O(|E| B F)) product
    per draw block: the batch's frames are laid out so that each block of the realization
    (one per sample and/or feature, see :class:`Realization`) multiplies its own columns.

    Args:
        signal: x, shape (B, N, F): every node's transmitted frame (numpy or torch).
        realization: from :func:`draw_realization` / :func:`draw_realization_torch` (same
            array type as ``signal``).
        graph: :class:`airgnn_mesh.graph.Graph` (canonical edge order).
        tx_mask: optional (N,) 0/1 array, 0 for a node that does not transmit (dead or late
            in the mesh); its values then contribute nothing, including to rms(x).
    Returns:
        y, shape (B, N, F), same type, dtype and device as ``signal``. With the realization's
        ``noise_reference = "budget"`` the transmitted values are ``clip(x, -1, 1)``
        (:func:`transmitted`).
    """
    torch_mode = _is_torch(signal)
    x = signal if tx_mask is None else signal * tx_mask[None, :, None]
    if realization.noise_reference == "budget":
        x = transmitted(x)
    b, n, f = x.shape
    d, _, fg = realization.edge_gain.shape
    if d not in (1, b) or fg not in (1, f):
        raise ValueError(
            f"realization gains of shape {tuple(realization.edge_gain.shape)} do not fit a signal of shape {(b, n, f)}"
        )
    if not torch_mode:
        dense = d * fg == 1 and n <= DENSE_MAX_NODES
        out = dense_signal(x, realization.edge_gain, graph) if dense else superpose(x, realization.edge_gain, graph)
        return _add_noise(out, x, realization, graph, torch_mode)
    s_air = _shift_operator(graph, realization.edge_gain, x)
    # lay the frames out as (blocks * N, columns): block index = (sample if D = B) x (feature if Fg = F)
    if d == 1 and fg == 1:
        cols = _permute(x, (1, 0, 2)).reshape(n, b * f)  # (N, B F)
        out = _permute((s_air @ cols).reshape(n, b, f), (1, 0, 2))
    elif fg == 1:
        out = (s_air @ x.reshape(b * n, f)).reshape(b, n, f)  # blocks over samples
    elif d == 1:
        cols = _permute(x, (2, 1, 0)).reshape(f * n, b)  # blocks over features
        out = _permute((s_air @ cols).reshape(f, n, b), (2, 1, 0))
    else:
        cols = _permute(x, (0, 2, 1)).reshape(b * f * n, 1)  # blocks over (sample, feature)
        out = _permute((s_air @ cols).reshape(b, f, n), (0, 2, 1))
    return _add_noise(out, x, realization, graph, torch_mode)


def transmitted(x: Any) -> Any:
    """The values a node sends under ``noise_reference = "budget"``: ``clip(x, -1, 1)`` (numpy or
    torch; the gradient is 1 inside the limit and 0 beyond it), so that ``p^2 x^2 <= p^2``."""
    if _is_torch(x):
        return x.clamp(-BUDGET_AMPLITUDE, BUDGET_AMPLITUDE)
    return np.clip(x, -BUDGET_AMPLITUDE, BUDGET_AMPLITUDE)


def dense_signal(x: np.ndarray, edge_gain: np.ndarray, graph: Any) -> np.ndarray:
    """``S_air x`` (B, N, F) of one draw block (``edge_gain`` (1, E, 1)) as a dense (N, N) product
    (numpy): :func:`apply`'s choice for graphs of at most :data:`DENSE_MAX_NODES` nodes (a
    single-sample round in the mesh), where building a sparse matrix per round costs more
    than the product."""
    b, n, f = x.shape
    s_dense = np.zeros((n, n), dtype=x.dtype)
    s_dense[graph.receivers, graph.senders] = edge_gain.reshape(-1) * graph.weights
    return (s_dense @ x.transpose(1, 0, 2).reshape(n, b * f)).reshape(n, b, f).transpose(1, 0, 2)


def superpose(x: np.ndarray, edge_gain: np.ndarray, graph: Any, receivers: np.ndarray | None = None) -> np.ndarray:
    """``[S_air x]_i = sum_{e=(j->i)} w_e g_e x_j`` for the ``receivers`` (numpy; eq. 5 without noise).

    One sparse CSR product per draw block (a block per sample and/or feature, see
    :class:`Realization`), over the rows of ``receivers`` only: each row is the sum of its
    in-edges in canonical order, computed alone, so a row's value never depends on which other
    rows are computed with it (the emulator's shards and chunks rely on this).

    Args:
        x: (B, N, F) every node's transmitted frame (zeros for a silent node).
        edge_gain: (D, E_R, Fg) the effective gains of the receivers' in-edges in canonical
            order (E_R = E: every edge, when ``receivers`` is None); D = 1 or B, Fg = 1 or F.
        receivers: sorted node indices (int64), or None for every node.
    Returns:
        (B, R, F) with R = len(receivers) (N when None).
    """
    b, n, f = x.shape
    d, e_r, fg = edge_gain.shape
    n_blocks = d * fg
    if receivers is None:
        n_r, weights = n, graph.weights
        crow, cols = graph.block_csr(n_blocks)
    else:
        n_r, crow, cols, weights = len(receivers), *_rows_csr(graph, receivers, n_blocks, e_r)
    if e_r != weights.shape[0]:
        raise ValueError(f"{e_r} edge gains for receivers with {weights.shape[0]} in-edges")
    from scipy.sparse import csr_matrix

    values = (edge_gain.transpose(0, 2, 1) * weights).reshape(-1)  # (G * E_R,) block-major
    s_air = csr_matrix((values.astype(x.dtype, copy=False), cols, crow), shape=(n_blocks * n_r, n_blocks * n))
    if d == 1 and fg == 1:
        out = (s_air @ x.transpose(1, 0, 2).reshape(n, b * f)).reshape(n_r, b, f).transpose(1, 0, 2)
    elif fg == 1:
        out = (s_air @ x.reshape(b * n, f)).reshape(b, n_r, f)  # blocks over samples
    elif d == 1:
        out = (s_air @ x.transpose(2, 1, 0).reshape(f * n, b)).reshape(f, n_r, b).transpose(2, 1, 0)
    else:
        out = (s_air @ x.transpose(0, 2, 1).reshape(b * f * n, 1)).reshape(b, f, n_r).transpose(0, 2, 1)
    return np.asarray(out)


def receiver_edges(graph: Any, receivers: np.ndarray) -> np.ndarray:
    """The canonical indices (int64) of the in-edges of the sorted ``receivers``, in canonical order."""
    ptr = graph.receiver_ptr()
    starts, stops = ptr[receivers], ptr[receivers + 1]
    counts = stops - starts
    if counts.sum() == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.repeat(starts - np.r_[0, np.cumsum(counts)[:-1]], counts)
    return np.arange(int(counts.sum()), dtype=np.int64) + offsets


def _rows_csr(graph: Any, receivers: np.ndarray, n_blocks: int, e_r: int) -> tuple:
    """(row pointers, columns, weights) of ``n_blocks`` diagonal copies of the rows ``receivers`` of S.

    int32 indices where they fit (scipy then checks no index's value, an O(nnz) scan); a
    contiguous range of receivers in one block (a single-sample round's chunk) is kept with the graph."""
    contiguous = receivers.shape[0] and int(receivers[-1]) - int(receivers[0]) + 1 == receivers.shape[0]
    if n_blocks == 1 and contiguous:
        key = ("rows_csr", int(receivers[0]), int(receivers[-1]) + 1)
        got = graph._cache.get(key)
        if got is None:
            got = graph._cache[key] = _make_rows_csr(graph, receivers, 1)
        return got
    return _make_rows_csr(graph, receivers, n_blocks)


def _make_rows_csr(graph: Any, receivers: np.ndarray, n_blocks: int) -> tuple:
    ptr = graph.receiver_ptr()
    counts = ptr[receivers + 1] - ptr[receivers]
    edges = receiver_edges(graph, receivers)
    index = np.int32 if n_blocks * max(graph.n_nodes, edges.shape[0]) < 2**31 - 1 else np.int64
    row_ptr = np.r_[0, np.cumsum(np.tile(counts, n_blocks))].astype(index)
    cols = (graph.senders[edges][None, :] + graph.n_nodes * np.arange(n_blocks)[:, None]).reshape(-1).astype(index)
    return row_ptr, cols, graph.weights[edges]


def _add_noise(out: Any, x: Any, realization: Realization, graph: Any, torch_mode: bool) -> Any:
    """``out + noise_scale_i * rms(x) * z`` (eq. 5's n; rms detached for gradients), or
    ``out + noise_scale_i * z`` with ``noise_reference = "budget"``."""
    if realization.noise is not None and realization.noise_reference == "budget":
        return out + realization.noise_scale[None, :, None] * realization.noise
    if realization.noise is not None:
        rms = signal_rms(x.detach() if torch_mode else x, graph)  # (B, G, F), constant for gradients
        if graph.n_groups > 1:
            group = (
                _torch_cached(graph, "node_group", lambda: graph.node_group, x.device, None)
                if torch_mode
                else graph.node_group
            )
            rms = rms[:, group, :]
        out = out + received_noise(realization.noise_scale, rms, realization.noise)
    return out


def received_noise(noise_scale: Any, rms: Any, z: Any) -> Any:
    """Eq. 5's noise ``n_i = noise_scale_i * rms(x) * z_i``: ``noise_scale`` (R,), ``rms`` (B, 1, F)
    (or (B, R, F)), ``z`` (B, R, F) standard normal; returns (B, R, F)."""
    return noise_scale[None, :, None] * rms * z
