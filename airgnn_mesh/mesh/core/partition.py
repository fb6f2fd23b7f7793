"""Which channel-emulator shard owns which nodes (``mesh up --emulators E``).

A shard *owns* a set of nodes: it collects their transmissions, sends them their rx, and tells
the other shards what they sent (docs/mesh.md, "Sharded channel emulation"). Ownership only
moves load and locality around, never a number: every shard computes its receivers' rows from
the same full round. The partition is:

* **balanced**: shard sizes differ by at most one node;
* **neighbours together**: two candidates are made and the one that cuts fewer edges is kept
  (ties: the spatial one) --

  * *spatial cells* (when the graph has positions): recursive coordinate bisection, each cut
    along the longer side of the cell at the node count that keeps the shards balanced;
  * *bandwidth-reducing order*: the nodes in reverse Cuthill-McKee order
    (``scipy.sparse.csgraph.reverse_cuthill_mckee`` on the symmetrized graph), cut into E
    consecutive blocks;

* **deterministic**: a function of (graph, E) only, so every process of a mesh (each shard,
  the launcher that groups node hosts by shard, the driver that judges per shard) computes the
  same one.

numpy and scipy only; no I/O.
"""

from __future__ import annotations

import numpy as np

from ...graph import Graph

MAX_SHARDS = 64  # emulator shards of one mesh, at most


def block_sizes(n: int, parts: int) -> list[int]:
    """``parts`` sizes that sum to ``n`` and differ by at most one (the larger first)."""
    base, extra = divmod(int(n), int(parts))
    return [base + (1 if i < extra else 0) for i in range(parts)]


def _check(graph: Graph, n_shards: int) -> None:
    if not 1 <= n_shards <= min(MAX_SHARDS, graph.n_nodes):
        raise ValueError(
            f"--emulators must be in 1..{min(MAX_SHARDS, graph.n_nodes)} for a graph of {graph.n_nodes} nodes, "
            f"got {n_shards}"
        )


def rcm_blocks(graph: Graph, n_shards: int) -> list[np.ndarray]:
    """The reverse Cuthill-McKee order of the (symmetrized) graph cut into balanced blocks."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    n = graph.n_nodes
    ones = np.ones(2 * graph.n_edges)
    rows = np.concatenate([graph.receivers, graph.senders])
    cols = np.concatenate([graph.senders, graph.receivers])
    order = np.asarray(reverse_cuthill_mckee(csr_matrix((ones, (rows, cols)), shape=(n, n)), symmetric_mode=True))
    bounds = np.cumsum([0, *block_sizes(n, n_shards)])
    return [np.sort(order[a:b]).astype(np.int64) for a, b in zip(bounds[:-1], bounds[1:])]


def spatial_blocks(graph: Graph, n_shards: int) -> list[np.ndarray]:
    """Recursive coordinate bisection of the node positions into balanced cells."""
    pos = np.asarray(graph.positions, dtype=np.float64)
    out: list[np.ndarray] = []

    def split(nodes: np.ndarray, parts: int) -> None:
        if parts == 1:
            out.append(np.sort(nodes).astype(np.int64))
            return
        left_parts = parts // 2
        sizes = block_sizes(len(nodes), parts)
        n_left = sum(sizes[:left_parts])
        span = pos[nodes].max(axis=0) - pos[nodes].min(axis=0)
        axis = int(np.argmax(span))
        order = nodes[np.lexsort((nodes, pos[nodes, axis]))]  # by coordinate, ties by id: deterministic
        split(order[:n_left], left_parts)
        split(order[n_left:], parts - left_parts)

    split(np.arange(graph.n_nodes), n_shards)
    return out


def cut_edges(graph: Graph, blocks: list[np.ndarray]) -> int:
    """Edges whose sender and receiver are owned by different shards."""
    owner = shard_of(blocks, graph.n_nodes)
    return int(np.count_nonzero(owner[graph.senders] != owner[graph.receivers]))


def shard_of(blocks: list[np.ndarray], n_nodes: int) -> np.ndarray:
    """(N,) int64: the shard that owns each node."""
    owner = np.full(n_nodes, -1, dtype=np.int64)
    for s, nodes in enumerate(blocks):
        owner[nodes] = s
    return owner


def partition(graph: Graph, n_shards: int) -> list[np.ndarray]:
    """The nodes each of ``n_shards`` shards owns (sorted int64 arrays; see the module doc).

    ValueError naming ``--emulators`` when ``n_shards`` is not in 1..min(64, N)."""
    _check(graph, n_shards)
    if n_shards == 1:
        return [np.arange(graph.n_nodes)]
    return list(graph.derived(("partition", int(n_shards)), lambda: tuple(_best(graph, n_shards))))


def _best(graph: Graph, n_shards: int) -> list[np.ndarray]:
    candidates = []
    if graph.positions is not None:
        candidates.append(spatial_blocks(graph, n_shards))
    candidates.append(rcm_blocks(graph, n_shards))
    best = min(candidates, key=lambda blocks: cut_edges(graph, blocks))  # min keeps the first of ties
    for b in best:
        b.setflags(write=False)
    return best
