"""Your own graph and data: from an .npz file to a mesh of processes, compared with the centralized model.

1. Writes a data file in the format of ``airgnn-mesh train --data`` (docs/own-data.md): a random
   geometric graph as a PyG-style ``edges`` (2, E) array, two readings per node ``x`` (S, N, 2),
   and a class per node ``y`` (S, N): 1 where the mean of reading 0 over the node and its
   neighbours exceeds that of reading 1 (what one shift of the graph can tell), and a split.
2. Trains an AirGNN on it over Rayleigh fading without CSI (mode ``airgnn-nocsi``), as
   ``airgnn-mesh train --data FILE --mode airgnn-nocsi`` does.
3. Starts a local mesh of the run (``airgnn_mesh.Mesh``: one process per node, a channel
   emulator, a weights service), runs the test inputs through it, and compares: every output of
   every node equals the centralized model's on the same channel draws, and both classify alike.

    python examples/02_own_data_to_mesh.py [--nodes 12] [--samples 400] [--epochs 10] [--out DIR] [--json]

Takes about 15 s on a CPU at the defaults, most of it starting the processes. The mesh is
stopped when the script leaves the ``with`` block, whatever happens.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.sparse.csgraph import connected_components

from airgnn_mesh import Mesh
from airgnn_mesh.config import resolve
from airgnn_mesh.train import train_run


def geometric_edges(n_nodes: int, radius: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, 2) in the unit square and the edges (2, E) of node pairs closer than
    ``radius`` (both directions: row 0 the source j, row 1 the target i; no self-loops); the
    first draw of a connected graph."""
    while True:
        pos = rng.uniform(size=(n_nodes, 2))
        close = np.linalg.norm(pos[:, None] - pos[None], axis=-1) < radius
        np.fill_diagonal(close, False)
        if connected_components(close, directed=False)[0] == 1:
            target, source = np.nonzero(close)
            return pos, np.stack([source, target])


def write_data_file(path: Path, n_nodes: int, n_samples: int, seed: int) -> dict:
    """The data file of step 1 (module docstring); returns its arrays."""
    rng = np.random.default_rng(seed)
    pos, edges = geometric_edges(n_nodes, radius=1.6 / np.sqrt(n_nodes), rng=rng)
    adj = np.zeros((n_nodes, n_nodes))
    adj[edges[1], edges[0]] = 1.0  # adj[i, j] = 1 for an edge j -> i
    x = rng.normal(size=(n_samples, n_nodes, 2))  # (S, N, 2) two readings per node
    mix = (adj + np.eye(n_nodes)) / (adj.sum(1, keepdims=True) + 1.0)  # the node and its neighbours
    local_mean = np.einsum("ij,sjf->sif", mix, x)  # (S, N, 2)
    y = (local_mean[..., 0] > local_mean[..., 1]).astype(np.int64)  # (S, N) classes 0 / 1
    n_val = n_test = n_samples // 5
    split = np.repeat([0, 1, 2], [n_samples - n_val - n_test, n_val, n_test])  # train / val / test
    arrays = {"edges": edges, "x": x, "y": y, "split": split, "positions": pos}
    np.savez(path, **arrays)
    return arrays


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nodes", type=int, default=12, help="graph nodes = node agents (default 12)")
    parser.add_argument("--samples", type=int, default=400, help="samples in the data file (default 400)")
    parser.add_argument("--epochs", type=int, default=10, help="training epochs (default 10)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="folder for the data file and the run (default: a temporary one)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON line")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        out.mkdir(parents=True, exist_ok=True)
        data_file = out / "own-data.npz"
        arrays = write_data_file(data_file, args.nodes, args.samples, args.seed)

        # 2. train: the preset's model with a smaller network, the file's input and output sizes
        cfg = resolve(
            "own-data",
            "airgnn-nocsi",
            preset="quick",
            seed=args.seed,
            overrides={
                "data": {"path": str(data_file)},
                "model": {"hidden": [16], "n_shifts": 2},
                "train": {"epochs": args.epochs, "lr": 1e-2},
            },
        )
        run = out / "run"
        metrics = train_run(cfg, run, progress=False)

        # 3. the test inputs through a mesh of processes, every inference judged
        test = arrays["split"] == 2
        x_test, y_test = arrays["x"][test], arrays["y"][test]  # (M, N, 2), (M, N)
        t0 = time.perf_counter()
        with Mesh.start(run, mesh="own-data-example") as mesh:
            got = mesh.infer(x_test, batch=50)  # outputs (M, N, 2): each node's two class scores
            ready_s = mesh.ready_s
        result = {
            "nodes": args.nodes,
            "edges": int(arrays["edges"].shape[1]),
            "test_samples": int(x_test.shape[0]),
            "epochs": args.epochs,
            "training_test_accuracy": metrics["test_accuracy"],  # the trainer's test, other channel draws
            "mesh_accuracy": float(np.mean(got.outputs.argmax(-1) == y_test)),
            "centralized_accuracy": float(np.mean(got.centralized.argmax(-1) == y_test)),
            "max_abs_diff": got.max_abs_diff,  # |mesh - centralized| over every output of every node
            "verdicts": got.verdicts,
            "missing_senders": got.missing_senders,
            "outputs_shape": list(got.outputs.shape),
            "mesh_ready_s": ready_s,
            "mesh_wall_s": time.perf_counter() - t0,
        }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{result['nodes']} nodes, {result['edges']} edges; {result['test_samples']} test samples through the mesh "
            f"(ready in {ready_s:.1f} s): inferences {got.verdicts}; accuracy mesh {result['mesh_accuracy']:.4f}, "
            f"centralized {result['centralized_accuracy']:.4f} "
            f"(training's test {result['training_test_accuracy']:.4f}); "
            f"max |mesh - centralized| {result['max_abs_diff']:.2g}"
        )


if __name__ == "__main__":
    main()
