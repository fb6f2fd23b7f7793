"""The mesh on one's own data and inputs: ``mesh up`` / ``mesh infer`` of an own-data run,
``mesh infer --inputs X.npy --out Y.npy``, the Python API (:class:`airgnn_mesh.Mesh`: start,
attach, ``infer``), and ``evaluate-dead-nodes`` of an own-data run (tiny sizes)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest
from mesh_fixtures import assert_no_process_left, make_run_dir, output_lines, reap, wait_line

import airgnn_mesh
from airgnn_mesh import config
from airgnn_mesh.checkpoint import load_checkpoint
from airgnn_mesh.cli import main
from airgnn_mesh.mesh.apps.inputs import node_rmse
from airgnn_mesh.mesh.apps.reference import CentralizedReference
from airgnn_mesh.mesh.apps.session import Mesh
from airgnn_mesh.mesh.transport.run_state import write_state
from airgnn_mesh.mesh.transport.runinfo import channel_seed, run_test_channel
from airgnn_mesh.tasks.own_data import OwnDataConfig, load_own_data, load_test_split, write_example
from airgnn_mesh.train import evaluate_dead_nodes, train_run

N = 8  # nodes of the tiny graphs


def own_data_run(tmp_path, regression: bool = False, epochs: int = 1):
    """A tiny own-data run (N nodes, 30 samples: 6 test samples) and its data file."""
    data = write_example(tmp_path / "data.npz", n_nodes=N, n_samples=30, regression=regression)
    cfg = config.resolve("own-data", "airgnn-nocsi", "quick", 0, {
        "data": {"path": str(data)}, "model": {"hidden": [4], "n_shifts": 2}, "train": {"epochs": epochs}})  # fmt: skip
    run = tmp_path / "run"
    train_run(cfg, run, progress=False)
    return run, data


def reference_outputs(ckpt, seed: int, x: np.ndarray, report: dict) -> np.ndarray:
    """The centralized model's outputs (S, N, C) on the inferences of ``report`` (ids and batch)."""
    ref = CentralizedReference(ckpt.weights, ckpt.graph, run_test_channel(ckpt), seed)
    first, batch = report["inferences"][0], report["batch"]
    return np.concatenate([ref.outputs(first + k, x[s : s + batch]) for k, s in enumerate(range(0, len(x), batch))])


