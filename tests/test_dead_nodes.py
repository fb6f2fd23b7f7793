"""Dead nodes: training with them (train.dead_node_probability) and the evaluation with them, on tiny instances."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from airgnn_mesh import channel as ch
from airgnn_mesh import config
from airgnn_mesh.checkpoint import load_checkpoint, weights_to_arrays
from airgnn_mesh.cli import main
from airgnn_mesh.dead_nodes import dead_set, draw_alive_mask, surviving_accuracy, surviving_cross_entropy
from airgnn_mesh.filters import keyed_realizations, model_from_weights
from airgnn_mesh.mesh.apps.reference import CentralizedReference
from airgnn_mesh.mesh.core.inprocess import InProcessMesh
from airgnn_mesh.train import evaluate_dead_nodes, make_generator, train_run
from airgnn_mesh.training import loop as loop_module

TINY = {
    "data": {"n_nodes": 20, "n_communities": 2, "n_train": 150, "n_val": 50, "n_test": 60, "tau_max": 10},
    "model": {"hidden": [6, 6], "n_shifts": 2},
    "train": {"epochs": 2, "batch_size": 25, "lr": 0.01, "progress": False},
}
STEPS = 2 * 150 // 25  # epochs x minibatches per epoch
ROUNDS_PER_FORWARD = 2 * 2  # layers x shifts


def tiny_cfg(seed: int = 0, n_nodes: int = 20, **train) -> config.RunConfig:
    ov = {k: dict(v) for k, v in TINY.items()}
    ov["train"].update(train)
    ov["data"]["n_nodes"] = n_nodes
    return config.resolve("source-localization", "airgnn-nocsi", "quick", seed, ov)


def npz_arrays(run_dir: Path) -> dict:
    with np.load(run_dir / "model.npz", allow_pickle=False) as f:
        return {k: f[k] for k in f.files if k != "meta"}


def without_timings(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if "seconds" not in k and k != "timestamp"}


def test_default_zero_is_the_training_without_the_key(tmp_path, monkeypatch):
    def no_draws(*args, **kwargs):
        raise AssertionError("a training with dead_node_probability = 0 drew a dead-node mask")

    monkeypatch.setattr(loop_module, "draw_alive_mask", no_draws)
    assert tiny_cfg().train.dead_node_probability == 0.0
    without_key = train_run(tiny_cfg(), tmp_path / "without", progress=False)
    explicit_zero = train_run(tiny_cfg(dead_node_probability="0"), tmp_path / "zero", progress=False)
    assert without_timings(without_key) == without_timings(explicit_zero)
    a, b = npz_arrays(tmp_path / "without"), npz_arrays(tmp_path / "zero")
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert (tmp_path / "without" / "model.npz").read_bytes() == (tmp_path / "zero" / "model.npz").read_bytes()


def record_calls(monkeypatch, name: str, record: list) -> None:
    """Wrap ``channel.<name>`` so that every call during a training step (grad on) is recorded."""
    original = getattr(ch, name)

    def wrapper(*args, **kwargs):
        out = original(*args, **kwargs)
        record.append((torch.is_grad_enabled(), args, kwargs, out))
        return out

    monkeypatch.setattr(ch, name, wrapper)


def test_mask_is_drawn_per_minibatch_and_silences_every_shift_of_every_layer(tmp_path, monkeypatch):
    calls: list = []
    record_calls(monkeypatch, "apply", calls)
    p = 0.3
    train_run(tiny_cfg(dead_node_probability=p), tmp_path, progress=False)
    train_masks = [args[3] if len(args) > 3 else kwargs.get("tx_mask") for grad, args, kwargs, _ in calls if grad]
    eval_masks = [args[3] if len(args) > 3 else kwargs.get("tx_mask") for grad, args, kwargs, _ in calls if not grad]
    assert len(train_masks) == STEPS * ROUNDS_PER_FORWARD
    assert eval_masks and all(m is None for m in eval_masks)  # validation and test stay healthy
    per_step = [train_masks[i : i + ROUNDS_PER_FORWARD] for i in range(0, len(train_masks), ROUNDS_PER_FORWARD)]
    for rounds in per_step:  # one mask per minibatch, the same in every (layer, shift)
        assert all(torch.equal(m, rounds[0]) for m in rounds)
        assert set(rounds[0].tolist()) <= {0.0, 1.0}
    firsts = torch.stack([rounds[0] for rounds in per_step])  # (steps, N)
    assert len({tuple(m.tolist()) for m in firsts}) > 1  # drawn afresh per minibatch
    dead_share = 1.0 - firsts.mean().item()
    sigma = (p * (1 - p) / firsts.numel()) ** 0.5
    assert abs(dead_share - p) < 5 * sigma


def test_channel_draws_are_the_same_with_and_without_dropout(tmp_path, monkeypatch):
    draws: dict = {}
    for p in (0.0, 0.3):
        calls: list = []
        record_calls(monkeypatch, "draw_realization_torch", calls)
        train_run(tiny_cfg(dead_node_probability=p), tmp_path / str(p), progress=False)
        monkeypatch.undo()
        draws[p] = [out for grad, _, _, out in calls if grad]
    assert len(draws[0.0]) == len(draws[0.3]) == STEPS * ROUNDS_PER_FORWARD
    for a, b in zip(draws[0.0], draws[0.3]):
        assert torch.equal(a.edge_gain, b.edge_gain) and torch.equal(a.noise, b.noise)


def test_a_training_mask_silences_exactly_as_the_mesh_reference_does():
    """The training's (N,) mask through AirGNN.forward == the centralized reference of the mesh
    with those senders missing in every round (same keyed draws, float64; the reference shifts
    with the emulator's numpy rows, the training with torch's sparse product: equal to rounding)."""
    from mesh_fixtures import CHANNELS, tiny_graph, tiny_weights

    graph, (cfg, weights) = tiny_graph(), tiny_weights()
    alive = draw_alive_mask(make_generator(torch.device("cpu"), 0, 5), graph.n_nodes, 0.4, torch.float64)
    dead = np.flatnonzero(alive.numpy() == 0).tolist()
    assert 0 < len(dead) < graph.n_nodes
    x = np.random.default_rng(0).normal(size=(3, graph.n_nodes, 1))
    reference = CentralizedReference(weights, graph, CHANNELS["nocsi"], seed=2).outputs(4, x, silenced=dead)
    model = model_from_weights(cfg, weights)
    reals = keyed_realizations(cfg, graph, CHANNELS["nocsi"], 2, 4, x.shape[0])
    with torch.no_grad():
        out = model(torch.as_tensor(x), graph, realizations=reals, tx_mask=alive).numpy()
    assert np.max(np.abs(out - reference)) < 1e-14 * np.max(np.abs(reference))


def test_surviving_cross_entropy():
    g = torch.Generator().manual_seed(0)
    logits, labels = torch.randn(4, 5, 3, generator=g), torch.tensor([0, 2, 1, 1])
    flat, target = logits.reshape(-1, 3), labels.repeat_interleave(5)
    assert torch.equal(surviving_cross_entropy(logits, labels), F.cross_entropy(flat, target))
    alive = torch.tensor([1.0, 0.0, 1.0, 1.0, 0.0])
    by_hand = F.cross_entropy(logits[:, alive.bool()].reshape(-1, 3), labels.repeat_interleave(3))
    assert surviving_cross_entropy(logits, labels, alive).item() == pytest.approx(by_hand.item(), rel=1e-6)
    assert surviving_cross_entropy(logits, labels, torch.zeros(5)).item() == 0.0


@pytest.mark.parametrize("value", ["-0.1", "1", "1.5", "inf", "nan", "abc", "true"])
def test_bad_dead_node_probability_is_rejected_naming_the_value(value):
    with pytest.raises(config.ConfigError, match="dead_node_probability") as exc:
        config.resolve("source-localization", "airgnn-nocsi", "quick", 0, {"train": {"dead_node_probability": value}})
    shown = str(exc.value)
    assert value in shown or repr(float(value)) in shown


def test_bad_dead_node_probability_on_the_command_line_is_one_line(capsys, tmp_path):
    code = main(["train", "--mode", "airgnn-nocsi", "--out", str(tmp_path), "--set", "train.dead_node_probability=1.2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "dead_node_probability" in err[0] and "1.2" in err[0]


def test_the_old_name_sender_dropout_is_read_as_dead_node_probability(tmp_path):
    """--set/TOML/saved configs: the old key is an alias; giving both names is refused."""
    old = config.resolve("source-localization", "airgnn-nocsi", "quick", 0, {"train": {"sender_dropout": "0.2"}})
    new = config.resolve("source-localization", "airgnn-nocsi", "quick", 0, {"train": {"dead_node_probability": "0.2"}})
    assert old == new and old.train.dead_node_probability == 0.2
    with pytest.raises(config.ConfigError, match="old name of train.dead_node_probability"):
        config.resolve("source-localization", "ideal", "quick", 0,
                       {"train": {"sender_dropout": "0.1", "dead_node_probability": "0.1"}})  # fmt: skip
    # a checkpoint written before the rename (its config holds sender_dropout) loads
    train_run(tiny_cfg(dead_node_probability=0.2), tmp_path, progress=False)
    d = config.RunConfig.from_dict(load_checkpoint(tmp_path).config).to_dict()
    d["train"]["sender_dropout"] = d["train"].pop("dead_node_probability")
    assert config.RunConfig.from_dict(d).train.dead_node_probability == 0.2


def test_flocking_trains_with_dead_nodes_and_a_cosine_schedule(tmp_path, monkeypatch):
    """Both tasks take every training option: a dead-node mask of B*N robots per minibatch."""
    masks: list = []
    original = loop_module.draw_alive_mask

    def recording(generator, n_nodes, p, dtype):
        masks.append(n_nodes)
        return original(generator, n_nodes, p, dtype)

    monkeypatch.setattr(loop_module, "draw_alive_mask", recording)
    small = {"n_robots": 6, "n_steps": 5, "n_train": 2, "n_val": 1, "n_test": 1, "eval_trajectories": 1}
    ov = {"data": small, "model": {"hidden": [4], "n_shifts": 2}, "train": {"epochs": 2, "batch_size": 4}}
    plain = train_run(config.resolve("flocking", "airgnn-nocsi", "quick", 0, ov), tmp_path / "a", progress=False)
    assert masks == []
    ov["train"] |= {"dead_node_probability": 0.3, "lr_schedule": "cosine"}
    m = train_run(config.resolve("flocking", "airgnn-nocsi", "quick", 0, ov), tmp_path / "b", progress=False)
    assert masks == [4 * 6, 4 * 6, 2 * 6] * 2  # 10 training states in minibatches of 4, 2 epochs
    assert m["config"]["train"]["dead_node_probability"] == 0.3 and m["history"] != plain["history"]
    lrs = np.genfromtxt(tmp_path / "b" / "history.csv", delimiter=",", names=True)["lr"]
    assert lrs[0] < 5e-4 and lrs[1] < lrs[0]  # cosine: decays from the base lr over the run


def test_dead_sets_are_seeded_nested_and_sized():
    assert dead_set(100, 0.0) == []
    assert [len(dead_set(100, f)) for f in (0.05, 0.1, 0.2)] == [5, 10, 20]
    assert set(dead_set(100, 0.05, 3, 1)) <= set(dead_set(100, 0.1, 3, 1)) <= set(dead_set(100, 0.2, 3, 1))
    assert dead_set(100, 0.1, 3, 1) == dead_set(100, 0.1, 3, 1) != dead_set(100, 0.1, 3, 2)
    with pytest.raises(config.ConfigError, match="1.5"):
        dead_set(100, 1.5)


def test_surviving_accuracy_counts_only_the_surviving_nodes():
    labels = np.array([1, 0])
    logits = np.zeros((2, 4, 2))
    logits[np.arange(2), :, labels] = 1.0  # every node right ...
    logits[:, 2, :] = logits[:, 2, ::-1].copy()  # ... but node 2, which is wrong
    assert surviving_accuracy(logits, labels, [2]) == 1.0
    assert surviving_accuracy(logits, labels, []) == 0.75


def test_dead_evaluation_at_fraction_zero_is_the_healthy_test_accuracy(tmp_path, capsys):
    metrics = train_run(tiny_cfg(dead_node_probability=0.2), tmp_path, progress=False)
    result = evaluate_dead_nodes(tmp_path, fractions=(0.0, 0.1), n_sets=3, seed=1)
    healthy, dead = result["rows"]
    assert healthy["accuracy_mean"] == pytest.approx(metrics["test_accuracy"], abs=1e-12)
    assert healthy["dead_sets"] == [[]] and healthy["accuracy_std"] == 0.0 and healthy["retained"] == 1.0
    assert dead["n_dead"] == 2 and dead["dead_sets"] == [dead_set(20, 0.1, 1, r) for r in range(3)]
    assert len(dead["accuracies"]) == 3 and dead["accuracy_mean"] == pytest.approx(np.mean(dead["accuracies"]))
    assert main(["evaluate-dead-nodes", "--run", str(tmp_path), "--fractions", "0", "0.1", "--sets", "3", "--seed", "1",
                 "--json"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["rows"] == result["rows"]
    assert main(["evaluate-dead-nodes", "--run", str(tmp_path), "--sets", "0"]) == 2
    assert "got 0" in capsys.readouterr().err


def test_a_dropout_checkpoint_has_the_plain_format_and_runs_on_the_mesh_path(tmp_path):
    train_run(tiny_cfg(), tmp_path / "plain", progress=False)
    train_run(tiny_cfg(dead_node_probability=0.3), tmp_path / "dropout", progress=False)
    plain, dropout = npz_arrays(tmp_path / "plain"), npz_arrays(tmp_path / "dropout")
    assert plain.keys() == dropout.keys()
    assert all(plain[k].shape == dropout[k].shape and plain[k].dtype == dropout[k].dtype for k in plain)
    c = load_checkpoint(tmp_path / "dropout")
    assert (
        weights_to_arrays(c.weights)[1].keys()
        == weights_to_arrays(load_checkpoint(tmp_path / "plain").weights)[1].keys()
    )
    channel = config.channels_for_mode(config.RunConfig.from_dict(c.config))[1]
    dead = {3, 11}
    x = np.random.default_rng(0).normal(size=(4, 20, 1)) * 0.01
    mesh_out, missing = InProcessMesh(c.graph, c.weights, channel, seed=5, dead=dead).infer(0, x)
    reference = CentralizedReference(c.weights, c.graph, channel, seed=5).outputs(0, x, silenced=dead)
    live = [i for i in range(20) if i not in dead]
    assert missing == dead and np.all(np.isnan(mesh_out[:, sorted(dead)]))
    assert np.max(np.abs(mesh_out[:, live] - reference[:, live])) < 1e-9


@pytest.mark.mesh
def test_killed_agents_on_a_zenoh_mesh_equal_the_centralized_model(tmp_path):
    """deploy/dead_nodes_mesh.py on a 12-node trained run: kill -9 one agent, mesh infer."""
    run = tmp_path / "run"
    train_run(tiny_cfg(n_nodes=12, dead_node_probability=0.2), run, progress=False)
    out = tmp_path / "rows.json"
    script = Path(__file__).resolve().parents[1] / "deploy" / "dead_nodes_mesh.py"
    done = subprocess.run(
        [sys.executable, str(script), "--run", str(run), "--fractions", "0", "0.1", "--samples", "20"]
        + ["--mesh", "dead-test", "--ready-timeout", "60", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    healthy, one_dead = json.loads(out.read_text())["rows"]
    assert healthy["missing_senders"] == [] and healthy["nodes_counted"] == 12
    assert one_dead["missing_senders"] == one_dead["dead"] == dead_set(12, 0.1) and one_dead["nodes_counted"] == 11
    for row in (healthy, one_dead):
        assert row["accuracy_mesh"] == row["accuracy_centralized_mesh_draws"] and row["max_abs_diff"] < 1e-9
