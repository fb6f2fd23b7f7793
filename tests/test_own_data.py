"""train --data FILE.npz: the file format's validation, every mode, evaluate, compare (tiny sizes)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from airgnn_mesh import config
from airgnn_mesh.checkpoint import load_checkpoint
from airgnn_mesh.cli import main
from airgnn_mesh.tasks.own_data import (
    DataFileError,
    DataFileWarning,
    OwnDataConfig,
    file_sha256,
    load_own_data,
    load_test_split,
    write_example,
)
from airgnn_mesh.train import evaluate_run, train_run

SMALL = ["--set", "model.hidden=[6]", "--set", "model.n_shifts=2", "--set", "train.epochs=2"]


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    return write_example(tmp_path_factory.mktemp("data") / "example.npz", n_nodes=10, n_samples=40)


def edited(tmp_path, example, **arrays) -> str:
    """A copy of the example with ``arrays`` replaced (None: removed)."""
    z = dict(np.load(example))
    for k, v in arrays.items():
        z.pop(k) if v is None else z.__setitem__(k, v)
    path = tmp_path / "edited.npz"
    np.savez(path, **z)
    return str(path)


def test_the_example_file_loads_and_splits_as_its_split_array_says(example):
    data = load_own_data(OwnDataConfig(path=str(example)), seed=0)
    assert data.kind == "classification" and data.n_outputs == 3 and data.x.shape == (40, 10, 2)
    assert [data.indices(p).size for p in ("train", "val", "test")] == [24, 8, 8]
    assert data.graph.lambda_max() == pytest.approx(1.0) and data.sha256 == file_sha256(example)
    x, y = load_test_split(OwnDataConfig(path=str(example), sha256=data.sha256), 0)
    np.testing.assert_array_equal(x, data.x[32:])


def test_without_a_split_the_samples_are_split_at_random_by_seed(tmp_path, example):
    path = edited(tmp_path, example, split=None)
    a, b = (load_own_data(OwnDataConfig(path=path), s) for s in (0, 1))
    assert [a.indices(p).size for p in ("train", "val", "test")] == [24, 8, 8]
    assert not np.array_equal(a.indices("test"), b.indices("test"))
    np.testing.assert_array_equal(a.indices("test"), load_own_data(OwnDataConfig(path=path), 0).indices("test"))


EDGES = np.array([[0, 1, 1, 2], [1, 0, 2, 1]])
BAD = [
    ({"edges": EDGES.astype(float)}, "edges must be integers"),
    ({"edges": EDGES[:1]}, "edges must have shape (2, E)"),
    ({"edges": np.array([[0, 10], [1, 0]])}, "edges[:, 1] = (10, 0) is out of range [0, 10)"),
    ({"edges": np.array([[0, 3], [1, 3]])}, "edges[:, 1] = (3, 3) is a self-loop"),
    ({"edges": np.array([[0, 1, 0], [1, 0, 1]])}, "edges[:, 2] = (0, 1) is a duplicate edge"),
    ({"x": np.ones((40, 10, 2), dtype=np.int64)}, "x must be float"),
    ({"x": np.ones((40, 10))}, "x must have shape (S, N, F)"),
    ({"x": np.where(np.arange(800).reshape(40, 10, 2) == 7, np.nan, 1.0)}, "x[0, 3, 1] is nan"),
    ({"y": np.zeros((40, 9), dtype=np.int64)}, "y (classes) must have shape (40, 10)"),
    ({"y": np.zeros((40, 10), dtype=np.int64)}, "a single class"),
    ({"y": np.full((40, 10, 1), np.inf)}, "y[0, 0, 0] is inf"),
    ({"y": np.zeros((40, 10), dtype=bool)}, "y must be (S, N) int classes or (S, N, C) float targets"),
    ({"split": np.full(40, 3)}, "split[0] = 3"),
    ({"split": np.zeros(40, dtype=np.int64)}, "the val split is empty"),
    ({"x": None}, "lacks the array 'x'"),
    ({"labels": np.zeros(3)}, "unknown array 'labels'"),
]


@pytest.mark.parametrize("arrays, needle", BAD, ids=[n for _, n in BAD])
def test_a_bad_file_is_refused_with_one_line_naming_the_value(tmp_path, example, arrays, needle):
    path = edited(tmp_path, example, **arrays)
    with pytest.raises(DataFileError) as exc:
        load_own_data(OwnDataConfig(path=path), 0)
    assert needle in str(exc.value) and "\n" not in str(exc.value) and path in str(exc.value)


def test_unreadable_missing_and_changed_files_are_refused(tmp_path, example):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DataFileError, match="not a readable .npz"):
        load_own_data(OwnDataConfig(path=str(tmp_path / "junk.npz")), 0)
    with pytest.raises(DataFileError, match="no such file"):
        load_own_data(OwnDataConfig(path=str(tmp_path / "none.npz")), 0)
    with pytest.raises(DataFileError, match="changed since the run was trained"):
        load_own_data(OwnDataConfig(path=str(example), sha256="0" * 64), 0)
    with pytest.raises(config.ConfigError, match="data.path is empty"):
        config.resolve("own-data", "ideal")


def test_a_disconnected_graph_is_a_warning(tmp_path, example):
    path = edited(tmp_path, example, edges=EDGES)
    with pytest.warns(DataFileWarning, match="8 connected components"):
        load_own_data(OwnDataConfig(path=path), 0)


@pytest.mark.parametrize("mode", config.MODES)
def test_every_mode_trains_evaluates_and_records_the_file(tmp_path, example, mode, capsys):
    out = tmp_path / "run"
    assert main(["train", "--data", str(example), "--mode", mode, *SMALL, "--out", str(out), "--quiet", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["task"] == "own-data" and summary["kind"] == "classification"
    assert 0.0 <= summary["test_accuracy"] <= 1.0 and summary["data"]["sha256"] == file_sha256(example)
    c = load_checkpoint(out)
    assert c.config["model"]["in_features"] == 2 and c.config["model"]["readout"] == 3
    assert c.extra["test_indices"] == list(range(32, 40)) and c.extra["data_sha256"] == file_sha256(example)
    again = evaluate_run(out)
    assert again["test_accuracy"] == pytest.approx(summary["test_accuracy"], abs=1e-12)
    assert "val_accuracy" in (out / "history.csv").read_text().splitlines()[0]


def test_regression_with_dead_nodes_and_evaluate_under_another_channel(tmp_path):
    path = write_example(tmp_path / "reg.npz", n_nodes=10, n_samples=40, regression=True)
    cfg = config.resolve("own-data", "airgnn-nocsi", "quick", 0, {
        "data": {"path": str(path)}, "model": {"hidden": [6], "n_shifts": 2},
        "train": {"epochs": 3, "dead_node_probability": 0.2}})  # fmt: skip
    m = train_run(cfg, tmp_path / "run", progress=False)
    assert m["kind"] == "regression" and m["test_metric_name"] == "rmse" and m["test_rmse"] > 0
    assert m["config"]["model"]["readout"] == 2
    ideal = evaluate_run(tmp_path / "run", test_channel="ideal")
    noisy = evaluate_run(tmp_path / "run", {"channel": {"snr_db": "0"}})
    assert ideal["test_channel"]["fading"] == "ideal" and noisy["test_rmse"] != ideal["test_rmse"]


def test_compare_on_own_data_reuses_its_runs(tmp_path, example, capsys):
    argv = [
        "compare",
        "--data",
        str(example),
        "--seeds",
        "1",
        *SMALL,
        "--out",
        str(tmp_path / "c"),
        "--quiet",
        "--json",
    ]
    assert main(argv) == 0
    table = json.loads(capsys.readouterr().out)
    assert table["task"] == "own-data" and [r["mode"] for r in table["rows"]][:2] == ["ideal", "gnn-air"]
    stamp = (tmp_path / "c" / "ideal" / "seed-0" / "metrics.json").stat().st_mtime_ns
    assert main(argv) == 0
    assert (tmp_path / "c" / "ideal" / "seed-0" / "metrics.json").stat().st_mtime_ns == stamp  # cache hit


def test_cli_errors_of_own_data_are_one_line(tmp_path, example, capsys):
    cases = [
        (["train", "--data", str(tmp_path / "none.npz"), "--mode", "ideal", "--out", str(tmp_path / "o")], "no such"),
        (["train", "--data", str(example), "--task", "flocking", "--mode", "ideal", "--out", "o"], "task own-data"),
        (["train", "--data", edited(tmp_path, example, edges=EDGES.T.copy()), "--mode", "ideal", "--out", "o"],
         "edges must have shape (2, E)"),
    ]  # fmt: skip
    for argv, needle in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("airgnn-mesh: error:") and needle in err and err.count("\n") == 1
    assert main(["train", "--data", edited(tmp_path, example, edges=EDGES), "--mode", "ideal", *SMALL, "--quiet",
                 "--out", str(tmp_path / "w")]) == 0  # fmt: skip
    assert "airgnn-mesh: warning: data file" in capsys.readouterr().err
