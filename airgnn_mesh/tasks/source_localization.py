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
* Node positions are uniform in a ``area_km x area_km`` square (paper: [-5 km, 5 km]^2); on
  the SBM they matter only when ``channel.path_loss = true``.

Graphs (``graph``): ``"sbm"``, the paper's (the default of every figure and preset), or
``"geometric"``, a wireless network at scale (:mod:`airgnn_mesh.geometric`): the nodes
uniform in the square, links within the radio range of the target ``mean_degree``, joined
into one component, ``S = A / lambda_max(A)`` from a sparse eigensolver. Its classes are
spatial regions: the ``n_communities`` k-means cells of the positions (of unequal sizes),
the source of a cell its node nearest the cell's centroid. Optional path loss from the
distances is the channel's own (``channel.path_loss = true``, distances in km).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometric import geometric_graph, spatial_cells
from ..graph import Graph, sbm_adjacency

GRAPHS = ("sbm", "geometric")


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
    graph: str = "sbm"  # "sbm" (the paper's) | "geometric" (links within radio range; module doc)
    mean_degree: float = 20.0  # geometric: the mean degree the radio range is chosen for

    def __post_init__(self) -> None:
        if self.graph not in GRAPHS:
            raise ValueError(f"data.graph must be one of {GRAPHS}, got {self.graph!r}")
        if self.n_nodes < 2 or self.n_communities < 2:
            raise ValueError(
                f"data.n_nodes and data.n_communities must be >= 2, got {self.n_nodes}, {self.n_communities}"
            )
        if self.graph == "geometric":
            if not 0 < self.mean_degree <= self.n_nodes - 1:
                raise ValueError(f"data.mean_degree must be in (0, n_nodes - 1], got {self.mean_degree!r}")
            if self.n_communities > self.n_nodes:
                raise ValueError(f"data.n_communities={self.n_communities} cells need at least as many nodes")
        elif self.n_nodes % self.n_communities:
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


def diffusion_table(graph: Graph, sources: np.ndarray, tau_max: int, sparse: bool = False) -> np.ndarray:
    """``S^tau delta_c`` for every source c and tau = 1..tau_max: shape (C, tau_max, N).

    ``sparse``: products with the edge list (scipy CSR) instead of a dense (N, N) S (large graphs)."""
    if sparse:
        from scipy.sparse import csr_matrix

        n = graph.n_nodes
        s_op = csr_matrix((graph.weights, graph.senders, graph.receiver_ptr()), shape=(n, n))
    else:
        s_op = graph.to_dense()
    v = np.zeros((graph.n_nodes, sources.shape[0]))
    v[sources, np.arange(sources.shape[0])] = 1.0
    out = np.empty((sources.shape[0], tau_max, graph.n_nodes))
    for t in range(tau_max):
        v = s_op @ v  # (N, C)
        out[:, t, :] = v.T
    return out


def make_graph(cfg: SourceLocalizationConfig, rng: np.random.Generator) -> tuple[Graph, np.ndarray, np.ndarray]:
    """(graph S, class of each node (N,), source of each class (C,)) of ``cfg.graph``, drawn from ``rng``."""
    if cfg.graph == "geometric":
        geo = geometric_graph(rng, cfg.n_nodes, cfg.area_km, cfg.mean_degree)
        graph = geo.graph.normalized(sparse=True)
        community, centroids = spatial_cells(rng, graph.positions, cfg.n_communities)
        sources = np.array(
            [
                (members := np.flatnonzero(community == c))[
                    np.argmin(np.linalg.norm(graph.positions[members] - centroids[c], axis=1))
                ]
                for c in range(cfg.n_communities)
            ]
        )
        return graph, community, sources
    adj, community = sbm_adjacency(rng, cfg.n_nodes, cfg.n_communities, cfg.p_in, cfg.p_out)
    positions = rng.uniform(-cfg.area_km / 2, cfg.area_km / 2, size=(cfg.n_nodes, 2))
    graph = Graph.from_dense(adj, positions=positions).normalized()
    sources = np.array([rng.choice(np.flatnonzero(community == c)) for c in range(cfg.n_communities)])
    return graph, community, sources


def make_data(cfg: SourceLocalizationConfig, seed: int) -> SourceLocalizationData:
    """Generate graph, sources, positions and splits from ``seed`` (deterministic).

    Graph and data use ``default_rng([seed, 0])``: the same seed always gives the same task.
    """
    rng = np.random.default_rng([int(seed), 0])
    graph, community, sources = make_graph(cfg, rng)
    table = diffusion_table(graph, sources, cfg.tau_max, sparse=cfg.graph == "geometric")  # (C, T, N)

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