@pytest.mark.mesh
def test_mesh_up_and_infer_of_an_own_data_run_with_its_test_set_and_own_inputs(tmp_path, capsys):
    run, data = own_data_run(tmp_path)
    ckpt = load_checkpoint(run)
    up = subprocess.Popen(
        [sys.executable, "-m", "airgnn_mesh.cli", "mesh", "up", "--run", str(run), "--mesh", "own"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        process_group=0,
    )
    pids = []
    try:
        wait_line(output_lines(up), "ready in", 60)
        pids = list(json.loads((run / "mesh" / "state.json").read_text())["pids"].values())
        assert len(pids) == N + 2

        # the run's test split: per-node labels, accuracy over (sample, node) pairs
        test_out = tmp_path / "test-outputs.npy"
        assert main(["mesh", "infer", "--run", str(run), "--batch", "4", "--out", str(test_out), "--json"]) == 0
        report = json.loads(capsys.readouterr().out)
        assert report["verdicts"] == {"correct": 2, "failed_clean": 0, "wrong": 0} and report["samples"] == 6
        assert report["metric"] == "accuracy" and report["max_abs_diff"] < 1e-9
        x_test, y_test = load_test_split(OwnDataConfig(path=str(data)), 0)
        mesh_y = np.load(test_out)
        assert mesh_y.shape == (6, N, 3) and report["outputs_shape"] == [6, N, 3]
        assert report["accuracy_mesh"] == report["accuracy_centralized"] == np.mean(mesh_y.argmax(-1) == y_test)
        np.testing.assert_allclose(mesh_y, reference_outputs(ckpt, 0, x_test, report), rtol=0, atol=1e-9)

        # one's own inputs: judged, not scored; Y holds the mesh's outputs
        x = np.random.default_rng(5).normal(size=(5, N, 2))
        np.save(tmp_path / "x.npy", x)
        y_file = tmp_path / "y.npy"
        argv = ["mesh", "infer", "--run", str(run), "--inputs", str(tmp_path / "x.npy"), "--out", str(y_file)]
        assert main([*argv, "--batch", "2", "--json"]) == 0
        report = json.loads(capsys.readouterr().out)
        assert report["verdicts"] == {"correct": 3, "failed_clean": 0, "wrong": 0} and report["metric"] is None
        assert "accuracy_mesh" not in report and report["inferences"][0] > 1  # ids continue above the test set's
        y = np.load(y_file)
        assert y.shape == (5, N, 3) and y.dtype == np.float64
        np.testing.assert_allclose(y, reference_outputs(ckpt, 0, x, report), rtol=0, atol=1e-9)
        assert main(argv) == 0  # the text report
        assert "mesh outputs (5, 8, 3) written to" in capsys.readouterr().out

        up.send_signal(signal.SIGTERM)
        assert up.wait(timeout=30) == 0
        assert_no_process_left(pids)
    finally:
        reap([up], pids)


def test_bad_inputs_and_out_are_refused_before_any_network_wait(tmp_path, capsys):
    """One line each, exit 2, before the mesh is spoken to (the recorded endpoint answers nothing)."""
    run = make_run_dir(tmp_path / "run")  # 12 nodes, 1 input per node
    write_state(run, {"endpoint": "tcp/127.0.0.1:9", "mesh": "none", "nodes": 12})
    good = np.zeros((3, 12, 1))
    cases = {
        "int": (good.astype(np.int64), "must be float, got dtype int64"),
        "nodes": (np.zeros((3, 11, 1)), "must have shape (S, 12, 1) (samples, the graph's 12 nodes"),
        "features": (np.zeros((3, 12, 2)), "got (3, 12, 2)"),
        "unbatched": (np.zeros((12, 1)), "got (12, 1)"),
        "nan": (np.where(np.arange(36).reshape(3, 12, 1) == 13, np.nan, good), "x[1, 1, 0] is nan"),
    }
    for name, (x, _) in cases.items():
        np.save(tmp_path / f"{name}.npy", x)
    np.savez(tmp_path / "archive.npz", x=good)
    (tmp_path / "text.npy").write_text("not numpy")
    argvs = [([f"{tmp_path / name}.npy"], needle) for name, (_, needle) in cases.items()]
    argvs += [
        ([str(tmp_path / "none.npy")], "not a readable .npy file"),
        ([str(tmp_path / "text.npy")], "not a readable .npy file"),
        ([str(tmp_path / "archive.npz")], "an .npz archive, not one array"),
    ]
    np.save(tmp_path / "good.npy", good)
    for inputs, needle in argvs:
        assert main(["mesh", "infer", "--run", str(run), "--inputs", *inputs]) == 2
        err = capsys.readouterr().err
        assert err.startswith("airgnn-mesh: error: --inputs") and needle in err and err.count("\n") == 1, err
    for out, needle in ((tmp_path / "no" / "y.npy", "no folder"), (tmp_path, "is a folder")):
        assert (
            main(["mesh", "infer", "--run", str(run), "--inputs", str(tmp_path / "good.npy"), "--out", str(out)]) == 2
        )
        err = capsys.readouterr().err
        assert err.startswith("airgnn-mesh: error: --out") and needle in err and err.count("\n") == 1, err
    assert main(["mesh", "infer", "--run", str(run), "--inputs", str(tmp_path / "good.npy"), "--timeout", "1"]) != 0
    assert "--inputs" not in capsys.readouterr().err  # good inputs get as far as the mesh


@pytest.mark.mesh
def test_python_api_starts_attaches_infers_and_stops_only_what_it_started(tmp_path):
    run, data = own_data_run(tmp_path, regression=True)
    assert airgnn_mesh.Mesh is Mesh
    x_test, y_test = load_test_split(OwnDataConfig(path=str(data)), 0)  # y (6, N, 2) regression targets
    with Mesh.start(run, mesh="api", batch=4) as mesh:
        assert mesh.started and mesh.n_nodes == N and (run / "mesh" / "state.json").exists()
        pids = list(mesh.host.procs.pids().values())
        report = mesh.run_test_set()  # a regression run: judged by output equality, scored by rmse
        assert report["verdicts"] == {"correct": 2, "failed_clean": 0, "wrong": 0} and report["metric"] == "rmse"
        assert "accuracy_mesh" not in report and report["rmse_mesh"] == report["rmse_centralized"] > 0
        got = mesh.infer(x_test, labels=y_test, score=node_rmse, metric="rmse")
        assert got.ok and got.outputs.shape == (6, N, 2) and got.max_abs_diff < 1e-9 and got.missing_senders == []
        assert got.report["rmse_mesh"] == pytest.approx(np.sqrt(np.mean((got.outputs - y_test) ** 2)), rel=1e-12)
        ckpt = load_checkpoint(run)
        np.testing.assert_allclose(got.outputs, reference_outputs(ckpt, 0, x_test, got.report), rtol=0, atol=1e-9)
        np.testing.assert_array_equal(got.centralized, reference_outputs(ckpt, 0, x_test, got.report))
        with pytest.raises(ValueError, match="a mesh of .* is running"):
            with Mesh.start(run):
                pass
        with pytest.raises(ValueError, match=r"x\[0, 2, 1\] is inf"):
            mesh.infer(np.where(np.arange(2 * N * 2).reshape(2, N, 2) == 5, np.inf, 0.0))
        with Mesh.attach(run, timeout_s=20) as other:  # a second driver, on the same mesh
            assert not other.started and other.endpoint == mesh.endpoint and other.ready_s is None
            one = other.infer(x_test[0])  # one sample (N, F) -> (N, C)
            assert one.outputs.shape == (N, 2) and one.ok and one.inferences[0]["inference"] > 2
        assert mesh.infer(x_test[:2]).ok  # attach stopped nothing
        assert channel_seed(ckpt) == mesh.seed == 0
    assert not (run / "mesh" / "state.json").exists()
    assert_no_process_left(pids)


def test_evaluate_dead_nodes_of_own_data_runs(tmp_path, capsys):
    run, data = own_data_run(tmp_path, epochs=2)
    metrics = json.loads((run / "metrics.json").read_text())
    result = evaluate_dead_nodes(run, [0.0, 0.25], n_sets=2, seed=0)
    healthy, dead = result["rows"]
    assert healthy["n_dead"] == 0 and healthy["accuracy_mean"] == metrics["test_accuracy"]
    assert dead["n_dead"] == 2 and len(dead["accuracies"]) == 2 and all(0 <= a <= 1 for a in dead["accuracies"])
    assert load_own_data(OwnDataConfig(path=str(data)), 0).kind == "classification"
    reg, _ = own_data_run(tmp_path / "reg", regression=True)
    assert main(["evaluate-dead-nodes", "--run", str(reg)]) == 2
    err = capsys.readouterr().err
    assert "own-data regression run (no accuracy)" in err and err.count("\n") == 1


def test_a_flocking_run_has_no_test_set_for_mesh_infer_but_takes_inputs(tmp_path, capsys):
    small = ["--set", "data.n_robots=6", "--set", "data.n_steps=5", "--set", "data.n_train=2", "--set",
             "data.n_val=1", "--set", "data.n_test=1", "--set", "data.eval_trajectories=1", "--set",
             "model.hidden=[4]", "--set", "model.n_shifts=1", "--set", "train.epochs=1"]  # fmt: skip
    run = tmp_path / "run"
    assert main(["train", "--task", "flocking", "--mode", "ideal", *small, "--out", str(run), "--quiet"]) == 0
    capsys.readouterr()
    write_state(run, {"endpoint": "tcp/127.0.0.1:9", "mesh": "none"})
    assert main(["mesh", "infer", "--run", str(run)]) == 2
    err = capsys.readouterr().err
    assert "runs the test set of source-localization and own-data runs, the run is 'flocking'" in err
    assert "--inputs X.npy" in err and err.count("\n") == 1
    ckpt = load_checkpoint(run)
    np.save(tmp_path / "x.npy", np.zeros((2, ckpt.graph.n_nodes, ckpt.weights.n_inputs)))
    assert main(["mesh", "infer", "--run", str(run), "--inputs", str(tmp_path / "x.npy")]) == 2
    assert "cannot open a Zenoh session to tcp/127.0.0.1:9" in capsys.readouterr().err  # past the checks


@pytest.mark.mesh
def test_python_api_runs_node_hosts_and_emulator_shards(tmp_path):
    """Mesh.start with node hosts and two emulator shards: every inference judged against the
    centralized model with the shards' round reports joined (a round counts once both reported)."""
    run, data = own_data_run(tmp_path)
    x_test, _ = load_test_split(OwnDataConfig(path=str(data)), 0)
    with Mesh.start(run, mesh="apish", batch=3, nodes_per_process=4, emulators=2) as mesh:
        pids = list(mesh.host.procs.pids().values())
        assert mesh._rounds.shards is not None and len(mesh._rounds.shards) == 2
        got = mesh.infer(x_test)
        assert got.ok and got.max_abs_diff < 1e-9 and got.missing_senders == []
        assert got.report["verdicts"] == {"correct": 2, "failed_clean": 0, "wrong": 0}
    assert_no_process_left(pids)
