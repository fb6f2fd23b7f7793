"""The driver's collection of outputs (airgnn_mesh/mesh/transport/driver.py) over an in-memory session."""

from __future__ import annotations

import numpy as np
from fake_zenoh import FakeSession

from airgnn_mesh import wire
from airgnn_mesh.mesh.transport.driver import ZenohDriver


def _driver(n_nodes: int = 3) -> tuple[ZenohDriver, FakeSession]:
    session = FakeSession()
    drv = ZenohDriver(session, "m", n_nodes, 1)
    drv.alive["node"] |= set(range(n_nodes))  # as the liveliness subscriber would report them
    drv.alive["emulator"].add(0)
    return drv, session


def _out(inference: int, node: int, value: float) -> bytes:
    return wire.encode(wire.OutFrame(inference, node, 1, np.full((1, 1), value)))


def test_an_output_counts_only_on_its_own_nodes_key():
    """An out frame naming another node than its key's (a node speaking for another one, which
    a certificate for out/<i> would let it do) is rejected and counted; it cannot take the
    other node's place, even when it arrives first."""
    drv, session = _driver()
    targets = drv.submit(0, np.zeros((1, 3, 1)))
    assert targets == {0, 1, 2}
    session.deliver(wire.key("m", "out", 1), _out(0, 2, 99.0))  # node 1's key, node 2's name: forged
    for node in targets:
        session.deliver(wire.key("m", "out", node), _out(0, node, float(node)))
    res = drv.collect_result(0, 1, targets, timeout_s=2.0)
    np.testing.assert_array_equal(res.outputs[0, :, 0], [0.0, 1.0, 2.0])
    assert drv.decode_rejected == 1


def test_next_inference_is_above_the_emulators_and_every_nodes_ids():
    """Ids only grow: above the emulator's largest id and every node's last finished one, so an
    emulator restarted under running nodes (its count back at -1) hands out no finished id."""
    drv, _ = _driver()
    replies: list[dict] = []
    drv.stats = lambda timeout_s=3.0: replies
    assert drv.next_inference() == 0  # nothing answered: a fresh mesh
    replies[:] = [{"role": "emulator", "max_inference": 9}, {"role": "node", "id": 0, "last_done": 7}]
    assert drv.next_inference() == 10
    replies[:] = [{"role": "emulator", "max_inference": -1}] + [
        {"role": "node", "id": i, "last_done": d} for i, d in enumerate((11, 12, -1))
    ]
    assert drv.next_inference() == 13  # the restarted emulator's -1 does not win
    replies.append({"role": "weights", "max_inference": 99, "last_done": 99})
    assert drv.next_inference() == 13  # other roles carry no inference ids
