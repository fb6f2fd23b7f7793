"""The mesh commands: flag validation, and `mesh up` / `mesh infer` / SIGTERM as real processes."""

import json
import os
import signal
import subprocess
import sys

import pytest
from mesh_fixtures import assert_no_process_left, make_run_dir, output_lines, reap, wait_line

from airgnn_mesh.cli import main


@pytest.mark.parametrize(
    "argv,msg",
    [
        (["mesh", "infer", "--run", "RUN", "--batch", "0"], "argument --batch: must be >= 1, got "),
        (["mesh", "up", "--run", "RUN", "--nodes", "0"], "argument --nodes: must be >= 1, got "),
        (["mesh", "up", "--run", "RUN", "--nodes", "99"], "--nodes must be in 1..12"),
        (["mesh", "infer", "--run", "RUN"], "no running mesh"),
        (["mesh", "up", "--run", "/nonexistent/run"], "no checkpoint"),
        (["weights", "publish", "--run", "RUN", "--version", "0"], "argument --version: must be >= 1, got "),
        (["mesh"], "mesh needs an action"),
        (["mesh", "up", "--run", "RUN", "--roles", "emulator,router"], "argument --roles: must be a comma list"),
        (["mesh", "up", "--run", "RUN", "--roles", "nodes"], "--connect must name the router's endpoint"),
        (["mesh", "up", "--run", "RUN", "--node-ids", "5-2"], "argument --node-ids: must look like 0-5"),
        (["mesh", "up", "--run", "RUN", "--nodes-per-process", "0"], "argument --nodes-per-process: must be >= 1"),
        (["mesh", "up", "--run", "RUN", "--emulators", "0"], "argument --emulators: must be >= 1, got 0"),
        (["mesh", "up", "--run", "RUN", "--emulators", "13"], "--emulators must be in 1..12 for a graph of 12 nodes"),
        (["mesh", "up", "--run", "RUN", "--shard", "1"], "--shard picks shards of a sharded emulator"),
        (["mesh", "up", "--run", "RUN", "--emulators", "2", "--shard", "2"], "--shard must be in 0..1, got 2"),
        (["mesh", "up", "--run", "RUN", "--peer", "tcp/127.0.0.1:7447"], "--peer links this host's emulator"),
        (["mesh", "up", "--run", "RUN", "--secure", "--emulators", "2"], "--emulators > 1 does not combine"),
        (["mesh", "up", "--run", "RUN", "--secure", "--nodes-per-process", "4"], "--nodes-per-process > 1 does not"),
        (["mesh", "up", "--run", "RUN", "--node-ids", "0-20"], "--node-ids must be in 0..11"),
        (
            [
                "mesh",
                "up",
                "--run",
                "RUN",
                "--roles",
                "weights",
                "--node-ids",
                "0-3",
                "--connect",
                "tcp/127.0.0.1:7447",
            ],
            "--node-ids needs the nodes role",
        ),
        (["mesh", "up", "--run", "RUN", "--listen", "tcp/127.0.0.1"], "endpoint must look like tcp/HOST:PORT"),
        (
            ["mesh", "up", "--run", "RUN", "--connect", "udp/127.0.0.1:7447", "--roles", "nodes"],
            "argument --connect: must be a tcp/",
        ),
        (
            ["mesh", "up", "--run", "RUN", "--roles", "nodes", "--listen", "tcp/127.0.0.1:7447"],
            "--listen is the router's",
        ),
        (
            ["mesh", "up", "--run", "RUN", "--secure", "--listen", "tcp/127.0.0.1:7447"],
            "use tls/ endpoints with --secure",
        ),
        (["mesh", "up", "--run", "RUN", "--secure", "--certs", "DIR"], "pass one of them"),
        (
            ["mesh", "up", "--run", "RUN", "--secure", "--roles", "nodes", "--connect", "tls/127.0.0.1:7448"],
            "--secure makes a CA on this host only",
        ),
        (
            ["mesh", "up", "--run", "RUN", "--certs", "/nonexistent/pki", "--roles", "emulator"],
            "no ca.pem in /nonexistent/pki",
        ),
        (["mesh", "certs", "--out", "DIR", "--nodes", "0"], "argument --nodes: must be >= 1, got "),
        (
            ["mesh", "certs", "--out", "DIR", "--nodes", "2", "--listen", "tcp/127.0.0.1:7448"],
            "argument --listen: must be a tls/",
        ),
    ],
)
def test_bad_flags_exit_2_with_one_line(tmp_path, capsys, argv, msg):
    run = make_run_dir(tmp_path / "run")
    code = main([str(run) if a == "RUN" else str(tmp_path / "pki") if a == "DIR" else a for a in argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("airgnn-mesh: error:") and msg in err and err.count("\n") == 1


def test_mesh_certs_writes_private_keys_and_refuses_to_replace_a_ca(tmp_path, capsys):
    pytest.importorskip("cryptography")
    out = tmp_path / "pki"
    assert main(["mesh", "certs", "--out", str(out), "--nodes", "3", "--san", "emulator.mesh.example"]) == 0
    assert "CA and 6 certificates" in capsys.readouterr().out
    for name in ("ca", "emulator", "weights", "driver", "node-0", "node-2"):
        assert (out / "certs" / f"{name}-key.pem").stat().st_mode & 0o777 == 0o600
    assert sorted(p.name for p in out.glob("*.json5")) == [
        "driver.json5",
        "emulator.json5",
        "node-0.json5",
        "node-1.json5",
        "node-2.json5",
        "weights.json5",
    ]
    assert main(["mesh", "certs", "--out", str(out), "--nodes", "3"]) == 2
    assert "already holds a CA" in capsys.readouterr().err
    assert main(["mesh", "certs", "--out", str(out), "--nodes", "3", "--force"]) == 0


@pytest.mark.mesh
def test_mesh_up_infer_restart_and_sigterm_leave_nothing(tmp_path, capsys):
    run = make_run_dir(tmp_path / "run", n_test=8)
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "airgnn_mesh.cli",
            "mesh",
            "up",
            "--run",
            str(run),
            "--mesh",
            "cli",
            "--restart-crashed",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        process_group=0,
    )
    pids = []
    try:
        lines = output_lines(up)
        ready = wait_line(lines, "ready in", 60)
        assert "12 node agents" in ready and "tcp/127.0.0.1:" in ready
        state = json.loads((run / "mesh" / "state.json").read_text())
        pids = list(state["pids"].values())
        assert main(["mesh", "infer", "--run", str(run), "--samples", "8", "--batch", "4", "--json"]) == 0
        report = json.loads(capsys.readouterr().out)
        for k in (
            "nodes",
            "samples",
            "accuracy_mesh",
            "accuracy_centralized",
            "max_abs_diff",
            "latency_ms_p50",
            "latency_ms_p99",
            "samples_per_s",
            "missing_senders",
            "frames_rejected",
        ):
            assert k in report
        assert report["nodes"] == 12 and report["samples"] == 8 and report["max_abs_diff"] < 1e-9
        assert report["accuracy_mesh"] == report["accuracy_centralized"] and report["missing_senders"] == []
        assert report["verdicts"] == {"correct": 2, "failed_clean": 0, "wrong": 0}
        assert main(["mesh", "status", "--run", str(run), "--json", "--sample", "0.1"]) == 0
        status = json.loads(capsys.readouterr().out)
        assert status["alive_nodes"] == 12 and status["weights_versions"] == {"1": 12}
        assert main(["mesh", "status", "--run", str(run), "--sample", "0.1"]) == 0
        assert "12 / 12 alive" in capsys.readouterr().out
        assert main(["weights", "publish", "--run", str(run)]) == 0
        assert "published weights version 2" in capsys.readouterr().out
        os.kill(state["pids"]["node-5"], signal.SIGKILL)
        wait_line(lines, "restarted node-5", 30)
        import psutil

        pids += [c.pid for c in psutil.Process(up.pid).children(recursive=True)]  # incl. the restarted node
        assert len(set(pids)) >= 15
        up.send_signal(signal.SIGTERM)
        assert up.wait(timeout=30) == 0
        assert not (run / "mesh" / "state.json").exists()
        assert_no_process_left(pids)
    finally:
        reap([up], pids)  # whatever happened above, nothing survives the test


def test_node_agent_and_emulator_never_import_torch():
    code = (
        "import sys, node_agent.__main__, node_agent.agent, channel_emulator.__main__, channel_emulator.service, "
        "airgnn_mesh.mesh.transport.serve_weights; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'scipy') or m.startswith('airgnn_mesh.chaos')]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


@pytest.mark.mesh
def test_supervisor_killed_with_9_leaves_no_orphans(tmp_path):
    import psutil

    run = make_run_dir(tmp_path / "run")
    up = subprocess.Popen(
        [sys.executable, "-m", "airgnn_mesh.cli", "mesh", "up", "--run", str(run), "--mesh", "orphan", "--nodes", "4"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        process_group=0,
    )
    children = []
    try:
        wait_line(output_lines(up), "ready in", 60)
        children = psutil.Process(up.pid).children(recursive=True)
        assert len(children) == 6  # emulator, weights service, 4 nodes
        up.kill()
        up.wait(timeout=10)
        gone, alive = psutil.wait_procs(children, timeout=15)
        assert not alive, f"orphans: {[p.pid for p in alive]}"
    finally:
        for c in children:
            try:
                c.kill()
            except psutil.NoSuchProcess:
                pass
        if up.poll() is None:
            up.kill()
            up.wait(timeout=10)


def test_spawner_byte_compiles_what_children_import():
    """100 children must not each compile the package from source (PYTHONDONTWRITEBYTECODE
    is set on these machines): the spawner writes the caches once."""
    import importlib.util
    from pathlib import Path

    from airgnn_mesh import wire
    from airgnn_mesh.mesh.deploy.procs import ensure_bytecode

    cached = Path(importlib.util.cache_from_source(wire.__file__))
    if cached.exists():
        os.utime(wire.__file__)  # stale now: must be rewritten
        before = cached.stat().st_mtime_ns
    else:
        before = None
    assert ensure_bytecode() is True
    assert cached.exists() and (before is None or cached.stat().st_mtime_ns > before)


def test_emulator_rejects_a_negative_draw_ahead_threshold(capsys):
    from channel_emulator.__main__ import main as emulator_main

    with pytest.raises(SystemExit) as exc:
        emulator_main(["--mesh", "m", "--run", "/nonexistent", "--draw-ahead-min", "-1"])
    assert exc.value.code == 2
    assert "--draw-ahead-min must be >= 0, got -1" in capsys.readouterr().err


def test_start_pacer_waits_for_nodes_and_stops_pacing_when_they_stall():
    from airgnn_mesh.mesh.deploy.pacing import StartPacer

    class FakeDriver:
        def __init__(self, up_until: int):
            self.calls, self.up_until = [], up_until

        def wait_nodes(self, count, timeout_s):
            self.calls.append(count)
            return count <= self.up_until  # nodes 1..up_until come up, then none

    opened = []
    drv = FakeDriver(up_until=10**6)
    pacer = StartPacer(lambda: opened.append(1) or drv, limit=4)
    for k in range(10):
        pacer(k)
    assert drv.calls == [1, 2, 3, 4, 5, 6] and opened == [1]  # spawn k waits for k - 3 alive; one session
    stalled = FakeDriver(up_until=2)
    pacer = StartPacer(lambda: stalled, limit=4, stall_s=0.01)
    for k in range(10):
        pacer(k)
    assert stalled.calls == [1, 2, 3] and pacer.stalled  # the third wait fails: the rest spawn at once
    none = StartPacer(lambda: pytest.fail("no pacing, no session"), limit=0)
    for k in range(10):
        none(k)


def test_wait_matching_wakes_on_the_first_subscriber_and_times_out_without_one():
    import threading

    import zenoh

    from airgnn_mesh.mesh.transport.waiting import wait_matching
    from airgnn_mesh.mesh.transport.zenoh_config import build_config

    with zenoh.open(build_config("peer", listen=["tcp/127.0.0.1:0"])) as s:  # loopback only
        pub = s.declare_publisher("airgnn-test/matching/x")
        assert wait_matching(pub, 0.05) is False  # nobody subscribes: False after the timeout
        subs = []
        t = threading.Timer(0.05, lambda: subs.append(s.declare_subscriber("airgnn-test/matching/x", lambda smp: None)))
        t.start()
        try:
            assert wait_matching(pub, 10.0) is True  # woken by the match, long before 10 s
        finally:
            t.join()
        assert pub.matching_status.matching and wait_matching(pub, 0.0) is True


def test_wait_until_returns_the_first_true_value_times_out_and_stops():
    import threading

    from airgnn_mesh.mesh.transport.waiting import wait_until

    asked = []
    assert wait_until(lambda: asked.append(1) or (len(asked) >= 3 and "third"), 5.0, "the third ask") == "third"
    assert len(asked) == 3
    with pytest.raises(TimeoutError, match="never true not within 0.05 s"):
        wait_until(lambda: False, 0.05, "never true")
    stop = threading.Event()
    stop.set()
    with pytest.raises(InterruptedError, match="stopped while waiting for a stop"):
        wait_until(lambda: False, 5.0, "a stop", stop=stop)
