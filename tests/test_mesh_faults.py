"""Faults over real processes: kill -9 of a node, of the emulator; malformed frames; weights.

All ``mesh`` (they spawn processes); the 200-inference kill run is also ``slow``.
"""

import dataclasses
import os
import signal
import time

import numpy as np
import pytest
from mesh_fixtures import inputs, make_run_dir

from airgnn_mesh import wire
from airgnn_mesh.mesh.apps.evaluate import run_test_set
from airgnn_mesh.mesh.apps.infer import load_test_set
from airgnn_mesh.mesh.apps.reference import CentralizedReference
from airgnn_mesh.mesh.transport.driver import MeshTimeoutError
from airgnn_mesh.mesh.transport.runinfo import channel_seed, run_test_channel
from airgnn_mesh.mesh.transport.waiting import wait_matching, wait_until
from airgnn_mesh.tasks.source_localization import per_node_accuracy

pytestmark = [pytest.mark.mesh, pytest.mark.faults]
DEAD = 3


@pytest.mark.parametrize(
    "n_inferences,kill_at,draw_ahead_min", [(20, 6, 1), pytest.param(200, 60, None, marks=pytest.mark.slow)]
)
def test_kill9_node_survivors_equal_silenced_model(zenoh_meshes, n_inferences, kill_at, draw_ahead_min):
    """The fast case has the emulator draw every round ahead (``RoundDraws``), the slow one
    draws each round when it closes (the default for rounds this small)."""
    deadline_ms = 1000.0
    zm = zenoh_meshes(f"kill{n_inferences}", deadline_ms=deadline_ms, draw_ahead_min=draw_ahead_min)
    ref = CentralizedReference(zm.ckpt.weights, zm.ckpt.graph, run_test_channel(zm.ckpt), channel_seed(zm.ckpt))
    survivors = [i for i in range(12) if i != DEAD]
    n_rounds = sum(layer.n_shifts for layer in zm.ckpt.weights.layers)
    for inf in range(n_inferences):
        if inf == kill_at:
            os.kill(zm.procs.procs[f"node-{DEAD}"].pid, signal.SIGKILL)
        x = inputs(2, seed=inf)
        t0 = time.monotonic()
        out, missing = zm.driver.infer(inf, x, timeout_s=20)
        latency = time.monotonic() - t0
        if inf < kill_at:
            assert missing == set()
            assert np.max(np.abs(out - ref.outputs(inf, x))) < 1e-9
        else:
            assert missing == {DEAD}, f"inference {inf}: missing {missing}"
            assert latency < n_rounds * deadline_ms / 1000.0  # every round closed by its deadline
            assert np.all(np.isnan(out[:, DEAD, :]))
            want = ref.outputs(inf, x, silenced={DEAD})
            assert np.max(np.abs(out[:, survivors, :] - want[:, survivors, :])) < 1e-9
    emu = next(s for s in zm.driver.stats() if s["role"] == "emulator")
    assert emu["rounds"] == n_inferences * n_rounds
    assert emu["missing"] == (n_inferences - kill_at) * n_rounds
    assert (emu["drawn_ahead"] > 0) == (draw_ahead_min is not None)


def test_test_set_run_judges_every_inference_per_round_while_nodes_die(zenoh_meshes, tmp_path):
    """``mesh infer``'s evaluation under kill -9 of 2 of 12 node agents mid-run: every inference
    is judged per round (the emulator's reports of who was missing in which round), none is
    wrong, max |diff| over the correct ones is float rounding, the failed ones are listed."""
    dead = (3, 7)
    zm = zenoh_meshes("inferkill", make_run_dir(tmp_path / "inferkill", "nocsi", n_test=40), deadline_ms=500.0)
    x, y = load_test_set(zm.ckpt, None)
    killed = []

    def kill_after(k: int) -> None:  # inference k judged; k + 1 is in flight (window 2)
        if k == 4:
            for i in dead:
                os.kill(zm.procs.procs[f"node-{i}"].pid, signal.SIGKILL)
            killed.append(k)

    r = run_test_set(
        zm.driver,
        zm.ckpt,
        run_test_channel(zm.ckpt),
        channel_seed(zm.ckpt),
        x,
        y,
        batch=2,
        window=2,
        timeout_s=20.0,
        on_inference=kill_after,
        accuracy=per_node_accuracy,
    )
    assert killed == [4]
    c = r["verdicts"]
    assert sum(c.values()) == 20 and c["wrong"] == 0, r["wrong"]
    assert c["correct"] >= 15, r["failed_clean"]  # the survivors go on answering
    assert len(r["failed_clean"]) == c["failed_clean"]
    assert all(v["detail"] for v in r["failed_clean"])
    assert r["max_abs_diff"] < 1e-9
    assert set(dead) <= set(r["missing_senders"])
    assert r["nodes"] == 10  # the nodes that answered every correct inference: the survivors
    assert r["accuracy_mesh"] == r["accuracy_centralized"]


