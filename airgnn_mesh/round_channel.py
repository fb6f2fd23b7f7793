"""A mesh round's channel, drawn and applied by receiver block in bounded chunks (numpy).

What the channel emulator -- whole, or one shard of it -- and the centralized reference
compute for round (inference i, layer l, shift k) of a run with channel seed s: the rows
``y_i = [S_air x]_i + n_i`` (eq. 5; the model and its conventions are
:mod:`airgnn_mesh.channel`'s, this module only says how the round's realization is keyed,
cut and streamed).

Receiver blocks
---------------
The nodes are cut into canonical blocks of :data:`BLOCK_NODES` consecutive ids (block b:
nodes ``b * 256 .. min(N, (b + 1) * 256) - 1``); a block's in-edges are one contiguous run of
the canonical (receiver, sender) edge order. Block b of round (s, i, l, k) draws from its own
generator :func:`block_rng`: block 0 from the round's key ``channel.round_rng(s, i, l, k)``,
block b >= 1 from ``default_rng([s, i, l, k, b])``. In each block's stream come first the raw
fading of its in-edges, shape (D, E_b, Fg) in C order (sample-major, edges in canonical
order; D = B per sample, 1 per batch; Fg = 1 ``frame``, F ``feature``), then the noise of its
receivers, (B, R_b, F): the order of :func:`airgnn_mesh.channel.draw_realization`, so a graph
of one block (N <= 256: the paper's graphs) draws bitwise what it always drew.

Why blocks and not one stream per round: numpy's Rayleigh and normal samplers consume a
variable number of words per value, so a position in a stream can only be reached by drawing
everything before it. With one stream per round, a shard serving half the receivers would
still draw the whole round; with a stream per block it draws the blocks of its receivers and
nothing else. The realization of an edge depends on the key and on its receiver's block only:
never on which process, chunk or shard draws it.

Reciprocal fading (``h_ij = h_ji``): edge e takes the raw draw of edge
``min(e, reverse(e))``, made in the block of the smaller receiver; a block whose edges take
draws made in an earlier block re-draws that block's raw fading (CPU, not memory).

Signal power
------------
The noise is relative to ``rms(x)`` over all N nodes (per sample and feature). Its sum of
squares is formed canonically: per block ``P_b = sum over the block's nodes of x^2``
(:func:`block_power`), then ``rms = ((P_0 + P_1 + ...) / N) ** 0.5`` with the blocks added in
block order (:func:`rms_of`); for one block that is exactly ``channel.signal_rms``. A process
that holds only some senders (a shard) computes the partials of the blocks whose nodes it
holds and takes the others' from the processes that hold them: the sum is the same, bitwise.

Chunks and the memory ceiling
-----------------------------
:func:`shift_rows` draws and applies one block at a time, its samples in chunks of at most
``max_values`` per-edge values (``dd x E_b x Fg <= max_values``, at least one sample; default
:data:`CHUNK_VALUES`), and the block's noise in chunks of ``dd x R_b x F <= max_values``. A
call holds the frames x and its output, O(N B F), plus O(max_values) of realization and
product; never a whole round's O(|E| B F). Each row is the sum over its own in-edges in
canonical order (:func:`airgnn_mesh.channel.superpose`), so a receiver's row is bitwise the
same whatever the chunking and whichever other receivers are computed with it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import channel as ch

BLOCK_NODES = 256  # receivers per canonical block: the unit of keyed draws (and of a shard's partition)
CHUNK_VALUES = 1 << 21  # default ceiling: per-edge values (float64, 16 MiB) drawn and applied at once
assert ch.DENSE_MAX_NODES <= BLOCK_NODES  # the dense product only ever serves a one-block graph

RoundKey = tuple[int, int, int, int]  # (channel seed, inference, layer, shift)


# ---- blocks and their keys -------------------------------------------------------------------
def n_blocks(n_nodes: int) -> int:
    """Canonical receiver blocks of an N-node graph: ``ceil(N / BLOCK_NODES)``."""
    return -(-int(n_nodes) // BLOCK_NODES)


def block_nodes(block: int, n_nodes: int) -> tuple[int, int]:
    """Node range ``[start, stop)`` of canonical block ``block``."""
    start = int(block) * BLOCK_NODES
    if not 0 <= start < n_nodes:
        raise ValueError(f"block {block} does not exist in a graph of {n_nodes} nodes")
    return start, min(int(n_nodes), start + BLOCK_NODES)


def blocks_of(nodes: Any) -> np.ndarray:
    """The sorted canonical blocks that hold ``nodes`` (int64)."""
    return np.unique(np.asarray(nodes, dtype=np.int64) // BLOCK_NODES)


def block_rng(seed: int, inference: int, layer: int, shift: int, block: int) -> np.random.Generator:
    """The keyed generator of one block of round (inference, layer, shift): block 0 uses the
    round's key (``channel.round_rng``), block b >= 1 ``default_rng([seed, inference, layer, shift, b])``."""
    if int(block) == 0:
        return ch.round_rng(seed, inference, layer, shift)
    for name, value in (("seed", seed), ("inference", inference), ("layer", layer), ("shift", shift), ("block", block)):
        if int(value) < 0:
            raise ValueError(f"round key {name} must be >= 0, got {value!r}")
    return np.random.default_rng([int(seed), int(inference), int(layer), int(shift), int(block)])


