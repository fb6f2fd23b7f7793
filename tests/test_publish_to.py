"""`train --publish-to RUN` (airgnn_mesh/mesh/apps/publish_to.py): a trainer that publishes to a running mesh."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from mesh_fixtures import tiny_graph, tiny_weights

from airgnn_mesh.checkpoint import load_checkpoint
from airgnn_mesh.cli import main
from airgnn_mesh.config import resolve
from airgnn_mesh.mesh.apps.evaluate import run_test_set
from airgnn_mesh.mesh.apps.infer import load_test_set
from airgnn_mesh.mesh.apps.publish_to import graph_mismatch, shape_mismatch
from airgnn_mesh.mesh.transport.run_state import write_state
from airgnn_mesh.mesh.transport.runinfo import channel_seed, run_test_channel
from airgnn_mesh.mesh.transport.waiting import wait_until
from airgnn_mesh.mesh.transport.weights_client import fetch_weights
from airgnn_mesh.tasks.source_localization import per_node_accuracy
from airgnn_mesh.train import train_run

TINY = [
    "--set", "data.n_nodes=12", "--set", "data.n_communities=2", "--set", "data.n_train=96",
    "--set", "data.n_val=48", "--set", "data.n_test=24", "--set", "model.hidden=[4,3]",
    "--set", "model.n_shifts=2", "--set", "model.dtype=float64", "--set", "train.batch_size=16",
]  # fmt: skip


def _overrides(flags: list[str]) -> dict:
    out: dict = {}
    for item in flags[1::2]:
        key, value = item.split("=", 1)
        section, name = key.split(".")
        out.setdefault(section, {})[name] = json.loads(value) if value[0] in "[0123456789" else value
    return out


def test_shape_and_graph_mismatches_are_named():
    _, w = tiny_weights()
    assert shape_mismatch(w, w) is None
    _, wider = tiny_weights(hidden=(5, 3))
    assert shape_mismatch(wider, w) == "layer 0 taps (3, 1, 5), the mesh runs (3, 1, 4)"
    _, deeper = tiny_weights(n_shifts=3)
    assert "layer 0 taps (4, 1, 4)" in shape_mismatch(deeper, w)
    relu = dataclasses.replace(w, layers=[dataclasses.replace(w.layers[0], nonlinearity="tanh"), *w.layers[1:]])
    assert "layer 0 nonlinearity" in shape_mismatch(relu, w)
    g = tiny_graph()
    assert graph_mismatch(g, g) is None
    assert graph_mismatch(tiny_graph(seed=4), g) is not None
    assert graph_mismatch(tiny_graph(n_nodes=10), g) == "a graph of 10 nodes, the mesh runs 12"


@pytest.mark.mesh
def test_train_publishes_each_best_to_a_running_mesh(zenoh_meshes, tmp_path, capsys):
    run = tmp_path / "run"
    base = resolve("source-localization", "airgnn-nocsi", "quick", 0, {**_overrides(TINY), "train": {"epochs": 1}})
    train_run(base, run, progress=False)  # the model the mesh starts with (version 1)
    zm = zenoh_meshes("pub", run)
    write_state(run, {"endpoint": zm.procs.spec.endpoint, "mesh": "pub", "nodes": 12})
    out = tmp_path / "new"
    flags = ["--mode", "airgnn-nocsi", "--preset", "quick", "--seed", "0", *TINY]
    flags += ["--set", "train.epochs=4", "--set", "train.lr=0.02", "--threads", "1", "--quiet", "--json"]
    assert main(["train", *flags, "--out", str(out), "--publish-to", str(run)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    versions = metrics["published_versions"]
    assert versions and versions == list(range(2, 2 + len(versions)))  # one per new best, in order
    last = versions[-1]

    def nodes_on_last() -> bool:
        nodes = [s for s in zm.driver.stats() if s.get("role") == "node"]
        return len(nodes) == 12 and all(s["weights_version"] == last for s in nodes)

    wait_until(nodes_on_last, 20, "every node on the last published version", interval_s=0.1)
    served = fetch_weights(zm.session, "pub", 5.0)
    final = load_checkpoint(out).weights  # the best model: the last one published
    assert served[0].version == last
    for a, b in zip(served[1].layers, final.layers):
        np.testing.assert_array_equal(a.taps, b.taps)
        np.testing.assert_array_equal(a.bias, b.bias)
    ck = load_checkpoint(run)
    x, y = load_test_set(ck, None)
    r = run_test_set(
        zm.driver,
        ck,
        run_test_channel(ck),
        channel_seed(ck),
        x,
        y,
        batch=8,
        timeout_s=20.0,
        accuracy=per_node_accuracy,
    )
    assert r["weights_version"] == last and r["verdicts"] == {"correct": 3, "failed_clean": 0, "wrong": 0}
    assert r["max_abs_diff"] < 1e-9

    # a model the mesh cannot run is refused before anything is sent
    wider = [*flags, "--set", "model.hidden=[5,3]", "--set", "train.epochs=1"]
    assert main(["train", *wider, "--out", str(tmp_path / "wider"), "--publish-to", str(run)]) == 2
    err = capsys.readouterr().err
    assert "refused, the model has layer 0 taps (3, 1, 5), the mesh runs (3, 1, 4)" in err
    other_graph = [*flags, "--seed", "1", "--set", "train.epochs=1"]
    assert main(["train", *other_graph, "--out", str(tmp_path / "g"), "--publish-to", str(run)]) == 2
    assert "refused, the model has a graph" in capsys.readouterr().err
    assert fetch_weights(zm.session, "pub", 5.0)[0].version == last


def test_publish_to_without_a_running_mesh_is_one_line(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    args = ["train", "--mode", "ideal", *TINY, "--out", str(tmp_path / "o"), "--publish-to", str(run), "--quiet"]
    assert main(args) == 2
    assert "no running mesh" in capsys.readouterr().err


@pytest.mark.mesh
def test_a_flocking_training_publishes_its_bests_and_dagger_models(zenoh_meshes, tmp_path, capsys):
    """Every task publishes: flocking's validation bests, then each DAgger round's kept model."""
    small = ["--set", "data.n_robots=6", "--set", "data.n_steps=5", "--set", "data.n_train=2", "--set",
             "data.n_val=1", "--set", "data.n_test=1", "--set", "data.eval_trajectories=1", "--set",
             "model.hidden=[4]", "--set", "model.n_shifts=1", "--set", "model.dtype=float64"]  # fmt: skip
    run = tmp_path / "run"
    assert main(["train", "--task", "flocking", "--mode", "ideal", *small, "--set", "train.epochs=1",
                 "--out", str(run), "--quiet"]) == 0  # fmt: skip
    capsys.readouterr()
    zm = zenoh_meshes("pubfl", run, n_nodes=6)
    write_state(run, {"endpoint": zm.procs.spec.endpoint, "mesh": "pubfl", "nodes": 6})
    flags = ["--task", "flocking", "--mode", "airgnn-nocsi", *small, "--set", "train.epochs=3"]
    flags += ["--set", "data.dagger_rounds=1", "--set", "data.dagger_trajectories=1", "--quiet", "--json"]
    assert main(["train", *flags, "--out", str(tmp_path / "new"), "--publish-to", str(run)]) == 0
    captured = capsys.readouterr()
    versions = json.loads(captured.out)["published_versions"]
    assert len(versions) >= 2 and versions == list(range(2, 2 + len(versions)))
    assert "val_accel_rmse_mps2" in captured.err and "the phase's last model" in captured.err
    served = fetch_weights(zm.session, "pubfl", 5.0)
    final = load_checkpoint(tmp_path / "new").weights  # after DAgger: the last model, published last
    assert served[0].version == versions[-1]
    for a, b in zip(served[1].layers, final.layers):
        np.testing.assert_array_equal(a.taps, b.taps)
