"""Sweeps on Ray: the same numbers as the local pool, resume across executors, failures, dead workers."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from airgnn_mesh.cli import main
from airgnn_mesh.experiments import executors as X
from airgnn_mesh.experiments.runner import run_sweep
from airgnn_mesh.experiments.units import RESULT_NAME, Unit, read_result, run_unit, unit_dir

needs_ray = pytest.mark.skipif(not X.ray_available(), reason="ray (the cluster extra) is not installed")
TIMING_FIELDS = ("seconds", "train_seconds")


def synth(value: float, **spec) -> Unit:
    return Unit("synthetic", {"value": value, **spec}, label=f"synthetic {value}")


def numbers(root: Path) -> dict[str, dict]:
    """Every unit's result without its timings (which differ from run to run)."""
    out = {}
    for d in sorted((root / "units").iterdir()):
        r = json.loads((d / RESULT_NAME).read_text())
        out[d.name] = {k: v for k, v in r.items() if k not in TIMING_FIELDS}
    return out


def test_pack_and_unpack_a_unit_round_trip(tmp_path):
    u = synth(2.5)
    run_unit(str(tmp_path / "a"), u.kind, u.spec)
    files = X.pack_unit(tmp_path / "a", u.key)
    assert set(files) == {"unit.json", RESULT_NAME}
    X.unpack_unit(tmp_path / "b", u.key, files)
    assert read_result(tmp_path / "b", u.key) == read_result(tmp_path / "a", u.key)
    with pytest.raises(ValueError, match="leaves the unit directory"):
        X.unpack_unit(tmp_path / "b", u.key, {"../evil": b"x"})


def test_portable_unit_needs_only_the_files_it_is_given(tmp_path):
    out = X.run_unit_portable("synthetic", {"value": 1.5}, deps={})
    assert out["cached"] is False and json.loads(out["files"][RESULT_NAME])["value"] == 1.5


