"""What goes through a mesh: a run's test set and its score, or one's own inputs, checked.

* :func:`scored_test_set`: the run's test split and its score -- source localization (the data
  its seed generates; per-node accuracy, one label per sample) and own data (``train --data``:
  the file's test split, :func:`airgnn_mesh.tasks.own_data.load_test_split`; labels per node,
  accuracy for classes, rmse for regression targets).
* :func:`check_inputs` / :func:`load_inputs`: one's own inputs x (S, N, F0) (an array, or the
  ``--inputs X.npy`` of ``mesh infer``), checked against the run's graph and model.
* :func:`check_out_path` / :func:`save_outputs`: ``mesh infer --out Y.npy``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...checkpoint import Checkpoint
from ...config import RunConfig


@dataclass(frozen=True)
class ScoredInputs:
    """A run's test inputs ``x`` (M, N, F0) and labels ``y`` ((M,) one per sample, (M, N)
    classes or (M, N, C) targets per node), and the score the report gives: ``score(outputs
    (M', N', C), labels)`` named ``metric`` (``accuracy`` or ``rmse``)."""

    x: np.ndarray
    y: np.ndarray
    metric: str
    score: Callable[[np.ndarray, np.ndarray], float]


def node_accuracy(outputs: np.ndarray, labels: np.ndarray) -> float:
    """Own-data classification: accuracy over (sample, node) pairs (the training's metric)."""
    from ...training.predict import node_classification_metrics

    return node_classification_metrics(outputs, labels)["accuracy"]


def node_rmse(outputs: np.ndarray, targets: np.ndarray) -> float:
    """Own-data regression: rmse over (sample, node, output) entries (the training's metric)."""
    from ...training.predict import node_regression_metrics

    return node_regression_metrics(outputs, targets)["rmse"]


def scored_test_set(ckpt: Checkpoint, samples: int | None = None) -> ScoredInputs:
    """The run's first ``samples`` test samples (all: None) and their score (module docstring).
    ValueError naming the task for a run without a test set of inputs (flocking runs closed
    loop: ``airgnn-mesh demo flocking``; ``--inputs`` serves any run)."""
    run = RunConfig.from_dict(ckpt.config)
    if run.task == "source-localization":
        from ...tasks.source_localization import make_data, per_node_accuracy

        data = make_data(run.data, run.seed)
        x, y, metric, score = data.x_test, data.y_test, "accuracy", per_node_accuracy
        n_nodes = data.graph.n_nodes
    elif run.task == "own-data":
        from ...tasks.own_data import load_test_split

        x, y = load_test_split(run.data, run.seed)  # refuses a file that changed since training
        metric, score = ("accuracy", node_accuracy) if y.ndim == 2 else ("rmse", node_rmse)
        n_nodes = x.shape[1]
    else:
        raise ValueError(
            f"mesh infer runs the test set of source-localization and own-data runs, the run is {run.task!r} "
            "(give your own inputs with --inputs X.npy; closed-loop flocking: 'airgnn-mesh demo flocking --run RUN')"
        )
    if n_nodes != ckpt.graph.n_nodes:
        raise ValueError(f"test data has {n_nodes} nodes, the checkpoint's graph {ckpt.graph.n_nodes}")
    m = x.shape[0] if samples is None else min(int(samples), x.shape[0])
    return ScoredInputs(x[:m], y[:m], metric, score)


def load_test_set(ckpt: Checkpoint, samples: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The run's first ``samples`` test inputs x (M, N, F0) and labels y (all: None); :func:`scored_test_set`."""
    ts = scored_test_set(ckpt, samples)
    return ts.x, ts.y


def check_inputs(x: object, ckpt: Checkpoint, what: str = "inputs") -> np.ndarray:
    """Inputs for the mesh of ``ckpt``: x (S, N, F0) float, finite, N the graph's nodes and F0
    the model's inputs; returned as float64. ValueError with one line naming ``what`` and the
    bad value (dtype, shape, the first NaN or inf)."""
    a = np.asarray(x)
    n, f = int(ckpt.graph.n_nodes), int(ckpt.weights.n_inputs)
    if a.dtype.kind != "f":
        raise ValueError(f"{what} must be float, got dtype {a.dtype}")
    if a.ndim != 3 or a.shape[0] < 1 or a.shape[1:] != (n, f):
        raise ValueError(
            f"{what} must have shape (S, {n}, {f}) (samples, the graph's {n} nodes, the model's {f} inputs), "
            f"got {a.shape}"
        )
    bad = ~np.isfinite(a)
    if bad.any():
        where = [int(i) for i in np.argwhere(bad)[0]]
        raise ValueError(f"{what}{where} is {a[tuple(where)]} (NaN or inf)")
    return a.astype(np.float64)


def load_inputs(path: str | os.PathLike, ckpt: Checkpoint) -> np.ndarray:
    """The inputs of ``--inputs X.npy`` (a ``numpy.save`` file, no pickles), checked
    (:func:`check_inputs`). ValueError with one line naming the file."""
    try:
        x = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"--inputs {path}: not a readable .npy file ({type(exc).__name__}: {exc})") from None
    if not isinstance(x, np.ndarray):
        raise ValueError(f"--inputs {path}: an .npz archive, not one array (save it with numpy.save)")
    return check_inputs(x, ckpt, f"--inputs {path}: x")


def check_out_path(path: str | os.PathLike) -> Path:
    """``--out Y.npy``: its folder must exist (checked before any inference)."""
    p = Path(path)
    if not p.parent.is_dir():
        raise ValueError(f"--out {path}: no folder {p.parent}")
    if p.is_dir():
        raise ValueError(f"--out {path} is a folder; name a file, e.g. {p / 'outputs.npy'}")
    return p


def save_outputs(path: Path, outputs: np.ndarray) -> None:
    """Write the mesh's outputs (S, N, C) float64 to exactly ``path`` (written whole, then renamed)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.save(f, outputs)
    os.replace(tmp, path)
