"""The node's round protocol and the emulator core as state machines without I/O (no network).

Last, topology frames fuzzed into the emulator core (strategies in fuzz_strategies.py).
"""

import dataclasses

import numpy as np
import pytest
from fuzz_strategies import FUZZ, N_CASES, anything, graph_value, ignore_runtime_warnings, pack
from hypothesis import given, settings
from hypothesis import strategies as hs
from mesh_fixtures import CHANNELS, tiny_graph, tiny_weights

from airgnn_mesh import channel as ch
from airgnn_mesh import local, wire
from airgnn_mesh.config import channel_from_dict
from airgnn_mesh.graph import Graph
from airgnn_mesh.mesh.core import node_protocol as proto
from airgnn_mesh.mesh.core.emulation import EmulatorCore, RoundDraws, Topology


@pytest.fixture()
def weights():
    return tiny_weights(hidden=(3, 2), n_shifts=2, readout=2)[1]


def started(weights, node=0, timeout=5.0):
    st = proto.NodeState(node, rx_timeout_s=timeout)
    proto.step(st, proto.NewWeights(weights), 0.0)
    return st


def rx_for(tx, value):
    return wire.RxFrame(tx.inference, tx.layer, tx.shift, tx.node, 1, value, ())


def test_rounds_follow_layers_and_shifts_and_combine_locally(weights):
    st = started(weights)
    x = np.array([[0.2], [-0.1]])  # (B=2, F0=1)
    sent = proto.step(st, wire.InputFrame(0, 0, x), 0.0)
    (tx,) = sent
    assert (tx.layer, tx.shift) == (0, 0) and np.allclose(tx.values, x * weights.input_scale)
    rounds, taps, outs = [], [[tx.values]], []
    rng = np.random.default_rng(0)
    while not outs:
        y = rng.normal(size=tx.values.shape)
        rounds.append((tx.layer, tx.shift))
        sent = proto.step(st, rx_for(tx, y), 0.1)
        taps[-1].append(y)
        assert len(sent) == 1
        if isinstance(sent[0], wire.OutFrame):
            outs = sent
        else:
            if sent[0].layer != tx.layer:
                taps.append([sent[0].values])
            tx = sent[0]
    assert rounds == [(0, 0), (0, 1), (1, 0), (1, 1)]
    # expected: combine taps with local.finish_layer / finish_output by hand
    h0 = local.finish_layer(np.stack(taps[0], axis=-2), weights.layers[0])
    assert np.allclose(taps[1][0], h0)
    want = local.finish_output(local.finish_layer(np.stack(taps[1], axis=-2), weights.layers[1]), weights)
    assert np.array_equal(outs[0].values, want) and outs[0].error is None


def test_early_rx_is_buffered_and_stale_rx_counted(weights):
    st = started(weights)
    (tx,) = proto.step(st, wire.InputFrame(0, 0, np.ones((1, 1))), 0.0)
    ahead = wire.RxFrame(0, 0, 1, 0, 1, np.ones((1, 1)), ())
    sent = proto.step(st, ahead, 0.0)
    assert sent == [] and (0, 0, 1) in st.early
    sent = proto.step(st, rx_for(tx, np.ones((1, 1))), 0.0)  # consumes (0,0,0) then the buffered (0,0,1)
    assert [(f.layer, f.shift) for f in sent] == [(0, 1), (1, 0)]
    sent = proto.step(st, wire.RxFrame(0, 0, 0, 0, 1, np.ones((1, 1)), ()), 0.0)
    assert sent == [] and st.counters["stale"] == 1


def test_wrong_shape_or_node_rejected(weights):
    st = started(weights)
    (tx,) = proto.step(st, wire.InputFrame(0, 0, np.ones((2, 1))), 0.0)
    sent = proto.step(st, rx_for(tx, np.ones((3, 1))), 0.0)
    assert sent == [] and st.counters["rejected"] == 1
    sent = proto.step(st, wire.RxFrame(0, 0, 0, 5, 1, np.ones((2, 1)), ()), 0.0)
    assert sent == [] and st.counters["rejected"] == 2
    sent = proto.step(st, wire.InputFrame(1, 9, np.ones((2, 1))), 0.0)
    assert st.counters["rejected"] == 3 and len(st.inputs) == 0


