"""The channel emulator's logic without I/O: collect a round's transmissions, apply the channel.

A round (inference, layer, shift) opens with its first TxFrame and closes when every expected
sender -- a node of the topology that is alive (liveliness) -- has transmitted, or at its
deadline (``deadline_s`` after opening). Senders that sent nothing contribute nothing
(``tx_mask``, also not to rms(x)) and are listed in every RxFrame's ``missing``. A sender
that missed a round's deadline while alive (hung, or too slow) becomes *suspect*: later
rounds do not wait for it (they would each cost a full deadline) until a transmission of it
arrives again, late or not, or it rejoins; a suspect's frame that arrives while a round is
open still counts. A round's rx goes to the nodes alive or heard in it; a node that was
neither (its liveliness token was still on its way when the round closed -- right after it
joined) and whose frame then arrives late is sent that round's rx, with itself missing, so it
goes on instead of stalling for a round that is over. The round's
realization is drawn from ``channel.round_rng(seed, inference, layer, shift)`` per sample
and applied with ``channel.apply`` -- the very functions the centralized model uses
(``filters.keyed_realizations``), so there is no second copy of the channel math
(paper eq. 2-5; DESIGN.md "The channel, defined once").

Shapes: each TxFrame carries (B, F); the emulator stacks them into x (B, N, F), computes
y = S_air x + n (B, N, F) and sends receiver i its row y[:, i, :].

No I/O and no threads of its own: time comes in as ``now``; a TopologyFrame's channel (a
dict) is turned into a ChannelConfig by the ``parse_channel`` its caller hands the core;
:class:`RoundDraws` draws ahead on an executor its caller owns (the emulator service).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field

import numpy as np

from ... import channel as ch
from ...graph import Graph
from ...wire import MAX_NODES, RoundFrame, RxFrame, TopologyFrame, TxFrame
from .admission import ADMIT, LATE, TxAdmission

MAX_OPEN_ROUNDS = 4096
PREFETCH_MIN_VALUES = 32768  # B x N x F below this: draw at close (a thread hand-off costs more)
PREFETCH_MAX_BYTES = 512 * 2**20  # realizations drawn ahead and not yet used, at most
LAYOUT_MAX = 1024  # (layer, shift) -> shape entries RoundDraws remembers (bogus round ids cannot grow it)
UNHEARD_ROUNDS = 64  # closed rounds whose rx rows are kept for nodes they were not sent to
UNHEARD_MAX_BYTES = 64 * 2**20  # and at most this many bytes of those rows
WARM_ROUNDS = 3  # rounds not counted in the timing counters


@dataclass
class Round:
    """One open round: values received so far (node -> (B, F)) and its deadline."""

    round_id: tuple[int, int, int]
    deadline: float
    shape: tuple[int, int]
    values: dict = field(default_factory=dict)
    topology: Topology = None
    pending: set = field(default_factory=set)  # expected senders (alive, in the topology) not heard yet
    opened: float = 0.0  # ``now`` of its first tx
    weights_versions: set = field(default_factory=set)  # of the frames received


@dataclass(frozen=True)
class Topology:
    """Graph + channel + seed of the rounds opened while it is current; ``version`` >= 1."""

    version: int
    graph: Graph
    channel: ch.ChannelConfig
    seed: int


class EmulatorCore:
    """Round collection and channel application (no I/O: time comes in as ``now``).

    Its methods update the core in place and return the rx frames to send.
    """

    def __init__(
        self,
        topology: Topology,
        deadline_s: float = 1.0,
        alive: set | None = None,
        report_rounds: bool = False,
        draws: RoundDraws | None = None,
        parse_channel: Callable[[dict], ch.ChannelConfig] | None = None,
    ) -> None:
        """``report_rounds``: keep a RoundFrame per closed round in :attr:`reports` (the caller
        drains them); ``draws``: large rounds' realizations are drawn ahead on its executor;
        ``parse_channel``: a TopologyFrame's channel dict -> ChannelConfig (raising ValueError
        naming a bad value; e.g. ``airgnn_mesh.config.channel_from_dict``). Without it, a
        topology that brings a channel is refused (one that keeps the current channel is not)."""
        self.topology = topology
        self.parse_channel = parse_channel
        self.deadline_s = float(deadline_s)
        self.alive: set[int] = set(range(topology.graph.n_nodes)) if alive is None else set(alive)
        self.suspect: set[int] = set()  # alive senders that missed a deadline and have not sent since
        self.report_rounds = report_rounds
        self.reports: list[RoundFrame] = []  # with report_rounds: one per closed round, drained by the caller
        self.rounds: dict[tuple, Round] = {}
        self.admission = TxAdmission(hold_s=deadline_s)  # replays and frames ahead of their time: dropped
        # round id -> (topology version, rows (N, B, F), missing, nodes not sent to): see the module doc
        self.unheard: OrderedDict = OrderedDict()
        self._unheard_bytes = 0
        self.counters = {
            "rejected": 0,
            "late": 0,
            "rounds": 0,
            "missing": 0,
            "max_inference": -1,
            "collect_s": 0.0,
            "apply_s": 0.0,
        }
        self.draws = draws  # set: large rounds are drawn ahead, while they collect

    def warm_up(self) -> None:
        """Apply the channel once on zeros (imports, caches), so the first real round is not slow."""
        g = self.topology.graph
        apply_round(self.topology, (0, 0, 0), {i: np.zeros((1, 1)) for i in range(g.n_nodes)}, (1, 1))

    # ---- events -----------------------------------------------------------------------
    def set_topology(self, frame: TopologyFrame) -> None:
        """Adopt a newer topology for rounds opened from now on (ValueError if invalid)."""
        if frame.version <= self.topology.version:
            raise ValueError(f"topology version {frame.version} is not newer than {self.topology.version}")
        graph = Graph.from_arrays(frame.graph)
        if graph.n_nodes > MAX_NODES:
            raise ValueError(f"topology has {graph.n_nodes} nodes, more than the wire's {MAX_NODES}")
        if frame.channel is not None and self.parse_channel is None:
            raise ValueError("this emulator takes no channel in a topology (it was given no channel parser)")
        cfg = self.topology.channel if frame.channel is None else self.parse_channel(frame.channel)
        seed = self.topology.seed if frame.seed is None else int(frame.seed)
        ch.link_scale(graph, cfg)  # fails early on path loss without positions
        self.topology = Topology(frame.version, graph, cfg, seed)

    def on_alive(self, node: int, alive: bool, now: float) -> list[RxFrame]:
        """Liveliness change of a node; a death can complete rounds waiting for it."""
        self.suspect.discard(node)
        if alive:
            self.alive.add(node)
            return []
        self.alive.discard(node)
        for rnd in self.rounds.values():
            rnd.pending.discard(node)
        return self._close_complete()

    def on_input(self, inference: int, node: int, now: float) -> list[RxFrame]:
        """The driver sent ``node`` its input of ``inference`` (seen on ``in/<node>``); frames
        of that node held for it (:mod:`airgnn_mesh.mesh.core.admission`) are taken now."""
        if not 0 <= node < self.topology.graph.n_nodes:
            return []
        out: list[RxFrame] = []
        for frame in self.admission.on_input(inference, node):
            out.extend(self.on_tx(frame, now))
        return out

    def on_tx(self, frame: TxFrame, now: float) -> list[RxFrame]:
        """One node's transmission. Returns the rx frames of the rounds it completed."""
        rid = frame.round_id
        if frame.node >= self.topology.graph.n_nodes:
            self.counters["rejected"] += 1
            return []
        verdict = self.admission.check(frame, self.rounds, now)
        if verdict == LATE:
            self.suspect.discard(frame.node)  # it is back
            self.counters["late"] += 1
            return self._rx_of_closed(rid, frame.node)
        if verdict != ADMIT:
            return []  # held for its input, or dropped (replayed, ahead of its time): counted there
        self.suspect.discard(frame.node)  # it transmits again: wait for it in rounds opened from now
        rnd = self.rounds.get(rid)
        if rnd is None:
            if len(self.rounds) >= MAX_OPEN_ROUNDS:
                self.counters["rejected"] += 1
                return []
            for later in self.admission.superseded(rid, self.rounds):  # opened by frames ahead of their time
                self.admission.drop(len(self.rounds.pop(later).values))
            n = self.topology.graph.n_nodes
            rnd = Round(
                rid,
                now + self.deadline_s,
                tuple(frame.values.shape),
                topology=self.topology,
                pending={i for i in self.alive if i < n} - self.suspect,
                opened=now,
            )
            self.rounds[rid] = rnd
            if self.draws is not None:
                self.draws.opened(rnd.topology, rid, rnd.shape)
        if (
            frame.node >= rnd.topology.graph.n_nodes
            or frame.node in rnd.values
            or tuple(frame.values.shape) != rnd.shape
        ):
            self.counters["rejected"] += 1
            return []
        rnd.values[frame.node] = frame.values
        rnd.weights_versions.add(int(frame.weights_version))
        rnd.pending.discard(frame.node)
        self.counters["max_inference"] = max(self.counters["max_inference"], frame.inference)
        if self._complete(rnd):
            if self.counters["rounds"] >= WARM_ROUNDS:
                self.counters["collect_s"] += now - rnd.opened  # first tx -> last tx of the round
            return self._close(rnd)
        return []

    def expire(self, now: float) -> list[RxFrame]:
        """Close every round past its deadline (late senders count as missing)."""
        self.admission.expire(now)
        out: list[RxFrame] = []
        for rnd in [r for r in self.rounds.values() if r.deadline <= now]:
            self.suspect |= rnd.pending  # alive (the dead leave pending) but silent past the deadline
            out.extend(self._close(rnd))
        return out

    def next_deadline(self) -> float | None:
        return min((r.deadline for r in self.rounds.values()), default=None)

    # ---- internals ------------------------------------------------------------------------
    @staticmethod
    def _complete(rnd: Round) -> bool:
        return not rnd.pending

    def _close_complete(self) -> list[RxFrame]:
        out: list[RxFrame] = []
        for rnd in [r for r in self.rounds.values() if self._complete(r)]:
            out.extend(self._close(rnd))
        return out

    def _close(self, rnd: Round) -> list[RxFrame]:
        del self.rounds[rnd.round_id]
        self.admission.closed_round(rnd.round_id, rnd.values)
        t0 = time.perf_counter()
        real = None if self.draws is None else self.draws.take(rnd.topology, rnd.round_id, rnd.shape)
        y, missing = apply_round(rnd.topology, rnd.round_id, rnd.values, rnd.shape, real)
        self.counters["rounds"] += 1
        self.counters["missing"] += len(missing)
        receivers = sorted((self.alive | set(rnd.values)) & set(range(rnd.topology.graph.n_nodes)))
        inf, layer, shift = rnd.round_id
        rows = np.ascontiguousarray(y.transpose(1, 0, 2))  # (N, B, F): each receiver's frame contiguous
        if self.counters["rounds"] >= WARM_ROUNDS:  # timing figures skip the first rounds
            self.counters["apply_s"] += time.perf_counter() - t0  # draw + channel.apply
        if self.report_rounds:
            self.reports.append(
                RoundFrame(inf, layer, shift, rnd.topology.version, missing, tuple(sorted(rnd.weights_versions)))
            )
        if len(receivers) < rnd.topology.graph.n_nodes:
            self._keep_unheard(rnd.round_id, rnd.topology.version, rows, missing, set(receivers))
        return [RxFrame(inf, layer, shift, i, rnd.topology.version, rows[i], missing) for i in receivers]

    def _keep_unheard(self, rid: tuple, version: int, rows: np.ndarray, missing: tuple, receivers: set) -> None:
        if rows.nbytes > UNHEARD_MAX_BYTES:
            return
        left_out = set(range(rows.shape[0])) - receivers
        self.unheard[rid] = (version, rows, missing, left_out)
        self._unheard_bytes += rows.nbytes
        while len(self.unheard) > UNHEARD_ROUNDS or self._unheard_bytes > UNHEARD_MAX_BYTES:
            self._unheard_bytes -= self.unheard.popitem(last=False)[1][1].nbytes

    def _rx_of_closed(self, rid: tuple, node: int) -> list[RxFrame]:
        """The rx of closed round ``rid`` for ``node``, if it was not sent one (else [])."""
        kept = self.unheard.get(rid)
        if kept is None or node not in kept[3]:
            return []
        version, rows, missing, left_out = kept
        left_out.discard(node)
        return [RxFrame(*rid, node, version, rows[node], missing)]


