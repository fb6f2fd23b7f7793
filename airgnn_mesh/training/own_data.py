"""Your own graph and node data (``train --data FILE.npz``) as a task of the training loop.

The file (format: :mod:`airgnn_mesh.tasks.own_data`, docs/own-data.md) gives the graph, the
inputs x (S, N, F) and per-node targets: classes (node classification: cross-entropy loss,
accuracy over (sample, node) pairs) or real values (node regression: mean squared error loss,
rmse). The model's input and output sizes come from the file, and the run records the file's
path and SHA-256 (``data.sha256``): a re-evaluation refuses a file that changed. Draws: training
``make_generator(device, seed, 1)``, validation 3, test 4, as source localization. The
checkpoint holds the graph (normalized), the weights and, in its extra, the test split's
sample indices.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..config import ConfigError, RunConfig, channels_for_mode
from ..dead_nodes import surviving_cross_entropy, surviving_mse
from ..device import resolve_device
from ..filters import AirGNN, ChannelDraw, precondition_gain
from ..local import ModelWeights
from ..runs import channel_record, load_run
from ..tasks.own_data import OwnData, load_own_data
from .predict import node_classification_metrics, node_regression_metrics, predict
from .retest import retest_channel
from .seeded import build_model, make_generator
from .source_localization import check_graph, environment
from .task import LoopRecord, Phase, Task, Validation

METRIC = {"classification": "accuracy", "regression": "rmse"}  # the task's metric, per kind of target


def _recorded(cfg: RunConfig, data: OwnData) -> RunConfig:
    model = dataclasses.replace(cfg.model, in_features=int(data.x.shape[2]), readout=data.n_outputs)
    return dataclasses.replace(cfg, model=model, data=dataclasses.replace(cfg.data, sha256=data.sha256))


def _metrics(data: OwnData, out: np.ndarray, y: np.ndarray) -> dict:
    """Loss, the kind's metric (accuracy or rmse) and, for classes, the prediction entropy."""
    if data.kind == "classification":
        return node_classification_metrics(out, y)
    return node_regression_metrics(out, y)


