"""The driver's collection of outputs (airgnn_mesh/mesh/driver.py) over an in-memory session (fake_zenoh.py)."""

from __future__ import annotations

import numpy as np
from fake_zenoh import FakeSession

from airgnn_mesh import wire
from airgnn_mesh.mesh.driver import ZenohDriver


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
