"""Every ``airgnn-mesh`` command with a bad flag, a missing file and a corrupt checkpoint:
one line ``airgnn-mesh: error: ...`` on stderr, a non-zero exit, no
traceback, and nothing started (each case fails before any training, process or network wait).

The matrix (``CASES``): every command x {bad flag, missing file, corrupt checkpoint}, plus
bad values where a command has no file input. Where a cell does not apply it says why:
``train``, ``compare`` and ``bench train`` read no checkpoint (their file case is an output
directory that cannot be created); ``demo`` trains a model when the run has none, so its
"missing file" is a run directory whose checkpoint path is a directory; ``reproduce`` reads
no checkpoint, its corrupt input is the output directory's ``calls.json`` (and for
``reproduce-merge`` a figure's JSON).
All in-process via ``airgnn_mesh.cli.main`` except one subprocess check of the console
entry point (a real interpreter, real stderr).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from airgnn_mesh.cli import main

NOWHERE = "tcp/127.0.0.1:9"  # discard port: nothing listens there (connects fail at once)
TINY = [
    "--set",
    "data.n_nodes=20",
    "--set",
    "data.n_communities=2",
    "--set",
    "data.n_train=20",
    "--set",
    "data.n_val=10",
    "--set",
    "data.n_test=10",
    "--set",
    "model.hidden=[2]",
    "--set",
    "model.n_shifts=1",
    "--set",
    "train.epochs=1",
    "--set",
    "train.batch_size=10",
]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("badinput")
    corrupt = root / "corrupt"
    corrupt.mkdir()
    (corrupt / "model.npz").write_bytes(b"PK\x03\x04 this is not a zip archive")
    truncated = root / "truncated"
    truncated.mkdir()
    from mesh_fixtures import make_run_dir

    good = make_run_dir(root / "good")
    blob = (good / "model.npz").read_bytes()
    (truncated / "model.npz").write_bytes(blob[: len(blob) // 2])
    tampered = root / "tampered"
    tampered.mkdir()
    mid = len(blob) // 2  # flip a byte in the middle of the file: the zip CRC or the checksum fails
    (tampered / "model.npz").write_bytes(blob[:mid] + bytes([blob[mid] ^ 0xFF]) + blob[mid + 1 :])
    dirckpt = root / "dirckpt"
    (dirckpt / "model.npz").mkdir(parents=True)
    a_file = root / "a-file"
    a_file.write_text("x")
    garbage_cfg = root / "garbage.json5"
    garbage_cfg.write_text("{ mode: ")
    repro = root / "repro"
    repro.mkdir()
    (repro / "calls.json").write_text("{not json")
    (repro / "fig2_accuracy_vs_beta.json").write_text("{not json")
    return {
        "corrupt": str(corrupt),
        "truncated": str(truncated),
        "tampered": str(tampered),
        "good": str(good),
        "missing": str(root / "no-such-run"),
        "dirckpt": str(dirckpt),
        "under_file": str(a_file / "sub"),
        "garbage_cfg": str(garbage_cfg),
        "missing_cfg": str(root / "none.json5"),
        "repro": str(repro),
    }


def C(*argv):
    return list(argv)


# (id, argv with {placeholders}, a word the message must contain)
CASES = [
    # train
    ("train-flag", C("train", "--mode", "ideal", "--out", "{under_file}", "--bogus"), "--bogus"),
    ("train-value", C("train", "--mode", "ideal", "--out", "x", "--set", "train.epochs=0"), "epochs"),
    ("train-out-under-file", C("train", "--mode", "ideal", "--out", "{under_file}", "--quiet", *TINY), "a-file"),
    # evaluate
    ("evaluate-flag", C("evaluate", "--run", "{good}", "--bogus"), "--bogus"),
    ("evaluate-missing", C("evaluate", "--run", "{missing}"), "no checkpoint"),
    ("evaluate-corrupt", C("evaluate", "--run", "{corrupt}"), "not a readable checkpoint"),
    ("evaluate-truncated", C("evaluate", "--run", "{truncated}"), "checkpoint"),
    ("evaluate-tampered", C("evaluate", "--run", "{tampered}"), "model.npz"),
    ("evaluate-bad-channel", C("evaluate", "--run", "{good}", "--test-channel", "warp"), "warp"),
    # compare
    # evaluate-dead
    ("evaluate-dead-nodes-flag", C("evaluate-dead-nodes", "--run", "{good}", "--bogus"), "--bogus"),
    ("evaluate-dead-nodes-missing", C("evaluate-dead-nodes", "--run", "{missing}"), "no checkpoint"),
    ("evaluate-dead-nodes-corrupt", C("evaluate-dead-nodes", "--run", "{corrupt}"), "not a readable checkpoint"),
    ("evaluate-dead-nodes-tampered", C("evaluate-dead-nodes", "--run", "{tampered}"), "model.npz"),
    ("evaluate-dead-nodes-fraction", C("evaluate-dead-nodes", "--run", "{good}", "--fractions", "0", "1.5"), "1.5"),
    ("evaluate-dead-nodes-sets", C("evaluate-dead-nodes", "--run", "{good}", "--sets", "0"), "got 0"),
    ("compare-flag", C("compare", "--bogus"), "--bogus"),
    ("compare-config-missing", C("compare", "--config", "{missing}/c.toml"), "no such file"),
    # train: --config, --force
    (
        "train-config-missing",
        C("train", "--mode", "ideal", "--out", "{missing}", "--config", "{missing}/c.toml"),
        "no such file",
    ),
    ("train-out-not-empty", C("train", "--mode", "ideal", "--out", "{good}", *TINY), "add --force"),
    ("evaluate-config-missing", C("evaluate", "--run", "{good}", "--config", "{missing}/c.toml"), "no such file"),
    # plot
    ("plot-flag", C("plot", "--run", "{good}", "--out", "p.png", "--bogus"), "--bogus"),
    ("plot-missing", C("plot", "--run", "{missing}", "--out", "{missing}/p.png"), "has no history.csv"),
    ("plot-not-png", C("plot", "--run", "{good}", "--out", "{missing}/p.pdf"), "writes a PNG"),
    ("compare-value", C("compare", "--seeds", "0"), "--seeds"),
    ("train-threads", C("train", "--mode", "ideal", "--out", "{under_file}", "--threads", "0"), "--threads"),
    ("chaos-flag", C("chaos", "--bogus"), "--bogus"),
    ("chaos-value", C("chaos", "--scenarios", "baseline,nope"), "nope"),
    ("chaos-run", C("chaos", "--run", "{corrupt}"), "checkpoint"),
    ("compare-out-under-file", C("compare", "--seeds", "1", "--out", "{under_file}", "--quiet", *TINY), "a-file"),
    # bench train
    ("bench-train-flag", C("bench", "train", "--bogus"), "--bogus"),
    ("bench-train-value", C("bench", "train", "--repeats", "0"), "--repeats"),
    ("bench-train-type", C("bench", "train", "--steps", "many"), "many"),
    # bench mesh
    ("bench-mesh-flag", C("bench", "mesh", "--bogus"), "--bogus"),
    ("bench-mesh-value", C("bench", "mesh", "--nodes", "0"), "--nodes"),
    ("bench-mesh-blocks", C("bench", "mesh", "--nodes", "4", "--blocks", "0"), "--blocks"),
    ("bench-mesh-rounds", C("bench", "mesh", "--nodes", "4", "--rounds", "1"), "--rounds"),
    ("bench-mesh-repeats", C("bench", "mesh", "--nodes", "4", "--repeats", "0"), "--repeats"),
    ("bench-mesh-graph", C("bench", "mesh", "--nodes", "4", "--graph", "grid"), "grid"),
    ("bench-mesh-k", C("bench", "mesh", "--nodes", "4", "--nodes-per-process", "0"), "--nodes-per-process"),
    ("bench-mesh-e", C("bench", "mesh", "--nodes", "4", "--emulators", "-1"), "--emulators"),
    ("bench-mesh-degree", C("bench", "mesh", "--nodes", "4", "--graph", "geometric"), "data.mean_degree"),
    ("bench-mesh-missing", C("bench", "mesh", "--nodes", "4", "--run", "{missing}"), "no checkpoint"),
    ("bench-mesh-corrupt", C("bench", "mesh", "--nodes", "4", "--run", "{corrupt}"), "not a readable checkpoint"),
    # mesh up
    ("mesh-up-flag", C("mesh", "up", "--run", "{good}", "--bogus"), "--bogus"),
    ("mesh-up-value", C("mesh", "up", "--run", "{good}", "--nodes", "0"), "--nodes"),
    ("mesh-up-missing", C("mesh", "up", "--run", "{missing}"), "no checkpoint"),
    ("mesh-up-corrupt", C("mesh", "up", "--run", "{corrupt}"), "not a readable checkpoint"),
    ("mesh-up-tampered", C("mesh", "up", "--run", "{tampered}"), "model.npz"),
    ("mesh-no-action", C("mesh"), "up | infer"),
    # mesh infer
    ("mesh-infer-flag", C("mesh", "infer", "--run", "{good}", "--bogus"), "--bogus"),
    ("mesh-infer-no-mesh", C("mesh", "infer", "--run", "{missing}"), "no running mesh"),
    ("mesh-infer-nodes", C("mesh", "infer", "--run", "{good}", "--nodes", "0"), "--nodes"),
    ("mesh-infer-missing", C("mesh", "infer", "--run", "{missing}", "--connect", NOWHERE), "no checkpoint"),
    ("mesh-infer-corrupt", C("mesh", "infer", "--run", "{corrupt}", "--connect", NOWHERE), "not a readable checkpoint"),
    (
        "mesh-infer-unreachable",
        C("mesh", "infer", "--run", "{good}", "--connect", NOWHERE, "--timeout", "2"),
        "127.0.0.1:9",
    ),
    (
        "mesh-infer-missing-zenoh-config",
        C("mesh", "infer", "--run", "{good}", "--connect", NOWHERE, "--zenoh-config", "{missing_cfg}"),
        "none.json5",
    ),
    (
        "mesh-infer-garbage-zenoh-config",
        C("mesh", "infer", "--run", "{good}", "--connect", NOWHERE, "--zenoh-config", "{garbage_cfg}"),
        "garbage.json5",
    ),
    # weights serve
    ("weights-serve-flag", C("weights", "serve", "--run", "{good}", "--bogus"), "--bogus"),
    ("weights-serve-missing", C("weights", "serve", "--run", "{missing}", "--connect", NOWHERE), "no checkpoint"),
    (
        "weights-serve-corrupt",
        C("weights", "serve", "--run", "{corrupt}", "--connect", NOWHERE),
        "not a readable checkpoint",
    ),
    ("weights-serve-unreachable", C("weights", "serve", "--run", "{good}", "--connect", NOWHERE), "127.0.0.1:9"),
    ("weights-no-action", C("weights"), "serve | publish"),
    # weights publish
    ("weights-publish-flag", C("weights", "publish", "--run", "{good}", "--bogus"), "--bogus"),
    (
        "weights-publish-value",
        C("weights", "publish", "--run", "{good}", "--connect", NOWHERE, "--version", "0"),
        "--version",
    ),
    ("weights-publish-missing", C("weights", "publish", "--run", "{missing}", "--connect", NOWHERE), "no checkpoint"),
    (
        "weights-publish-corrupt",
        C("weights", "publish", "--run", "{corrupt}", "--connect", NOWHERE),
        "not a readable checkpoint",
    ),
    ("weights-publish-unreachable", C("weights", "publish", "--run", "{good}", "--connect", NOWHERE), "127.0.0.1:9"),
    # demo
    ("demo-flag", C("demo", "--bogus"), "--bogus"),
    ("demo-task", C("demo", "juggling"), "juggling"),
    ("demo-value", C("demo", "--run", "{good}", "--samples", "0"), "--samples"),
    ("demo-robots", C("demo", "flocking", "--run", "{good}", "--robots", "1"), "--robots"),
    ("demo-checkpoint-is-a-directory", C("demo", "--run", "{dirckpt}"), "checkpoint"),
    ("demo-corrupt", C("demo", "--run", "{corrupt}"), "not a readable checkpoint"),
    ("demo-truncated", C("demo", "--run", "{truncated}"), "checkpoint"),
    # reproduce
    ("reproduce-flag", C("reproduce", "--out", "{repro}", "--bogus"), "--bogus"),
    ("reproduce-figure", C("reproduce", "fig99", "--out", "{repro}", "--dry-run"), "fig99"),
    ("reproduce-value", C("reproduce", "--out", "{repro}", "--seeds", "0"), "--seeds"),
    ("reproduce-no-out", C("reproduce"), "--out"),
    ("reproduce-corrupt-calls-json", C("reproduce", "fig1", "--scale", "tiny", "--out", "{repro}"), "Expecting"),
    ("reproduce-value-first-seed", C("reproduce", "--out", "{repro}", "--first-seed", "-1"), "--first-seed"),
    ("reproduce-merge-flag", C("reproduce-merge", "{repro}", "--out", "{repro}", "--bogus"), "--bogus"),
    ("reproduce-merge-missing", C("reproduce-merge", "{missing}", "--out", "{repro}"), "no-such-run"),
    ("reproduce-merge-corrupt", C("reproduce-merge", "{repro}", "--out", "{repro}"), "Expecting"),
    ("reproduce-out-under-file", C("reproduce", "fig1", "--scale", "tiny", "--out", "{under_file}"), "a-file"),
    # top level
    ("unknown-command", C("frobnicate"), "frobnicate"),
    ("bench-no-target", C("bench"), "bench"),
]


@pytest.mark.parametrize("argv,needle", [pytest.param(a, n, id=i) for i, a, n in CASES])
def test_bad_input_one_line_nonzero_no_traceback(argv, needle, files, capsys):
    argv = [a.format(**files) for a in argv]
    code = main(argv)
    out, err = capsys.readouterr()
    assert code != 0, f"exit 0 for {argv}"
    assert err.startswith("airgnn-mesh: error: "), err
    assert err.count("\n") == 1, f"more than one line on stderr: {err!r}"
    assert "Traceback" not in err + out
    assert needle in err, f"{needle!r} not in {err!r}"


def test_matrix_covers_every_command():
    ids = [i for i, _, _ in CASES]
    for cmd in (
        "train",
        "evaluate",
        "evaluate-dead-nodes",
        "compare",
        "plot",
        "bench-train",
        "bench-mesh",
        "mesh-up",
        "mesh-infer",
        "weights-serve",
        "weights-publish",
        "demo",
        "reproduce",
        "chaos",
    ):
        assert f"{cmd}-flag" in ids, cmd
        assert any(i.startswith(cmd) and i != f"{cmd}-flag" for i in ids), cmd


def test_console_script_corrupt_checkpoint_subprocess(files):
    """The same through a real interpreter: exit 2, one stderr line, empty stdout."""
    exe = Path(sys.executable).with_name("airgnn-mesh")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "airgnn_mesh.cli"]
    for argv in (["evaluate", "--run", files["corrupt"]], ["mesh", "up", "--run", files["tampered"]]):
        r = subprocess.run(cmd + argv, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and r.stdout == ""
        assert r.stderr.startswith("airgnn-mesh: error:") and r.stderr.count("\n") == 1, r.stderr


def test_closed_stdout_pipe_exits_141_without_traceback(tmp_path):
    """``airgnn-mesh ... | head``: a reader that goes away ends the command quietly, exit 141."""
    exe = Path(sys.executable).with_name("airgnn-mesh")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "airgnn_mesh.cli"]
    read_end, write_end = os.pipe()
    os.close(read_end)  # no reader: the command's first write to stdout fails with EPIPE
    try:
        argv = ["reproduce", "--dry-run", "--scale", "tiny", "--out", str(tmp_path / "out")]
        r = subprocess.run(cmd + argv, stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert r.returncode == 141, r.stderr
    assert "Traceback" not in r.stderr and "BrokenPipeError" not in r.stderr, r.stderr
