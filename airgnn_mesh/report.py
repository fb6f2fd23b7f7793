"""Human-readable results: one run, one evaluation, and the four-method table over seeds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .config import ConfigError

TABLE_MODES = ("ideal", "gnn-air", "airgnn-nocsi", "airgnn-csi")
MODE_LABELS = {
    "ideal": "GNN, ideal channel (train + test)",
    "gnn-air": "GNN trained ideal, tested over the air",
    "airgnn-nocsi": "AirGNN without CSI (Alg. 3)",
    "airgnn-csi": "AirGNN with CSI (Alg. 2)",
}


def _label(channel: Any) -> str:
    return channel["label"] if isinstance(channel, dict) else str(channel)


def format_run(metrics: dict, out_dir: Path) -> str:
    lines = [
        f"{metrics['task']} mode={metrics['mode']} seed={metrics['seed']}",
        f"  train channel: {_label(metrics['train_channel'])}",
        f"  test channel:  {_label(metrics['test_channel'])}",
    ]
    if "draws" in metrics:
        d = metrics["draws"]
        lines[-1] += f"  (draws: train per {d['train']}, eval per {d['eval']}, fading per {d['fading_block']})"
    if "test_accuracy" in metrics:
        lines.append(
            f"  test accuracy: per node {metrics['test_accuracy']:.4f}, majority vote "
            f"{metrics['test_accuracy_majority']:.4f}  (best val {metrics['val_accuracy_best']:.4f} "
            f"at epoch {metrics['best_epoch']})"
        )
    if metrics.get("convergence", {}).get("best") is not None:
        c = metrics["convergence"]
        lines.append(
            f"  converged: {'yes' if c['converged'] else 'no'} (validation accuracy over the last "
            f"{c['window']:.0%} of the steps at most {c['gap']:.4f} below its best; criterion {c['tol']:g})"
        )
    if metrics.get("tap_gain", 1.0) != 1.0:
        lines.append(f"  preconditioned: tap k trained as alpha_k * {metrics['tap_gain']:.4g}^k (train.precondition)")
    for key in ("velocity_variance", "velocity_variance_expert", "min_distance"):
        if key in metrics:
            lines.append(f"  {key}: {metrics[key]:.4g}")
    steps = f"{metrics['steps']} steps in " if "steps" in metrics else ""
    lines.append(f"  {steps}{metrics['train_seconds']:.1f} s; wrote {out_dir}")
    return "\n".join(lines)


def format_evaluation(result: dict) -> str:
    if "test_accuracy" not in result:
        return json.dumps({k: v for k, v in result.items() if k != "config"}, indent=2, default=str)
    return (
        f"{result['run']}: mode={result['mode']} seed={result['seed']} over {_label(result['test_channel'])}\n"
        f"  test accuracy: per node {result['test_accuracy']:.4f}, majority vote "
        f"{result['test_accuracy_majority']:.4f}"
    )


def _run_is_current(run_dir: Path, cfg_dict: dict) -> dict | None:
    """The run's metrics if it was trained with exactly ``cfg_dict`` (cache hit)."""
    path = run_dir / "metrics.json"
    if not (path.exists() and (run_dir / "model.npz").exists()):
        return None
    try:
        metrics = json.loads(path.read_text())
    except ValueError:
        return None
    return metrics if metrics.get("config") == cfg_dict else None


def compare_modes(
    task: str, preset: str, seeds: list[int], overrides: dict[str, dict[str, Any]], out_dir: Path, progress: bool = True
) -> dict:
    """Train and test ideal / gnn-air / airgnn-nocsi / airgnn-csi over ``seeds``.

    ``gnn-air`` is trained exactly as ``ideal`` (same seed gives the same weights), so its row
    re-evaluates the ideal run over the channel without CSI instead of training it again.
    Runs already trained with the same config are reused.
    """
    from . import config
    from .train import evaluate_run, source_localization_config, train_run

    if task != "source-localization":
        raise ConfigError(f"compare supports task 'source-localization' for now, got {task!r}")
    per_mode: dict[str, list[dict]] = {m: [] for m in TABLE_MODES}
    channel_label = None
    for seed in seeds:
        for mode in ("ideal", "airgnn-nocsi", "airgnn-csi"):
            cfg = config.resolve(task, mode, preset, seed, overrides)
            run_dir = out_dir / mode / f"seed-{seed}"
            metrics = _run_is_current(run_dir, source_localization_config(cfg).to_dict())
            if metrics is None:
                metrics = train_run(cfg, run_dir, progress=progress)
            per_mode[mode].append(
                {
                    "seed": seed,
                    "accuracy": metrics["test_accuracy"],
                    "accuracy_majority": metrics["test_accuracy_majority"],
                    "train_seconds": metrics["train_seconds"],
                    "run": str(run_dir),
                    "channel": metrics["test_channel"]["label"],
                }
            )
            if mode == "airgnn-nocsi":
                channel_label = metrics["test_channel"]["label"]
        ideal_dir = out_dir / "ideal" / f"seed-{seed}"
        ev = evaluate_run(ideal_dir, {}, test_channel="nocsi")
        per_mode["gnn-air"].append(
            {
                "seed": seed,
                "accuracy": ev["test_accuracy"],
                "accuracy_majority": ev["test_accuracy_majority"],
                "train_seconds": 0.0,
                "run": str(ideal_dir),
                "channel": ev["test_channel"]["label"],
            }
        )
    rows = []
    for mode in TABLE_MODES:
        acc = np.array([r["accuracy"] for r in per_mode[mode]])
        maj = np.array([r["accuracy_majority"] for r in per_mode[mode]])
        rows.append(
            {
                "mode": mode,
                "label": MODE_LABELS[mode],
                "accuracy_mean": float(acc.mean()),
                "accuracy_std": float(acc.std(ddof=1)) if acc.size > 1 else 0.0,
                "accuracy_majority_mean": float(maj.mean()),
                "accuracy_majority_std": float(maj.std(ddof=1)) if maj.size > 1 else 0.0,
                "test_channel": per_mode[mode][0]["channel"],
                "per_seed": per_mode[mode],
            }
        )
    table = {
        "task": task,
        "preset": preset,
        "seeds": seeds,
        "channel": channel_label,
        "rows": rows,
        "overrides": overrides,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "table.json").write_text(json.dumps(table, indent=2, default=str))
    (out_dir / "table.md").write_text(format_table(table) + "\n")
    return table


def format_table(table: dict) -> str:
    """Markdown table: per-node and majority-vote accuracy, mean ± std over seeds."""
    n = len(table["seeds"])
    lines = [
        f"Source localization ({table['preset']} preset), channel: {table['channel']}; "
        f"mean ± std over {n} seed{'s' if n > 1 else ''} ({', '.join(map(str, table['seeds']))})",
        "",
        "| method | test channel | per-node accuracy | majority-vote accuracy |",
        "|---|---|---|---|",
    ]
    for row in table["rows"]:
        lines.append(
            f"| {row['label']} | {row['test_channel']} | {row['accuracy_mean']:.3f} ± {row['accuracy_std']:.3f}"
            f" | {row['accuracy_majority_mean']:.3f} ± {row['accuracy_majority_std']:.3f} |"
        )
    return "\n".join(lines)
