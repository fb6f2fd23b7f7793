"""Shared fixtures of the core tests (mesh tests keep theirs in mesh_fixtures.py)."""

from __future__ import annotations

import numpy as np
import pytest

from airgnn_mesh.graph import Graph, sbm_adjacency


@pytest.fixture
def small_graph() -> Graph:
    """A connected 12-node SBM graph, S = A / lambda_max, with positions in a 10 x 10 square."""
    rng = np.random.default_rng(123)
    adj, _ = sbm_adjacency(rng, 12, 3, 0.8, 0.3)
    pos = rng.uniform(-5, 5, size=(12, 2))
    return Graph.from_dense(adj, positions=pos).normalized()


@pytest.fixture
def four_node_graph() -> Graph:
    """Path 0-1-2-3 plus edge 1-3, unit weights (hand-computable)."""
    edges = [(0, 1), (1, 2), (2, 3), (1, 3)]
    s = [a for a, b in edges] + [b for a, b in edges]
    r = [b for a, b in edges] + [a for a, b in edges]
    return Graph.from_edges(4, s, r, np.ones(len(s)), positions=[[0, 0], [1, 0], [2, 0], [2, 1]])