# ---- signal power ----------------------------------------------------------------------------
def block_power(x_block: np.ndarray) -> np.ndarray:
    """Sum of squares over one block's nodes, (B, R_b, F) -> (B, F): the canonical partial of rms(x)."""
    xb = np.asarray(x_block, dtype=np.float64)
    return np.add.reduce(xb * xb, axis=1)


def power_partials(x: np.ndarray, blocks: Any = None) -> dict[int, np.ndarray]:
    """``{block: block_power}`` of the frames x (B, N, F) for ``blocks`` (default: every block)."""
    n = x.shape[1]
    blocks = range(n_blocks(n)) if blocks is None else blocks
    out = {}
    for blk in blocks:
        r0, r1 = block_nodes(int(blk), n)
        out[int(blk)] = block_power(x[:, r0:r1, :])
    return out


def rms_of(partials: Mapping[int, np.ndarray], n_nodes: int) -> np.ndarray:
    """rms(x) over all N nodes, (B, 1, F), from every block's :func:`block_power` (added in block order)."""
    total = None
    for blk in range(n_blocks(n_nodes)):
        if blk not in partials:
            raise ValueError(f"signal power of block {blk} is missing (have {sorted(partials)})")
        total = partials[blk] if total is None else total + partials[blk]
    return ((total / n_nodes) ** 0.5)[:, None, :]


# ---- a block's draws -------------------------------------------------------------------------
@dataclass
class BlockDraw:
    """One block's whole realization: effective gains (D, E_b, Fg) of its in-edges, noise (B, R_b, F) or None."""

    gains: np.ndarray
    noise: np.ndarray | None

    @property
    def nbytes(self) -> int:
        return self.gains.nbytes + (0 if self.noise is None else self.noise.nbytes)


class _Stream:
    """The raw draws of one block in stream order: fading rows (D of them), then noise rows."""

    def __init__(self, graph: Any, cfg: ch.ChannelConfig, key: RoundKey, block: int, n_draws: int, n_features: int):
        ptr = graph.receiver_ptr()
        self.r0, self.r1 = block_nodes(block, graph.n_nodes)
        self.e0, self.e1 = int(ptr[self.r0]), int(ptr[self.r1])
        self.cfg, self.n_draws, self.n_features = cfg, n_draws, n_features
        self.fg = n_features if cfg.fading_block == "feature" else 1
        self.scale = ch.link_scale(graph, cfg)[self.e0 : self.e1]
        self.rng = block_rng(*key, block)
        self.fading_drawn = 0

    def fading(self, count: int) -> np.ndarray:
        """The next ``count`` rows of raw fading, (count, E_b, Fg)."""
        if self.fading_drawn + count > self.n_draws:
            raise ValueError("a block's fading is drawn past its D rows")
        self.fading_drawn += count
        return ch.draw_fading(self.rng, self.cfg, self.scale, (count, self.e1 - self.e0, self.fg))

    def noise(self, count: int) -> np.ndarray:
        """The next ``count`` samples of noise, (count, R_b, F); only after all fading rows."""
        if self.fading_drawn != self.n_draws:
            raise ValueError("a block's noise is drawn before its fading")
        return self.rng.standard_normal(size=(count, self.r1 - self.r0, self.n_features))


