"""Single-machine rehearsal of a multi-host mesh (deploy/README.md).

Four separate ``airgnn-mesh mesh up`` supervisors, each with its own copy of the run
directory, that meet only through the router's endpoint on 127.0.0.1:

* "router host": ``--roles emulator --listen <tcp|tls>/127.0.0.1:PORT``
* "weights host": ``--roles weights --connect ...``
* two "node hosts": ``--roles nodes --node-ids 0-5`` and ``6-11``, ``--connect ...``

then ``airgnn-mesh mesh infer --connect ... --json`` from a fifth directory must equal the
centralized model (< 1e-9), and SIGTERM to each supervisor must leave no process behind.
The ``tls`` variant makes the certificates once with ``airgnn-mesh mesh certs`` and gives
each host only the CA certificate and its own identities' certificate and key (``--certs``);
the driver uses the ``driver.json5`` that ``mesh certs`` wrote.
"""

from __future__ import annotations

import json
import queue
import shutil
import subprocess
import sys

import pytest
from mesh_fixtures import make_run_dir, output_lines, reap, stop_host_parts, wait_line

from airgnn_mesh.cli import main
from airgnn_mesh.mesh.deploy.procs import free_port

pytestmark = pytest.mark.mesh
M = "multihost"
HOSTS = {  # host -> (roles, node ids, identities whose certificates it gets)
    "router": ("emulator", None, ["emulator"]),
    "weights": ("weights", None, ["weights"]),
    "nodes-a": ("nodes", "0-5", [f"node-{i}" for i in range(6)]),
    "nodes-b": ("nodes", "6-11", [f"node-{i}" for i in range(6, 12)]),
}


def _start(argv: list[str]) -> tuple[subprocess.Popen, queue.Queue]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "airgnn_mesh.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        process_group=0,
    )
    lines = output_lines(proc)
    return proc, lines


@pytest.mark.parametrize("transport", ["tcp", "tls"])
def test_mesh_split_over_four_hosts_equals_centralized(tmp_path, capsys, transport):

    if transport == "tls":
        pytest.importorskip("cryptography")
    model = make_run_dir(tmp_path / "model", n_test=8)
    port = free_port()
    endpoint = f"{transport}/127.0.0.1:{port}"
    extra: dict[str, list[str]] = {h: [] for h in HOSTS}
    driver_flags: list[str] = []
    if transport == "tls":  # the operator makes every certificate once, then hands each host its own
        pki = tmp_path / "operator" / "pki"
        assert main(["mesh", "certs", "--out", str(pki), "--nodes", "12", "--mesh", M, "--listen", endpoint]) == 0
        capsys.readouterr()
        for host, (_, _, names) in HOSTS.items():
            certs = tmp_path / host / "certs"
            certs.mkdir(parents=True)
            for f in ["ca.pem", *(f"{n}.pem" for n in names), *(f"{n}-key.pem" for n in names)]:
                shutil.copy2(pki / "certs" / f, certs / f)
            extra[host] = ["--certs", str(certs)]
        driver_flags = ["--zenoh-config", str(pki / "driver.json5")]
    procs: dict[str, subprocess.Popen] = {}
    pids: set = set()
    try:
        for host, (roles, node_ids, _) in HOSTS.items():
            run = tmp_path / host / "run"
            shutil.copytree(model, run)  # every host has its own copy of the run directory
            where = ["--listen", endpoint] if roles == "emulator" else ["--connect", endpoint]
            argv = ["mesh", "up", "--run", str(run), "--mesh", M, "--roles", roles, *where, *extra[host]]
            if node_ids:
                argv += ["--node-ids", node_ids]
            procs[host], lines = _start(argv)
            line = wait_line(lines, "ready in", 60, what=f"{procs[host].args[4:]}: ")
            assert "part ready" in line and ("over mutual TLS" in line) == (transport == "tls"), line
        driver_run = tmp_path / "operator" / "run"
        shutil.copytree(model, driver_run)
        assert (
            main(
                [
                    "mesh",
                    "infer",
                    "--run",
                    str(driver_run),
                    "--mesh",
                    M,
                    "--connect",
                    endpoint,
                    *driver_flags,
                    "--samples",
                    "8",
                    "--batch",
                    "4",
                    "--timeout",
                    "60",
                    "--json",
                ]
            )
            == 0
        )
        report = json.loads(capsys.readouterr().out)
        assert report["nodes"] == 12 and report["samples"] == 8 and report["missing_senders"] == []
        assert report["max_abs_diff"] < 1e-9
        stop_host_parts(procs, tmp_path, endpoint, transport == "tls", pids)
    finally:
        reap(procs.values(), pids)  # whatever happened above, nothing survives the test
