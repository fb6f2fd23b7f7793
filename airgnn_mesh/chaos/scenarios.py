"""Scripted fault scenarios on a local mesh, every inference checked (``airgnn-mesh chaos``).

:class:`ChaosMesh` spawns a mesh (:class:`airgnn_mesh.mesh.deploy.procs.MeshProcesses`), opens a
driver session, follows the emulator's round reports and runs inferences one at a time,
each in a worker thread watched by a hard bound, classified by :func:`airgnn_mesh.mesh.core.judge.judge`:

* ``correct``: every answering node equals the centralized model with the reported missing
  senders silenced per round, on the pinned weights version;
* ``failed_clean``: the inference raised a clear error (timeout naming what is missing, a
  node's error) within its timeout;
* ``wrong``: an output differs from those semantics, or versions were mixed (must be 0);
* ``hung``: the call did not return within timeout + :data:`HANG_MARGIN_S` (must be 0).

``frames_rejected`` is the rise, over the scenario, of the rejection counters every process
reports (a restarted process starts from zero, so it is a lower bound there).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import random
import shutil
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import wire
from ..checkpoint import digest, load_checkpoint
from ..mesh.apps.reference import CentralizedReference
from ..mesh.core.judge import Verdict, judge
from ..mesh.deploy.launch import launch
from ..mesh.deploy.procs import MeshSpec
from ..mesh.transport.driver import MeshNodeError, MeshTimeoutError
from ..mesh.transport.round_log import RoundLog
from ..mesh.transport.runinfo import channel_seed, run_test_channel
from ..mesh.transport.waiting import wait_until
from ..mesh.transport.weights_client import current_version, publish_weights
from ..mesh.transport.weights_codec import weights_frame
from .hostile import HostileActor

HANG_MARGIN_S = 10.0
NODE_FAULTS = "drop=0.08,dup=0.08,delay=0.05,delay_s=0.7,reorder=0.08,truncate=0.08,seed={seed}"  # delay > deadline


@dataclass
class Tally:
    attempted: int = 0
    correct: int = 0
    failed_clean: int = 0
    wrong: int = 0
    hung: int = 0
    frames_rejected: int = 0
    notes: dict = field(default_factory=dict)
    problems: list = field(default_factory=list)  # details of wrong / hung inferences

    def add(self, v: Verdict) -> None:
        self.attempted += 1
        setattr(self, v.outcome, getattr(self, v.outcome) + 1)
        if v.outcome in ("wrong", "hung") and len(self.problems) < 10:
            self.problems.append(v.detail)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class ChaosMesh:
    """A mesh under test; use as a context manager (always stopped, no process left)."""

    def __init__(
        self,
        run_dir: Path,
        n_nodes: int,
        mesh: str = "chaos",
        deadline_ms: float = 500.0,
        rx_timeout_s: float = 3.0,
        lease_ms: int = 2000,
        batch: int = 1,
        timeout_s: float = 8.0,
        seed: int = 0,
        log_dir: Path | None = None,
        work_dir: Path | None = None,
        nodes_per_process: int = 1,
    ) -> None:

        self.ckpt = load_checkpoint(run_dir)
        if n_nodes != self.ckpt.graph.n_nodes:
            raise ValueError(f"--nodes {n_nodes} differs from the run's graph ({self.ckpt.graph.n_nodes} nodes)")
        self.n, self.mesh, self.batch, self.timeout_s = n_nodes, mesh, batch, timeout_s
        self.spec = MeshSpec(
            Path(run_dir),
            n_nodes,
            mesh=mesh,
            deadline_ms=deadline_ms,
            rx_timeout_s=rx_timeout_s,
            lease_ms=lease_ms,
            log_dir=log_dir,
            weights_state_dir=Path(work_dir or Path(run_dir) / "mesh") / f"weights-{mesh}",
            nodes_per_process=nodes_per_process,
        )
        self.rng = random.Random(seed)
        self.np_rng = np.random.default_rng(seed)
        self.channel, self.seed = run_test_channel(self.ckpt), channel_seed(self.ckpt)
        self.references = {
            self.ckpt.weights.version: CentralizedReference(self.ckpt.weights, self.ckpt.graph, self.channel, self.seed)
        }
        self.n_rounds = sum(layer.n_shifts for layer in self.ckpt.weights.layers)
        self.next_inference = 0
        self.procs = None
        self.session = None
        self._running: contextlib.ExitStack | None = None

    # ---- lifecycle -------------------------------------------------------------------------
    def __enter__(self) -> ChaosMesh:
        shutil.rmtree(self.spec.weights_state_dir, ignore_errors=True)  # versions of an earlier run
        self._running = contextlib.ExitStack()
        try:
            lm = self._running.enter_context(launch(self.spec, ready_timeout_s=120))
            self.procs, self.session, self.driver, self.ready_s = lm.procs, lm.session, lm.driver, lm.ready_s
            self.rounds = RoundLog(self.session, self.mesh, self.driver.emulator_shards())
            self.driver.pin_weights()
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        running, self._running = self._running, None
        if running is not None:
            running.close()  # the driver session, then every process
        self.session = None

    def pids(self) -> list[int]:
        return list(self.procs.pids().values()) if self.procs else []

    # ---- one checked inference ---------------------------------------------------------------
    def infer(self, tally: Tally, timeout_s: float | None = None) -> Verdict:

        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        inf = self.next_inference
        self.next_inference += 1
        x = self.np_rng.normal(size=(self.batch, self.n, self.ckpt.weights.n_inputs)) * 0.1  # (B, N, F0)
        pinned = self.driver.weights_version
        box: dict = {}

        def work() -> None:
            try:
                box["result"] = self.driver.collect_result(inf, self.batch, self.driver.submit(inf, x), timeout_s)
            except (MeshTimeoutError, MeshNodeError) as exc:
                box["error"] = str(exc)
            except BaseException as exc:  # noqa: BLE001 - anything else is reported, not raised in a thread
                box["error"] = f"{type(exc).__name__}: {exc}"

        worker = threading.Thread(target=work, name=f"infer-{inf}", daemon=True)
        worker.start()
        worker.join(timeout_s + HANG_MARGIN_S)
        if worker.is_alive():
            v = Verdict("hung", f"inference {inf} did not return within {timeout_s + HANG_MARGIN_S:g} s")
        elif "error" in box:
            v = Verdict("failed_clean", box["error"])
        else:
            rounds = self.rounds.wait(inf, self.n_rounds, timeout_s=3.0)
            v = judge(box["result"], x, rounds, self.references, pinned)
        tally.add(v)
        return v

    def run(self, tally: Tally, count: int) -> list[Verdict]:
        return [self.infer(tally) for _ in range(count)]

    # ---- observations ----------------------------------------------------------------------
    def rejected_total(self) -> int:
        return self.driver.frames_rejected() + self.rounds.rejected

    def node_stats(self) -> dict[int, dict]:
        return {int(s["id"]): s for s in self.driver.stats() if s.get("role") == "node"}

    def wait_for(self, predicate: Callable[[], Any], timeout_s: float, what: str) -> float:
        """Seconds until ``predicate()`` is true (asked every 10 ms); TimeoutError naming ``what``."""
        t0 = time.monotonic()
        wait_until(predicate, timeout_s, what, interval_s=0.01)
        return time.monotonic() - t0

    def alive_nodes(self) -> set:
        return self.driver.alive_nodes()

    def host(self, node: int) -> str:
        """The process that runs node ``node`` (``node-<i>``, or its node host ``nodes-<a>-<b>``):
        a fault aimed at a node hits its whole host."""
        return self.procs.process_of(node)

    def signal(self, name: str, sig: int) -> None:
        os.kill(self.procs.procs[name].pid, sig)

    def kill(self, name: str) -> None:
        p = self.procs.procs[name]
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)


# ---- the scenarios ---------------------------------------------------------------------------
def baseline(cm: ChaosMesh, n: int, t: Tally) -> Tally:
    cm.run(t, n)
    return t


def kill9_nodes(cm: ChaosMesh, n: int, t: Tally) -> Tally:
    """kill -9 of 10% of the node agents (with node hosts: of the hosts of 10% of the nodes, so
    every node of those hosts), inferences go on without them, then they restart;
    ``rejoin_s``: restart -> its liveliness token back (weights fetched), per node (max)."""
    hosts = sorted({cm.host(v) for v in cm.rng.sample(range(cm.n), max(1, cm.n // 10))})
    victims = sorted(i for h in hosts for i in cm.procs.nodes_of(h))
    t.notes["victims"] = victims
    t.notes["victim_processes"] = hosts
    cm.run(t, n // 3)
    for h in hosts:
        cm.kill(h)
    cm.wait_for(lambda: not (cm.alive_nodes() & set(victims)), 10, "the killed nodes' tokens to vanish")
    cm.run(t, n // 3)
    starts = {}
    for h in hosts:
        cm.procs.restart(h)
        starts.update({v: time.monotonic() for v in cm.procs.nodes_of(h)})
    back: dict = {}

    def rejoined() -> bool:
        alive = cm.alive_nodes()
        for v in victims:
            if v in alive and v not in back:
                back[v] = time.monotonic() - starts[v]
        return len(back) == len(victims)

    cm.wait_for(rejoined, 30, "the restarted nodes to rejoin")
    t.notes["rejoin_s_max"] = round(max(back.values()), 3)
    t.notes["rejoin_s_median"] = round(float(np.median(list(back.values()))), 3)
    served_s = None
    for _ in range(n - 2 * (n // 3)):
        v = cm.infer(t)
        if served_s is None and v.outcome == "correct" and v.answered == cm.n:
            served_s = time.monotonic() - min(starts.values())
    # restart -> the end of the first inference every node (the restarted ones too) answered
    t.notes["serve_s"] = None if served_s is None else round(served_s, 3)
    t.notes["all_answer_after_rejoin"] = served_s is not None
    return t


def sigstop_node(cm: ChaosMesh, n: int, t: Tally) -> Tally:
    """SIGSTOP of a node (hung; with node hosts, its host), inferences go on, SIGCONT.
    ``detected_s``: stop -> first inference that completes without it; ``token_dropped_s``:
    stop -> its lease expired."""
    victim = cm.rng.randrange(cm.n)
    host = cm.host(victim)
    t.notes["victim"] = victim
    t.notes["victim_process"] = host
    cm.run(t, n // 3)
    t0 = time.monotonic()
    cm.signal(host, signal.SIGSTOP)
    try:
        first = cm.infer(t)
        t.notes["detected_s"] = round(time.monotonic() - t0, 3)
        t.notes["first_outcome"] = first.outcome
        cm.run(t, max(0, n // 3 - 1))
        try:
            cm.wait_for(lambda: victim not in cm.alive_nodes(), 15, "the hung node's lease to expire")
            t.notes["token_dropped_s"] = round(time.monotonic() - t0, 3)
        except TimeoutError as exc:
            t.notes["token_dropped_s"] = str(exc)
    finally:
        cm.signal(host, signal.SIGCONT)
    try:
        t.notes["rejoin_after_cont_s"] = round(
            cm.wait_for(lambda: victim in cm.alive_nodes(), 20, "the resumed node's token"), 3
        )
    except TimeoutError as exc:
        t.notes["rejoin_after_cont_s"] = str(exc)
    cm.run(t, n - 2 * (n // 3))
    return t


def hostile_frames(cm: ChaosMesh, n: int, t: Tally) -> Tally:
    """A hostile session duplicates, replays late, reorders, truncates and bit-flips copies of
    the frames on in/tx/rx/out and puts garbage on every key; one node agent is restarted with
    a faulty tx (drop, duplicate, delay past the deadline, reorder, truncate)."""

    faulty = cm.rng.randrange(cm.n)
    cm.spec.inject[faulty] = NODE_FAULTS.format(seed=cm.rng.randrange(1 << 16))
    host = cm.host(faulty)
    cm.kill(host)
    split = _split_off(cm, host, faulty)  # with node hosts: the faulty node runs alone, its host goes on
    back = {i for name in split for i in cm.procs.nodes_of(name)}
    cm.wait_for(lambda: back <= cm.alive_nodes(), 30, "the faulty node to join")
    actor = HostileActor(
        cm.session, cm.mesh, late_s=cm.spec.deadline_ms / 1000.0 + 0.2, seed=cm.rng.randrange(1 << 16)
    ).start()
    try:
        for _ in range(n):
            actor.garbage(cm.n)
            cm.infer(t)
    finally:
        t.notes["hostile"] = actor.stop()
    t.notes["faulty_node"] = faulty
    t.notes["faulty_node_injected"] = cm.node_stats().get(faulty, {}).get("injected")
    cm.spec.inject.pop(faulty)
    for name in split:
        cm.kill(name)
    rejoined = cm.procs.respawn_nodes(split, [tuple(sorted(i for name in split for i in cm.procs.nodes_of(name)))])
    cm.wait_for(lambda: set(cm.procs.nodes_of(rejoined[0])) <= cm.alive_nodes(), 30, "the repaired node to join")
    return t


def _split_off(cm: ChaosMesh, host: str, node: int) -> list[str]:
    """Respawn the killed process ``host`` as ``node`` alone plus the rest of its nodes (if any);
    the new process names."""
    rest = tuple(i for i in cm.procs.nodes_of(host) if i != node)
    return cm.procs.respawn_nodes([host], [rest, (node,)] if rest else [(node,)])


def weights_update(cm: ChaosMesh, n: int, t: Tally) -> Tally:
    """A new weights version published while inferences run (pinned per inference: none mixes
    versions); then a blob with a bad checksum and one with wrong shapes, both rejected while
    the nodes keep serving. ``switch_s``: publish -> every node reports the new version."""
    import zenoh

    current = cm.driver.weights_version or cm.ckpt.weights.version
    base = cm.references[current]
    w_new = dataclasses.replace(cm.ckpt.weights, readout_bias=cm.ckpt.weights.readout_bias + 0.5, version=current + 1)
    cm.references[w_new.version] = CentralizedReference(w_new, cm.ckpt.graph, base.channel, base.seed)
    cm.run(t, n // 4)
    published = threading.Event()
    box: dict = {}

    def publish() -> None:
        box["t0"] = time.monotonic()
        box["version"] = publish_weights(cm.session, cm.mesh, w_new, version=w_new.version)
        published.set()

    pub = threading.Thread(target=publish, daemon=True)
    pub.start()
    while not published.is_set():  # inferences keep running on the old version meanwhile
        cm.infer(t)
        if time.monotonic() - box.get("t0", time.monotonic()) > 10:
            break
    pub.join(10)
    cm.driver.weights_version = w_new.version  # from now on every inference runs the new version
    cm.wait_for(
        lambda: all(s.get("weights_version") == w_new.version for s in cm.node_stats().values()),
        20,
        "every node on the new version",
    )
    t.notes["switch_s"] = round(time.monotonic() - box["t0"], 3)  # publish -> all nodes report it (upper bound)
    cm.run(t, n // 4)
    before = {i: s.get("weights_rejected", 0) for i, s in cm.node_stats().items()}
    good = weights_frame(w_new, version=w_new.version + 1)
    tampered = wire.WeightsFrame(
        good.version, good.sha256, good.header, {**good.arrays, "readout/bias": good.arrays["readout/bias"] + 1.0}
    )
    arrays = dict(good.arrays)
    key0 = sorted(k for k in arrays if k.endswith("taps"))[0]
    arrays[key0] = arrays[key0][..., :1]  # wrong shape, with a checksum that matches it
    header = dict(good.header, version=good.version + 1)
    wrong_shape = wire.WeightsFrame(good.version + 1, digest(arrays, header), header, arrays)
    for frame in (tampered, wrong_shape):
        cm.session.put(
            wire.key(cm.mesh, "weights"), wire.encode(frame), congestion_control=zenoh.CongestionControl.BLOCK
        )
    cm.wait_for(
        lambda: all(s.get("weights_rejected", 0) >= before.get(i, 0) + 2 for i, s in cm.node_stats().items()),
        20,
        "both bad blobs rejected by every node",
    )
    t.notes["service_version_after_bad_blobs"] = current_version(cm.session, cm.mesh)
    t.notes["node_versions_after_bad_blobs"] = sorted({s.get("weights_version") for s in cm.node_stats().values()})
    cm.run(t, max(0, n - t.attempted))
    return t


def weights_service_restart(cm: ChaosMesh, n: int, t: Tally) -> Tally:
    """kill -9 of the weights service, a node restarted while it is down, the service restarted:
    it serves the newest published version again and the late node joins with it."""

    before = current_version(cm.session, cm.mesh)
    cm.kill("weights")
    late = cm.rng.randrange(cm.n)
    cm.kill(cm.host(late))  # with node hosts: its whole host
    cm.procs.restart(cm.host(late))
    cm.run(t, n // 2)  # the mesh serves on without its weights service
    t.notes["late_node_alive_while_service_down"] = late in cm.alive_nodes()  # expected False: no weights
    cm.procs.restart("weights")
    t.notes["service_back_s"] = round(
        cm.wait_for(lambda: current_version(cm.session, cm.mesh, 1.0) is not None, 30, "the weights service to answer"),
        3,
    )
    t.notes["version_before_after"] = [before, current_version(cm.session, cm.mesh)]
    t.notes["late_node_join_s"] = round(
        cm.wait_for(lambda: late in cm.alive_nodes(), 30, "the late node"), 3
    )  # after the service answered
    t.notes["late_node_version"] = cm.node_stats().get(late, {}).get("weights_version")
    cm.run(t, n - n // 2)
    return t


def emulator_restart(cm: ChaosMesh, n: int, t: Tally) -> Tally:
    """kill -9 of the channel emulator (the router) with an inference in flight: it fails with
    a clear timeout; the emulator restarts on the same port, every client reconnects, the mesh
    serves again. ``recovery_s``: restart -> mesh ready."""
    cm.run(t, n // 3)
    inf = cm.next_inference
    cm.next_inference += 1
    x = cm.np_rng.normal(size=(cm.batch, cm.n, cm.ckpt.weights.n_inputs)) * 0.1
    cm.signal("emulator", signal.SIGSTOP)  # frozen first, so the inference is surely in flight when it dies
    targets = cm.driver.submit(inf, x)
    cm.kill("emulator")

    t0 = time.monotonic()
    try:  # the driver times out ("the emulator is gone"), or nodes report their own rx timeouts first
        result = cm.driver.collect_result(inf, cm.batch, targets, timeout_s=3.0)
        verdict = judge(result, x, cm.rounds.wait(inf, cm.n_rounds, 3.0), cm.references, cm.driver.weights_version)
    except MeshTimeoutError as exc:
        verdict = Verdict("failed_clean", str(exc))
    t.add(verdict)
    t.notes["inflight_outcome"] = verdict.outcome
    t.notes["inflight_error"] = verdict.detail
    t.notes["inflight_failed_after_s"] = round(time.monotonic() - t0, 3)
    t1 = time.monotonic()
    cm.procs.restart("emulator")
    cm.driver.wait_ready(cm.n, timeout_s=60)
    t.notes["recovery_s"] = round(time.monotonic() - t1, 3)
    # the restarted emulator's count starts again; the nodes' finished ids keep the next id above
    t.notes["in_flight_id"] = inf
    t.notes["next_id_after_restart"] = cm.driver.next_inference()
    cm.next_inference = max(cm.next_inference, t.notes["next_id_after_restart"])
    cm.run(t, n - n // 3 - 1)
    return t


SCENARIOS: dict[str, Callable[[ChaosMesh, int, Tally], Tally]] = {
    "baseline": baseline,
    "hostile-frames": hostile_frames,
    "kill9-nodes": kill9_nodes,
    "sigstop-node": sigstop_node,
    "weights-update": weights_update,
    "weights-service-restart": weights_service_restart,
    "emulator-restart": emulator_restart,
}


def run_scenarios(
    cm: ChaosMesh, names: list[str], inferences: int, progress: Callable[[str], None] | None = None
) -> dict:
    """Run ``names`` in order on ``cm``; returns ``{name: Tally.as_dict()}``. A scenario whose
    script itself fails (e.g. a process never rejoined) is recorded with ``error`` set."""
    out = {}
    for name in names:
        before = cm.rejected_total()
        t0 = time.monotonic()
        tally = Tally()
        try:
            SCENARIOS[name](cm, inferences, tally)
        except (TimeoutError, RuntimeError) as exc:  # the script could not go on: say so, keep what it counted
            tally.notes["error"] = str(exc)
        tally.frames_rejected = max(0, cm.rejected_total() - before)
        tally.notes["seconds"] = round(time.monotonic() - t0, 2)
        out[name] = tally.as_dict()
        if progress is not None:
            progress(
                f"{name}: {tally.attempted} attempted, {tally.correct} correct, {tally.failed_clean} failed cleanly, "
                f"{tally.wrong} wrong, {tally.hung} hung, {tally.frames_rejected} frames rejected "
                f"({tally.notes['seconds']:g} s)"
            )
    return out
