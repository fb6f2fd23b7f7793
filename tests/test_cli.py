"""CLI: bad flags, values and files give one line on stderr and exit 2; train/evaluate work."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from airgnn_mesh.cli import main

TINY_SET = [
    "--set",
    "data.n_nodes=20",
    "--set",
    "data.n_communities=2",
    "--set",
    "data.n_train=100",
    "--set",
    "data.n_val=40",
    "--set",
    "data.n_test=40",
    "--set",
    "model.hidden=[4]",
    "--set",
    "model.n_shifts=1",
    "--set",
    "train.epochs=1",
    "--set",
    "train.batch_size=20",
]


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["train", "--mode", "magic", "--out", "x"], "magic"),
        (["train", "--mode", "ideal"], "--out"),
        (["train", "--mode", "ideal", "--out", "x", "--set", "channel.beta=-1"], "beta"),
        (["train", "--mode", "ideal", "--out", "x", "--set", "channel.beta"], "section.key=value"),
        (["train", "--mode", "ideal", "--out", "x", "--preset", "huge"], "huge"),
        (["train", "--mode", "ideal", "--out", "x", "--seed", "abc"], "abc"),
        (["evaluate", "--run", "/nonexistent/run"], "no checkpoint"),
        (["frobnicate"], "frobnicate"),
        (["bench"], "bench"),
        (["compare", "--seeds", "0"], "--seeds"),
    ],
)
def test_bad_usage_is_one_line_and_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("airgnn-mesh: error:") and needle in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_corrupt_checkpoint_via_cli(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "model.npz").write_bytes(b"not a zip file")
    assert main(["evaluate", "--run", str(run)]) == 2
    err = capsys.readouterr().err
    assert "not a readable checkpoint" in err and err.count("\n") == 1


def test_train_then_evaluate(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["train", "--mode", "airgnn-csi", "--out", str(out), "--quiet", "--json", *TINY_SET]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mode"] == "airgnn-csi" and (out / "model.npz").exists()
    assert main(["evaluate", "--run", str(out), "--set", "channel.gamma=0.3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["test_channel"]["gamma"] == 0.3 and result["test_channel"]["csi"] is True


def test_console_entry_point_help_runs_without_traceback():
    out = subprocess.run([sys.executable, "-m", "airgnn_mesh.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "train" in out.stdout and "evaluate" in out.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "airgnn_mesh.cli", "train", "--mode", "ideal", "--out", "x", "--bogus"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--bogus" in bad.stderr
