"""Human-readable results: one run, one evaluation, and the four-method table over seeds."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import config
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
    if "test_metric_name" in metrics:  # own data
        lines.append(
            f"  test {metrics['test_metric_name']}: {metrics['test_metric']:.4f} ({metrics['kind']}; "
            f"best validation at epoch {metrics['best_epoch']})"
        )
    elif "test_accuracy" in metrics:
        lines.append(
            f"  test accuracy: per node {metrics['test_accuracy']:.4f}, majority vote "
            f"{metrics['test_accuracy_majority']:.4f}  (best val {metrics['val_accuracy_best']:.4f} "
            f"at epoch {metrics['best_epoch']})"
        )
    if metrics.get("convergence", {}).get("best") is not None:
        c = metrics["convergence"]
        if c.get("judged", True):
            lines.append(
                f"  converged: {'yes' if c['converged'] else 'no'} (validation accuracy over the last "
                f"{c['window']:.0%} of the steps at most {c['gap']:.4f} below its best; criterion {c['tol']:g})"
            )
        else:
            lines.append(
                f"  converged: too short to judge ({c['late_points']} validation point(s) in the last "
                f"{c['window']:.0%} of the steps; the criterion needs {c['min_late_points']})"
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
    if "test_metric_name" in result:  # own data
        return (
            f"{result['run']}: mode={result['mode']} seed={result['seed']} over {_label(result['test_channel'])}\n"
            f"  test {result['test_metric_name']}: {result['test_metric']:.4f}"
        )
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


@dataclass(frozen=True)
class TableMetric:
    """One column of the comparison table: ``key`` in a run's metrics.json (and in an evaluation's
    result), ``name`` in the table's rows (``<name>_mean``, ``<name>_std``, per seed ``<name>``)."""

    key: str
    name: str
    label: str
    digits: int


# the task interface of `compare`: what a task's table reports (first: the task's figure of merit)
COMPARE_METRICS = {
    "source-localization": (
        TableMetric("test_accuracy", "accuracy", "per-node accuracy", 3),
        TableMetric("test_accuracy_majority", "accuracy_majority", "majority-vote accuracy", 3),
    ),
    "flocking": (
        TableMetric("velocity_variance", "velocity_variance", "velocity variance (m^2/s^2, lower is better)", 4),
        TableMetric("min_distance", "min_distance", "min distance (m)", 3),
    ),
    # own data: the file's kind decides the metric (accuracy for classes, rmse for real targets)
    "own-data": (TableMetric("test_metric", "test_metric", "test accuracy (classes) or rmse (targets)", 4),),
}


def compare_modes(
    task: str, preset: str, seeds: list[int], overrides: dict[str, dict[str, Any]], out_dir: Path, progress: bool = True
) -> dict:
    """Train and test ideal / gnn-air / airgnn-nocsi / airgnn-csi over ``seeds`` (either task).

    ``gnn-air`` is trained exactly as ``ideal`` (same seed gives the same weights), so its row
    re-evaluates the ideal run over the channel without CSI instead of training it again.
    Runs already trained with the same config are reused. Flocking also reports the expert
    (global information) on the same test states.
    """
    from .train import evaluate_run, recorded_config, train_run

    if task not in COMPARE_METRICS:
        raise ConfigError(f"compare: task must be one of {sorted(COMPARE_METRICS)}, got {task!r}")
    metrics_of = COMPARE_METRICS[task]
    per_mode: dict[str, list[dict]] = {m: [] for m in TABLE_MODES}
    expert: list[dict] = []
    channel_label = None

    def entry(seed: int, m: dict, run_dir: Path, train_seconds: float) -> dict:
        e = {"seed": seed, **{t.name: float(m[t.key]) for t in metrics_of}}
        return e | {"train_seconds": train_seconds, "run": str(run_dir), "channel": _label(m["test_channel"])}

    for seed in seeds:
        for mode in ("ideal", "airgnn-nocsi", "airgnn-csi"):
            cfg = config.resolve(task, mode, preset, seed, overrides)
            run_dir = out_dir / mode / f"seed-{seed}"
            metrics = _run_is_current(run_dir, recorded_config(cfg).to_dict())
            if metrics is None:
                metrics = train_run(cfg, run_dir, progress=progress)
            per_mode[mode].append(entry(seed, metrics, run_dir, metrics["train_seconds"]))
            if mode == "airgnn-nocsi":
                channel_label = _label(metrics["test_channel"])
            if mode == "ideal" and metrics.get("velocity_variance_expert") is not None:
                expert.append(
                    {
                        "seed": seed,
                        "velocity_variance": metrics["velocity_variance_expert"],
                        "min_distance": metrics["min_distance_expert"],
                    }
                )
        ideal_dir = out_dir / "ideal" / f"seed-{seed}"
        per_mode["gnn-air"].append(entry(seed, evaluate_run(ideal_dir, {}, test_channel="nocsi"), ideal_dir, 0.0))
    rows = [_row(mode, MODE_LABELS[mode], per_mode[mode], metrics_of) for mode in TABLE_MODES]
    if expert:
        rows.append(_row("expert", "expert (global information)", [e | {"channel": "-"} for e in expert], metrics_of))
    table = {
        "task": task,
        "preset": preset,
        "seeds": seeds,
        "channel": channel_label,
        "metrics": [t.name for t in metrics_of],
        "rows": rows,
        "overrides": overrides,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "table.json").write_text(json.dumps(table, indent=2, default=str))
    (out_dir / "table.md").write_text(format_table(table) + "\n")
    return table


def _row(mode: str, label: str, per_seed: list[dict], metrics_of: tuple) -> dict:
    row: dict = {"mode": mode, "label": label}
    for t in metrics_of:
        v = np.array([r[t.name] for r in per_seed], dtype=float)
        row[f"{t.name}_mean"] = float(v.mean())
        row[f"{t.name}_std"] = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return row | {"test_channel": per_seed[0]["channel"], "per_seed": per_seed}


def format_table(table: dict) -> str:
    """Markdown table of the task's metrics, mean ± std over seeds."""
    metrics_of = COMPARE_METRICS[table["task"]]
    n = len(table["seeds"])
    title = {"source-localization": "Source localization", "flocking": "Flocking", "own-data": "Own data"}[
        table["task"]
    ]
    lines = [
        f"{title} ({table['preset']} preset), channel: {table['channel']}; "
        f"mean ± std over {n} seed{'s' if n > 1 else ''} ({', '.join(map(str, table['seeds']))})",
        "",
        "| method | test channel | " + " | ".join(t.label for t in metrics_of) + " |",
        "|---|---|" + "---|" * len(metrics_of),
    ]
    for row in table["rows"]:
        cells = [f"{row[t.name + '_mean']:.{t.digits}f} ± {row[t.name + '_std']:.{t.digits}f}" for t in metrics_of]
        lines.append(f"| {row['label']} | {row['test_channel']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_dead_nodes(result: dict) -> str:
    """``evaluate-dead-nodes``: fraction, dead nodes, accuracy mean ± std over the sets, retained share."""
    lines = [
        f"{result['run']}: {result['mode']} seed {result['seed']} "
        f"(dead_node_probability {result['dead_node_probability']:g}), "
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
