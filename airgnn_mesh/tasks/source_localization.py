"""Decentralized source localization (paper Sec. VII-A).

A signal starts as a Kronecker delta at one of C source nodes (one per community of an SBM
graph) and diffuses for tau steps: ``x = S^tau delta_c + n`` with ``S = A / lambda_max(A)``,
tau uniform in {tau_min..tau_max}, n zero-mean Gaussian with std ``noise_std``. Every node
must tell the source community from what the AirGNN gives it (per-node readout).

Choices where the paper is silent (all config fields):

* ``noise_std = 1e-3``. With S = A / lambda_max the diffused signal collapses onto the leading
  eigenvector within a few steps (the second eigenvalue is ~0.35 of the first), so most samples
  differ only by a per-source scale of about 1e-2 per node; noise much above 1e-3 buries it
  (docs/model.md, "The source-localization ceiling"). The ideal GNN's accuracy at this noise is
  our ceiling.
* ``normalize_input = true``: every node multiplies its raw value by one constant,
  1 / rms of the training inputs (raw values are ~1e-2 and train slowly otherwise). The
  constant is shipped with the weights; the operation is local to each node.
* Node positions are uniform in a ``area_km x area_km`` square (paper: [-5 km, 5 km]^2); they
  matter only when ``channel.path_loss = true``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..graph import Graph, sbm_adjacency


@dataclass(frozen=True)
class SourceLocalizationConfig:
    """Data of the source-localization task."""

    n_nodes: int = 100  # paper: 100 (Fig. 6c sweeps it)
    n_communities: int = 10  # paper: 10 communities, one source each
    p_in: float = 0.8  # intra-community edge probability (paper)
    p_out: float = 0.2  # inter-community edge probability (paper)
    n_train: int = 10_000  # paper: 1e4 / 2.5e3 / 2.5e3
    n_val: int = 2_500
    n_test: int = 2_500
    tau_min: int = 1  # diffusion time uniform in {tau_min..tau_max} (paper: 1..100)
    tau_max: int = 100
    noise_std: float = 1e-3  # data noise (paper silent; see the module docstring)
    area_km: float = 10.0  # side of the square holding the nodes (paper: 10 km)
    normalize_input: bool = True  # scale inputs by 1 / rms(train inputs), a local constant

    def __post_init__(self) -> None:
        if self.n_nodes < 2 or self.n_communities < 2:
            raise ValueError(
                f"data.n_nodes and data.n_communities must be >= 2, got {self.n_nodes}, {self.n_communities}"
            )
        if self.n_nodes % self.n_communities:
            raise ValueError(
                f"data.n_nodes={self.n_nodes} must be a multiple of data.n_communities={self.n_communities}"
            )
        if min(self.n_train, self.n_val, self.n_test) < 1:
            raise ValueError("data.n_train, n_val and n_test must be >= 1")
        if not 1 <= self.tau_min <= self.tau_max:
            raise ValueError(
                f"data.tau_min/tau_max must satisfy 1 <= tau_min <= tau_max, got {self.tau_min}, {self.tau_max}"
            )
        if not self.noise_std >= 0:
            raise ValueError(f"data.noise_std must be >= 0, got {self.noise_std!r}")
        if not self.area_km > 0:
            raise ValueError(f"data.area_km must be > 0, got {self.area_km!r}")


@dataclass
class SourceLocalizationData:
    """A generated instance: graph, sources and the three splits.

    Shapes: ``x_*`` (M, N, 1) raw node values; ``y_*`` (M,) source community in 0..C-1.
    """

    graph: Graph
    community: np.ndarray  # (N,) community of each node
    sources: np.ndarray  # (C,) source node of each community
    x_train: np.ndarray
    y_train: np.ndarray
    x_val: np.ndarray
    y_val: np.ndarray
    x_test: np.ndarray
    y_test: np.ndarray

    @property
    def n_classes(self) -> int:
        return int(self.sources.shape[0])

    def input_scale(self) -> float:
        """1 / rms of the training inputs."""
        return float(1.0 / np.sqrt(np.mean(self.x_train**2)))


def diffusion_table(graph: Graph, sources: np.ndarray, tau_max: int) -> np.ndarray:
    """``S^tau delta_c`` for every source c and tau = 1..tau_max: shape (C, tau_max, N)."""
    s_dense = graph.to_dense()
    v = np.zeros((graph.n_nodes, sources.shape[0]))
    v[sources, np.arange(sources.shape[0])] = 1.0
    out = np.empty((sources.shape[0], tau_max, graph.n_nodes))
    for t in range(tau_max):
        v = s_dense @ v  # (N, C)
        out[:, t, :] = v.T
    return out


def make_data(cfg: SourceLocalizationConfig, seed: int) -> SourceLocalizationData:
    """Generate graph, sources, positions and splits from ``seed`` (deterministic).

    Graph and data use ``default_rng([seed, 0])``: the same seed always gives the same task.
    """
    rng = np.random.default_rng([int(seed), 0])
    adj, community = sbm_adjacency(rng, cfg.n_nodes, cfg.n_communities, cfg.p_in, cfg.p_out)
    positions = rng.uniform(-cfg.area_km / 2, cfg.area_km / 2, size=(cfg.n_nodes, 2))
    graph = Graph.from_dense(adj, positions=positions).normalized()
    sources = np.array([rng.choice(np.flatnonzero(community == c)) for c in range(cfg.n_communities)])
    table = diffusion_table(graph, sources, cfg.tau_max)  # (C, T, N)

    def split(m: int) -> tuple[np.ndarray, np.ndarray]:
        label = rng.integers(0, cfg.n_communities, size=m)
        tau = rng.integers(cfg.tau_min, cfg.tau_max + 1, size=m)
        x = table[label, tau - 1] + cfg.noise_std * rng.standard_normal((m, cfg.n_nodes))
        return x[:, :, None], label  # (M, N, 1), (M,)

    x_tr, y_tr = split(cfg.n_train)
    x_va, y_va = split(cfg.n_val)
    x_te, y_te = split(cfg.n_test)
    return SourceLocalizationData(graph, community, sources, x_tr, y_tr, x_va, y_va, x_te, y_te)


def per_node_accuracy(logits: np.ndarray, labels: np.ndarray) -> float:
    """Mean over samples and nodes of ``argmax_c logits[m, i, c] == labels[m]``.

    Every node decides alone from its own readout. logits (M, N, C), labels (M,).
    """
    return float(np.mean(np.argmax(logits, axis=-1) == labels[:, None]))


def majority_accuracy(logits: np.ndarray, labels: np.ndarray) -> float:
    """Accuracy of the majority vote of the nodes' decisions (ties: lowest class)."""
    decisions = np.argmax(logits, axis=-1)  # (M, N)
    n_classes = logits.shape[-1]
    votes = np.zeros((decisions.shape[0], n_classes), dtype=np.int64)
    np.add.at(votes, (np.arange(decisions.shape[0])[:, None], decisions), 1)
    return float(np.mean(np.argmax(votes, axis=1) == labels))


