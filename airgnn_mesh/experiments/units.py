"""Units of a sweep: content-hashed, cached, atomic, resumable.

A :class:`Unit` is one piece of work of a reproduction sweep:

* ``train``: one training run (``airgnn_mesh.train.train_run``) of a (task, mode, seed, config);
* ``eval``: one re-evaluation of a trained run under another channel (``evaluate_run``);
* ``theory``: one seed of the Theorem 1 check (filter output deviation over a sweep);
* ``synthetic``: a constant (or a failure), used by the tests of the runner.

Its key is the SHA-256 of ``(kind, spec)`` only (not of the figure that asked for it), so a
training shared by several figures runs once. Its cache directory is ``ROOT/units/<key>/``:
``unit.json`` (what it is), ``run/`` (a training's model.npz + metrics.json) and
``result.json``, written last through a temporary file and ``os.replace``: a unit is done
exactly when ``result.json`` exists, so an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import RunConfig
from .theory import bound_sweep, deviation_sweep

UNIT_KINDS = ("train", "eval", "theory", "synthetic")
RESULT_NAME = "result.json"
WORKER_ENV = "AIRGNN_REPRODUCE_WORKER"  # set in worker processes: one torch thread each


@dataclass(frozen=True)
class Unit:
    """One cached piece of work.

    Attributes:
        kind: one of :data:`UNIT_KINDS`.
        spec: JSON-able description of the work; with ``kind`` it defines the key.
        deps: keys of units that must be done first (an eval's training).
        label: human label for progress lines (not hashed).
    """

    kind: str
    spec: dict
    deps: tuple[str, ...] = ()
    label: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if self.kind not in UNIT_KINDS:
            raise ValueError(f"unit kind must be one of {UNIT_KINDS}, got {self.kind!r}")

    @property
    def key(self) -> str:
        return unit_key(self.kind, self.spec)


# Config fields added after unit caches were first written: a training's key hashes them only when
# they differ from these defaults, so a unit computed before the field existed (and hence with the
# default behaviour) keeps its key and its cache stays valid.
KEY_NEUTRAL_DEFAULTS = {"model": {"bias": True}, "channel": {"noise_reference": "signal"}}


def unit_key(kind: str, spec: dict) -> str:
    """First 16 hex digits of SHA-256 over the canonical JSON of (kind, spec) (a training's config
    without the fields of :data:`KEY_NEUTRAL_DEFAULTS` that hold their default)."""
    config = spec.get("config") if kind == "train" else None
    if isinstance(config, dict):
        config = {
            section: (
                {k: v for k, v in values.items() if KEY_NEUTRAL_DEFAULTS[section].get(k, object()) != v}
                if section in KEY_NEUTRAL_DEFAULTS and isinstance(values, dict)
                else values
            )
            for section, values in config.items()
        }
        spec = {**spec, "config": config}
    text = json.dumps({"kind": kind, "spec": spec}, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def unit_dir(root: Path, key: str) -> Path:
    return Path(root) / "units" / key


def is_done(root: Path, key: str) -> bool:
    return (unit_dir(root, key) / RESULT_NAME).is_file()


def read_result(root: Path, key: str) -> dict:
    return json.loads((unit_dir(root, key) / RESULT_NAME).read_text())


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON through ``path.tmp.<pid>`` and ``os.replace`` (readers never see half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp.{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True, default=_json_default))
    os.replace(tmp, path)


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# --------------------------------------------------------------------------------------------
# computing one unit (runs in a worker process; everything it needs is in the spec)
# --------------------------------------------------------------------------------------------
def run_unit(root: str, kind: str, spec: dict) -> dict:
    """Compute a unit unless done; return ``{"key", "cached", "seconds"}``. Raises on failure.

    Top-level and picklable: the runner submits it to spawned worker processes.
    """
    root_p = Path(root)
    key = unit_key(kind, spec)
    if is_done(root_p, key):
        return {"key": key, "cached": True, "seconds": 0.0}
    d = unit_dir(root_p, key)
    d.mkdir(parents=True, exist_ok=True)
    write_json_atomic(d / "unit.json", {"kind": kind, "spec": spec, "key": key})
    if os.environ.get(WORKER_ENV) and kind in ("train", "eval"):
        import torch

        torch.set_num_threads(1)
    t0 = time.perf_counter()
    result = COMPUTE[kind](root_p, d, spec)
    seconds = time.perf_counter() - t0
    result["seconds"] = seconds
    write_json_atomic(d / RESULT_NAME, result)
    return {"key": key, "cached": False, "seconds": seconds}


def _compute_train(root: Path, d: Path, spec: dict) -> dict:
    from ..train import train_run

    cfg = RunConfig.from_dict(spec["config"])
    m = train_run(cfg, d / "run", progress=False)
    out = {"task": spec["task"], "mode": spec["mode"], "seed": spec["seed"], "train_seconds": m.get("train_seconds")}
    if spec["task"] == "flocking":
        out["value"] = float(m["velocity_variance"])
        out["velocity_variance_expert"] = m.get("velocity_variance_expert")
        return out
    out["value"] = float(m["test_accuracy"])
    out["prediction_entropy"] = float(m["test_prediction_entropy"])
    out["convergence"] = m["convergence"]
    out["converged"] = float(m["convergence"]["converged"])
    h = m["history"]
    out["series"] = {  # convergence (Fig. 1): train cost averaged per epoch, validation cost and accuracy
        "train_cost": epoch_means(h["iteration"], h["train_loss"], len(h["val_iteration"])),
        "val_cost": {"x": list(h["val_iteration"]), "y": list(h["val_loss"])},
        "val_accuracy": {"x": list(h["val_iteration"]), "y": list(h["val_accuracy"])},
    }
    return out


def epoch_means(iteration: list, loss: list, n_chunks: int) -> dict:
    """Mean of ``loss`` over ``n_chunks`` equal chunks; x = the last iteration of each chunk."""
    n_chunks = max(1, min(int(n_chunks), len(loss)))
    xs, ys = [], []
    for part_i, part_l in zip(
        np.array_split(np.asarray(iteration), n_chunks), np.array_split(np.asarray(loss, dtype=float), n_chunks)
    ):
        xs.append(int(part_i[-1]))
        ys.append(float(part_l.mean()))
    return {"x": xs, "y": ys}


def _compute_eval(root: Path, d: Path, spec: dict) -> dict:
    run_dir = unit_dir(root, spec["train"]) / "run"
    overrides = {"channel": dict(spec.get("channel") or {})}
    if spec["task"] == "flocking":
        from ..training.flocking import evaluate_flocking

        r = evaluate_flocking(run_dir, overrides, test_channel=spec["test_channel"])
        return {"value": float(r["velocity_variance"])}
    from ..train import evaluate_run

    r = evaluate_run(run_dir, overrides, test_channel=spec["test_channel"])
    return {
        "value": float(r["test_accuracy"]),
        "test_channel": r["test_channel"]["label"],
        "prediction_entropy": float(r["test_prediction_entropy"]),
    }


def _compute_theory(root: Path, d: Path, spec: dict) -> dict:

    xs, ys = deviation_sweep(
        spec["sweep"],
        spec["values"],
        seed=spec["seed"],
        n_nodes=spec["n_nodes"],
        n_shifts=spec["n_shifts"],
        n_draws=spec["n_draws"],
    )
    b = bound_sweep(
        spec["sweep"], spec["values"], seed=spec["seed"], n_nodes=spec["n_nodes"], n_shifts=spec["n_shifts"]
    )
    constants = {k: v for k, v in b.items() if k != "bound"}
    return {"series": {"deviation": {"x": xs, "y": ys}, "bound": {"x": xs, "y": b["bound"]}}, "constants": constants}


def _compute_synthetic(root: Path, d: Path, spec: dict) -> dict:
    """Tests only: the constant ``spec["value"]`` after ``spec["sleep_s"]`` seconds; raises while
    ``spec["fail_if_exists"]`` exists;
    the first run with ``spec["sigkill_once"]`` (a flag path) creates the flag and SIGKILLs its own
    process (a worker that dies mid-unit); the first run with ``spec["kill_raylet_once"]`` (a flag
    path) in a Ray worker creates the flag and SIGKILLs the worker's raylet (``RAY_RAYLET_PID``: the
    local Ray node dies mid-unit), then works ``sleep_s``."""
    flag = spec.get("fail_if_exists")
    if flag and Path(flag).exists():
        raise RuntimeError(f"synthetic failure ({flag} exists)")
    raylet_flag = spec.get("kill_raylet_once")
    if raylet_flag and not Path(raylet_flag).exists() and os.environ.get("RAY_RAYLET_PID"):
        Path(raylet_flag).write_text(os.environ["RAY_RAYLET_PID"])
        os.kill(int(os.environ["RAY_RAYLET_PID"]), signal.SIGKILL)
    if spec.get("sleep_s"):  # a unit that takes time (tests of interruption)
        time.sleep(float(spec["sleep_s"]))
    kill_flag = spec.get("sigkill_once")
    if kill_flag and not Path(kill_flag).exists():
        Path(kill_flag).write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return {"value": float(spec["value"])}


COMPUTE = {"train": _compute_train, "eval": _compute_eval, "theory": _compute_theory, "synthetic": _compute_synthetic}
