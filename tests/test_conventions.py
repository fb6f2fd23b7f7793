"""The conventions that decide verdicts, as options: the SNR reference (``channel.noise_reference``)
and eq. 7's bias-free layers (``model.bias``), each off by default; the sweep variants that use them."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
import torch

from airgnn_mesh import channel as ch
from airgnn_mesh import config
from airgnn_mesh.checkpoint import load_checkpoint
from airgnn_mesh.experiments import figures as F
from airgnn_mesh.experiments.units import unit_key
from airgnn_mesh.filters import AirGNN, ModelConfig, keyed_realizations, model_from_weights, realization_to_torch
from airgnn_mesh.mesh.apps.reference import CentralizedReference
from airgnn_mesh.mesh.core.inprocess import InProcessMesh
from airgnn_mesh.train import train_run

TINY = {
    "data": {"n_nodes": 20, "n_communities": 2, "n_train": 300, "n_val": 100, "n_test": 100, "tau_max": 10},
    "model": {"hidden": [8], "n_shifts": 3},
    "train": {"epochs": 2, "batch_size": 25, "lr": 0.01, "progress": False},
}


def tiny_cfg(mode: str, **extra) -> config.RunConfig:
    ov = copy.deepcopy(TINY)
    for section, kv in extra.items():
        ov.setdefault(section, {}).update(kv)
    return config.resolve("source-localization", mode, "quick", 0, ov)


def e1_series(x: float) -> float:
    """E1(x) = -euler_gamma - ln x - sum_k (-x)^k / (k k!) (by hand, not scipy)."""
    total, term = 0.0, 1.0
    for k in range(1, 40):
        term *= -x / k  # (-x)^k / k!
        total += term / k
    return -0.5772156649015329 - math.log(x) - total


# --------------------------------------------------------------------------------------------
# defaults: today's behaviour, today's cache keys
# --------------------------------------------------------------------------------------------
def test_the_new_fields_default_to_the_old_behaviour_and_keep_the_unit_keys():
    run = config.resolve("source-localization", "airgnn-csi", "quick", 0)
    assert run.channel.noise_reference == "signal" and run.model.bias is True
    d = run.to_dict()
    old = copy.deepcopy(d)  # a config written before the fields existed
    del old["channel"]["noise_reference"], old["model"]["bias"]
    assert unit_key("train", {"config": d}) == unit_key("train", {"config": old})
    changed = copy.deepcopy(d)
    changed["channel"]["noise_reference"] = "budget"
    assert unit_key("train", {"config": changed}) != unit_key("train", {"config": d})
    assert config.RunConfig.from_dict(old) == run  # an old checkpoint's config reads as the defaults
    with pytest.raises(config.ConfigError, match="noise_reference"):
        config.resolve("source-localization", "airgnn-csi", overrides={"channel": {"noise_reference": "peak"}})


def test_signal_reference_noise_is_the_transmitted_rms_times_the_snr_factor(four_node_graph):
    cfg = ch.ChannelConfig(fading="ideal", snr_db=20.0)
    real = ch.draw_realization(np.random.default_rng(0), four_node_graph, cfg, 1, 1)
    assert real.noise_reference == "signal"
    x = np.array([1.0, 2.0, 3.0, 4.0])[None, :, None]
    clean = four_node_graph.to_dense() @ x[0]
    y = ch.apply(x, real, four_node_graph)
    np.testing.assert_allclose(y[0], clean + 0.1 * math.sqrt(7.5) * real.noise[0], rtol=1e-12)


# --------------------------------------------------------------------------------------------
# noise relative to the power budget
# --------------------------------------------------------------------------------------------
def test_budget_noise_std_is_the_snr_factor_times_sqrt_p_over_p0_by_hand(four_node_graph):
    g = four_node_graph
    nocsi = ch.ChannelConfig(beta=1.0, snr_db=20.0, noise_reference="budget")
    csi = dataclasses.replace(nocsi, csi=True, gamma=0.5)
    # without CSI: 10^(-20/20) = 0.1; with truncated inversion P0 = P 2 beta^2 / E1(gamma / 2 beta^2)
    p0 = 1.0 * 2.0 / e1_series(0.25)
    np.testing.assert_allclose(ch.noise_scale(g, nocsi), [0.1] * 4, rtol=1e-15)
    np.testing.assert_allclose(ch.noise_scale(g, csi), [0.1 * math.sqrt(1.0 / p0)] * 4, rtol=1e-12)
    assert 0.1 * math.sqrt(1.0 / p0) == pytest.approx(0.0722594, abs=1e-7)
    for cfg in (nocsi, csi):
        real = ch.draw_realization(np.random.default_rng(3), g, cfg, 2, 3)
        assert real.noise_reference == "budget"
        x = np.random.default_rng(4).uniform(-0.5, 0.5, size=(2, 4, 3))  # within the +-1 limit: no clip
        clean = ch.apply(x, dataclasses.replace(real, noise=None), g)
        for scale in (1.0, 0.01):  # the noise does not follow the signal's size
            noise = ch.apply(scale * x, real, g) - scale * clean
            np.testing.assert_allclose(noise, ch.noise_scale(g, cfg)[None, :, None] * real.noise, atol=1e-14)


def test_budget_transmits_values_clipped_to_the_power_limit_in_numpy_and_torch(four_node_graph):
    g = four_node_graph
    cfg = ch.ChannelConfig(fading="ideal", snr_db=math.inf, noise_reference="budget")
    real = ch.draw_realization(np.random.default_rng(0), g, cfg, 1, 1)
    x = np.array([5.0, -3.0, 0.5, 0.2])[None, :, None]
    want = g.to_dense() @ np.array([1.0, -1.0, 0.5, 0.2])
    np.testing.assert_allclose(ch.apply(x, real, g)[0, :, 0], want, rtol=1e-15)
    xt = torch.tensor(x, requires_grad=True)
    yt = ch.apply(xt, realization_to_torch(real, "cpu", torch.float64), g)
    np.testing.assert_allclose(yt.detach().numpy()[0, :, 0], want, rtol=1e-15)
    yt.sum().backward()
    assert xt.grad[0, 0, 0] == 0 and xt.grad[0, 1, 0] == 0 and xt.grad[0, 2, 0] != 0  # nothing passes the clip
    assert not cfg.is_ideal and dataclasses.replace(cfg, noise_reference="signal").is_ideal  # the clip is no identity
    signal = dataclasses.replace(real, noise_reference="signal")
    np.testing.assert_allclose(ch.apply(x, signal, g)[0, :, 0], g.to_dense() @ x[0, :, 0])  # no clip by default


# --------------------------------------------------------------------------------------------
# eq. 7's bias-free layers
# --------------------------------------------------------------------------------------------
def test_a_bias_free_model_has_no_bias_parameters_and_exports_zero_biases(small_graph):
    cfg = ModelConfig(in_features=2, hidden=(5, 3), n_shifts=2, readout=4, dtype="float64", bias=False)
    torch.manual_seed(0)
    model = AirGNN(cfg)
    assert [n for n, _ in model.named_parameters() if "bias" in n] == []
    torch.manual_seed(0)
    with_bias = AirGNN(dataclasses.replace(cfg, bias=True))
    assert sum(p.numel() for p in with_bias.parameters()) - sum(p.numel() for p in model.parameters()) == 5 + 3 + 4
    weights = model.export_weights()
    assert all(np.all(lw.bias == 0) for lw in weights.layers) and np.all(weights.readout_bias == 0)
    # the same taps with a bias: the bias-free model is the biased one at b = 0
    x = torch.as_tensor(np.random.default_rng(0).normal(size=(2, 12, 2)))
    assert torch.equal(model(x, small_graph), with_bias(x, small_graph))
    weights.layers[0].bias[1] = 0.5
    with pytest.raises(ValueError, match="nonzero bias"):
        model_from_weights(cfg, weights)


@pytest.mark.parametrize(
    "channel",
    [
        ch.ChannelConfig(beta=1.5, snr_db=10.0, noise_reference="budget"),
        ch.ChannelConfig(beta=1.0, snr_db=20.0, csi=True, gamma=0.4, noise_reference="budget"),
        ch.ChannelConfig(beta=1.0, snr_db=20.0),
    ],
    ids=lambda c: c.describe(),
)
def test_the_mesh_runs_bias_free_weights_and_the_budget_channel_as_the_torch_model(small_graph, channel):
    """Node protocol + emulator core (numpy, the local half) == the centralized torch model."""
    cfg = ModelConfig(in_features=1, hidden=(4, 3), n_shifts=2, readout=2, dtype="float64", bias=False)
    torch.manual_seed(1)
    model = AirGNN(cfg)
    with torch.no_grad():
        for layer in model.layers:
            layer.taps.mul_(3.0)  # large features: the +-1 clip of the budget channel is reached
    weights = model.export_weights()
    x = np.random.default_rng(0).normal(scale=2.0, size=(3, small_graph.n_nodes, 1))
    reals = keyed_realizations(cfg, small_graph, channel, seed=7, inference=2, batch=3)
    assert all(r.noise_reference == channel.noise_reference for row in reals for r in row)
    with torch.no_grad():
        want = model(torch.as_tensor(x), small_graph, realizations=reals).numpy()
    out, missing = InProcessMesh(small_graph, weights, channel, 7).infer(2, x)
    assert missing == set()
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-9)
    np.testing.assert_allclose(CentralizedReference(weights, small_graph, channel, 7).outputs(2, x), want, atol=1e-12)


def test_bias_free_and_budget_trainings_run_and_differ_from_the_defaults(tmp_path):
    base = train_run(tiny_cfg("airgnn-nocsi", channel={"snr_db": 10.0}), tmp_path / "base", progress=False)
    free = train_run(
        tiny_cfg("airgnn-nocsi", channel={"snr_db": 10.0}, model={"bias": False}), tmp_path / "free", progress=False
    )
    budget = train_run(
        tiny_cfg("airgnn-nocsi", channel={"snr_db": 10.0, "noise_reference": "budget"}),
        tmp_path / "budget",
        progress=False,
    )
    weights = load_checkpoint(tmp_path / "free").weights
    assert all(np.all(lw.bias == 0) for lw in weights.layers) and np.all(weights.readout_bias == 0)
    assert np.any(load_checkpoint(tmp_path / "base").weights.layers[0].bias != 0)
    assert free["config"]["model"]["bias"] is False and budget["config"]["channel"]["noise_reference"] == "budget"
    assert base["history"]["train_loss"] != free["history"]["train_loss"]
    assert base["history"]["train_loss"] != budget["history"]["train_loss"]


# --------------------------------------------------------------------------------------------
# the variants of a sweep
# --------------------------------------------------------------------------------------------
def _configs(b: F.Builder, mode: str) -> list[dict]:
    return [u.spec["config"] for u in b.units.values() if u.kind == "train" and u.spec["mode"] == mode]


def test_the_published_variant_is_the_papers_optimizer():
    v = F.VARIANTS["published"]
    assert v.sl == {"train": {"precondition": False, "lr": 1e-3, "lr_schedule": "constant", "batch_size": 50}}
    assert v.fl == {"train": {"precondition": False, "lr": 5e-4, "lr_schedule": "constant", "batch_size": 20}}


def test_each_variant_changes_only_its_choice_and_shares_the_ideal_gnn():
    scale, seeds = F.SCALES["tiny"], [0]
    ref = F.build(["fig2", "fig3", "fig4", "fig7", "fig8"], scale, seeds)
    budget = F.build(["fig3", "fig4"], scale, seeds, variant="noise-budget")
    assert {c["channel"]["noise_reference"] for c in _configs(budget, "airgnn-csi")} == {"budget"}
    evals = [u.spec["channel"] for u in budget.units.values() if u.kind == "eval"]
    assert evals and all(c["noise_reference"] == "budget" for c in evals)
    ideal_keys = {k for k, u in budget.units.items() if u.kind == "train" and u.spec["mode"] == "ideal"}
    assert ideal_keys and ideal_keys <= set(ref.units)  # the ideal GNN ignores the channel: the reference's
    beta = F.build(["fig3", "fig8"], scale, seeds, variant="beta-0.8")
    assert {c["channel"]["beta"] for m in ("airgnn-nocsi", "airgnn-csi") for c in _configs(beta, m)} == {0.8}
    assert {u.spec["channel"]["beta"] for u in beta.units.values() if u.kind == "eval"} == {0.8}
    free = F.build(["fig2"], scale, seeds, variant="bias-free")
    assert {c["model"]["bias"] for m in ("ideal", "airgnn-nocsi") for c in _configs(free, m)} == {False}
    data = F.build(["fig7"], scale, seeds, variant="flocking-paper-data")
    sizes = {(c["data"]["n_train"], c["data"]["n_val"], c["data"]["n_test"]) for c in _configs(data, "airgnn-csi")}
    assert sizes == {(400, 25, 25)}
    for name, v in F.VARIANTS.items():
        assert set(v.figures) <= set(F.FIGURE_NAMES) and (v.figures or name == F.DEFAULT_VARIANT)


def test_every_figure_names_its_paper_panel_and_states_its_fixed_channel():
    assert F.FIGURES["fig3"].paper == "Fig. 2c" and F.FIGURES["fig11"].paper == "added"
    assert F.figure_setting("fig3", "standard") == "beta = 1, gamma = 0.5"
    assert F.figure_setting("fig3", "standard", "beta-0.8") == "beta = 0.8, gamma = 0.5"
    assert F.figure_setting("fig8", "standard", "beta-0.8").startswith("beta = 0.8")
    assert F.figure_setting("fig1", "standard", "beta-0.8").startswith("beta = 1,")  # Fig. 1 sets its beta
    assert "power budget" in F.figure_setting("fig4", "standard", "noise-budget")
    assert all(spec.why for spec in F.FIGURES.values())
