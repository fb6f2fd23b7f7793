"""The faults of ``airgnn-mesh soak``: one drawn every ``--fault-every`` seconds, run while inferences go on.

Each fault is a script (a generator) that :class:`FaultRunner` drives on a thread of its own
while the soak's loop runs inferences (a fault then strikes in the middle of one, and a stopped
process is stopped for exactly its pause). A script yields what it waits for next:

* a number: that many seconds (inferences go on meanwhile);
* ``(predicate, timeout_s, what)``: until ``predicate()`` holds (asked every 50 ms),
  :class:`TimeoutError` naming ``what`` after ``timeout_s``.

Scripts touch the mesh's processes and publish on the driver's session (Zenoh sessions are
thread-safe); what the inference loop reads (the pinned weights version, the next inference
id) they leave in ``pending``, taken over between two inferences (:meth:`FaultRunner.apply`).

It sets ``record.recover_t`` when it undoes the fault (restart, SIGCONT, pin switch) and
returns when the mesh is whole again (every process up, every node holding weights).

The kinds, the chaos scenarios' faults one at a time: ``kill9-node``, ``sigstop-node``,
``restart-node`` (SIGTERM, then a new process) of a node agent; ``kill9-weights``,
``sigstop-weights`` of the weights service; ``kill9-emulator``, ``sigstop-emulator`` of the
channel emulator (the router); ``publish-weights`` (a new version published mid-stream, the
driver's pin moved to it once published: inputs wait for it at nodes that do not hold it yet).
"""

from __future__ import annotations

import dataclasses
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from ..mesh.apps.reference import CentralizedReference
from ..mesh.transport.weights_client import publish_weights

STOP_NODE_S = 4.0  # a stopped node agent: twice the soak's 2 s lease, so its token goes and comes back
STOP_WEIGHTS_S = 4.0
STOP_EMULATOR_S = 1.5  # under the lease: the router freezes, every link survives it
DOWN_S = 2.0  # a killed process stays down this long before its restart
REJOIN_S = 60.0  # the longest a script waits for the mesh to be whole again
KEEP_REFERENCES = 3  # weights versions the soak keeps a centralized reference of
CUT_SHORT = "the soak ended first"

KINDS = (
    "kill9-node",
    "sigstop-node",
    "restart-node",
    "kill9-weights",
    "sigstop-weights",
    "kill9-emulator",
    "sigstop-emulator",
    "publish-weights",
)


@dataclass
class FaultRecord:
    """One fault as it happened; times in seconds since the soak started."""

    kind: str
    target: str
    inject_t: float
    recover_t: float | None = None
    done_t: float | None = None
    first_correct_after_inject_s: float | None = None
    first_correct_after_recover_s: float | None = None
    error: str | None = None
    notes: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in dataclasses.asdict(self).items()}


def whole(cm: Any, expected: set) -> Callable[[], bool]:
    """A predicate: the emulator, the weights service and every node of ``expected`` are alive."""

    def check() -> bool:
        alive = cm.driver.alive_roles()
        return bool(alive["emulator"]) and bool(alive["weights"]) and expected <= alive["node"]

    return check


def _signal(cm: Any, name: str, sig: int) -> None:
    cm.signal(name, sig)


def _stop_and_continue(cm: Any, rec: FaultRecord, name: str, pause_s: float, now: Callable[[], float]) -> Iterator:
    _signal(cm, name, signal.SIGSTOP)
    try:
        yield pause_s
    finally:
        _signal(cm, name, signal.SIGCONT)
    rec.recover_t = now()


def kill9(cm: Any, rec: FaultRecord, name: str, now: Callable[[], float]) -> Iterator:
    """kill -9 of process ``name``, down :data:`DOWN_S`, then the same command line again."""
    cm.kill(name)
    yield DOWN_S
    cm.procs.restart(name)
    rec.recover_t = now()


