"""Run the units of a sweep: skip done ones, order by dependencies, ``--jobs`` processes, ETA.

Units whose ``result.json`` exists are skipped. The rest run in waves (a unit runs once all
its ``deps`` are done): inline for ``jobs = 1``, else on a pool of :mod:`.executors` (local
spawned processes or Ray tasks, one torch thread each). A failing unit is reported and
the sweep goes on with every unit that does not depend on it; the failures are returned, and
a rerun computes exactly the units that are not done (resume). A lost Ray cluster stops the sweep
with :class:`.executors.ClusterLost` (its done units stay cached).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from .executors import EXECUTORS, ClusterLost, error_line, open_pool
from .units import Unit, is_done, read_result, run_unit


@dataclass
class SweepResult:
    """What a sweep did. ``failed``: key -> one-line error; ``blocked``: keys whose deps failed."""

    total: int
    cached: int
    computed: int = 0
    seconds: float = 0.0
    unit_seconds: dict = field(default_factory=dict)  # key -> seconds of the units computed now
    failed: dict = field(default_factory=dict)
    blocked: list = field(default_factory=list)


class Progress:
    """One line per finished unit: done / left, elapsed, ETA.

    ETA: the mean seconds per unit of each timing class (kind and task) times the units of that
    class left, over ``jobs``. A class not measured in this run uses the cached units of that
    class (earlier runs), else counts as the slowest class seen.
    """

    def __init__(
        self,
        units: dict[str, Unit],
        todo: list[str],
        cached: int,
        stream: TextIO | None,
        jobs: int,
        prior: dict[str, list[float]] | None = None,
    ):
        self.units, self.stream, self.jobs = units, stream, jobs
        self.left = {k: kind_of(units[k]) for k in todo}
        self.total, self.done, self.t0 = len(units), cached, time.perf_counter()
        self.prior = prior or {}  # seconds of cached units of each kind (earlier runs): used until measured now
        self.per_kind: dict[str, list[float]] = {}

    def eta_seconds(self) -> float | None:
        known = {k: sum(v) / len(v) for k, v in {**self.prior, **self.per_kind}.items() if v}
        if not known:
            return None
        fallback = max(known.values())
        return sum(known.get(kind, fallback) for kind in self.left.values()) / self.jobs

    def finish(self, key: str, seconds: float | None, error: str | None = None) -> None:
        kind = self.left.pop(key, kind_of(self.units[key]))
        self.done += 1
        if seconds is not None:
            self.per_kind.setdefault(kind, []).append(seconds)
        if self.stream is None:
            return
        eta = self.eta_seconds()
        status = f"FAILED: {error}" if error else f"{seconds:.1f} s"
        self.stream.write(
            f"[reproduce] {self.done}/{self.total} units done, {len(self.left)} left, "
            f"elapsed {_fmt(time.perf_counter() - self.t0)}, ETA {_fmt(eta) if eta is not None else '?'}"
            f" | {self.units[key].label or key} ({status})\n"
        )
        self.stream.flush()


def kind_of(unit: Unit) -> str:
    """The timing class of a unit: its kind and task (a flocking training is not a source-localization one)."""
    task = unit.spec.get("task")
    return f"{unit.kind}:{task}" if task else unit.kind


def prior_seconds(units: dict[str, Unit], root: Path, per_kind: int = 50) -> dict[str, list[float]]:
    """Measured seconds of up to ``per_kind`` cached units of each timing class."""
    out: dict[str, list[float]] = {}
    for k, u in units.items():
        c = out.setdefault(kind_of(u), [])
        if len(c) < per_kind and is_done(root, k):
            try:
                seconds = read_result(root, k).get("seconds")
            except (OSError, ValueError):
                continue
            if isinstance(seconds, (int, float)) and seconds > 0:
                c.append(float(seconds))
    return {k: v for k, v in out.items() if v}


def _fmt(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m}m{s:02d}s" if m else f"{s}s"


def _land(done: set, running: dict, pool: Any, record: Callable) -> None:
    """Record the unit of every finished future; then raise ClusterLost if one of them said that the
    cluster is gone (not the unit's failure), before any further Ray call (Ray would end this process)."""
    lost = None
    for fut in done:
        k = running.pop(fut)
        try:
            record(k, pool.land(k, fut.result()), None)
        except Exception as exc:  # noqa: BLE001 - a failed unit must not stop the sweep
            if pool.lost(exc):
                lost = lost or exc
            else:
                record(k, None, error_line(exc))
    if lost is not None:
        raise ClusterLost(error_line(lost))


def run_sweep(
    units: dict[str, Unit],
    root: Path,
    jobs: int = 1,
    stream: TextIO | None = sys.stderr,
    submit: Callable = run_unit,
    executor: str = "local",
    ray_address: str | None = None,
    device: str = "cpu",
    supervised: bool = True,
) -> SweepResult:
    """Compute every unit of ``units`` (key -> Unit) that is not done under ``root``.

    ``executor``: ``local`` (inline for ``jobs = 1``, else a pool of ``jobs`` processes) or
    ``ray`` (Ray tasks, at most ``jobs`` in flight; see :mod:`.executors`), whose driver runs in a
    child process unless ``supervised`` is False (:mod:`.ray_driver`: a lost cluster is then
    :class:`.executors.ClusterLost`, not the end of this process; its progress lines go to the
    child's stderr). ``submit`` computes one unit (``run_unit``; tests pass their own).
    """
    if jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    if executor not in EXECUTORS:
        raise ValueError(f"--executor must be one of {EXECUTORS}, got {executor!r}")
    if executor == "ray" and supervised:
        from .ray_driver import supervised_ray_sweep

        return supervised_ray_sweep(run_sweep, units, Path(root), jobs, stream is not None, submit, ray_address, device)
    root = Path(root)
    t0 = time.perf_counter()
    todo = sorted((k for k in units if not is_done(root, k)), key=lambda k: units[k].kind == "eval")  # deps first
    res = SweepResult(total=len(units), cached=len(units) - len(todo))
    prog = Progress(units, todo, res.cached, stream, jobs, prior_seconds(units, root) if stream is not None else None)
    if stream is not None:
        stream.write(f"[reproduce] {len(units)} units: {res.cached} cached, {len(todo)} to run, jobs={jobs}\n")
    pending = list(todo)
    failed_or_blocked: set[str] = set()

    def ready(k: str) -> bool:
        return all(d not in pending and d not in running.values() for d in units[k].deps)

    def blocked(k: str) -> bool:
        return any(d in failed_or_blocked for d in units[k].deps)

    def record(key: str, outcome: dict | None, error: str | None) -> None:
        if error is None:
            res.computed += 0 if outcome["cached"] else 1
            res.unit_seconds[key] = outcome["seconds"]
            prog.finish(key, outcome["seconds"])
        else:
            res.failed[key] = error
            failed_or_blocked.add(key)
            prog.finish(key, None, error)

    running: dict[Future, str] = {}
    if jobs == 1 and executor == "local":
        while pending:
            k = pending.pop(0)
            if blocked(k):
                res.blocked.append(k)
                failed_or_blocked.add(k)
                continue
            u = units[k]
            try:
                record(k, submit(str(root), u.kind, u.spec), None)
            except Exception as exc:  # noqa: BLE001 - a failed unit must not stop the sweep
                record(k, None, error_line(exc))
    else:
        with open_pool(executor, root, jobs, address=ray_address, device=device, compute=submit) as pool:
            while pending or running:
                for k in list(pending):
                    if blocked(k):
                        pending.remove(k)
                        res.blocked.append(k)
                        failed_or_blocked.add(k)
                    elif len(running) < jobs and ready(k):
                        pending.remove(k)
                        running[pool.submit(units[k])] = k
                if not running:
                    if pending:  # deps outside this sweep and not done: cannot run
                        res.blocked.extend(pending)
                        pending.clear()
                    continue
                done, _ = wait(list(running), return_when=FIRST_COMPLETED)
                _land(done, running, pool, record)
    res.seconds = time.perf_counter() - t0
    if stream is not None:
        stream.write(
            f"[reproduce] sweep finished in {_fmt(res.seconds)}: {res.computed} computed, {res.cached} cached, "
            f"{len(res.failed)} failed, {len(res.blocked)} blocked\n"
        )
    return res
