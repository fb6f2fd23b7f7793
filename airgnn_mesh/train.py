"""Training with CSI (Alg. 2), without CSI (Alg. 3) and the two baselines; evaluation; runs.

One training iteration t (paper Alg. 2 / Alg. 3, equivalently SGD on eq. 31/32, Alg. 4):
draw the channel (RES(G, rho) gains and noise with CSI; Rayleigh gains and noise without),
forward a minibatch through the AirGNN realized on that draw, compute the loss and take an
Adam step (beta1 = 0.9, beta2 = 0.999). The training draw is shared by the minibatch by
default (``train.train_draws = "batch"``, the paper's "batch size of channels 1");
evaluation draws per sample (``train.eval_draws = "sample"``). The model with the best
validation accuracy (under the training channel) is kept. With ``train.sender_dropout > 0``
each minibatch also silences a random set of dead senders in every round and leaves their
outputs out of the loss (``airgnn_mesh.sender_dropout``, beyond the paper); validation and test
stay healthy.

A run directory holds ``model.npz`` (see ``airgnn_mesh.checkpoint``) and ``metrics.json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from . import checkpoint as ckpt
from .channel import IDEAL, ChannelConfig
from .config import TASKS, ConfigError, RunConfig, channels_for_mode, check_task_train_limits
from .convergence import convergence
from .device import resolve_device
from .filters import AirGNN, ChannelDraw, ModelConfig, model_from_weights, precondition_gain
from .flocking_train import evaluate_flocking, train_flocking
from .graph import Graph
from .local import ModelWeights
from .sender_dropout import SENDER_DROPOUT_KEY, draw_alive_mask, surviving_cross_entropy
from .tasks import source_localization as sl

OnBest = Callable[[ModelWeights, Graph, dict], None]  # weights, graph, {epoch, step, val_accuracy}

METRICS_NAME = "metrics.json"


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
def make_generator(device: torch.device, *key: int) -> torch.Generator:
    """A torch.Generator seeded from ``key`` (mixed through numpy's SeedSequence)."""
    seed = int(np.random.SeedSequence([int(k) for k in key]).generate_state(1, dtype=np.uint64)[0] >> 1)
    return torch.Generator(device=device).manual_seed(seed)


def build_model(
    model_cfg: ModelConfig,
    seed: int,
    input_scale: float = 1.0,
    output_scale: float = 1.0,
    device: Any = "cpu",
    tap_gain: float = 1.0,
) -> AirGNN:
    """A freshly initialized AirGNN; init draws from a forked RNG seeded by ``seed`` only.

    ``tap_gain``: the preconditioning constant c (``filters.precondition_gain``); the init draws
    theta, the same numbers whatever c.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(np.random.SeedSequence([int(seed), 7]).generate_state(1)[0]))
        model = AirGNN(model_cfg, input_scale, output_scale, tap_gain)
    return model.to(device)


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


def write_json(path: Path, obj: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=_json_default))
    tmp.replace(path)


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON-serializable: {type(o).__name__}")


def channel_record(c: ChannelConfig) -> dict:
    d = dataclasses.asdict(c)
    d["snr_db"] = "inf" if math.isinf(c.snr_db) else c.snr_db
    d["label"] = c.describe()
    return d


# --------------------------------------------------------------------------------------------
# evaluation
# --------------------------------------------------------------------------------------------
@torch.no_grad()
def predict(
    model: AirGNN,
    graph: Graph,
    x: np.ndarray,
    channel: ChannelConfig,
    generator: torch.Generator,
    batch_size: int = 500,
    per_sample: bool = True,
    tx_mask: torch.Tensor | None = None,
) -> np.ndarray:
    """Every node's outputs for every sample: x (M, N, F0) -> (M, N, C), fresh channel draws.

    ``tx_mask``: (N,) 0/1 on the generator's device, 0 for a sender silenced in every round
    (``AirGNN.forward``); None: every node transmits.
    """
    model.eval()
    device = generator.device
    draw = ChannelDraw(channel, generator, per_sample)
    out = []
    for start in range(0, x.shape[0], batch_size):
        xb = torch.as_tensor(x[start : start + batch_size], device=device, dtype=model.dtype)
        out.append(model(xb, graph, draw=draw, tx_mask=tx_mask).cpu().numpy())
    return np.concatenate(out)


def classification_metrics(logits: np.ndarray, labels: np.ndarray) -> dict:
    """Per-node accuracy, majority-vote accuracy, mean per-node cross-entropy, and the
    normalized entropy of the predicted classes (:func:`prediction_entropy`)."""
    t = torch.as_tensor(logits, dtype=torch.float64)
    n = logits.shape[1]
    loss = F.cross_entropy(t.reshape(-1, logits.shape[-1]), torch.as_tensor(labels).repeat_interleave(n)).item()
    return {
        "accuracy": sl.per_node_accuracy(logits, labels),
        "accuracy_majority": sl.majority_accuracy(logits, labels),
        "loss": loss,
        "prediction_entropy": prediction_entropy(logits),
    }


def prediction_entropy(logits: np.ndarray) -> float:
    """Entropy of the histogram of predicted classes over all (sample, node) pairs, divided by
    log C: 1 when every class is predicted equally often, 0 for a model that predicts one class
    (a degenerate classifier whose accuracy is the frequency of that class). logits (M, N, C)."""
    c = logits.shape[-1]
    counts = np.bincount(np.asarray(logits).argmax(-1).ravel(), minlength=c).astype(np.float64)
    p = counts[counts > 0] / counts.sum()
    return float(-(p * np.log(p)).sum() / math.log(c)) if c > 1 else 0.0


# --------------------------------------------------------------------------------------------
# source localization
# --------------------------------------------------------------------------------------------
def source_localization_config(cfg: RunConfig) -> RunConfig:
    """The config a source-localization run records: one input value per node and one
    readout output per community (derived from ``data``, whatever the model section says)."""
    model = dataclasses.replace(cfg.model, readout=cfg.data.n_communities, in_features=1)
    return cfg if model == cfg.model else dataclasses.replace(cfg, model=model)


def train_source_localization(
    cfg: RunConfig, out_dir: Path, progress: bool = True, on_best: OnBest | None = None
) -> dict:
    """Train one (mode, seed) of Sec. VII-A and write the run directory. Returns metrics.

    ``on_best(weights, graph, info)``: called with the exported weights each time the validation
    accuracy reaches a new best (``info``: epoch, step, val_accuracy); the training's numbers do
    not depend on it (exporting draws nothing)."""
    from tqdm import tqdm

    t_start = time.perf_counter()
    device = resolve_device(cfg.train.device)
    data = sl.make_data(cfg.data, cfg.seed)
    cfg = source_localization_config(cfg)
    train_channel, test_channel = channels_for_mode(cfg)
    input_scale = data.input_scale() if cfg.data.normalize_input else 1.0
    tap_gain = precondition_gain(train_channel, cfg.train.precondition, data.graph)
    model = build_model(cfg.model, cfg.seed, input_scale, device=device, tap_gain=tap_gain)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.train.lr, betas=(0.9, 0.999), weight_decay=cfg.train.weight_decay)
    gen_train = make_generator(device, cfg.seed, 1)
    dead_probability = cfg.train.sender_dropout
    gen_dropout = make_generator(device, cfg.seed, SENDER_DROPOUT_KEY) if dead_probability > 0 else None
    shuffle_rng = np.random.default_rng([cfg.seed, 2])
    steps_per_epoch = math.ceil(data.x_train.shape[0] / cfg.train.batch_size)
    sched = lr_schedule(opt, cfg.train.lr_schedule, steps_per_epoch * cfg.train.epochs)
    x_train = torch.as_tensor(data.x_train, device=device, dtype=model.dtype)
    y_train = torch.as_tensor(data.y_train, device=device)
    n_nodes = data.graph.n_nodes
    per_sample_train = cfg.train.train_draws == "sample"
    draw = ChannelDraw(train_channel, gen_train, per_sample_train)
    history: dict[str, list] = {
        "iteration": [],
        "train_loss": [],
        "val_iteration": [],
        "val_loss": [],
        "val_accuracy": [],
    }
    best = {"val_accuracy": -1.0, "epoch": 0, "state": None}
    total = steps_per_epoch * cfg.train.epochs
    bar = tqdm(
        total=total,
        disable=(not progress) or None,
        desc=f"train {cfg.mode} seed={cfg.seed}",
        unit="step",
        leave=False,
        dynamic_ncols=True,
    )
    step = 0
    t_loop = time.perf_counter()
    for epoch in range(1, cfg.train.epochs + 1):
        model.train()
        order = torch.as_tensor(shuffle_rng.permutation(data.x_train.shape[0]), device=device)
        running = 0.0
        for b in range(steps_per_epoch):
            idx = order[b * cfg.train.batch_size : (b + 1) * cfg.train.batch_size]
            alive = (
                None if gen_dropout is None else draw_alive_mask(gen_dropout, n_nodes, dead_probability, model.dtype)
            )
            logits = model(x_train[idx], data.graph, draw=draw, tx_mask=alive)  # (B, N, C)
            loss = surviving_cross_entropy(logits, y_train[idx], alive)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if sched is not None:
                sched.step()
            step += 1
            loss_value = loss.item()
            running += loss_value
            history["iteration"].append(step)
            history["train_loss"].append(round(loss_value, 6))
            bar.update(1)
        if epoch % cfg.train.val_every == 0 or epoch == cfg.train.epochs:
            val = classification_metrics(
                predict(
                    model,
                    data.graph,
                    data.x_val,
                    train_channel,
                    make_generator(device, cfg.seed, 3),
                    cfg.train.eval_batch_size,
                    cfg.train.eval_draws == "sample",
                ),
                data.y_val,
            )
            history["val_iteration"].append(step)
            history["val_loss"].append(round(val["loss"], 6))
            history["val_accuracy"].append(round(val["accuracy"], 6))
            bar.set_postfix(loss=f"{running / steps_per_epoch:.3f}", val_acc=f"{val['accuracy']:.3f}")
            if val["accuracy"] > best["val_accuracy"]:
                best = {
                    "val_accuracy": val["accuracy"],
                    "epoch": epoch,
                    "state": {k: v.detach().clone() for k, v in model.state_dict().items()},
                }
                if on_best is not None:
                    meta = {"task": cfg.task, "mode": cfg.mode, "seed": cfg.seed}
                    info = {"epoch": epoch, "step": step, "val_accuracy": val["accuracy"]}
                    on_best(model.export_weights(version=1, meta=meta), data.graph, info)
    bar.close()
    loop_seconds = time.perf_counter() - t_loop
    model.load_state_dict(best["state"])
    test = classification_metrics(
        predict(
            model,
            data.graph,
            data.x_test,
            test_channel,
            make_generator(device, cfg.seed, 4),
            cfg.train.eval_batch_size,
            cfg.train.eval_draws == "sample",
        ),
        data.y_test,
    )
    train_seconds = time.perf_counter() - t_start
    metrics = {
        "task": cfg.task,
        "mode": cfg.mode,
        "seed": cfg.seed,
        "config": cfg.to_dict(),
        "test_accuracy": test["accuracy"],
        "test_accuracy_majority": test["accuracy_majority"],
        "test_loss": test["loss"],
        "test_prediction_entropy": test["prediction_entropy"],
        "val_accuracy_best": best["val_accuracy"],
        "best_epoch": best["epoch"],
        "convergence": convergence(history),
        "train_channel": channel_record(train_channel),
        "test_channel": channel_record(test_channel),
        "draws": {
            "train": cfg.train.train_draws,
            "eval": cfg.train.eval_draws,
            "fading_block": cfg.channel.fading_block,
        },
        "train_seconds": train_seconds,
        "loop_seconds": loop_seconds,
        "steps": step,
        "seconds_per_step": loop_seconds / max(step, 1),
        "input_scale": input_scale,
        "tap_gain": tap_gain,
        "n_edges": data.graph.n_edges,
        "history": history,
        "environment": {
            "torch": torch.__version__,
            "device": str(device),
            "python": platform.python_version(),
            "threads": torch.get_num_threads(),
        },
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    weights = model.export_weights(version=1, meta={"task": cfg.task, "mode": cfg.mode, "seed": cfg.seed})
    ckpt.save_checkpoint(
        out_dir / ckpt.CHECKPOINT_NAME,
        cfg.to_dict(),
        data.graph,
        weights,
        extra={
            "sources": data.sources.tolist(),
            "community": data.community.tolist(),
            "test_accuracy": test["accuracy"],
        },
    )
    write_json(out_dir / METRICS_NAME, metrics)
    return metrics


# --------------------------------------------------------------------------------------------
# runs: train, load, re-evaluate
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TaskRunner:
    """How :func:`train_run` and :func:`evaluate_run` run one task (the trainer's task interface)."""

    train: Callable[..., dict]  # (cfg, out_dir, progress, on_best) -> metrics; writes model.npz, metrics.json
    evaluate: Callable[..., dict]  # (run_dir, overrides, test_channel, seed) -> the re-test's result
    publishes_best: bool  # takes on_best (``train --publish-to``)


def train_run(cfg: RunConfig, out_dir: Path | str, progress: bool = True, on_best: OnBest | None = None) -> dict:
    """Train the run ``cfg`` into ``out_dir`` (model.npz + metrics.json); return the metrics.
    ``on_best``: see :func:`train_source_localization` (a task whose runner publishes its bests)."""
    runner = TASK_RUNNERS[cfg.task]
    if on_best is not None and not runner.publishes_best:
        raise ConfigError(f"publishing each best model (--publish-to) is not supported for task {cfg.task!r}")
    check_task_train_limits(cfg)
    return runner.train(cfg, Path(out_dir), progress, on_best)


def _train_flocking_run(cfg: RunConfig, out_dir: Path, progress: bool, on_best: OnBest | None) -> dict:
    return train_flocking(cfg, out_dir, progress)


def load_run(run_dir: Path | str, dtype: str | None = None) -> tuple[RunConfig, ckpt.Checkpoint, AirGNN]:
    """Read a run's checkpoint and rebuild its model (optionally in another dtype)."""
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


TEST_CHANNELS = ("mode", "ideal", "nocsi", "csi")


def evaluate_run(
    run_dir: Path | str,
    overrides: dict[str, dict[str, Any]] | None = None,
    test_channel: str = "mode",
    seed: int | None = None,
) -> dict:
    """Re-evaluate a trained run on its test set under another channel (either task).

    Args:
        overrides: ``{"channel": {...}, "train": {...}}`` applied to the saved config.
        test_channel: "mode" (the mode's test channel), or force "ideal", "nocsi" or "csi".
        seed: seed of the evaluation's channel draws (default: the run's seed).
    """
    run_cfg, _, _ = load_run(run_dir)  # a bad checkpoint is rejected here, whatever the task
    return TASK_RUNNERS[run_cfg.task].evaluate(run_dir, overrides, test_channel, seed)


def _evaluate_source_localization(
    run_dir: Path | str, overrides: dict | None, test_channel: str, seed: int | None
) -> dict:
    run_cfg, c, model = load_run(run_dir)
    bad = set(overrides or {}) - {"channel", "train"}
    if bad:
        raise ConfigError(f"evaluate can change only channel.* and train.* (got {sorted(bad)[0]}.*)")
    if test_channel not in TEST_CHANNELS:
        raise ConfigError(f"test channel must be one of {TEST_CHANNELS}, got {test_channel!r}")
    run_cfg = run_cfg.with_overrides(overrides or {})
    device = resolve_device(run_cfg.train.device)
    model = model.to(device)
    data = sl.make_data(run_cfg.data, run_cfg.seed)
    if not np.array_equal(data.graph.senders, c.graph.senders) or not np.allclose(data.graph.weights, c.graph.weights):
        raise ckpt.CheckpointError(f"{run_dir}: regenerated graph differs from the checkpoint's graph")
    if test_channel == "mode":
        channel = channels_for_mode(run_cfg)[1]
    elif test_channel == "ideal":
        channel = IDEAL
    else:
        channel = dataclasses.replace(run_cfg.channel, csi=(test_channel == "csi"))
    eval_seed = run_cfg.seed if seed is None else int(seed)
    logits = predict(
        model,
        c.graph,
        data.x_test,
        channel,
        make_generator(device, eval_seed, 4),
        run_cfg.train.eval_batch_size,
        run_cfg.train.eval_draws == "sample",
    )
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


def _evaluate_flocking_run(run_dir: Path | str, overrides: dict | None, test_channel: str, seed: int | None) -> dict:
    return evaluate_flocking(Path(run_dir), overrides or {}, test_channel, seed)


# the task registry of training and re-evaluation (config.TASKS names the same tasks)
TASK_RUNNERS = {
    "source-localization": TaskRunner(train_source_localization, _evaluate_source_localization, publishes_best=True),
    "flocking": TaskRunner(_train_flocking_run, _evaluate_flocking_run, publishes_best=False),
}
assert set(TASK_RUNNERS) == set(TASKS), "a task without a runner"