def bayes_optimal_accuracy(data: SourceLocalizationData, noise_std: float, tau_min: int, tau_max: int) -> float:
    """Accuracy of the Bayes-optimal *centralized* classifier on ``data``'s test split.

    Knows every node's value, the graph, the sources and the noise: the posterior of class c
    is proportional to ``sum_tau N(x; S^tau delta_c, noise_std^2 I)`` over the uniform tau
    (uniform class prior). No decentralized classifier can beat it: it is the task's ceiling.
    """
    from scipy.special import logsumexp

    if not noise_std > 0:
        raise ValueError(f"noise_std must be > 0 for a likelihood, got {noise_std!r}")
    table = diffusion_table(data.graph, data.sources, tau_max)[:, tau_min - 1 :]  # (C, T, N)
    x = data.x_test[:, :, 0]  # (M, N)
    correct = 0
    for start in range(0, x.shape[0], 250):
        xb = x[start : start + 250]
        sq = ((xb[:, None, None, :] - table[None]) ** 2).sum(-1)  # (M, C, T)
        log_lik = logsumexp(-sq / (2 * noise_std**2), axis=2)  # (M, C)
        correct += int(np.sum(np.argmax(log_lik, axis=1) == data.y_test[start : start + 250]))
    return correct / x.shape[0]
