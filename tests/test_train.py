"""Training (Alg. 2 / Alg. 3 / baselines) on a tiny source-localization instance; runs; re-evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from airgnn_mesh import config
from airgnn_mesh.tasks import source_localization as sl
from airgnn_mesh.train import evaluate_run, load_run, train_run

TINY = {
    "data": {"n_nodes": 20, "n_communities": 2, "n_train": 300, "n_val": 100, "n_test": 100, "tau_max": 10},
    "model": {"hidden": [8], "n_shifts": 2},
    "train": {"epochs": 4, "batch_size": 25, "lr": 0.01, "progress": False},
}


def tiny_cfg(mode: str, seed: int = 0, **extra) -> config.RunConfig:
    ov = {k: dict(v) for k, v in TINY.items()}
    for section, kv in extra.items():
        ov.setdefault(section, {}).update(kv)
    return config.resolve("source-localization", mode, "quick", seed, ov)


@pytest.mark.parametrize("mode", config.MODES)
def test_training_smoke_loss_decreases_and_run_is_complete(mode, tmp_path):
    metrics = train_run(tiny_cfg(mode), tmp_path, progress=False)
    losses = metrics["history"]["train_loss"]
    steps_per_epoch = len(losses) // 4
    assert np.mean(losses[-steps_per_epoch:]) < np.mean(losses[:steps_per_epoch])
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("test_accuracy", "test_accuracy_majority", "mode", "seed", "config", "train_seconds"):
        assert key in saved
    assert saved["mode"] == mode
    assert saved["config"]["data"]["n_nodes"] == 20 and saved["config"]["model"]["readout"] == 2
    assert saved["draws"] == {"train": "batch", "eval": "sample", "fading_block": "frame"}
    assert 0.0 <= saved["test_accuracy"] <= 1.0
    run_cfg, ckpt, model = load_run(tmp_path)
    assert run_cfg.mode == mode and ckpt.graph.n_nodes == 20


def test_mode_channels():
    train_ch, test_ch = config.channels_for_mode(tiny_cfg("gnn-air"))
    assert train_ch.is_ideal and test_ch.fading == "rayleigh" and not test_ch.csi
    train_ch, test_ch = config.channels_for_mode(tiny_cfg("airgnn-csi"))
    assert train_ch.csi and test_ch.csi
    train_ch, test_ch = config.channels_for_mode(tiny_cfg("airgnn-nocsi"))
    assert train_ch == test_ch and not train_ch.csi


def test_reevaluation_reproduces_test_accuracy_and_responds_to_channel(tmp_path):
    metrics = train_run(tiny_cfg("airgnn-nocsi"), tmp_path, progress=False)
    again = evaluate_run(tmp_path)
    assert again["test_accuracy"] == pytest.approx(metrics["test_accuracy"], abs=1e-12)
    ideal = evaluate_run(tmp_path, test_channel="ideal")
    assert ideal["test_channel"]["fading"] == "ideal"
    harsh = evaluate_run(tmp_path, {"channel": {"snr_db": "-10"}})
    assert harsh["test_channel"]["snr_db"] == -10.0
    assert harsh["test_accuracy"] != again["test_accuracy"]
    with pytest.raises(config.ConfigError, match="data"):
        evaluate_run(tmp_path, {"data": {"n_nodes": "30"}})


def test_gnn_air_trains_exactly_like_ideal(tmp_path):
    a = train_run(tiny_cfg("ideal"), tmp_path / "a", progress=False)
    b = train_run(tiny_cfg("gnn-air"), tmp_path / "b", progress=False)
    assert a["history"]["train_loss"] == b["history"]["train_loss"]


def test_data_generation_is_deterministic_and_matches_the_paper_setup():
    cfg = sl.SourceLocalizationConfig(n_train=50, n_val=10, n_test=10)
    a, b = sl.make_data(cfg, 3), sl.make_data(cfg, 3)
    np.testing.assert_array_equal(a.x_train, b.x_train)
    assert a.graph.n_nodes == 100 and a.x_train.shape == (50, 100, 1)
    assert a.graph.lambda_max() == pytest.approx(1.0)
    assert np.all(a.community[a.sources] == np.arange(10))
    assert a.graph.positions.min() >= -5 and a.graph.positions.max() <= 5
    assert not np.array_equal(sl.make_data(cfg, 4).x_train, a.x_train)


def test_accuracy_metrics():
    logits = np.zeros((2, 3, 2))
    logits[0, :, 1] = 1  # sample 0: every node says class 1
    logits[1, 0, 0] = 1  # sample 1: node 0 says 0, nodes 1-2 say 0 by tie -> argmax 0
    labels = np.array([1, 1])
    assert sl.per_node_accuracy(logits, labels) == pytest.approx(0.5)
    assert sl.majority_accuracy(logits, labels) == pytest.approx(0.5)


def test_compare_table_over_two_seeds_reuses_runs(tmp_path):
    from airgnn_mesh.report import compare_modes, format_table

    ov = {k: dict(v) for k, v in TINY.items()}
    ov["train"]["epochs"] = 2
    table = compare_modes("source-localization", "quick", [0, 1], ov, tmp_path, progress=False)
    assert [r["mode"] for r in table["rows"]] == ["ideal", "gnn-air", "airgnn-nocsi", "airgnn-csi"]
    for row in table["rows"]:
        accs = [s["accuracy"] for s in row["per_seed"]]
        assert row["accuracy_mean"] == pytest.approx(np.mean(accs))
        assert row["accuracy_std"] == pytest.approx(np.std(accs, ddof=1))
    gnn_air = table["rows"][1]["per_seed"][0]
    assert gnn_air["run"].endswith("ideal/seed-0") and "rayleigh" in gnn_air["channel"]
    stamp = (tmp_path / "ideal" / "seed-0" / "metrics.json").stat().st_mtime_ns
    compare_modes("source-localization", "quick", [0], ov, tmp_path, progress=False)
    assert (tmp_path / "ideal" / "seed-0" / "metrics.json").stat().st_mtime_ns == stamp  # cache hit
    assert "AirGNN with CSI" in format_table(table) and (tmp_path / "table.md").exists()


def test_bayes_ceiling_is_high_without_noise_and_falls_with_it():
    cfg = sl.SourceLocalizationConfig(
        n_nodes=20, n_communities=2, n_train=10, n_val=10, n_test=300, tau_max=10, noise_std=1e-4
    )
    clean = sl.bayes_optimal_accuracy(sl.make_data(cfg, 0), 1e-4, 1, 10)
    noisy_cfg = sl.SourceLocalizationConfig(**{**cfg.__dict__, "noise_std": 0.05})
    noisy = sl.bayes_optimal_accuracy(sl.make_data(noisy_cfg, 0), 0.05, 1, 10)
    assert clean > 0.95 and noisy < clean
    with pytest.raises(ValueError, match="noise_std"):
        sl.bayes_optimal_accuracy(sl.make_data(cfg, 0), 0.0, 1, 10)