def draw_round(topo: Topology, round_id: tuple[int, int, int], shape: tuple[int, int]) -> ch.Realization:
    """Round ``round_id``'s realization: ``draw_realization(round_rng(seed, *round_id))``, per
    sample, for frames of ``shape`` (B, F). It depends on the key and shape only, never on
    the transmitted values, so it can be drawn before the round's frames arrive."""
    b, f = shape
    return ch.draw_realization(ch.round_rng(topo.seed, *round_id), topo.graph, topo.channel, b, f, per_sample=True)


class RoundDraws:
    """Draws large rounds' realizations ahead, on the ``executor`` it is given.

    A round's realization depends on its key and shape only (:func:`draw_round`), so it can be
    drawn before its frames arrive. When round (i, l, k) closes, the next round of inference i
    -- (i, l, k+1), else (i, l+1, 0), with the shape that round had in an earlier inference --
    is drawn while the nodes compute what they will send in it; a round that nobody predicted
    is drawn from its first frame on. ``take`` at close returns the very realization
    :func:`draw_round` would give (a guess that turns out wrong is dropped, never used), so
    results do not depend on this. numpy's generators and ufuncs release the GIL on large
    arrays, so the draw runs beside the loop that decodes frames.

    Rounds of fewer than ``min_values`` values (B x N x F) are drawn at close on the caller's
    thread (a hand-off costs more than such a draw); at most ``max_bytes`` of realizations are
    held ahead (the oldest guess is dropped first), and a guess not used within ``stale_after``
    closed rounds (its inference was abandoned, or the topology changed) is dropped.

    The executor (one worker is enough: the draws of a round are one numpy call chain) is the
    caller's: it is started and shut down by whoever runs the emulator (the emulator service);
    :meth:`close` only cancels the draws still pending.
    """

    def __init__(
        self,
        executor: Executor,
        min_values: int = PREFETCH_MIN_VALUES,
        max_bytes: int = PREFETCH_MAX_BYTES,
        stale_after: int = 64,
    ) -> None:
        self.executor = executor
        self.min_values = int(min_values)
        self.max_bytes = int(max_bytes)
        self.stale_after = int(stale_after)
        self.closed = 0  # rounds taken so far
        # (topology version, round id, shape) -> (draw, bytes, self.closed when submitted)
        self.pending: dict[tuple, tuple[Future, int, int]] = {}
        self.layout: dict[tuple[int, int], tuple[int, int]] = {}  # (layer, shift) -> shape last seen
        self.counters = {"drawn_ahead": 0, "drawn_at_close": 0, "draws_wasted": 0}

    def _submit(self, topo: Topology, round_id: tuple[int, int, int], shape: tuple[int, int]) -> None:
        b, f = shape
        n_values = b * topo.graph.n_nodes * f
        key = (topo.version, round_id, shape)
        if n_values < self.min_values or key in self.pending:
            return
        fg = f if topo.channel.fading_block == "feature" else 1
        n_bytes = 8 * (n_values + b * topo.graph.n_edges * fg)
        if n_bytes > self.max_bytes:
            return
        while self.pending and sum(p[1] for p in self.pending.values()) + n_bytes > self.max_bytes:
            self._drop(next(iter(self.pending)))  # the oldest: likely a guess gone stale
        self.pending[key] = (self.executor.submit(draw_round, topo, round_id, shape), n_bytes, self.closed)

    def _drop(self, key: tuple) -> None:
        self.pending.pop(key)[0].cancel()
        self.counters["draws_wasted"] += 1

    def opened(self, topo: Topology, round_id: tuple[int, int, int], shape: tuple[int, int]) -> None:
        """Round ``round_id`` got its first frame, of ``shape``."""
        if round_id[1:] in self.layout or len(self.layout) < LAYOUT_MAX:
            self.layout[round_id[1:]] = shape
        self._submit(topo, round_id, shape)

    def take(self, topo: Topology, round_id: tuple[int, int, int], shape: tuple[int, int]) -> ch.Realization:
        """The realization of a closing round; starts drawing the round predicted to come next."""
        got = self.pending.pop((topo.version, round_id, shape), None)
        self.closed += 1
        for key, (_, _, since) in list(self.pending.items()):
            if key[1] == round_id or self.closed - since > self.stale_after:  # a wrong shape, or unused
                self._drop(key)
        inf, layer, shift = round_id
        nxt = next((ls for ls in ((layer, shift + 1), (layer + 1, 0)) if ls in self.layout), None)
        if nxt is not None:
            self._submit(topo, (inf, *nxt), self.layout[nxt])
        if got is None:
            self.counters["drawn_at_close"] += 1
            return draw_round(topo, round_id, shape)
        self.counters["drawn_ahead"] += 1
        return got[0].result(timeout=60.0)  # CPU only, no I/O: 60 s would mean a broken worker

    def close(self) -> None:
        """Cancel the draws not started yet and forget every pending one (the executor stays up)."""
        for fut, _, _ in self.pending.values():
            fut.cancel()
        self.pending.clear()


