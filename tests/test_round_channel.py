"""A round's channel by receiver block (airgnn_mesh.round_channel): chunks, subsets and shards
give bitwise the rows of the whole round; a one-block graph draws and applies what it always did;
the memory of a round stays under its ceiling."""

from __future__ import annotations

import itertools
import tracemalloc

import numpy as np
import pytest

from airgnn_mesh import channel as ch
from airgnn_mesh import round_channel as rc
from airgnn_mesh.graph import Graph
from airgnn_mesh.mesh.core.emulation import Topology, apply_round, frames_to_signal

KEY = (5, 2, 1, 0)


def disk_graph(n: int, mean_degree: float = 8.0, seed: int = 0) -> Graph:
    """Nodes uniform in the unit square (scaled to 10 km), links within the radius of the target degree."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 1, (n, 2))
    radius = np.sqrt(mean_degree / (np.pi * n))
    dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    return Graph.from_dense(((dist < radius) & (dist > 0)).astype(float), positions=10 * pos).normalized()


@pytest.fixture(scope="module")
def graph600() -> Graph:
    return disk_graph(600)  # three receiver blocks (256, 256, 88)


def channels():
    """(name, config) for fading x fading block x CSI x reciprocal, with path loss on Rayleigh."""
    for fading, block, csi, recip in itertools.product(
        ["rayleigh", "gaussian", "ideal"], ["frame", "feature"], [False, True], [False, True]
    ):
        if csi and fading == "gaussian":
            continue
        cfg = ch.ChannelConfig(
            fading=fading, fading_block=block, csi=csi, reciprocal=recip, snr_db=20.0, path_loss=fading == "rayleigh"
        )
        yield f"{fading}-{block}-{'csi' if csi else 'nocsi'}{'-recip' if recip else ''}", cfg


CHANNELS = dict(channels())


def frames(b: int, n: int, f: int, missing=(3, 7, 300)) -> np.ndarray:
    x = np.random.default_rng([b, n, f]).normal(size=(b, n, f))
    x[:, [m for m in missing if m < n], :] = 0.0  # missing senders send nothing
    return x


@pytest.mark.parametrize("per_sample", [True, False], ids=["per-sample", "per-batch"])
@pytest.mark.parametrize("name", list(CHANNELS))
def test_chunked_equals_unchunked_bitwise(graph600, name, per_sample):
    cfg, x = CHANNELS[name], frames(3, 600, 4)
    whole = rc.shift_rows(x, graph600, cfg, KEY, per_sample=per_sample, max_values=10**9)
    for max_values in (1, 7, 500):
        chunked = rc.shift_rows(x, graph600, cfg, KEY, per_sample=per_sample, max_values=max_values)
        assert np.array_equal(chunked, whole), max_values
    drawn = rc.draw_blocks(graph600, cfg, KEY, 3, 4, per_sample)
    assert np.array_equal(rc.shift_rows(x, graph600, cfg, KEY, per_sample=per_sample, drawn=drawn), whole)


@pytest.mark.parametrize("name", ["rayleigh-frame-nocsi", "rayleigh-feature-csi", "gaussian-frame-nocsi-recip"])
def test_any_subset_of_receivers_gives_the_rows_of_the_whole_round(graph600, name):
    """A shard holds only the senders adjacent to its receivers and the nodes of its own blocks;
    with every block's signal power it computes bitwise the rows one emulator computes."""
    cfg, x = CHANNELS[name], frames(2, 600, 3)
    whole = rc.shift_rows(x, graph600, cfg, KEY)
    partials = rc.power_partials(x)
    rng = np.random.default_rng(1)
    for receivers in (np.arange(0, 256), np.arange(256, 600), np.sort(rng.choice(600, 37, replace=False))):
        held = np.zeros_like(x)
        senders = np.unique(np.r_[graph600.senders[np.isin(graph600.receivers, receivers)], receivers])
        held[:, senders, :] = x[:, senders, :]
        rows = rc.shift_rows(held, graph600, cfg, KEY, receivers, rms=rc.rms_of(partials, 600), max_values=333)
        assert np.array_equal(rows, whole[receivers])


@pytest.mark.parametrize("per_sample", [True, False], ids=["per-sample", "per-batch"])
@pytest.mark.parametrize("name", list(CHANNELS))
@pytest.mark.parametrize("batch", [1, 3])
def test_a_one_block_graph_draws_and_applies_as_before(name, per_sample, batch):
    """N <= 256: block 0's key is the round's, so draws and results are the one-stream ones, bitwise."""
    g, cfg, x = disk_graph(60), CHANNELS[name], frames(batch, 60, 2)
    old = ch.draw_realization(ch.round_rng(*KEY), g, cfg, batch, 2, per_sample=per_sample)
    new = rc.keyed_realization(g, cfg, KEY, batch, 2, per_sample)
    assert np.array_equal(old.edge_gain, new.edge_gain) and np.array_equal(old.noise, new.noise)
    want = ch.apply(x, old, g).transpose(1, 0, 2)
    assert np.array_equal(rc.shift_rows(x, g, cfg, KEY, per_sample=per_sample, max_values=5), want)


