"""Decentralized inference over a test set, each inference judged against the centralized model.

Used by ``airgnn-mesh mesh infer`` and ``airgnn-mesh demo`` (:mod:`airgnn_mesh.mesh.apps.infer`,
which loads a run's test set and passes it in). Inference ``base + b`` carries
test samples ``[b*B, (b+1)*B)`` (x: (B, N, F0)). Every inference is judged per round, as the
fault scenarios judge it (:func:`airgnn_mesh.mesh.core.judge.judge`): the emulator reports each
round's missing senders (dead or late past the deadline), and the outputs of the nodes that
answered must equal the centralized model with exactly those senders silenced in exactly
those rounds (the same keyed realizations). A node that dies mid-inference transmitted in the
rounds before, so silencing it for the whole inference would be wrong. Verdicts: ``correct``
(max |mesh - semantics| below ``judge.TOLERANCE``; ~1e-15 on a float64 mesh, whatever died),
``failed_clean`` (the inference reported a failure: a timeout, a node error) and ``wrong``.
Task-agnostic: the inputs, labels and the accuracy function come from the caller.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ...checkpoint import Checkpoint
from ..core.judge import Verdict, judge
from ..transport.round_log import RoundLog
from .reference import CentralizedReference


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
    on_inference: Callable[[int], None] | None = None,
    *,
    accuracy: Callable[[np.ndarray, np.ndarray], float],
) -> dict:
    """Run the mesh on (x (M, N, F0), y) in batches, judge every inference, and report.

    ``driver``: a :class:`airgnn_mesh.mesh.transport.driver.ZenohDriver`; the emulator's round
    reports are read from its session (of every emulator shard that answers when the run starts).
    ``on_inference(k)``: called after the k-th inference
    (0-based) is judged. ``accuracy(outputs (M', N', C), y (M',))``: the task's score of the
    answering nodes (e.g. :func:`airgnn_mesh.tasks.source_localization.per_node_accuracy`).
    Accuracies count the inferences judged correct and the nodes that answered every one of
    them; ``max_abs_diff`` is the largest deviation over the correct inferences."""
    if batch < 1:
        raise ValueError(f"--batch must be >= 1, got {batch}")
    # subscribed before the first round; with emulator shards, a round counts once every shard answering now reported it
    rounds = RoundLog(driver.session, driver.mesh, driver.emulator_shards())
    served = driver.pin_weights()  # the version the mesh serves now, for every batch
    weights = ckpt.weights if served is None else served
    references = {
        int(driver.weights_version or weights.version): CentralizedReference(weights, ckpt.graph, channel, seed)
    }
    n_rounds = sum(layer.n_shifts for layer in weights.layers)
    m = x.shape[0]
    jobs = [(base + j, x[s : s + batch], y[s : s + batch]) for j, s in enumerate(range(0, m, batch))]
    labels = {inf: yb for inf, _, yb in jobs}
    verdicts: list[dict] = []
    mesh_out, cen_out, ys, lat, missing_all = [], [], [], [], set()
    t0 = time.perf_counter()
    stream = driver.run_results(((inf, xb) for inf, xb, _ in jobs), window=window, timeout_s=timeout_s)
    for k, (inf, xb, result, error, latency) in enumerate(stream):
        lat.append(latency)
        if result is None:
            v = Verdict("failed_clean", error or "no result")
        else:
            v = judge(
                result,
                xb,
                rounds.wait(inf, n_rounds, timeout_s=min(timeout_s, 5.0)),
                references,
                driver.weights_version,
            )
            missing_all |= result.missing
        verdicts.append(
            {
                "inference": int(inf),
                "outcome": v.outcome,
                "detail": v.detail,
                "max_abs_diff": v.max_abs_diff,
                "answered": int(v.answered),
            }
        )
        if v.outcome == "correct":
            mesh_out.append(result.outputs)
            cen_out.append(v.reference)
            ys.append(labels[inf])
        if on_inference is not None:
            on_inference(k)
    wall = time.perf_counter() - t0
    counts = {o: sum(v["outcome"] == o for v in verdicts) for o in OUTCOMES}
    report = {
        "graph_nodes": int(ckpt.graph.n_nodes),
        "samples": int(m),
        "batch": int(batch),
        "inferences": [base, base + len(jobs) - 1],
        "verdicts": counts,
        "failed_clean": [v for v in verdicts if v["outcome"] == "failed_clean"],
        "wrong": [v for v in verdicts if v["outcome"] == "wrong"],
        "latency_ms_p50": float(np.percentile(np.asarray(lat) * 1e3, 50)),
        "latency_ms_p99": float(np.percentile(np.asarray(lat) * 1e3, 99)),
        "samples_per_s": float(m / wall) if wall > 0 else float("inf"),
        "missing_senders": sorted(int(i) for i in missing_all),
        "frames_rejected": int(driver.frames_rejected()) + rounds.rejected,
        "channel": channel.describe(),
        "channel_seed": int(seed),
        "weights_version": int(driver.weights_version),
    }
    report |= _scores(verdicts, mesh_out, cen_out, ys, accuracy)
    return report


OUTCOMES = ("correct", "failed_clean", "wrong")


def _scores(verdicts: list[dict], mesh_out: list, cen_out: list, ys: list, accuracy: Callable) -> dict:
    """Accuracies of the mesh and the centralized model over the correct inferences' outputs
    (each (B, N, C)) and labels, on the nodes that answered every one of them (NaN: none)."""
    if not mesh_out:
        return {
            "nodes": 0,
            "samples_judged_correct": 0,
            "accuracy_mesh": float("nan"),
            "accuracy_centralized": float("nan"),
            "max_abs_diff": float("nan"),
        }
    mo, co, yy = np.concatenate(mesh_out), np.concatenate(cen_out), np.concatenate(ys)  # (M', N, C), (M',)
    live = ~np.any(np.isnan(mo), axis=(0, 2))  # nodes that answered every correct inference
    return {
        "nodes": int(live.sum()),
        "samples_judged_correct": int(mo.shape[0]),
        "accuracy_mesh": accuracy(mo[:, live], yy),
        "accuracy_centralized": accuracy(co[:, live], yy),
        "max_abs_diff": max(v["max_abs_diff"] for v in verdicts if v["outcome"] == "correct"),
    }


def format_report(r: dict) -> str:
    c = r["verdicts"]
    lines = [
        f"mesh: {r['nodes']} nodes, {r['samples']} samples in batches of {r['batch']}, channel {r['channel']} "
        f"(seed {r['channel_seed']}), weights version {r['weights_version']}",
        f"  inferences {c['correct']} correct, {c['failed_clean']} failed cleanly, {c['wrong']} wrong "
        f"(judged per round against the centralized model)",
        f"  accuracy  mesh {r['accuracy_mesh']:.4f}   centralized {r['accuracy_centralized']:.4f}   max |diff| "
        f"{r['max_abs_diff']:.3g} (over the {r['samples_judged_correct']} samples of the correct inferences)",
        f"  latency   p50 {r['latency_ms_p50']:.1f} ms   p99 {r['latency_ms_p99']:.1f} ms per batch;  "
        f"{r['samples_per_s']:.0f} samples/s",
        f"  missing senders {r['missing_senders'] or 'none'};  frames rejected {r['frames_rejected']}",
    ]
    for v in r["failed_clean"][:10]:
        lines.append(f"  failed cleanly: inference {v['inference']}: {v['detail']}")
    if len(r["failed_clean"]) > 10:
        lines.append(f"  ... and {len(r['failed_clean']) - 10} more failed cleanly")
    for v in r["wrong"]:
        lines.append(f"  WRONG: inference {v['inference']}: {v['detail']}")
    if "ready_seconds" in r:
        lines.insert(1, f"  ready in {r['ready_seconds']:.1f} s")
    return "\n".join(lines)
