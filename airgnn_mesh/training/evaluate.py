"""Re-evaluating a trained run: under another channel (``evaluate``), and with dead nodes
(``evaluate-dead-nodes``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ConfigError, channels_for_mode
from ..dead_nodes import alive_mask, check_fraction, dead_count, dead_set, surviving, surviving_accuracy
from ..device import resolve_device
from ..runs import channel_record, load_run
from ..tasks import source_localization as sl
from ..tasks.own_data import load_own_data
from .predict import predict, prediction_entropy
from .registry import task_class
from .seeded import make_generator
from .source_localization import check_graph

DEFAULT_FRACTIONS = (0.0, 0.05, 0.1, 0.2)
DEFAULT_SETS = 5


def evaluate_run(
    run_dir: Path | str,
    overrides: dict[str, dict[str, Any]] | None = None,
    test_channel: str = "mode",
    seed: int | None = None,
) -> dict:
    """Re-evaluate a trained run on its test set under another channel (any task).

    Args:
        overrides: ``{"channel": {...}, "train": {...}}`` applied to the saved config (flocking
            also takes ``{"mode": ...}`` and data overrides of its rollouts).
        test_channel: "mode" (the mode's test channel), or force "ideal", "nocsi" or "csi".
        seed: seed of the evaluation's channel draws (default: the run's seed).
    """
    run_cfg, _, _ = load_run(run_dir)  # a bad checkpoint is rejected here, whatever the task
    return task_class(run_cfg.task).evaluate(Path(run_dir), overrides or {}, test_channel, seed)


def evaluate_dead_nodes(
    run_dir: Path | str,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    n_sets: int = DEFAULT_SETS,
    seed: int = 0,
) -> dict:
    """Test accuracy with dead nodes, centralized: one row per fraction (docs/dead-nodes.md).

    For each fraction f, ``round(f N)`` nodes are dead in ``n_sets`` seeded dead sets
    (:func:`airgnn_mesh.dead_nodes.dead_set`); a dead node is silenced in every round and its
    outputs are excluded, so the accuracy is the per-node accuracy of the surviving nodes. Every
    set is evaluated on the run's own test channel draws (``make_generator(device, run seed,
    4)``), so the healthy row equals the run's ``test_accuracy``.

    Args:
        run_dir: a source-localization run or an own-data classification run (``train``'s output).
        fractions: fractions of dead nodes, each in [0, 1) (0: the healthy network).
        n_sets: random dead sets per fraction > 0 (fraction 0 has one, the empty set).
        seed: seed of the dead sets (the channel draws are the run's test draws).
    Returns:
        ``{"run", "mode", "seed", "dead_node_probability", "dead_set_seed", "n_nodes",
        "healthy_accuracy", "test_channel", "rows"}``; a row holds ``fraction``, ``n_dead``,
        ``dead_sets`` (node ids), ``accuracies`` (one per set), ``accuracy_mean``,
        ``accuracy_std`` (ddof 1; 0 for one set), ``prediction_entropy_mean`` (of the surviving
        nodes' decisions: 1 = every class equally often, 0 = one class) and ``retained``
        (mean / healthy accuracy).
    """
    if int(n_sets) < 1:
        raise ConfigError(f"dead sets per fraction must be >= 1, got {n_sets!r}")
    for fraction in fractions:
        check_fraction(fraction)  # before any loading
    run_cfg, c, model = load_run(run_dir)
    x_test, y_test = _dead_node_test_set(run_dir, run_cfg, c.graph)
    device = resolve_device(run_cfg.train.device)
    model = model.to(device)
    n = c.graph.n_nodes
    channel = channels_for_mode(run_cfg)[1]
    tcfg = run_cfg.train

    def scores_with(dead: list[int]) -> tuple[float, float]:
        """(accuracy, prediction entropy) of the surviving nodes with ``dead`` silenced."""
        gen = make_generator(device, run_cfg.seed, 4)  # the run's test draws, whatever the dead set
        mask = alive_mask(n, dead, device, model.dtype)
        logits = predict(model, c.graph, x_test, channel, gen, tcfg.eval_batch_size, tcfg.eval_draws == "sample", mask)
        return surviving_accuracy(logits, y_test, dead), prediction_entropy(surviving(logits, dead))

    rows = []
    for fraction in fractions:
        sets = [dead_set(n, fraction, seed, r) for r in range(int(n_sets) if dead_count(n, fraction) else 1)]
        scores = [scores_with(dead) for dead in sets]
        accuracies = [accuracy for accuracy, _ in scores]
        rows.append(
            {
                "fraction": float(fraction),
                "n_dead": len(sets[0]),
                "dead_sets": sets,
                "accuracies": accuracies,
                "accuracy_mean": float(np.mean(accuracies)),
                "accuracy_std": float(np.std(accuracies, ddof=1)) if len(accuracies) > 1 else 0.0,
                "prediction_entropy_mean": float(np.mean([entropy for _, entropy in scores])),
            }
        )
    healthy = next((row["accuracy_mean"] for row in rows if row["n_dead"] == 0), None)
    healthy = scores_with([])[0] if healthy is None else healthy
    for row in rows:
        row["retained"] = row["accuracy_mean"] / healthy if healthy > 0 else float("nan")
    return {
        "run": str(run_dir),
        "mode": run_cfg.mode,
        "seed": run_cfg.seed,
        "dead_node_probability": tcfg.dead_node_probability,
        "dead_set_seed": int(seed),
        "n_nodes": n,
        "healthy_accuracy": healthy,
        "test_channel": channel_record(channel),
        "rows": rows,
    }


def _dead_node_test_set(run_dir: Path | str, run_cfg: Any, graph: Any) -> tuple[np.ndarray, np.ndarray]:
    """The test inputs (M, N, F) and labels ((M,) per sample or (M, N) per node) of a run the
    dead-node evaluation scores by accuracy; ConfigError naming the run otherwise."""
    if run_cfg.task == "source-localization":
        data = sl.make_data(run_cfg.data, run_cfg.seed)
        check_graph(run_dir, data.graph, graph)
        return data.x_test, data.y_test
    if run_cfg.task == "own-data":
        own = load_own_data(run_cfg.data, run_cfg.seed)  # refuses a file that changed (sha256)
        if own.kind != "classification":
            raise ConfigError(
                f"dead-node evaluation scores accuracy; {run_dir} is an own-data regression run (no accuracy)"
            )
        check_graph(run_dir, own.graph, graph)
        return own.part("test")
    raise ConfigError(
        f"dead-node evaluation supports source-localization and own-data classification runs, {run_dir} is "
        f"{run_cfg.task!r}"
    )