def test_timeout_fails_inference_with_clear_error_then_next_runs(weights):
    st = started(weights, timeout=2.0)
    proto.step(st, wire.InputFrame(0, 0, np.ones((1, 1))), 0.0)
    proto.step(st, wire.InputFrame(1, 0, np.ones((1, 1))), 0.0)
    sent = proto.step(st, proto.Tick(), 1.0)
    assert sent == []
    sent = proto.step(st, proto.Tick(), 2.5)
    assert isinstance(sent[0], wire.OutFrame) and "timeout" in sent[0].error and "emulator" in sent[0].error
    assert isinstance(sent[1], wire.TxFrame) and sent[1].inference == 1  # the queue goes on


def test_weights_switch_only_between_inferences(weights):
    st = started(weights)
    w2 = dataclasses.replace(weights, version=2, input_scale=weights.input_scale * 2)
    (tx,) = proto.step(st, wire.InputFrame(0, 0, np.ones((1, 1))), 0.0)
    proto.step(st, proto.NewWeights(w2), 0.0)
    proto.step(st, wire.InputFrame(1, 0, np.ones((1, 1))), 0.0)
    versions = set()
    while st.running is not None and st.running.inference == 0:
        sent = proto.step(st, rx_for(tx, tx.values), 0.0)
        versions.update(f.weights_version for f in sent)
        tx = next((f for f in sent if isinstance(f, wire.TxFrame) and f.inference == 0), tx)
    assert versions == {1, 2}  # inference 0 finished on v1 (its out), inference 1 started on v2
    assert st.weights.version == 2 and st.running.weights.version == 2
    old = dataclasses.replace(weights, version=1)
    proto.step(st, proto.NewWeights(old), 0.0)  # an older version is ignored
    assert st.pending_weights is None and st.weights.version == 2


# ---- emulator core ---------------------------------------------------------------------------
def core(channel="nocsi", deadline=1.0):
    g = tiny_graph()
    return g, EmulatorCore(Topology(1, g, CHANNELS[channel], 5), deadline, parse_channel=channel_from_dict)


def test_round_completes_when_all_alive_sent_and_matches_channel_apply():
    g, emu = core()
    x = np.random.default_rng(0).normal(size=(2, g.n_nodes, 3))
    out = []
    for i in range(g.n_nodes):
        out += emu.on_tx(wire.TxFrame(3, 1, 0, i, 1, x[:, i, :]), 0.0)
    assert len(out) == g.n_nodes and all(f.missing == () for f in out)
    real = ch.draw_realization(ch.round_rng(5, 3, 1, 0), g, CHANNELS["nocsi"], 2, 3)
    y = ch.apply(x, real, g)
    for f in out:
        assert np.array_equal(f.values, y[:, f.node, :])


def test_dead_and_late_senders_are_missing_and_silenced():
    g, emu = core(deadline=0.5)
    emu.on_alive(4, False, 0.0)
    x = np.random.default_rng(1).normal(size=(1, g.n_nodes, 1))
    out = []
    for i in range(g.n_nodes):
        if i not in (4, 7):
            out += emu.on_tx(wire.TxFrame(0, 0, 0, i, 1, x[:, i, :]), 0.1)
    assert out == [] and emu.next_deadline() == pytest.approx(0.6)
    out = emu.expire(0.7)
    assert {f.missing for f in out} == {(4, 7)}
    assert 4 not in {f.node for f in out} and 7 in {f.node for f in out}
    mask = np.ones(g.n_nodes)
    mask[[4, 7]] = 0
    y = ch.apply(x, ch.draw_realization(ch.round_rng(5, 0, 0, 0), g, CHANNELS["nocsi"], 1, 1), g, mask)
    assert all(np.array_equal(f.values, y[:, f.node, :]) for f in out)
    assert emu.on_tx(wire.TxFrame(0, 0, 0, 7, 1, x[:, 7, :]), 0.8) == [] and emu.counters["late"] == 1


