"""The public library API (airgnn_mesh.nn, docs/api.md): a torch-free top level, PyG-style graphs,
unbatched inputs, dtype from ``.to()``, the shift-operator check, the default ideal channel, the
readout default, and the docstrings' examples."""

from __future__ import annotations

import dataclasses
import doctest
import importlib
import json
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import airgnn_mesh
from airgnn_mesh import channel as ch
from airgnn_mesh import config
from airgnn_mesh.nn import (
    IDEAL,
    AirGF,
    AirGNN,
    AirGSO,
    ChannelConfig,
    ChannelDraw,
    Graph,
    ModelConfig,
    ShiftOperatorWarning,
    ideal_realizations,
    model_from_weights,
)

REPO = Path(__file__).resolve().parents[1]


def test_import_airgnn_mesh_does_not_import_torch():
    """The node agents' import: the torch-free names are there, torch is loaded only by the torch API."""
    code = (
        "import sys, airgnn_mesh as a\n"
        "a.Graph, a.ChannelConfig, a.IDEAL, a.draw_realization, a.round_rng\n"
        "assert 'torch' not in sys.modules, 'import airgnn_mesh imported torch'\n"
        "a.AirGNN\n"
        "assert 'torch' in sys.modules\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        airgnn_mesh.nonexistent  # noqa: B018
    assert airgnn_mesh.AirGNN is AirGNN and "AirGSO" in dir(airgnn_mesh)


# ---- graphs ------------------------------------------------------------------------------
def _ring_edge_index(n: int) -> np.ndarray:
    src = np.r_[np.arange(n), (np.arange(n) + 1) % n]
    dst = np.r_[(np.arange(n) + 1) % n, np.arange(n)]
    return np.stack([src, dst])  # row 0 source j, row 1 target i


@pytest.mark.parametrize("as_torch", [False, True])
def test_from_edge_index_follows_pyg_convention_and_round_trips(as_torch):
    ei = np.array([[0, 0, 2], [1, 2, 1]])  # 0 -> 1, 0 -> 2, 2 -> 1
    w = np.array([0.5, 0.25, 0.125])
    g = Graph.from_edge_index(torch.as_tensor(ei) if as_torch else ei, 3, torch.as_tensor(w) if as_torch else w)
    s = g.to_dense()
    assert s[1, 0] == 0.5 and s[2, 0] == 0.25 and s[1, 2] == 0.125 and np.count_nonzero(s) == 3  # S[target, source]
    ei2, w2 = g.to_edge_index()
    assert ei2.dtype == np.int64 and ei2.shape == (2, 3)
    assert ei2.tolist() == [[0, 2, 0], [1, 1, 2]] and w2.tolist() == [0.5, 0.125, 0.25]  # sorted by target
    again = Graph.from_edge_index(torch.from_numpy(ei2), 3, torch.from_numpy(w2))
    assert np.array_equal(again.to_dense(), s)
    assert np.array_equal(Graph.from_edges(3, ei[0], ei[1], w).to_dense(), s)


def test_from_edge_index_rejects_bad_input_with_one_line_errors():
    with pytest.raises(ValueError, match=r"shape \(2, E\), got \(3, 2\)"):
        Graph.from_edge_index(np.zeros((3, 2), dtype=np.int64), 4)
    with pytest.raises(ValueError, match="integers, got dtype float64"):
        Graph.from_edge_index(np.array([[0.0, 1.5], [1.0, 0.0]]), 4)
    with pytest.raises(ValueError, match=r"out of range \[0, 2\)"):
        Graph.from_edge_index(np.array([[0, 2], [1, 0]]), 2)
    with pytest.raises(ValueError, match="duplicate edge 0->1"):
        Graph.from_edge_index(np.array([[0, 0], [1, 1]]), 2)


def test_self_loops_are_refused_with_the_physical_reason():
    ei = np.array([[0, 1, 1], [1, 0, 1]])  # 1 -> 1 is a self-loop (PyG's add_self_loops habit)
    with pytest.raises(ValueError, match="self-loop on node 1") as err:
        Graph.from_edge_index(ei, 2)
    message = str(err.value)
    assert "half-duplex" in message and "neighbours only" in message and "remove_self_loops" in message
    assert "\n" not in message
    with pytest.raises(ValueError, match=r"self-loop on node 2 \(S\[2, 2\] != 0\).*half-duplex"):
        Graph.from_dense(np.diag([0.0, 0.0, 0.5]) + np.roll(np.eye(3), 1, axis=1))


def test_spectral_norm_bounds_bracket_the_exact_norm():
    rng = np.random.default_rng(5)
    for n, p, symmetric in [(12, 0.4, True), (30, 0.2, False), (50, 0.1, True)]:
        a = (rng.random((n, n)) < p) * rng.uniform(-1, 2, (n, n))
        np.fill_diagonal(a, 0.0)
        if symmetric:
            a = np.triu(a, 1) + np.triu(a, 1).T
        g = Graph.from_dense(a)
        exact = np.linalg.norm(g.to_dense(), 2)
        lower, upper = g.spectral_norm_bounds()
        assert lower <= exact * (1 + 1e-12) and exact <= upper * (1 + 1e-12)
        assert lower >= 0.9 * exact  # 30 power-iteration steps get close on these graphs
    assert Graph.from_edges(3, [], []).spectral_norm_bounds() == (0.0, 0.0)


def test_unnormalized_graph_warns_once_naming_the_fix():
    raw = Graph.from_edge_index(_ring_edge_index(8), 8)  # ||A||_2 = 2
    x = torch.randn(2, 8, 1)
    with pytest.warns(ShiftOperatorWarning, match=r"\|\|S\|\|_2 >= 2 > 1.*graph.normalized\(\)") as record:
        AirGSO()(x, raw)
    assert record[0].filename == __file__  # points at the caller's line
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        AirGSO()(x, raw)  # once per graph
        normalized = raw.normalized()
        AirGNN(ModelConfig(hidden=(3,), n_shifts=2))(x, normalized)  # ||S||_2 = 1: silent
        AirGF(1, 2, 2)(x, Graph.from_edge_index(_ring_edge_index(8), 8, np.full(16, 0.5)))
    with pytest.warns(ShiftOperatorWarning):
        AirGNN(ModelConfig(hidden=(3,), n_shifts=2))(x, Graph.from_edge_index(_ring_edge_index(8), 8))


# ---- layers -------------------------------------------------------------------------------
def test_single_layer_defaults_to_the_ideal_channel(small_graph):
    layer = AirGF(2, 3, n_shifts=3, dtype=torch.float64)
    x = torch.randn(4, 12, 2, dtype=torch.float64)
    reals = ideal_realizations(ModelConfig(in_features=2, hidden=(3,), n_shifts=3), small_graph, 4, "cpu", x.dtype)[0]
    assert torch.equal(layer(x, small_graph), layer(x, small_graph, reals))
    assert torch.equal(layer(x, small_graph), layer(x, small_graph, draw=ChannelDraw(IDEAL, torch.Generator())))
    s = torch.as_tensor(small_graph.to_dense())
    torch.testing.assert_close(AirGSO()(x, small_graph), s @ x, rtol=0, atol=1e-15)


def test_air_shift_draws_from_its_generator(small_graph):
    channel = ChannelConfig(beta=1.0, snr_db=20.0)
    x = torch.randn(3, 12, 2, dtype=torch.float64)
    got = AirGSO()(x, small_graph, draw=ChannelDraw(channel, torch.Generator().manual_seed(4), per_sample=True))
    real = ch.draw_realization_torch(torch.Generator().manual_seed(4), small_graph, channel, 3, 2, True, "cpu", x.dtype)
    assert torch.equal(got, ch.apply(x, real, small_graph))
    assert not torch.allclose(got, AirGSO()(x, small_graph))
    layer = AirGF(2, 4, n_shifts=2, dtype=torch.float64)
    a = layer(x, small_graph, draw=ChannelDraw(channel, torch.Generator().manual_seed(9)))  # one draw per batch
    gen = torch.Generator().manual_seed(9)
    reals = [ch.draw_realization_torch(gen, small_graph, channel, 3, 2, False, "cpu", x.dtype) for _ in range(2)]
    assert torch.equal(a, layer(x, small_graph, reals))
    assert not torch.allclose(a, layer(x, small_graph))


def test_unbatched_inputs_equal_a_batch_of_one(small_graph):
    x = torch.randn(12, 2, dtype=torch.float64)
    layer = AirGF(2, 5, n_shifts=2, dtype=torch.float64)
    assert torch.equal(layer(x, small_graph), layer(x[None], small_graph)[0])
    assert torch.equal(AirGSO()(x, small_graph), AirGSO()(x[None], small_graph)[0])
    torch.manual_seed(0)
    model = AirGNN(ModelConfig(in_features=2, hidden=(4, 4), n_shifts=2, readout=3, dtype="float64"))
    assert model(x, small_graph).shape == (12, 3)
    assert torch.equal(model(x, small_graph), model(x[None], small_graph)[0])
    draw = lambda: ChannelDraw(ChannelConfig(snr_db=10.0), torch.Generator().manual_seed(3))  # noqa: E731
    assert torch.equal(model(x, small_graph, draw=draw()), model(x[None], small_graph, draw=draw())[0])
    for bad in (torch.randn(12), torch.randn(1, 1, 12, 2), torch.randn(11, 2), torch.randn(12, 3)):
        with pytest.raises(ValueError, match="shape"):
            model(bad, small_graph)
    with pytest.raises(ValueError, match=r"\(N, F\)"):
        layer(torch.randn(2, 12, 2, 1), small_graph)


def test_dtype_and_device_follow_to(small_graph):
    """model.double() (or .to(torch.float64)) runs in float64, exactly as a float64-built model."""
    torch.manual_seed(1)
    cfg = ModelConfig(in_features=1, hidden=(4, 4), n_shifts=2, readout=3)
    cfg64 = dataclasses.replace(cfg, dtype="float64")
    x = torch.randn(2, 12, 1)
    channel = ChannelConfig(beta=1.0, snr_db=30.0)
    draws = (dict, lambda: {"draw": ChannelDraw(channel, torch.Generator().manual_seed(2))})
    for tap_gain in (1.0, 1.25):
        model = AirGNN(cfg, input_scale=3.0, tap_gain=tap_gain)
        reference = model_from_weights(cfg64, model.export_weights(), tap_gain=tap_gain)
        model.double()
        assert model.dtype == torch.float64
        for draw in draws:
            got, want = model(x, small_graph, **draw()), reference(x, small_graph, **draw())
            assert got.dtype == torch.float64
            if tap_gain == 1.0:  # theta = alpha: the same float64 numbers, the same computation
                assert torch.equal(got, want)
            else:  # alpha = theta / c^k rounded once in float32 before the conversion
                torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)
        model.to(torch.float32)
        assert model(x, small_graph).dtype == torch.float32
    layer = AirGF(1, 2, n_shifts=1).to(torch.float64)
    assert layer(x, small_graph).dtype == torch.float64


