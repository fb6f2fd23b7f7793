"""centralized == in-process mesh == Zenoh mesh, float64, 12 nodes, ideal / no-CSI / CSI.

One test body, two runtimes (a fixture): the in-process transport (no network, fast) and real
processes over Zenoh (``mesh`` marker). Both go through the same keyed draws
(``round_rng(seed, inference, layer, shift)``) as the centralized reference. The Zenoh
mesh's emulator draws every round ahead on its worker thread (``draw_ahead_min=1``).
"""

import itertools

import numpy as np
import pytest
from mesh_fixtures import CHANNELS, ZenohMesh, assert_no_process_left, channel_dict, inputs, make_run_dir

from airgnn_mesh import wire
from airgnn_mesh.mesh.apps.reference import CentralizedReference
from airgnn_mesh.mesh.core.inprocess import InProcessMesh

SEED = 7


class InProcessRuntime:
    def __init__(self, ckpt):
        self.ckpt = ckpt

    def configure(self, channel, graph=None):
        self.mesh = InProcessMesh(graph or self.ckpt.graph, self.ckpt.weights, channel, SEED)

    def infer(self, inference, x):
        return self.mesh.infer(inference, x)


class ZenohRuntime:
    def __init__(self, zmesh):
        self.zmesh = zmesh
        if not hasattr(zmesh, "versions"):  # topology versions only grow over the mesh's life
            zmesh.versions = itertools.count(2)

    def configure(self, channel, graph=None):
        g = graph or self.zmesh.ckpt.graph
        self.zmesh.driver.set_topology(
            wire.TopologyFrame(next(self.zmesh.versions), g.to_arrays(), channel_dict(channel), SEED)
        )

    def infer(self, inference, x):
        return self.zmesh.driver.infer(inference, x, timeout_s=20)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return make_run_dir(tmp_path_factory.mktemp("run"), "nocsi")


@pytest.fixture(scope="module")
def zenoh_mesh(run_dir):
    zm = ZenohMesh(run_dir, 12, mesh="equiv", draw_ahead_min=1)  # every round drawn ahead (RoundDraws)
    try:
        yield zm
    finally:
        assert_no_process_left(zm.close())


_ids = itertools.count(0)


@pytest.fixture(params=["inprocess", pytest.param("zenoh", marks=pytest.mark.mesh)])
def runtime(request, run_dir):
    from airgnn_mesh.checkpoint import load_checkpoint

    if request.param == "inprocess":
        return InProcessRuntime(load_checkpoint(run_dir))
    return ZenohRuntime(request.getfixturevalue("zenoh_mesh"))


@pytest.mark.parametrize("channel", list(CHANNELS))
def test_mesh_equals_centralized(runtime, run_dir, channel):
    from airgnn_mesh.checkpoint import load_checkpoint

    ckpt = load_checkpoint(run_dir)
    cfg = CHANNELS[channel]
    runtime.configure(cfg)
    ref = CentralizedReference(ckpt.weights, ckpt.graph, cfg, SEED)
    for batch in (1, 5):
        inference = next(_ids)
        x = inputs(batch, seed=inference)  # (B, 12, 1)
        out, missing = runtime.infer(inference, x)
        want = ref.outputs(inference, x)
        assert out.shape == want.shape == (batch, 12, 2)
        assert missing == set()
        assert np.max(np.abs(out - want)) < 1e-9
        assert np.max(np.abs(want)) > 1e-3  # not trivially zero
    if not cfg.is_ideal:  # the draws matter: another seed gives other outputs
        other = CentralizedReference(ckpt.weights, ckpt.graph, cfg, SEED + 1).outputs(inference, x)
        assert np.max(np.abs(other - want)) > 1e-6
    if isinstance(runtime, ZenohRuntime):  # the emulator used rounds it drew ahead
        emu = next(st for st in runtime.zmesh.driver.stats() if st.get("role") == "emulator")
        assert emu["drawn_ahead"] > 0 and emu["drawn_at_close"] == 0


def test_topology_change_between_inferences(runtime, run_dir):
    """A new graph (same nodes, other edges) applies from the next inference on."""
    from mesh_fixtures import tiny_graph

    from airgnn_mesh.checkpoint import load_checkpoint

    ckpt = load_checkpoint(run_dir)
    other = tiny_graph(seed=11)
    assert other.n_edges != ckpt.graph.n_edges or not (other.senders == ckpt.graph.senders).all()
    cfg = CHANNELS["nocsi"]
    for graph in (other, ckpt.graph):
        runtime.configure(cfg, graph)
        inference = next(_ids)
        x = inputs(2, seed=inference)
        out, _ = runtime.infer(inference, x)
        assert np.max(np.abs(out - CentralizedReference(ckpt.weights, graph, cfg, SEED).outputs(inference, x))) < 1e-9
