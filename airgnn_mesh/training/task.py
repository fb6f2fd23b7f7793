"""The task interface of the one training loop (:mod:`airgnn_mesh.training.loop`).

A task supplies what differs between learning problems: its data (and how a minibatch's
loss is computed on it), its validation (a loss, a metric, and the score that selects the
model kept), its export (the weights a node runs), its test and metrics, and the
re-evaluation of a saved run. The loop supplies everything else, the same for every task:
Adam, the learning-rate schedule (``train.lr_schedule``), the training channel draws, the
dead-node masks (``train.dead_node_probability``), shuffling, model selection, publishing
each best model (``train --publish-to``), history.csv and the run directory.

Tasks: :mod:`.source_localization` (paper Sec. VII-A), :mod:`.flocking` (Sec. VII-B) and
:mod:`.own_data` (a graph and node data from a file).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from ..channel import ChannelConfig
from ..config import RunConfig
from ..filters import AirGNN, ChannelDraw
from ..graph import Graph
from ..local import ModelWeights

OnBest = Callable[[ModelWeights, Graph, dict], None]  # weights, graph, {epoch, step, metric, value}


@dataclass(frozen=True)
class Phase:
    """A run of epochs of the loop.

    ``n_samples``: training samples during the phase (the learning-rate schedule's length is
    known before training). ``select``: validate and keep the best model; a phase without
    selection continues from the best model so far and keeps its last model (DAgger).
    ``before(model)``: called at the start of the phase (DAgger's aggregation of new states).
    """

    epochs: int
    n_samples: int
    select: bool = True
    before: Callable[[AirGNN], None] | None = None


@dataclass(frozen=True)
class Validation:
    """One validation: the loss, the task's metric (``Task.metric_name``) and ``score``, which
    selects the model kept (larger is better: the accuracy, or minus a loss)."""

    loss: float
    metric: float
    score: float


@dataclass
class EpochRecord:
    """One row of history.csv (``runs.HISTORY_COLUMNS``)."""

    epoch: int
    step: int  # optimizer steps so far
    train_loss: float  # mean over the epoch's minibatches
    n_samples: int
    lr: float  # of the epoch's last step
    wall_seconds: float  # since the loop started, after the epoch's validation
    validation: Validation | None = None


@dataclass
class LoopRecord:
    """What the loop measured, for the task's metrics."""

    t_start: float  # time.perf_counter() when the run started
    step_losses: list[float] = field(default_factory=list)  # every minibatch's loss
    epochs: list[EpochRecord] = field(default_factory=list)
    best: Validation | None = None  # the best validation (None: never validated)
    best_epoch: int = 0
    steps: int = 0
    loop_seconds: float = 0.0
    t_loop_end: float = 0.0


class Task(abc.ABC):
    """One learning problem, as the loop sees it (module docstring).

    After construction: ``cfg`` (the config the run records: derived fields such as the
    model's input and output sizes filled in), ``graph`` (what the checkpoint and
    ``--publish-to`` carry), ``train_channel``, ``test_channel`` (``config.channels_for_mode``)
    and ``device``.
    """

    name: ClassVar[str]
    metric_name: ClassVar[str]  # the validation metric: metrics.json and history.csv's fifth column
    # validate at the last epoch of a selecting phase whatever train.val_every (else only every
    # val_every epochs): kept per task so that every seeded training stays what it was
    validates_last_epoch: ClassVar[bool] = True

    cfg: RunConfig
    graph: Graph
    train_channel: ChannelConfig
    test_channel: ChannelConfig
    device: torch.device

    @classmethod
    def recorded_config(cls, cfg: RunConfig) -> RunConfig:
        """The config a run of ``cfg`` records (the default: ``cfg`` itself)."""
        return cfg

    @abc.abstractmethod
    def build_model(self) -> tuple[AirGNN, torch.Generator]:
        """The initialized model on ``device`` and the generator of the training channel draws."""

    @abc.abstractmethod
    def phases(self) -> list[Phase]:
        """The phases of the run, in order."""

    @abc.abstractmethod
    def n_train(self) -> int:
        """Training samples now (a phase's ``before`` may add some)."""

    def batch_nodes(self, idx: np.ndarray) -> int:
        """Nodes of the forward of minibatch ``idx`` (the length of its dead-node mask)."""
        return self.graph.n_nodes

    @abc.abstractmethod
    def batch_loss(self, model: AirGNN, idx: np.ndarray, draw: ChannelDraw, alive: torch.Tensor | None) -> torch.Tensor:
        """The loss of training samples ``idx`` (B,) over ``draw``, the dead nodes (0 in
        ``alive``, None: none) silenced and left out of the loss."""

    @abc.abstractmethod
    def validate(self, model: AirGNN) -> Validation:
        """Loss, metric and selection score on the validation set (over the training channel)."""

    @abc.abstractmethod
    def export(self, model: AirGNN) -> ModelWeights:
        """The weights the nodes run (what the checkpoint holds and --publish-to sends)."""

    @abc.abstractmethod
    def finish(self, model: AirGNN, weights: ModelWeights, record: LoopRecord) -> tuple[dict, dict]:
        """Test the kept model; return (metrics.json's content, the checkpoint's extra)."""

    @classmethod
    @abc.abstractmethod
    def evaluate(cls, run_dir: Path, overrides: dict[str, Any], test_channel: str, seed: int | None) -> dict:
        """Re-test a saved run under another config/channel (``airgnn-mesh evaluate``)."""

    def meta(self) -> dict:
        """The weights' metadata: task, mode, seed."""
        return {"task": self.cfg.task, "mode": self.cfg.mode, "seed": self.cfg.seed}
