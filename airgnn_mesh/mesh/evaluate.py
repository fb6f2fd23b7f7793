"""Decentralized inference over a test set, compared with the centralized model on the same draws.

Used by ``airgnn-mesh mesh infer`` and ``airgnn-mesh demo``. Inference ``base + b`` carries
test samples ``[b*B, (b+1)*B)`` (x: (B, N, F0)); the centralized reference re-draws the same
keyed realizations with that inference id and silences the senders the mesh reported
missing (tx_mask), so ``max_abs_diff`` is ~1e-15 on a healthy float64 mesh.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from ..checkpoint import Checkpoint


def test_set(ckpt: Checkpoint, samples: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The run's test inputs x (M, N, 1) and labels y (M,) (source localization)."""
    from ..config import RunConfig
    from ..tasks.source_localization import make_data

    run = RunConfig.from_dict(ckpt.config)
    if run.task != "source-localization":
        raise ValueError(f"mesh infer supports the source-localization task, the run is {run.task!r}")
    data = make_data(run.data, run.seed)
    if data.graph.n_nodes != ckpt.graph.n_nodes:
        raise ValueError(f"test data has {data.graph.n_nodes} nodes, the checkpoint's graph {ckpt.graph.n_nodes}")
    m = data.x_test.shape[0] if samples is None else min(int(samples), data.x_test.shape[0])
    return data.x_test[:m], data.y_test[:m]


def run_test_set(
    driver: Any,
    ckpt: Checkpoint,
    channel: Any,
    seed: int,
    x: np.ndarray,
    y: np.ndarray,
    batch: int = 100,
    window: int = 2,
    timeout_s: float = 30.0,
    base: int = 0,
) -> dict:
    """Run the mesh on (x, y) in batches and compare with the centralized model. Returns the report."""
    from ..tasks.source_localization import per_node_accuracy
    from .reference import CentralizedReference

    if batch < 1:
        raise ValueError(f"--batch must be >= 1, got {batch}")
    pin = getattr(driver, "pin_weights", None)  # the version the mesh serves now, for every batch
    served = pin() if pin is not None else None
    weights = ckpt.weights if served is None else served
    ref = CentralizedReference(weights, ckpt.graph, channel, seed)
    m = x.shape[0]
    starts = list(range(0, m, batch))
    jobs = [(base + j, x[s : s + batch]) for j, s in enumerate(starts)]
    mesh_out, cen_out, lat, missing_all, missing_per = [], [], [], set(), []
    t0 = time.perf_counter()
    for _inf, out, missing, latency in driver.run(jobs, window=window, timeout_s=timeout_s):
        lat.append(latency)
        mesh_out.append(out)
        missing_per.append(missing | _missing_of(out))
        missing_all |= missing
    wall = time.perf_counter() - t0
    for (inf, xb), silent in zip(jobs, missing_per):
        cen_out.append(ref.outputs(inf, xb, silenced=silent))
    mo, co = np.concatenate(mesh_out), np.concatenate(cen_out)  # (M, N, C)
    live = ~np.any(np.isnan(mo), axis=(0, 2))  # nodes that answered every inference
    diff = float(np.max(np.abs(mo[:, live] - co[:, live]))) if live.any() else float("nan")
    lat_ms = np.asarray(lat) * 1e3
    return {
        "nodes": int(live.sum()),
        "graph_nodes": int(ckpt.graph.n_nodes),
        "samples": int(m),
        "batch": int(batch),
        "accuracy_mesh": per_node_accuracy(mo[:, live], y),
        "accuracy_centralized": per_node_accuracy(co[:, live], y),
        "max_abs_diff": diff,
        "latency_ms_p50": float(np.percentile(lat_ms, 50)),
        "latency_ms_p99": float(np.percentile(lat_ms, 99)),
        "samples_per_s": float(m / wall) if wall > 0 else float("inf"),
        "missing_senders": sorted(int(i) for i in missing_all),
        "frames_rejected": int(driver.frames_rejected()),
        "channel": channel.describe(),
        "channel_seed": int(seed),
        "inferences": [base, base + len(jobs) - 1],
    }


def _missing_of(out: np.ndarray) -> set:
    """Nodes without output in this batch are the ones that did not transmit (dead)."""
    return set(np.flatnonzero(np.any(np.isnan(out), axis=(0, 2))).tolist())


def format_report(r: dict) -> str:
    lines = [
        f"mesh: {r['nodes']} nodes, {r['samples']} samples in batches of {r['batch']}, channel {r['channel']} "
        f"(seed {r['channel_seed']})",
        f"  accuracy  mesh {r['accuracy_mesh']:.4f}   centralized {r['accuracy_centralized']:.4f}   max |diff| "
        f"{r['max_abs_diff']:.3g}",
        f"  latency   p50 {r['latency_ms_p50']:.1f} ms   p99 {r['latency_ms_p99']:.1f} ms per batch;  "
        f"{r['samples_per_s']:.0f} samples/s",
        f"  missing senders {r['missing_senders'] or 'none'};  frames rejected {r['frames_rejected']}",
    ]
    if "ready_seconds" in r:
        lines.insert(1, f"  ready in {r['ready_seconds']:.1f} s")
    return "\n".join(lines)


def default_demo_dir() -> Path:
    return Path("runs") / "demo-quick"