def test_readout_default_is_none_and_the_tasks_say_theirs(small_graph):
    model = AirGNN(ModelConfig(hidden=(6, 5), n_shifts=1))
    assert model.readout_weight is None and model(torch.randn(2, 12, 1), small_graph).shape == (2, 12, 5)
    for preset in config.PRESETS:
        assert config.resolve("source-localization", "ideal", preset).model.readout == 10
        assert config.resolve("flocking", "ideal", preset).model.readout == 2


# ---- docs ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "module",
    ["airgnn_mesh.nn", "airgnn_mesh.filters", "airgnn_mesh.graph", "airgnn_mesh.export", "airgnn_mesh.channel"],
)
def test_docstring_examples_run(module):
    import airgnn_mesh.nn as api

    globs = {**vars(api), "torch": torch, "ch": ch}
    result = doctest.testmod(importlib.import_module(module), extraglobs=globs, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_public_names_have_documented_equations_args_and_examples():
    import airgnn_mesh.nn as api

    for name in ("AirGSO", "AirGF", "AirGNN"):
        doc = getattr(api, name).__doc__
        assert "eq." in doc and "Args" in doc and "Shapes" in doc and ">>>" in doc, name
    for fn in (Graph.from_edge_index, Graph.from_dense, api.ModelConfig, api.ChannelDraw, api.export_program):
        assert ">>>" in fn.__doc__, fn
    assert "Example" in api.load_run.__doc__
    for name in api.__all__:
        assert getattr(api, name).__doc__ if callable(getattr(api, name)) else True, name


def test_api_doc_code_blocks_run():
    """docs/api.md's ```python blocks run as written (```py blocks need a trained run and are not run)."""
    text = (REPO / "docs" / "api.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 2
    for block in blocks:
        exec(compile(block, "docs/api.md", "exec"), {})


def test_example_layer_in_own_loop_runs_and_learns():
    done = subprocess.run(
        [sys.executable, str(REPO / "examples" / "01_layer_in_own_loop.py"), "--epochs", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=REPO,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["epochs"] == 2 and result["n_edges"] > 0
    assert result["test_mse_air"] < 0.5 * result["test_mse_start"]
    assert result["test_mse_ideal"] < 0.5 * result["test_mse_start"]
