"""The channel emulator's process loop (channel_emulator/service.py) over an in-memory session:
every frame it cannot use is counted in the ``rejected`` figure of its stats query, exactly once
(fuzzed frames; strategies in fuzz_strategies.py, the fake session in fake_zenoh.py).
"""

from __future__ import annotations

import queue

import numpy as np
import pytest
from fake_zenoh import FakeSession, Loop, wait
from fuzz_strategies import FUZZ, N_CASES, ignore_runtime_warnings, mutated_frame, pack
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from airgnn_mesh import channel as ch
from airgnn_mesh import wire
from airgnn_mesh.graph import Graph
from airgnn_mesh.mesh.core.emulation import EmulatorCore, Topology
from channel_emulator.service import run_emulator

pytestmark = ignore_runtime_warnings


@pytest.fixture(scope="module")
def emulator_loop():
    """``run_emulator`` of mesh "fz" on a 1-node graph: a valid tx closes its round at once,
    and the rx it publishes marks that everything queued before it was handled."""
    rxs: queue.Queue = queue.Queue()
    session = FakeSession(on_put=lambda k, p: rxs.put(wire.decode(p, expect="rx")) if "/rx/" in k else None)
    core = EmulatorCore(
        Topology(5, Graph.from_edges(1, [], []), ch.IDEAL, 0), deadline_s=30.0, alive={0}, report_rounds=True
    )
    loop = Loop(run_emulator, session, "fz", core)
    loop.rxs, loop.next_inference = rxs, 0
    yield loop
    loop.close()


def _stale_topology(version: int) -> bytes:
    return wire.encode(wire.TopologyFrame(version, Graph.from_edges(2, [0], [1]).to_arrays()))


bad_emulator_frames = st.lists(
    st.one_of(
        st.tuples(
            st.sampled_from(["tx/0", "tx/1", "tx/x"]), st.one_of(mutated_frame("tx").map(pack), st.binary(max_size=40))
        ),
        st.tuples(st.just("tx/7"), st.just(wire.encode(wire.TxFrame(0, 0, 0, 3, 1, np.ones((1, 1)))))),  # node != key
        st.tuples(
            st.just("topology"),
            st.one_of(
                mutated_frame("topology").map(pack), st.binary(max_size=40), st.integers(1, 5).map(_stale_topology)
            ),
        ),
    ),  # not newer: rejected
    min_size=1,
    max_size=6,
)


@settings(max_examples=N_CASES["emulator_counts"], **FUZZ)
@given(bad_emulator_frames)
def test_emulator_counts_every_rejected_frame(emulator_loop, frames):
    def rejected(k, p):
        if k == "topology":
            try:
                f = wire.decode(p, expect="topology")
            except wire.FrameError:
                return True
            return f.version <= 5  # a newer valid one would be adopted: not sent (drawn rarely)
        try:
            f = wire.decode(p, expect="tx")
            return f.node != wire.node_of_key(k)
        except wire.FrameError:
            return True

    frames = [(k, p) for k, p in frames if rejected(k, p)]
    assume(frames)
    s = emulator_loop.session
    before = s.stats(wire.key("fz", "stats/emulator", 0))
    for k, payload in frames:
        s.deliver(wire.key("fz", k), payload)
    inf = emulator_loop.next_inference = emulator_loop.next_inference + 1
    s.deliver(wire.key("fz", "tx/0"), wire.encode(wire.TxFrame(inf, 0, 0, 0, 1, np.full((1, 2), 0.5))))
    rx = wait(emulator_loop.rxs, f"the rx of inference {inf}")
    assert rx.round_id == (inf, 0, 0) and rx.node == 0
    after = s.stats(wire.key("fz", "stats/emulator", 0))
    assert after["rejected"] - before["rejected"] == len(frames)
    assert after["topology_version"] == 5
