"""Where the units of a sweep run: a local process pool (default) or a Ray cluster.

Both pools have one interface for :func:`airgnn_mesh.experiments.runner.run_sweep`:
``submit(unit) -> concurrent.futures.Future`` of the unit's outcome ``{"key", "cached",
"seconds"}`` and ``land(key, outcome)``, called by the driver when a future is done.

* :class:`LocalPool`: ``--jobs`` spawned processes on this machine; each worker writes its unit
  into the shared cache directory itself (``land`` does nothing).
* :class:`RayPool`: every unit is a Ray task (one CPU, one torch thread; one GPU with
  ``--device cuda``) on the cluster that ``ray.init(address=...)`` finds, or on a local
  instance of ``jobs`` CPUs. Workers need no shared filesystem: a task gets the files of the
  units it depends on (a training's checkpoint for an evaluation) as bytes, computes in a
  temporary directory, and returns its unit's files; ``land`` writes them into the cache,
  ``result.json`` last, so the cache is exactly what the local pool writes. A worker that dies
  mid-unit (killed, node lost) is retried by Ray (:data:`RAY_MAX_RETRIES`); units are
  deterministic, so the result is the same. An exception raised by a unit is not retried.
  When the driver's own Ray node dies (its raylet or agent killed), no unit can run any more, and
  Ray ends the driver process on its next Ray call: the pool recognizes that error
  (:meth:`RayPool.lost`) and the sweep stops with :class:`ClusterLost` without another Ray call
  (``ray.shutdown`` is safe); done units stay cached, so the same command resumes.
"""

from __future__ import annotations

import logging
import os
import signal
import tempfile
import threading
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from .units import RESULT_NAME, WORKER_ENV, Unit, run_unit, unit_dir

EXECUTORS = ("local", "ray")
RAY_EXTRA = "pip install 'airgnn-mesh[cluster]'"
RAY_MAX_RETRIES = 3  # re-executions of a unit whose worker died (not of a unit that raised)
RAY_LOST_ERRORS = ("LocalRayletDiedError", "RaySystemError")  # the driver's cluster is gone


class ClusterLost(RuntimeError):
    """The Ray cluster of a sweep is gone (the driver's node died): no unit can run. The message is
    the error that showed it, in one line."""


