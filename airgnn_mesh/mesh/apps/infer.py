"""``airgnn-mesh mesh infer``: a run's test set, or one's own inputs, through a running mesh.

The inputs come from :mod:`airgnn_mesh.mesh.apps.inputs` (the run's test split and its score,
or ``--inputs X.npy``, checked); they go through the mesh of a ``mesh up`` by the Python API
(:meth:`airgnn_mesh.mesh.apps.session.Mesh.attach`), every inference judged against the
centralized model on the same keyed draws (:mod:`airgnn_mesh.mesh.apps.evaluate`); the mesh's
outputs (S, N, C) optionally go to ``--out Y.npy``.
"""

from __future__ import annotations

import os

from ...checkpoint import load_checkpoint
from ..transport.run_state import MeshAddress
from .inputs import check_out_path, load_inputs, load_test_set, save_outputs, scored_test_set
from .session import Mesh

__all__ = ["infer_running_mesh", "load_test_set"]  # load_test_set: where callers have found it


def infer_running_mesh(
    run_dir: str,
    address: MeshAddress,
    samples: int | None = None,
    batch: int = 100,
    window: int = 2,
    seed: int | None = None,
    nodes: int | None = None,
    timeout_s: float = 30.0,
    inputs: str | os.PathLike | None = None,
    out: str | os.PathLike | None = None,
) -> dict:
    """Judge run ``run_dir``'s test set, or the inputs of file ``inputs`` (S, N, F0), on the mesh
    at ``address``; the report of :func:`airgnn_mesh.mesh.apps.evaluate.judged_report`, with
    ``outputs_file`` when the mesh's outputs (S, N, C) were written to ``out``. ``seed``: the
    channel seed (default the mesh's, else the run's); ``nodes``: node agents to wait for
    (default the mesh's). The checkpoint, the inputs and ``out``'s folder are checked before any
    network wait; inference ids continue above every id the mesh saw."""
    ckpt = load_checkpoint(run_dir)
    if inputs is None:
        ts = scored_test_set(ckpt, samples)
        x, labels = ts.x, {"labels": ts.y, "score": ts.score, "metric": ts.metric}
    else:
        x, labels = load_inputs(inputs, ckpt), {}
        x = x if samples is None else x[: int(samples)]
    out_path = None if out is None else check_out_path(out)
    with Mesh.attach(run_dir, address=address, nodes=nodes, seed=seed, timeout_s=timeout_s) as mesh:
        got = mesh.infer(x, batch=batch, window=window, **labels)
    report = got.report
    if out_path is not None:
        save_outputs(out_path, got.outputs)
        report |= {"outputs_file": str(out_path), "outputs_shape": list(got.outputs.shape)}
    return report
