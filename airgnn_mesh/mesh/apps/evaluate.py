"""Decentralized inference over a set of inputs, each inference judged against the centralized model.

Used by ``airgnn-mesh mesh infer``, ``airgnn-mesh demo`` and the Python API
(:class:`airgnn_mesh.mesh.apps.session.Mesh`), which load a run's test set or a user's inputs
(:mod:`airgnn_mesh.mesh.apps.inputs`) and pass them in. Inference ``base + b`` carries samples
``[b*B, (b+1)*B)`` (x: (B, N, F0)). Every inference is judged per round, as the fault
scenarios judge it (:func:`airgnn_mesh.mesh.core.judge.judge`): the emulator reports each
round's missing senders (dead or late past the deadline), and the outputs of the nodes that
answered must equal the centralized model with exactly those senders silenced in exactly
those rounds (the same keyed realizations). A node that dies mid-inference transmitted in the
rounds before, so silencing it for the whole inference would be wrong. Verdicts: ``correct``
(max |mesh - semantics| below ``judge.TOLERANCE``; ~1e-15 on a float64 mesh, whatever died),
``failed_clean`` (the inference reported a failure: a timeout, a node error) and ``wrong``.
Task-agnostic: the inputs, the labels (or none) and the score function come from the caller.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...checkpoint import Checkpoint
from ..core.judge import Verdict, judge
from ..transport.round_log import RoundLog
from .reference import CentralizedReference

OUTCOMES = ("correct", "failed_clean", "wrong")


@dataclass
class JudgedRun:
    """What the mesh gave for inputs x (M, N, F0), every inference judged.

    ``outputs`` (M, N, C): the mesh's outputs (NaN rows: a node gave none; NaN samples: the
    inference failed). ``centralized`` (M, N, C): what the judge compared them with, the
    centralized model on the same keyed draws with each round's missing senders silenced
    (NaN where no comparison was made: a failed inference). ``correct`` (M,): the samples of
    correct inferences. ``verdicts``: one dict per inference (``inference``, ``outcome``,
    ``detail``, ``max_abs_diff``, ``answered``). ``latency_s``: per inference, submit to
    judged outputs; ``wall_s``: the whole run."""

    outputs: np.ndarray
    centralized: np.ndarray
    correct: np.ndarray
    base: int
    batch: int
    verdicts: list[dict] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)
    missing: set = field(default_factory=set)
    wall_s: float = 0.0
    weights_version: int = 0

    def counts(self) -> dict:
        """Inferences per outcome: ``{"correct": k, "failed_clean": k, "wrong": k}``."""
        return {o: sum(v["outcome"] == o for v in self.verdicts) for o in OUTCOMES}


def judge_inputs(
    driver: Any,
    ckpt: Checkpoint,
    channel: Any,
    seed: int,
    x: np.ndarray,
    batch: int = 100,
    window: int = 2,
    timeout_s: float = 30.0,
    base: int = 0,
    on_inference: Callable[[int], None] | None = None,
    rounds: RoundLog | None = None,
) -> JudgedRun:
    """Run the mesh on x (M, N, F0) in batches of ``batch`` (``window`` in flight), judge every
    inference (module docstring) and return the :class:`JudgedRun`.

    ``driver``: a :class:`airgnn_mesh.mesh.transport.driver.ZenohDriver`; ``rounds``: the
    emulator's round reports (default: a RoundLog subscribed on the driver's session now,
    before the first round, of every emulator shard that answers). The weights are pinned to
    the version the mesh serves now (``ckpt``'s when no service answers). ``on_inference(k)``:
    called after the k-th inference (0-based) is judged."""
    if batch < 1:
        raise ValueError(f"--batch must be >= 1, got {batch}")
    if window < 1:
        raise ValueError(f"--window must be >= 1, got {window}")
    # subscribed before the first round; with emulator shards, a round counts once every shard answering now reported it
    rounds = RoundLog(driver.session, driver.mesh, driver.emulator_shards()) if rounds is None else rounds
    served = driver.pin_weights()  # the version the mesh serves now, for every batch
    weights = ckpt.weights if served is None else served
    references = {
        int(driver.weights_version or weights.version): CentralizedReference(weights, ckpt.graph, channel, seed)
    }
    n_rounds = sum(layer.n_shifts for layer in weights.layers)
    m = x.shape[0]
    starts = list(range(0, m, batch))
    shape = (m, int(ckpt.graph.n_nodes), int(weights.n_outputs))
    judged = JudgedRun(np.full(shape, np.nan), np.full(shape, np.nan), np.zeros(m, dtype=bool), base, batch)
    t0 = time.perf_counter()
    jobs = ((base + j, x[s : s + batch]) for j, s in enumerate(starts))
    stream = driver.run_results(jobs, window=window, timeout_s=timeout_s)
    for k, (inf, xb, result, error, latency) in enumerate(stream):
        judged.latency_s.append(latency)
        rows = slice(starts[k], starts[k] + xb.shape[0])
        if result is None:
            v = Verdict("failed_clean", error or "no result")
        else:
            rep = rounds.wait(inf, n_rounds, timeout_s=min(timeout_s, 5.0))
            v = judge(result, xb, rep, references, driver.weights_version)
            judged.missing |= result.missing
            judged.outputs[rows] = result.outputs
        if v.reference is not None:
            judged.centralized[rows] = v.reference
        judged.correct[rows] = v.outcome == "correct"
        judged.verdicts.append(
            {
                "inference": int(inf),
                "outcome": v.outcome,
                "detail": v.detail,
                "max_abs_diff": v.max_abs_diff,
                "answered": int(v.answered),
            }
        )
        if on_inference is not None:
            on_inference(k)
    judged.wall_s = time.perf_counter() - t0
    judged.weights_version = int(driver.weights_version)
    return judged


def run_test_set(
    driver: Any,
    ckpt: Checkpoint,
    channel: Any,
    seed: int,
    x: np.ndarray,
    y: np.ndarray | None,
    batch: int = 100,
    window: int = 2,
    timeout_s: float = 30.0,
    base: int = 0,
    on_inference: Callable[[int], None] | None = None,
    *,
    accuracy: Callable[[np.ndarray, np.ndarray], float] | None = None,
    metric: str = "accuracy",
    rounds: RoundLog | None = None,
) -> dict:
    """Run the mesh on (x (M, N, F0), y) in batches, judge every inference, and report
    (:func:`judge_inputs`, then :func:`judged_report`).

    ``accuracy(outputs (M', N', C), y')``: the task's score of the answering nodes, named
    ``metric`` in the report (``accuracy``, e.g.
    :func:`airgnn_mesh.tasks.source_localization.per_node_accuracy`; ``rmse`` for a regression
    run); ``y`` (M,) one label per sample, or per node (M, N) / (M, N, C); None (and no
    ``accuracy``): inputs without labels, judged but not scored."""
    rounds = RoundLog(driver.session, driver.mesh, driver.emulator_shards()) if rounds is None else rounds
    judged = judge_inputs(driver, ckpt, channel, seed, x, batch, window, timeout_s, base, on_inference, rounds)
    rejected = int(driver.frames_rejected()) + rounds.rejected
    return judged_report(judged, channel, seed, rejected, y, accuracy, metric if accuracy is not None else None)


def judged_report(
    judged: JudgedRun,
    channel: Any,
    seed: int,
    frames_rejected: int,
    y: np.ndarray | None = None,
    score: Callable[[np.ndarray, np.ndarray], float] | None = None,
    metric: str | None = None,
) -> dict:
    """The report of ``mesh infer`` (JSON-safe): verdict counts, the failed and wrong
    inferences, latency, missing senders, rejected frames and, with labels ``y`` and a
    ``score`` named ``metric``, the score of the mesh and of the centralized model (the keys
    ``<metric>_mesh`` and ``<metric>_centralized``) over the correct inferences."""
    m = judged.outputs.shape[0]
    lat_ms = np.asarray(judged.latency_s) * 1e3
    report = {
        "graph_nodes": int(judged.outputs.shape[1]),
        "samples": int(m),
        "batch": int(judged.batch),
        "inferences": [judged.base, judged.base + len(judged.verdicts) - 1],
        "verdicts": judged.counts(),
        "failed_clean": [v for v in judged.verdicts if v["outcome"] == "failed_clean"],
        "wrong": [v for v in judged.verdicts if v["outcome"] == "wrong"],
        "latency_ms_p50": float(np.percentile(lat_ms, 50)),
        "latency_ms_p99": float(np.percentile(lat_ms, 99)),
        "samples_per_s": float(m / judged.wall_s) if judged.wall_s > 0 else float("inf"),
        "missing_senders": sorted(int(i) for i in judged.missing),
        "frames_rejected": int(frames_rejected),
        "channel": channel.describe(),
        "channel_seed": int(seed),
        "weights_version": int(judged.weights_version),
        "metric": metric if y is not None and score is not None else None,
    }
    report |= _scores(judged, y, score, report["metric"])
    return report


def _scores(judged: JudgedRun, y: np.ndarray | None, score: Callable | None, metric: str | None) -> dict:
    """The score of the mesh and of the centralized model over the correct inferences' samples,
    on the nodes that answered every one of them (NaN: no correct inference), and the largest
    deviation over the correct inferences. Labels per node are cut to those nodes too."""
    correct = [v for v in judged.verdicts if v["outcome"] == "correct"]
    mo, co = judged.outputs[judged.correct], judged.centralized[judged.correct]  # (M', N, C)
    live = ~np.any(np.isnan(mo), axis=(0, 2)) if correct else np.zeros(mo.shape[1], dtype=bool)
    out = {
        "nodes": int(live.sum()),
        "samples_judged_correct": int(mo.shape[0]),
        "max_abs_diff": max(v["max_abs_diff"] for v in correct) if correct else float("nan"),
    }
    if metric is None:
        return out
    if not correct:
        return out | {f"{metric}_mesh": float("nan"), f"{metric}_centralized": float("nan")}
    yy = y[judged.correct]  # (M',) one label per sample, or (M', N[, C]) per node
    yy = yy[:, live] if yy.ndim >= 2 else yy
    return out | {f"{metric}_mesh": score(mo[:, live], yy), f"{metric}_centralized": score(co[:, live], yy)}


def format_report(r: dict) -> str:
    c = r["verdicts"]
    metric = r.get("metric")
    lines = [
        f"mesh: {r['nodes']} nodes, {r['samples']} samples in batches of {r['batch']}, channel {r['channel']} "
        f"(seed {r['channel_seed']}), weights version {r['weights_version']}",
        f"  inferences {c['correct']} correct, {c['failed_clean']} failed cleanly, {c['wrong']} wrong "
        f"(judged per round against the centralized model)",
        (
            f"  {metric:<9} mesh {r[f'{metric}_mesh']:.4f}   centralized {r[f'{metric}_centralized']:.4f}   "
            if metric
            else "  outputs   "
        )
        + f"max |diff| {r['max_abs_diff']:.3g} (over the {r['samples_judged_correct']} samples of the correct "
        "inferences)",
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
    if "outputs_file" in r:
        lines.append(f"  mesh outputs {tuple(r['outputs_shape'])} written to {r['outputs_file']}")
    return "\n".join(lines)
