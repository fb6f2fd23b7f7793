"""Topologies as edge lists in one canonical order: SBM, radius graphs, normalization.

A :class:`Graph` holds directed edges ``e = (senders[e] -> receivers[e])`` with shift weights
``weights[e] = [S]_{receiver, sender}`` (paper Sec. II: ``[S]_ij != 0`` iff node j is
connected to node i). The canonical order sorts edges by (receiver, sender); the channel's
draws follow it (see ``airgnn_mesh.channel``), so every process that holds the same graph
draws the same realization. A graph may be a disjoint union of per-sample graphs
(``node_group``), which is how time-varying topologies are batched.

A graph comes from an edge list (:meth:`Graph.from_edges`), a PyG-style ``edge_index``
(:meth:`Graph.from_edge_index`, row 0 the source j, row 1 the target i) or a dense shift
operator (:meth:`Graph.from_dense`). No graph holds a self-loop: over the air a node cannot
receive its own transmission (it is half-duplex), so the AirGSO sums the neighbours only and a
node's own value enters each filter as the k = 0 tap.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(eq=False)
class Graph:
    """Directed weighted graph in canonical edge order.

    Attributes:
        n_nodes: N.
        senders, receivers: (E,) int64 node indices, sorted by (receiver, sender).
        weights: (E,) float64 shift weights ``[S]_{receiver, sender}``.
        positions: optional (N, 2) node positions (km for source localization, m for
            flocking); used for path loss.
        node_group: optional (N,) int64 group of each node (disjoint union of graphs).
    """

    n_nodes: int
    senders: np.ndarray
    receivers: np.ndarray
    weights: np.ndarray
    positions: np.ndarray | None = None
    node_group: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_edges(
        cls,
        n_nodes: int,
        senders: Any,
        receivers: Any,
        weights: Any = None,
        positions: Any = None,
        node_group: Any = None,
    ) -> Graph:
        """Validate and sort edges into canonical order. Rejects self-loops and duplicates."""
        try:
            return cls._from_edges(n_nodes, senders, receivers, weights, positions, node_group)
        except (TypeError, OverflowError) as exc:  # odd types from a file or a frame: still a ValueError
            raise ValueError(f"graph arrays are malformed: {exc}") from None

    @classmethod
    def _from_edges(cls, n_nodes, senders, receivers, weights, positions, node_group) -> Graph:
        n_nodes = int(n_nodes)
        if not 1 <= n_nodes < 1 << 31:
            raise ValueError(f"n_nodes must be in [1, 2^31), got {n_nodes}")
        s = np.asarray(senders, dtype=np.int64).reshape(-1)
        r = np.asarray(receivers, dtype=np.int64).reshape(-1)
        if s.shape != r.shape:
            raise ValueError(f"senders and receivers differ in length: {s.shape[0]} vs {r.shape[0]}")
        w = np.ones(s.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape != s.shape:
            raise ValueError(f"weights has {w.shape[0]} entries for {s.shape[0]} edges")
        if s.size and (s.min() < 0 or r.min() < 0 or s.max() >= n_nodes or r.max() >= n_nodes):
            raise ValueError(f"edge endpoint out of range [0, {n_nodes})")
        if np.any(s == r):
            raise ValueError(self_loop_message(int(s[s == r][0])))
        if not np.all(np.isfinite(w)):
            raise ValueError("edge weights must be finite")
        order = np.lexsort((s, r))
        s, r, w = s[order], r[order], w[order]
        if s.size > 1:
            dup = (s[1:] == s[:-1]) & (r[1:] == r[:-1])
            if np.any(dup):
                i = int(np.argmax(dup))
                raise ValueError(f"duplicate edge {int(s[i])}->{int(r[i])} (merge parallel edges into one weight)")
        pos = None
        if positions is not None:
            pos = np.asarray(positions, dtype=np.float64)
            if pos.shape != (n_nodes, 2) or not np.all(np.isfinite(pos)):
                raise ValueError(f"positions must be finite with shape ({n_nodes}, 2), got {pos.shape}")
        grp = None
        if node_group is not None:
            grp = np.asarray(node_group, dtype=np.int64).reshape(-1)
            if grp.shape != (n_nodes,) or grp.min() < 0:
                raise ValueError(f"node_group must have shape ({n_nodes},) with entries >= 0")
            if np.unique(grp).size != grp.max() + 1:
                raise ValueError("node_group ids must be 0..G-1 with none empty")
        return cls(n_nodes, s, r, w, pos, grp)

    @classmethod
    def from_dense(cls, matrix: Any, positions: Any = None) -> Graph:
        """From a dense shift operator S (N, N): edge j -> i for every ``S[i, j] != 0``.

        Refuses a nonzero diagonal (a self-loop, see the module doc).

        Example:
            >>> Graph.from_dense([[0.0, 0.5], [0.5, 0.0]]).to_edge_index()[0].tolist()
            [[1, 0], [0, 1]]
        """
        m = np.asarray(matrix, dtype=np.float64)
        if m.ndim != 2 or m.shape[0] != m.shape[1]:
            raise ValueError(f"shift operator must be square, got shape {m.shape}")
        diag = np.flatnonzero(np.diag(m))
        if diag.size:
            raise ValueError(self_loop_message(int(diag[0]), f"S[{int(diag[0])}, {int(diag[0])}] != 0"))
        r, s = np.nonzero(m)
        return cls.from_edges(m.shape[0], s, r, m[r, s], positions)

    @classmethod
    def from_edge_index(cls, edge_index: Any, num_nodes: int, edge_weight: Any = None, positions: Any = None) -> Graph:
        """From a PyG-style ``edge_index`` (2, E): row 0 the source j, row 1 the target i (j -> i).

        ``edge_weight[e]`` is ``[S]_{i, j}`` of edge e (default 1: then normalize, see
        :meth:`normalized`). numpy arrays or torch tensors (any device; copied to numpy).

        Args:
            edge_index: (2, E) integers, each in [0, num_nodes).
            num_nodes: N.
            edge_weight: optional (E,) finite floats.
            positions: optional (N, 2) node positions (for path loss).
        Returns:
            the graph in canonical order (edges sorted by (target, source)).

        Example:
            >>> g = Graph.from_edge_index([[0, 1, 1, 2], [1, 0, 2, 1]], num_nodes=3).normalized()
            >>> g.n_edges, round(g.lambda_max(), 12)
            (4, 1.0)
        """
        ei = _numpy_of(edge_index)
        if ei.ndim != 2 or ei.shape[0] != 2:
            raise ValueError(f"edge_index must have shape (2, E), got {ei.shape}")
        if ei.size and ei.dtype.kind not in "iu":
            raise ValueError(f"edge_index must hold integers, got dtype {ei.dtype}")
        weight = None if edge_weight is None else _numpy_of(edge_weight)
        return cls.from_edges(num_nodes, ei[0], ei[1], weight, _numpy_of(positions))

    @classmethod
    def disjoint_union(cls, graphs: Sequence[Graph]) -> Graph:
        """One graph holding ``graphs`` side by side; ``node_group[i]`` is the index of its part."""
        offsets = np.cumsum([0] + [g.n_nodes for g in graphs])
        s = np.concatenate([g.senders + o for g, o in zip(graphs, offsets)])
        r = np.concatenate([g.receivers + o for g, o in zip(graphs, offsets)])
        w = np.concatenate([g.weights for g in graphs])
        pos = None
        if all(g.positions is not None for g in graphs):
            pos = np.concatenate([g.positions for g in graphs])
        grp = np.concatenate([np.full(g.n_nodes, k) for k, g in enumerate(graphs)])
        return cls.from_edges(int(offsets[-1]), s, r, w, pos, grp)

    # ---- views ---------------------------------------------------------------------------
    @property
    def n_edges(self) -> int:
        return int(self.senders.shape[0])

    @property
    def n_groups(self) -> int:
        return 1 if self.node_group is None else int(self.node_group.max()) + 1

    def group_sizes(self) -> np.ndarray:
        if self.node_group is None:
            return np.array([self.n_nodes], dtype=np.float64)
        return np.bincount(self.node_group, minlength=self.n_groups).astype(np.float64)

    def to_dense(self) -> np.ndarray:
        """Dense S, shape (N, N): ``S[receiver, sender] = weight``."""
        m = np.zeros((self.n_nodes, self.n_nodes))
        m[self.receivers, self.senders] = self.weights
        return m

    def to_edge_index(self) -> tuple[np.ndarray, np.ndarray]:
        """The edges as PyG's ``(edge_index, edge_weight)``: (2, E) int64 (row 0 source j, row 1
        target i) and (E,) float64 ``[S]_{i, j}``, in canonical order (sorted by target).
        ``torch.from_numpy`` turns either into a tensor."""
        return np.stack([self.senders, self.receivers]), self.weights.copy()

    def adjacency(self) -> np.ndarray:
        """0/1 adjacency, shape (N, N)."""
        m = np.zeros((self.n_nodes, self.n_nodes))
        m[self.receivers, self.senders] = 1.0
        return m

    def in_degrees(self) -> np.ndarray:
        return np.bincount(self.receivers, minlength=self.n_nodes)

    def in_neighbors(self, node: int) -> np.ndarray:
        """Senders whose frames node ``node`` receives, in canonical order."""
        return self.senders[self.receivers == node]

    def edge_lengths(self) -> np.ndarray:
        """(E,) Euclidean length of every edge, in the units of ``positions``."""
        if self.positions is None:
            raise ValueError("graph has no node positions")
        d = self.positions[self.receivers] - self.positions[self.senders]
        return np.sqrt((d * d).sum(1))

    def is_symmetric(self) -> bool:
        return bool(np.array_equal(self.to_dense(), self.to_dense().T))

    def reciprocal_index(self) -> np.ndarray:
        """(E,) for each edge j->i, the index of min(e, index of i->j): the shared draw."""
        key = self._cache.get("reciprocal_np")
        if key is not None:
            return key
        n = self.n_nodes
        keys = self.receivers * n + self.senders  # canonical order sorts by this key
        rev_keys = self.senders * n + self.receivers  # key of each edge's reverse
        pos = np.minimum(np.searchsorted(keys, rev_keys), max(self.n_edges - 1, 0))
        found = keys[pos] == rev_keys if self.n_edges else np.zeros(0, dtype=bool)
        if not np.all(found):
            e = int(np.argmin(found))
            raise ValueError(
                f"reciprocal fading needs a symmetric graph; edge {int(self.senders[e])}->"
                f"{int(self.receivers[e])} has no reverse"
            )
        out = np.minimum(np.arange(self.n_edges), pos).astype(np.int64)
        self._cache["reciprocal_np"] = out
        return out

    def receiver_segments(self) -> tuple[np.ndarray, np.ndarray]:
        """(receivers with in-edges, start index of each one's run) for ``np.add.reduceat``."""
        seg = self._cache.get("segments")
        if seg is None:
            starts = np.flatnonzero(np.r_[True, self.receivers[1:] != self.receivers[:-1]])
            seg = (self.receivers[starts], starts)
            self._cache["segments"] = seg
        return seg

    def receiver_ptr(self) -> np.ndarray:
        """(N + 1,) int64 CSR row pointers: receiver i's in-edges are ``ptr[i]:ptr[i + 1]`` (canonical order)."""
        return self.memo("receiver_ptr", lambda: np.r_[0, np.cumsum(self.in_degrees())].astype(np.int64))

    def block_csr(self, n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
        """CSR (row pointers, column indices) of ``n_blocks`` copies of S on the diagonal.

        Canonical edge order is CSR order (rows = receivers, columns = senders).
        """
        key = ("block_csr", n_blocks)
        got = self._cache.get(key)
        if got is None:
            counts = np.bincount(self.receivers, minlength=self.n_nodes)
            rows = np.tile(counts, n_blocks)
            crow = np.r_[0, np.cumsum(rows)].astype(np.int64)
            cols = (self.senders[None, :] + self.n_nodes * np.arange(n_blocks)[:, None]).reshape(-1)
            got = (crow, cols.astype(np.int64))
            self._cache[key] = got
        return got

    def memo(self, key: Any, make: Callable[[], np.ndarray]) -> np.ndarray:
        """A read-only array derived from this (immutable) graph, computed once per ``key``."""
        got = self._cache.get(key)
        if got is None:
            got = np.asarray(make())
            got.setflags(write=False)
            self._cache[key] = got
        return got

    def derived(self, key: Any, make: Callable[[], Any]) -> Any:
        """Any value derived from this (immutable) graph (a torch copy of one of its arrays, say),
        computed once per ``key``; this module itself stays numpy-only."""
        got = self._cache.get(key)
        if got is None:
            got = self._cache[key] = make()
        return got

    # ---- normalization -------------------------------------------------------------------
    def lambda_max(self) -> float:
        """Largest eigenvalue magnitude of S (symmetric: eigvalsh; else |eig|)."""
        m = self.to_dense()
        if np.allclose(m, m.T):
            vals = np.linalg.eigvalsh(m)
            return float(np.max(np.abs(vals)))
        return float(np.max(np.abs(np.linalg.eigvals(m))))

    def spectral_norm_bounds(self, n_iter: int = 30) -> tuple[float, float]:
        """Bounds ``(lower, upper)`` on the spectral norm ``||S||_2`` (largest singular value),
        from the edge list only (O(n_iter |E|), no dense matrix).

        ``lower``: the largest ``||S v||`` over ``n_iter`` power-iteration steps on ``S^T S`` from a
        fixed start ``v`` (``||v|| = 1``): a lower bound at every step, converging to ``||S||_2``.
        ``upper``: ``min(sqrt(||S||_1 ||S||_inf), ||S||_F)``. Cached per ``n_iter``.
        """
        return self.derived(("spectral_norm_bounds", int(n_iter)), lambda: self._spectral_norm_bounds(int(n_iter)))

    def _spectral_norm_bounds(self, n_iter: int) -> tuple[float, float]:
        if self.n_edges == 0:
            return 0.0, 0.0
        from scipy.sparse import csr_matrix

        n, w = self.n_nodes, self.weights
        row_sums = np.bincount(self.receivers, weights=np.abs(w), minlength=n)
        col_sums = np.bincount(self.senders, weights=np.abs(w), minlength=n)
        upper = min(float(np.sqrt(row_sums.max() * col_sums.max())), float(np.sqrt(np.sum(w * w))))
        crow = np.r_[0, np.cumsum(np.bincount(self.receivers, minlength=n))]
        s_op = csr_matrix((w, self.senders, crow), shape=(n, n))  # canonical order is CSR order
        s_t = s_op.T.tocsr()
        v = np.random.default_rng(0).uniform(0.5, 1.5, n)  # a local generator: no global state
        v /= np.linalg.norm(v)
        lower = 0.0
        for _ in range(n_iter):
            u = s_op @ v
            norm_u = float(np.linalg.norm(u))
            lower = max(lower, norm_u)
            v = s_t @ u  # S^T S v
            norm_v = float(np.linalg.norm(v))
            if norm_v == 0.0:
                break
            v /= norm_v
        return min(lower, upper), upper

    def normalized(self) -> Graph:
        """S / lambda_max(S) (paper Sec. VII-A: S = A / lambda_max(A))."""
        lam = self.lambda_max()
        if lam <= 0:
            raise ValueError("graph has no edges: lambda_max is 0")
        return Graph.from_edges(
            self.n_nodes, self.senders, self.receivers, self.weights / lam, self.positions, self.node_group
        )

    # ---- (de)serialization ---------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (for checkpoints and topology frames)."""
        out = {
            "n_nodes": np.array(self.n_nodes, dtype=np.int64),
            "senders": self.senders,
            "receivers": self.receivers,
            "weights": self.weights,
        }
        if self.positions is not None:
            out["positions"] = self.positions
        if self.node_group is not None:
            out["node_group"] = self.node_group
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any]) -> Graph:
        try:
            return cls.from_edges(
                int(np.asarray(arrays["n_nodes"])),
                arrays["senders"],
                arrays["receivers"],
                arrays["weights"],
                arrays.get("positions"),
                arrays.get("node_group"),
            )
        except KeyError as exc:
            raise ValueError(f"graph arrays lack {exc.args[0]!r}") from None
        except TypeError as exc:  # e.g. n_nodes not a scalar
            raise ValueError(f"graph arrays are malformed: {exc}") from None


