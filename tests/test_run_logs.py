"""Run directories: history.csv, TensorBoard scalars, revision and timestamp, `plot`, --config, --force."""

from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

from airgnn_mesh import config, runs
from airgnn_mesh.cli import main
from airgnn_mesh.train import train_run

SL = {
    "data": {"n_nodes": 20, "n_communities": 2, "n_train": 60, "n_val": 20, "n_test": 20, "tau_max": 10},
    "model": {"hidden": [4], "n_shifts": 1},
    "train": {"epochs": 3, "batch_size": 20, "lr": 0.01, "lr_schedule": "cosine", "progress": False},
}
FL = {
    "data": {"n_robots": 6, "n_steps": 5, "n_train": 2, "n_val": 1, "n_test": 1, "eval_trajectories": 1},
    "model": {"hidden": [4], "n_shifts": 1},
    "train": {"epochs": 2, "batch_size": 5, "val_every": 2, "progress": False},
}
SL_SET = [f"--set={s}.{k}={json.dumps(v) if isinstance(v, list) else v}" for s, kv in SL.items() for k, v in kv.items()]


@pytest.fixture(scope="module")
def sl_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sl") / "run"
    metrics = train_run(config.resolve("source-localization", "airgnn-nocsi", "quick", 0, SL), out, progress=False)
    return out, metrics


def test_history_csv_has_one_row_per_epoch_and_agrees_with_metrics(sl_run):
    out, metrics = sl_run
    with (out / runs.HISTORY_NAME).open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["step", "epoch", "train_loss", "val_loss", "val_accuracy", "lr", "wall_seconds"]
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3] and [int(r["step"]) for r in rows] == [3, 6, 9]
    h = metrics["history"]
    for i, r in enumerate(rows):
        assert float(r["train_loss"]) == pytest.approx(np.mean(h["train_loss"][3 * i : 3 * i + 3]), abs=1e-5)
        assert float(r["val_accuracy"]) == pytest.approx(h["val_accuracy"][i], abs=1e-6)
    lrs = [float(r["lr"]) for r in rows]
    assert lrs[0] < 0.01 and lrs == sorted(lrs, reverse=True)  # cosine: the lr of each epoch's last step
    walls = [float(r["wall_seconds"]) for r in rows]
    assert walls == sorted(walls) and walls[0] > 0
    name, cols = runs.read_history(out)
    assert name == "val_accuracy" and cols["epoch"].tolist() == [1.0, 2.0, 3.0]


def test_a_flocking_history_leaves_unvalidated_epochs_empty(tmp_path):
    train_run(config.resolve("flocking", "ideal", "quick", 0, FL), tmp_path, progress=False)
    name, cols = runs.read_history(tmp_path)
    assert name == "val_accel_rmse_mps2" and np.isnan(cols["val_loss"][0]) and not np.isnan(cols["val_loss"][1])


def test_metrics_record_the_code_revision_and_a_utc_timestamp(sl_run, monkeypatch, tmp_path):
    metrics = json.loads((sl_run[0] / runs.METRICS_NAME).read_text())
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", metrics["timestamp"])
    assert metrics["revision"] == runs.code_revision() and metrics["revision"]
    monkeypatch.setattr(runs.subprocess, "run", lambda *a, **k: (_ for _ in ()).throw(FileNotFoundError("git")))
    from airgnn_mesh import __version__

    assert runs.code_revision() == f"airgnn-mesh {__version__}"  # outside git, or without git


def test_tensorboard_scalars_when_tensorboard_is_installed(sl_run):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(sl_run[0] / runs.TENSORBOARD_DIR))
    acc.Reload()
    assert {"loss/train", "loss/val", "val_accuracy", "lr"} <= set(acc.Tags()["scalars"])
    assert [e.step for e in acc.Scalars("val_accuracy")] == [3, 6, 9]


