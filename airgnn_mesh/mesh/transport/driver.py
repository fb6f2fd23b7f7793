"""The driver: feeds inputs to the node agents and collects their outputs over Zenoh.

Declares publishers ``in/<i>``, a subscriber ``out/*`` and a liveliness subscriber on
``alive/**`` (history), so it knows which nodes, emulator and weights service are alive. Every
wait has a timeout; an inference whose outputs do not all arrive in time raises
:class:`MeshTimeoutError` naming what is missing (and whether the emulator is gone).
Inferences can be pipelined (:meth:`ZenohDriver.run`): up to ``window`` in flight.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
import zenoh

from ... import wire
from .waiting import wait_matching
from .weights_client import fetch_weights


def query_stats(session: Any, mesh: str, timeout_s: float = 3.0) -> list[dict]:
    """The counters every process of ``mesh`` answers on ``stats/**`` within ``timeout_s``
    (a reply that does not decode is left out: stats are not worth failing over)."""
    return stats_replies(session, mesh, timeout_s)[0]


def stats_replies(
    session: Any, mesh: str, timeout_s: float = 3.0, selector: str = "stats/**"
) -> tuple[list[dict], bool]:
    """(the counters answered on ``selector`` within ``timeout_s``, whether the query completed).

    Complete: every queryable that matched answered and the router closed the query; False
    when Zenoh ended it with its timeout error (some process did not answer in time: the list
    then holds only those that did)."""
    out, complete = [], True
    for reply in session.get(wire.key(mesh, selector), target=zenoh.QueryTarget.ALL, timeout=timeout_s):
        if reply.ok is None:
            complete = False  # Zenoh's "Timeout" error reply: the query was cut off, not finished
            continue
        try:
            out.append(msgpack.unpackb(reply.ok.payload.to_bytes()))
        except Exception:  # noqa: BLE001 - a bad stats reply is not fatal
            pass
    return out, complete


class MeshTimeoutError(TimeoutError):
    """An inference (or readiness) did not complete in time."""


class MeshNodeError(RuntimeError):
    """A node reported an error for an inference."""


@dataclass
class InferenceResult:
    """What one inference gave: outputs (B, N, C) (NaN rows for nodes without one), the union
    of missing senders, errors of nodes that took part in every round (an inference failure),
    errors of nodes missing from some round (expected under faults), weights version per node."""

    inference: int
    outputs: np.ndarray
    missing: set
    errors: dict
    dropped_errors: dict
    versions: dict


class ZenohDriver:
    """Inputs x (B, N, F0) in, outputs (B, N, C) out (NaN rows for nodes that gave none)."""

    def __init__(self, session: Any, mesh: str, n_nodes: int, n_outputs: int) -> None:
        self.session, self.mesh, self.n_nodes, self.n_outputs = session, mesh, n_nodes, n_outputs
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._cv = threading.Condition()
        self.alive: dict[str, set] = {"node": set(), "emulator": set(), "weights": set()}
        self.decode_rejected = 0
        self.duplicates = 0
        self.stale_outputs = 0  # outputs of an inference not in flight, dropped
        prefix = wire.alive_key(mesh, "", "")[:-2]  # airgnn/<m>/alive
        self._pubs = {
            i: session.declare_publisher(
                wire.key(mesh, "in", i), congestion_control=zenoh.CongestionControl.BLOCK, express=True
            )
            for i in range(n_nodes)
        }
        self._out_sub = session.declare_subscriber(
            wire.key(mesh, "out", "*"), lambda s: self._q.put(("out", (str(s.key_expr), s.payload.to_bytes())))
        )

        def on_alive(sample: Any) -> None:
            parts = str(sample.key_expr)[len(prefix) + 1 :].split("/")
            if len(parts) != 2 or parts[0] not in self.alive:
                return
            ident = int(parts[1]) if parts[1].isdigit() else parts[1]
            with self._cv:
                (self.alive[parts[0]].add if sample.kind == zenoh.SampleKind.PUT else self.alive[parts[0]].discard)(
                    ident
                )
                self._cv.notify_all()
            self._q.put(("alive", None))

        self._alive_sub = session.liveliness().declare_subscriber(prefix + "/**", on_alive, history=True)
        self._buffer: dict[int, dict[int, wire.OutFrame]] = {}
        self.weights_version = 0  # pinned weights version of submitted inferences (0: each node's newest)

    def pin_weights(self, timeout_s: float = 5.0):
        """Pin :attr:`weights_version` to what the weights service serves now (so a version
        published during a run does not split it); returns those ModelWeights (None, and no
        pin, if no service answered with a valid blob)."""

        got = fetch_weights(self.session, self.mesh, timeout_s)
        self.weights_version = 0 if got is None else got[0].version
        return None if got is None else got[1]

    # ---- readiness ------------------------------------------------------------------------
    def wait_ready(self, n_nodes: int, timeout_s: float = 30.0, n_emulators: int = 1) -> float:
        """Wait until ``n_nodes`` nodes (holding weights), the emulator (its ``n_emulators``
        shards) and the weights service are alive and every input publisher matches its node.
        Returns seconds waited."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        with self._cv:
            while not (
                len(self.alive["node"]) >= n_nodes
                and len(self.alive["emulator"]) >= n_emulators
                and self.alive["weights"]
            ):
                left = deadline - time.monotonic()
                if left <= 0:
                    emu = len(self.alive["emulator"])
                    emu_text = ("up" if emu else "missing") if n_emulators == 1 else f"{emu}/{n_emulators} shards up"
                    raise MeshTimeoutError(
                        f"mesh not ready after {timeout_s:g} s: {len(self.alive['node'])}/{n_nodes} nodes, "
                        f"emulator {emu_text}, "
                        f"weights service {'up' if self.alive['weights'] else 'missing'}"
                    )
                self._cv.wait(left)
            nodes = sorted(self.alive["node"])
        for i in nodes:
            if i in self._pubs and not wait_matching(self._pubs[i], deadline - time.monotonic()):
                raise MeshTimeoutError(f"input publisher of node {i} matched no subscriber in {timeout_s:g} s")
        return time.monotonic() - t0

    def _emulator_answers(self, timeout_s: float) -> bool:
        """Whether the emulator answers a query of its counters now (a round trip to it).

        Not a liveliness query: the driver's Zenoh session holds a liveliness subscriber on the same keys, and
        Zenoh 1.10.2 then answers such a query partly from the session's own copy of the tokens,
        on the caller's thread, while the router's end of the query arrives on another; when the
        end comes first the query closes with some or none of the tokens (docs/mesh.md, "Zenoh
        practice"). A stats query is answered by the emulator itself, through the router."""
        return bool(stats_replies(self.session, self.mesh, timeout_s, selector="stats/emulator/*")[0])

    def wait_nodes(self, count: int, timeout_s: float) -> bool:
        """Wait until at least ``count`` nodes are alive (holding weights); False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while len(self.alive["node"]) < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True

    def wait_gone(self, nodes: set | list, timeout_s: float) -> bool:
        """Wait until none of ``nodes`` is alive (their liveliness tokens gone); False on timeout."""
        gone = set(nodes)
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while self.alive["node"] & gone:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True

    def alive_nodes(self) -> set:
        """The node ids whose liveliness token is up now (they hold weights)."""
        with self._cv:
            return set(self.alive["node"])

    def alive_roles(self) -> dict[str, set]:
        """A copy of who is alive now, by role: node ids, emulator, weights service."""
        with self._cv:
            return {role: set(ids) for role, ids in self.alive.items()}

    # ---- inference ------------------------------------------------------------------------
    def submit(self, inference: int, x: np.ndarray) -> set:
        """Send inference ``inference``'s inputs x (B, N, F0) to every alive node; returns them.
        Every node runs it with weights version :attr:`weights_version` (0: its newest)."""
        with self._cv:
            targets = set(self.alive["node"]) & set(self._pubs)
        wv = int(self.weights_version)
        for i in sorted(targets):
            self._pubs[i].put(
                wire.encode(wire.InputFrame(inference, i, np.ascontiguousarray(x[:, i, :], dtype=np.float64), wv))
            )
        self._buffer.setdefault(inference, {})
        return targets

    def collect(self, inference: int, batch: int, targets: set, timeout_s: float) -> tuple[np.ndarray, set]:
        """Wait for the outputs of ``inference`` from ``targets``; (outputs (B, N, C), missing).
        Raises MeshNodeError if a node that took part in every round reported an error."""
        res = self.collect_result(inference, batch, targets, timeout_s)
        if res.errors:
            node, err = min(res.errors.items())
            raise MeshNodeError(f"node {node}, inference {inference}: {err}")
        return res.outputs, res.missing

    def collect_result(self, inference: int, batch: int, targets: set, timeout_s: float) -> InferenceResult:
        """Wait for the outputs of ``inference`` from ``targets``.

        Not waited for: nodes that died (while the emulator is up), and nodes that another
        node's output lists as missing from some round (hung or late senders: they may never
        answer). Their rows are NaN unless their output already came. Raises
        MeshTimeoutError when the rest do not all answer within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        got = self._buffer.setdefault(inference, {})
        dropped: set = set().union(*(f.missing for f in got.values()))  # kept up to date as outputs come
        router_lost = False  # the emulator did not answer when the nodes' departure would end the wait
        while True:
            with self._cv:
                emulator_up = bool(self.alive["emulator"]) and not router_lost
                # a node that left counts as dead only while the emulator (the router) is up;
                # without it every token vanishes and nothing can be concluded
                waiting = ((targets & self.alive["node"]) if emulator_up else set(targets)) - set(got) - dropped
            left = deadline - time.monotonic()
            if not waiting:
                departed = set(targets) - set(got) - dropped
                # a killed router drops every token at once, the emulator's maybe after the nodes':
                # nodes count as dead only once the emulator answers a liveliness query
                if not departed or self._emulator_answers(min(1.0, max(0.05, left))):
                    break
                router_lost = True
                continue
            if left <= 0:
                why = "the channel emulator is gone" if not emulator_up else "the emulator is alive"
                self._buffer.pop(inference, None)  # outputs that come later are dropped, not kept
                raise MeshTimeoutError(
                    f"inference {inference} timed out after {timeout_s:g} s: "
                    f"{len(waiting)} of {len(targets)} nodes gave no output ({why})"
                )
            try:
                kind, payload = self._q.get(timeout=left)
            except queue.Empty:
                continue
            if kind != "out":
                continue
            key, payload = payload
            try:
                f = wire.decode(payload, expect="out")
                if f.node != wire.node_of_key(key):  # a node speaks for itself only (out/<i> is node i's)
                    raise wire.FrameError(f"out frame of node {f.node} on {key}")
            except wire.FrameError:
                self.decode_rejected += 1
                continue
            if f.inference in self._buffer and f.node < self.n_nodes:
                if f.node in self._buffer[f.inference]:
                    self.duplicates += 1  # the first output of a node counts; a replay cannot replace it
                else:
                    self._buffer[f.inference][f.node] = f
                    if f.inference == inference:
                        dropped.update(f.missing)
            else:  # of an inference not in flight: finished, given up, never submitted (a replay, a forgery)
                self.stale_outputs += 1
        del self._buffer[inference]
        out = np.full((batch, self.n_nodes, self.n_outputs), np.nan)
        missing: set = set()
        errors: dict[int, str] = {}
        versions: dict[int, int] = {}
        for node, f in got.items():
            missing.update(f.missing)
            if f.error is not None:
                errors[node] = f.error
            elif f.values.shape == (batch, self.n_outputs):
                out[:, node, :] = f.values
                versions[node] = f.weights_version
            else:
                errors[node] = f"output of shape {f.values.shape}, expected {(batch, self.n_outputs)}"
        # a node missing from some round may fail (e.g. its own rx timed out): not an error of the inference
        return InferenceResult(
            inference,
            out,
            missing,
            {n: e for n, e in errors.items() if n not in missing},
            {n: e for n, e in errors.items() if n in missing},
            versions,
        )

    def infer(self, inference: int, x: np.ndarray, timeout_s: float = 10.0) -> tuple[np.ndarray, set]:
        return self.collect(inference, x.shape[0], self.submit(inference, x), timeout_s)

    def run(self, batches: Iterable[tuple[int, np.ndarray]], window: int = 1, timeout_s: float = 10.0):
        """Pipelined inference: yields (inference, outputs, missing, latency_s) in order; raises
        MeshTimeoutError / MeshNodeError at the first inference that fails."""
        for inf, _, res, err, latency in self.run_results(batches, window, timeout_s):
            if res is None:
                raise MeshTimeoutError(err)
            if res.errors:
                node, why = min(res.errors.items())
                raise MeshNodeError(f"node {node}, inference {inf}: {why}")
            yield inf, res.outputs, res.missing, latency

    def run_results(self, batches: Iterable[tuple[int, np.ndarray]], window: int = 1, timeout_s: float = 10.0):
        """Pipelined inference that never raises for one inference: yields (inference, x,
        InferenceResult or None, error text or None, latency_s) in order. An inference that
        times out or loses its outputs yields (inf, x, None, why, latency); the rest go on."""
        inflight: list = []
        it = iter(batches)
        done = False
        while True:
            while not done and len(inflight) < window:
                try:
                    inf, x = next(it)
                except StopIteration:
                    done = True
                    break
                inflight.append((inf, x, time.perf_counter(), self.submit(inf, x)))
            if not inflight:
                return
            inf, x, t0, targets = inflight.pop(0)
            try:
                res, err = self.collect_result(inf, x.shape[0], targets, timeout_s), None
            except MeshTimeoutError as exc:
                self._buffer.pop(inf, None)  # late outputs of it are dropped
                res, err = None, str(exc)
            yield inf, x, res, err, time.perf_counter() - t0

    # ---- topology and stats ---------------------------------------------------------------
    def set_topology(self, frame: wire.TopologyFrame, timeout_s: float = 5.0, n_emulators: int | None = None) -> None:
        """Send a topology to the emulator and wait for the acknowledgements of ``n_emulators``
        of its shards (default: every shard whose liveliness token is up, at least one)."""
        if n_emulators is None:
            with self._cv:
                n_emulators = max(1, len(self.alive["emulator"]))
        acks = 0
        replies = self.session.get(
            wire.key(self.mesh, "topology"),
            payload=wire.encode(frame),
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,  # every shard answers on the same key: keep each
            timeout=timeout_s,
        )
        for reply in replies:
            if reply.ok is not None:
                ack = msgpack.unpackb(reply.ok.payload.to_bytes())
                if not ack.get("ok"):
                    raise ValueError(f"emulator rejected topology {frame.version}: {ack.get('error')}")
                acks += 1
                if acks >= n_emulators:
                    return
        raise MeshTimeoutError(
            f"{acks} of {n_emulators} acknowledgements of topology {frame.version} within {timeout_s:g} s"
            if n_emulators > 1
            else f"no acknowledgement of topology {frame.version} within {timeout_s:g} s"
        )

    def stats(self, timeout_s: float = 3.0) -> list[dict]:
        """Counters of every process answering on ``stats/**``."""
        return query_stats(self.session, self.mesh, timeout_s)

    def next_inference(self, timeout_s: float = 3.0) -> int:
        """An inference id above every one the emulator has seen and every one a node finished.

        Ids must only grow: a node drops an input whose id is not above its ``last_done``. The
        nodes' ids count too, so that an emulator restarted under running nodes (its count
        starts again at -1) does not hand out ids the nodes have finished."""
        seen = [
            int(s.get("max_inference" if s.get("role") == "emulator" else "last_done", -1))
            for s in self.stats(timeout_s)
            if s.get("role") in ("emulator", "node")
        ]
        return max(seen, default=-1) + 1

    def emulator_shards(self, timeout_s: float = 3.0) -> dict[int, tuple[int, ...]] | None:
        """The emulator shards answering now, shard -> the nodes it owns (their stats); None for
        a mesh with one emulator (or when fewer than two shards answer)."""
        shards = {
            int(s["shard"]): tuple(int(i) for i in s.get("owned", ()))
            for s in self.stats(timeout_s)
            if s.get("role") == "emulator" and int(s.get("shards", 1)) > 1
        }
        return shards if len(shards) > 1 else None

    def frames_rejected(self, timeout_s: float = 3.0) -> int:
        return self.decode_rejected + sum(int(s.get("rejected", 0)) for s in self.stats(timeout_s))
