"""Numerical check of Theorem 1 (Sec. III, eq. 17) with the project's one channel model.

Theorem 1: ``E||H_air(S) x - H(S) x||^2 <= (C1 (1-mu)^2 + C2 delta^2) ||x||^2 + C3 eps^2 + h.o.t.``
for an AirGF ``H_air`` and the graph filter ``H`` with the same taps, ``C1 = (n + K - 1) C_L^2``,
``C2 = n d C_L^2``, ``C3 = n C_L^2`` (n nodes, d the maximal degree, C_L the integral Lipschitz
constant of Def. 4). We measure the left side and compare it with the right side's leading
terms (:func:`bound_sweep`) for a filter that meets the theorem's assumptions:

* taps ``alpha_k = 2^-(k+1)``, k = 0..K: ``|f(lambda)| <= sum |alpha_k| = 1 - 2^-(K+1) < 1`` on
  ``[-1, 1]^K``, the spectrum of S = A / lambda_max. A polynomial of order >= 2 has an
  unbounded gradient on all of R^K, so Def. 4 can only hold on a bounded domain; on
  ``[-1, 1]^K`` both norms of Def. 4 are at most ``C_L = sqrt(sum_{k=1}^K T_k^2)`` with
  ``T_k = sum_{j >= k} |alpha_j|`` (:func:`lipschitz_constant`);
* symmetric fading ``h_ij = h_ji`` (``channel.reciprocal``), which the proof uses (S^(k)
  symmetric).

An SBM graph (n = 50, S = A / lambda_max, as Sec. VII), a unit-norm random signal x, and
Monte-Carlo channel draws; each channel use is :func:`airgnn_mesh.channel.draw_realization`
followed by :func:`airgnn_mesh.channel.apply` (no channel math here). Three sweeps:

* ``mu``: Gaussian fading ``h ~ N(mu, 0)``, noiseless; x axis ``1 - mu``;
* ``delta``: Gaussian fading ``h ~ N(1, delta^2)``, noiseless; x axis ``delta``;
* ``noise``: no fading, noise at ``snr_db = -20 log10(eps)``; x axis ``eps``, the noise std
  relative to the rms of the transmitted signal (the channel module's SNR convention). The
  theorem's eps is an absolute std: here the k-th shift's noise std is ``eps * rms(z^(k-1))``,
  at most ``eps * max_k rms(S^(k-1) x)`` to leading order, which the bound uses.

The leading terms are quadratic, so on log-log axes the deviation has slope 2 in each
(:func:`fit_loglog_slope`) -- true of any filter (a Taylor expansion), so the slope checks
the simulation, while the bound comparison checks the theorem's constants.
"""

from __future__ import annotations

import math

import numpy as np

from .. import channel as ch
from ..graph import Graph, sbm_adjacency

SWEEPS = ("mu", "delta", "noise")
PREDICTED_SLOPE = 2.0


def filter_taps(n_shifts: int) -> np.ndarray:
    """``alpha_k = 2^-(k+1)``, k = 0..K: ``sum |alpha_k| < 1``, so ``|f| <= 1`` on ``[-1, 1]^K``."""
    return 0.5 ** (np.arange(n_shifts + 1) + 1.0)


def lipschitz_constant(taps: np.ndarray) -> float:
    """C_L of Def. 4 on ``[-1, 1]^K``: ``sqrt(sum_{k=1}^K T_k^2)``, ``T_k = sum_{j >= k} |alpha_j|``.

    ``d f / d lambda^(k) = sum_{j >= k} alpha_j prod_{kappa <= j, kappa != k} lambda^(kappa)``
    is at most T_k in absolute value where every |lambda| <= 1, which bounds both
    ``||grad_L f||_2`` and ``||grad_L f (.) lambda_2||_2``.
    """
    tails = np.cumsum(np.abs(np.asarray(taps, dtype=float))[::-1])[::-1]  # T_0..T_K
    return float(np.sqrt(np.sum(tails[1:] ** 2)))


def sweep_channel(sweep: str, value: float) -> ch.ChannelConfig:
    """The channel of one point of a sweep (see the module docstring)."""
    if sweep == "mu":
        return ch.ChannelConfig(fading="gaussian", mu=1.0 - value, delta=0.0, snr_db=math.inf, reciprocal=True)
    if sweep == "delta":
        return ch.ChannelConfig(fading="gaussian", mu=1.0, delta=value, snr_db=math.inf, reciprocal=True)
    if sweep == "noise":
        return ch.ChannelConfig(fading="ideal", snr_db=-20.0 * math.log10(value))
    raise ValueError(f"theory sweep must be one of {SWEEPS}, got {sweep!r}")


