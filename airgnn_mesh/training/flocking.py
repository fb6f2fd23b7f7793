"""Imitation learning of a decentralized flocking controller (paper Sec. VII-B) as a task of the loop.

Setup, top to bottom:

* Data: expert trajectories (:func:`airgnn_mesh.tasks.flocking.expert_accel`) from random
  initial states; one *sample* is one state of one trajectory (its 6 local features per robot,
  its own communication graph, the expert's acceleration). Splits are trajectories
  (paper: 450 = 400 / 25 / 25), each from its own keyed generator ``default_rng([seed, 1, split])``.
* A minibatch of B samples (paper: B = 20) is one forward over the disjoint union of their B
  graphs (input (1, B*N, 6)); the channel is drawn once for the union (``train.train_draws =
  "batch"``), which is independent per link of every time step's graph, and the noise's rms is
  per sample (``channel.apply`` with ``node_group``). Dead nodes (``train.dead_node_probability``)
  are drawn per robot of every sample of the union (a mask of B*N).
* Model: one AirGF layer, F = 32, K = 5, tanh, and a per-node linear readout to the 2
  accelerations (``[model]`` of the presets), initialized from ``torch.Generator().manual_seed(
  seed)``. Loss: mean squared error between the output and the expert's acceleration, both
  divided by ``a_max`` (over the live robots with dead nodes). Validation: that loss on the
  validation states over the training channel (fixed draws), the lowest kept; its metric is the
  rms acceleration error ``a_max sqrt(loss)`` in m/s^2.
* Features are scaled per pair (sum v_ij, sum r/|r|^4, sum r/|r|^2) by 1 / rms over the
  training states. Every AirGSO is linear and its noise std is proportional to rms(x) per
  feature, so this scale is folded exactly into the layer-0 taps at export: the saved model
  takes raw features and outputs m/s^2 (``output_scale = a_max``).
* Optional DAgger (Ross et al. 2011): ``data.dagger_rounds`` phases, each rolling out the
  current learner over the training channel from ``data.dagger_trajectories`` fresh training
  initial states, labelling the visited states with the expert and training
  ``data.dagger_epochs`` more epochs on the aggregate (continuing from the best
  behaviour-cloning model and keeping the last: the validation set holds expert states only).
* Test: the exported model is rolled out from the first ``data.eval_trajectories`` test
  initial states under the mode's test channel, drawn per time step; the expert is rolled out
  from the same states.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..checkpoint import load_checkpoint
from ..config import RunConfig, channels_for_mode
from ..dead_nodes import surviving_mse
from ..filters import AirGNN, ChannelDraw, model_from_weights, precondition_gain
from ..flocking_control import model_controller
from ..graph import Graph
from ..local import ModelWeights
from ..runs import json_safe
from ..tasks import flocking as fl
from .retest import retest_channel
from .task import LoopRecord, Phase, Task, Validation

FEATURE_NAMES = ("sum_vx", "sum_vy", "sum_r4x", "sum_r4y", "sum_r2x", "sum_r2y")


# --------------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------------
@dataclass
class StateSet:
    """S states with their graphs as one flat edge list.

    Shapes: ``x`` (S, N, 6) raw features; ``y`` (S, N, 2) expert acceleration (m/s^2);
    ``pos`` (S, N, 2) m; edges of state s are ``senders/receivers/weights[ptr[s]:ptr[s+1]]``
    (node indices 0..N-1, canonical (receiver, sender) order).
    """

    x: np.ndarray
    y: np.ndarray
    pos: np.ndarray
    senders: np.ndarray
    receivers: np.ndarray
    weights: np.ndarray
    ptr: np.ndarray

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def union_graph(self, idx: np.ndarray) -> Graph:
        """Disjoint union of the graphs of states ``idx`` (B,): B*N nodes, one group per state."""
        n = self.x.shape[1]
        sl = [slice(self.ptr[i], self.ptr[i + 1]) for i in idx]
        s = np.concatenate([self.senders[q] + b * n for b, q in enumerate(sl)])
        r = np.concatenate([self.receivers[q] + b * n for b, q in enumerate(sl)])
        w = np.concatenate([self.weights[q] for q in sl])
        return Graph.from_edges(len(idx) * n, s, r, w, self.pos[idx].reshape(-1, 2), np.repeat(np.arange(len(idx)), n))

    @staticmethod
    def concat(a: StateSet, b: StateSet) -> StateSet:
        return StateSet(
            np.concatenate([a.x, b.x]),
            np.concatenate([a.y, b.y]),
            np.concatenate([a.pos, b.pos]),
            np.concatenate([a.senders, b.senders]),
            np.concatenate([a.receivers, b.receivers]),
            np.concatenate([a.weights, b.weights]),
            np.concatenate([a.ptr[:-1], b.ptr + a.ptr[-1]]),
        )


def states_from(pos: np.ndarray, vel: np.ndarray, cfg: fl.FlockingConfig, chunk: int = 1000) -> StateSet:
    """Features, expert labels and graphs of the states ``pos``, ``vel`` (S, N, 2)."""
    n = pos.shape[1]
    x = fl.local_features(pos, vel, cfg.comm_radius_m).astype(np.float32)
    y = fl.expert_accel(pos, vel, cfg).astype(np.float32)
    ss, rr, ww, counts = [], [], [], []
    for c0 in range(0, pos.shape[0], chunk):
        p = pos[c0 : c0 + chunk]
        d = p[:, :, None, :] - p[:, None, :, :]
        adj = ((d * d).sum(-1) < cfg.comm_radius_m**2) & ~np.eye(n, dtype=bool)  # (C, N, N) [receiver, sender]
        scale = fl.edge_weights(adj.astype(np.float64), cfg.graph_norm)  # (C,)
        st, r, s = np.nonzero(adj)  # sorted by (state, receiver, sender): canonical per state
        ss.append(s), rr.append(r), ww.append(scale[st])
        counts.append(np.bincount(st, minlength=p.shape[0]))
    ptr = np.concatenate([[0], np.cumsum(np.concatenate(counts))])
    return StateSet(x, y, pos.astype(np.float64), np.concatenate(ss), np.concatenate(rr), np.concatenate(ww), ptr)


def expert_states(cfg: fl.FlockingConfig, seed: int, split: str) -> StateSet:
    """The states t = 0..T-1 of the expert trajectories of a split: S = M * T samples."""
    pos0, vel0 = fl.split_initial_states(cfg, seed, split)
    traj = fl.rollout(fl.expert_controller(cfg), pos0, vel0, cfg)
    n = cfg.n_robots
    return states_from(traj.pos[:, :-1].reshape(-1, n, 2), traj.vel[:, :-1].reshape(-1, n, 2), cfg)


def feature_scale(x: np.ndarray) -> np.ndarray:
    """(6,) per-pair scale ``1 / rms`` of each (x, y) feature pair over the states ``x`` (S, N, 6)."""
    rms = np.sqrt((x.astype(np.float64) ** 2).reshape(-1, 3, 2).mean(axis=(0, 2)))  # (3,)
    return np.repeat(1.0 / np.where(rms > 0, rms, 1.0), 2)


# --------------------------------------------------------------------------------------------
# Model helpers
# --------------------------------------------------------------------------------------------
def init_model(model: AirGNN, generator: torch.Generator) -> None:
    """Re-draw every parameter from ``generator`` (same bounds as the constructor; no global RNG)."""
    with torch.no_grad():
        for layer in model.layers:
            k1, f_in, _ = layer.taps.shape
            bound = 1.0 / math.sqrt(f_in * k1)
            layer.taps.uniform_(-bound, bound, generator=generator)
            layer.bias.zero_()
        if model.readout_weight is not None:
            bound = 1.0 / math.sqrt(model.readout_weight.shape[0])
            model.readout_weight.uniform_(-bound, bound, generator=generator)
            model.readout_bias.zero_()


def export_controller(model: AirGNN, scale: np.ndarray, accel_max: float, meta: dict) -> Any:
    """Weights of the deployable model: raw features in, m/s^2 out (scale folded into layer 0)."""
    weights = model.export_weights(meta=meta)
    weights.layers[0].taps = weights.layers[0].taps * scale[None, :, None]  # (K+1, 6, F) * (1, 6, 1)
    weights.output_scale = float(accel_max)
    weights.validate()
    return weights


def batch_loss(
    model: AirGNN,
    data: StateSet,
    idx: np.ndarray,
    scale_t: torch.Tensor,
    accel_max: float,
    draw: ChannelDraw | None,
    alive: torch.Tensor | None = None,
) -> torch.Tensor:
    """MSE of one minibatch of states ``idx`` over the union of their graphs (live robots only
    with ``alive`` (B*N,), silenced in every round)."""
    graph = data.union_graph(idx)
    n = data.x.shape[1]
    dev = scale_t.device  # the model's device
    x = torch.as_tensor(data.x[idx].reshape(1, len(idx) * n, 6), dtype=model.dtype, device=dev) * scale_t  # (1, B*N, 6)
    y = (
        torch.as_tensor(data.y[idx].reshape(1, len(idx) * n, 2), dtype=model.dtype, device=dev) / accel_max
    )  # (1, B*N, 2)
    out = model(x, graph, draw=draw, tx_mask=alive)  # (1, B*N, 2)
    return surviving_mse(out, y, alive)


def mean_loss(
    model: AirGNN, data: StateSet, scale_t: torch.Tensor, accel_max: float, draw: ChannelDraw | None, batch: int
) -> float:
    total, count = 0.0, 0
    with torch.no_grad():
        for b0 in range(0, len(data), batch):
            idx = np.arange(b0, min(b0 + batch, len(data)))
            total += float(batch_loss(model, data, idx, scale_t, accel_max, draw)) * len(idx)
            count += len(idx)
    return total / count


def rollout_metrics(
    weights: Any, run_cfg: RunConfig, channel: Any, n_traj: int, draw_seed: int, model_cfg: Any = None
) -> tuple[dict, dict]:
    """Roll the exported model and the expert out from the first ``n_traj`` test states.

    Returns (model metrics, expert metrics), each with the mean ``velocity_variance_curve`` (T+1,).
    """
    dcfg = run_cfg.data
    model = model_from_weights(model_cfg or run_cfg.model, weights)
    pos0, vel0 = fl.split_initial_states(dcfg, run_cfg.seed, "test")
    pos0, vel0 = pos0[:n_traj], vel0[:n_traj]
    gen = torch.Generator().manual_seed(int(draw_seed))
    traj = fl.rollout(model_controller(model, dcfg, channel, gen), pos0, vel0, dcfg)
    expert = fl.rollout(fl.expert_controller(dcfg), pos0, vel0, dcfg)
    out = []
    for t in (traj, expert):
        m = t.metrics()
        m["velocity_variance_curve"] = [float(v) for v in t.velocity_variance_curve().mean(0)]
        out.append(m)
    return out[0], out[1]


# --------------------------------------------------------------------------------------------
# The task
# --------------------------------------------------------------------------------------------
class FlockingTask(Task):
    """Module docstring. The checkpoint's graph is the communication graph of test trajectory 0
    at t = 0 (the flocking graph is time-varying: the mesh rebuilds it every step)."""

    name = "flocking"
    metric_name = "val_accel_rmse_mps2"
    validates_last_epoch = False  # validation every train.val_every epochs only

    def __init__(self, cfg: RunConfig, device: torch.device) -> None:
        dcfg, mcfg = cfg.data, cfg.model
        if mcfg.in_features != 6 or mcfg.readout != 2:
            raise ValueError(
                f"flocking needs model.in_features=6 and model.readout=2, got {mcfg.in_features}, {mcfg.readout}"
            )
        self.cfg, self.device = cfg, device
        self.train_channel, self.test_channel = channels_for_mode(cfg)
        self.seed = int(cfg.seed)
        self.train = expert_states(dcfg, self.seed, "train")
        self.val = expert_states(dcfg, self.seed, "val")
        self.scale = feature_scale(self.train.x) if dcfg.normalize_features else np.ones(6)
        self.accel_max = float(dcfg.accel_max)
        pos0, _ = fl.split_initial_states(dcfg, self.seed, "test", 1)
        self.graph = fl.comm_graph(pos0[0], dcfg)

    def build_model(self) -> tuple[AirGNN, torch.Generator]:
        # initialized on the CPU (the same numbers on every device), trained on train.device. The
        # rollouts (DAgger, test) run the exported model on the CPU: each time step is one forward
        # pass over 50 robots between numpy dynamics steps, where a GPU only adds transfers.
        self.gen = torch.Generator().manual_seed(self.seed)
        model = AirGNN(self.cfg.model, tap_gain=precondition_gain(self.train_channel, self.cfg.train.precondition))
        init_model(model, self.gen)
        model = model.to(self.device)
        self.scale_t = torch.as_tensor(self.scale, dtype=model.dtype, device=self.device)
        # on the CPU one generator serves the training draws and the DAgger rollouts (as always);
        # on a GPU the training draws need a generator there, seeded alike
        cpu = self.device.type == "cpu"
        return model, self.gen if cpu else torch.Generator(device=self.device).manual_seed(self.seed)

    def phases(self) -> list[Phase]:
        dcfg = self.cfg.data
        out = [Phase(self.cfg.train.epochs, len(self.train))]
        added = dcfg.dagger_trajectories * dcfg.n_steps  # states per DAgger round
        for rnd in range(dcfg.dagger_rounds):
            n = len(self.train) + (rnd + 1) * added
            out.append(Phase(dcfg.dagger_epochs, n, select=False, before=partial(self._aggregate, rnd)))
        return out

    def _aggregate(self, rnd: int, model: AirGNN) -> None:
        """DAgger round ``rnd``: the learner's states from fresh initial states, labelled by the expert."""
        dcfg = self.cfg.data
        learner = model_from_weights(self.cfg.model, self.export(model))
        rng = np.random.default_rng([self.seed, 1, fl.SPLIT_IDS["dagger"], rnd])
        p0, v0 = fl.initial_states(rng, dcfg, dcfg.dagger_trajectories)
        traj = fl.rollout(model_controller(learner, dcfg, self.train_channel, self.gen), p0, v0, dcfg)
        n = dcfg.n_robots
        new = states_from(traj.pos[:, :-1].reshape(-1, n, 2), traj.vel[:, :-1].reshape(-1, n, 2), dcfg)
        self.train = StateSet.concat(self.train, new)

    def n_train(self) -> int:
        return len(self.train)

    def batch_nodes(self, idx: np.ndarray) -> int:
        return len(idx) * self.cfg.data.n_robots

    def batch_loss(self, model: AirGNN, idx: np.ndarray, draw: ChannelDraw, alive: Any) -> torch.Tensor:
        return batch_loss(model, self.train, idx, self.scale_t, self.accel_max, draw, alive)

    def validate(self, model: AirGNN) -> Validation:
        model.eval()
        draw = None  # the same draws at every validation
        if not self.train_channel.is_ideal:
            gen = torch.Generator(device=self.device).manual_seed(self.seed + 7919)
            draw = ChannelDraw(self.train_channel, gen, True)
        batch = self.cfg.train.eval_batch_size // self.cfg.data.n_robots + 1
        loss = mean_loss(model, self.val, self.scale_t, self.accel_max, draw, batch)
        return Validation(loss, self.accel_max * math.sqrt(loss), -loss)

    def export(self, model: AirGNN) -> ModelWeights:
        return export_controller(model, self.scale, self.accel_max, self.meta())

    def finish(self, model: AirGNN, weights: ModelWeights, record: LoopRecord) -> tuple[dict, dict]:
        cfg, dcfg = self.cfg, self.cfg.data
        learned, expert = rollout_metrics(weights, cfg, self.test_channel, dcfg.eval_trajectories, self.seed * 1000 + 3)
        extra = {
            "task": "flocking",
            "graph": "communication graph of test trajectory 0 at t = 0 (S = A / lambda_max); the flocking graph is "
            "time-varying: rebuild it every step with airgnn_mesh.tasks.flocking.comm_graph(pos, cfg.data)",
            "inputs": list(FEATURE_NAMES),
            "outputs": ["accel_x_mps2", "accel_y_mps2"],
            "feature_scale": [float(s) for s in self.scale],
            "feature_scale_folded_into_layer0": True,
        }
        history = []
        for row in record.epochs:
            entry = {"epoch": row.epoch, "train_loss": row.train_loss, "n_samples": row.n_samples}
            if row.validation is not None:
                entry["val_loss"] = row.validation.loss
            history.append(entry)
        metrics = {
            "task": "flocking",
            "mode": cfg.mode,
            "seed": self.seed,
            "config": cfg.to_dict(),
            "train_channel": self.train_channel.describe(),
            "test_channel": self.test_channel.describe(),
            "train_seconds": record.t_loop_end - record.t_start,
            "epochs": len(record.epochs),
            "best_epoch": record.best_epoch,
            "n_train_samples": len(self.train),
            "best_val_loss": math.inf if record.best is None else record.best.loss,
            "history": history,
            **{k: learned[k] for k in ROLLOUT_KEYS},
            "velocity_variance_expert": expert["velocity_variance"],
            "velocity_variance_final_expert": expert["velocity_variance_final"],
            "min_distance_expert": expert["min_distance"],
            "velocity_variance_curve": learned["velocity_variance_curve"],
            "velocity_variance_curve_expert": expert["velocity_variance_curve"],
            "eval_trajectories": dcfg.eval_trajectories,
            "metric": "velocity variance = mean over t = 0..T and test trajectories of (1/N) sum_i |v_i - vbar|^2 "
            "(m^2/s^2)",
        }
        return metrics, extra

    @classmethod
    def evaluate(cls, run_dir: Path, overrides: dict[str, Any], test_channel: str, seed: int | None) -> dict:
        return evaluate_flocking(run_dir, overrides, test_channel, seed)