def restart(cm: Any, rec: FaultRecord, name: str, now: Callable[[], float]) -> Iterator:
    """SIGTERM (a clean exit), then a new process."""
    proc = cm.procs.procs[name]
    proc.send_signal(signal.SIGTERM)
    yield (lambda: proc.poll() is not None), 15.0, f"{name} to exit on SIGTERM"
    cm.procs.restart(name)
    rec.recover_t = now()


def emulator_kill9(cm: Any, rec: FaultRecord, now: Callable[[], float], pending: dict) -> Iterator:
    """kill -9 of the emulator (the router): every link drops; restarted on the same port, the
    clients reconnect. The ids go on above every id a node finished (``next_inference``)."""
    cm.kill("emulator")
    yield DOWN_S
    cm.procs.restart("emulator")
    rec.recover_t = now()
    yield whole(cm, set(range(cm.n))), REJOIN_S, "every process back after the emulator's restart"
    pending["min_next_inference"] = cm.driver.next_inference()  # taken over between two inferences


def publish_new_weights(cm: Any, rec: FaultRecord, now: Callable[[], float], pending: dict) -> Iterator:
    """A new weights version (the readout bias moved) published while inferences run on the
    pinned one; once published, the pin moves to it. Older references are dropped."""
    current = cm.driver.weights_version or cm.ckpt.weights.version
    base = cm.references[current]
    w_new = dataclasses.replace(
        cm.ckpt.weights, readout_bias=cm.ckpt.weights.readout_bias + 0.01 * current, version=current + 1
    )
    cm.references[w_new.version] = CentralizedReference(w_new, cm.ckpt.graph, base.channel, base.seed)
    box: dict = {}

    def publish() -> None:
        try:
            box["version"] = publish_weights(cm.session, cm.mesh, w_new, version=w_new.version)
        except (TimeoutError, ValueError) as exc:
            box["error"] = str(exc)

    worker = threading.Thread(target=publish, name="soak-publish", daemon=True)
    worker.start()
    yield (lambda: not worker.is_alive()), 30.0, f"the publication of weights version {w_new.version}"
    if "error" in box:
        raise RuntimeError(box["error"])
    pending["weights_version"] = w_new.version  # the pin moves between two inferences; nodes that lack
    rec.recover_t = now()  # the version yet hold the input until it arrives
    rec.target = f"v{w_new.version}"
    for old in sorted(cm.references)[:-KEEP_REFERENCES]:
        del cm.references[old]


def script(kind: str, cm: Any, rng: Any, rec: FaultRecord, now: Callable[[], float], pending: dict) -> Iterator:
    """The script of fault ``kind`` (one of :data:`KINDS`); sets ``rec.target``."""
    every = set(range(cm.n))
    if kind.endswith("-node"):
        alive = sorted(cm.alive_nodes())
        node = rng.choice(alive) if alive else rng.randrange(cm.n)
        rec.target = name = f"node-{node}"
        if kind == "kill9-node":
            yield from kill9(cm, rec, name, now)
        elif kind == "sigstop-node":
            yield from _stop_and_continue(cm, rec, name, STOP_NODE_S, now)
        else:
            yield from restart(cm, rec, name, now)
    elif kind.endswith("-weights") and kind != "publish-weights":
        rec.target = "weights"
        if kind == "kill9-weights":
            yield from kill9(cm, rec, "weights", now)
        else:
            yield from _stop_and_continue(cm, rec, "weights", STOP_WEIGHTS_S, now)
    elif kind == "kill9-emulator":
        rec.target = "emulator"
        yield from emulator_kill9(cm, rec, now, pending)
    elif kind == "sigstop-emulator":
        rec.target = "emulator"
        yield from _stop_and_continue(cm, rec, "emulator", STOP_EMULATOR_S, now)
    elif kind == "publish-weights":
        rec.target = "weights"
        yield from publish_new_weights(cm, rec, now, pending)
    else:
        raise ValueError(f"unknown fault kind {kind!r}; choose from {', '.join(KINDS)}")
    yield whole(cm, every), REJOIN_S, "every process up again"


