"""The per-epoch log of a training: history.csv, and TensorBoard scalars when installed."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from .. import runs
from .task import EpochRecord


def _tensorboard_writer(log_dir: Path) -> Any:
    """A ``torch.utils.tensorboard.SummaryWriter``, or None without the tensorboard package."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(log_dir=str(log_dir))


class HistoryLog:
    """Writes one history.csv row per epoch (flushed, so a running training can be watched) and
    the same scalars to ``tensorboard/`` when the tensorboard package is installed.

    Use as a context manager; ``metric_name`` names the fifth column (``val_accuracy`` ...).
    """

    def __init__(self, run_dir: Path, metric_name: str) -> None:
        self.path = Path(run_dir) / runs.HISTORY_NAME
        self.metric_name = metric_name
        self._file: Any = None
        self._csv: Any = None
        self._board: Any = None

    def __enter__(self) -> HistoryLog:
        self._file = self.path.open("w", newline="")
        self._csv = csv.writer(self._file)
        self._csv.writerow(runs.history_header(self.metric_name))
        self._file.flush()
        self._board = _tensorboard_writer(self.path.parent / runs.TENSORBOARD_DIR)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._board is not None:
            self._board.close()
        self._file.close()

    def write(self, row: EpochRecord) -> None:
        v = row.validation
        self._csv.writerow(
            [
                row.step,
                row.epoch,
                repr(row.train_loss),
                "" if v is None else repr(v.loss),
                "" if v is None else repr(v.metric),
                repr(row.lr),
                f"{row.wall_seconds:.3f}",
            ]
        )
        self._file.flush()
        if self._board is not None:
            self._board.add_scalar("loss/train", row.train_loss, row.step)
            self._board.add_scalar("lr", row.lr, row.step)
            if v is not None:
                self._board.add_scalar("loss/val", v.loss, row.step)
                self._board.add_scalar(self.metric_name, v.metric, row.step)
