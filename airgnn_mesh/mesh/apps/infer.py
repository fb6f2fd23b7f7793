"""``airgnn-mesh mesh infer``: a source-localization run's test set through a running mesh.

The run's test split (the data its seed generates, :func:`load_test_set`) goes through the
mesh in batches, every inference judged against the centralized model on the same keyed
draws (:func:`airgnn_mesh.mesh.apps.evaluate.run_test_set`); the accuracy is the task's
per-node accuracy.
"""

from __future__ import annotations

import numpy as np

from ...checkpoint import Checkpoint, load_checkpoint
from ...config import RunConfig
from ...tasks.source_localization import make_data, per_node_accuracy
from ..transport.driver import ZenohDriver
from ..transport.run_state import MeshAddress
from ..transport.runinfo import channel_seed, run_test_channel
from ..transport.session import open_client
from .evaluate import run_test_set


def load_test_set(ckpt: Checkpoint, samples: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The run's first ``samples`` test inputs x (M, N, 1) and labels y (M,) (all: None)."""
    run = RunConfig.from_dict(ckpt.config)
    if run.task != "source-localization":
        raise ValueError(f"mesh infer supports the source-localization task, the run is {run.task!r}")
    data = make_data(run.data, run.seed)
    if data.graph.n_nodes != ckpt.graph.n_nodes:
        raise ValueError(f"test data has {data.graph.n_nodes} nodes, the checkpoint's graph {ckpt.graph.n_nodes}")
    m = data.x_test.shape[0] if samples is None else min(int(samples), data.x_test.shape[0])
    return data.x_test[:m], data.y_test[:m]


def infer_running_mesh(
    run_dir: str,
    address: MeshAddress,
    samples: int | None = None,
    batch: int = 100,
    window: int = 2,
    seed: int | None = None,
    nodes: int | None = None,
    timeout_s: float = 30.0,
) -> dict:
    """Judge run ``run_dir``'s test set on the mesh at ``address``; the report of
    :func:`run_test_set`. ``seed``: the channel seed (default the mesh's, else the run's);
    ``nodes``: node agents to wait for (default the mesh's). The checkpoint and the test set
    are read before any network wait; inference ids continue above every id the mesh saw."""
    ckpt = load_checkpoint(run_dir)
    x, y = load_test_set(ckpt, samples)
    seed = address.state.get("seed", channel_seed(ckpt)) if seed is None else seed
    with open_client(address.endpoint, address.zenoh_config) as session:
        drv = ZenohDriver(session, address.mesh, ckpt.graph.n_nodes, ckpt.weights.n_outputs)
        drv.wait_ready(int(address.state.get("nodes", ckpt.graph.n_nodes)) if nodes is None else nodes, timeout_s)
        return run_test_set(
            drv,
            ckpt,
            run_test_channel(ckpt),
            seed,
            x,
            y,
            batch,
            window,
            timeout_s,
            base=drv.next_inference(),
            accuracy=per_node_accuracy,
        )
