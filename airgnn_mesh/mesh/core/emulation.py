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
realization is keyed by (seed, inference, layer, shift) and the receiver block, drawn per
sample and applied block by block in bounded chunks by :func:`airgnn_mesh.round_channel.shift_rows`
-- the very function the centralized reference shifts with -- so there is no second copy of
the channel math (paper eq. 2-5; docs/design.md, "The channel, defined once").

Shapes: each TxFrame carries (B, F); the emulator stacks them into x (B, N, F), computes the
rows y_i = [S_air x]_i + n_i, (N, B, F), and sends receiver i its row. :func:`apply_round`
computes the rows of any subset of receivers (a shard of the emulator), bitwise those of the
whole round.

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
from typing import Any

import numpy as np

from ... import channel as ch
from ... import round_channel as rc
from ...graph import Graph
from ...wire import MAX_NODES, RoundFrame, RxFrame, TopologyFrame, TxFrame
from .admission import ADMIT, LATE, TxAdmission

MAX_OPEN_ROUNDS = 4096
PREFETCH_MIN_VALUES = 32768  # B x N x F below this: draw at close (a thread hand-off costs more)
PREFETCH_MAX_BYTES = (
    128 * 2**20
)  # realizations drawn ahead and not yet used, at most (a larger round: at close, in chunks)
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
        self.shard = 0  # the shard id in the round reports (a ShardCore's own; 0 with one emulator)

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
        if graph.n_groups != 1:
            raise ValueError("a topology is one graph: its node_group must have one group")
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
            for later in self.admission.superseded(rid, self.rounds):  # opened by frames ahead of their time
                if getattr(self.rounds[later], "bundles", None):
                    continue  # a peer shard's bundle is in it: that shard's nodes reached it (a shard late here)
                self.admission.drop(len(self.rounds.pop(later).values))
            rnd = self._open(rid, tuple(frame.values.shape), now)
            if rnd is None:
                return []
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

    def _open(self, rid: tuple[int, int, int], shape: tuple[int, int], now: float) -> Round | None:
        """Open round ``rid`` for frames of ``shape`` (None, counted rejected, past MAX_OPEN_ROUNDS)."""
        if len(self.rounds) >= MAX_OPEN_ROUNDS:
            self.counters["rejected"] += 1
            return None
        n = self.topology.graph.n_nodes
        rnd = Round(
            rid,
            now + self.deadline_s,
            shape,
            topology=self.topology,
            pending={i for i in self.alive if i < n} - self.suspect,
            opened=now,
        )
        self.rounds[rid] = rnd
        if self.draws is not None:
            self.draws.opened(rnd.topology, rid, rnd.shape)
        return rnd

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
        drawn = None if self.draws is None else self.draws.take(rnd.topology, rnd.round_id, rnd.shape)
        values = self._signal(rnd)
        rows, missing = self._rows(rnd, values, drawn)  # rows[i]: node i's rx (B, F)
        self.counters["rounds"] += 1
        self.counters["missing"] += len(missing)
        receivers = sorted((self.alive | set(values)) & self._receivers(rnd))
        inf, layer, shift = rnd.round_id
        if self.counters["rounds"] >= WARM_ROUNDS:  # timing figures skip the first rounds
            self.counters["apply_s"] += time.perf_counter() - t0  # draw + channel.apply
        if self.report_rounds:
            self.reports.append(
                RoundFrame(
                    inf, layer, shift, rnd.topology.version, missing, tuple(sorted(rnd.weights_versions)), self.shard
                )
            )
        if len(receivers) < len(self._receivers(rnd)):
            self._keep_unheard(rnd.round_id, rnd.topology.version, rows, missing, set(receivers), self._receivers(rnd))
        return [RxFrame(inf, layer, shift, i, rnd.topology.version, rows[i], missing) for i in receivers]

    def _rows(self, rnd: Round, values: dict, drawn: Any) -> tuple[Any, tuple[int, ...]]:
        """(rows, missing senders): ``rows[i]`` is receiver i's rx (B, F) -- here an (N, B, F)
        array of every receiver (a shard computes its own receivers' rows only)."""
        return apply_round(rnd.topology, rnd.round_id, values, rnd.shape, drawn)

    def _signal(self, rnd: Round) -> dict:
        """The round's transmitted frames, node -> (B, F): what it received (a shard adds the
        frames its peers relayed)."""
        return rnd.values

    def _receivers(self, rnd: Round) -> set:
        """The nodes this core sends rx to (every node of the round's topology; a shard: its own)."""
        return set(range(rnd.topology.graph.n_nodes))

    def _keep_unheard(self, rid: tuple, version: int, rows: Any, missing: tuple, receivers: set, owned: set) -> None:
        n_bytes = rows.nbytes if isinstance(rows, np.ndarray) else sum(r.nbytes for r in rows.values())
        if n_bytes > UNHEARD_MAX_BYTES:
            return
        left_out = owned - receivers
        self.unheard[rid] = (version, rows, missing, left_out, n_bytes)
        self._unheard_bytes += n_bytes
        while len(self.unheard) > UNHEARD_ROUNDS or self._unheard_bytes > UNHEARD_MAX_BYTES:
            self._unheard_bytes -= self.unheard.popitem(last=False)[1][4]

    def _rx_of_closed(self, rid: tuple, node: int) -> list[RxFrame]:
        """The rx of closed round ``rid`` for ``node``, if it was not sent one (else [])."""
        kept = self.unheard.get(rid)
        if kept is None or node not in kept[3]:
            return []
        version, rows, missing, left_out, _ = kept
        left_out.discard(node)
        return [RxFrame(*rid, node, version, rows[node], missing)]


