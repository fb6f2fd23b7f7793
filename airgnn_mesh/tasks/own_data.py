"""Your own graph and node data from one ``.npz`` file: format, validation, split (numpy only).

Format (docs/own-data.md), arrays of one ``numpy.savez`` file:

* ``edges`` (2, E) int: edge e carries node ``edges[0, e]``'s transmission to node
  ``edges[1, e]`` (PyG's ``edge_index``: row 0 source j, row 1 target i; give both directions
  for an undirected link). No self-loops (a node does not receive its own over-the-air
  transmission), no duplicate edges, indices in [0, N).
* ``x`` (S, N, F) float: S samples of F input values per node.
* ``y``: (S, N) int, a class 0..C-1 per node (node classification), or (S, N, C) float,
  C targets per node (node regression).
* optional ``split`` (S,) int: 0 train, 1 validation, 2 test (each non-empty); without it
  the samples are split at random (``data.val_fraction``, ``data.test_fraction``, seeded).
* optional ``edge_weight`` (E,) float: the shift weights (default 1); with
  ``data.normalize_graph`` the shift operator is ``S = A / lambda_max(A)``.
* optional ``positions`` (N, 2) float: node positions (for ``channel.path_loss``).

Every array is checked before use (:func:`load_own_data`); a bad file raises
:class:`DataFileError` with one line naming the file and the bad value; a disconnected graph
gives a :class:`DataFileWarning`.
"""

from __future__ import annotations

import hashlib
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..graph import Graph

KNOWN_ARRAYS = ("edges", "x", "y", "split", "edge_weight", "positions")
SPLIT_NAMES = ("train", "val", "test")  # the values 0, 1, 2 of ``split``


class DataFileError(ValueError):
    """A data file that cannot be used; the message names the file and the bad value."""


class DataFileWarning(UserWarning):
    """A data file that can be used but probably not as meant (a disconnected graph)."""


@dataclass(frozen=True)
class OwnDataConfig:
    """The ``data`` section of task ``own-data`` (``airgnn-mesh train --data FILE.npz``)."""

    path: str = ""  # the .npz file (format: module docstring, docs/own-data.md)
    sha256: str = ""  # the file's SHA-256, recorded by the training; a re-evaluation checks it
    val_fraction: float = 0.2  # without a ``split`` array: shares of the samples for validation
    test_fraction: float = 0.2  # ... and test (seeded: default_rng([seed, 0]))
    normalize_graph: bool = True  # S = A / lambda_max(A) (as the paper's tasks); false: S = A
    normalize_input: bool = True  # inputs times 1 / rms(training inputs), one constant shipped with the weights

    def __post_init__(self) -> None:
        if not self.path:
            raise ValueError("data.path is empty: name the data file (airgnn-mesh train --data FILE.npz)")
        for name in ("val_fraction", "test_fraction"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"data.{name} must be in (0, 1), got {getattr(self, name)!r}")
        if self.val_fraction + self.test_fraction >= 1.0:
            raise ValueError("data.val_fraction + data.test_fraction must be < 1 (some samples must train)")


