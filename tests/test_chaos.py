"""Fault semantics and ``airgnn-mesh chaos``.

Pure parts without a network: the tx fault injector, the checker (it must flag a wrong output
and mixed versions, not only pass good ones), the emulator's suspect senders, the nodes'
pinned weights versions. Then the chaos scenarios end to end on a 12-node mesh (``faults``,
``mesh``), and on 50 nodes, the size of ``airgnn-mesh chaos``'s default (also ``slow``).
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from mesh_fixtures import CHANNELS, tiny_graph, tiny_weights

from airgnn_mesh import wire
from airgnn_mesh.chaos.inject import FaultSpec, FaultyPublisher
from airgnn_mesh.mesh.apps.reference import CentralizedReference
from airgnn_mesh.mesh.core import node_protocol as proto
from airgnn_mesh.mesh.core.emulation import EmulatorCore, Topology
from airgnn_mesh.mesh.core.judge import TOLERANCE, judge
from airgnn_mesh.mesh.transport.driver import InferenceResult


# ---- the tx fault injector -----------------------------------------------------------------
class ListPub:
    def __init__(self):
        self.sent = []

    def put(self, payload):
        self.sent.append(payload)


@pytest.mark.parametrize(
    "spec,want", [("drop=1", []), ("dup=1", [b"abcd", b"abcd"]), ("truncate=1", [b"ab"]), ("", [b"abcd"])]
)
def test_fault_injector_actions(spec, want):
    pub = ListPub()
    FaultyPublisher(pub, FaultSpec.parse(spec)).put(b"abcd")
    assert pub.sent == want


def test_fault_injector_reorder_sends_held_frame_after_the_next():
    pub = ListPub()
    f = FaultyPublisher(pub, FaultSpec.parse("reorder=1"))
    f.put(b"first")
    assert pub.sent == []
    f.put(b"second")  # a frame is held only while none is held
    assert pub.sent == [b"second", b"first"] and f.counts["reorder"] == 1


@pytest.mark.parametrize("bad", ["drop", "drop=2", "nope=0.1", "delay_s=x", "seed=1.5"])
def test_fault_spec_rejects_bad_items_by_name(bad):
    with pytest.raises(ValueError, match="fault spec item"):
        FaultSpec.parse(bad)


# ---- the checker ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def reference():
    _, w = tiny_weights()
    return w, CentralizedReference(w, tiny_graph(), CHANNELS["nocsi"], 5)


def rounds_of(w, missing=None, versions=(1,)):
    missing = missing or {}
    return {
        (layer, k): wire.RoundFrame(7, layer, k, 1, tuple(sorted(missing.get((layer, k), ()))), versions)
        for layer in range(len(w.layers))
        for k in range(w.layers[layer].n_shifts)
    }


def result_of(out, versions=1, errors=None):
    return InferenceResult(7, out, set(), errors or {}, {}, {n: versions for n in range(out.shape[1])})


def test_judge_correct_wrong_and_per_round_silencing(reference):
    w, ref = reference
    x = np.random.default_rng(0).normal(size=(2, 12, 1)) * 0.1
    silenced = {(1, 0): {3}, (1, 1): {3}}  # node 3 gone from layer 1 on
    out = ref.outputs(7, x, silenced=silenced)
    assert judge(result_of(out), x, rounds_of(w, silenced), {1: ref}, 1).outcome == "correct"
    # the same outputs judged against "nobody missing" or "missing in every round" are wrong
    assert judge(result_of(out), x, rounds_of(w), {1: ref}, 1).outcome == "wrong"
    assert judge(result_of(out), x, rounds_of(w, {k: {3} for k in rounds_of(w)}), {1: ref}, 1).outcome == "wrong"
    bad = out.copy()
    bad[0, 5, 0] += 10 * TOLERANCE
    assert judge(result_of(bad), x, rounds_of(w, silenced), {1: ref}, 1).outcome == "wrong"


def test_judge_flags_mixed_or_unpinned_versions_and_passes_errors_as_clean(reference):
    w, ref = reference
    x = np.zeros((1, 12, 1))
    out = ref.outputs(7, x)
    assert judge(result_of(out), x, rounds_of(w, versions=(1, 2)), {1: ref}, 1).outcome == "wrong"
    assert judge(result_of(out, versions=2), x, rounds_of(w), {1: ref, 2: ref}, 1).outcome == "wrong"
    assert judge(result_of(out, errors={0: "timeout"}), x, rounds_of(w), {1: ref}, 1).outcome == "failed_clean"
    assert judge(result_of(out), x, None, {1: ref}, 1).outcome == "failed_clean"


# ---- emulator: a sender that missed a deadline is not waited for until it sends ---------------
def test_suspect_sender_not_waited_for_until_it_transmits_again():
    g = tiny_graph()
    emu = EmulatorCore(Topology(1, g, CHANNELS["nocsi"], 5), deadline_s=0.5, report_rounds=True)
    x = np.zeros((1, 1))
    for i in range(1, 12):
        emu.on_tx(wire.TxFrame(0, 0, 0, i, 1, x), 0.0)
    assert len(emu.expire(0.6)) == 12 and emu.suspect == {0}  # node 0 hung: late past the deadline
    out = []
    for i in range(1, 12):
        out += emu.on_tx(wire.TxFrame(0, 0, 1, i, 1, x), 0.7)
    assert len(out) == 12 and out[0].missing == (0,)  # closed at once, no second deadline paid
    assert [r.missing for r in emu.reports] == [(0,), (0,)] and emu.reports[0].weights_versions == (1,)
    emu.on_tx(wire.TxFrame(0, 0, 0, 0, 1, x), 0.8)  # its late frame: counted late, and it is back
    assert emu.suspect == set() and emu.counters["late"] == 1
    for i in range(1, 12):
        assert emu.on_tx(wire.TxFrame(1, 0, 0, i, 1, x), 0.9) == []  # waits for node 0 again


# ---- nodes: an input pinned to a weights version runs exactly that version --------------------
def test_pinned_version_waits_for_new_weights_then_runs_it():
    _, w1 = tiny_weights(version=1)
    w2 = dataclasses.replace(w1, version=2, input_scale=w1.input_scale * 2)
    st = proto.NodeState(0, rx_timeout_s=1.0)
    proto.step(st, proto.NewWeights(w1), 0.0)
    sent = proto.step(st, wire.InputFrame(0, 0, np.ones((1, 1)), weights_version=2), 0.0)
    assert sent == [] and st.running is None  # v2 not here yet: the input waits
    (tx,) = proto.step(st, proto.NewWeights(w2), 0.5)
    assert tx.weights_version == 2 and np.allclose(tx.values, w2.input_scale)
    st.running = None
    (tx1,) = proto.step(st, wire.InputFrame(1, 0, np.ones((1, 1)), weights_version=1), 0.6)
    assert tx1.weights_version == 1  # an older version still held is used when asked for
    st.running = None
    proto.step(st, wire.InputFrame(2, 0, np.ones((1, 1)), weights_version=5), 1.0)
    (err,) = proto.step(st, proto.Tick(), 2.5)
    assert err.error and "version 5" in err.error and err.inference == 2


# ---- end to end -------------------------------------------------------------------------------
def _chaos(nodes: int, inferences: int, timeout: int, extra: tuple = ()) -> dict:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "airgnn_mesh.cli",
            "chaos",
            "--nodes",
            str(nodes),
            "--inferences",
            str(inferences),
            "--json",
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    return json.loads(proc.stdout)


def _check_report(rep: dict, nodes: int) -> None:
    why = json.dumps(rep, indent=1, default=str)[:6000]  # the whole report when anything fails
    assert set(rep["scenarios"]) == {
        "baseline",
        "hostile-frames",
        "kill9-nodes",
        "sigstop-node",
        "weights-update",
        "weights-service-restart",
        "emulator-restart",
    }, why
    assert rep["scenario_errors"] == {}, why
    for name, s in rep["scenarios"].items():
        assert s["wrong"] == 0 and s["hung"] == 0, (name, why)
        assert s["attempted"] == s["correct"] + s["failed_clean"] > 0, (name, why)
    sc = rep["scenarios"]
    assert sc["baseline"]["correct"] == sc["baseline"]["attempted"], why
    assert sc["hostile-frames"]["frames_rejected"] > 0 and sc["hostile-frames"]["notes"]["hostile"]["flip"] > 0, why
    assert sc["kill9-nodes"]["notes"]["all_answer_after_rejoin"], why
    assert sc["weights-update"]["notes"]["node_versions_after_bad_blobs"] == [2], why
    assert sc["weights-update"]["notes"]["service_version_after_bad_blobs"] == 2, why
    assert sc["weights-service-restart"]["notes"]["version_before_after"] == [2, 2], why
    assert sc["weights-service-restart"]["notes"]["late_node_alive_while_service_down"] is False, why
    assert sc["emulator-restart"]["failed_clean"] >= 1, why  # the inference in flight when it died
    # the inference in flight when the emulator died fails cleanly with a reason, by either path
    # (the driver's timeout naming the emulator, or the nodes' own rx timeouts reported first)
    inflight = sc["emulator-restart"]["notes"]
    assert inflight["inflight_outcome"] == "failed_clean" and inflight["inflight_error"], why
    # the restarted emulator has seen no id: the next one comes from the nodes' finished ones
    assert inflight["next_id_after_restart"] >= inflight["in_flight_id"] > 0, why


@pytest.mark.mesh
@pytest.mark.faults
def test_chaos_12_nodes_no_wrong_no_hung():
    _check_report(_chaos(12, 6, timeout=400), 12)


@pytest.mark.mesh
@pytest.mark.faults
def test_chaos_on_node_hosts_hits_whole_hosts_no_wrong_no_hung():
    """With 3 node hosts of 4 nodes, a fault aimed at a node hits its host: the kill and the
    SIGSTOP take 4 nodes each, the faulty node runs alone while its host's 3 others go on."""
    rep = _chaos(12, 6, timeout=400, extra=("--nodes-per-process", "4"))
    _check_report(rep, 12)
    sc = rep["scenarios"]
    kill = sc["kill9-nodes"]["notes"]
    assert len(kill["victims"]) == 4 * len(kill["victim_processes"]) and kill["victim_processes"][0].startswith(
        "nodes-"
    )
    assert sc["sigstop-node"]["notes"]["victim_process"].startswith("nodes-")
    assert sum(sc["hostile-frames"]["notes"]["faulty_node_injected"].values()) > 0


@pytest.mark.mesh
@pytest.mark.faults
@pytest.mark.slow
def test_chaos_50_nodes_no_wrong_no_hung():
    rep = _chaos(50, 24, timeout=900)
    _check_report(rep, 50)
    notes = rep["scenarios"]["kill9-nodes"]["notes"]
    assert notes["rejoin_s_max"] < 2.0 and notes["serve_s"] < 2.0, notes


def test_chaos_bad_flags_exit_2_with_one_line():
    for argv in (["--scenarios", "nope"], ["--inferences", "2"], ["--nodes", "1"]):
        proc = subprocess.run(
            [sys.executable, "-m", "airgnn_mesh.cli", "chaos", *argv], capture_output=True, text=True, timeout=120
        )
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "error" in proc.stderr, proc.stderr