_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def ray_available() -> bool:
    """True when the optional ``ray`` package (the ``cluster`` extra) is importable."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _init_worker() -> None:
    """Worker start: one thread per process (``run_unit`` applies it to torch when it loads)."""
    os.environ[WORKER_ENV] = "1"
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")


class LocalPool:
    """``jobs`` worker processes (spawn context) sharing the cache directory ``root``."""

    def __init__(self, root: Path, jobs: int, compute: Callable = run_unit):
        self.root, self.jobs, self.compute = Path(root), jobs, compute
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> LocalPool:
        self._pool = ProcessPoolExecutor(
            max_workers=self.jobs, mp_context=get_context("spawn"), initializer=_init_worker
        )
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        assert self._pool is not None
        if exc_type is not None:  # interrupted (Ctrl-C, SIGTERM) or failed: stop the units in flight now
            for proc in list(getattr(self._pool, "_processes", {}).values()):
                proc.terminate()
        self._pool.shutdown(wait=True, cancel_futures=True)

    def submit(self, unit: Unit) -> Future:
        assert self._pool is not None
        return self._pool.submit(self.compute, str(self.root), unit.kind, unit.spec)

    def land(self, key: str, outcome: dict) -> dict:
        return outcome

    def lost(self, exc: BaseException) -> bool:
        """A local pool has no cluster to lose."""
        return False


# --------------------------------------------------------------------------------------------
# Ray: portable units (files travel as bytes)
# --------------------------------------------------------------------------------------------
def pack_unit(root: Path, key: str) -> dict[str, bytes]:
    """Every file of ``ROOT/units/<key>/`` as {path relative to that directory: bytes}."""
    d = unit_dir(root, key)
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def unpack_unit(root: Path, key: str, files: dict[str, bytes]) -> None:
    """Write a packed unit into ``ROOT/units/<key>/``: every file through a temporary name and
    ``os.replace``, ``result.json`` last (a unit is done exactly when it exists)."""
    d = unit_dir(root, key)
    for rel in sorted(files, key=lambda r: r == RESULT_NAME):
        if rel.startswith("/") or ".." in Path(rel).parts:
            raise ValueError(f"unit {key}: file path {rel!r} leaves the unit directory")
        path = d / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.tmp.{os.getpid()}")
        tmp.write_bytes(files[rel])
        os.replace(tmp, path)


def run_unit_portable(kind: str, spec: dict, deps: dict[str, dict[str, bytes]], compute: Callable = run_unit) -> dict:
    """Compute one unit in a fresh temporary cache holding only its dependencies' files.

    Returns ``compute``'s outcome plus ``"files"``: the unit's packed directory. Runs inside a Ray
    worker (one torch thread); needs nothing from the driver's filesystem.
    """
    _init_worker()
    with tempfile.TemporaryDirectory(prefix="airgnn-unit-") as tmp:
        root = Path(tmp)
        for dep_key, files in deps.items():
            unpack_unit(root, dep_key, files)
        outcome = compute(str(root), kind, spec)
        return {**outcome, "files": pack_unit(root, outcome["key"])}


class RayPool:
    """Units as Ray tasks; ``address`` None starts (and later stops) a local instance of ``jobs`` CPUs."""

    def __init__(
        self, root: Path, jobs: int, address: str | None = None, device: str = "cpu", compute: Callable = run_unit
    ):
        if not ray_available():
            raise RuntimeError(f"--executor ray needs the ray package: {RAY_EXTRA}")
        self.root, self.jobs, self.address, self.compute = Path(root), jobs, address, compute
        self.num_gpus = 1 if str(device).startswith("cuda") else 0
        self._owns_ray = False
        self._task: Any = None
        self._deps: dict[tuple, Any] = {}  # deps tuple -> ObjectRef of their packed files

    def __enter__(self) -> RayPool:
        import ray

        if not ray.is_initialized():
            sigterm = signal.getsignal(signal.SIGTERM)  # ray.init installs its own; the caller's stays
            kwargs: dict[str, Any] = {
                "include_dashboard": False,
                "log_to_driver": False,
                "logging_level": logging.WARNING,
            }
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                # this machine only; workers at niceness 0 like the local pool's (Ray's default, 15,
                # starves the units whenever anything else runs on the machine: measured 54 s instead
                # of 4 s for `import torch` next to two busy processes)
                ray.init(
                    num_cpus=self.jobs, _node_ip_address="127.0.0.1", _system_config={"worker_niceness": 0}, **kwargs
                )
            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, sigterm)
            self._owns_ray = True
        self._task = ray.remote(run_unit_portable).options(
            num_cpus=1, num_gpus=self.num_gpus, max_retries=RAY_MAX_RETRIES, retry_exceptions=False
        )
        return self

    def __exit__(self, *exc: Any) -> None:
        import ray

        if self._owns_ray:
            ray.shutdown()

    def submit(self, unit: Unit) -> Future:
        import ray

        if unit.deps not in self._deps:  # read and put once: many evaluations share one checkpoint
            self._deps[unit.deps] = ray.put({d: pack_unit(self.root, d) for d in unit.deps})
        return self._task.remote(unit.kind, unit.spec, self._deps[unit.deps], self.compute).future()

    def land(self, key: str, outcome: dict) -> dict:
        files = outcome.pop("files")
        if outcome["key"] != key:
            raise RuntimeError(f"unit {key}: the worker returned unit {outcome['key']}")
        if not (unit_dir(self.root, key) / RESULT_NAME).is_file():
            unpack_unit(self.root, key, files)
        return outcome

    def lost(self, exc: BaseException) -> bool:
        """True when a unit's error says the driver's Ray node is gone (:data:`RAY_LOST_ERRORS`),
        not that the unit failed: the sweep must stop and make no further Ray call."""
        return any(cls.__name__ in RAY_LOST_ERRORS for cls in type(exc).__mro__)


def error_line(exc: BaseException) -> str:
    """``Type: first line of the message`` of a unit's failure (a Ray task error: of its cause)."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        exc = cause
    text = str(exc)
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"


def open_pool(
    executor: str, root: Path, jobs: int, address: str | None = None, device: str = "cpu", compute: Callable = run_unit
) -> LocalPool | RayPool:
    """The pool named by ``--executor``."""
    if executor == "local":
        return LocalPool(root, jobs, compute)
    if executor == "ray":
        return RayPool(root, jobs, address, device, compute)
    raise ValueError(f"--executor must be one of {EXECUTORS}, got {executor!r}")
