"""Numerical check of Theorem 1 (Sec. III, eq. 17) with the project's one channel model.

Theorem 1: ``E||H_air(S) x - H(S) x||^2 <= (C1 (1-mu)^2 + C2 delta^2) ||x||^2 + C3 eps^2 + h.o.t.``
for an AirGF ``H_air`` and the graph filter ``H`` with the same taps. We measure the left
side for one fixed low-pass filter ``alpha_k = 2^-k`` (k = 0..K, ``|f| <= 2``, integral
Lipschitz) on an SBM graph (S = A / lambda_max, as Sec. VII), a unit-norm random signal x,
and Monte-Carlo channel draws; each channel use is :func:`airgnn_mesh.channel.draw_realization`
followed by :func:`airgnn_mesh.channel.apply` (no channel math here). Three sweeps:

* ``mu``: Gaussian fading ``h ~ N(mu, 0)``, noiseless; x axis ``1 - mu``;
* ``delta``: Gaussian fading ``h ~ N(1, delta^2)``, noiseless; x axis ``delta``;
* ``noise``: no fading, noise at ``snr_db = -20 log10(eps)``; x axis ``eps``, the noise std
  relative to the rms of the transmitted signal (the channel module's SNR convention).

The bound's leading terms are quadratic, so on log-log axes the deviation has slope 2 in
each (:func:`fit_loglog_slope`).
"""

from __future__ import annotations

import math

import numpy as np

from .. import channel as ch
from ..graph import Graph, sbm_adjacency

SWEEPS = ("mu", "delta", "noise")
PREDICTED_SLOPE = 2.0


def sweep_channel(sweep: str, value: float) -> ch.ChannelConfig:
    """The channel of one point of a sweep (see the module docstring)."""
    if sweep == "mu":
        return ch.ChannelConfig(fading="gaussian", mu=1.0 - value, delta=0.0, snr_db=math.inf)
    if sweep == "delta":
        return ch.ChannelConfig(fading="gaussian", mu=1.0, delta=value, snr_db=math.inf)
    if sweep == "noise":
        return ch.ChannelConfig(fading="ideal", snr_db=-20.0 * math.log10(value))
    raise ValueError(f"theory sweep must be one of {SWEEPS}, got {sweep!r}")


def filter_output(x: np.ndarray, graph: Graph, cfg: ch.ChannelConfig, taps: np.ndarray,
                  rng: np.random.Generator) -> np.ndarray:
    """``sum_k alpha_k z^(k)``, ``z^(k) = S_air^(k) z^(k-1) + n^(k)``: x (B, N, 1) -> (B, N, 1)."""
    z = x
    out = taps[0] * z
    for alpha in taps[1:]:
        real = ch.draw_realization(rng, graph, cfg, batch=x.shape[0], n_features=1, per_sample=True)
        z = ch.apply(z, real, graph)  # (B, N, 1)
        out = out + alpha * z
    return out


def deviation_sweep(sweep: str, values: list[float], seed: int, n_nodes: int = 50, n_shifts: int = 5,
                    n_draws: int = 2000) -> tuple[list[float], list[float]]:
    """Monte-Carlo ``E||H_air x - H x||^2`` at each value of a sweep (``||x|| = 1``).

    The graph (SBM, 5 communities, 0.8 / 0.2), the signal and the draws come from
    ``default_rng([seed, ...])``. Returns (values, deviations).
    """
    if sweep not in SWEEPS:
        raise ValueError(f"theory sweep must be one of {SWEEPS}, got {sweep!r}")
    rng = np.random.default_rng([int(seed), 11])
    adj, _ = sbm_adjacency(rng, n_nodes, 5, 0.8, 0.2)
    graph = Graph.from_dense(adj).normalized()
    x = rng.standard_normal(n_nodes)
    x = np.broadcast_to((x / np.linalg.norm(x))[None, :, None], (n_draws, n_nodes, 1)).copy()  # (B, N, 1)
    taps = 0.5 ** np.arange(n_shifts + 1)
    reference = filter_output(x[:1], graph, ch.IDEAL, taps, rng)  # (1, N, 1), H x
    devs = []
    for i, v in enumerate(values):
        out = filter_output(x, graph, sweep_channel(sweep, float(v)), taps,
                            np.random.default_rng([int(seed), 12, SWEEPS.index(sweep), i]))
        devs.append(float(np.mean(np.sum((out - reference) ** 2, axis=(1, 2)))))
    return [float(v) for v in values], devs


def fit_loglog_slope(x: list[float] | np.ndarray, y: list[float] | np.ndarray) -> tuple[float, float]:
    """Least-squares line ``log y = slope log x + c``; returns (slope, c). Needs x, y > 0."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape or x.size < 2:
        raise ValueError(f"need two or more (x, y) pairs of one shape, got {x.shape} and {y.shape}")
    if np.any(x <= 0) or np.any(y <= 0):
        raise ValueError("log-log fit needs x > 0 and y > 0")
    slope, c = np.polyfit(np.log(x), np.log(y), 1)
    return float(slope), float(c)
