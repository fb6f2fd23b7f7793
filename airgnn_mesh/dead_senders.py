"""Test accuracy of a trained run when a fraction of its nodes is dead (beyond the paper).

A dead node is a killed node agent: it transmits nothing in any round (silenced in every
shift of every layer with ``tx_mask``, exactly as the mesh's emulator silences a missing
sender, ``channel.apply``) and produces no output. The accuracy therefore counts the
*surviving* nodes only: the per-node accuracy (mean over test samples and surviving nodes of
each node's own decision), which for a healthy network is the usual per-node accuracy over
all nodes, and the same rule ``mesh infer`` applies (nodes that answered every inference).

Dead sets are seeded: set r of a run is a random permutation of the N nodes drawn from
``default_rng([seed, DEAD_SET_KEY, r])``, and at fraction f its first ``round(f N)`` nodes are
dead; the sets of one r are nested (the 10 % set holds the 5 % set), so one mesh can be
measured at increasing fractions by killing more agents. Every dead set is evaluated on the
run's own test channel draws (``make_generator(device, run seed, 4)``, the draws of the
run's ``test_accuracy``), so the healthy row equals that number and the rows differ only by
the dead nodes. Used by ``airgnn-mesh evaluate-dead`` and ``deploy/dead_senders_mesh.py``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from . import checkpoint as ckpt
from .config import ConfigError, channels_for_mode
from .tasks import source_localization as sl
from .train import channel_record, load_run, make_generator, predict, prediction_entropy, resolve_device

DEAD_SET_KEY = 11  # numpy key of the dead-set permutations: default_rng([seed, 11, r])
DEFAULT_FRACTIONS = (0.0, 0.05, 0.1, 0.2)
DEFAULT_SETS = 5


def check_fraction(fraction: float) -> None:
    """A dead fraction is a number in [0, 1); ConfigError naming it otherwise."""
    if isinstance(fraction, bool) or not (isinstance(fraction, (int, float)) and 0.0 <= fraction < 1.0):
        raise ConfigError(f"dead fraction must be in [0, 1), got {fraction!r}")


def dead_count(n_nodes: int, fraction: float) -> int:
    """round(fraction N) dead nodes (halves round up); at least one node must survive."""
    check_fraction(fraction)
    count = int(math.floor(fraction * n_nodes + 0.5))
    if count >= n_nodes:
        raise ConfigError(f"dead fraction {fraction!r} kills all {n_nodes} nodes")
    return count


def dead_set(n_nodes: int, fraction: float, seed: int = 0, index: int = 0) -> list[int]:
    """Dead set ``index`` at ``fraction``: the first round(f N) nodes of permutation ``index``, sorted ids."""
    order = np.random.default_rng([int(seed), DEAD_SET_KEY, int(index)]).permutation(n_nodes)  # (N,)
    return sorted(int(i) for i in order[: dead_count(n_nodes, fraction)])


def alive_mask(n_nodes: int, dead: Sequence[int], device: torch.device, dtype: torch.dtype) -> torch.Tensor | None:
    """tx mask (N,) with 0 at the dead nodes (None when none is dead: the healthy forward)."""
    if not dead:
        return None
    mask = torch.ones(n_nodes, device=device, dtype=dtype)
    mask[list(dead)] = 0.0
    return mask


def surviving(logits: np.ndarray, dead: Sequence[int]) -> np.ndarray:
    """The outputs of the surviving nodes: logits (M, N, C) -> (M, N - len(dead), C)."""
    live = np.ones(logits.shape[1], dtype=bool)
    live[list(dead)] = False
    return logits[:, live]


def surviving_accuracy(logits: np.ndarray, labels: np.ndarray, dead: Sequence[int]) -> float:
    """Per-node accuracy over the surviving nodes: logits (M, N, C), labels (M,)."""
    return sl.per_node_accuracy(surviving(logits, dead), labels)


def evaluate_dead_senders(
    run_dir: Path | str,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    n_sets: int = DEFAULT_SETS,
    seed: int = 0,
) -> dict:
    """Test accuracy with dead senders, centralized: one row per fraction.

    Args:
        run_dir: a source-localization run directory (``train``'s output).
        fractions: fractions of dead nodes, each in [0, 1) (0: the healthy network).
        n_sets: random dead sets per fraction > 0 (fraction 0 has one, the empty set).
        seed: seed of the dead sets (the channel draws are the run's test draws).
    Returns:
        ``{"run", "mode", "seed", "sender_dropout", "dead_set_seed", "n_nodes",
        "healthy_accuracy", "test_channel", "rows"}``; a
        row holds ``fraction``, ``n_dead``, ``dead_sets`` (node ids), ``accuracies`` (one per
        set), ``accuracy_mean``, ``accuracy_std`` (ddof 1; 0 for one set),
        ``prediction_entropy_mean`` (``train.prediction_entropy`` of the surviving nodes'
        decisions: 1 = every class equally often, 0 = one class) and ``retained`` (mean /
        healthy accuracy).
    """
    if int(n_sets) < 1:
        raise ConfigError(f"dead sets per fraction must be >= 1, got {n_sets!r}")
    for fraction in fractions:
        check_fraction(fraction)  # before any loading
    run_cfg, c, model = load_run(run_dir)
    if run_cfg.task != "source-localization":
        raise ConfigError(f"dead-sender evaluation supports source-localization runs, {run_dir} is {run_cfg.task!r}")
    device = resolve_device(run_cfg.train.device)
    model = model.to(device)
    data = sl.make_data(run_cfg.data, run_cfg.seed)
    if not np.array_equal(data.graph.senders, c.graph.senders) or not np.allclose(data.graph.weights, c.graph.weights):
        raise ckpt.CheckpointError(f"{run_dir}: regenerated graph differs from the checkpoint's graph")
    n = c.graph.n_nodes
    channel = channels_for_mode(run_cfg)[1]

    def scores_with(dead: list[int]) -> tuple[float, float]:
        """(accuracy, prediction entropy) of the surviving nodes with ``dead`` silenced."""
        logits = predict(
            model,
            c.graph,
            data.x_test,
            channel,
            make_generator(device, run_cfg.seed, 4),  # the run's test draws, whatever the dead set
            run_cfg.train.eval_batch_size,
            run_cfg.train.eval_draws == "sample",
            tx_mask=alive_mask(n, dead, device, model.dtype),
        )  # (M, N, C)
        return surviving_accuracy(logits, data.y_test, dead), prediction_entropy(surviving(logits, dead))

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
        "sender_dropout": run_cfg.train.sender_dropout,
        "dead_set_seed": int(seed),
        "n_nodes": n,
        "healthy_accuracy": healthy,
        "test_channel": channel_record(channel),
        "rows": rows,
    }


def format_dead_senders(result: dict) -> str:
    """A text table: fraction, dead nodes, accuracy mean ± std over the sets, retained share."""
    lines = [
        f"{result['run']}: {result['mode']} seed {result['seed']} (sender_dropout {result['sender_dropout']:g}), "
        f"{result['n_nodes']} nodes, channel {result['test_channel']['label']}, "
        f"dead sets seed {result['dead_set_seed']}",
        "per-node test accuracy of the surviving nodes",
        "| dead fraction | dead nodes | sets | accuracy | retained | prediction entropy |",
        "|---|---|---|---|---|---|",
    ]
    for row in result["rows"]:
        lines.append(
            f"| {row['fraction']:g} | {row['n_dead']} | {len(row['accuracies'])} | "
            f"{row['accuracy_mean']:.4f} ± {row['accuracy_std']:.4f} | {row['retained']:.3f} | "
            f"{row['prediction_entropy_mean']:.3f} |"
        )
    return "\n".join(lines)
