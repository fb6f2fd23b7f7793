"""Random geometric graphs: wireless networks at scale (nodes in an area, links within radio range).

A node can hear another when it is within the radio range r; with nodes uniform in a square of
side a, the mean degree is about ``pi r^2 (N - 1) / a^2`` -- constant when the area grows with
N, so |E| grows linearly in N (the paper's SBM has mean degree about 0.26 N: |E| grows as N^2,
which no wireless network does). :func:`geometric_graph`:

* positions uniform in ``[-a/2, a/2]^2`` (km for source localization), the node ids then
  numbered along a Hilbert curve (:func:`hilbert_order`): consecutive ids are neighbours in
  space, so any contiguous range of ids -- a canonical receiver block of the channel
  emulator (:mod:`airgnn_mesh.round_channel`), a shard, a node host -- is a compact region
  and most of its links stay inside it;
* the radius is chosen so that the mean degree is the target exactly: r is the distance of the
  ``round(N d / 2)``-th closest pair (scipy's cKDTree lists the pairs within a trial radius);
  links are symmetric (j hears i iff i hears j), no self-loops;
* connectivity: a node (or an island of nodes) with no path to the largest component is
  joined to it by one link, the shortest between the two (its radio would reach that far at a
  higher power); how many such links were added is reported (``joined``). Isolated nodes are
  rare at the degrees used here (about 20, far above the connectivity threshold ln N) and
  occur at the square's corners.

Built from the edge list only (cKDTree O(N log N), a sparse eigensolver for lambda_max in
:meth:`Graph.normalized`), so a 10,000-node graph takes seconds (docs/benchmarks.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .graph import Graph

HILBERT_BITS = 16  # grid of 2^16 x 2^16 cells for the Hilbert order (cells far below any radio range)


@dataclass
class GeometricGraph:
    """A drawn geometric graph: 0/1 symmetric adjacency as a :class:`Graph` (positions attached),
    the radio range, and the number of links added to connect it."""

    graph: Graph
    radius: float
    joined: int


def hilbert_order(positions: np.ndarray, side: float) -> np.ndarray:
    """The permutation (int64) that sorts points of ``[-side/2, side/2]^2`` along a Hilbert curve."""
    n_cells = 1 << HILBERT_BITS
    cell = np.clip(((positions / side + 0.5) * n_cells).astype(np.int64), 0, n_cells - 1)
    x, y = cell[:, 0].copy(), cell[:, 1].copy()
    d = np.zeros(positions.shape[0], dtype=np.int64)
    s = n_cells >> 1
    while s > 0:  # the classic xy -> d conversion, one bit per step, vectorized over the points
        rx = (x & s) > 0
        ry = (y & s) > 0
        d += s * s * ((3 * rx.astype(np.int64)) ^ ry.astype(np.int64))
        flip = ~ry & rx
        x = np.where(flip, n_cells - 1 - x, x)
        y = np.where(flip, n_cells - 1 - y, y)
        swap = ~ry
        x, y = np.where(swap, y, x), np.where(swap, x, y)
        s >>= 1
    return np.argsort(d, kind="stable")


def _pairs_for_degree(positions: np.ndarray, side: float, mean_degree: float) -> tuple[np.ndarray, float]:
    """(pairs (M, 2) with i < j, radius): the M = round(N d / 2) closest pairs of points."""
    from scipy.spatial import cKDTree

    n = positions.shape[0]
    want = int(round(n * mean_degree / 2.0))
    if not 1 <= want <= n * (n - 1) // 2:
        raise ValueError(f"data.mean_degree={mean_degree!r} is not reachable with {n} nodes (0 < d <= N - 1)")
    tree = cKDTree(positions)
    trial = side * np.sqrt(mean_degree / (np.pi * max(n - 1, 1))) * 1.2  # plus a margin for the square's edges
    while True:
        pairs = tree.query_pairs(trial, output_type="ndarray")
        if pairs.shape[0] >= want or trial > 2 * side:
            break
        trial *= 1.25
    dist = np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)
    order = np.argsort(dist, kind="stable")[:want]
    return pairs[order], float(dist[order[-1]])


def _join_components(positions: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Links (K, 2) that join every component to the largest one (the shortest link each)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = positions.shape[0]
    adj = coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    n_comp, label = connected_components(adj, directed=False)
    if n_comp == 1:
        return np.zeros((0, 2), dtype=np.int64)
    giant = int(np.argmax(np.bincount(label)))
    giant_nodes = np.flatnonzero(label == giant)
    tree = cKDTree(positions[giant_nodes])
    links = []
    for comp in range(n_comp):
        if comp == giant:
            continue
        members = np.flatnonzero(label == comp)
        dist, nearest = tree.query(positions[members])
        k = int(np.argmin(dist))
        links.append((int(members[k]), int(giant_nodes[nearest[k]])))
    return np.array(links, dtype=np.int64)


def geometric_graph(rng: np.random.Generator, n_nodes: int, side: float, mean_degree: float) -> GeometricGraph:
    """Nodes uniform in the square of ``side`` (Hilbert-ordered ids), links within the radius of
    ``mean_degree``, joined into one component (module doc). Draws ``n_nodes x 2`` uniforms from ``rng``."""
    if n_nodes < 2:
        raise ValueError(f"a geometric graph needs >= 2 nodes, got {n_nodes}")
    positions = rng.uniform(-side / 2.0, side / 2.0, size=(n_nodes, 2))
    positions = positions[hilbert_order(positions, side)]
    pairs, radius = _pairs_for_degree(positions, side, mean_degree)
    extra = _join_components(positions, pairs)
    links = np.concatenate([pairs, extra]) if extra.size else pairs
    senders = np.concatenate([links[:, 0], links[:, 1]])
    receivers = np.concatenate([links[:, 1], links[:, 0]])
    graph = Graph.from_edges(n_nodes, senders, receivers, positions=positions)
    return GeometricGraph(graph, radius, int(extra.shape[0]))


def spatial_cells(rng: np.random.Generator, positions: np.ndarray, n_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """k-means cells of the positions: (cell of each node (N,) int64, centroids (C, 2)).

    X, relabelled so that cells are
        numbered by their smallest node id (deterministic labels). A cell left empty is an error
        (too many cells for the nodes)."""
    from scipy.cluster.vq import kmeans2

    if not 2 <= n_cells <= positions.shape[0]:
        raise ValueError(f"data.n_communities={n_cells} spatial cells need 2 <= C <= N={positions.shape[0]}")
    centroids, label = kmeans2(positions, n_cells, iter=100, minit="++", seed=rng)
    counts = np.bincount(label, minlength=n_cells)
    if np.any(counts == 0):
        raise ValueError(f"k-means left a spatial cell empty ({n_cells} cells for {positions.shape[0]} nodes)")
    first = np.array([np.flatnonzero(label == c)[0] for c in range(n_cells)])
    order = np.argsort(first)  # new label k = old cell order[k]
    relabel = np.empty(n_cells, dtype=np.int64)
    relabel[order] = np.arange(n_cells)
    return relabel[label].astype(np.int64), centroids[order]
