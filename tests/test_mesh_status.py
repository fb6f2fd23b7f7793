"""`mesh status` (airgnn_mesh/mesh/transport/status.py) on a running 12-node mesh."""

from __future__ import annotations

import os
import signal

import pytest
from mesh_fixtures import inputs

from airgnn_mesh.mesh.transport.session import open_client
from airgnn_mesh.mesh.transport.status import MeshObserver, _ids, status_table
from airgnn_mesh.mesh.transport.waiting import wait_until

pytestmark = pytest.mark.mesh


def test_status_sees_nodes_versions_rounds_and_a_dead_node(zenoh_meshes):
    zm = zenoh_meshes("status", deadline_ms=500.0)
    # its own session, as `mesh status` has: the driver's holds a liveliness subscriber, and a
    # liveliness query on such a session loses tokens in Zenoh 1.10.2 (status.py's docstring)
    session = open_client(zm.procs.spec.endpoint)
    try:
        _status_checks(zm, MeshObserver(session, "status", 12))
    finally:
        session.close()


def _status_checks(zm, obs: MeshObserver) -> None:
    n_rounds = sum(layer.n_shifts for layer in zm.ckpt.weights.layers)
    for inf in range(3):
        zm.driver.infer(inf, inputs(1, seed=inf), timeout_s=20)
    assert obs.wait_rounds(3 * n_rounds, 10), "the round reports did not all come"
    s = obs.snapshot()
    assert s["alive_nodes"] == 12 and s["not_alive"] == [] and s["nodes_answering_stats"] == 12, s
    assert s["emulator_alive"] and s["weights_service_alive"] and s["served_weights_version"] == 1
    assert s["weights_versions"] == {"1": 12} and set(s["node_weights_version"].values()) == {1}
    assert s["rounds_observed"] == 3 * n_rounds and s["rounds_per_s"] > 0
    assert all(r["missing"] == [] for r in s["recent_rounds"]) and s["rejected_total"] == 0
    assert s["open_rounds"] == 0

    os.kill(zm.procs.procs["node-3"].pid, signal.SIGKILL)
    assert zm.driver.wait_gone({3}, 15), "node 3's liveliness token did not go"
    assert 3 not in obs.alive_now()["node"]  # the router (which dropped the token) answers the query
    zm.driver.infer(3, inputs(1, seed=3), timeout_s=20)
    assert obs.wait_rounds(4 * n_rounds, 10), "the last round reports did not all come"
    s = obs.snapshot()
    assert s["alive_nodes"] == 11 and s["not_alive"] == [3], s
    assert s["weights_versions"] == {"1": 11}
    assert s["recent_rounds"][-1]["missing"] == [3] and s["recent_rounds"][-1]["inference"] == 3
    text = _render(status_table(s))
    assert "11 / 12 alive" in text and "not alive: 3" in text and "v1: 11 nodes" in text


def test_status_says_no_reply_when_its_queries_time_out(zenoh_meshes):
    """A frozen router answers nothing: the snapshot says so ("no reply in 0.5 s"), it does not
    report 0 of 12 alive; once the router runs again the same observer sees all 12; a killed one
    leaves the session without a link: "no reply" again, not 0 alive."""
    zm = zenoh_meshes("status-stop")
    session = open_client(zm.procs.spec.endpoint)
    emulator = zm.procs.procs["emulator"].pid
    try:
        obs = MeshObserver(session, "status-stop", 12)
        os.kill(emulator, signal.SIGSTOP)
        try:
            s = obs.snapshot(timeout_s=0.5)
        finally:
            os.kill(emulator, signal.SIGCONT)
        assert s["alive_nodes"] is None and s["not_alive"] is None and s["emulator_alive"] is None, s
        assert s["no_reply"][0] == "liveliness query of alive/**: no reply in 0.5 s", s
        assert any(line.startswith("stats query of stats/**: no complete reply in 0.5 s") for line in s["no_reply"])
        text = _render(status_table(s))
        assert "no reply in 0.5 s" in text and "/ 12 alive" not in text

        def whole():  # the router runs again: all 12 (a loaded machine may need a few seconds to answer)
            snap = obs.snapshot(timeout_s=3.0)
            return snap if snap["alive_nodes"] == 12 and snap["no_reply"] == [] and snap["emulator_alive"] else None

        wait_until(whole, 30.0, "the observer to see all 12 nodes again", interval_s=0.1)
        # a killed router: the session loses its link, and a query would come back at once, empty
        os.kill(emulator, signal.SIGKILL)
        wait_until(lambda: not obs.linked(), 10.0, "the observer's session to lose its link")
        s = obs.snapshot(timeout_s=0.5)
        assert s["alive_nodes"] is None and s["emulator_alive"] is None, s
        assert s["no_reply"] == [
            "liveliness query of alive/**: no reply (the observer's Zenoh session has no link to the mesh)",
            "stats query of stats/**: no reply (the observer's Zenoh session has no link to the mesh)",
        ], s
    finally:
        session.close()


def test_driver_round_trip_to_the_emulator_is_not_a_liveliness_query(zenoh_meshes):
    """The driver asks the emulator itself whether it is there (its session's liveliness
    subscriber made the old liveliness query lose the emulator's token in about 1 of 16 calls
    between inferences); 40 asks between inferences all say yes."""
    zm = zenoh_meshes("status-rt")
    answers = []
    for inf in range(40):
        zm.driver.infer(inf, inputs(1, seed=inf), timeout_s=20)
        answers.append(zm.driver._emulator_answers(2.0))
    assert all(answers), answers


def _render(table) -> str:
    from rich.console import Console

    console = Console(width=200, record=True, file=open(os.devnull, "w"))  # noqa: SIM115
    console.print(table)
    return console.export_text()


def test_id_ranges():
    assert _ids([7, 1, 2, 3, 9, 10]) == "1-3, 7, 9-10"
    assert _ids([]) == "" and _ids([4]) == "4"
