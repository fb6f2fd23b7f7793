"""Node hosts: many node agents in one process on one Zenoh session (``mesh up --nodes-per-process K``).

* the plan: blocks of K consecutive nodes, a faulty node alone, names and command lines;
* the node host's loop over an in-memory session: each node's frames go to its own state, a
  bad frame is counted by the node it was sent to, a timeout is per node;
* over real processes (``mesh``): hosts of 4 nodes give bitwise the outputs of one process per
  node on 12 nodes; a node host killed with -9 is 4 missing senders, every later inference is
  judged per round against the centralized model and none is wrong.
"""

from __future__ import annotations

import os
import queue
import signal
from pathlib import Path

import numpy as np
import pytest
from fake_zenoh import FakeSession, Loop, wait
from fuzz_strategies import tiny_weights
from mesh_fixtures import inputs

from airgnn_mesh import wire
from airgnn_mesh.mesh.deploy.procs import MeshProcesses, MeshSpec
from airgnn_mesh.mesh.transport.weights_codec import weights_frame
from node_agent.__main__ import node_list, parser
from node_agent.agent import run_nodes


def test_spec_groups_nodes_into_hosts_and_keeps_a_faulty_node_alone():
    spec = MeshSpec(Path("run"), 10, nodes_per_process=4)
    assert spec.node_processes() == {"nodes-0-3": (0, 1, 2, 3), "nodes-4-7": (4, 5, 6, 7), "nodes-8-9": (8, 9)}
    one = MeshSpec(Path("run"), 3)
    assert one.node_processes() == {"node-0": (0,), "node-1": (1,), "node-2": (2,)}  # as before: one per node
    spec = MeshSpec(Path("run"), 7, nodes_per_process=3, node_ids=(0, 2, 3, 4, 5, 6), inject={4: "drop=0.1"})
    assert spec.node_processes() == {"nodes-0-3": (0, 2, 3), "nodes-5-6": (5, 6), "node-4": (4,)}
    procs = MeshProcesses(spec)
    assert procs.process_of(2) == "nodes-0-3" and procs.nodes_of("nodes-5-6") == (5, 6)
    argv = procs.args_of("nodes-0-3")
    assert argv[0] == "node_agent" and argv[argv.index("--node-ids") + 1] == "0,2,3"
    assert procs.args_of("node-4")[0] == "airgnn_mesh.chaos.faulty_node"  # the fault injector stays alone
    with pytest.raises(ValueError, match="--nodes-per-process must be >= 1, got 0"):
        MeshSpec(Path("run"), 3, nodes_per_process=0).node_processes()


def test_node_agent_takes_one_node_or_a_block(capsys):
    assert node_list(parser().parse_args(["--mesh", "m", "--node", "3"])) == [3]
    assert node_list(parser().parse_args(["--mesh", "m", "--node-ids", "4-6,9"])) == [4, 5, 6, 9]
    for argv, err in (
        (["--mesh", "m"], "one of the arguments --node --node-ids is required"),
        (["--mesh", "m", "--node", "1", "--node-ids", "2-3"], "not allowed with argument"),
        (["--mesh", "m", "--node-ids", "5-2"], "must look like 0-5 or 0,2,7, got '5-2'"),
    ):
        with pytest.raises(SystemExit) as exc:
            parser().parse_args(argv)
        assert exc.value.code == 2 and err in capsys.readouterr().err


def test_start_pacer_counts_the_nodes_of_host_processes():
    from airgnn_mesh.mesh.deploy.pacing import StartPacer

    class FakeDriver:
        calls: list = []

        def wait_nodes(self, count, timeout_s):
            self.calls.append(count)
            return True

    drv = FakeDriver()
    pacer = StartPacer(lambda: drv, limit=2)
    for k in range(5):
        pacer(k, 3 * k)  # hosts of 3 nodes
    assert drv.calls == [3, 6, 9]  # process k waits until the nodes of processes 0 .. k-2 are up


@pytest.fixture
def host_loop():
    """``run_nodes`` as nodes 4, 5, 6 of mesh "hz" over an in-memory session; an echoing
    emulator answers each tx with an rx of the same round, except for node 6 (its rounds
    time out)."""
    outs: queue.Queue = queue.Queue()
    session: FakeSession

    def on_put(k, payload):
        if k.startswith(wire.key("hz", "tx", "")):
            tx = wire.decode(payload, expect="tx")
            if tx.node != 6:
                rx = wire.RxFrame(tx.inference, tx.layer, tx.shift, tx.node, 1, np.asarray(tx.values) * 2.0, ())
                session.deliver(wire.key("hz", "rx", tx.node), wire.encode(rx))
        elif k.startswith(wire.key("hz", "out", "")):
            outs.put(wire.decode(payload, expect="out"))

    session = FakeSession(wire.encode(weights_frame(tiny_weights())), on_put)
    loop = Loop(run_nodes, session, "hz", [4, 5, 6], rx_timeout_s=0.5, weights_timeout_s=10.0)
    loop.outs = outs
    yield loop
    loop.close()