def draw_round(
    topo: Topology, round_id: tuple[int, int, int], shape: tuple[int, int], blocks: Any = None
) -> dict[int, rc.BlockDraw]:
    """Round ``round_id``'s whole realization, block by block (:func:`airgnn_mesh.round_channel.draw_blocks`
    with key (seed, *round_id)), per sample, for frames of ``shape`` (B, F); ``blocks``: only
    these receiver blocks (an emulator shard's). It depends on the key and shape only, never on
    the transmitted values, so it can be drawn before the round's frames arrive."""
    b, f = shape
    return rc.draw_blocks(topo.graph, topo.channel, (topo.seed, *round_id), b, f, per_sample=True, blocks=blocks)


def round_bytes(topo: Topology, shape: tuple[int, int]) -> int:
    """Bytes of one round's whole realization (gains B x E x Fg, noise B x N x F; float64)."""
    b, f = shape
    fg = f if topo.channel.fading_block == "feature" else 1
    return 8 * (b * topo.graph.n_nodes * f + b * topo.graph.n_edges * fg)


class RoundDraws:
    """Draws large rounds' realizations ahead, on the ``executor`` it is given.

    A round's realization depends on its key and shape only (:func:`draw_round`), so it can be
    drawn before its frames arrive. When round (i, l, k) closes, the next round of inference i
    -- (i, l, k+1), else (i, l+1, 0), with the shape that round had in an earlier inference --
    is drawn while the nodes compute what they will send in it; a round that nobody predicted
    is drawn from its first frame on. ``take`` at close returns the very blocks
    :func:`draw_round` would give, or None: the round is then drawn at close, in chunks, by
    :func:`apply_round` (a guess that turns out wrong is dropped, never used), so results do
    not depend on this. numpy's generators and ufuncs release the GIL on large arrays, so the
    draw runs beside the loop that decodes frames.

    Rounds of fewer than ``min_values`` values (B x N x F) are drawn at close on the caller's
    thread (a hand-off costs more than such a draw); at most ``max_bytes`` of realizations are
    held ahead (the oldest guess is dropped first; a round larger than that is never drawn
    whole, so this is the emulator's memory ceiling for draws ahead), and a guess not used
    within ``stale_after`` closed rounds (its inference was abandoned, or the topology
    changed) is dropped.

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
        blocks: Any = None,
    ) -> None:
        """``blocks``: draw only these receiver blocks (an emulator shard's; None: every block)."""
        self.executor = executor
        self.blocks = None if blocks is None else sorted(int(b) for b in blocks)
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
        n_bytes = round_bytes(topo, shape)
        if n_bytes > self.max_bytes:  # too large to hold whole: drawn at close, in chunks
            return
        while self.pending and sum(p[1] for p in self.pending.values()) + n_bytes > self.max_bytes:
            self._drop(next(iter(self.pending)))  # the oldest: likely a guess gone stale
        self.pending[key] = (self.executor.submit(draw_round, topo, round_id, shape, self.blocks), n_bytes, self.closed)

    def _drop(self, key: tuple) -> None:
        self.pending.pop(key)[0].cancel()
        self.counters["draws_wasted"] += 1

    def opened(self, topo: Topology, round_id: tuple[int, int, int], shape: tuple[int, int]) -> None:
        """Round ``round_id`` got its first frame, of ``shape``."""
        if round_id[1:] in self.layout or len(self.layout) < LAYOUT_MAX:
            self.layout[round_id[1:]] = shape
        self._submit(topo, round_id, shape)

    def take(
        self, topo: Topology, round_id: tuple[int, int, int], shape: tuple[int, int]
    ) -> dict[int, rc.BlockDraw] | None:
        """The realization of a closing round drawn ahead (None: draw it at close, in chunks);
        starts drawing the round predicted to come next."""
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
            return None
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
    drawn: dict[int, rc.BlockDraw] | None = None,
    receivers: Any = None,
    senders: Any = None,
    rms: np.ndarray | None = None,
    max_values: int = rc.CHUNK_VALUES,
) -> tuple[np.ndarray, tuple[int, ...]]:
    """The rx rows of one round, (R, B, F), from the senders' frames ``values`` (node -> (B, F)).

    The round's realization is keyed by (seed, *round_id) and each receiver's block, drawn per
    sample (``drawn``: the blocks drawn ahead by :func:`draw_round`), applied in chunks of at
    most ``max_values`` per-edge values; senders that did not transmit are silent (zeros, also
    in rms(x)). Returns (rows, missing senders).

    For a shard of the emulator: ``receivers`` (sorted node ids; default every node) are the
    rows to compute, ``senders`` the nodes whose frames this process expects (default every
    node: ``missing`` is those of them that sent nothing), ``rms`` (B, 1, F) the round's
    rms(x) over all N nodes, :func:`airgnn_mesh.round_channel.rms_of` of every block's
    :func:`airgnn_mesh.round_channel.block_power` (default: from ``values``, which must then
    hold every sender). The rows are bitwise those of the whole round (module doc of
    :mod:`airgnn_mesh.round_channel`).
    """
    n = topo.graph.n_nodes
    x, missing = frames_to_signal(values, shape, n, senders)
    rows = rc.shift_rows(x, topo.graph, topo.channel, (topo.seed, *round_id), receivers, rms, True, max_values, drawn)
    return rows, missing


def frames_to_signal(
    values: dict, shape: tuple[int, int], n_nodes: int, senders: Any = None
) -> tuple[np.ndarray, tuple[int, ...]]:
    """x (B, N, F) from the frames ``values`` (node -> (B, F); zeros for the others) and the
    senders of ``senders`` (default: every node) that sent nothing."""
    b, f = shape
    if len(values) == n_nodes:  # every sender: one concatenation, (B, N F) -> (B, N, F)
        x = np.concatenate([values[i] for i in range(n_nodes)], axis=1).reshape(b, n_nodes, f)
        return x, ()
    x = np.zeros((b, n_nodes, f))  # (B, N, F)
    for i, v in values.items():
        x[:, i, :] = v
    expected = range(n_nodes) if senders is None else sorted(int(i) for i in senders)
    return x, tuple(i for i in expected if i not in values)
