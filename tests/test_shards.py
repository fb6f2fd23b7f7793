"""Sharded channel emulation (``mesh up --emulators E``): E emulator shards, each owning a part
of the nodes, exchanging one bundle per round; their rx are bitwise one emulator's.

* the partition: balanced, deterministic, neighbours together;
* in-process (the node and shard state machines, every frame encoded): 2 and 3 shards equal
  one emulator bitwise on every channel; a bundle lost on its way makes one shard close a round
  without that peer's nodes, the shards' reports then differ, and the judge checks each
  receiver against the model with the senders *its* shard reported missing -- judged as one
  round the same outputs would be wrong;
* over Zenoh (``mesh``): 2 and 3 shard processes, one router each, equal one emulator bitwise;
  each shard handles only its own nodes' frames; ``mesh status`` shows every shard; a shard
  killed with -9 fails the inference in flight cleanly, and afterwards its nodes are missing
  senders while every other node's output is judged correct.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from mesh_fixtures import CHANNELS, inputs, tiny_graph, tiny_weights

from airgnn_mesh import wire
from airgnn_mesh.graph import Graph
from airgnn_mesh.mesh.apps.reference import CentralizedReference
from airgnn_mesh.mesh.core.emulation import Topology
from airgnn_mesh.mesh.core.inprocess import InProcessMesh
from airgnn_mesh.mesh.core.judge import PerReceiver, ShardedRound, judge
from airgnn_mesh.mesh.core.partition import block_sizes, cut_edges, partition, rcm_blocks, shard_of
from airgnn_mesh.mesh.core.sharding import ShardCore
from airgnn_mesh.mesh.transport.driver import InferenceResult
from airgnn_mesh.mesh.transport.session import open_client
from airgnn_mesh.mesh.transport.status import MeshObserver

SEED = 7


# ---- the partition ----------------------------------------------------------------------------
def _geometric(n: int, seed: int = 0) -> Graph:
    from airgnn_mesh.graph import radius_edges

    pos = np.random.default_rng(seed).uniform(0, 10, size=(n, 2))
    s, r = radius_edges(pos, 1.5)
    return Graph.from_edges(n, s, r, positions=pos).normalized()


@pytest.mark.parametrize("n_shards", [1, 2, 3, 5])
def test_partition_is_balanced_deterministic_and_covers_every_node(n_shards):
    g = tiny_graph()
    blocks = partition(g, n_shards)
    assert sorted(np.concatenate(blocks).tolist()) == list(range(12))
    assert sorted(len(b) for b in blocks) == sorted(block_sizes(12, n_shards))
    again = partition(tiny_graph(), n_shards)  # a fresh graph object: computed anew, the same
    assert all(np.array_equal(a, b) for a, b in zip(blocks, again))
    assert (shard_of(blocks, 12) >= 0).all()


def test_partition_keeps_neighbours_together_on_a_geometric_graph():
    g = _geometric(400)
    blocks = partition(g, 4)
    shuffled = np.random.default_rng(1).permutation(400)
    random_cut = cut_edges(g, [np.sort(shuffled[i::4]) for i in range(4)])
    assert cut_edges(g, blocks) < 0.25 * random_cut  # cells of a geometric graph cut few links
    assert cut_edges(g, blocks) <= cut_edges(g, rcm_blocks(g, 4))  # the better of the two candidates


def test_partition_refuses_more_shards_than_it_can_make():
    with pytest.raises(ValueError, match="--emulators must be in 1..12 for a graph of 12 nodes, got 13"):
        partition(tiny_graph(), 13)


# ---- in-process: shards equal one emulator bitwise ---------------------------------------------
@pytest.mark.parametrize("channel", list(CHANNELS))
def test_two_and_three_shards_equal_one_emulator_bitwise(channel):
    g, (_, w) = tiny_graph(), tiny_weights()
    one = InProcessMesh(g, w, CHANNELS[channel], SEED)
    sharded = {e: InProcessMesh(g, w, CHANNELS[channel], SEED, n_shards=e) for e in (2, 3)}
    ref = CentralizedReference(w, g, CHANNELS[channel], SEED)
    for inf, batch in ((0, 1), (1, 4)):
        x = inputs(batch, seed=inf)
        want, _ = one.infer(inf, x)
        assert np.max(np.abs(want - ref.outputs(inf, x))) < 1e-9
        for e, mesh in sharded.items():
            got, missing = mesh.infer(inf, x)
            assert missing == set() and np.array_equal(got, want), (channel, e, inf)
    reports = sharded[3].reports
    assert sorted({r.shard for r in reports}) == [0, 1, 2] and all(r.missing == () for r in reports)


def test_dead_node_is_missing_alike_in_every_shard():
    g, (_, w) = tiny_graph(), tiny_weights()
    x = inputs(2, seed=3)
    want, miss1 = InProcessMesh(g, w, CHANNELS["nocsi"], SEED, dead={5}).infer(3, x)
    mesh = InProcessMesh(g, w, CHANNELS["nocsi"], SEED, dead={5}, n_shards=3)
    got, miss3 = mesh.infer(3, x)
    assert miss1 == miss3 == {5} and np.array_equal(got, want, equal_nan=True)
    assert all(r.missing == (5,) for r in mesh.reports)  # its owner decided, every shard agrees


def _shard_rounds(mesh: InProcessMesh, inf: int) -> dict:
    frames: dict = {}
    for r in mesh.reports:
        if r.inference == inf:
            frames.setdefault((r.layer, r.shift), {})[r.shard] = r
    receivers = {s: tuple(int(i) for i in b) for s, b in enumerate(mesh.blocks)}
    return {k: ShardedRound(f, receivers) for k, f in frames.items()}


def test_a_lost_bundle_splits_one_round_and_the_judge_checks_each_receiver_by_its_shard():
    g, (_, w) = tiny_graph(), tiny_weights()
    mesh = InProcessMesh(g, w, CHANNELS["nocsi"], SEED, n_shards=2)
    ref = {1: CentralizedReference(w, g, CHANNELS["nocsi"], SEED)}
    x, inf = inputs(2, seed=9), 9
    lost = (inf, 0, 1)  # shard 0's bundle of this round never reaches shard 1

    def drop(dest, f):
        return dest == 1 and isinstance(f, wire.ShardFrame) and f.shard == 0 and f.round_id == lost

    out, missing = mesh.infer(inf, x, drop=drop)
    rounds = _shard_rounds(mesh, inf)
    shard0 = set(mesh.blocks[0].tolist())
    split = rounds[(0, 1)]
    assert not split.agreed and set(split.frames[1].missing) == shard0 and split.frames[0].missing == ()
    assert isinstance(split.silenced(), PerReceiver)
    # shard 1's nodes heard that shard 0's were missing (and, stalled by the lost round, they were late
    # in the next round, so they are missing there too: rounds that went on meanwhile closed without them)
    assert shard0 <= missing
    result = InferenceResult(inf, out, missing, {}, {}, {n: 1 for n in range(12)})
    v = judge(result, x, rounds, ref, 1)
    assert v.outcome == "correct" and v.answered == 12, v.detail
    # the same outputs judged as if the round had silenced shard 0's nodes for everybody, or for nobody
    for everybody in (True, False):
        frame = split.frames[1 if everybody else 0]
        flat = {**rounds, (0, 1): wire.RoundFrame(*lost, 1, frame.missing, (1,))}
        assert judge(result, x, flat, ref, 1).outcome == "wrong"


def test_reference_per_receiver_equals_the_uniform_mask_when_the_groups_agree():
    g, (_, w) = tiny_graph(), tiny_weights()
    ref = CentralizedReference(w, g, CHANNELS["csi"], SEED)
    x = inputs(3, seed=2)
    blocks = partition(g, 3)
    same = PerReceiver(tuple((tuple(b.tolist()), frozenset({4})) for b in blocks))
    uniform = ref.outputs(2, x, silenced={(0, 1): {4}})
    assert np.array_equal(ref.outputs(2, x, silenced={(0, 1): same}), uniform)
    assert not np.allclose(uniform, ref.outputs(2, x))  # the silencing matters


# ---- the shard core ---------------------------------------------------------------------------
def test_shard_core_takes_its_own_nodes_and_stops_waiting_for_a_gone_peer():
    g = tiny_graph()
    blocks = partition(g, 2)
    core = ShardCore(Topology(1, g, CHANNELS["nocsi"], SEED), 0, blocks, deadline_s=1.0, report_rounds=True)
    mine, theirs = blocks[0].tolist(), blocks[1].tolist()
    x = np.ones((1, 1))
    assert core.on_tx(wire.TxFrame(0, 0, 0, theirs[0], 1, x), 0.0) == []
    assert core.counters["foreign"] == 1
    out = []
    for i in mine:
        out += core.on_tx(wire.TxFrame(0, 0, 0, i, 1, x), 0.0)
    assert out == [] and len(core.outbox) == 1 and core.outbox[0].nodes == tuple(mine)  # waits for shard 1
    rx = core.on_peer(1, False, 0.1)  # shard 1's token went: not waited for
    assert sorted(f.node for f in rx) == mine and set(rx[0].missing) == set(theirs)
    assert core.reports[-1].shard == 0 and set(core.reports[-1].missing) == set(theirs)


def test_shard_core_closes_at_the_grace_deadline_and_then_does_not_wait_for_a_silent_peer():
    g = tiny_graph()
    blocks = partition(g, 2)
    core = ShardCore(Topology(1, g, CHANNELS["nocsi"], SEED), 1, blocks, deadline_s=1.0, report_rounds=True)
    x = np.ones((1, 1))
    for i in blocks[1].tolist():
        core.on_tx(wire.TxFrame(0, 0, 0, i, 1, x), 0.0)
    assert core.expire(1.2) == [] and core.next_deadline() == pytest.approx(1.5)  # deadline + grace
    rx = core.expire(1.5)
    assert len(rx) == len(blocks[1]) and core.peer_suspect == {0} and core.counters["bundles_missed"] == 1
    later = []
    for i in blocks[1].tolist():
        later += core.on_tx(wire.TxFrame(0, 0, 1, i, 1, x), 2.0)
    assert len(later) == len(blocks[1])  # a suspect peer costs one deadline, not one per round


# ---- over Zenoh ----------------------------------------------------------------------------------
def _infer_all(zm, n: int):
    return [zm.driver.infer(inf, inputs(1 + inf % 3, seed=inf), timeout_s=20) for inf in range(n)]


@pytest.mark.mesh
def test_shard_processes_equal_one_emulator_bitwise(zenoh_meshes, tmp_path):
    from mesh_fixtures import make_run_dir

    run = make_run_dir(tmp_path / "shards", "nocsi")
    one = zenoh_meshes("oneemu", run_dir=run)
    want = _infer_all(one, 4)
    one.close()
    for e, k in ((2, 1), (3, 2)):
        zm = zenoh_meshes(f"shards{e}", run_dir=run, emulators=e, nodes_per_process=k)
        assert sorted(n for n in zm.procs.procs if n.startswith("emulator")) == [f"emulator-{s}" for s in range(e)]
        # its own session, as `mesh status` has (a liveliness query on the driver's, which holds a
        # liveliness subscriber, can lose tokens)
        observer_session = open_client(zm.procs.spec.endpoint)
        observer = MeshObserver(observer_session, f"shards{e}", 12, e)
        got = _infer_all(zm, 4)
        for (out, miss), (out1, miss1) in zip(got, want):
            assert miss == miss1 == set() and np.array_equal(out, out1), e
        emus = sorted((s for s in zm.driver.stats() if s.get("role") == "emulator"), key=lambda s: s["shard"])
        owned = [set(s["owned"]) for s in emus]
        assert [len(o) for o in owned] == block_sizes(12, e) and set().union(*owned) == set(range(12))
        for s in emus:  # each shard took its own nodes' frames only and heard every peer every round
            assert s["foreign"] == 0 and s["rounds"] == 4 * 4 and s["bundles_sent"] == 16
            assert s["missing"] == 0 and s["peers_alive"] == sorted(set(range(e)) - {s["shard"]})
        assert observer.wait_rounds(4 * 4 * e, 10)  # every shard reports every round
        snap = observer.snapshot()
        assert snap["emulators_alive"] == list(range(e)) and snap["rounds_observed"] == 16, snap
        assert [x["nodes"] for x in snap["emulators"]] == [len(o) for o in owned] and snap["open_rounds"] == 0
        assert all(r["missing"] == [] and "shards_missing" not in r for r in snap["recent_rounds"])
        if e == 2:  # a new topology reaches every shard (each acknowledges it) and applies from the next inference
            from mesh_fixtures import channel_dict

            other = tiny_graph(seed=11)
            zm.driver.set_topology(wire.TopologyFrame(2, other.to_arrays(), channel_dict(CHANNELS["csi"]), SEED))
            x = inputs(2, seed=40)
            out, _ = zm.driver.infer(40, x, timeout_s=20)
            ref = CentralizedReference(zm.ckpt.weights, other, CHANNELS["csi"], SEED).outputs(40, x)
            assert np.max(np.abs(out - ref)) < 1e-9
        observer_session.close()
        zm.close()


@pytest.mark.mesh
def test_killed_shard_fails_cleanly_and_the_other_shards_stay_correct(zenoh_meshes):
    from airgnn_mesh.mesh.apps.evaluate import run_test_set
    from airgnn_mesh.mesh.apps.infer import load_test_set
    from airgnn_mesh.mesh.transport.runinfo import channel_seed, run_test_channel
    from airgnn_mesh.tasks.source_localization import per_node_accuracy

    zm = zenoh_meshes("shardkill", emulators=2, deadline_ms=500.0, rx_timeout_s=2.0, lease_ms=2000)
    owned = {s["shard"]: set(s["owned"]) for s in zm.driver.stats() if s.get("role") == "emulator"}
    x, y = load_test_set(zm.ckpt, None)
    ch, seed = run_test_channel(zm.ckpt), channel_seed(zm.ckpt)
    first = run_test_set(zm.driver, zm.ckpt, ch, seed, x[:4], y[:4], batch=2, window=1, accuracy=per_node_accuracy)
    assert first["verdicts"] == {"correct": 2, "failed_clean": 0, "wrong": 0} and first["nodes"] == 12
    victim = zm.procs.procs["emulator-1"]
    os.kill(victim.pid, signal.SIGSTOP)  # frozen first: the next inference is surely in flight when it dies
    inf = zm.driver.next_inference()
    targets = zm.driver.submit(inf, x[:2])
    os.kill(victim.pid, signal.SIGKILL)
    victim.wait(timeout=10)
    t0 = time.monotonic()
    try:
        res = zm.driver.collect_result(inf, 2, targets, timeout_s=8.0)
    except Exception as exc:  # noqa: BLE001 - a clear timeout is a clean failure
        assert "timed out" in str(exc)
    else:
        assert not res.errors or all("timeout" in e for e in res.errors.values()), res.errors
        assert owned[1] <= res.missing | set(res.errors)  # the dead shard's nodes: gone or timed out
    assert time.monotonic() - t0 < 10.0
    assert zm.driver.wait_gone(owned[1], 15)  # their router died with the shard
    after = run_test_set(
        zm.driver, zm.ckpt, ch, seed, x[:8], y[:8], batch=2, window=1, base=inf + 1, accuracy=per_node_accuracy
    )
    assert after["verdicts"]["wrong"] == 0 and after["verdicts"]["correct"] >= 3, after
    assert set(after["missing_senders"]) == owned[1] and after["nodes"] == len(owned[0])
    assert after["max_abs_diff"] < 1e-9


def test_a_round_a_peer_shard_reached_is_not_dropped_as_ahead_of_its_time():
    """A shard whose own nodes are late may open round (0, 0, 0) after a peer's bundle opened
    (0, 0, 1): that later round is legitimate (the peer's nodes reached it), not a forged one."""
    g = tiny_graph()
    blocks = partition(g, 2)
    topo = Topology(1, g, CHANNELS["nocsi"], SEED)
    core, peer = (ShardCore(topo, s, blocks, deadline_s=1.0) for s in (0, 1))
    x = np.ones((1, 1))
    for i in blocks[1].tolist():
        peer.on_tx(wire.TxFrame(0, 0, 1, i, 1, x), 0.0)
    (bundle,) = peer.outbox
    core.on_bundle(bundle, 0.0)
    core.on_tx(wire.TxFrame(0, 0, 0, int(blocks[0][0]), 1, x), 0.1)
    assert (0, 0, 1) in core.rounds and (0, 0, 0) in core.rounds
    assert core.admission.counters["future"] == 0
