"""A trainer publishing each best model to a running mesh, which switches to it between inferences.

1. Trains a first model for one epoch on a small own-data file
   (``airgnn_mesh.tasks.own_data.write_example``: a ring with chords, three classes per node) and
   starts a local mesh of it (``airgnn_mesh.Mesh.start``; like ``airgnn-mesh mesh up`` it writes
   ``<run>/mesh/state.json``, which is how a publisher finds the mesh). The mesh runs weights
   version 1; the test inputs go through it.
2. Trains a second model on the same graph with the same architecture for more epochs and
   publishes every new best model to the mesh while it runs: ``MeshPublisher`` and the training's
   ``on_best`` hook, the machinery of ``airgnn-mesh train ... --publish-to RUN``. The weights
   service adopts each version and the node agents switch between inferences.
3. Waits until every node runs the last version, runs the test inputs again, and checks the
   mesh's outputs against the centralized model built from the second run's final checkpoint on
   the same channel draws: the mesh now runs that model.

    python examples/03_publish_to_mesh.py [--nodes 12] [--epochs 8] [--out DIR] [--json]

The same works against a mesh started elsewhere: ``airgnn-mesh mesh up --run RUN`` in another
terminal, then ``MeshPublisher(RUN)`` here (and ``Mesh.attach(RUN)`` to run inputs on it).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from airgnn_mesh import Mesh
from airgnn_mesh.checkpoint import load_checkpoint
from airgnn_mesh.config import resolve
from airgnn_mesh.mesh.apps.publish_to import MeshPublisher
from airgnn_mesh.mesh.apps.reference import CentralizedReference
from airgnn_mesh.tasks.own_data import write_example
from airgnn_mesh.train import train_run


def own_data_config(data_file: Path, epochs: int, seed: int):
    """The run config: an own-data run over Rayleigh fading without CSI, a small network."""
    return resolve(
        "own-data",
        "airgnn-nocsi",
        preset="quick",
        seed=seed,
        overrides={
            "data": {"path": str(data_file)},
            "model": {"hidden": [16], "n_shifts": 2},
            "train": {"epochs": epochs, "lr": 1e-2},
        },
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nodes", type=int, default=12, help="graph nodes = node agents (default 12)")
    parser.add_argument("--samples", type=int, default=200, help="samples in the data file (default 200)")
    parser.add_argument("--epochs", type=int, default=8, help="epochs of the second training (default 8)")
    parser.add_argument("--out", default=None, help="folder for the data file and the runs (default: a temporary one)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON line")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        data_file = write_example(out / "ring.npz", n_nodes=args.nodes, n_samples=args.samples)
        with np.load(data_file) as arrays:
            test = arrays["split"] == 2
            x_test, y_test = arrays["x"][test], arrays["y"][test]  # (M, N, 2), (M, N)

        def accuracy(outputs: np.ndarray) -> float:
            return float(np.mean(outputs.argmax(-1) == y_test))

        first = out / "first"
        train_run(own_data_config(data_file, 1, seed=0), first, progress=False)  # 1. the mesh's model
        with Mesh.start(first, mesh="publish-example") as mesh:
            before = mesh.infer(x_test, batch=len(x_test))  # one inference of the whole test set

            # 2. a second training; each new best goes to the running mesh as the next version
            second = out / "second"
            with MeshPublisher(first) as publisher:
                metrics = train_run(
                    own_data_config(data_file, args.epochs, seed=1),
                    second,
                    progress=False,
                    on_best=lambda weights, graph, info: publisher.publish(weights, graph),
                )
            versions = publisher.published

            # 3. the mesh on the last version equals the final checkpoint's model on its draws
            mesh.wait_weights_version(versions[-1])
            after = mesh.infer(x_test, batch=len(x_test))
            final = load_checkpoint(second)
            reference = CentralizedReference(final.weights, final.graph, mesh.channel, mesh.seed)
            want = reference.outputs(after.inferences[0]["inference"], x_test)  # (M, N, 3)
            result = {
                "nodes": args.nodes,
                "published_versions": versions,
                "weights_version_before": before.report["weights_version"],
                "weights_version_after": after.report["weights_version"],
                "mesh_accuracy_before": accuracy(before.outputs),
                "mesh_accuracy_after": accuracy(after.outputs),
                "training_test_accuracy": metrics["test_accuracy"],
                "verdicts_after": after.verdicts,
                "max_abs_diff_to_final_model": float(np.max(np.abs(after.outputs - want))),
            }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"published versions {versions}; the mesh ran version {result['weights_version_before']} "
            f"(accuracy {result['mesh_accuracy_before']:.4f}), then version {result['weights_version_after']} "
            f"(accuracy {result['mesh_accuracy_after']:.4f}); max |mesh - final checkpoint's model| "
            f"{result['max_abs_diff_to_final_model']:.2g}"
        )


if __name__ == "__main__":
    main()
