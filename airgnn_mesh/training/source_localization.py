"""Source localization (paper Sec. VII-A) as a task of the training loop.

Data: :func:`airgnn_mesh.tasks.source_localization.make_data` (graph, sources, splits from the
seed). Loss: cross-entropy over (sample, node) pairs, every node predicting its sample's source
community (over the live nodes only with dead nodes). Validation: per-node accuracy (selects
the model kept) and cross-entropy over the training channel, draws ``make_generator(device,
seed, 3)`` per sample; test: the same over the mode's test channel, draws ``make_generator(
device, seed, 4)``. The model's input and output sizes come from the data (1 value per node,
one readout output per community).
"""

from __future__ import annotations

import dataclasses
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .. import checkpoint as ckpt
from ..config import ConfigError, RunConfig, channels_for_mode
from ..convergence import convergence
from ..dead_nodes import surviving_cross_entropy
from ..device import resolve_device
from ..filters import AirGNN, ChannelDraw, precondition_gain
from ..local import ModelWeights
from ..runs import channel_record, load_run
from ..tasks import source_localization as sl
from .predict import classification_metrics, predict
from .retest import retest_channel
from .seeded import build_model, make_generator
from .task import LoopRecord, Phase, Task, Validation


def source_localization_config(cfg: RunConfig) -> RunConfig:
    """The config a source-localization run records: one input value per node and one
    readout output per community (derived from ``data``, whatever the model section says)."""
    model = dataclasses.replace(cfg.model, readout=cfg.data.n_communities, in_features=1)
    return cfg if model == cfg.model else dataclasses.replace(cfg, model=model)


