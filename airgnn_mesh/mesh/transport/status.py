"""What a running mesh is doing, seen from outside: ``airgnn-mesh mesh status``.

A :class:`MeshObserver` is light (it feeds no inputs and takes no outputs): one subscriber on
``rounds`` (the emulator's report of every closed round: the round rate and who was missing)
and, per snapshot, a liveliness query of ``alive/**`` (who is up now) and a query of
``stats/**`` (every process's counters: weights version, rejected frames, open rounds); every
wait has a timeout. A query that Zenoh ends with its timeout is reported as such ("no reply in
N s"), never as an empty mesh. On a secure mesh it speaks as the driver identity, which may
query anything and subscribe to every key of its mesh.

A session without a link to the mesh (its router was killed, or froze past the lease) would
answer a liveliness query at once, with nothing; that too is "no reply", not "0 alive".

Its session must hold no liveliness subscriber on the mesh's keys (:func:`observe` opens one of
its own): Zenoh 1.10.2 answers a liveliness query on such a session partly from the session's
own copy of the tokens, on the caller's thread, while the router's end of the query arrives on
a network thread; when the end comes first the query closes with some or none of the tokens
(measured: 7 of 11, 0 of 12 on a loaded machine; docs/mesh.md, "Zenoh practice").

:meth:`MeshObserver.snapshot` gives a plain dict (``mesh status --json``); :func:`status_table`
renders one as a rich table (``--watch`` refreshes it in place).
"""

from __future__ import annotations

import collections
import contextlib
import threading
import time
from collections.abc import Iterator
from typing import Any

from rich.table import Table

from ... import wire
from ...checkpoint import load_checkpoint
from .driver import stats_replies
from .run_state import MeshAddress
from .session import open_client

RATE_WINDOW_S = 5.0  # rounds per second: over the rounds closed in the last this-many seconds
RECENT_ROUNDS = 5  # rounds listed with their missing senders


