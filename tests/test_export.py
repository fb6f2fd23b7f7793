"""Export of a trained AirGNN on the ideal channel (airgnn_mesh.export): torch.export, ONNX when installed."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from airgnn_mesh import config
from airgnn_mesh.export import IdealAirGNN, export_onnx, export_program
from airgnn_mesh.filters import AirGNN, ModelConfig
from airgnn_mesh.nn import load_run
from airgnn_mesh.train import train_run

HAVE_ONNX = all(importlib.util.find_spec(name) is not None for name in ("onnx", "onnxscript"))
TOLERANCE = {torch.float32: 1e-5, torch.float64: 1e-12}


def _model(dtype: str, seed: int = 0) -> AirGNN:
    torch.manual_seed(seed)
    cfg = ModelConfig(
        in_features=2,
        hidden=(6, 5),
        n_shifts=3,
        readout=4,
        output_nonlinearity="tanh",
        nonlinearity="relu",
        dtype=dtype,
    )
    model = AirGNN(cfg, input_scale=3.0, output_scale=2.0, tap_gain=1.3)
    with torch.no_grad():
        for layer in model.layers:
            layer.bias.normal_(0.0, 0.1)
    return model


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("method", ["index_add", "dense"])
def test_exported_program_equals_the_model_on_the_ideal_channel(small_graph, dtype, method):
    model = _model(dtype)
    program = export_program(model, small_graph, method)
    for batch in (1, 7):  # the batch dimension is dynamic
        x = torch.randn(batch, 12, 2, dtype=model.dtype)
        want = model(x, small_graph)
        got = program.module()(x)
        assert got.shape == (batch, 12, 4) and got.dtype == model.dtype
        torch.testing.assert_close(got, want, rtol=0, atol=TOLERANCE[model.dtype])
    assert not any("sparse" in str(node.target) for node in program.graph.nodes)  # the CSR product does not export


def test_a_trained_run_exports_saves_and_loads(tmp_path):
    """train -> load_run -> torch.export -> .pt2 file -> load -> the same outputs."""
    overrides = {
        "data": {"n_nodes": 20, "n_communities": 2, "n_train": 100, "n_val": 50, "n_test": 50, "tau_max": 10},
        "model": {"hidden": [8], "n_shifts": 2},
        "train": {"epochs": 1, "batch_size": 25, "progress": False},
    }
    train_run(config.resolve("source-localization", "airgnn-nocsi", "quick", 0, overrides), tmp_path, progress=False)
    _, ckpt, model = load_run(tmp_path)
    path = tmp_path / "model.pt2"
    torch.export.save(export_program(model, ckpt.graph), path)
    loaded = torch.export.load(path).module()
    x = torch.randn(5, 20, 1, dtype=model.dtype)
    torch.testing.assert_close(loaded(x), model(x, ckpt.graph), rtol=0, atol=TOLERANCE[model.dtype])


def test_ideal_module_refuses_an_unknown_shift_method(small_graph):
    with pytest.raises(ValueError, match="method must be one of"):
        IdealAirGNN(_model("float32"), small_graph, "sparse")


def test_onnx_export_names_the_missing_packages(small_graph, tmp_path, monkeypatch):
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "onnx" else real_find_spec(name))
    with pytest.raises(ImportError, match=r"needs onnx.*airgnn-mesh\[onnx\]"):
        export_onnx(_model("float32"), small_graph, tmp_path / "m.onnx")


@pytest.mark.skipif(not HAVE_ONNX, reason="the onnx extra (onnx, onnxscript) is not installed")
@pytest.mark.parametrize("method", ["index_add", "dense"])
def test_onnx_file_computes_the_model(small_graph, tmp_path, method):
    model = _model("float64")
    path = export_onnx(model, small_graph, tmp_path / "model.onnx", method)
    import onnx

    onnx.checker.check_model(onnx.load(str(path)))
    for batch in (1, 3):
        x = np.random.default_rng(batch).standard_normal((batch, 12, 2))
        if importlib.util.find_spec("onnxruntime") is not None:
            import onnxruntime

            got = onnxruntime.InferenceSession(str(path)).run(None, {"x": x})[0]
        else:
            from onnx.reference import ReferenceEvaluator

            got = ReferenceEvaluator(str(path)).run(None, {"x": x})[0]
        want = model(torch.as_tensor(x), small_graph).detach().numpy()
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_the_training_forward_does_not_export_hence_the_ideal_module(small_graph):
    """Why IdealAirGNN exists (docs/api.md, README): torch.export fails on the training path's
    sparse CSR product. Should a torch release trace it, this fails and the docs need a word."""
    model = _model("float32")

    class WithGraph(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = model

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.model(x, small_graph)

    with pytest.raises(Exception, match="(?i)device|sparse|csr"):
        torch.export.export(WithGraph(), (torch.zeros(2, 12, 2),))