ROLLOUT_KEYS = (
    "velocity_variance",
    "velocity_variance_std",
    "velocity_variance_final",
    "min_distance",
    "min_distance_mean",
)


def evaluate_flocking(
    run_dir: Path | str, overrides: dict | None = None, test_channel: str = "mode", seed: int | None = None
) -> dict:
    """Re-test a trained flocking run under another config, e.g. ``{"channel": {"beta": 1.5}}``
    or ``{"mode": "gnn-air"}`` (an ideal-trained model over the channel).

    Args:
        overrides: ``{section: {key: value}}`` (values may be strings, as from ``--set``), or
            ``{"mode": ...}``; applied to the saved config.
        test_channel: "mode" (the (overridden) mode's test channel) or force "ideal", "nocsi", "csi".
        seed: seed of the per-step channel draws (default: the run's, as in its metrics.json).
    The test states are the run's. Returns the metrics (velocity variance, min distance,
    curves) and the channel used.
    """
    ck = load_checkpoint(run_dir)
    cfg = RunConfig.from_dict(ck.config).with_overrides(overrides or {})
    test_ch = retest_channel(cfg, test_channel)
    draw_seed = (cfg.seed if seed is None else int(seed)) * 1000 + 3
    learned, expert = rollout_metrics(ck.weights, cfg, test_ch, cfg.data.eval_trajectories, draw_seed)
    out = {
        "task": "flocking",
        "mode": cfg.mode,
        "seed": cfg.seed,
        "run_dir": str(run_dir),
        "overrides": overrides or {},
        "test_channel": test_ch.describe(),
        "config": cfg.to_dict(),
    }
    out.update(learned)
    out.update({f"{k}_expert" if not k.endswith("_curve") else k + "_expert": v for k, v in expert.items()})
    return json_safe(out)
