"""The GPU path (both tasks through `train_run`, the sweep with --device cuda); skipped without CUDA."""

from __future__ import annotations

import json

import pytest
import torch

from airgnn_mesh.cli import main
from airgnn_mesh.experiments.executors import ray_available

pytestmark = [pytest.mark.gpu, pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")]


def _devices(out) -> set[str]:
    units = [json.loads(p.read_text()) for p in (out / "units").glob("*/unit.json")]
    return {u["spec"]["config"]["train"]["device"] for u in units if u["kind"] == "train"}


def test_reproduce_both_tasks_on_cuda(tmp_path):
    out = tmp_path / "cuda"
    assert (
        main(["reproduce", "fig1", "fig7", "--scale", "tiny", "--seeds", "1", "--device", "cuda", "--out", str(out)])
        == 0
    )
    assert _devices(out) == {"cuda"}
    metrics = [json.loads(p.read_text()) for p in (out / "units").glob("*/run/metrics.json")]
    sl = [m for m in metrics if m.get("task") != "flocking"]
    assert sl and all(m["environment"]["device"].startswith("cuda") for m in sl)


@pytest.mark.skipif(not ray_available(), reason="ray (the cluster extra) is not installed")
def test_reproduce_on_ray_with_one_gpu_per_unit(tmp_path):
    out = tmp_path / "ray-cuda"
    assert (
        main(
            [
                "reproduce",
                "fig1",
                "--scale",
                "tiny",
                "--seeds",
                "1",
                "--device",
                "cuda",
                "--executor",
                "ray",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert _devices(out) == {"cuda"}