def test_kill9_emulator_fails_inflight_inference_with_timeout(zenoh_meshes):
    zm = zenoh_meshes("emukill")
    zm.driver.infer(0, inputs(1), timeout_s=20)
    emulator = zm.procs.procs["emulator"].pid
    os.kill(emulator, signal.SIGSTOP)  # no round can complete now: the inference below stays in flight
    targets = zm.driver.submit(1, inputs(64))
    assert targets == set(range(12))
    os.kill(emulator, signal.SIGKILL)
    t0 = time.monotonic()
    with pytest.raises(MeshTimeoutError, match="emulator is gone"):
        zm.driver.collect(1, 64, targets, timeout_s=2.0)
    assert time.monotonic() - t0 < 4.0


def test_malformed_frames_on_every_key_dropped_and_counted(zenoh_meshes):
    import zenoh

    zm = zenoh_meshes("garbage")
    s = zm.session
    nan_in = wire.encode(wire.InputFrame(5, 0, np.ones((1, 1))))
    nan_in = wire.seal(bytes(wire.unseal(nan_in)).replace(np.float64(1.0).tobytes(), np.float64(np.nan).tobytes()))
    bad = [b"\x00garbage", wire.encode(wire.RxFrame(0, 0, 0, 0, 1, np.ones((1, 1)), ()))[:-3]]
    pubs = []
    for k in [
        wire.key("garbage", "in", 0),
        wire.key("garbage", "rx", 0),
        wire.key("garbage", "tx", 0),
        wire.key("garbage", "out", 0),
        wire.key("garbage", "weights"),
        wire.key("garbage", "topology"),
    ]:
        pub = s.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_matching(pub, 10.0), f"no subscriber on {k}"
        for payload in bad:
            pub.put(payload)
        pubs.append(pub)
    pubs[0].put(nan_in)
    pubs[2].put(wire.encode(wire.TxFrame(0, 0, 0, 5, 1, np.ones((1, 1)))))  # node id differs from key
    token = s.liveliness().declare_token(wire.alive_key("garbage", "node", "not-a-number"))

    def counts():
        st = {(d["role"], d.get("id")): d for d in zm.driver.stats()}
        node0, emu = st.get(("node", 0)), st.get(("emulator", None))
        if node0 and emu and node0["decode_rejected"] >= 5 and node0["weights_rejected"] >= 2 and emu["rejected"] >= 5:
            return node0, emu
        return None

    node0, emu = wait_until(counts, 10.0, "rejection counters")
    assert node0["decode_rejected"] == 5 and node0["weights_rejected"] == 2  # in x3, rx x2; weights x2
    assert emu["rejected"] == 5  # tx x3 (2 bad + wrong node), topology x2
    assert wait_until(lambda: zm.driver.decode_rejected >= 0 and zm.driver.frames_rejected() >= 12, 10.0, "total")
    del token
    # the mesh still computes the centralized model
    ref = CentralizedReference(zm.ckpt.weights, zm.ckpt.graph, run_test_channel(zm.ckpt), channel_seed(zm.ckpt))
    x = inputs(3)
    out, _ = zm.driver.infer(10, x, timeout_s=20)
    assert np.max(np.abs(out - ref.outputs(10, x))) < 1e-9


def test_weights_new_version_adopted_bad_blob_rejected(zenoh_meshes):
    from airgnn_mesh.mesh.transport.weights_client import fetch_weights, publish_weights
    from airgnn_mesh.mesh.transport.weights_codec import weights_frame

    zm = zenoh_meshes("weights")
    w1 = zm.ckpt.weights
    w2 = dataclasses.replace(w1, readout_bias=w1.readout_bias + 0.5)
    assert publish_weights(zm.session, "weights", w2) == 2

    def versions():
        vs = [d["weights_version"] for d in zm.driver.stats() if d["role"] == "node"]
        return len(vs) == 12 and set(vs) == {2}

    wait_until(versions, 10.0, "all nodes on version 2")
    good = weights_frame(w2, version=3)
    tampered = wire.WeightsFrame(
        3, good.sha256, good.header, {**good.arrays, "readout/bias": good.arrays["readout/bias"] * 0}
    )
    zm.session.put(wire.key("weights", "weights"), wire.encode(tampered))
    wait_until(
        lambda: all(d.get("weights_rejected", 0) >= 1 for d in zm.driver.stats() if d["role"] == "node"),
        10.0,
        "bad blob rejected by every node",
    )
    assert fetch_weights(zm.session, "weights")[0].version == 2  # late joiners get v2, not the bad v3
    chan, seed = run_test_channel(zm.ckpt), channel_seed(zm.ckpt)
    x = inputs(2)
    out, _ = zm.driver.infer(0, x, timeout_s=20)
    assert np.max(np.abs(out - CentralizedReference(w2, zm.ckpt.graph, chan, seed).outputs(0, x))) < 1e-9