def test_plot_draws_several_runs_to_a_png(sl_run, tmp_path, capsys):
    fl = tmp_path / "fl"
    train_run(config.resolve("flocking", "ideal", "quick", 0, FL), fl, progress=False)
    png = tmp_path / "curves.png"
    assert main(["plot", "--run", str(sl_run[0]), "--run", str(fl), "--out", str(png), "--title", "two runs"]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG" and "wrote" in capsys.readouterr().out
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / runs.HISTORY_NAME).write_text("step,epoch\n1,2\n")
    assert main(["plot", "--run", str(tmp_path / "bad"), "--out", str(png)]) == 2
    assert "the header must have" in capsys.readouterr().err


def test_train_refuses_a_non_empty_out_unless_force(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    argv = ["train", "--mode", "ideal", "--out", str(out), "--quiet", *SL_SET, "--set", "train.epochs=1"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists and is not empty (add --force" in err
    assert not (out / "model.npz").exists()
    assert main([*argv, "--force"]) == 0 and (out / "model.npz").exists()
    assert main(["train", "--mode", "ideal", "--out", str(out / "notes.txt"), "--quiet"]) == 2
    assert "is not a directory" in capsys.readouterr().err


def test_a_config_file_is_a_preset_that_flags_and_set_override(tmp_path, capsys):
    toml = tmp_path / "run.toml"
    toml.write_text(
        'task = "source-localization"\nmode = "airgnn-csi"\nseed = 3\n'
        "[data]\nn_nodes = 20\nn_communities = 2\nn_train = 40\nn_val = 20\nn_test = 20\ntau_max = 10\n"
        "[model]\nhidden = [4]\nn_shifts = 1\n[train]\nepochs = 1\nbatch_size = 20\nlr = 0.05\n"
        "[channel]\nbeta = 1.5\n"
    )
    out = tmp_path / "run"
    assert main(["train", "--config", str(toml), "--set", "train.lr=0.02", "--out", str(out), "--quiet", "--json"]) == 0
    cfg = json.loads((out / runs.METRICS_NAME).read_text())["config"]
    assert cfg["mode"] == "airgnn-csi" and cfg["seed"] == 3 and cfg["channel"]["beta"] == 1.5
    assert cfg["train"]["lr"] == 0.02 and cfg["data"]["n_train"] == 40  # --set beats the file
    capsys.readouterr()
    assert main(["train", "--config", str(toml), "--mode", "ideal", "--seed", "4", "--out", str(tmp_path / "b"),
                 "--quiet", "--json"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["mode"] == "ideal"  # a flag beats the file
    ev = tmp_path / "ev.toml"
    ev.write_text("[channel]\nsnr_db = 0.0\n")
    assert main(["evaluate", "--run", str(out), "--config", str(ev), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["test_channel"]["snr_db"] == 0.0
    ev.write_text("seed = 1\n")
    assert main(["evaluate", "--run", str(out), "--config", str(ev)]) == 2
    assert "evaluate cannot change it" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[train\nepochs = 1", "not valid TOML"),
        ("speed = 3\n", "unknown key 'speed'"),
        ("train = 3\n", "[train] must be a table"),
        ("seed = 'x'\n", "seed must be int"),
        ("[train]\nepochz = 1\n", "unknown key train.epochz"),
    ],
)
def test_a_bad_config_file_is_one_line(tmp_path, capsys, text, needle):
    toml = tmp_path / "bad.toml"
    toml.write_text(text)
    for argv in (["train", "--mode", "ideal", "--out", str(tmp_path / "o")], ["compare", "--out", str(tmp_path / "c")]):
        assert main([*argv, "--config", str(toml)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("airgnn-mesh: error:") and needle in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_train_needs_a_mode_from_a_flag_or_the_file(tmp_path, capsys):
    assert main(["train", "--out", str(tmp_path / "o")]) == 2
    assert "--mode" in capsys.readouterr().err


def test_the_former_command_name_evaluate_dead_still_works(sl_run, capsys):
    assert main(["evaluate-dead", "--run", str(sl_run[0]), "--fractions", "0", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["rows"][0]["n_dead"] == 0
    assert (
        "evaluate-dead-nodes"
        in __import__("subprocess")
        .run([__import__("sys").executable, "-m", "airgnn_mesh.cli", "--help"], capture_output=True, text=True)
        .stdout
    )
