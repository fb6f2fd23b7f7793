"""``airgnn-mesh demo``: train (or reuse) the quick model, run it as a local mesh, compare.

:func:`ensure_demo_model` trains the quick model of a task once (reused afterwards; one torch
thread, so the seeded training gives the same checkpoint everywhere). :func:`run_demo` starts
the mesh of a run (source localization or own data) on this host, judges its test set against the
centralized model and stops the mesh; the flocking demo is
:func:`airgnn_mesh.mesh.apps.flocking_demo.run_flocking_demo`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ...checkpoint import CHECKPOINT_NAME, load_checkpoint
from ...config import resolve
from ..deploy.launch import launch
from ..deploy.procs import MeshSpec
from ..transport.runinfo import channel_seed, run_test_channel
from .evaluate import run_test_set
from .inputs import scored_test_set

DEFAULT_RUNS = {"source-localization": Path("runs") / "demo-quick", "flocking": Path("runs") / "demo-flocking"}


def _single_thread() -> None:
    """One torch thread for the demo's training: multi-threaded CPU reductions sum in another order,
    so the seeded training would not give the same checkpoint from run to run and machine to machine."""
    import torch

    torch.set_num_threads(1)


def ensure_demo_model(run_dir: Path, task: str, mode: str, seed: int, quiet: bool = False, log: Any = None) -> None:
    """Train the quick ``task`` model of ``mode`` into ``run_dir`` unless it holds one."""
    run_dir = Path(run_dir)
    if (run_dir / CHECKPOINT_NAME).exists():
        print(f"reusing the model in {run_dir}", file=log, flush=True)
        return
    from ...train import train_run

    what = "flocking " if task == "flocking" else ""
    print(
        f"no model in {run_dir}: training the quick {what}{mode} model (once; reused afterwards)",
        file=log,
        flush=True,
    )
    _single_thread()  # reproducible: the same checkpoint as `train --threads 1`
    train_run(resolve(task, mode, preset="quick", seed=seed), run_dir, progress=not quiet)


def run_demo(
    run_dir: Path,
    nodes: int | None = None,
    mesh: str = "demo",
    samples: int | None = None,
    batch: int = 100,
    window: int = 2,
    timeout_s: float = 60.0,
    log: Any = None,
) -> dict:
    """The mesh of run ``run_dir`` (``nodes`` node agents, default every node) on this host: its
    test set judged (:func:`run_test_set`; source-localization and own-data runs), then the mesh
    stopped.
    Returns the report with ``ready_seconds``."""
    ckpt = load_checkpoint(run_dir)
    ts = scored_test_set(ckpt, samples)
    spec = MeshSpec(Path(run_dir), ckpt.graph.n_nodes if nodes is None else nodes, mesh=mesh)
    with launch(spec, ready_timeout_s=timeout_s) as lm:
        print(
            f"mesh up: {spec.n_nodes} node agents + channel emulator + weights service in {lm.ready_s:.1f} s "
            f"({spec.endpoint})",
            file=log,
            flush=True,
        )
        report = run_test_set(
            lm.driver,
            ckpt,
            run_test_channel(ckpt),
            channel_seed(ckpt),
            ts.x,
            ts.y,
            batch,
            window,
            timeout_s,
            accuracy=ts.score,
            metric=ts.metric,
        )
    report["ready_seconds"] = lm.ready_s
    return report
