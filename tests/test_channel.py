"""Channel model: Rayleigh moments, rho and P0 against Monte Carlo, the Appendix lemma, apply.

Statistical tests state their sample size and tolerance (in standard errors where the
estimator's standard error is known).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from airgnn_mesh import channel as ch
from airgnn_mesh.filters import realization_to_torch
from airgnn_mesh.graph import Graph

INF = math.inf


# ---- rho and P0 ------------------------------------------------------------------------------
def test_non_truncation_probability_formula_scalar_and_array():
    assert ch.non_truncation_probability(0.5, 1.0) == pytest.approx(math.exp(-0.25))
    rho = ch.non_truncation_probability(0.5, np.array([0.5, 1.0, 1.5]))
    assert isinstance(rho, np.ndarray) and rho.shape == (3,)
    np.testing.assert_allclose(rho, np.exp(-0.5 / (2 * np.array([0.5, 1.0, 1.5]) ** 2)))
    assert ch.non_truncation_probability(0.0, 2.0) == 1.0


def test_power_scale_formula_and_arrays():
    from scipy.special import exp1

    assert ch.power_scale(0.5, 1.0) == pytest.approx(2.0 / exp1(0.25))
    assert ch.power_scale(0.5, 1.0, power=3.0) == pytest.approx(3 * 2.0 / exp1(0.25))
    betas = np.array([0.5, 1.0, 1.5])
    np.testing.assert_allclose(ch.power_scale(0.5, betas), 2 * betas**2 / exp1(0.5 / (2 * betas**2)))
    assert ch.power_scale(0.0, 1.0) == 0.0  # inverting deep fades needs unbounded power


@pytest.mark.parametrize("fn", [ch.non_truncation_probability, ch.power_scale])
@pytest.mark.parametrize(
    "gamma,beta,bad", [(-0.1, 1.0, "-0.1"), (0.5, 0.0, "0.0"), (0.5, -2.0, "-2.0"), (0.5, np.array([1.0, -1.0]), "-1.")]
)
def test_rejects_bad_gamma_or_beta_naming_the_value(fn, gamma, beta, bad):
    with pytest.raises(ValueError, match="gamma" if np.ndim(gamma) == 0 and gamma < 0 else "beta") as exc:
        fn(gamma, beta)
    assert bad in str(exc.value)


@pytest.mark.parametrize("beta", [0.5, 1.0, 1.5])
@pytest.mark.parametrize("gamma", [0.3, 0.5, 0.7])
def test_rho_and_power_budget_against_monte_carlo(beta, gamma):
    """n = 400k Rayleigh draws: Pr(h^2 >= gamma) within 5 SE of rho; E[p(h)^2] within 2% of P."""
    n = 400_000
    h = np.random.default_rng([1, int(beta * 10), int(gamma * 10)]).rayleigh(beta, size=n)
    rho = ch.non_truncation_probability(gamma, beta)
    frac = np.mean(h**2 >= gamma)
    assert abs(frac - rho) < 5 * math.sqrt(rho * (1 - rho) / n)
    p0 = ch.power_scale(gamma, beta, power=1.0)
    p_sq = np.where(h**2 >= gamma, p0 / h**2, 0.0)  # |p(h)|^2 with p(h) = sqrt(P0)/h
    assert p_sq.mean() == pytest.approx(1.0, rel=0.02)


# ---- draws -----------------------------------------------------------------------------------
def _gains_np(cfg, graph, n_draws, seed=0):
    r = ch.draw_realization(np.random.default_rng(seed), graph, cfg, n_draws, 1, per_sample=True)
    return r.edge_gain.reshape(-1)


def _gains_torch(cfg, graph, n_draws, seed=0):
    g = torch.Generator().manual_seed(seed)
    r = ch.draw_realization_torch(g, graph, cfg, n_draws, 1, per_sample=True, dtype=torch.float64)
    return r.edge_gain.reshape(-1).numpy()


@pytest.mark.parametrize("sampler", [_gains_np, _gains_torch], ids=["numpy", "torch"])
def test_rayleigh_moments(sampler, four_node_graph):
    """8 edges x 25k draws = 200k: E[h] = beta sqrt(pi/2), E[h^2] = 2 beta^2 within 1%."""
    beta = 1.5
    h = sampler(ch.ChannelConfig(beta=beta, snr_db=INF), four_node_graph, 25_000)
    assert h.size == 200_000
    assert h.mean() == pytest.approx(beta * math.sqrt(math.pi / 2), rel=0.01)
    assert (h**2).mean() == pytest.approx(2 * beta**2, rel=0.01)
    assert h.min() >= 0


@pytest.mark.parametrize(
    "cfg",
    [
        ch.ChannelConfig(beta=0.7, snr_db=INF),
        ch.ChannelConfig(fading="gaussian", mu=0.9, delta=0.2, snr_db=INF),
        ch.ChannelConfig(beta=1.0, csi=True, gamma=0.5, snr_db=INF),
    ],
    ids=["rayleigh", "gaussian", "csi"],
)
def test_numpy_and_torch_draws_have_the_same_statistics(cfg, four_node_graph):
    """200k draws each: means within 5 combined SE, second moments within 2%."""
    a = _gains_np(cfg, four_node_graph, 25_000, seed=3)
    b = _gains_torch(cfg, four_node_graph, 25_000, seed=4)
    se = math.sqrt(a.var() / a.size + b.var() / b.size)
    assert abs(a.mean() - b.mean()) < 5 * se
    assert (a**2).mean() == pytest.approx((b**2).mean(), rel=0.02)


def test_csi_gains_are_edge_samples_with_probability_rho(four_node_graph):
    cfg = ch.ChannelConfig(beta=1.0, csi=True, gamma=0.7, snr_db=INF)
    g = _gains_np(cfg, four_node_graph, 25_000)
    assert set(np.unique(g)) <= {0.0, 1.0}
    rho = ch.non_truncation_probability(0.7, 1.0)
    assert abs(g.mean() - rho) < 5 * math.sqrt(rho * (1 - rho) / g.size)


def test_keyed_draws_are_reproducible_and_distinct(small_graph):
    cfg = ch.ChannelConfig()
    a = ch.draw_realization(ch.round_rng(7, 3, 1, 2), small_graph, cfg, 4, 5)
    b = ch.draw_realization(ch.round_rng(7, 3, 1, 2), small_graph, cfg, 4, 5)
    c = ch.draw_realization(ch.round_rng(7, 3, 1, 3), small_graph, cfg, 4, 5)
    np.testing.assert_array_equal(a.edge_gain, b.edge_gain)
    np.testing.assert_array_equal(a.noise, b.noise)
    assert not np.allclose(a.edge_gain, c.edge_gain)
    with pytest.raises(ValueError, match="shift"):
        ch.round_rng(1, 0, 0, -1)


def test_fading_block_and_draw_scope_shapes(small_graph):
    e = small_graph.n_edges
    frame = ch.draw_realization(np.random.default_rng(0), small_graph, ch.ChannelConfig(), 3, 5, per_sample=True)
    feat = ch.draw_realization(
        np.random.default_rng(0), small_graph, ch.ChannelConfig(fading_block="feature"), 3, 5, per_sample=True
    )
    batch = ch.draw_realization(np.random.default_rng(0), small_graph, ch.ChannelConfig(), 3, 5, per_sample=False)
    assert frame.edge_gain.shape == (3, e, 1)
    assert feat.edge_gain.shape == (3, e, 5)
    assert batch.edge_gain.shape == (1, e, 1)
    assert frame.noise.shape == feat.noise.shape == batch.noise.shape == (3, 12, 5)  # noise always per sample


def test_per_batch_draw_is_shared_per_sample_draw_is_not(small_graph):
    cfg = ch.ChannelConfig(snr_db=INF)
    x = np.ones((2, 12, 1))  # two identical samples
    shared = ch.apply(
        x, ch.draw_realization(np.random.default_rng(1), small_graph, cfg, 2, 1, per_sample=False), small_graph
    )
    own = ch.apply(
        x, ch.draw_realization(np.random.default_rng(1), small_graph, cfg, 2, 1, per_sample=True), small_graph
    )
    np.testing.assert_allclose(shared[0], shared[1])
    assert not np.allclose(own[0], own[1])


def test_reciprocal_fading_is_symmetric(small_graph):
    cfg = ch.ChannelConfig(reciprocal=True, snr_db=INF)
    r = ch.draw_realization(np.random.default_rng(0), small_graph, cfg, 1, 1)
    m = np.zeros((12, 12))
    m[small_graph.receivers, small_graph.senders] = r.edge_gain[0, :, 0]
    np.testing.assert_array_equal(m, m.T)


def test_appendix_lemma_expected_square_of_air_shift():
    """E[S_air^2] = mu^2 S^2 + delta^2 D for symmetric fading on a 0/1 adjacency (Appendix lemma).

    Gaussian fading mu = 0.8, delta = 0.3 on a 6-node graph; 40k draws; every entry within
    0.01 (its standard error is below 0.002).
    """
    adj = np.zeros((6, 6))
    for a, b in [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (0, 3), (1, 4)]:
        adj[a, b] = adj[b, a] = 1
    g = Graph.from_dense(adj)
    mu, delta = 0.8, 0.3
    cfg = ch.ChannelConfig(fading="gaussian", mu=mu, delta=delta, reciprocal=True, snr_db=INF)
    r = ch.draw_realization(np.random.default_rng(5), g, cfg, 40_000, 1, per_sample=True)
    s_air = np.zeros((40_000, 6, 6))
    s_air[:, g.receivers, g.senders] = r.edge_gain[:, :, 0]
    emp = np.einsum("nij,njk->ik", s_air, s_air) / 40_000
    expected = mu**2 * adj @ adj + delta**2 * np.diag(adj.sum(1))
    np.testing.assert_allclose(emp, expected, atol=0.01)


def test_path_loss_scales_each_link(four_node_graph):
    cfg = ch.ChannelConfig(beta=2.0, path_loss=True, path_loss_exponent=2.0)
    scale = ch.link_scale(four_node_graph, cfg)
    np.testing.assert_allclose(scale, 2.0 * four_node_graph.edge_lengths() ** -1.0)
    with pytest.raises(ValueError, match="positions"):
        ch.link_scale(Graph.from_edges(2, [0, 1], [1, 0]), cfg)


def test_csi_noise_scale_uses_min_power_scale_of_incoming_links(four_node_graph):
    cfg = ch.ChannelConfig(beta=1.0, csi=True, gamma=0.5, snr_db=20.0, path_loss=True)
    p0 = ch.power_scale(0.5, ch.link_scale(four_node_graph, cfg))
    scale = ch.noise_scale(four_node_graph, cfg)
    for node in range(4):
        want = 0.1 * math.sqrt(1.0 / p0[four_node_graph.receivers == node].min())
        assert scale[node] == pytest.approx(want)
    nocsi = ch.noise_scale(four_node_graph, dataclasses.replace(cfg, csi=False))
    np.testing.assert_allclose(nocsi, 0.1)


# ---- apply -----------------------------------------------------------------------------------
def test_apply_matches_hand_computation_on_four_nodes(four_node_graph):
    g = four_node_graph  # canonical edges sorted by (receiver, sender)
    pairs = list(zip(g.senders.tolist(), g.receivers.tolist()))
    assert pairs == [(1, 0), (0, 1), (2, 1), (3, 1), (1, 2), (3, 2), (1, 3), (2, 3)]
    gains = np.array([0.5, 2.0, 1.0, 0.0, 3.0, 1.5, 1.0, 0.25])
    noise = np.array([1.0, -1.0, 0.5, 2.0])
    x = np.array([1.0, 2.0, 3.0, 4.0])
    real = ch.Realization(gains[None, :, None], noise[None, :, None], np.full(4, 0.1))
    y = ch.apply(x[None, :, None], real, g)[0, :, 0]
    rms = math.sqrt(np.mean(x**2))
    want = (
        np.array(
            [
                0.5 * 2.0,  # node 0 hears node 1
                2.0 * 1.0 + 1.0 * 3.0 + 0.0 * 4.0,  # node 1 hears 0, 2, 3
                3.0 * 2.0 + 1.5 * 4.0,  # node 2 hears 1, 3
                1.0 * 2.0 + 0.25 * 3.0,  # node 3 hears 1, 2
            ]
        )
        + 0.1 * rms * noise
    )
    np.testing.assert_allclose(y, want, rtol=0, atol=1e-12)
    yt = ch.apply(torch.as_tensor(x[None, :, None]), realization_to_torch(real, "cpu", torch.float64), g)
    np.testing.assert_allclose(yt.numpy()[0, :, 0], want, atol=1e-12)


def test_silent_node_contributes_nothing_not_even_to_rms(four_node_graph):
    g = four_node_graph
    real = ch.draw_realization(np.random.default_rng(2), g, ch.ChannelConfig(snr_db=10.0), 1, 1)
    x = np.array([1.0, 2.0, 3.0, 4.0])[None, :, None]
    mask = np.array([1.0, 1.0, 1.0, 0.0])
    masked = ch.apply(x, real, g, tx_mask=mask)
    zeroed = ch.apply(x * mask[None, :, None], real, g)
    np.testing.assert_allclose(masked, zeroed)


def test_noise_std_follows_snr_definition(small_graph):
    """2000 samples x 12 nodes: std of (y - S_air x) / rms(x) within 3% of 10^(-snr/20) sqrt(P/P0)."""
    x = np.random.default_rng(0).standard_normal((2000, 12, 1)) * 3.0
    for cfg in (ch.ChannelConfig(snr_db=20.0), ch.ChannelConfig(snr_db=20.0, csi=True, gamma=0.5)):
        real = ch.draw_realization(np.random.default_rng(1), small_graph, cfg, 2000, 1)
        clean = ch.apply(x, dataclasses.replace(real, noise=None), small_graph)
        resid = (ch.apply(x, real, small_graph) - clean) / np.sqrt((x**2).mean(1, keepdims=True))
        want = 0.1 * (math.sqrt(1 / ch.power_scale(0.5, 1.0)) if cfg.csi else 1.0)
        assert resid.std() == pytest.approx(want, rel=0.03)


def test_rms_is_per_group_in_a_disjoint_union(four_node_graph):
    union = Graph.disjoint_union([four_node_graph, four_node_graph])
    x = np.concatenate([np.ones(4), 10 * np.ones(4)])[None, :, None]
    rms = ch.signal_rms(x, union)
    np.testing.assert_allclose(rms[0, :, 0], [1.0, 10.0])
    xt = torch.as_tensor(x)
    np.testing.assert_allclose(ch.signal_rms(xt, union).numpy()[0, :, 0], [1.0, 10.0])


def test_channel_config_rejects_bad_values():
    with pytest.raises(ValueError, match="beta"):
        ch.ChannelConfig(beta=0.0)
    with pytest.raises(ValueError, match="fading"):
        ch.ChannelConfig(fading="ricean")
    with pytest.raises(ValueError, match="fading_block"):
        ch.ChannelConfig(fading_block="symbol")
    with pytest.raises(ValueError, match="gaussian"):
        ch.ChannelConfig(fading="gaussian", csi=True)


def test_reciprocal_index_pairs_each_edge_with_its_reverse(small_graph):
    idx = small_graph.reciprocal_index()
    for e, shared in enumerate(idx):
        s, r = small_graph.senders[e], small_graph.receivers[e]
        rev = np.flatnonzero((small_graph.senders == r) & (small_graph.receivers == s))[0]
        assert shared == min(e, rev)
    with pytest.raises(ValueError, match="0->1 has no reverse"):
        Graph.from_edges(3, [0, 1], [1, 2]).reciprocal_index()


@pytest.mark.parametrize("per_sample,batch,block", [(True, 1, "frame"), (False, 3, "frame"), (True, 1, "feature")])
def test_dense_small_graph_path_equals_the_sparse_product(small_graph, monkeypatch, per_sample, batch, block):
    """apply() takes a dense (N, N) product for one draw block on a small graph (the mesh's
    single-sample rounds): it must give the sparse edge-list product's numbers."""
    cfg = ch.ChannelConfig(snr_db=20.0, fading_block=block)
    real = ch.draw_realization(ch.round_rng(3, 1, 0, 2), small_graph, cfg, batch, 4, per_sample=per_sample)
    x = np.random.default_rng(1).normal(size=(batch, small_graph.n_nodes, 4))
    mask = np.ones(small_graph.n_nodes)
    mask[1] = 0.0
    dense = ch.apply(x, real, small_graph, mask)
    monkeypatch.setattr(ch, "DENSE_MAX_NODES", 0)  # the scipy path
    sparse = ch.apply(x, real, small_graph, mask)
    np.testing.assert_allclose(dense, sparse, rtol=1e-12, atol=1e-14)
    assert not np.array_equal(dense, ch.apply(x, real, small_graph))  # the mask matters
