"""Preconditioning by channel statistics: tap k trained as theta_k = alpha_k * E[g]^k.

It changes the optimization only: the exported taps are plain, the mesh runs them unchanged,
and without noise the no-CSI problem is the same at every Rayleigh scale (Rayleigh(beta) is
exactly beta x Rayleigh(1)), so the trainings at beta = 0.5, 1 and 2 must agree bitwise.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from airgnn_mesh import channel as ch
from airgnn_mesh import config
from airgnn_mesh.checkpoint import load_checkpoint
from airgnn_mesh.filters import AirGNN, ModelConfig, model_from_weights, tap_divisors
from airgnn_mesh.graph import Graph, sbm_adjacency
from airgnn_mesh.mesh.apps.reference import CentralizedReference
from airgnn_mesh.mesh.core.inprocess import InProcessMesh
from airgnn_mesh.train import train_run

TINY = {
    "data": {"n_nodes": 20, "n_communities": 2, "n_train": 300, "n_val": 100, "n_test": 100, "tau_max": 10},
    "model": {"hidden": [8], "n_shifts": 3},
    "train": {"epochs": 3, "batch_size": 25, "lr": 0.01, "progress": False},
}


def tiny_cfg(mode: str, **extra) -> config.RunConfig:
    ov = {k: dict(v) for k, v in TINY.items()}
    for section, kv in extra.items():
        ov.setdefault(section, {}).update(kv)
    return config.resolve("source-localization", mode, "quick", 0, ov)


def graph_with_positions(n: int = 30, seed: int = 0) -> Graph:
    rng = np.random.default_rng(seed)
    adj, _ = sbm_adjacency(rng, n, 3, 0.8, 0.2)
    return Graph.from_dense(adj, positions=rng.uniform(-5.0, 5.0, size=(n, 2))).normalized()


@pytest.mark.parametrize(
    "cfg",
    [
        ch.ChannelConfig(beta=0.8),
        ch.ChannelConfig(beta=2.0),
        ch.ChannelConfig(beta=0.5, csi=True, gamma=0.5),
        ch.ChannelConfig(beta=1.5, csi=True, gamma=0.4),
        ch.ChannelConfig(fading="gaussian", mu=0.9, delta=0.1),
        ch.IDEAL,
        ch.ChannelConfig(beta=1.0, path_loss=True),
        ch.ChannelConfig(beta=1.0, path_loss=True, csi=True, gamma=0.3),
    ],
    ids=lambda c: c.describe(),
)
def test_mean_effective_gain_is_the_mean_of_the_drawn_gains(cfg):
    """E[g] (weighted by |w_e|) against 4000 draws of the channel the trainer and emulator use."""
    graph = graph_with_positions()
    real = ch.draw_realization(np.random.default_rng(3), graph, cfg, batch=4000, n_features=1)
    w = np.abs(graph.weights)
    drawn = float(np.mean(real.edge_gain[:, :, 0] @ w) / w.sum())
    assert ch.mean_effective_gain(cfg, graph) == pytest.approx(drawn, rel=0.01)


def test_mean_effective_gain_closed_forms():
    assert ch.mean_effective_gain(ch.ChannelConfig(beta=2.0)) == pytest.approx(2.0 * math.sqrt(math.pi / 2))
    assert ch.mean_effective_gain(ch.ChannelConfig(beta=0.5, csi=True, gamma=0.5)) == pytest.approx(math.exp(-1.0))
    assert ch.mean_effective_gain(ch.ChannelConfig(fading="gaussian", mu=0.7)) == 0.7
    assert ch.mean_effective_gain(ch.IDEAL) == 1.0
    with pytest.raises(ValueError, match="path_loss"):
        ch.mean_effective_gain(ch.ChannelConfig(path_loss=True))


def test_tap_divisors_scale_exactly_by_powers_of_two():
    c = 1.2533141373155001
    assert np.array_equal(tap_divisors(2 * c, 5), tap_divisors(c, 5) * 2.0 ** np.arange(6))
    with pytest.raises(ValueError, match="tap_gain"):
        tap_divisors(0.0, 3)


def test_preconditioned_model_computes_with_and_exports_the_plain_taps():
    graph = graph_with_positions(12)
    cfg = ModelConfig(hidden=(4, 3), n_shifts=3, readout=2, dtype="float64")
    torch.manual_seed(0)
    model = AirGNN(cfg, tap_gain=2.3)
    layer = model.layers[0]
    divisor = 2.3 ** np.arange(4)[:, None, None]
    assert np.allclose(layer.effective_taps.detach().numpy(), layer.taps.detach().numpy() / divisor, rtol=1e-14)
    weights = model.export_weights()
    assert np.allclose(weights.layers[0].taps, layer.taps.detach().numpy() / divisor, rtol=1e-14)
    plain = model_from_weights(cfg, weights)  # tap_gain 1: theta == alpha
    x = torch.as_tensor(np.random.default_rng(1).normal(size=(3, 12, 1)))
    reals = [
        [
            ch.Realization(*(None if a is None else torch.as_tensor(a) for a in (r.edge_gain, r.noise, r.noise_scale)))
            for r in (
                ch.draw_realization(
                    np.random.default_rng([layer, k]),
                    graph,
                    ch.ChannelConfig(beta=2.0, snr_db=20.0),
                    3,
                    f,
                    per_sample=True,
                )
                for k in range(3)
            )
        ]
        for layer, f in enumerate(cfg.feature_sizes())
    ]
    with torch.no_grad():
        assert torch.max(torch.abs(model(x, graph, realizations=reals) - plain(x, graph, realizations=reals))) < 1e-12
    again = model_from_weights(cfg, weights, tap_gain=2.3)  # rebuilt preconditioned: same effective taps
    assert np.allclose(again.layers[1].effective_taps.detach().numpy(), weights.layers[1].taps, rtol=1e-14)


def test_noiseless_nocsi_trainings_at_beta_half_one_two_are_the_same_computation(tmp_path):
    runs = {}
    for beta in (0.5, 1.0, 2.0):
        runs[beta] = train_run(
            tiny_cfg("airgnn-nocsi", channel={"beta": beta, "snr_db": "inf"}), tmp_path / f"b{beta}", progress=False
        )
        assert runs[beta]["tap_gain"] == pytest.approx(beta * math.sqrt(math.pi / 2))
    accs = {b: m["test_accuracy"] for b, m in runs.items()}
    assert accs[0.5] == accs[1.0] == accs[2.0], accs
    assert runs[0.5]["history"]["train_loss"] == runs[2.0]["history"]["train_loss"]
    # the exported taps differ by exactly beta^-k (the same theta)
    taps = {b: load_checkpoint(tmp_path / f"b{b}").weights.layers[0].taps for b in runs}
    k = np.arange(taps[1.0].shape[0])[:, None, None]
    assert np.allclose(taps[2.0] * 2.0**k, taps[1.0], rtol=1e-6)
    # without the preconditioning the same three trainings are different problems for Adam
    plain = {
        b: train_run(
            tiny_cfg("airgnn-nocsi", channel={"beta": b, "snr_db": "inf"}, train={"precondition": False}),
            tmp_path / f"p{b}",
            progress=False,
        )["history"]["train_loss"]
        for b in (0.5, 2.0)
    }
    assert plain[0.5] != plain[2.0]


def test_preconditioned_checkpoint_on_the_mesh_equals_the_centralized_model(tmp_path):
    """A trained no-CSI run at beta = 2 (tap_gain 2.5) in float64, run by the node protocol."""
    m = train_run(
        tiny_cfg("airgnn-nocsi", channel={"beta": 2.0, "snr_db": 20.0}, model={"dtype": "float64"}),
        tmp_path,
        progress=False,
    )
    assert m["tap_gain"] > 2.0
    ckpt = load_checkpoint(tmp_path)
    channel = dataclasses.replace(ch.ChannelConfig(beta=2.0, snr_db=20.0))
    mesh = InProcessMesh(ckpt.graph, ckpt.weights, channel, 5)
    ref = CentralizedReference(ckpt.weights, ckpt.graph, channel, 5)
    x = np.random.default_rng(0).normal(size=(4, ckpt.graph.n_nodes, 1))
    out, missing = mesh.infer(0, x)
    want = ref.outputs(0, x)
    assert missing == set() and np.max(np.abs(want)) > 1e-3
    assert np.max(np.abs(out - want)) < 1e-9


def test_the_ideal_gnn_is_untouched_by_preconditioning(tmp_path):
    """Its training channel is ideal (E[g] = 1): the same computation with the option on or off."""
    on = train_run(tiny_cfg("ideal"), tmp_path / "on", progress=False)
    off = train_run(tiny_cfg("ideal", train={"precondition": False}), tmp_path / "off", progress=False)
    assert on["tap_gain"] == off["tap_gain"] == 1.0
    assert on["history"]["train_loss"] == off["history"]["train_loss"] and on["test_accuracy"] == off["test_accuracy"]
