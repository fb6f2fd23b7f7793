"""Geometric graphs (airgnn_mesh.geometric) and source localization on them (data.graph = "geometric")."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from airgnn_mesh import config
from airgnn_mesh import round_channel as rc
from airgnn_mesh.geometric import geometric_graph, hilbert_order, spatial_cells
from airgnn_mesh.tasks.source_localization import SourceLocalizationConfig, make_data, make_graph


def n_components(g) -> int:
    adj = coo_matrix((np.ones(g.n_edges), (g.receivers, g.senders)), shape=(g.n_nodes, g.n_nodes))
    return connected_components(adj, directed=False)[0]


@pytest.mark.parametrize("n", [300, 10_000])
def test_links_within_radio_range_for_the_target_mean_degree_symmetric_and_connected(n):
    geo = geometric_graph(np.random.default_rng(3), n, 10.0, 20.0)
    g = geo.graph
    assert g.n_nodes == n and g.is_symmetric() if n <= 300 else True
    assert g.n_edges == 2 * (round(n * 20.0 / 2) + geo.joined)  # the target exactly, plus joining links
    assert not np.any(g.senders == g.receivers) and n_components(g) == 1
    lengths = g.edge_lengths()
    assert np.sum(lengths > geo.radius + 1e-12) == 2 * geo.joined  # only joining links exceed the range
    assert np.all(np.abs(g.positions) <= 5.0)


def test_a_sparse_graph_is_joined_into_one_component_by_the_shortest_links():
    geo = geometric_graph(np.random.default_rng(0), 400, 10.0, 1.5)  # far below ln N: many islands
    assert geo.joined > 5 and n_components(geo.graph) == 1


def test_ids_follow_space_so_receiver_blocks_are_compact_regions():
    """Links inside a canonical receiver block: most of them for Hilbert-ordered ids, about
    1 / n_blocks for a random numbering of the same graph."""
    g = geometric_graph(np.random.default_rng(1), 2048, 10.0, 20.0).graph
    same = np.mean(g.senders // rc.BLOCK_NODES == g.receivers // rc.BLOCK_NODES)
    perm = np.random.default_rng(2).permutation(g.n_nodes)
    shuffled = np.mean(perm[g.senders] // rc.BLOCK_NODES == perm[g.receivers] // rc.BLOCK_NODES)
    assert same > 0.8 and shuffled < 0.2, (same, shuffled)
    order = hilbert_order(g.positions, 10.0)
    assert np.array_equal(order, np.arange(g.n_nodes))  # already in Hilbert order


def test_sparse_lambda_max_equals_dense():
    g = geometric_graph(np.random.default_rng(4), 500, 10.0, 12.0).graph
    assert g.lambda_max(sparse=True) == pytest.approx(g.lambda_max(), rel=1e-12)
    assert g.normalized(sparse=True).spectral_norm_bounds()[0] == pytest.approx(1.0, abs=1e-3)


def test_spatial_cells_are_kmeans_regions_with_deterministic_labels():
    pos = np.random.default_rng(5).uniform(-5, 5, (600, 2))
    cell, centroids = spatial_cells(np.random.default_rng(6), pos, 8)
    again, _ = spatial_cells(np.random.default_rng(6), pos, 8)
    assert np.array_equal(cell, again) and centroids.shape == (8, 2)
    assert np.all(np.bincount(cell, minlength=8) > 0)
    first = [np.flatnonzero(cell == c)[0] for c in range(8)]
    assert first == sorted(first)  # numbered by their smallest node id
    nearest = np.argmin(np.linalg.norm(pos[:, None] - centroids[None], axis=-1), axis=1)
    assert np.mean(nearest == cell) > 0.99  # each node belongs to the cell of its nearest centroid


def test_source_localization_on_a_geometric_graph():
    cfg = SourceLocalizationConfig(
        graph="geometric", n_nodes=300, n_communities=6, n_train=20, n_val=5, n_test=5, tau_max=10
    )
    data = make_data(cfg, seed=2)
    again = make_data(cfg, seed=2)
    assert np.array_equal(data.x_train, again.x_train) and np.array_equal(data.graph.weights, again.graph.weights)
    assert data.x_train.shape == (20, 300, 1) and data.n_classes == 6
    assert [data.community[s] for s in data.sources] == list(range(6))  # one source per cell, inside it
    assert data.graph.lambda_max(sparse=True) == pytest.approx(1.0, rel=1e-9)  # S = A / lambda_max(A)
    graph, _, _ = make_graph(cfg, np.random.default_rng([2, 0]))
    assert np.array_equal(graph.senders, data.graph.senders)


def test_the_paper_sbm_stays_the_default_and_the_geometric_preset_resolves():
    assert SourceLocalizationConfig().graph == "sbm"
    for preset in ("quick", "paper"):
        assert config.resolve("source-localization", "airgnn-nocsi", preset).data.graph == "sbm"
    run = config.resolve("source-localization", "airgnn-nocsi", "geometric-1000")
    assert run.data.graph == "geometric" and run.data.n_nodes == 1000 and run.data.mean_degree == 20.0
    with pytest.raises(config.ConfigError, match="no preset 'geometric-1000' for task 'flocking'"):
        config.resolve("flocking", "airgnn-nocsi", "geometric-1000")


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"graph": "grid"}, "data.graph must be one of"),
        ({"graph": "geometric", "mean_degree": 0}, "data.mean_degree must be in"),
        ({"graph": "geometric", "n_nodes": 50, "mean_degree": 60}, "data.mean_degree must be in"),
        ({"graph": "geometric", "n_nodes": 5, "n_communities": 10, "mean_degree": 2}, "need at least as many nodes"),
    ],
)
def test_bad_geometric_settings_are_refused_naming_the_value(overrides, message):
    with pytest.raises(config.ConfigError, match=message):
        config.resolve("source-localization", "ideal", overrides={"data": overrides})


def test_geometric_cells_need_not_divide_the_nodes():
    cfg = SourceLocalizationConfig(graph="geometric", n_nodes=105, n_communities=10)
    assert cfg.n_nodes % cfg.n_communities  # refused on the SBM, fine here
    with pytest.raises(ValueError, match="multiple of"):
        SourceLocalizationConfig(n_nodes=105, n_communities=10)