def apply_round(
    topo: Topology,
    round_id: tuple[int, int, int],
    values: dict,
    shape: tuple[int, int],
    realization: ch.Realization | None = None,
) -> tuple[np.ndarray, tuple[int, ...]]:
    """y (B, N, F) of one round from the senders' frames ``values`` (node -> (B, F)).

    Draws ``round_rng(seed, *round_id)`` per sample (:func:`draw_round`, unless the round's
    ``realization`` was drawn ahead) and calls ``channel.apply`` with the senders that did not
    transmit silenced (tx_mask). Returns (y, missing senders).
    """
    graph = topo.graph
    b, f = shape
    n = graph.n_nodes
    if len(values) == n:  # every sender: one concatenation, (B, N F) -> (B, N, F)
        x = np.concatenate([values[i] for i in range(n)], axis=1).reshape(b, n, f)
        missing: tuple = ()
    else:
        x = np.zeros((b, n, f))  # (B, N, F)
        for i, v in values.items():
            x[:, i, :] = v
        missing = tuple(i for i in range(n) if i not in values)
    mask = None
    if missing:
        mask = np.ones(n)
        mask[list(missing)] = 0.0
    real = draw_round(topo, round_id, shape) if realization is None else realization
    return ch.apply(x, real, graph, mask), missing