@dataclass
class OwnData:
    """A validated data file: graph, inputs, targets and the split.

    Shapes: ``x`` (S, N, F) float64; ``y`` (S, N) int64 (classification) or (S, N, C) float64
    (regression); ``split`` (S,) 0/1/2. ``n_outputs``: C (classes or targets).
    """

    graph: Graph
    x: np.ndarray
    y: np.ndarray
    split: np.ndarray
    kind: str  # "classification" | "regression"
    n_outputs: int
    sha256: str

    def part(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of split ``name`` ("train", "val", "test"), in file order."""
        keep = self.split == SPLIT_NAMES.index(name)
        return self.x[keep], self.y[keep]

    def indices(self, name: str) -> np.ndarray:
        """The sample indices of split ``name`` in the file."""
        return np.flatnonzero(self.split == SPLIT_NAMES.index(name))


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise DataFileError(f"data file {path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise DataFileError(f"data file {path} is not a readable .npz ({type(exc).__name__}: {exc})") from None
    unknown = sorted(set(arrays) - set(KNOWN_ARRAYS))
    if unknown:
        raise DataFileError(f"data file {path}: unknown array {unknown[0]!r} (known: {', '.join(KNOWN_ARRAYS)})")
    for name in ("edges", "x", "y"):
        if name not in arrays:
            raise DataFileError(f"data file {path} lacks the array {name!r} (docs/own-data.md)")
    return arrays


def _finite_float(path: Path, name: str, a: np.ndarray, shape: tuple) -> np.ndarray:
    if a.dtype.kind != "f":
        raise DataFileError(f"data file {path}: {name} must be float, got dtype {a.dtype}")
    if a.shape != shape:
        raise DataFileError(f"data file {path}: {name} must have shape {shape}, got {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise DataFileError(f"data file {path}: {name}{list(where)} is {a[where]} (NaN or inf)")
    return a.astype(np.float64)


def _edges(path: Path, edges: np.ndarray, n_nodes: int) -> np.ndarray:
    if edges.dtype.kind not in "iu":
        raise DataFileError(f"data file {path}: edges must be integers, got dtype {edges.dtype}")
    if edges.ndim != 2 or edges.shape[0] != 2 or edges.shape[1] < 1:
        raise DataFileError(f"data file {path}: edges must have shape (2, E) with E >= 1, got {edges.shape}")
    e = edges.astype(np.int64)
    out = np.flatnonzero((e < 0).any(0) | (e >= n_nodes).any(0))
    if out.size:
        j, i = e[:, out[0]]
        raise DataFileError(f"data file {path}: edges[:, {out[0]}] = ({j}, {i}) is out of range [0, {n_nodes})")
    loops = np.flatnonzero(e[0] == e[1])
    if loops.size:
        raise DataFileError(
            f"data file {path}: edges[:, {loops[0]}] = ({e[0, loops[0]]}, {e[1, loops[0]]}) is a self-loop: "
            "a node does not receive its own over-the-air transmission (drop self-loops)"
        )
    key = e[0] * n_nodes + e[1]
    _, first, counts = np.unique(key, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = int(np.sort(np.flatnonzero(key == key[first[np.argmax(counts > 1)]]))[1])
        raise DataFileError(f"data file {path}: edges[:, {dup}] = ({e[0, dup]}, {e[1, dup]}) is a duplicate edge")
    return e


def _targets(path: Path, y: np.ndarray, s: int, n: int) -> tuple[np.ndarray, str, int]:
    if y.dtype.kind in "iu" and y.ndim == 2:
        if y.shape != (s, n):
            raise DataFileError(f"data file {path}: y (classes) must have shape ({s}, {n}), got {y.shape}")
        if y.min() < 0:
            raise DataFileError(f"data file {path}: y classes must be >= 0, got {int(y.min())}")
        n_classes = int(y.max()) + 1
        if n_classes < 2:
            raise DataFileError(f"data file {path}: y has a single class; node classification needs >= 2")
        return y.astype(np.int64), "classification", n_classes
    if y.dtype.kind == "f" and y.ndim == 3:
        return _finite_float(path, "y", y, (s, n, y.shape[2])), "regression", int(y.shape[2])
    raise DataFileError(
        f"data file {path}: y must be (S, N) int classes or (S, N, C) float targets, got {y.dtype} {y.shape}"
    )


def _split(path: Path, arrays: dict, s: int, cfg: OwnDataConfig, seed: int) -> np.ndarray:
    if "split" in arrays:
        split = arrays["split"]
        if split.dtype.kind not in "iu" or split.shape != (s,):
            raise DataFileError(f"data file {path}: split must be ({s},) int, got {split.dtype} {split.shape}")
        bad = np.flatnonzero((split < 0) | (split > 2))
        if bad.size:
            raise DataFileError(f"data file {path}: split[{bad[0]}] = {split[bad[0]]}, must be 0, 1 or 2")
        split = split.astype(np.int64)
    else:
        n_test, n_val = max(1, round(cfg.test_fraction * s)), max(1, round(cfg.val_fraction * s))
        if n_test + n_val >= s:
            raise DataFileError(f"data file {path}: {s} samples are too few to split into train, val and test")
        order = np.random.default_rng([int(seed), 0]).permutation(s)
        split = np.zeros(s, dtype=np.int64)
        split[order[:n_test]], split[order[n_test : n_test + n_val]] = 2, 1
    for code, name in enumerate(SPLIT_NAMES):
        if not (split == code).any():
            raise DataFileError(f"data file {path}: the {name} split is empty (no split == {code})")
    return split


def load_own_data(cfg: OwnDataConfig, seed: int) -> OwnData:
    """Read, validate and split ``cfg.path`` (module docstring). DataFileError before any use."""
    path = Path(cfg.path)
    arrays = _read(path)
    sha = file_sha256(path)
    if cfg.sha256 and cfg.sha256 != sha:
        raise DataFileError(
            f"data file {path} changed since the run was trained (sha256 {sha[:12]}..., the run's {cfg.sha256[:12]}...)"
        )
    x = arrays["x"]
    if x.ndim != 3 or x.shape[1] < 2 or x.shape[2] < 1:
        raise DataFileError(f"data file {path}: x must have shape (S, N, F) with N >= 2, got {x.shape}")
    s, n, f = x.shape
    x = _finite_float(path, "x", x, (s, n, f))
    edges = _edges(path, arrays["edges"], n)
    y, kind, n_outputs = _targets(path, arrays["y"], s, n)
    w = (
        None
        if "edge_weight" not in arrays
        else _finite_float(path, "edge_weight", arrays["edge_weight"], (edges.shape[1],))
    )
    pos = None if "positions" not in arrays else _finite_float(path, "positions", arrays["positions"], (n, 2))
    graph = Graph.from_edges(n, edges[0], edges[1], w, pos)
    _warn_if_disconnected(path, graph)
    if cfg.normalize_graph:
        graph = graph.normalized()
    return OwnData(graph, x, y, _split(path, arrays, s, cfg, seed), kind, n_outputs, sha)


def _warn_if_disconnected(path: Path, graph: Graph) -> None:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    adj = coo_matrix((np.ones(graph.n_edges), (graph.receivers, graph.senders)), shape=(graph.n_nodes,) * 2)
    n_parts, _ = connected_components(adj, directed=False)
    if n_parts > 1:
        warnings.warn(
            f"data file {path}: the graph has {n_parts} connected components: no information crosses between them",
            DataFileWarning,
            stacklevel=3,
        )


def load_test_split(cfg: OwnDataConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The test inputs (M, N, F) and targets of a trained run's data section (``cfg.sha256``
    checked): what ``mesh infer`` runs on an own-data run."""
    return load_own_data(cfg, seed).part("test")


def write_example(
    path: str | Path,
    n_nodes: int = 12,
    n_samples: int = 60,
    n_features: int = 2,
    n_classes: int = 3,
    regression: bool = False,
    seed: int = 0,
) -> Path:
    """Write a small synthetic data file in the format above (for docs, tests and a first try).

    Graph: a ring with chords, both directions of each link. Inputs: standard normal, F per
    node. Classification: a node's class is the tercile (for 3 classes) of the mean of input 0
    over its neighbours, so one shift of the graph carries what it needs. Regression: two
    targets per node, that neighbour mean and its own input 0 squared. A ``split`` of 60/20/20.
    """
    rng = np.random.default_rng(seed)
    links = [(i, (i + 1) % n_nodes) for i in range(n_nodes)] + [
        (i, (i + n_nodes // 3) % n_nodes) for i in range(0, n_nodes, 3)
    ]
    pairs = sorted({(a, b) for a, b in links if a != b} | {(b, a) for a, b in links if a != b})
    edges = np.array(pairs, dtype=np.int64).T  # (2, E): row 0 sender j, row 1 receiver i
    adj = np.zeros((n_nodes, n_nodes))
    adj[edges[1], edges[0]] = 1.0
    x = rng.normal(size=(n_samples, n_nodes, n_features))
    neighbour_mean = x[..., 0] @ (adj / adj.sum(1, keepdims=True)).T  # (S, N)
    if regression:
        y = np.stack([neighbour_mean, x[..., 0] ** 2], axis=-1)  # (S, N, 2) float
    else:
        edges_q = np.quantile(neighbour_mean, np.linspace(0, 1, n_classes + 1)[1:-1])
        y = np.digitize(neighbour_mean, edges_q).astype(np.int64)  # (S, N) classes 0..C-1
    n_val = n_test = n_samples // 5
    split = np.repeat([0, 1, 2], [n_samples - n_val - n_test, n_val, n_test])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, edges=edges, x=x, y=y, split=split)
    return path