class SourceLocalizationTask(Task):
    """Module docstring."""

    name = "source-localization"
    metric_name = "val_accuracy"

    def __init__(self, cfg: RunConfig, device: torch.device) -> None:
        self.device = device
        self.data = sl.make_data(cfg.data, cfg.seed)
        self.cfg = self.recorded_config(cfg)
        self.graph = self.data.graph
        self.train_channel, self.test_channel = channels_for_mode(self.cfg)
        self.input_scale = self.data.input_scale() if cfg.data.normalize_input else 1.0
        self.tap_gain = precondition_gain(self.train_channel, cfg.train.precondition, self.graph)

    @classmethod
    def recorded_config(cls, cfg: RunConfig) -> RunConfig:
        return source_localization_config(cfg)

    def build_model(self) -> tuple[AirGNN, torch.Generator]:
        model = build_model(self.cfg.model, self.cfg.seed, self.input_scale, device=self.device, tap_gain=self.tap_gain)
        self.x_train = torch.as_tensor(self.data.x_train, device=self.device, dtype=model.dtype)
        self.y_train = torch.as_tensor(self.data.y_train, device=self.device)
        return model, make_generator(self.device, self.cfg.seed, 1)

    def phases(self) -> list[Phase]:
        return [Phase(self.cfg.train.epochs, self.n_train())]

    def n_train(self) -> int:
        return int(self.data.x_train.shape[0])

    def batch_loss(self, model: AirGNN, idx: np.ndarray, draw: ChannelDraw, alive: Any) -> torch.Tensor:
        i = torch.as_tensor(idx, device=self.device)
        logits = model(self.x_train[i], self.graph, draw=draw, tx_mask=alive)  # (B, N, C)
        return surviving_cross_entropy(logits, self.y_train[i], alive)

    def _metrics(self, model: AirGNN, x: np.ndarray, y: np.ndarray, channel: Any, key: int) -> dict:
        tcfg = self.cfg.train
        gen = make_generator(self.device, self.cfg.seed, key)
        logits = predict(model, self.graph, x, channel, gen, tcfg.eval_batch_size, tcfg.eval_draws == "sample")
        return classification_metrics(logits, y)

    def validate(self, model: AirGNN) -> Validation:
        val = self._metrics(model, self.data.x_val, self.data.y_val, self.train_channel, 3)
        return Validation(val["loss"], val["accuracy"], val["accuracy"])

    def export(self, model: AirGNN) -> ModelWeights:
        return model.export_weights(version=1, meta=self.meta())

    def finish(self, model: AirGNN, weights: ModelWeights, record: LoopRecord) -> tuple[dict, dict]:
        cfg = self.cfg
        test = self._metrics(model, self.data.x_test, self.data.y_test, self.test_channel, 4)
        validated = [row for row in record.epochs if row.validation is not None]
        history = {
            "iteration": list(range(1, record.steps + 1)),
            "train_loss": [round(v, 6) for v in record.step_losses],
            "val_iteration": [row.step for row in validated],
            "val_loss": [round(row.validation.loss, 6) for row in validated],
            "val_accuracy": [round(row.validation.metric, 6) for row in validated],
        }
        metrics = {
            "task": cfg.task,
            "mode": cfg.mode,
            "seed": cfg.seed,
            "config": cfg.to_dict(),
            "test_accuracy": test["accuracy"],
            "test_accuracy_majority": test["accuracy_majority"],
            "test_loss": test["loss"],
            "test_prediction_entropy": test["prediction_entropy"],
            "val_accuracy_best": record.best.metric,
            "best_epoch": record.best_epoch,
            "convergence": convergence(history),
            "train_channel": channel_record(self.train_channel),
            "test_channel": channel_record(self.test_channel),
            "draws": {
                "train": cfg.train.train_draws,
                "eval": cfg.train.eval_draws,
                "fading_block": cfg.channel.fading_block,
            },
            "train_seconds": time.perf_counter() - record.t_start,
            "loop_seconds": record.loop_seconds,
            "steps": record.steps,
            "seconds_per_step": record.loop_seconds / max(record.steps, 1),
            "input_scale": self.input_scale,
            "tap_gain": self.tap_gain,
            "n_edges": self.graph.n_edges,
            "history": history,
            "environment": environment(self.device),
        }
        extra = {
            "sources": self.data.sources.tolist(),
            "community": self.data.community.tolist(),
            "test_accuracy": test["accuracy"],
        }
        return metrics, extra

    @classmethod
    def evaluate(cls, run_dir: Path, overrides: dict[str, Any], test_channel: str, seed: int | None) -> dict:
        run_cfg, c, model = load_run(run_dir)
        bad = set(overrides or {}) - {"channel", "train"}
        if bad:
            raise ConfigError(f"evaluate can change only channel.* and train.* (got {sorted(bad)[0]}.*)")
        run_cfg = run_cfg.with_overrides(overrides or {})
        channel = retest_channel(run_cfg, test_channel)
        device = resolve_device(run_cfg.train.device)
        model = model.to(device)
        data = sl.make_data(run_cfg.data, run_cfg.seed)
        check_graph(run_dir, data.graph, c.graph)
        eval_seed = run_cfg.seed if seed is None else int(seed)
        tcfg = run_cfg.train
        gen = make_generator(device, eval_seed, 4)
        logits = predict(model, c.graph, data.x_test, channel, gen, tcfg.eval_batch_size, tcfg.eval_draws == "sample")
        m = classification_metrics(logits, data.y_test)
        return {
            "run": str(run_dir),
            "task": run_cfg.task,
            "mode": run_cfg.mode,
            "seed": run_cfg.seed,
            "eval_seed": eval_seed,
            "test_channel": channel_record(channel),
            "test_accuracy": m["accuracy"],
            "test_accuracy_majority": m["accuracy_majority"],
            "test_loss": m["loss"],
            "test_prediction_entropy": m["prediction_entropy"],
            "config": run_cfg.to_dict(),
        }


def check_graph(run_dir: Path | str, regenerated: Any, saved: Any) -> None:
    """CheckpointError when the data's graph is not the checkpoint's (data regenerated or reloaded)."""
    same = regenerated.n_nodes == saved.n_nodes and np.array_equal(regenerated.senders, saved.senders)
    if not (same and np.array_equal(regenerated.receivers, saved.receivers)) or not np.allclose(
        regenerated.weights, saved.weights
    ):
        raise ckpt.CheckpointError(f"{run_dir}: regenerated graph differs from the checkpoint's graph")


def environment(device: torch.device) -> dict:
    """Versions and threads a run records."""
    return {
        "torch": torch.__version__,
        "device": str(device),
        "python": platform.python_version(),
        "threads": torch.get_num_threads(),
    }
