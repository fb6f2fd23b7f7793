"""Graphs (airgnn_mesh/graph.py): ``Graph.from_edges`` / ``from_arrays`` on fuzzed input raise only
ValueError, and what they accept is a valid graph.

Strategies in fuzz_strategies.py, which says how the fuzzing works.
"""

from __future__ import annotations

import numpy as np
from fuzz_strategies import FUZZ, N_CASES, graph_value, ignore_runtime_warnings
from hypothesis import given, settings
from hypothesis import strategies as st

from airgnn_mesh.graph import Graph

pytestmark = ignore_runtime_warnings

edge_ids = st.lists(
    st.one_of(st.integers(-2, 9), st.sampled_from([1.5, float("nan"), "3", None, 1 << 70])), max_size=10
)


@settings(max_examples=N_CASES["graph_from_edges"], **FUZZ)
@given(
    st.one_of(st.integers(-1, 10), st.sampled_from([0.5, "4", None, float("nan"), [3], 1 << 70])),
    edge_ids,
    edge_ids,
    st.one_of(st.none(), st.lists(st.floats(), max_size=10)),
    st.one_of(st.none(), st.lists(st.lists(st.floats(), min_size=2, max_size=2), max_size=10)),
    st.one_of(st.none(), st.lists(st.integers(-1, 4), max_size=10)),
)
def test_graph_from_edges_only_value_errors(n, s, r, w, pos, grp):
    try:
        g = Graph.from_edges(n, s, r, w, pos, grp)
    except ValueError:
        return
    assert g.senders.shape == g.receivers.shape == g.weights.shape
    assert np.all(g.senders != g.receivers) and np.all(g.receivers[:-1] <= g.receivers[1:])
    assert Graph.from_arrays(g.to_arrays()).n_edges == g.n_edges


@settings(max_examples=N_CASES["graph_from_arrays"], **FUZZ)
@given(
    st.dictionaries(
        st.sampled_from(["n_nodes", "senders", "receivers", "weights", "positions", "node_group"]),
        st.one_of(graph_value, st.just(np.array(["x"])), st.just(np.zeros((2, 2, 2)))),
        max_size=6,
    )
)
def test_graph_from_arrays_only_value_errors(arrays):
    try:
        Graph.from_arrays(arrays)
    except ValueError:
        pass
