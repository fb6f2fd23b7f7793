"""`mesh status` (airgnn_mesh/mesh/status.py) on a running 12-node mesh."""

from __future__ import annotations

import os
import signal
import time

import pytest
from mesh_fixtures import ZenohMesh, assert_no_process_left, inputs, make_run_dir

from airgnn_mesh.mesh.transport.status import MeshObserver, _ids, status_table

pytestmark = pytest.mark.mesh


def _until(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while not (value := predicate()):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)
    return value


def test_status_sees_nodes_versions_rounds_and_a_dead_node(tmp_path):
    zm = ZenohMesh(make_run_dir(tmp_path / "run"), 12, mesh="status", deadline_ms=500.0)
    try:
        obs = MeshObserver(zm.session, "status", 12)
        n_rounds = sum(layer.n_shifts for layer in zm.ckpt.weights.layers)
        for inf in range(3):
            zm.driver.infer(inf, inputs(1, seed=inf), timeout_s=20)
        _until(lambda: obs.rounds_seen >= 3 * n_rounds, 10, "the round reports")
        s = obs.snapshot()
        assert s["alive_nodes"] == 12 and s["not_alive"] == [] and s["nodes_answering_stats"] == 12
        assert s["emulator_alive"] and s["weights_service_alive"] and s["served_weights_version"] == 1
        assert s["weights_versions"] == {"1": 12} and set(s["node_weights_version"].values()) == {1}
        assert s["rounds_observed"] == 3 * n_rounds and s["rounds_per_s"] > 0
        assert all(r["missing"] == [] for r in s["recent_rounds"]) and s["rejected_total"] == 0
        assert s["open_rounds"] == 0

        os.kill(zm.procs.procs["node-3"].pid, signal.SIGKILL)
        _until(lambda: 3 not in obs.alive_now()["node"], 15, "node 3's liveliness token to go")
        zm.driver.infer(3, inputs(1, seed=3), timeout_s=20)
        _until(lambda: obs.rounds_seen >= 4 * n_rounds, 10, "the last round reports")
        s = obs.snapshot()
        assert s["alive_nodes"] == 11 and s["not_alive"] == [3]
        assert s["weights_versions"] == {"1": 11}
        assert s["recent_rounds"][-1]["missing"] == [3] and s["recent_rounds"][-1]["inference"] == 3
        text = _render(status_table(s))
        assert "11 / 12 alive" in text and "not alive: 3" in text and "v1: 11 nodes" in text
    finally:
        assert_no_process_left(zm.close())


def _render(table) -> str:
    from rich.console import Console

    console = Console(width=200, record=True, file=open(os.devnull, "w"))  # noqa: SIM115
    console.print(table)
    return console.export_text()


def test_id_ranges():
    assert _ids([7, 1, 2, 3, 9, 10]) == "1-3, 7, 9-10"
    assert _ids([]) == "" and _ids([4]) == "4"
