"""Shared fixtures of the tests.

The helpers the tests call directly (a tiny float64 model, checkpointed run directories,
inputs, process clean-up, a running mesh) live in ``mesh_fixtures.py``; the fixtures built on
them are here, so every test module gets them without an import.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from mesh_fixtures import ZenohMesh, assert_no_process_left, make_run_dir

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


@pytest.fixture
def zenoh_meshes(tmp_path):
    """``start(name, run_dir=None, n_nodes=12, **spec_kw)``: a running :class:`ZenohMesh` (spec
    keywords as ``MeshSpec``'s) of ``run_dir``, default a fresh 12-node no-CSI run in
    ``tmp_path/name``. Every mesh started is stopped when the test ends, failed or not, and
    none of its processes may be left."""
    started: list[ZenohMesh] = []

    def start(name: str, run_dir=None, n_nodes: int = 12, **spec_kw) -> ZenohMesh:
        run_dir = make_run_dir(tmp_path / name, "nocsi") if run_dir is None else run_dir
        zm = ZenohMesh(run_dir, n_nodes, mesh=name, **spec_kw)
        started.append(zm)
        return zm

    yield start
    for zm in started:
        assert_no_process_left(zm.close())


@pytest.fixture
def draw_pool():
    """The executor an emulator core's RoundDraws draws on (the emulator service's, in a process)."""
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="test-draws") as pool:
        yield pool