class _KeyedBlock:
    """Effective gains and noise of one block, drawn from its keyed stream in sample order."""

    def __init__(self, graph: Any, cfg: ch.ChannelConfig, key: RoundKey, block: int, n_draws: int, n_features: int):
        self.cfg = cfg
        self.own = _Stream(graph, cfg, key, block, n_draws, n_features)
        self.shared = None
        self.others: dict[int, _Stream] = {}
        self._batch_gains = None  # D = 1: the one row, reused by every chunk
        if cfg.reciprocal:
            src = graph.reciprocal_index()[self.own.e0 : self.own.e1]  # edge whose raw draw each edge takes
            src_blocks = graph.receivers[src] // BLOCK_NODES
            for bs in np.unique(src_blocks):
                if bs != block:
                    self.others[int(bs)] = _Stream(graph, cfg, key, int(bs), n_draws, n_features)
            streams = {block: self.own, **self.others}
            order = sorted(streams)
            offsets = dict(zip(order, np.cumsum([0] + [streams[b].e1 - streams[b].e0 for b in order])))
            self.shared = (order, streams, np.array([offsets[b] - streams[b].e0 for b in src_blocks]) + src)

    def gains(self, d0: int, d1: int) -> np.ndarray:
        """Effective gains of samples ``[d0, d1)`` (consecutive calls), (d1 - d0, E_b, Fg); D = 1: (1, E_b, Fg)."""
        if self.own.n_draws == 1:
            if self._batch_gains is None:
                self._batch_gains = self._draw(1)
            return self._batch_gains
        return self._draw(d1 - d0)

    def _draw(self, count: int) -> np.ndarray:
        if self.shared is None:
            return ch.effective_gain(self.own.fading(count), self.cfg)
        order, streams, index = self.shared
        raw = np.concatenate([streams[b].fading(count) for b in order], axis=1)
        return ch.effective_gain(raw[:, index, :], self.cfg)

    def noise(self, d0: int, d1: int) -> np.ndarray:
        return self.own.noise(d1 - d0)


class _DrawnBlock:
    """The same interface over a :class:`BlockDraw` drawn beforehand (e.g. ahead of the round)."""

    def __init__(self, draw: BlockDraw):
        self.draw = draw

    def gains(self, d0: int, d1: int) -> np.ndarray:
        g = self.draw.gains
        return g if g.shape[0] == 1 else g[d0:d1]

    def noise(self, d0: int, d1: int) -> np.ndarray:
        return self.draw.noise[d0:d1]


def draw_blocks(
    graph: Any,
    cfg: ch.ChannelConfig,
    key: RoundKey,
    batch: int,
    n_features: int,
    per_sample: bool = True,
    blocks: Any = None,
) -> dict[int, BlockDraw]:
    """The whole realization of ``blocks`` (default: all) of round ``key`` for frames (batch, n_features)."""
    n_draws = batch if per_sample else 1
    noisy = bool(np.any(ch.noise_scale(graph, cfg) > 0))
    out = {}
    for blk in range(n_blocks(graph.n_nodes)) if blocks is None else blocks:
        src = _KeyedBlock(graph, cfg, key, int(blk), n_draws, n_features)
        gains = src.gains(0, n_draws)
        out[int(blk)] = BlockDraw(gains, src.noise(0, batch) if noisy else None)
    return out


def keyed_realization(
    graph: Any, cfg: ch.ChannelConfig, key: RoundKey, batch: int, n_features: int, per_sample: bool = True
) -> ch.Realization:
    """Round ``key``'s whole realization as one :class:`airgnn_mesh.channel.Realization` (its blocks
    joined): gains (D, E, Fg), noise (B, N, F). O(|E| B F): for small graphs and checks; the
    runtime streams with :func:`shift_rows`. One block: ``draw_realization(round_rng(*key))``."""
    draws = draw_blocks(graph, cfg, key, batch, n_features, per_sample)
    order = sorted(draws)
    gains = np.concatenate([draws[b].gains for b in order], axis=1)
    noise = None if draws[0].noise is None else np.concatenate([draws[b].noise for b in order], axis=1)
    return ch.Realization(
        edge_gain=gains,
        noise=noise,
        noise_scale=ch.noise_scale(graph, cfg).astype(np.float64),
        noise_reference=cfg.noise_reference,
    )


