"""Run directories: what a training writes, and reading it back.

A run directory holds ``model.npz`` (the checkpoint: weights, graph, resolved config;
:mod:`airgnn_mesh.checkpoint`), ``metrics.json`` (the run's results, its code revision and a
UTC timestamp), ``history.csv`` (one row per epoch: :data:`HISTORY_COLUMNS`, the fifth column
named after the task's validation metric) and, when the ``tensorboard`` package is installed,
``tensorboard/`` (the same scalars as TensorBoard events). This module reads and writes them;
it imports torch only to rebuild a model (:func:`load_run`).
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import json
import math
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from . import checkpoint as ckpt
from .channel import ChannelConfig

METRICS_NAME = "metrics.json"
HISTORY_NAME = "history.csv"
TENSORBOARD_DIR = "tensorboard"
# history.csv: the optimizer step and epoch at the end of the epoch, the mean training loss over
# the epoch's minibatches, the validation loss and metric (empty where the epoch was not
# validated), the learning rate of the epoch's last step, seconds since the loop started
HISTORY_COLUMNS = ("step", "epoch", "train_loss", "val_loss", "val_metric", "lr", "wall_seconds")


class RunError(ValueError):
    """A run directory that cannot be used as asked (the message names it)."""


def json_safe(value: Any) -> Any:
    """JSON-safe copy: numpy scalars and arrays to Python, non-finite floats to "inf"/"-inf"/"nan"."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def write_json(path: Path | str, obj: dict) -> None:
    """Write ``obj`` as sorted, indented JSON atomically (temp file + rename)."""
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(json_safe(obj), indent=2, sort_keys=True))
    tmp.replace(path)


def read_metrics(run_dir: Path | str) -> dict:
    """A run's ``metrics.json`` (RunError when absent or not JSON)."""
    path = Path(run_dir) / METRICS_NAME
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise RunError(f"{run_dir} has no {METRICS_NAME}") from None
    except ValueError as exc:
        raise RunError(f"{path} is not JSON: {exc}") from None


def channel_record(c: ChannelConfig) -> dict:
    """A channel as recorded in results: its fields, ``snr_db`` "inf" when ideal, and a label."""
    d = dataclasses.asdict(c)
    d["snr_db"] = "inf" if math.isinf(c.snr_db) else c.snr_db
    d["label"] = c.describe()
    return d


def code_revision() -> str:
    """``git describe --always --dirty`` of the package's source tree, or ``airgnn-mesh <version>``
    when the package is not in a git checkout (an installed wheel) or git is missing."""
    from . import __version__

    try:
        r = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        r = None
    if r is not None and r.returncode == 0 and r.stdout.strip():
        return r.stdout.strip()
    return f"airgnn-mesh {__version__}"


def utc_timestamp() -> str:
    """Now, UTC, ISO 8601 to the second: ``2025-01-31T12:00:00Z``."""
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def check_out_dir(out_dir: Path | str, force: bool) -> None:
    """Refuse an ``--out`` that exists and is not empty (a file, or a directory with entries)
    unless ``force``: a training writes into it and would silently mix or replace runs."""
    out = Path(out_dir)
    if not out.exists() or force:
        return
    if not out.is_dir():
        raise RunError(f"--out {out} exists and is not a directory")
    if any(out.iterdir()):
        raise RunError(f"--out {out} exists and is not empty (add --force to write into it)")


def load_run(run_dir: Path | str, dtype: str | None = None) -> tuple[Any, ckpt.Checkpoint, Any]:
    """Read a run's checkpoint and rebuild its torch model (optionally in another dtype).

    Returns ``(RunConfig, Checkpoint, AirGNN)``; a bad checkpoint or a config the weights do not
    fit raises :class:`airgnn_mesh.checkpoint.CheckpointError` before anything is used.
    """
    from .config import RunConfig
    from .filters import model_from_weights

    c = ckpt.load_checkpoint(run_dir)
    try:
        run_cfg = RunConfig.from_dict(c.config)
    except ValueError as exc:
        raise ckpt.CheckpointError(f"{run_dir}: checkpoint config is invalid: {exc}") from None
    model_cfg = run_cfg.model if dtype is None else dataclasses.replace(run_cfg.model, dtype=dtype)
    try:
        model = model_from_weights(model_cfg, c.weights)
    except ValueError as exc:
        raise ckpt.CheckpointError(f"{run_dir}: weights do not fit the model config: {exc}") from None
    return run_cfg, c, model


# ---- history.csv ------------------------------------------------------------------------------
def history_header(metric_name: str) -> list[str]:
    """The columns of a run's history.csv: :data:`HISTORY_COLUMNS` with ``val_metric`` named."""
    return [metric_name if c == "val_metric" else c for c in HISTORY_COLUMNS]


def read_history(run_dir: Path | str) -> tuple[str, dict[str, np.ndarray]]:
    """A run's history.csv as ``(metric name, {column: (epochs,) float array})``; a cell left
    empty (an epoch not validated) is NaN. RunError naming the file when absent or malformed."""
    path = Path(run_dir) / HISTORY_NAME
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise RunError(
            f"{run_dir} has no {HISTORY_NAME} (not a run directory, or trained before it was written)"
        ) from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise RunError(f"{path} is not readable: {exc}") from None
    if not rows or len(rows[0]) != len(HISTORY_COLUMNS):
        raise RunError(f"{path}: the header must have the {len(HISTORY_COLUMNS)} columns {', '.join(HISTORY_COLUMNS)}")
    header = rows[0]
    expected = [c for c in HISTORY_COLUMNS if c != "val_metric"]
    if [c for i, c in enumerate(header) if i != HISTORY_COLUMNS.index("val_metric")] != expected:
        raise RunError(f"{path}: the header must be {', '.join(history_header('<metric>'))}, got {', '.join(header)}")
    columns: dict[str, list[float]] = {c: [] for c in header}
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise RunError(f"{path}: line {line} has {len(row)} cells, the header {len(header)}")
        for name, cell in zip(header, row):
            try:
                columns[name].append(float(cell) if cell != "" else math.nan)
            except ValueError:
                raise RunError(f"{path}: line {line}, column {name}: {cell!r} is not a number") from None
    return header[HISTORY_COLUMNS.index("val_metric")], {k: np.asarray(v) for k, v in columns.items()}