def test_blocks_have_their_own_keys_and_the_whole_realization_fits_channel_apply(graph600):
    cfg, x = CHANNELS["rayleigh-feature-nocsi"], frames(2, 600, 3)
    real = rc.keyed_realization(graph600, cfg, KEY, 2, 3)
    assert real.edge_gain.shape == (2, graph600.n_edges, 3) and real.noise.shape == (2, 600, 3)
    e256 = int(graph600.receiver_ptr()[256])
    first = rc.block_rng(*KEY, 1).rayleigh(1.0, size=3) * ch.link_scale(graph600, cfg)[e256]
    assert np.array_equal(real.edge_gain[0, e256, :], first)  # block 1 draws from default_rng([*KEY, 1])
    # rms(x) is summed block by block (the canonical partials): equal to channel.apply to rounding
    assert np.allclose(rc.shift_rows(x, graph600, cfg, KEY), ch.apply(x, real, graph600).transpose(1, 0, 2), 0, 1e-15)
    quiet = ch.ChannelConfig(snr_db=float("inf"), fading_block="feature")  # no noise: the same sums, bitwise
    real = rc.keyed_realization(graph600, quiet, KEY, 2, 3)
    assert np.array_equal(rc.shift_rows(x, graph600, quiet, KEY), ch.apply(x, real, graph600).transpose(1, 0, 2))


def test_signal_power_partials_sum_to_rms_in_block_order(graph600):
    x = frames(4, 600, 2)
    partials = rc.power_partials(x)
    assert sorted(partials) == [0, 1, 2] and partials[2].shape == (4, 2)
    assert np.allclose(rc.rms_of(partials, 600), ch.signal_rms(x, graph600), rtol=1e-15)
    with pytest.raises(ValueError, match="signal power of block 1 is missing"):
        rc.rms_of({0: partials[0], 2: partials[2]}, 600)


def test_shard_style_apply_round_equals_the_whole_round(graph600):
    """apply_round for a subset of receivers, from the frames of its senders only, with every
    block's power and the senders it expects: the whole round's rows and its missing senders."""
    topo = Topology(1, graph600, CHANNELS["rayleigh-frame-csi"], 9)
    x = frames(2, 600, 3)
    values = {i: x[:, i, :] for i in range(600) if i not in (3, 7, 300)}
    rows, missing = apply_round(topo, (4, 1, 2), values, (2, 3))
    assert missing == (3, 7, 300) and rows.shape == (600, 2, 3)
    receivers = np.arange(256, 512)
    senders = np.unique(np.r_[graph600.senders[np.isin(graph600.receivers, receivers)], receivers])
    mine = {i: v for i, v in values.items() if i in set(senders.tolist())}
    partials = rc.power_partials(frames_to_signal(values, (2, 3), 600)[0])  # each shard: its own blocks
    part, part_missing = apply_round(
        topo, (4, 1, 2), mine, (2, 3), receivers=receivers, senders=senders, rms=rc.rms_of(partials, 600)
    )
    assert np.array_equal(part, rows[receivers])
    assert part_missing == tuple(m for m in (3, 7, 300) if m in set(senders.tolist()))


def test_bad_arguments_are_refused(graph600):
    cfg, x = CHANNELS["rayleigh-frame-nocsi"], frames(1, 600, 1)
    with pytest.raises(ValueError, match="sorted distinct"):
        rc.shift_rows(x, graph600, cfg, KEY, receivers=[5, 3])
    with pytest.raises(ValueError, match="frames must have shape"):
        rc.shift_rows(x[:, :10], graph600, cfg, KEY)
    with pytest.raises(ValueError, match="max_values"):
        rc.shift_rows(x, graph600, cfg, KEY, max_values=0)
    with pytest.raises(ValueError, match="block must be >= 0"):
        rc.block_rng(*KEY, -1)
    with pytest.raises(ValueError, match="no draw of block 2"):
        rc.shift_rows(x, graph600, cfg, KEY, drawn=rc.draw_blocks(graph600, cfg, KEY, 1, 1, blocks=[0, 1]))


def test_a_round_holds_its_frames_and_rows_plus_the_chunk_ceiling_never_the_whole_realization():
    """B = 64, F = 16, per-feature fading on 1,200 nodes: the whole realization is about
    8 x 64 x |E| x 16 bytes; shift_rows stays within the frames, the rows and a few chunks."""
    g = disk_graph(1200, mean_degree=20)
    cfg = ch.ChannelConfig(fading_block="feature", snr_db=20.0)
    b, f, max_values = 64, 16, 1 << 16
    x = frames(b, 1200, f)
    whole_bytes = 8 * b * g.n_edges * f
    tracemalloc.start()
    try:
        rows = rc.shift_rows(x, g, cfg, KEY, max_values=max_values)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    bound = 2 * x.nbytes + 12 * 8 * max_values * 2  # rows + layout copies, and a few chunk-sized arrays
    assert peak < bound < whole_bytes / 4, (peak, bound, whole_bytes)
    assert rows.shape == (1200, b, f)
