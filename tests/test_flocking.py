"""Flocking task: world, expert, features, dataset, training smoke test, rollouts."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from airgnn_mesh.channel import ChannelConfig
from airgnn_mesh.config import ConfigError, resolve
from airgnn_mesh.filters import AirGNN, ChannelDraw, ModelConfig, model_from_weights
from airgnn_mesh.flocking_control import model_controller
from airgnn_mesh.tasks import flocking as fl
from airgnn_mesh.train import train_run
from airgnn_mesh.training import flocking as ft

SMALL = fl.FlockingConfig(
    n_robots=10, n_steps=20, n_train=6, n_val=2, n_test=3, eval_trajectories=2, init_spacing_m=0.7
)
MODEL = ModelConfig(in_features=6, hidden=(8,), n_shifts=3, nonlinearity="tanh", readout=2)


def small_run(mode: str = "ideal", **over):
    ov = {
        "data": {
            "n_robots": 10,
            "n_steps": 20,
            "n_train": 6,
            "n_val": 2,
            "n_test": 3,
            "eval_trajectories": 2,
            "init_spacing_m": 0.7,
        },
        "model": {"hidden": [8], "n_shifts": 3},
        "train": {"epochs": 3, "progress": False},
    }
    for k, v in over.items():
        ov.setdefault(k, {}).update(v)
    return resolve("flocking", mode, "quick", 0, ov)


# ---- physics --------------------------------------------------------------------------------
def test_clip_both_signs():
    a = np.array([[-100.0, 100.0], [-3.0, 3.0]])
    np.testing.assert_array_equal(fl.clip_accel(a, 10.0), [[-10.0, 10.0], [-3.0, 3.0]])
    pos, vel = np.zeros((2, 2)), np.zeros((2, 2))
    p1, v1 = fl.integrate(pos, vel, a, 0.1, 10.0)
    np.testing.assert_allclose(v1, [[-1.0, 1.0], [-0.3, 0.3]])
    np.testing.assert_allclose(p1, 0.5 * 0.01 * np.array([[-10.0, 10.0], [-3.0, 3.0]]))


def test_world_step_is_double_integrator():
    world = fl.World(SMALL)
    s = fl.FlockState(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[1.0, -2.0], [0.0, 0.5]]))
    s1 = world.step(s, np.array([[2.0, 0.0], [0.0, -50.0]]))
    dt, amax = SMALL.sampling_time_s, SMALL.accel_max
    np.testing.assert_allclose(s1.vel, [[1.0 + 2 * dt, -2.0], [0.0, 0.5 - amax * dt]])
    np.testing.assert_allclose(s1.pos, [[dt + 0.5 * dt * dt * 2, -2 * dt], [1.0, 0.5 * dt - 0.5 * dt * dt * amax]])
    assert s1.t == 1


# ---- features and expert ----------------------------------------------------------------------
def test_features_match_hand_computation_three_robots():
    # robots 0-1 are 1 m apart, 1-2 are 1.2 m apart, 0-2 are 2.2 m apart (> R = 1.5: not neighbours)
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.2]])
    vel = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 2.0]])
    got = fl.local_features(pos, vel, 1.5)
    want = np.zeros((3, 6))
    for i, nbrs in ((0, [1]), (1, [0, 2]), (2, [1])):
        for j in nbrs:
            r = pos[i] - pos[j]
            d = np.linalg.norm(r)
            want[i, 0:2] += vel[i] - vel[j]
            want[i, 2:4] += r / d**4
            want[i, 4:6] += r / d**2
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # spot values: robot 0 sees robot 1 only
    np.testing.assert_allclose(got[0], [1.0, -1.0, -1.0, 0.0, -1.0, 0.0])


def test_expert_equals_local_formula_when_all_within_radius():
    cfg = dataclasses.replace(SMALL, repel_radius_m=1.5, accel_max=1e9)
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 0.9, size=(5, 2))  # every pair closer than 1.5 m
    vel = rng.normal(size=(5, 2))
    f = fl.local_features(pos, vel, cfg.comm_radius_m)
    np.testing.assert_allclose(fl.expert_accel(pos, vel, cfg), -f[:, 0:2] + 2 * f[:, 2:4] + 2 * f[:, 4:6], rtol=1e-9)


def test_expert_reduces_velocity_variance_without_collisions():
    cfg = fl.FlockingConfig()
    pos0, vel0 = fl.initial_states(np.random.default_rng(0), cfg, 3)
    assert fl.min_distance(pos0).min() >= cfg.init_min_dist_m
    traj = fl.rollout(fl.expert_controller(cfg), pos0, vel0, cfg)
    var = traj.velocity_variance_curve()  # (3, T+1)
    assert var.shape == (3, cfg.n_steps + 1)
    assert np.all(var[:, -1] < 0.02 * var[:, 0])
    assert traj.min_distance_curve().min() > 0.1
    assert np.all(np.abs(traj.accel) <= cfg.accel_max)


def test_initial_states_connected_and_velocity_range():
    pos, vel = fl.initial_states(np.random.default_rng(1), SMALL, 4)
    assert pos.shape == vel.shape == (4, SMALL.n_robots, 2)
    assert np.all(np.abs(vel) <= SMALL.init_vel_max + SMALL.init_vel_bias_max)
    for p in pos:
        g = fl.comm_graph(p, SMALL)
        assert g.is_symmetric() and g.n_edges > 0
        from airgnn_mesh.graph import is_connected

        assert is_connected(g.adjacency())
        assert math.isclose(g.lambda_max(), 1.0, rel_tol=1e-9)  # S = A / lambda_max


def test_velocity_variance_definition():
    vel = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 3.0], [0.0, -3.0]])
    assert fl.velocity_variance(vel) == pytest.approx((1 + 1 + 9 + 9) / 4)
    assert fl.velocity_variance(np.ones((4, 2)) * 7) == pytest.approx(0.0)


def test_config_validation_and_preset():
    cfg = resolve("flocking", "airgnn-nocsi", "quick", 0)
    assert cfg.model.hidden == (32,) and cfg.model.n_shifts == 5 and cfg.model.nonlinearity == "tanh"
    assert cfg.train.lr == 5e-4 and cfg.train.batch_size == 20
    assert cfg.data.n_robots == 50 and cfg.data.comm_radius_m == 1.5
    with pytest.raises(ConfigError, match="graph_norm"):
        resolve("flocking", "ideal", "quick", 0, {"data": {"graph_norm": "bogus"}})
    with pytest.raises(ValueError, match="init_min_dist_m"):
        fl.FlockingConfig(init_min_dist_m=2.0)


# ---- dataset ----------------------------------------------------------------------------------
def test_dataset_shapes_and_splits():
    train = ft.expert_states(SMALL, 0, "train")
    n, t = SMALL.n_robots, SMALL.n_steps
    assert train.x.shape == (SMALL.n_train * t, n, 6) and train.y.shape == (SMALL.n_train * t, n, 2)
    assert train.ptr.shape == (SMALL.n_train * t + 1,) and train.ptr[-1] == train.senders.shape[0]
    assert np.all(np.abs(train.y) <= SMALL.accel_max)
    val = ft.expert_states(SMALL, 0, "val")
    assert len(val) == SMALL.n_val * t
    p_tr, _ = fl.split_initial_states(SMALL, 0, "train")
    p_te, _ = fl.split_initial_states(SMALL, 0, "test")
    assert p_tr.shape[0] == SMALL.n_train and p_te.shape[0] == SMALL.n_test
    assert not np.allclose(p_tr[0], p_te[0])  # splits come from different keyed generators
    np.testing.assert_array_equal(fl.split_initial_states(SMALL, 0, "test")[0], p_te)  # deterministic
    # the flat edge list of a state is its radius graph
    g = fl.comm_graph(train.pos[7], SMALL)
    sl = slice(train.ptr[7], train.ptr[8])
    np.testing.assert_array_equal(train.senders[sl], g.senders)
    np.testing.assert_allclose(train.weights[sl], g.weights)
    u = train.union_graph(np.array([7, 3, 11]))
    assert u.n_nodes == 3 * n and u.n_groups == 3
    assert u.n_edges == sum(train.ptr[i + 1] - train.ptr[i] for i in (7, 3, 11))


def test_folded_feature_scale_is_exact():
    gen = torch.Generator().manual_seed(0)
    model = AirGNN(dataclasses.replace(MODEL, dtype="float64"))
    ft.init_model(model, gen)
    data = ft.expert_states(SMALL, 0, "val")
    scale = ft.feature_scale(data.x)
    deploy = model_from_weights(
        dataclasses.replace(MODEL, dtype="float64"), ft.export_controller(model, scale, 30.0, {})
    )
    idx = np.array([0, 5])
    graph = data.union_graph(idx)
    x = torch.as_tensor(data.x[idx].reshape(1, -1, 6), dtype=torch.float64)
    ch = ChannelConfig(beta=1.5, snr_db=10.0)
    a = model(x * torch.as_tensor(scale), graph, draw=ChannelDraw(ch, torch.Generator().manual_seed(4), True))
    b = deploy(x, graph, draw=ChannelDraw(ch, torch.Generator().manual_seed(4), True))
    torch.testing.assert_close(b, 30.0 * a, rtol=1e-9, atol=1e-9)


# ---- rollouts ---------------------------------------------------------------------------------
def _trained_like_model(dtype="float32"):
    model = AirGNN(dataclasses.replace(MODEL, dtype=dtype), output_scale=30.0)
    ft.init_model(model, torch.Generator().manual_seed(1))
    return model


def test_rollout_deterministic_given_seed():
    model = _trained_like_model()
    pos0, vel0 = fl.initial_states(np.random.default_rng(5), SMALL, 2)
    ideal = [fl.rollout(model_controller(model, SMALL), pos0, vel0, SMALL, n_steps=8) for _ in range(2)]
    np.testing.assert_array_equal(ideal[0].pos, ideal[1].pos)
    ch = ChannelConfig(beta=1.5, snr_db=10.0)
    runs = [
        fl.rollout(model_controller(model, SMALL, ch, torch.Generator().manual_seed(s)), pos0, vel0, SMALL, n_steps=8)
        for s in (9, 9, 10)
    ]
    np.testing.assert_array_equal(runs[0].vel, runs[1].vel)
    assert not np.allclose(runs[0].vel, runs[2].vel)
    assert not np.allclose(runs[0].vel, ideal[0].vel)


def test_keyed_rollout_matches_explicit_realizations():
    from airgnn_mesh.filters import keyed_realizations

    model = _trained_like_model("float64")
    ch = ChannelConfig(beta=1.0, snr_db=20.0)
    pos0, vel0 = fl.initial_states(np.random.default_rng(6), SMALL, 1)
    traj = fl.rollout(model_controller(model, SMALL, ch, keyed_seed=11), pos0, vel0, SMALL, n_steps=3)
    world = fl.World(SMALL)
    s = fl.FlockState(pos0[0], vel0[0])
    for t in range(3):
        g = world.graph(s)
        x = torch.as_tensor(world.features(s)[None], dtype=torch.float64)
        with torch.no_grad():
            u = model(x, g, realizations=keyed_realizations(model.cfg, g, ch, 11, t, 1))[0].numpy()
        s = world.step(s, u)
    np.testing.assert_allclose(traj.pos[0, -1], s.pos, rtol=0, atol=1e-12)


# ---- training ---------------------------------------------------------------------------------
def test_training_smoke_loss_decreases(tmp_path):
    cfg = small_run("airgnn-nocsi", train={"epochs": 4})
    m = train_run(cfg, tmp_path, progress=False)
    losses = [h["train_loss"] for h in m["history"]]
    assert losses[-1] < losses[0]
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for key in (
        "mode",
        "seed",
        "config",
        "train_seconds",
        "velocity_variance",
        "velocity_variance_expert",
        "min_distance",
    ):
        assert key in saved
    assert saved["mode"] == "airgnn-nocsi" and saved["config"]["data"]["n_robots"] == 10
    assert (tmp_path / "model.npz").exists()
    ev = ft.evaluate_flocking(tmp_path, {"channel": {"beta": 1.5}})
    assert ev["test_channel"].startswith("rayleigh(beta=1.5")
    assert math.isfinite(ev["velocity_variance"]) and len(ev["velocity_variance_curve"]) == 21
    ev_ideal = ft.evaluate_flocking(tmp_path, {"mode": "ideal"})
    assert ev_ideal["velocity_variance_expert"] == pytest.approx(saved["velocity_variance_expert"])


def test_dagger_adds_learner_states(tmp_path):
    cfg = small_run("ideal", train={"epochs": 1}, data={"dagger_rounds": 1, "dagger_trajectories": 2})
    m = train_run(cfg, tmp_path, progress=False)
    assert m["n_train_samples"] == (6 + 2) * 20 and m["epochs"] == 2


@pytest.mark.slow
def test_quick_preset_ideal_close_to_expert(tmp_path):
    torch.set_num_threads(1)
    m = train_run(resolve("flocking", "ideal", "quick", 0), tmp_path, progress=False)
    assert m["train_seconds"] < 300
    initial = m["velocity_variance_curve_expert"][0]
    assert m["velocity_variance"] < 0.15 * initial
    assert m["velocity_variance"] < 3 * m["velocity_variance_expert"]


def test_plots_write_png_and_gif(tmp_path):
    pytest.importorskip("matplotlib")
    from airgnn_mesh import flocking_plots as fp

    pos0, vel0 = fl.initial_states(np.random.default_rng(2), SMALL, 1)
    traj = fl.rollout(fl.expert_controller(SMALL), pos0, vel0, SMALL, n_steps=4)
    png = fp.plot_variance_curves(
        {"expert": traj.velocity_variance_curve()[0]}, SMALL.sampling_time_s, tmp_path / "v.png"
    )
    gif = fp.animate_swarm(traj.pos[0], traj.vel[0], SMALL.comm_radius_m, SMALL.sampling_time_s, tmp_path / "s.gif")
    assert png.read_bytes()[:4] == b"\x89PNG" and gif.read_bytes()[:3] == b"GIF"


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_flocking_trains_on_cuda_and_its_checkpoint_runs_on_the_cpu(tmp_path):
    cfg = small_run("airgnn-nocsi", train={"device": "cuda"}, data={"dagger_rounds": 1, "dagger_trajectories": 2})
    m = train_run(cfg, tmp_path, progress=False)
    assert math.isfinite(m["velocity_variance"]) and m["config"]["train"]["device"] == "cuda"
    cpu = train_run(
        small_run("airgnn-nocsi", data={"dagger_rounds": 1, "dagger_trajectories": 2}), tmp_path / "cpu", progress=False
    )
    # other draws on the GPU, the same task: both controllers shrink the velocity variance alike
    assert m["velocity_variance"] == pytest.approx(cpu["velocity_variance"], rel=0.5)
    ev = ft.evaluate_flocking(tmp_path)  # the exported controller is a CPU model
    assert ev["velocity_variance"] == pytest.approx(m["velocity_variance"])


def test_compare_flocking_table_has_the_four_methods_and_the_expert(tmp_path, capsys):
    """``airgnn-mesh compare --task flocking`` works like source localization: the four methods
    over seeds (gnn-air re-tests the ideal run over the channel) plus the expert."""
    from airgnn_mesh.cli import main

    tiny = ["--set", "data.n_robots=10", "--set", "data.n_steps=10", "--set", "data.n_train=2", "--set",
            "data.n_val=1", "--set", "data.n_test=1", "--set", "data.eval_trajectories=1", "--set",
            "model.hidden=[8]", "--set", "model.n_shifts=2", "--set", "train.epochs=1"]  # fmt: skip
    out = tmp_path / "cmp"
    argv = ["compare", "--task", "flocking", "--seeds", "2", *tiny, "--out", str(out), "--quiet", "--json"]
    assert main(argv) == 0
    table = json.loads(capsys.readouterr().out)
    assert [r["mode"] for r in table["rows"]] == ["ideal", "gnn-air", "airgnn-nocsi", "airgnn-csi", "expert"]
    for row in table["rows"]:
        v = [s["velocity_variance"] for s in row["per_seed"]]
        assert len(v) == 2 and row["velocity_variance_mean"] == pytest.approx(np.mean(v))
    ideal = json.loads((out / "ideal" / "seed-0" / "metrics.json").read_text())
    assert table["rows"][0]["per_seed"][0]["velocity_variance"] == ideal["velocity_variance"]
    assert table["rows"][1]["per_seed"][0]["run"].endswith("ideal/seed-0")  # gnn-air: no training of its own
    assert "rayleigh" in table["rows"][1]["test_channel"]
    assert "expert (global information)" in (out / "table.md").read_text()