# ---- applying a round by block ---------------------------------------------------------------
def shift_rows(
    x: np.ndarray,
    graph: Any,
    cfg: ch.ChannelConfig,
    key: RoundKey,
    receivers: Any = None,
    rms: np.ndarray | None = None,
    per_sample: bool = True,
    max_values: int = CHUNK_VALUES,
    drawn: Mapping[int, BlockDraw] | None = None,
) -> np.ndarray:
    """Rows ``y_i = [S_air x]_i + n_i`` of round ``key`` for ``receivers``: (R, B, F), float64.

    Args:
        x: (B, N, F) the frames of every sender this process holds; zeros for a silent
            (missing) sender and for senders it does not hold -- only the in-neighbours of
            ``receivers`` enter the rows.
        graph: the round's :class:`airgnn_mesh.graph.Graph` (one group); cfg: its channel.
        key: (channel seed, inference, layer, shift).
        receivers: sorted distinct node ids (default: every node).
        rms: (B, 1, F) rms(x) over all N nodes (:func:`rms_of` of every block's partial);
            default: from x itself, which must then hold every sender. Unused with the
            channel's ``noise_reference = "budget"`` (values clipped to +-1 and noise relative
            to the power budget, as :func:`airgnn_mesh.channel.apply`).
        per_sample: D = B (the mesh) or one draw for the batch.
        max_values: the ceiling of per-edge values drawn and applied at once (module doc).
        drawn: block -> :class:`BlockDraw` drawn beforehand for the blocks of ``receivers``
            (:func:`draw_blocks`); otherwise the blocks are drawn here, in chunks.
    Returns:
        (R, B, F): receiver ``receivers[r]``'s frame is row r (contiguous).
    """
    x, receivers = _check_rows_args(x, graph, receivers, max_values)
    b, n, f = x.shape
    n_draws = b if per_sample else 1
    fg = f if cfg.fading_block == "feature" else 1
    dense = n <= ch.DENSE_MAX_NODES and n_draws * fg == 1  # channel.apply's choice for the whole round
    if cfg.noise_reference == "budget":  # channel.apply's budget convention: clipped values, noise std not x's
        x, rms = ch.transmitted(x), np.ones((b, 1, f))
    elif rms is None:
        rms = rms_of(power_partials(x), n)
    scale_n = ch.noise_scale(graph, cfg)
    noisy = bool(np.any(scale_n > 0))
    out = np.empty((b, receivers.shape[0], f))  # (B, R, F) while computing; rows (R, B, F) at the end
    bounds = np.searchsorted(receivers, np.arange(n_blocks(n) + 1) * BLOCK_NODES)
    ptr = graph.receiver_ptr()
    per_sample_values = {  # per-edge values of one sample of each block
        int(blk): max(1, int(ptr[block_nodes(int(blk), n)[1]] - ptr[int(blk) * BLOCK_NODES]) * fg)
        for blk in blocks_of(receivers)
    }
    for group in _groups(per_sample_values, max_values):
        p0, p1 = int(bounds[group[0]]), int(bounds[group[-1] + 1])
        parts = [_Part(graph, blk, receivers[int(bounds[blk]) : int(bounds[blk + 1])]) for blk in group]
        for part in parts:
            if drawn is None:
                part.source = _KeyedBlock(graph, cfg, key, part.block, n_draws, f)
            elif part.block in drawn:
                part.source = _DrawnBlock(drawn[part.block])
            else:
                raise ValueError(f"no draw of block {part.block} among the draws given (blocks {sorted(drawn)})")
        step = b if n_draws == 1 else max(1, int(max_values) // sum(per_sample_values[blk] for blk in group))
        _signal_rows(out[:, p0:p1], x, graph, receivers[p0:p1], parts, dense, step)
        if noisy:
            _noise_rows(out[:, p0:p1], receivers[p0:p1], parts, scale_n, rms, max_values)
    return np.ascontiguousarray(out.transpose(1, 0, 2))


@dataclass
class _Part:
    """The rows of one block that a call computes: ``rows`` (sorted ids), and the positions of
    their in-edges among the block's (None: the whole block)."""

    block: int
    rows: np.ndarray
    edges: np.ndarray | None
    local: np.ndarray | None  # rows - the block's first node (None: the whole block)
    source: Any = None

    def __init__(self, graph: Any, block: int, rows: np.ndarray) -> None:
        r0, r1 = block_nodes(block, graph.n_nodes)
        self.block, self.rows, self.source = block, rows, None
        whole = rows.shape[0] == r1 - r0
        self.edges = None if whole else ch.receiver_edges(graph, rows) - int(graph.receiver_ptr()[r0])
        self.local = None if whole else rows - r0


def _groups(per_sample_values: dict[int, int], max_values: int) -> list[list[int]]:
    """Consecutive blocks whose per-sample edge values fit ``max_values`` together (a block alone
    always forms a group): one product per group and sample chunk."""
    groups: list[list[int]] = []
    size = 0
    for blk in sorted(per_sample_values):
        if groups and size + per_sample_values[blk] <= max_values:
            groups[-1].append(blk)
            size += per_sample_values[blk]
        else:
            groups.append([blk])
            size = per_sample_values[blk]
    return groups


def _check_rows_args(x: Any, graph: Any, receivers: Any, max_values: int) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[1] != graph.n_nodes:
        raise ValueError(f"frames must have shape (B, {graph.n_nodes}, F), got {x.shape}")
    if graph.n_groups != 1:
        raise ValueError("a round's channel is defined on one graph (node_group with one group)")
    if int(max_values) < 1:
        raise ValueError(f"max_values must be >= 1, got {max_values!r}")
    if receivers is None:
        return x, np.arange(graph.n_nodes, dtype=np.int64)
    rec = np.asarray(receivers, dtype=np.int64).reshape(-1)
    if rec.size and (rec[0] < 0 or rec[-1] >= graph.n_nodes or np.any(np.diff(rec) <= 0)):
        raise ValueError(f"receivers must be sorted distinct node ids in [0, {graph.n_nodes})")
    return x, rec


def _signal_rows(out: np.ndarray, x: np.ndarray, graph: Any, rows: np.ndarray, parts: list, dense: bool, step: int):
    """``out[:, r] = [S_air x]_{rows[r]}`` (B, R, F) for the rows of a group of blocks, ``step`` samples at a time."""
    b = x.shape[0]
    if dense:  # a one-block graph, one draw block: the dense product of channel.apply, then the rows
        out[:] = ch.dense_signal(x, parts[0].source.gains(0, 1), graph)[:, rows, :]
        return
    for d0 in range(0, b, step):
        d1 = min(b, d0 + step)
        gains = [p.source.gains(d0, d1) for p in parts]  # each block's stream, in sample order
        gains = [g if p.edges is None else g[:, p.edges, :] for g, p in zip(gains, parts)]
        joined = gains[0] if len(gains) == 1 else np.concatenate(gains, axis=1)
        out[d0:d1] = ch.superpose(x[d0:d1], joined, graph, rows)


def _noise_rows(out: np.ndarray, rows: np.ndarray, parts: list, scale_n: np.ndarray, rms: np.ndarray, max_values: int):
    """``out[:, r] += n_{rows[r]}`` (eq. 5's noise, channel.received_noise) for the rows of a group of blocks."""
    b, f = out.shape[0], out.shape[2]
    step = max(1, int(max_values) // max(1, BLOCK_NODES * len(parts) * f))
    for d0 in range(0, b, step):
        d1 = min(b, d0 + step)
        z = [p.source.noise(d0, d1) for p in parts]
        z = [zz if p.local is None else zz[:, p.local, :] for zz, p in zip(z, parts)]
        joined = z[0] if len(z) == 1 else np.concatenate(z, axis=1)
        out[d0:d1] += ch.received_noise(scale_n[rows], rms[d0:d1], joined)
