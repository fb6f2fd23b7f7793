"""Which channel-emulator shard owns which nodes (``mesh up --emulators E``).

A shard *owns* a set of nodes: it collects their transmissions, sends them their rx, and tells
the other shards what they sent (docs/mesh.md, "Sharded channel emulation"). Ownership only
moves load and locality around, never a number: every shard computes its receivers' rows from
the same full round. The partition is:

* **balanced**: shard sizes differ by at most one node;
* **neighbours together, little drawn twice**: three candidates are made --

  * *id ranges*: E consecutive ranges of node ids. The channel is keyed and drawn per block of
    256 consecutive ids (:mod:`airgnn_mesh.round_channel`) and a shard draws every block its
    receivers touch, so ranges draw least; geometric graphs number their nodes in a spatial
    order, which makes the ranges compact regions too;
  * *spatial cells* (when the graph has positions): recursive coordinate bisection, each cut
    along the longer side of the cell at the node count that keeps the shards balanced;
  * *bandwidth-reducing order*: the nodes in reverse Cuthill-McKee order
    (``scipy.sparse.csgraph.reverse_cuthill_mckee`` on the symmetrized graph), cut into E
    consecutive blocks;

  and the one kept draws the fewest edges in its busiest shard (:func:`drawn_edges`), then
  cuts the fewest edges (:func:`cut_edges`), then comes first in that list;

* **deterministic**: a function of (graph, E) only, so every process of a mesh (each shard,
  the launcher that groups node hosts by shard, the driver that judges per shard) computes the
  same one.

numpy and scipy only; no I/O.
"""

from __future__ import annotations

import numpy as np

from ... import round_channel as rc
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


def id_ranges(graph: Graph, n_shards: int) -> list[np.ndarray]:
    """E balanced ranges of consecutive node ids."""
    bounds = np.cumsum([0, *block_sizes(graph.n_nodes, n_shards)])
    return [np.arange(a, b, dtype=np.int64) for a, b in zip(bounds[:-1], bounds[1:])]


def drawn_edges(graph: Graph, blocks: list[np.ndarray]) -> int:
    """The most edges any shard draws a realization for per round: the in-edges of every
    receiver block (256 consecutive ids) its nodes touch."""
    per_block = np.bincount(graph.receivers // rc.BLOCK_NODES, minlength=rc.n_blocks(graph.n_nodes))
    return max(int(per_block[rc.blocks_of(nodes)].sum()) for nodes in blocks)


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
    candidates = [id_ranges(graph, n_shards)]
    if graph.positions is not None:
        candidates.append(spatial_blocks(graph, n_shards))
    candidates.append(rcm_blocks(graph, n_shards))
    # min keeps the first of ties
    best = min(candidates, key=lambda blocks: (drawn_edges(graph, blocks), cut_edges(graph, blocks)))
    for b in best:
        b.setflags(write=False)
    return best