class MeshObserver:
    """Observes mesh ``mesh`` of ``expected_nodes`` node agents through ``session``."""

    def __init__(self, session: Any, mesh: str, expected_nodes: int, expected_emulators: int = 1) -> None:
        self.session, self.mesh, self.expected_nodes = session, mesh, int(expected_nodes)
        self.expected_emulators = int(expected_emulators)
        self._lock = threading.Condition()  # notified on every round report
        # (monotonic time, RoundFrame) of the last RATE_WINDOW_S seconds (at least RECENT_ROUNDS per shard):
        # bounded by the round rate, however long the observer runs
        self.rounds: collections.deque = collections.deque()
        self.rounds_seen = 0
        self.rounds_rejected = 0
        self._alive_prefix = wire.alive_key(mesh, "", "")[:-2]  # airgnn/<m>/alive

        def on_round(sample: Any) -> None:
            try:
                frame = wire.decode(sample.payload.to_bytes(), expect="round")
            except wire.FrameError:
                with self._lock:
                    self.rounds_rejected += 1
                return
            now = time.monotonic()
            keep = RECENT_ROUNDS * max(1, self.expected_emulators)
            with self._lock:
                self.rounds.append((now, frame))
                while len(self.rounds) > keep and now - self.rounds[0][0] > RATE_WINDOW_S:
                    self.rounds.popleft()
                self.rounds_seen += 1
                self._lock.notify_all()

        self._rounds_sub = session.declare_subscriber(wire.key(mesh, "rounds"), on_round)  # referenced: kept alive
        self._started = time.monotonic()

    def wait_rounds(self, count: int, timeout_s: float) -> bool:
        """Wait until ``count`` round reports came in since the observer started (False on timeout)."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self.rounds_seen < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._lock.wait(left)
        return True

    def alive_now(self, timeout_s: float = 3.0) -> dict[str, set]:
        """The liveliness tokens up now (a liveliness query: the router answers for every token it
        knows), by role: node ids, emulator, weights service. Raises :class:`NoReply` when the
        query got no answer within ``timeout_s`` (Zenoh's timeout, not an empty answer)."""
        alive: dict[str, set] = {"node": set(), "emulator": set(), "weights": set()}
        if not self.linked():  # a session without a link answers at once, from nothing: not "nobody"
            raise NoReply(
                "liveliness query of alive/**: no reply (the observer's Zenoh session has no link to the mesh)"
            )
        answered = True
        for reply in self.session.liveliness().get(self._alive_prefix + "/**", timeout=timeout_s):
            if reply.ok is None:  # Zenoh's "Timeout": the router never closed the query
                answered = False
                continue
            parts = str(reply.ok.key_expr)[len(self._alive_prefix) + 1 :].split("/")
            if len(parts) == 2 and parts[0] in alive:
                alive[parts[0]].add(int(parts[1]) if parts[1].isdigit() else parts[1])
        if not answered:
            raise NoReply(f"liveliness query of alive/**: no reply in {timeout_s:g} s")
        if not self.linked():  # the link went during the query: what came is not the mesh's answer
            raise NoReply("liveliness query of alive/**: no reply (the link to the mesh went during the query)")
        return alive

    def linked(self) -> bool:
        """Whether the observer's Zenoh session has a link to a router (or a peer) now: a query can reach the mesh."""
        info = self.session.info
        return bool(list(info.routers_zid()) or list(info.peers_zid()))

    def snapshot(self, timeout_s: float = 3.0) -> dict:
        """The mesh now: liveliness, every process's counters, the recent rounds. Waits at most
        ``timeout_s`` for each query. A query cut off by its timeout is listed in ``no_reply``;
        without a liveliness answer the alive figures are None (unknown), not 0."""
        replies, stats_complete = stats_replies(self.session, self.mesh, timeout_s)
        no_reply = []
        try:
            alive: dict | None = self.alive_now(timeout_s)
        except NoReply as exc:
            alive = None
            no_reply.append(str(exc))
        now = time.monotonic()
        with self._lock:
            reports = list(self.rounds)
            seen, rejected_rounds = self.rounds_seen, self.rounds_rejected
        nodes = {int(r["id"]): r for r in replies if r.get("role") == "node" and isinstance(r.get("id"), int)}
        shards = {int(r.get("shard", 0)): r for r in replies if r.get("role") == "emulator"}
        n_shards = max([self.expected_emulators, *(int(r.get("shards", 1)) for r in shards.values())])
        emulator = shards.get(0, next(iter(shards.values()), None))
        weights = next((r for r in replies if r.get("role") == "weights"), None)
        if not stats_complete:
            no_reply.append(f"stats query of stats/**: no complete reply in {timeout_s:g} s ({len(replies)} answered)")
        elif not replies and alive is None:
            no_reply.append("stats query of stats/**: no reply (the observer's Zenoh session has no link to the mesh)")
        versions = collections.Counter(int(r.get("weights_version") or 0) for r in nodes.values())
        window = min(RATE_WINDOW_S, now - self._started)
        rounds = _closed_rounds(reports, n_shards)  # (time the last shard reported it, round id, shard -> frame)
        recent = [r for r in rounds if now - r[0] <= RATE_WINDOW_S]
        expected = set(range(self.expected_nodes))
        rejected = {f"node-{i}": int(r.get("rejected", 0)) for i, r in sorted(nodes.items())}
        for shard, r in sorted(shards.items()):
            rejected["emulator" if n_shards == 1 else f"emulator-{shard}"] = int(r.get("rejected", 0))
        if weights is not None:
            rejected["weights"] = int(weights.get("rejected", 0))
        return {
            "mesh": self.mesh,
            "expected_nodes": self.expected_nodes,
            "alive_nodes": None if alive is None else len(alive["node"] & expected),
            "not_alive": None if alive is None else sorted(expected - alive["node"]),
            "emulator_alive": None if alive is None else bool(alive["emulator"]),
            "weights_service_alive": None if alive is None else bool(alive["weights"]),
            "no_reply": no_reply,
            "served_weights_version": None if weights is None else int(weights.get("version", 0)),
            "weights_versions": {str(v): n for v, n in sorted(versions.items())},  # version -> nodes on it
            "node_weights_version": {str(i): int(r.get("weights_version") or 0) for i, r in sorted(nodes.items())},
            "nodes_answering_stats": len(nodes),
            "rounds_per_s": len(recent) / window if window > 0 else 0.0,
            "rounds_observed": seen // n_shards,  # reports seen since the observer started, per shard
            "recent_rounds": [_round_entry(rid, frames) for _, rid, frames in rounds[-RECENT_ROUNDS:]],
            "open_rounds": None if not shards else sum(int(r.get("open_rounds", 0)) for r in shards.values()),
            "topology_version": None if emulator is None else int(emulator.get("topology_version", 0)),
            "expected_emulators": n_shards,
            "emulators_alive": None if alive is None else sorted(i for i in alive["emulator"] if isinstance(i, int)),
            "emulators": [
                {
                    "shard": shard,
                    "alive": None if alive is None else shard in alive["emulator"],
                    "open_rounds": int(shards[shard].get("open_rounds", 0)) if shard in shards else None,
                    "rounds": int(shards[shard].get("rounds", 0)) if shard in shards else None,
                    "nodes": len(shards[shard].get("owned", ())) if shard in shards else None,
                }
                for shard in range(n_shards)
            ],
            "rejected": rejected,
            "rejected_total": sum(rejected.values()) + rejected_rounds,
        }


def _closed_rounds(reports: list, n_shards: int) -> list:
    """(time, round id, shard -> RoundFrame) of every round all ``n_shards`` reported, in the
    order they closed (the time of the last shard's report)."""
    by_round: dict = {}
    closed = []
    for t, f in reports:
        frames = by_round.setdefault(f.round_id, {})
        frames[f.shard] = f
        if len(frames) == n_shards:
            closed.append((t, f.round_id, frames))
    return closed


def _round_entry(rid: tuple, frames: dict) -> dict:
    missing = sorted(set().union(*(f.missing for f in frames.values())))
    entry = {"inference": rid[0], "layer": rid[1], "shift": rid[2], "missing": missing}
    if len({f.missing for f in frames.values()}) > 1:
        entry["shards_missing"] = {str(s): list(f.missing) for s, f in sorted(frames.items())}
    return entry


class NoReply(TimeoutError):
    """A query of the mesh that Zenoh ended with its timeout: nothing can be said from it."""


@contextlib.contextmanager
def observe(address: MeshAddress, run_dir: str) -> Iterator[MeshObserver]:
    """A :class:`MeshObserver` of the mesh at ``address`` on its own session (closed on exit);
    it expects the mesh's node count (its state's, else the graph size of ``run_dir``'s
    checkpoint, read before any network wait) and its emulator shards (the state's, else 1)."""
    expected = int(address.state.get("nodes") or load_checkpoint(run_dir).graph.n_nodes)
    with open_client(address.endpoint, address.zenoh_config) as session:
        yield MeshObserver(session, address.mesh, expected, int(address.state.get("emulators") or 1))


def status_table(s: dict) -> Any:
    """A rich renderable of one :meth:`MeshObserver.snapshot`."""

    up = "[green]up[/]"
    down = "[red]down[/]"
    t = Table(title=f"mesh '{s['mesh']}'", show_header=False, box=None, pad_edge=False)
    t.add_column(style="bold")
    t.add_column()
    missing = s["not_alive"]
    unknown = f"[yellow]{s['no_reply'][0]}[/]" if s.get("no_reply") else "[yellow]unknown[/]"
    t.add_row(
        "node agents",
        (
            unknown
            if s["alive_nodes"] is None
            else f"{s['alive_nodes']} / {s['expected_nodes']} alive"
            + (f"  (not alive: {_ids(missing)})" if missing else "")
        )
        + f"; {s['nodes_answering_stats']} answer stats",
    )
    if s.get("expected_emulators", 1) > 1:
        if s["emulators_alive"] is None:
            t.add_row("emulator shards", unknown)
        else:
            shards = ", ".join(
                f"{e['shard']} {'up' if e['alive'] else 'down'}" + (f" ({e['nodes']} nodes)" if e["nodes"] else "")
                for e in s["emulators"]
            )
            ok = len(s["emulators_alive"]) == s["expected_emulators"]
            t.add_row(
                "emulator shards",
                f"{'[green]' if ok else '[red]'}{len(s['emulators_alive'])}/{s['expected_emulators']} up[/]: {shards}",
            )
    else:
        t.add_row("emulator", unknown if s["emulator_alive"] is None else up if s["emulator_alive"] else down)
    served = s["served_weights_version"]
    alive_w = s["weights_service_alive"]
    t.add_row(
        "weights service",
        (unknown if alive_w is None else up if alive_w else down) + (f", serves v{served}" if served else ""),
    )
    spread = ", ".join(f"v{v}: {n} nodes" for v, n in s["weights_versions"].items()) or "-"
    t.add_row("weights versions", spread)
    t.add_row("rounds", f"{s['rounds_per_s']:.1f}/s over the last {RATE_WINDOW_S:g} s; {s['rounds_observed']} observed")
    t.add_row("open rounds", "-" if s["open_rounds"] is None else str(s["open_rounds"]))
    for r in s["recent_rounds"]:
        t.add_row(
            f"  inference {r['inference']} l{r['layer']} k{r['shift']}",
            (f"missing {_ids(r['missing'])}" if r["missing"] else "no sender missing")
            + (" (shards differ)" if "shards_missing" in r else ""),
        )
    for line in s.get("no_reply", []):
        t.add_row("no reply", f"[yellow]{line}[/]")
    bad = {p: n for p, n in s["rejected"].items() if n}
    t.add_row(
        "rejected frames",
        f"{s['rejected_total']} in total" + (": " + ", ".join(f"{p} {n}" for p, n in bad.items()) if bad else ""),
    )
    return t


def _ids(ids: list) -> str:
    """``[1, 2, 3, 7]`` -> ``"1-3, 7"``."""
    out, run = [], []
    for i in sorted(ids):
        if run and i == run[-1] + 1:
            run.append(i)
            continue
        if run:
            out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
        run = [i]
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ", ".join(out)