def test_a_node_the_emulator_had_not_seen_alive_gets_the_closed_rounds_rx():
    """Its token still on its way when the round opened and closed without it: its late frame
    gets it that round's rx, itself silenced (not a stall until its rx timeout), once only."""
    g, emu = core()
    emu.on_alive(3, False, 0.0)  # not known alive yet
    x = np.random.default_rng(2).normal(size=(1, g.n_nodes, 2))
    out = []
    for i in range(g.n_nodes):
        if i != 3:
            out += emu.on_tx(wire.TxFrame(0, 0, 0, i, 1, x[:, i, :]), 0.0)
    assert len(out) == g.n_nodes - 1 and 3 not in {f.node for f in out}  # closed without node 3
    emu.on_alive(3, True, 0.0)
    late = emu.on_tx(wire.TxFrame(0, 0, 0, 3, 1, x[:, 3, :]), 0.1)
    assert [(f.node, f.round_id, f.missing) for f in late] == [(3, (0, 0, 0), (3,))]
    mask = np.ones(g.n_nodes)
    mask[3] = 0
    y = ch.apply(x, ch.draw_realization(ch.round_rng(5, 0, 0, 0), g, CHANNELS["nocsi"], 1, 2), g, mask)
    assert np.array_equal(late[0].values, y[:, 3, :])
    assert emu.on_tx(wire.TxFrame(0, 0, 0, 3, 1, x[:, 3, :]), 0.2) == []  # once only
    assert emu.counters["late"] == 2
    # a node that got the rx (alive, or it sent) gets none for a late duplicate
    assert emu.on_tx(wire.TxFrame(0, 0, 0, 5, 1, x[:, 5, :]), 0.2) == []


def test_death_completes_waiting_round_and_bad_tx_rejected():
    g, emu = core()
    x = np.zeros((1, g.n_nodes, 2))
    for i in range(1, g.n_nodes):
        assert emu.on_tx(wire.TxFrame(0, 0, 0, i, 1, x[:, i, :]), 0.0) == []
    assert emu.on_tx(wire.TxFrame(0, 0, 0, 1, 1, x[:, 1, :]), 0.0) == []  # duplicate
    assert emu.on_tx(wire.TxFrame(0, 0, 0, 0, 1, np.zeros((1, 3))), 0.0) == []  # wrong width
    assert emu.on_tx(wire.TxFrame(0, 0, 0, 99, 1, x[:, 0, :]), 0.0) == []  # not in topology
    assert emu.counters["rejected"] == 3
    out = emu.on_alive(0, False, 0.0)
    assert len(out) == g.n_nodes - 1 and out[0].missing == (0,)


def test_topology_versions():
    g, emu = core()
    small = tiny_graph(6, seed=1)
    with pytest.raises(ValueError, match="newer"):
        emu.set_topology(wire.TopologyFrame(1, small.to_arrays()))
    emu.set_topology(wire.TopologyFrame(2, small.to_arrays(), {"fading": "ideal", "snr_db": "inf"}, 9))
    assert emu.topology.graph.n_nodes == 6 and emu.topology.channel.is_ideal and emu.topology.seed == 9
    out = []
    for i in range(6):
        out += emu.on_tx(wire.TxFrame(0, 0, 0, i, 1, np.ones((1, 1))), 0.0)
    assert {f.topology_version for f in out} == {2} and len(out) == 6


def test_a_core_without_a_channel_parser_refuses_a_topology_with_a_channel():
    g = tiny_graph()
    emu = EmulatorCore(Topology(1, g, CHANNELS["nocsi"], 5), 1.0)
    small = tiny_graph(6, seed=1)
    with pytest.raises(ValueError, match="no channel parser"):
        emu.set_topology(wire.TopologyFrame(2, small.to_arrays(), {"fading": "ideal", "snr_db": "inf"}, 9))
    assert emu.topology.version == 1
    emu.set_topology(wire.TopologyFrame(2, small.to_arrays()))  # the channel stays: nothing to parse
    assert emu.topology.graph.n_nodes == 6 and emu.topology.channel == CHANNELS["nocsi"]


# ---- drawing rounds ahead (RoundDraws) ------------------------------------------------------
LAYOUT = [(0, 0, 1), (0, 1, 1), (1, 0, 3), (1, 1, 3)]  # (layer, shift, F) of one inference


def run_inferences(emu, g, inferences, layout=LAYOUT, batch=2):
    """Every node transmits every round of ``inferences``; returns {round id: y (B, N, F)}."""
    got = {}
    for inf in inferences:
        for layer, shift, f in layout:
            x = np.random.default_rng([inf, layer, shift]).normal(size=(batch, g.n_nodes, f))
            out = []
            for i in range(g.n_nodes):
                out += emu.on_tx(wire.TxFrame(inf, layer, shift, i, 1, x[:, i, :]), 0.0)
            assert len(out) == g.n_nodes
            got[(inf, layer, shift)] = np.stack([fr.values for fr in sorted(out, key=lambda fr: fr.node)], axis=1)
    return got


