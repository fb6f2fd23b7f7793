"""The one training loop, for every task (paper Alg. 2 / Alg. 3, equivalently SGD on eq. 31/32, Alg. 4).

One iteration t: draw the channel (RES(G, rho) gains and noise with CSI; Rayleigh gains and
noise without), forward a minibatch through the AirGNN realized on that draw, compute the
task's loss and take an Adam step (beta1 = 0.9, beta2 = 0.999). The training draw is shared by
the minibatch by default (``train.train_draws = "batch"``, the paper's "batch size of
channels 1"). The model with the best validation score (under the training channel) is kept.

Options, the same for every task: ``train.lr_schedule`` ("cosine": the lr times
``(1 + cos(pi t / T))/2`` after step t of the run's T steps); ``train.dead_node_probability``
(each minibatch silences a random set of dead nodes in every round and leaves their outputs out
of the loss, :mod:`airgnn_mesh.dead_nodes`; validation and test stay healthy); ``on_best``
(``train --publish-to``: each new best model to a running mesh). What a task supplies:
:class:`airgnn_mesh.training.task.Task`.

Random streams of run seed s, each its own (so an option never shifts another's numbers):
the task's data; the init (the task's); shuffling ``default_rng([s, 2])``; training channel
draws (the generator the task returns); dead-node masks ``make_generator(device, s, 5)``,
drawn only when the probability is > 0.

A run directory gets ``model.npz``, ``metrics.json`` and ``history.csv`` (:mod:`airgnn_mesh.runs`).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from .. import checkpoint as ckpt
from .. import runs
from ..config import ConfigError, RunConfig
from ..dead_nodes import DEAD_NODE_MASK_KEY, draw_alive_mask
from ..device import resolve_device
from ..filters import AirGNN, ChannelDraw
from .history import HistoryLog
from .registry import task_class
from .seeded import make_generator
from .task import EpochRecord, LoopRecord, OnBest, Phase, Task


def lr_schedule(opt: torch.optim.Optimizer, name: str, total_steps: int) -> torch.optim.lr_scheduler.LRScheduler | None:
    """``train.lr_schedule``: None for "constant"; "cosine" scales the lr by
    ``(1 + cos(pi t / T)) / 2`` after step t of T (call ``.step()`` after each optimizer step)."""
    if name == "constant":
        return None
    if name == "cosine":
        return torch.optim.lr_scheduler.LambdaLR(
            opt, lambda t: 0.5 * (1.0 + math.cos(math.pi * min(t, total_steps) / total_steps))
        )
    raise ConfigError(f"train.lr_schedule must be 'constant' or 'cosine', got {name!r}")


def _progress_bar(enabled: bool, total: int, desc: str):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc=desc, unit="step", leave=False, dynamic_ncols=True, file=sys.stderr)


class _Loop:
    """The state of one run of the loop: optimizer, schedule, streams, best model, record."""

    def __init__(
        self, task: Task, model: AirGNN, gen_train: torch.Generator, on_best: OnBest | None, progress: bool
    ) -> None:
        cfg = task.cfg
        self.task, self.model, self.on_best, self.tcfg = task, model, on_best, cfg.train
        self.opt = torch.optim.Adam(
            model.parameters(), lr=self.tcfg.lr, betas=(0.9, 0.999), weight_decay=self.tcfg.weight_decay
        )
        self.phases = task.phases()
        total = sum(p.epochs * math.ceil(p.n_samples / self.tcfg.batch_size) for p in self.phases)
        self.sched = lr_schedule(self.opt, self.tcfg.lr_schedule, total)
        self.draw = ChannelDraw(task.train_channel, gen_train, self.tcfg.train_draws == "sample")
        p_dead = self.tcfg.dead_node_probability
        self.gen_dead = make_generator(task.device, cfg.seed, DEAD_NODE_MASK_KEY) if p_dead > 0 else None
        self.shuffle_rng = np.random.default_rng([cfg.seed, 2])
        self.best_state: dict | None = None
        self.best_score = -math.inf  # a NaN or infinite validation loss is never selected
        self.epoch = 0
        self.record = LoopRecord(t_start=time.perf_counter())
        self.bar = _progress_bar(progress and self.tcfg.progress, total, f"train {cfg.task} {cfg.mode} seed={cfg.seed}")

    def run(self, log: HistoryLog) -> None:
        t_loop = time.perf_counter()
        for phase in self.phases:
            if not phase.select and self.best_state is not None:
                # continue from the best model so far and keep the phase's last model
                self.model.load_state_dict(self.best_state)
                self.best_state = None
            if phase.before is not None:
                phase.before(self.model)
            for i in range(phase.epochs):
                last = i == phase.epochs - 1
                log.write(self.epoch_(phase, last, t_loop))
            if not phase.select:
                self.record.best_epoch = self.epoch
                self._publish(None)
        if self.bar is not None:
            self.bar.close()
        self.record.t_loop_end = time.perf_counter()
        self.record.loop_seconds = self.record.t_loop_end - t_loop
        if self.best_state is not None:
            self.model.load_state_dict(self.best_state)

    def epoch_(self, phase: Phase, last: bool, t_loop: float) -> EpochRecord:
        """One pass over the training set, then (when due) a validation and model selection."""
        task, model, bs = self.task, self.model, self.tcfg.batch_size
        self.epoch += 1
        model.train()
        n = task.n_train()
        order = self.shuffle_rng.permutation(n)
        losses: list[float] = []
        lr = self.opt.param_groups[0]["lr"]
        for b0 in range(0, n, bs):
            idx = order[b0 : b0 + bs]
            alive = None
            if self.gen_dead is not None:
                p_dead = self.tcfg.dead_node_probability
                alive = draw_alive_mask(self.gen_dead, task.batch_nodes(idx), p_dead, model.dtype)
            loss = task.batch_loss(model, idx, self.draw, alive)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            lr = self.opt.param_groups[0]["lr"]
            if self.sched is not None:
                self.sched.step()
            losses.append(loss.item())
            if self.bar is not None:
                self.bar.update(1)
        self.record.steps += len(losses)
        self.record.step_losses += losses
        row = EpochRecord(self.epoch, self.record.steps, float(np.mean(losses)), n, lr, 0.0)
        due = self.epoch % self.tcfg.val_every == 0 or (last and task.validates_last_epoch)
        if phase.select and due:
            row.validation = v = task.validate(model)
            if self.bar is not None:
                self.bar.set_postfix(loss=f"{row.train_loss:.4g}", **{task.metric_name: f"{v.metric:.4g}"})
            if v.score > self.best_score:
                self.best_score, self.record.best, self.record.best_epoch = v.score, v, self.epoch
                self.best_state = {k: t.detach().clone() for k, t in model.state_dict().items()}
                self._publish(v.metric)
        row.wall_seconds = time.perf_counter() - t_loop
        self.record.epochs.append(row)
        return row

    def _publish(self, value: float | None) -> None:
        """``on_best`` with the model the run would keep now (a new best, or a phase's last)."""
        if self.on_best is None:
            return
        info = {"epoch": self.epoch, "step": self.record.steps, "metric": self.task.metric_name, "value": value}
        self.on_best(self.task.export(self.model), self.task.graph, info)


def train_run(cfg: RunConfig, out_dir: Path | str, progress: bool = True, on_best: OnBest | None = None) -> dict:
    """Train the run ``cfg`` (any task) into ``out_dir``; return its metrics.

    Writes ``model.npz``, ``metrics.json`` (with the code revision and a UTC timestamp) and
    ``history.csv`` (:mod:`airgnn_mesh.runs`). ``on_best(weights, graph, info)``: called with the
    exported weights each time the model the run keeps changes (a new best validation score;
    after a phase without selection, its last model); ``info``: epoch, step, metric, value (None
    after a phase without selection). The training's numbers do not depend on it.
    """
    out_dir = Path(out_dir)
    device = resolve_device(cfg.train.device)  # before any work: a missing GPU is said at once
    task = task_class(cfg.task)(cfg, device)
    model, gen_train = task.build_model()
    loop = _Loop(task, model, gen_train, on_best, progress)
    out_dir.mkdir(parents=True, exist_ok=True)
    with HistoryLog(out_dir, task.metric_name) as log:
        loop.run(log)
    weights = task.export(model)
    metrics, extra = task.finish(model, weights, loop.record)
    metrics["revision"] = runs.code_revision()
    metrics["timestamp"] = runs.utc_timestamp()
    ckpt.save_checkpoint(out_dir / ckpt.CHECKPOINT_NAME, task.cfg.to_dict(), task.graph, weights, extra)
    runs.write_json(out_dir / runs.METRICS_NAME, metrics)
    return metrics