def test_executor_ray_without_ray_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    from airgnn_mesh.experiments import cli as RC

    monkeypatch.setattr(RC, "ray_available", lambda: False)
    assert main(["reproduce", "fig11", "--scale", "tiny", "--executor", "ray", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "airgnn-mesh[cluster]" in err[0]
    assert main(["reproduce", "fig11", "--scale", "tiny", "--ray-address", "auto", "--out", str(tmp_path)]) == 2
    assert "needs --executor ray" in capsys.readouterr().err


@needs_ray
def test_ray_and_local_write_the_same_numbers_and_resume_each_other(tmp_path, capsys):
    via_ray, via_local = tmp_path / "ray", tmp_path / "local"
    common = ["fig2", "fig11", "--scale", "tiny", "--seeds", "2", "--jobs", "2"]
    assert main(["reproduce", *common, "--executor", "ray", "--out", str(via_ray)]) == 0
    assert main(["reproduce", *common, "--executor", "local", "--out", str(via_local)]) == 0
    capsys.readouterr()
    ray_numbers = numbers(via_ray)
    assert ray_numbers == numbers(via_local)
    assert any(r.get("test_channel") for r in ray_numbers.values())  # evaluations ran (their checkpoint shipped)
    trained = [d for d in (via_ray / "units").iterdir() if (d / "run" / "model.npz").is_file()]
    assert trained and all(
        (via_local / "units" / d.name / "run" / "model.npz").read_bytes() == (d / "run" / "model.npz").read_bytes()
        for d in trained
    )
    # a second call with the other executor computes nothing
    assert main(["reproduce", *common, "--executor", "local", "--out", str(via_ray)]) == 0
    assert main(["reproduce", *common, "--executor", "ray", "--out", str(via_local)]) == 0
    out = capsys.readouterr().out
    assert out.count(" 0 units computed") == 2, out
    for root in (via_ray, via_local):
        calls = json.loads((root / "calls.json").read_text())
        assert [c["executor"] for c in calls] == (["ray", "local"] if root == via_ray else ["local", "ray"])


@needs_ray
def test_a_unit_that_raises_in_a_ray_worker_fails_alone_and_the_command_exits_1(tmp_path, monkeypatch, capsys):
    from airgnn_mesh.experiments import figures as F

    flag = tmp_path / "fail"
    flag.write_text("")
    bad = synth(1.0, fail_if_exists=str(flag))
    child = Unit("synthetic", {"value": 3.0, "after": bad.key}, deps=(bad.key,), label="child of the failure")
    units = {u.key: u for u in (synth(2.0), bad, child, synth(4.0))}
    monkeypatch.setattr(F, "build", lambda *a, **k: SimpleNamespace(units=units, points=[]))
    out = tmp_path / "o"
    assert main(["reproduce", "fig1", "--scale", "tiny", "--executor", "ray", "--jobs", "2", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"failed synthetic 1.0: RuntimeError: synthetic failure ({flag} exists)" in err
    assert "rerun the same command" in err
    done = {k for k in units if (unit_dir(out, k) / RESULT_NAME).is_file()}
    assert done == {synth(2.0).key, synth(4.0).key}  # the others finished; the child was blocked
    flag.unlink()  # the cause is gone: the rerun computes exactly the failed unit and its child
    assert main(["reproduce", "fig1", "--scale", "tiny", "--executor", "ray", "--jobs", "2", "--out", str(out)]) == 0
    assert "2 units computed, 2 cached" in capsys.readouterr().out


@needs_ray
def test_a_ray_worker_killed_mid_unit_is_retried_with_the_same_result(tmp_path):
    flag = tmp_path / "killed-once"
    victim = synth(7.0, sigkill_once=str(flag))
    units = {u.key: u for u in (victim, synth(8.0))}
    res = run_sweep(units, tmp_path / "ray", jobs=2, stream=None, executor="ray")
    assert flag.is_file()  # the first attempt's worker died by SIGKILL
    assert not res.failed and res.computed == 2
    run_unit(str(tmp_path / "local"), victim.kind, victim.spec)  # the flag exists: computed without a kill
    assert read_result(tmp_path / "ray", victim.key)["value"] == read_result(tmp_path / "local", victim.key)["value"]


@needs_ray
def test_bench_reproduce_times_both_executors_on_the_same_sweep(capsys):
    assert main(["bench", "reproduce", "fig11", "--scale", "tiny", "--repeats", "1", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["units"] == 3 and set(r["wall_seconds"]) == {"local", "ray"}
    assert all(len(w) == 1 and w[0] > 0 for w in r["wall_seconds"].values())
    assert r["ratio_ray_over_local"] == pytest.approx(r["median_seconds"]["ray"] / r["median_seconds"]["local"])


SWEEP_SCRIPT = """
import sys
from types import SimpleNamespace
from airgnn_mesh.cli import main
from airgnn_mesh.experiments import figures as F
from airgnn_mesh.experiments.units import Unit
units = [Unit("synthetic", {"value": float(v), "sleep_s": 120.0}) for v in (1, 2)]
F.build = lambda *a, **k: SimpleNamespace(units={u.key: u for u in units}, points=[])
sys.exit(main(["reproduce", "fig1", "--scale", "tiny", "--jobs", "2", "--executor", sys.argv[2], "--out", sys.argv[1]]))
"""


@pytest.mark.parametrize("executor", ["local", pytest.param("ray", marks=needs_ray)])
def test_sigterm_stops_a_sweep_its_workers_and_logs_the_call_as_interrupted(tmp_path, executor):
    import signal
    import subprocess
    import sys
    import tempfile
    import time

    import psutil

    from airgnn_mesh.mesh.transport.waiting import wait_until

    out = tmp_path / "o"
    t_start = time.time()
    proc = subprocess.Popen([sys.executable, "-c", SWEEP_SCRIPT, str(out), executor], stderr=subprocess.PIPE, text=True)
    try:
        # both units started in their workers: a local worker writes into DIR/units, a Ray worker into
        # its own temporary directory (no shared filesystem)
        started = (
            (lambda: list((out / "units").glob("*/unit.json")))
            if executor == "local"
            else (
                lambda: [
                    p
                    for p in Path(tempfile.gettempdir()).glob("airgnn-unit-*/units/*/unit.json")
                    if p.stat().st_mtime >= t_start
                ]
            )
        )

        def both_started() -> bool:
            assert proc.poll() is None, "the sweep exited before it started its units"
            return len(started()) >= 2

        wait_until(both_started, 60, "the sweep starting both units", interval_s=0.05)
        workers = psutil.Process(proc.pid).children(recursive=True)
        assert workers
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 130
        _, still = psutil.wait_procs(workers, timeout=10)
        assert not still, f"orphaned workers: {still}"
    finally:
        if proc.poll() is None:
            proc.kill()
    calls = json.loads((out / "calls.json").read_text())
    assert calls[-1]["status"] == "interrupted" and calls[-1]["wall_seconds"] < 60
    assert not list((out / "units").glob(f"*/{RESULT_NAME}"))  # nothing half-done counts as done


LOST_CLUSTER_SCRIPT = """
import sys
from types import SimpleNamespace
from airgnn_mesh.cli import main
from airgnn_mesh.experiments import figures as F
from airgnn_mesh.experiments.units import Unit
first = Unit("synthetic", {"value": 1.0})
killer = Unit("synthetic", {"value": 2.0, "kill_raylet_once": sys.argv[3], "sleep_s": 60.0})
last = Unit("synthetic", {"value": 3.0})
F.build = lambda *a, **k: SimpleNamespace(units={u.key: u for u in (first, killer, last)}, points=[])
sys.exit(main(["reproduce", "fig1", "--scale", "tiny", "--jobs", "1", "--executor", sys.argv[2], "--out", sys.argv[1]]))
"""


@needs_ray
def test_a_lost_ray_cluster_is_one_line_of_ours_with_how_to_resume_and_a_nonzero_exit(tmp_path):
    """The sweep's local Ray node dies mid-unit (a unit SIGKILLs its raylet): Ray would end the driver on
    its next call, so the sweep stops without one, says so in one line and exits 1; the rerun resumes."""
    import subprocess
    import sys

    out, flag = tmp_path / "o", tmp_path / "raylet-killed"
    argv = [sys.executable, "-c", LOST_CLUSTER_SCRIPT, str(out)]
    r = subprocess.run([*argv, "ray", str(flag)], capture_output=True, text=True, timeout=240)
    assert flag.is_file(), r.stderr[-2000:]  # the raylet was killed mid-unit
    ours = [line for line in r.stderr.splitlines() if line.startswith("reproduce: ")]
    assert r.returncode == 1 and len(ours) == 1, r.stderr[-2000:]
    assert "lost the Ray cluster" in ours[0] and "rerun the same command to resume" in ours[0]
    assert "Traceback" not in r.stderr
    calls = json.loads((out / "calls.json").read_text())
    assert calls[-1]["status"] == "cluster lost"
    done = [d for d in (out / "units").iterdir() if (d / RESULT_NAME).is_file()]
    assert len(done) == 1  # the unit before the loss is cached; none after it ran
    r2 = subprocess.run([*argv, "local", str(flag)], capture_output=True, text=True, timeout=240)
    assert r2.returncode == 0 and "2 units computed, 1 cached" in r2.stdout, r2.stderr[-2000:]
