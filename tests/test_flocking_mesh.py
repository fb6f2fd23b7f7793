"""Flocking in closed loop over the mesh == the centralized rollout on the same keyed draws.

8 robots, 10 steps, a tiny float64 model (one layer, F = 4, K = 2), ideal / no-CSI / CSI /
CSI with path loss. One test body, two runtimes: the in-process transport (default suite) and
the real Zenoh processes (``mesh`` marker); the world simulator is this test process.
"""

import itertools

import numpy as np
import pytest
from mesh_fixtures import CHANNELS, ZenohMesh, assert_no_process_left

from airgnn_mesh.mesh.apps.flocking_loop import (
    InProcessTransport,
    ZenohTransport,
    centralized_rollout,
    max_abs_diff,
    mesh_rollout,
)
from airgnn_mesh.tasks import flocking as fl

N_ROBOTS, STEPS, SEED = 8, 10, 5
CFG = fl.FlockingConfig(n_robots=N_ROBOTS)


def tiny_flocking_weights():
    import torch

    from airgnn_mesh.filters import AirGNN, ModelConfig

    torch.manual_seed(0)
    mcfg = ModelConfig(in_features=6, hidden=(4,), n_shifts=2, nonlinearity="tanh", readout=2, dtype="float64")
    model = AirGNN(mcfg, input_scale=0.2, output_scale=5.0)
    with torch.no_grad():
        for layer in model.layers:
            layer.bias.uniform_(-0.3, 0.3)
    return model.export_weights(version=1)


def initial_state():
    return fl.World(CFG).initial_state(np.random.default_rng(11))


@pytest.fixture(scope="module")
def weights():
    return tiny_flocking_weights()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, weights):
    from airgnn_mesh.checkpoint import save_checkpoint
    from airgnn_mesh.config import resolve

    path = tmp_path_factory.mktemp("flrun")
    run = resolve(
        "flocking",
        "airgnn-nocsi",
        preset="quick",
        seed=SEED,
        overrides={"model": {"hidden": [4], "n_shifts": 2, "dtype": "float64"}, "data": {"n_robots": N_ROBOTS}},
    )
    save_checkpoint(path / "model.npz", run.to_dict(), fl.comm_graph(initial_state().pos, CFG), weights)
    return path


@pytest.fixture(scope="module")
def zenoh_mesh(run_dir):
    zm = ZenohMesh(run_dir, N_ROBOTS, mesh="flock")
    try:
        yield zm
    finally:
        assert_no_process_left(zm.close())


_bases = itertools.count(0, STEPS)  # inference ids (and topology versions) only grow over a mesh's life


@pytest.fixture(params=["inprocess", pytest.param("zenoh", marks=pytest.mark.mesh)])
def transport(request, weights):
    if request.param == "inprocess":
        return InProcessTransport(weights, N_ROBOTS)
    return ZenohTransport(request.getfixturevalue("zenoh_mesh").driver, timeout_s=20.0)


@pytest.mark.parametrize("channel", list(CHANNELS))
def test_flocking_mesh_rollout_equals_centralized(transport, weights, channel):
    cfg = CHANNELS[channel]
    state0 = initial_state()
    base = next(_bases)
    m = mesh_rollout(transport, CFG, state0, STEPS, cfg, SEED, inference_base=base)
    c_traj, c_actions = centralized_rollout(weights, CFG, state0, STEPS, cfg, SEED, inference_base=base)
    assert m.traj.pos.shape == c_traj.pos.shape == (1, STEPS + 1, N_ROBOTS, 2)
    assert m.actions.shape == c_actions.shape == (STEPS, N_ROBOTS, 2)
    assert m.missing == set()
    diff = max_abs_diff(m.traj, m.actions, c_traj, c_actions)
    assert diff < 1e-9, diff
    assert np.max(np.abs(c_actions)) > 1e-2  # the controller acts
    assert np.max(np.abs(m.traj.vel[0, -1] - m.traj.vel[0, 0])) > 1e-4  # and the swarm moves under it
    # the graph changes over the rollout's states (a time-varying topology was exercised)
    graphs = [fl.comm_graph(p, CFG) for p in m.traj.pos[0]]
    assert any(not np.array_equal(g.weights, graphs[0].weights) for g in graphs[1:])
    if not cfg.is_ideal:  # the keyed draws matter: other inference ids give other actions
        _, other = centralized_rollout(weights, CFG, state0, STEPS, cfg, SEED, inference_base=base + 1000)
        assert np.max(np.abs(other - c_actions)) > 1e-6


@pytest.mark.parametrize(
    "argv,msg",
    [
        (["demo", "flocking", "--robots", "1"], "argument --robots: must be >= 2, got "),
        (["demo", "flocking", "--steps", "0"], "argument --steps: must be >= 1, got "),
        (["demo", "--robots", "8"], "--robots and --steps only apply to 'demo flocking'"),
    ],
)
def test_demo_flocking_bad_flags_exit_2_with_one_line(tmp_path, capsys, argv, msg):
    from airgnn_mesh.cli import main

    code = main([*argv, "--run", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("airgnn-mesh: error:") and msg in err and err.count("\n") == 1