def test_node_host_dispatches_each_frame_to_its_node(host_loop):
    s = host_loop.session
    s.deliver(wire.key("hz", "rx", 5), b"garbage")  # counted by node 5 only
    s.deliver(wire.key("hz", "in", 4), wire.encode(wire.InputFrame(0, 5, np.ones((1, 1)))))  # node 5's, on 4's key
    for node, value in ((4, 1.0), (5, -1.0), (6, 0.5)):
        s.deliver(wire.key("hz", "in", node), wire.encode(wire.InputFrame(1, node, np.full((2, 1), value))))
    got = {}
    for _ in range(3):
        out = wait(host_loop.outs, "an out frame")
        got[out.node] = out
    assert set(got) == {4, 5, 6}
    assert got[4].error is None and got[5].error is None
    assert not np.array_equal(got[4].values, got[5].values)  # each node ran on its own input
    assert "timeout: node 6" in got[6].error  # only node 6's rounds went unanswered
    stats = {n: s.stats(wire.key("hz", "stats/node", n)) for n in (4, 5, 6)}
    assert [stats[n]["id"] for n in (4, 5, 6)] == [4, 5, 6]
    assert stats[5]["decode_rejected"] == 1 and stats[4]["decode_rejected"] == 0
    assert stats[4]["rejected"] == 1 and stats[6]["rejected"] == 0  # the input for another node
    assert stats[6]["timeouts"] == 1 and stats[4]["timeouts"] == 0
    assert all(stats[n]["last_done"] == 1 and stats[n]["weights_version"] == 1 for n in (4, 5, 6))


def test_node_host_hands_a_published_blob_to_every_node(host_loop):
    s = host_loop.session
    new = weights_frame(tiny_weights(), version=2)
    s.deliver(wire.key("hz", "weights"), wire.encode(new))
    s.deliver(wire.key("hz", "weights"), wire.encode(new)[:-3])  # truncated: rejected by every node
    for node in (4, 5):
        s.deliver(wire.key("hz", "in", node), wire.encode(wire.InputFrame(1, node, np.ones((1, 1)))))
    for _ in range(2):
        assert wait(host_loop.outs, "an out frame").weights_version == 2
    for node in (4, 5, 6):
        st = s.stats(wire.key("hz", "stats/node", node))
        assert st["weights_rejected"] == 1 and st["weights_version"] == 2


def _infer_all(zm, n_inferences: int):
    return [zm.driver.infer(inf, inputs(1 + inf % 3, seed=inf), timeout_s=20) for inf in range(n_inferences)]


@pytest.mark.mesh
def test_node_hosts_equal_one_process_per_node_bitwise(zenoh_meshes, tmp_path):
    from mesh_fixtures import make_run_dir

    from airgnn_mesh.mesh.apps.reference import CentralizedReference
    from airgnn_mesh.mesh.transport.runinfo import channel_seed, run_test_channel

    run = make_run_dir(tmp_path / "hosts", "nocsi")
    per_node = zenoh_meshes("perproc", run_dir=run)
    want = _infer_all(per_node, 5)
    per_node.close()
    hosts = zenoh_meshes("hosts", run_dir=run, nodes_per_process=4)
    assert sorted(hosts.procs.node_processes()) == ["nodes-0-3", "nodes-4-7", "nodes-8-11"]
    assert len(hosts.procs.procs) == 5  # emulator, weights service, 3 node hosts
    got = _infer_all(hosts, 5)
    ref = CentralizedReference(
        hosts.ckpt.weights, hosts.ckpt.graph, run_test_channel(hosts.ckpt), channel_seed(hosts.ckpt)
    )
    for inf, ((out_hosts, miss_hosts), (out_procs, miss_procs)) in enumerate(zip(got, want)):
        assert miss_hosts == miss_procs == set()
        assert np.array_equal(out_hosts, out_procs)  # bitwise: the protocol core is per node either way
        assert np.max(np.abs(out_hosts - ref.outputs(inf, inputs(1 + inf % 3, seed=inf)))) < 1e-9
    stats = [s for s in hosts.driver.stats() if s.get("role") == "node"]
    assert sorted(s["id"] for s in stats) == list(range(12))  # every node answers for itself


@pytest.mark.mesh
def test_killed_node_host_is_its_nodes_missing_and_no_inference_is_wrong(zenoh_meshes):
    from airgnn_mesh.mesh.apps.reference import CentralizedReference
    from airgnn_mesh.mesh.core.judge import judge
    from airgnn_mesh.mesh.transport.round_log import RoundLog
    from airgnn_mesh.mesh.transport.runinfo import channel_seed, run_test_channel

    zm = zenoh_meshes("hostkill", nodes_per_process=4, deadline_ms=500.0, lease_ms=2000)
    ck = zm.ckpt
    refs = {ck.weights.version: CentralizedReference(ck.weights, ck.graph, run_test_channel(ck), channel_seed(ck))}
    rounds = RoundLog(zm.session, "hostkill")
    n_rounds = sum(layer.n_shifts for layer in ck.weights.layers)
    victim = zm.procs.process_of(5)
    dead = set(zm.procs.nodes_of(victim))
    assert dead == {4, 5, 6, 7}
    verdicts = []
    for inf in range(8):
        if inf == 3:
            os.kill(zm.procs.procs[victim].pid, signal.SIGKILL)
            zm.procs.procs[victim].wait(timeout=10)
            assert zm.driver.wait_gone(dead, 10)  # one session gone: 4 liveliness tokens at once
        x = inputs(2, seed=inf)
        result = zm.driver.collect_result(inf, 2, zm.driver.submit(inf, x), timeout_s=20)
        v = judge(result, x, rounds.wait(inf, n_rounds, 5.0), refs, 0)
        verdicts.append(v.outcome)
        assert v.outcome == "correct", (inf, v.detail)
        if inf >= 3:
            assert result.missing == dead and v.answered == 8
            assert np.isnan(result.outputs[:, sorted(dead), :]).all()
        else:
            assert result.missing == set() and v.answered == 12
    assert verdicts.count("correct") == 8
    emu = next(s for s in zm.driver.stats() if s["role"] == "emulator")
    assert emu["missing"] == 5 * n_rounds * 4  # 5 inferences x every round x 4 nodes
