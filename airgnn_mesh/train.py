"""The training API in one import: train a run, re-evaluate it, and the pieces around them.

The one training loop is :mod:`airgnn_mesh.training.loop` (every task, every option), the
tasks are in :mod:`airgnn_mesh.training`, run directories are read and written by
:mod:`airgnn_mesh.runs`. This module re-exports what callers use.
"""

from __future__ import annotations

from .runs import channel_record, load_run, write_json
from .training.evaluate import evaluate_dead_nodes, evaluate_run
from .training.loop import lr_schedule, train_run
from .training.predict import classification_metrics, predict, prediction_entropy
from .training.registry import task_class
from .training.retest import TEST_CHANNELS
from .training.seeded import build_model, make_generator
from .training.source_localization import source_localization_config
from .training.task import OnBest


def recorded_config(cfg):
    """The config a training of ``cfg`` records (derived fields filled in; what compare's cache
    compares with a run's metrics.json)."""
    return task_class(cfg.task).recorded_config(cfg)


__all__ = [
    "TEST_CHANNELS",
    "OnBest",
    "build_model",
    "channel_record",
    "classification_metrics",
    "evaluate_dead_nodes",
    "evaluate_run",
    "load_run",
    "lr_schedule",
    "make_generator",
    "predict",
    "prediction_entropy",
    "recorded_config",
    "source_localization_config",
    "train_run",
    "write_json",
]