class FaultRunner:
    """Runs the faults on a thread of its own: one every ``every_s`` seconds (the next one once
    the last is over, at the earliest), each script driven to its end (waits polled every 50 ms).

    The thread only signals, restarts and publishes; what the inference loop must see change
    between two inferences (the pinned weights version, the lowest next inference id) it leaves
    in :attr:`pending` for :meth:`apply`, which that loop calls before each inference."""

    POLL_S = 0.05

    def __init__(self, cm: Any, rng: Any, kinds: tuple, every_s: float, now: Callable[[], float]) -> None:
        self.cm, self.rng, self.kinds, self.every_s, self.now = cm, rng, tuple(kinds), float(every_s), now
        self.records: list[FaultRecord] = []
        self.pending: dict = {}  # "weights_version" / "min_next_inference", set by scripts
        self._lock = threading.Lock()
        self._open: list[FaultRecord] = []  # records still waiting for their first correct inference
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="soak-faults", daemon=True)
        self.log: Callable[[str], None] = lambda _m: None

    def start(self) -> FaultRunner:
        if self.every_s > 0:
            self._thread.start()
        return self

    def stop(self) -> None:
        """End the fault in progress where it is (a stopped process gets its SIGCONT) and the thread."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=REJOIN_S + 30)

    def _loop(self) -> None:
        next_t = self.every_s
        while not self._stop.wait(max(0.0, next_t - self.now())):
            kind = self.rng.choice(self.kinds)
            rec = FaultRecord(kind, "", self.now())
            with self._lock:
                self.records.append(rec)
                self._open.append(rec)
            rec.error = self._drive(script(kind, self.cm, self.rng, rec, self.now, self.pending))
            if rec.error == CUT_SHORT:
                rec.error, rec.notes["cut_short"] = None, True  # the soak's end, not the fault's failure
            rec.done_t = self.now()
            self.log(f"  {rec.inject_t:8.1f} s  {kind} {rec.target}: {rec.error or 'done'} at {rec.done_t:.1f} s")
            next_t = max(next_t + self.every_s, self.now())

    def _drive(self, steps: Iterator) -> str | None:
        """Run a script to its end; the error that ended it, or None."""
        throw = None
        try:
            while True:
                nxt = steps.throw(throw) if throw is not None else next(steps)
                throw = None
                if isinstance(nxt, (int, float)):
                    if self._stop.wait(float(nxt)):
                        raise InterruptedError(CUT_SHORT)
                    continue
                pred, timeout_s, what = nxt
                deadline = self.now() + timeout_s
                while not pred():
                    if self.now() > deadline:
                        throw = TimeoutError(f"{what} not within {timeout_s:g} s")
                        break
                    if self._stop.wait(self.POLL_S):
                        raise InterruptedError(CUT_SHORT)
        except StopIteration:
            return None
        except InterruptedError as exc:
            steps.close()  # its finally clauses run (SIGCONT of a stopped process)
            return str(exc)
        except (TimeoutError, RuntimeError, OSError, ValueError) as exc:
            return f"{type(exc).__name__}: {exc}"

    def apply(self, cm: Any) -> None:
        """Between two inferences (the inference loop's thread): take over what the scripts left."""
        if "weights_version" in self.pending:
            cm.driver.weights_version = self.pending.pop("weights_version")
        if "min_next_inference" in self.pending:
            cm.next_inference = max(cm.next_inference, self.pending.pop("min_next_inference"))

    def on_verdict(self, outcome: str, submitted_t: float, finished_t: float) -> None:
        """Note the first correct inference submitted after each fault's injection and recovery."""
        if outcome != "correct":
            return
        with self._lock:
            for rec in list(self._open):
                if rec.first_correct_after_inject_s is None and submitted_t >= rec.inject_t:
                    rec.first_correct_after_inject_s = finished_t - rec.inject_t
                if rec.recover_t is not None and rec.first_correct_after_recover_s is None:
                    if submitted_t >= rec.recover_t:
                        rec.first_correct_after_recover_s = finished_t - rec.recover_t
                if rec.first_correct_after_inject_s is not None and (
                    rec.first_correct_after_recover_s is not None or (rec.done_t is not None and rec.recover_t is None)
                ):
                    self._open.remove(rec)