def test_rounds_drawn_ahead_equal_rounds_drawn_at_close(draw_pool):
    g, plain = core()
    _, ahead = core()
    ahead.draws = RoundDraws(draw_pool, min_values=1)
    try:
        want = run_inferences(plain, g, range(3))
        got = run_inferences(ahead, g, range(3))
        c = ahead.draws.counters
    finally:
        ahead.draws.close()
    assert want.keys() == got.keys()
    for rid in want:
        assert np.array_equal(want[rid], got[rid]), rid
    # the first inference is drawn as rounds open; later ones from the layout seen before
    assert c["drawn_ahead"] == 3 * len(LAYOUT) and c["drawn_at_close"] == 0 and c["draws_wasted"] == 0


def test_a_wrong_guess_is_dropped_never_used(draw_pool):
    g, plain = core()
    _, ahead = core()
    ahead.draws = RoundDraws(draw_pool, min_values=1)
    other = [(0, 0, 1), (0, 1, 2), (1, 0, 3), (1, 1, 3)]  # round (0, 1) changes its F from 1 to 2
    try:
        run_inferences(ahead, g, [0])
        got = run_inferences(ahead, g, [1], layout=other)
        c = ahead.draws.counters
    finally:
        ahead.draws.close()
    want = run_inferences(plain, g, [1], layout=other)
    for rid in want:
        assert np.array_equal(want[rid], got[rid]), rid
    assert c["draws_wasted"] >= 1


def test_small_rounds_are_drawn_at_close_and_stale_guesses_evicted(draw_pool):
    g, emu = core()
    emu.draws = RoundDraws(draw_pool, min_values=10**9)
    try:
        run_inferences(emu, g, range(2))
        assert emu.draws.counters["drawn_ahead"] == 0 and not emu.draws.pending
    finally:
        emu.draws.close()
    per_round = 8 * (2 * g.n_nodes * 3 + 2 * g.n_edges)  # bytes of one (B=2, F=3) realization
    draws = RoundDraws(draw_pool, min_values=1, max_bytes=2 * per_round)
    topo = emu.topology
    try:
        for inf in range(5):  # guesses for inferences that never come
            draws.opened(topo, (inf, 1, 0), (2, 3))
        assert len(draws.pending) == 2 and draws.counters["draws_wasted"] == 3
        assert {k[1][0] for k in draws.pending} == {3, 4}  # the newest kept
    finally:
        draws.close()
    draws = RoundDraws(draw_pool, min_values=1, stale_after=2)
    try:
        draws.opened(topo, (0, 1, 0), (2, 3))  # a round whose inference is abandoned
        for inf in range(1, 4):
            draws.take(topo, (inf, 0, 0), (2, 3))
        assert (topo.version, (0, 1, 0), (2, 3)) not in draws.pending and draws.counters["draws_wasted"] == 1
    finally:
        draws.close()


# ---- topology frames into the emulator core (fuzz) ------------------------------------------
def _arr(a) -> dict:
    return wire.pack_array(np.asarray(a))


def _emulator_core():
    return EmulatorCore(
        Topology(1, Graph.from_edges(2, [0, 1], [1, 0]), ch.IDEAL, 0), deadline_s=5.0, parse_channel=channel_from_dict
    )


channel_dicts = hs.one_of(
    hs.none(),
    hs.dictionaries(
        hs.sampled_from(
            ["fading", "snr_db", "beta", "csi", "gamma", "path_loss", "path_loss_exponent", "fading_block", "bogus"]
        ),
        hs.one_of(anything, hs.sampled_from(["ideal", "rayleigh", "inf", "frame", "feature"])),
        max_size=4,
    ),
)


@ignore_runtime_warnings
@settings(max_examples=N_CASES["topology_into_emulator"], **FUZZ)
@given(
    hs.dictionaries(
        hs.sampled_from(["n_nodes", "senders", "receivers", "weights", "positions", "node_group", "x"]),
        graph_value,
        max_size=7,
    ),
    channel_dicts,
    hs.one_of(hs.none(), hs.integers(-3, 1 << 62)),
    hs.integers(-1, 5),
)
def test_topology_frames_into_emulator(graph, channel, seed, version):
    d = {
        "v": wire.WIRE_VERSION,
        "t": "topology",
        "ver": version,
        "g": {k: _arr(v) for k, v in graph.items()},
        "ch": channel,
        "seed": seed,
    }
    emu = _emulator_core()
    try:
        frame = wire.decode(pack(d), expect="topology")
        emu.set_topology(frame)
    except ValueError:  # FrameError, ConfigError, "not newer", invalid graph: counted by the service
        assert emu.topology.version == 1
        return
    assert emu.topology.version == version and emu.topology.graph.n_nodes <= wire.MAX_NODES
