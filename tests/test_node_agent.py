"""The node agent's process loop (node_agent/agent.py) over an in-memory session: every frame it
cannot use is counted in the ``rejected`` figure of its stats query, exactly once (fuzzed frames;
strategies in fuzz_strategies.py, the fake session in fake_zenoh.py).
"""

from __future__ import annotations

import queue

import numpy as np
import pytest
from fake_zenoh import FakeSession, Loop, wait
from fuzz_strategies import FUZZ, N_CASES, ignore_runtime_warnings, mutated_frame, pack, tiny_weights
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from airgnn_mesh import wire
from airgnn_mesh.mesh.transport.weights_codec import decode_weights, weights_frame
from node_agent.agent import run_node

pytestmark = ignore_runtime_warnings


@pytest.fixture(scope="module")
def node_loop():
    """``run_node`` as node 0 of mesh "fz": every tx it sends is answered at once with an rx
    of the same round (an echoing emulator), so an input completes an inference and its out
    frame marks that everything queued before it was handled."""
    outs: queue.Queue = queue.Queue()
    session: FakeSession

    def on_put(k, payload):
        if k == wire.key("fz", "tx", 0):
            tx = wire.decode(payload, expect="tx")
            session.deliver(
                wire.key("fz", "rx", 0),
                wire.encode(wire.RxFrame(tx.inference, tx.layer, tx.shift, 0, 1, np.asarray(tx.values), ())),
            )
        elif k == wire.key("fz", "out", 0):
            outs.put(wire.decode(payload, expect="out"))

    session = FakeSession(wire.encode(weights_frame(tiny_weights())), on_put)
    loop = Loop(run_node, session, "fz", 0, rx_timeout_s=30.0, weights_timeout_s=10.0)
    loop.outs = outs
    loop.next_inference = 0
    yield loop
    loop.close()


def _bad(payload: bytes, kind: str) -> bool:
    try:
        decode_weights(payload) if kind == "weights" else wire.decode(payload, expect=kind)
    except ValueError:
        return True
    return False


bad_node_frames = st.lists(
    st.one_of(
        st.tuples(
            st.just("in"),
            st.one_of(mutated_frame("in").map(pack), st.binary(max_size=40), mutated_frame("rx").map(pack)),
        ),
        st.tuples(st.just("rx"), st.one_of(mutated_frame("rx").map(pack), st.binary(max_size=40))),
        st.tuples(st.just("weights"), st.one_of(mutated_frame("weights").map(pack), st.binary(max_size=40))),
    ),
    min_size=1,
    max_size=6,
)


@settings(max_examples=N_CASES["node_agent_counts"], **FUZZ)
@given(bad_node_frames)
def test_node_agent_counts_every_rejected_frame(node_loop, frames):
    frames = [(k, p) for k, p in frames if _bad(p, k)]
    assume(frames)
    s = node_loop.session
    before = s.stats(wire.key("fz", "stats/node", 0))
    for kind, payload in frames:
        s.deliver(wire.key("fz", kind, 0) if kind != "weights" else wire.key("fz", "weights"), payload)
    inf = node_loop.next_inference = node_loop.next_inference + 1
    s.deliver(wire.key("fz", "in", 0), wire.encode(wire.InputFrame(inf, 0, np.ones((1, 1)))))
    out = wait(node_loop.outs, f"the out frame of inference {inf}")
    assert out.inference == inf and out.error is None and np.isfinite(out.values).all()
    after = s.stats(wire.key("fz", "stats/node", 0))
    assert after["rejected"] - before["rejected"] == len(frames)
    n_weights = sum(k == "weights" for k, _ in frames)
    assert after["weights_rejected"] - before["weights_rejected"] == n_weights
    assert after["decode_rejected"] - before["decode_rejected"] == len(frames) - n_weights
    assert after["weights_version"] == 1  # a bad blob never replaces the weights


def test_node_stats_report_the_last_finished_inference(node_loop):
    """``last_done`` in a node's stats is the id of its last finished inference (the driver
    continues above it, ZenohDriver.next_inference)."""
    s = node_loop.session
    inf = node_loop.next_inference = node_loop.next_inference + 5  # ids may skip
    assert s.stats(wire.key("fz", "stats/node", 0))["last_done"] < inf
    s.deliver(wire.key("fz", "in", 0), wire.encode(wire.InputFrame(inf, 0, np.ones((1, 1)))))
    assert wait(node_loop.outs, f"the out frame of inference {inf}").inference == inf
    assert s.stats(wire.key("fz", "stats/node", 0))["last_done"] == inf
