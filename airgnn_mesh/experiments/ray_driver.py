"""A Ray sweep's driver in a child process, so that a lost cluster cannot take the command with it.

When the Ray node of the driving process dies (its raylet or agent killed), Ray ends that process
with exit code 1 on its next internal call (recovering a lost object, submitting a task), from
native code, so no Python handler runs and the command would stop with Ray's log lines only. The
sweep's Ray driver therefore runs in a spawned child (:func:`supervised_ray_sweep`); the parent
makes no Ray call, waits for the child's result over a pipe, and turns a child that died without
one into :class:`.executors.ClusterLost`, which ``reproduce`` reports in one line with how to
resume. An interrupt of the parent (Ctrl-C, SIGTERM) is passed on to the child as SIGTERM, which
stops its Ray instance and workers, then re-raised.
"""

from __future__ import annotations

import pickle
import signal
import sys
from collections.abc import Callable
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from .executors import ClusterLost, error_line

STOP_TIMEOUT_S = 60.0  # for the child to stop its Ray instance after SIGTERM, then SIGKILL
POLL_S = 1.0  # how often the parent looks whether the child is still alive while it waits


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _driver(conn: Any, sweep: Callable, units: dict, root: str, jobs: int, progress: bool, submit: Callable, *ray):
    """The child: ``sweep`` (``runner.run_sweep``) on Ray, its outcome sent as ("done", SweepResult) or
    ("error", exception); ``ray``: (address, device)."""
    signal.signal(signal.SIGTERM, _interrupt)
    conn.send(("started", None))
    try:
        stream = sys.stderr if progress else None
        res = sweep(units, Path(root), jobs, stream, submit, "ray", *ray, supervised=False)
        message: tuple = ("done", res)
    except BaseException as exc:  # noqa: BLE001 - every outcome goes back to the parent
        try:
            pickle.dumps(exc)
            message = ("error", exc)
        except Exception:  # noqa: BLE001 - an exception that does not pickle travels as its line
            message = ("error", RuntimeError(error_line(exc)))
    try:
        conn.send(message)
    finally:
        conn.close()


def _stop(proc: Any) -> None:
    """SIGTERM the child (it stops its Ray instance), SIGKILL it after STOP_TIMEOUT_S."""
    if proc.is_alive():
        proc.terminate()
        proc.join(STOP_TIMEOUT_S)
    if proc.is_alive():
        proc.kill()
        proc.join(STOP_TIMEOUT_S)


def supervised_ray_sweep(
    sweep: Callable,
    units: dict,
    root: Path,
    jobs: int,
    progress: bool,
    submit: Callable,
    address: str | None,
    device: str,
) -> Any:
    """``sweep(..., executor="ray", supervised=False)`` (``runner.run_sweep``) in a spawned child; its
    SweepResult, or its exception raised here.

    Raises:
        ClusterLost: the child ended without a result (Ray ended it: its cluster is gone), or it
            reported a lost cluster itself.
    """
    ctx = get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(
        target=_driver,
        args=(send, sweep, units, str(root), jobs, progress, submit, address, device),
        name="airgnn-ray-driver",
    )
    proc.start()
    send.close()
    started, message = False, None
    try:
        while message is None:
            if not receive.poll(POLL_S):
                if proc.is_alive():
                    continue
                break
            try:
                got = receive.recv()
            except EOFError:  # the child ended without a result
                break
            if got[0] == "started":
                started = True
            else:
                message = got
    except BaseException:  # interrupted: stop the child and its Ray instance, then stop here
        _stop(proc)
        raise
    proc.join(STOP_TIMEOUT_S)
    _stop(proc)
    if message is None and not started:
        raise RuntimeError(f"the Ray driver process ended with exit code {proc.exitcode} while starting")
    if message is None:
        raise ClusterLost(
            f"the Ray driver process ended with exit code {proc.exitcode} before the sweep finished, as Ray ends "
            "it when the cluster's local node dies"
        )
    kind, value = message
    if kind == "error":
        raise value
    return value
