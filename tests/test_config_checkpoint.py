"""Config resolution and checkpoints: bad values are named; bad files are rejected before use."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from airgnn_mesh import checkpoint as ck
from airgnn_mesh import config
from airgnn_mesh.filters import AirGNN, ModelConfig


def test_presets_resolve_and_override():
    cfg = config.resolve(
        "source-localization", "airgnn-csi", "paper", 2, config.parse_set(["channel.beta=1.5", "channel.snr_db=inf"])
    )
    assert cfg.channel.beta == 1.5 and math.isinf(cfg.channel.snr_db)
    assert cfg.model.hidden == (32, 32) and cfg.model.n_shifts == 5 and cfg.train.lr == 1e-3
    round_trip = config.RunConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert round_trip == cfg


@pytest.mark.parametrize(
    "item,needle",
    [
        ("channel.beta=abc", "abc"),
        ("channel.bogus=1", "bogus"),
        ("model.hidden=[0]", "hidden"),
        ("nosection=1", "section.key=value"),
        ("train.epochs=0", "epochs"),
        ("train.epochs=1.5", "1.5"),
        ("channel.csi=maybe", "maybe"),
        ("zzz.a=1", "zzz"),
    ],
)
def test_bad_overrides_raise_config_error_naming_the_value(item, needle):
    with pytest.raises(config.ConfigError, match=needle):
        config.resolve("source-localization", "ideal", "quick", 0, config.parse_set([item]))


def test_bad_task_mode_preset():
    with pytest.raises(config.ConfigError, match="mode"):
        config.resolve("source-localization", "magic")
    with pytest.raises(config.ConfigError, match="task"):
        config.resolve("nope", "ideal")
    with pytest.raises(config.ConfigError, match="preset"):
        config.resolve("source-localization", "ideal", "huge")


def _save(tmp_path, small_graph):
    cfg = config.resolve("source-localization", "ideal", "quick", 0)
    model = AirGNN(ModelConfig(hidden=(4,), n_shifts=2))
    path = ck.save_checkpoint(tmp_path / "model.npz", cfg.to_dict(), small_graph, model.export_weights(version=3))
    return path, model


def test_checkpoint_round_trip(tmp_path, small_graph):
    path, model = _save(tmp_path, small_graph)
    c = ck.load_checkpoint(tmp_path)
    assert c.weights.version == 3 and c.graph.n_edges == small_graph.n_edges
    np.testing.assert_array_equal(c.weights.layers[0].taps, model.layers[0].taps.detach().numpy().astype(np.float64))


def test_corrupt_checkpoints_are_rejected(tmp_path, small_graph):
    path, _ = _save(tmp_path, small_graph)
    raw = bytearray(path.read_bytes())
    # flip one byte inside an array payload: the zip may still open, the checksum must not match
    for offset in (len(raw) // 2, len(raw) // 3):
        bad = raw.copy()
        bad[offset] ^= 0xFF
        p = tmp_path / f"bad{offset}.npz"
        p.write_bytes(bytes(bad))
        with pytest.raises(ck.CheckpointError):
            ck.load_checkpoint(p)
    (tmp_path / "trunc.npz").write_bytes(bytes(raw[:100]))
    with pytest.raises(ck.CheckpointError, match="readable"):
        ck.load_checkpoint(tmp_path / "trunc.npz")
    with pytest.raises(ck.CheckpointError, match="no checkpoint"):
        ck.load_checkpoint(tmp_path / "missing")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ck.CheckpointError, match="meta"):
        ck.load_checkpoint(tmp_path / "other.npz")


def test_inconsistent_weights_are_rejected(small_graph):
    model = AirGNN(ModelConfig(hidden=(4, 3), n_shifts=2))
    arrays, header = ck.weights_to_arrays(model.export_weights())
    arrays["layer1/taps"] = np.zeros((3, 5, 3))  # F_in 5 does not follow layer 0's 4
    with pytest.raises(ck.CheckpointError, match="layer 1"):
        ck.weights_from_arrays(arrays, header)
    arrays, header = ck.weights_to_arrays(model.export_weights())
    arrays["layer0/bias"] = np.full(4, np.nan)
    with pytest.raises(ck.CheckpointError, match="non-finite"):
        ck.weights_from_arrays(arrays, header)
    del arrays["readout/bias"]
    with pytest.raises(ck.CheckpointError, match="readout/bias"):
        ck.weights_from_arrays(arrays, header)


def test_torch_is_not_imported_by_the_light_modules():
    import subprocess
    import sys

    code = (
        "import sys, airgnn_mesh, airgnn_mesh.channel, airgnn_mesh.local, airgnn_mesh.checkpoint, "
        "airgnn_mesh.graph; print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_both_tasks_accept_cuda_and_a_missing_gpu_is_named_before_training(tmp_path):
    import pytest
    import torch

    from airgnn_mesh.config import ConfigError, resolve
    from airgnn_mesh.train import train_run

    for task in ("flocking", "source-localization"):
        cfg = resolve(task, "ideal", overrides={"train": {"device": "cuda"}})
        assert cfg.train.device == "cuda"
        if not torch.cuda.is_available():
            with pytest.raises(ConfigError, match="no CUDA device is available"):
                train_run(cfg, tmp_path / task, progress=False)
            assert not (tmp_path / task / "model.npz").exists()