def filter_output(
    x: np.ndarray, graph: Graph, cfg: ch.ChannelConfig, taps: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """``sum_k alpha_k z^(k)``, ``z^(k) = S_air^(k) z^(k-1) + n^(k)``: x (B, N, 1) -> (B, N, 1)."""
    z = x
    out = taps[0] * z
    for alpha in taps[1:]:
        real = ch.draw_realization(rng, graph, cfg, batch=x.shape[0], n_features=1, per_sample=True)
        z = ch.apply(z, real, graph)  # (B, N, 1)
        out = out + alpha * z
    return out


def deviation_sweep(
    sweep: str, values: list[float], seed: int, n_nodes: int = 50, n_shifts: int = 5, n_draws: int = 2000
) -> tuple[list[float], list[float]]:
    """Monte-Carlo ``E||H_air x - H x||^2`` at each value of a sweep (``||x|| = 1``).

    The graph (SBM, 5 communities, 0.8 / 0.2), the signal and the draws come from
    ``default_rng([seed, ...])``. Returns (values, deviations).
    """
    if sweep not in SWEEPS:
        raise ValueError(f"theory sweep must be one of {SWEEPS}, got {sweep!r}")
    graph, x_unit, rng = _setup(seed, n_nodes)
    x = np.broadcast_to(x_unit[None, :, None], (n_draws, n_nodes, 1)).copy()  # (B, N, 1)
    taps = filter_taps(n_shifts)
    reference = filter_output(x[:1], graph, ch.IDEAL, taps, rng)  # (1, N, 1), H x
    devs = []
    for i, v in enumerate(values):
        out = filter_output(
            x,
            graph,
            sweep_channel(sweep, float(v)),
            taps,
            np.random.default_rng([int(seed), 12, SWEEPS.index(sweep), i]),
        )
        devs.append(float(np.mean(np.sum((out - reference) ** 2, axis=(1, 2)))))
    return [float(v) for v in values], devs


def _setup(seed: int, n_nodes: int) -> tuple[Graph, np.ndarray, np.random.Generator]:
    """The seed's graph (SBM, 5 communities, 0.8 / 0.2, S = A / lambda_max), unit-norm signal
    x (N,) and the generator the reference draws continue from."""
    rng = np.random.default_rng([int(seed), 11])
    adj, _ = sbm_adjacency(rng, n_nodes, 5, 0.8, 0.2)
    graph = Graph.from_dense(adj).normalized()
    x = rng.standard_normal(n_nodes)
    return graph, x / np.linalg.norm(x), rng


def bound_sweep(sweep: str, values: list[float], seed: int, n_nodes: int = 50, n_shifts: int = 5) -> dict:
    """Theorem 1's right side, leading terms, at each value of a sweep, for the seed's graph and x.

    ``mu``: ``C1 (1 - mu)^2 ||x||^2``; ``delta``: ``C2 delta^2 ||x||^2``; ``noise``: ``C3 eps_abs^2``
    with ``eps_abs = eps * max_{k=1..K} rms(S^(k-1) x)`` (module doc). The higher-order terms
    (``O((1-mu)^3)``, ...) have no stated constants and are left out: the comparison is
    meaningful where the leading terms dominate (small values). Returns ``{"bound": [...],
    "C_L", "C1", "C2", "C3", "max_degree", "sum_abs_taps", "n_nodes", "n_shifts"}``.
    """
    if sweep not in SWEEPS:
        raise ValueError(f"theory sweep must be one of {SWEEPS}, got {sweep!r}")
    graph, x, _ = _setup(seed, n_nodes)
    taps = filter_taps(n_shifts)
    c_l = lipschitz_constant(taps)
    d = int(graph.in_degrees().max())
    consts = {"C1": (n_nodes + n_shifts - 1) * c_l**2, "C2": n_nodes * d * c_l**2, "C3": n_nodes * c_l**2}
    s_dense = graph.to_dense()
    z, rms_max = x.copy(), 0.0
    for _ in range(n_shifts):
        rms_max = max(rms_max, float(np.sqrt(np.mean(z**2))))
        z = s_dense @ z
    norm2 = float(np.sum(x**2))
    if sweep == "mu":
        bound = [consts["C1"] * v**2 * norm2 for v in values]
    elif sweep == "delta":
        bound = [consts["C2"] * v**2 * norm2 for v in values]
    else:
        bound = [consts["C3"] * (v * rms_max) ** 2 for v in values]
    return {
        "bound": [float(b) for b in bound],
        "C_L": c_l,
        **consts,
        "max_degree": d,
        "sum_abs_taps": float(np.sum(np.abs(taps))),
        "n_nodes": n_nodes,
        "n_shifts": n_shifts,
        "eps_abs_factor": rms_max,
    }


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
