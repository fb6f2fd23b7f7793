"""The emulator core's admission of transmissions (airgnn_mesh/mesh/core/admission.py), no network:
replayed frames and frames ahead of their time are dropped and counted, a frame that comes
before its node's input waits for it, and the rounds of the legitimate senders are what they
would have been without the intruder."""

from __future__ import annotations

import numpy as np
import pytest
from mesh_fixtures import CHANNELS, tiny_graph

from airgnn_mesh import channel as ch
from airgnn_mesh import wire
from airgnn_mesh.mesh.core import admission
from airgnn_mesh.mesh.core.emulation import EmulatorCore, Topology


def core(deadline: float = 0.5):
    g = tiny_graph()
    return g, EmulatorCore(Topology(1, g, CHANNELS["nocsi"], 5), deadline)


def tx(rid, node, x):
    inf, layer, shift = rid
    return wire.TxFrame(inf, layer, shift, node, 1, x[:, node, :])


def run_round(emu, g, rid, x, now=0.0, nodes=None) -> list:
    out = []
    for i in range(g.n_nodes) if nodes is None else nodes:
        out += emu.on_tx(tx(rid, i, x), now)
    return out


def expected(g, rid, x, missing=()):
    mask = None
    if missing:
        mask = np.ones(g.n_nodes)
        mask[list(missing)] = 0.0
    real = ch.draw_realization(ch.round_rng(5, *rid), g, CHANNELS["nocsi"], x.shape[0], x.shape[2], per_sample=True)
    return ch.apply(x, real, g, mask)


def test_a_replay_of_a_closed_round_is_replayed_a_frame_that_missed_it_is_late():
    g, emu = core()
    x = np.random.default_rng(0).normal(size=(1, g.n_nodes, 2))
    assert len(run_round(emu, g, (0, 0, 0), x, nodes=range(1, g.n_nodes))) == 0
    assert len(emu.expire(1.0)) == g.n_nodes  # closed at its deadline without node 0
    assert emu.on_tx(tx((0, 0, 0), 3, x), 1.1) == []  # node 3 was heard in it: a replay
    assert emu.on_tx(tx((0, 0, 0), 0, x), 1.1) == []  # node 0 was not: late
    assert emu.admission.counters["replayed"] == 1 and emu.counters["late"] == 1
    assert emu.rounds == {}  # neither opened a round


def test_frames_of_forgotten_rounds_are_replayed_not_a_new_round(monkeypatch):
    monkeypatch.setattr(admission, "CLOSED_ROUNDS", 4)
    g, emu = core()
    x = np.zeros((1, g.n_nodes, 1))
    for inf in range(6):
        run_round(emu, g, (inf, 0, 0), x)
    assert len(emu.admission.closed) == 4 and emu.admission.forgotten == 1
    assert emu.on_tx(tx((0, 0, 0), 2, x), 0.0) == [] and emu.on_tx(tx((1, 0, 1), 2, x), 0.0) == []
    assert emu.admission.counters["replayed"] == 2 and emu.rounds == {}


def test_a_frame_of_an_inference_the_driver_did_not_begin_for_its_node_is_held_then_future():
    g, emu = core(deadline=0.5)
    x = np.random.default_rng(1).normal(size=(1, g.n_nodes, 2))
    for i in range(g.n_nodes):
        assert emu.on_input(0, i, 0.0) == []  # the driver began inference 0 for every node
    assert len(run_round(emu, g, (0, 0, 0), x)) == g.n_nodes
    assert emu.on_tx(tx((9, 0, 0), 4, x), 0.1) == []  # inference 9: no input yet
    assert emu.rounds == {} and emu.admission.counters["held"] == 1
    emu.expire(0.5)
    assert emu.admission.counters["future"] == 0  # still within its hold
    emu.expire(0.7)
    assert emu.admission.counters["future"] == 1 and emu.admission.n_held == 0
    # node 2 did not get inference 1's input (the driver did not count it alive): its frame waits too
    for i in range(g.n_nodes):
        if i != 2:
            emu.on_input(1, i, 1.0)
    assert emu.on_tx(tx((1, 0, 0), 2, x), 1.0) == [] and (1, 0, 0) not in emu.rounds


def test_a_frame_that_comes_before_its_input_waits_for_it_and_the_round_is_unchanged():
    g, emu = core()
    x = np.random.default_rng(2).normal(size=(1, g.n_nodes, 3))
    emu.on_input(0, 0, 0.0)  # the emulator has seen an input: it checks them from now on
    for i in range(1, g.n_nodes):
        emu.on_input(1, i, 0.0)
    assert run_round(emu, g, (1, 0, 0), x, nodes=range(1, g.n_nodes)) == []  # node 0's frame still to come
    assert emu.on_tx(tx((1, 0, 0), 0, x), 0.01) == []  # before its input: held
    out = emu.on_input(1, 0, 0.02)  # the input arrives: the frame completes the round
    assert len(out) == g.n_nodes and all(f.missing == () for f in out)
    y = expected(g, (1, 0, 0), x)
    assert all(np.array_equal(f.values, y[:, f.node, :]) for f in out)
    assert emu.admission.counters == {"replayed": 0, "future": 0, "held": 1}


def test_a_frame_ahead_of_an_open_round_of_its_inference_is_future():
    g, emu = core()
    x = np.random.default_rng(3).normal(size=(1, g.n_nodes, 2))
    assert run_round(emu, g, (0, 0, 0), x, nodes=range(5)) == []  # round (0, 0, 0) open
    assert emu.on_tx(tx((0, 0, 1), 6, x), 0.0) == [] and emu.on_tx(tx((0, 1, 0), 6, x), 0.0) == []
    assert emu.admission.counters["future"] == 2 and set(emu.rounds) == {(0, 0, 0)}
    out = run_round(emu, g, (0, 0, 0), x, nodes=range(5, g.n_nodes))  # node 6's own frame still counts
    assert len(out) == g.n_nodes and all(f.missing == () for f in out)


def test_a_round_opened_ahead_of_its_time_is_dropped_when_the_round_before_it_opens():
    """Between two rounds of an inference nothing is open: a frame for two rounds ahead opens
    its round; the next legitimate round shows it could not be, and it is dropped, so the
    legitimate (0, 0, 2) later gets a round of its own senders only."""
    g, emu = core()
    x = np.random.default_rng(4).normal(size=(1, g.n_nodes, 2))
    forged = np.full_like(x, 7.0)
    assert len(run_round(emu, g, (0, 0, 0), x)) == g.n_nodes
    assert emu.on_tx(tx((0, 0, 2), 6, forged), 0.0) == []  # opens (0, 0, 2)
    assert len(run_round(emu, g, (0, 0, 1), x)) == g.n_nodes  # its opening drops (0, 0, 2)
    assert emu.admission.counters["future"] == 1
    out = run_round(emu, g, (0, 0, 2), x)
    assert len(out) == g.n_nodes and all(f.missing == () for f in out)
    y = expected(g, (0, 0, 2), x)
    assert all(np.array_equal(f.values, y[:, f.node, :]) for f in out)  # node 6's real frame, not the forged


@pytest.mark.parametrize("node", [12, 2**19])
def test_nodes_outside_the_graph_are_rejected_before_any_bookkeeping(node):
    g, emu = core()
    assert emu.on_input(0, node, 0.0) == [] and emu.admission.begun == {}
    assert emu.on_tx(wire.TxFrame(0, 0, 0, node, 1, np.zeros((1, 1))), 0.0) == []
    assert emu.counters["rejected"] == 1 and emu.admission.closed == {}