class OwnDataTask(Task):
    """Module docstring. ``metric_name``: ``val_accuracy`` (classes) or ``val_rmse`` (targets)."""

    name = "own-data"
    metric_name = "val_metric"  # set per file in __init__

    def __init__(self, cfg: RunConfig, device: torch.device) -> None:
        self.device = device
        self.data = load_own_data(cfg.data, cfg.seed)
        self.cfg = _recorded(cfg, self.data)
        self.metric_name = f"val_{METRIC[self.data.kind]}"
        self.graph = self.data.graph
        self.train_channel, self.test_channel = channels_for_mode(self.cfg)
        self.x_train_np, self.y_train_np = self.data.part("train")
        self.input_scale = float(1.0 / np.sqrt(np.mean(self.x_train_np**2))) if cfg.data.normalize_input else 1.0
        if not np.isfinite(self.input_scale):
            raise ConfigError(
                f"data file {cfg.data.path}: the training inputs are all 0 (set data.normalize_input=false)"
            )
        self.tap_gain = precondition_gain(self.train_channel, cfg.train.precondition, self.graph)

    @classmethod
    def recorded_config(cls, cfg: RunConfig) -> RunConfig:
        return _recorded(cfg, load_own_data(cfg.data, cfg.seed))

    def build_model(self) -> tuple[AirGNN, torch.Generator]:
        model = build_model(self.cfg.model, self.cfg.seed, self.input_scale, device=self.device, tap_gain=self.tap_gain)
        self.x_train = torch.as_tensor(self.x_train_np, device=self.device, dtype=model.dtype)
        ydtype = torch.int64 if self.data.kind == "classification" else model.dtype
        self.y_train = torch.as_tensor(self.y_train_np, device=self.device, dtype=ydtype)
        return model, make_generator(self.device, self.cfg.seed, 1)

    def phases(self) -> list[Phase]:
        return [Phase(self.cfg.train.epochs, self.n_train())]

    def n_train(self) -> int:
        return int(self.x_train_np.shape[0])

    def batch_loss(self, model: AirGNN, idx: np.ndarray, draw: ChannelDraw, alive: Any) -> torch.Tensor:
        i = torch.as_tensor(idx, device=self.device)
        out = model(self.x_train[i], self.graph, draw=draw, tx_mask=alive)  # (B, N, C)
        if self.data.kind == "classification":
            return surviving_cross_entropy(out, self.y_train[i], alive)
        return surviving_mse(out, self.y_train[i], alive)

    def _evaluate(self, model: AirGNN, part: str, channel: Any, key: int) -> dict:
        tcfg = self.cfg.train
        x, y = self.data.part(part)
        gen = make_generator(self.device, self.cfg.seed, key)
        out = predict(model, self.graph, x, channel, gen, tcfg.eval_batch_size, tcfg.eval_draws == "sample")
        return _metrics(self.data, out, y)

    def validate(self, model: AirGNN) -> Validation:
        m = self._evaluate(model, "val", self.train_channel, 3)
        metric = m[METRIC[self.data.kind]]
        return Validation(m["loss"], metric, metric if self.data.kind == "classification" else -m["loss"])

    def export(self, model: AirGNN) -> ModelWeights:
        return model.export_weights(version=1, meta=self.meta())

    def finish(self, model: AirGNN, weights: ModelWeights, record: LoopRecord) -> tuple[dict, dict]:
        cfg, data = self.cfg, self.data
        test = self._evaluate(model, "test", self.test_channel, 4)
        name = METRIC[data.kind]
        sizes = {part: int(data.indices(part).size) for part in ("train", "val", "test")}
        history = [
            {"epoch": r.epoch, "step": r.step, "train_loss": r.train_loss}
            | ({} if r.validation is None else {"val_loss": r.validation.loss, self.metric_name: r.validation.metric})
            for r in record.epochs
        ]
        metrics = {
            "task": cfg.task,
            "mode": cfg.mode,
            "seed": cfg.seed,
            "config": cfg.to_dict(),
            "kind": data.kind,
            "test_metric_name": name,
            "test_metric": test[name],
            f"test_{name}": test[name],
            "test_loss": test["loss"],
            f"val_{name}_best": None if record.best is None else record.best.metric,
            "best_epoch": record.best_epoch,
            "train_channel": channel_record(self.train_channel),
            "test_channel": channel_record(self.test_channel),
            "draws": {
                "train": cfg.train.train_draws,
                "eval": cfg.train.eval_draws,
                "fading_block": cfg.channel.fading_block,
            },
            "data": {"path": cfg.data.path, "sha256": data.sha256, "samples": sizes},
            "train_seconds": time.perf_counter() - record.t_start,
            "steps": record.steps,
            "input_scale": self.input_scale,
            "tap_gain": self.tap_gain,
            "n_edges": self.graph.n_edges,
            "history": history,
            "environment": environment(self.device),
        }
        if "prediction_entropy" in test:
            metrics["test_prediction_entropy"] = test["prediction_entropy"]
        extra = {
            "task": "own-data",
            "kind": data.kind,
            "data_file": cfg.data.path,
            "data_sha256": data.sha256,
            "test_indices": data.indices("test").tolist(),
            "test_metric": test[name],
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
        data = load_own_data(run_cfg.data, run_cfg.seed)  # refuses a file that changed (sha256)
        check_graph(run_dir, data.graph, c.graph)
        eval_seed = run_cfg.seed if seed is None else int(seed)
        x, y = data.part("test")
        tcfg = run_cfg.train
        gen = make_generator(device, eval_seed, 4)
        m = _metrics(
            data, predict(model, c.graph, x, channel, gen, tcfg.eval_batch_size, tcfg.eval_draws == "sample"), y
        )
        name = METRIC[data.kind]
        out = {
            "run": str(run_dir),
            "task": run_cfg.task,
            "mode": run_cfg.mode,
            "seed": run_cfg.seed,
            "eval_seed": eval_seed,
            "kind": data.kind,
            "test_channel": channel_record(channel),
            "test_metric_name": name,
            "test_metric": m[name],
            f"test_{name}": m[name],
            "test_loss": m["loss"],
            "config": run_cfg.to_dict(),
        }
        if "prediction_entropy" in m:
            out["test_prediction_entropy"] = m["prediction_entropy"]
        return out