def self_loop_message(node: int, what: str | None = None) -> str:
    """The one-line reason a self-loop is refused (see the module doc)."""
    return (
        f"self-loop on node {node}{f' ({what})' if what else ''}: a node cannot receive its own over-the-air "
        "transmission (half-duplex; the AirGSO sums neighbours only, and a node's own value enters each filter "
        "as the k = 0 tap): remove self-loops (PyG: torch_geometric.utils.remove_self_loops)"
    )


def _numpy_of(values: Any) -> Any:
    """A numpy view of a torch tensor (any device) or an array-like; None stays None (no torch import)."""
    if values is None:
        return None
    if hasattr(values, "detach") and hasattr(values, "cpu"):
        values = values.detach().cpu().numpy()
    return np.asarray(values)


# --------------------------------------------------------------------------------------------
# Generators
# --------------------------------------------------------------------------------------------
def is_connected(adjacency: np.ndarray) -> bool:
    """Whether the undirected graph of ``adjacency`` (N, N) is connected."""
    from scipy.sparse.csgraph import connected_components

    n_comp, _ = connected_components(adjacency != 0, directed=False)
    return n_comp == 1


def sbm_adjacency(
    rng: np.random.Generator, n_nodes: int, n_communities: int, p_in: float, p_out: float, max_tries: int = 100
) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric 0/1 SBM adjacency, connected, no self-loops (Sec. VII-A).

    Nodes are split into ``n_communities`` equal contiguous blocks. Redraws until connected.
    Returns (adjacency (N, N), community (N,)).
    """
    if n_nodes % n_communities:
        raise ValueError(f"n_nodes={n_nodes} is not a multiple of n_communities={n_communities}")
    for name, p in (("p_in", p_in), ("p_out", p_out)):
        if not 0 <= p <= 1:
            raise ValueError(f"{name} must be in [0, 1], got {p!r}")
    community = np.repeat(np.arange(n_communities), n_nodes // n_communities)
    prob = np.where(community[:, None] == community[None, :], p_in, p_out)
    for _ in range(max_tries):
        upper = np.triu(rng.random((n_nodes, n_nodes)) < prob, k=1)
        adj = (upper | upper.T).astype(np.float64)
        if is_connected(adj):
            return adj, community
    raise ValueError(f"no connected SBM graph in {max_tries} draws (p_in={p_in}, p_out={p_out})")


def radius_edges(positions: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges (both directions) between nodes closer than ``radius`` (flocking)."""
    d = positions[:, None, :] - positions[None, :, :]
    close = (d * d).sum(-1) < radius * radius
    np.fill_diagonal(close, False)
    r, s = np.nonzero(close)
    return s, r
