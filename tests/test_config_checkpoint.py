"""Config resolution and checkpoints: bad values are named; bad files are rejected before use.

Last, the fuzz tests of ``checkpoint.weights_from_arrays`` and of ``config.parse_set`` / ``resolve`` /
``RunConfig.from_dict`` (strategies in fuzz_strategies.py, which says how the fuzzing works).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from fuzz_strategies import FUZZ, N_CASES, anything, finite, ignore_runtime_warnings, scalars, tiny_weights
from hypothesis import given, settings
from hypothesis import strategies as st

from airgnn_mesh import checkpoint as ck
from airgnn_mesh import config
from airgnn_mesh.checkpoint import CheckpointError, weights_from_arrays, weights_to_arrays
from airgnn_mesh.config import ConfigError, RunConfig, parse_set, resolve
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
    model = AirGNN(ModelConfig(hidden=(4,), n_shifts=2, readout=10))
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
    model = AirGNN(ModelConfig(hidden=(4, 3), n_shifts=2, readout=10))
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
        "airgnn_mesh.graph, airgnn_mesh.config, airgnn_mesh.runs, airgnn_mesh.tasks.own_data, "
        "airgnn_mesh.tasks.flocking; print('torch' in sys.modules)"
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


# ---- fuzz: weights from checkpoint arrays ----------------------------------------------------
weights_header = st.fixed_dictionaries(
    {},
    optional={
        "n_layers": st.one_of(st.integers(-1, 3), anything),
        "nonlinearities": st.one_of(
            st.lists(st.sampled_from(["relu", "tanh", "identity", "bogus"]), max_size=3), anything
        ),
        "output_nonlinearity": st.one_of(st.sampled_from(["identity", "tanh", "nope"]), anything),
        "input_scale": st.one_of(finite, anything),
        "output_scale": st.one_of(finite, anything),
        "version": st.one_of(st.integers(0, 5), anything),
        "meta": st.one_of(st.dictionaries(st.text(max_size=3), scalars, max_size=2), anything),
    },
)
shapes = st.lists(st.integers(0, 4), min_size=0, max_size=4).map(tuple)
weight_arrays = st.dictionaries(
    st.sampled_from(
        ["layer0/taps", "layer0/bias", "layer1/taps", "layer1/bias", "readout/weight", "readout/bias", "x"]
    ),
    st.one_of(
        shapes.map(lambda s: np.ones(s)),
        shapes.map(lambda s: np.full(s, np.nan)),
        st.just(np.array(["a", "b"])),
        anything,
    ),
    max_size=7,
)


@ignore_runtime_warnings
@settings(max_examples=N_CASES["weights_from_arrays"], **FUZZ)
@given(weight_arrays, st.one_of(weights_header, anything), st.booleans())
def test_weights_from_arrays_only_checkpoint_errors(arrays, header, start_valid):
    if start_valid:  # perturb a valid set instead of starting from nothing
        good, ghdr = weights_to_arrays(tiny_weights())
        arrays = {**good, **arrays}
        header = {**ghdr, **header} if isinstance(header, dict) else header
    try:
        w = weights_from_arrays(arrays, header)
    except CheckpointError:
        return
    w.validate()


# ---- fuzz: configs ------------------------------------------------------------------------------
@ignore_runtime_warnings
@settings(max_examples=N_CASES["parse_set"], **FUZZ)
@given(
    st.lists(
        st.one_of(
            st.text(max_size=20),
            st.builds(
                "{}{}{}={}".format,
                st.sampled_from(["", "model", "channel", " x "]),
                st.sampled_from(["", ".", "..", "=", ". "]),
                st.text("ab.= ", max_size=4),
                st.text(max_size=6),
            ),
        ),
        max_size=5,
    )
)
def test_parse_set_only_config_errors(items):
    try:
        out = parse_set(items)
    except ConfigError:
        return
    assert all(isinstance(kv, dict) for kv in out.values())


SECTION_KEYS = {
    "model": ["hidden", "n_shifts", "readout", "dtype", "in_features", "bogus"],
    "channel": ["fading", "snr_db", "beta", "csi", "gamma", "path_loss", "fading_block"],
    "train": ["epochs", "lr", "batch_size", "train_draws", "device", "progress"],
    "data": ["n_nodes", "n_communities", "n_train", "n_test", "zz"],
}
override_value = st.one_of(
    st.integers(-2, 50),
    st.floats(),
    st.booleans(),
    st.text(max_size=6),
    st.lists(st.integers(-1, 8), max_size=3),
    st.sampled_from(["inf", "nan", "none", "1e999", "[2,3]"]),
)
overrides = st.dictionaries(
    st.sampled_from(list(SECTION_KEYS) + ["bogus", "seed"]),
    st.one_of(
        st.dictionaries(st.sampled_from(sum(SECTION_KEYS.values(), [])), override_value, max_size=3), override_value
    ),
    max_size=3,
)


@ignore_runtime_warnings
@settings(max_examples=N_CASES["resolve"], **FUZZ)
@given(
    st.sampled_from(["source-localization", "flocking", "nope"]),
    st.sampled_from(["ideal", "gnn-air", "airgnn-nocsi", "airgnn-csi", "x"]),
    st.sampled_from(["quick", "paper", "huge"]),
    overrides,
)
def test_resolve_only_config_errors(task, mode, preset, ov):
    try:
        cfg = resolve(task, mode, preset=preset, overrides=ov)
    except ConfigError:
        return
    assert RunConfig.from_dict(cfg.to_dict()) == cfg


BASE = resolve("source-localization", "airgnn-nocsi").to_dict()


@ignore_runtime_warnings
@settings(max_examples=N_CASES["run_config_from_dict"], **FUZZ)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["task", "mode", "seed", "preset", "model", "channel", "train", "data"]),
            st.one_of(st.none(), st.sampled_from(sum(SECTION_KEYS.values(), []))),
            st.one_of(override_value, anything, st.just("__drop__")),
        ),
        min_size=1,
        max_size=4,
    )
)
def test_run_config_from_dict_only_config_errors(edits):
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in BASE.items()}
    for section, name, value in edits:
        if name is None or not isinstance(d.get(section), dict):
            if value == "__drop__":
                d.pop(section, None)
            else:
                d[section] = value
        elif value == "__drop__":
            d[section].pop(name, None)
        else:
            d[section][name] = value
    try:
        RunConfig.from_dict(d)
    except ConfigError:
        pass


@pytest.mark.parametrize("task", ["flocking", "source-localization"])
def test_every_task_accepts_every_training_option(task):
    cfg = resolve(
        task, "airgnn-nocsi", "quick", 0, {"train": {"lr_schedule": "cosine", "dead_node_probability": "0.1"}}
    )
    assert cfg.train.lr_schedule == "cosine" and cfg.train.dead_node_probability == 0.1
