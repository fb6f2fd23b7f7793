"""The mesh's own processes over mutual TLS with access control at the router.

One 12-node mesh started by ``MeshProcesses`` with ``secure_dir`` (a CA, one certificate per
identity and one Zenoh config per process from ``airgnn_mesh.mesh.deploy.secure``) serves every
test of this module. Checked:

* every process got its own config and a ``tls/`` endpoint; the driver's certificate runs
  inference, and every node, the emulator and the weights service answer stats queries;
* a session without a client certificate, one whose certificate comes from another CA, and a
  plain-TCP one cannot open a session to the router;
* an intruder holding node 1's certificate cannot get frames delivered on ``rx/0``, ``tx/0``,
  ``weights``, ``in/0``, ``out/0``, ``rounds`` or ``topology`` while the mesh runs inferences
  (well-formed frames for the very inference in flight, and a valid checksummed weights
  blob), and the mesh's outputs equal the centralized model (< 1e-9) meanwhile. Delivery is
  what is checked (a denied put raises nothing at the sender): an observer subscribed to
  ``airgnn/<mesh>/**`` records every sample carrying the intruder's attachment tag. The
  intruder's denied puts precede, on its one link and at one priority, a marker put on its
  own ``out/1`` (allowed: the positive control); once the marker arrives, anything sent
  before it would have arrived first.
"""

from __future__ import annotations

import dataclasses
import json
import queue
import time
from types import SimpleNamespace

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

from mesh_fixtures import assert_no_process_left, inputs, make_run_dir, reap  # noqa: E402

from airgnn_mesh import wire  # noqa: E402
from airgnn_mesh.checkpoint import load_checkpoint  # noqa: E402
from airgnn_mesh.mesh.apps.reference import CentralizedReference  # noqa: E402
from airgnn_mesh.mesh.deploy import secure  # noqa: E402
from airgnn_mesh.mesh.deploy.procs import MeshProcesses, MeshSpec, free_port  # noqa: E402
from airgnn_mesh.mesh.transport.driver import ZenohDriver  # noqa: E402
from airgnn_mesh.mesh.transport.runinfo import channel_seed, run_test_channel  # noqa: E402

pytestmark = pytest.mark.mesh
M = "secure"
N = 12
TAG = b"intruder"


def _conf(path, **overrides):
    conf = zenoh.Config.from_file(str(path))
    for k, v in overrides.items():
        conf.insert_json5(k.replace(".", "/"), json.dumps(v))
    return conf


@pytest.fixture(scope="module")
def smesh(tmp_path_factory):
    root = tmp_path_factory.mktemp("secure-mesh")
    run = make_run_dir(root / "run", "nocsi")
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    configs = secure.make_secure_dir(root / "secure", N, M, ep, ep)
    mp = MeshProcesses(MeshSpec(run, N, mesh=M, port=port, secure_dir=root / "secure", log_dir=root / "logs"))
    sessions: list = []

    def open_session(conf):
        s = zenoh.open(conf)
        sessions.append(s)
        return s

    try:
        mp.start(timeout_s=60)
        ckpt = load_checkpoint(run)
        driver = ZenohDriver(open_session(_conf(configs["driver"])), M, N, ckpt.weights.n_outputs)
        driver.wait_ready(N, timeout_s=60)
        ref = CentralizedReference(ckpt.weights, ckpt.graph, run_test_channel(ckpt), channel_seed(ckpt))
        yield SimpleNamespace(
            mp=mp, configs=configs, root=root, port=port, ckpt=ckpt, driver=driver, ref=ref, open=open_session
        )
    finally:
        for s in reversed(sessions):
            s.close()
        pids = list(mp.pids().values())
        mp.stop()
        assert_no_process_left(pids)


def test_every_process_runs_tls_with_its_own_certificate(smesh):
    mp = smesh.mp
    for name in ["emulator", "weights", *(f"node-{i}" for i in range(N))]:
        args = mp.args_of(name)
        assert args[args.index("--zenoh-config") + 1] == str(smesh.configs[name])
        assert f"tls/127.0.0.1:{smesh.port}" in args
    node3 = json.loads(smesh.configs["node-3"].read_text().split("\n", 1)[1])["transport"]["link"]["tls"]
    assert node3["connect_certificate"].endswith("node-3.pem") and node3["enable_mtls"] is True
    for name in secure.identities(N) + ["ca"]:
        assert (smesh.root / "secure" / "certs" / f"{name}-key.pem").stat().st_mode & 0o777 == 0o600
    out, missing = smesh.driver.infer(0, inputs(3, seed=100), timeout_s=30)
    assert missing == set() and np.max(np.abs(out - smesh.ref.outputs(0, inputs(3, seed=100)))) < 1e-9
    stats = smesh.driver.stats()
    assert sorted(s["id"] for s in stats if s["role"] == "node") == list(range(N))  # node replies pass the ACL
    assert {s["role"] for s in stats} == {"node", "emulator", "weights"}


def test_no_certificate_foreign_ca_or_plain_tcp_cannot_connect(smesh):
    node0 = smesh.configs["node-0"]
    short = {"connect.timeout_ms": 2000}
    smesh.open(_conf(node0, **short))  # the legitimate certificate connects
    with pytest.raises(zenoh.ZError):
        zenoh.open(
            _conf(
                node0,
                **short,
                **{"transport.link.tls.connect_certificate": None, "transport.link.tls.connect_private_key": None},
            )
        ).close()
    foreign = secure.make_pki(smesh.root / "foreign", ["node-0", "weights"], ca_name="someone else's CA")
    for name in ("node-0", "weights"):  # the right names, signed by the wrong CA
        with pytest.raises(zenoh.ZError):
            zenoh.open(
                _conf(
                    node0,
                    **short,
                    **{
                        "transport.link.tls.connect_certificate": foreign[name][0],
                        "transport.link.tls.connect_private_key": foreign[name][1],
                    },
                )
            ).close()
    with pytest.raises(zenoh.ZError):
        zenoh.open(_conf(node0, **short, **{"connect.endpoints": [f"tcp/127.0.0.1:{smesh.port}"]})).close()


def _evil_frames(ckpt, inference: int, batch: int) -> dict[str, bytes]:
    """Well-formed frames for inference ``inference`` on keys node 1 does not own."""
    from airgnn_mesh.mesh.transport.weights_codec import weights_frame

    w = ckpt.weights
    f_in = w.layers[0].taps.shape[1] if w.layers[0].taps.ndim == 3 else 1
    big = np.full((batch, f_in), 1e3)
    evil_w = dataclasses.replace(w, readout_bias=w.readout_bias + 100.0)
    return {
        wire.key(M, "rx", 0): wire.encode(wire.RxFrame(inference, 0, 0, 0, 1, big, ())),
        wire.key(M, "tx", 0): wire.encode(wire.TxFrame(inference, 0, 0, 0, 1, big)),
        wire.key(M, "weights"): wire.encode(weights_frame(evil_w, 99)),
        wire.key(M, "in", 0): wire.encode(wire.InputFrame(inference, 0, big)),
        wire.key(M, "out", 0): wire.encode(wire.OutFrame(inference, 0, 1, np.full((batch, w.n_outputs), 1e6), ())),
        wire.key(M, "rounds"): b"forged round report",
        wire.key(M, "topology"): b"forged topology",
    }


def test_intruder_with_node1_cert_gets_nothing_delivered_on_keys_it_does_not_own(smesh):
    seen: queue.Queue = queue.Queue()

    def on_sample(s):
        if s.attachment is not None and s.attachment.to_bytes() == TAG:
            seen.put((str(s.key_expr), s.payload.to_bytes()))

    observer = smesh.open(_conf(smesh.configs["driver"]))
    sub = observer.declare_subscriber(f"airgnn/{M}/**", on_sample)
    intruder = smesh.open(_conf(smesh.configs["node-1"]))  # node 1's real certificate and key
    marker_key = wire.key(M, "out", 1)

    def put(key_expr, payload):
        intruder.put(key_expr, payload, attachment=TAG, congestion_control=zenoh.CongestionControl.BLOCK)

    # until the router routes the intruder's own key to the observer (subscription propagated)
    deadline = time.monotonic() + 20
    while True:
        put(marker_key, b"hello")
        try:
            assert seen.get(timeout=0.2) == (marker_key, b"hello")
            break
        except queue.Empty:
            assert time.monotonic() < deadline, "the observer never received node 1's own out/1"
    while not seen.empty():  # later hellos still in flight are fine; drained below
        seen.get()

    n_inferences, batch = 5, 2
    for inf in range(1, 1 + n_inferences):
        x = inputs(batch, seed=inf)
        targets = smesh.driver.submit(inf, x)
        for key_expr, payload in _evil_frames(smesh.ckpt, inf, batch).items():  # during the inference
            put(key_expr, payload)
        out, missing = smesh.driver.collect(inf, batch, targets, timeout_s=30)
        assert missing == set()
        assert np.max(np.abs(out - smesh.ref.outputs(inf, x))) < 1e-9, f"inference {inf} disturbed"
    put(marker_key, b"marker")  # allowed, and after every denied put on the same link
    got = []
    deadline = time.monotonic() + 20
    while not got or got[-1] != (marker_key, b"marker"):
        try:
            got.append(seen.get(timeout=max(0.01, deadline - time.monotonic())))
        except queue.Empty:
            raise AssertionError(f"the intruder's own out/1 marker was not delivered; saw {got}") from None
    leaked = [k for k, _ in got if k != marker_key]
    assert not leaked, f"delivered despite the ACL: {leaked}"
    assert all(p in (b"hello", b"marker") for _, p in got)
    # nobody adopted the forged weights, and the mesh still computes the centralized model
    stats = smesh.driver.stats()
    assert {s["weights_version"] for s in stats if s["role"] == "node"} == {1}
    assert [s["version"] for s in stats if s["role"] == "weights"] == [1]
    x = inputs(batch, seed=50)
    out, _ = smesh.driver.infer(50, x, timeout_s=30)
    assert np.max(np.abs(out - smesh.ref.outputs(50, x))) < 1e-9
    del sub


def test_mesh_up_secure_then_infer_with_only_the_run_dir(tmp_path, capsys):
    """``mesh up --secure``: the run's mesh state names the driver's config, so ``mesh infer
    --run DIR`` needs no flag, nor does ``weights publish`` (it takes the weights service's certificate)."""
    import signal
    import subprocess
    import sys

    import psutil

    from airgnn_mesh.cli import main

    run = make_run_dir(tmp_path / "run", n_test=8)
    up = subprocess.Popen(
        [sys.executable, "-m", "airgnn_mesh.cli", "mesh", "up", "--run", str(run), "--mesh", "sec-cli", "--secure"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        process_group=0,
    )
    pids: list = []
    try:
        line = up.stdout.readline()
        while line and "ready in" not in line:
            line = up.stdout.readline()
        assert "over mutual TLS with access control" in line and "tls/127.0.0.1:" in line, line
        state = json.loads((run / "mesh" / "state.json").read_text())
        pids = list(state["pids"].values()) + [c.pid for c in psutil.Process(up.pid).children(recursive=True)]
        assert state["secure"] is True and state["zenoh_config"].endswith("driver.json5")
        assert main(["mesh", "infer", "--run", str(run), "--samples", "8", "--batch", "4", "--json"]) == 0
        report = json.loads(capsys.readouterr().out)
        assert report["nodes"] == 12 and report["max_abs_diff"] < 1e-9
        assert state["weights_zenoh_config"] == str(run / "mesh" / "secure" / "weights.json5")
        assert main(["weights", "publish", "--run", str(run)]) == 0  # speaks as the weights service
        assert "published weights version 2" in capsys.readouterr().out
        from airgnn_mesh.mesh.transport.waiting import wait_until
        from airgnn_mesh.mesh.transport.weights_client import current_version

        with zenoh.open(_conf(state["zenoh_config"])) as session:  # the service adopted it (the ACL let it through)
            wait_until(lambda: current_version(session, "sec-cli") == 2, 20, "the weights service serving version 2")
        up.send_signal(signal.SIGTERM)
        assert up.wait(timeout=30) == 0
        assert_no_process_left(pids)
    finally:
        reap([up], pids)  # whatever happened above, nothing survives the test


def _emulator_stats(smesh) -> dict:
    from airgnn_mesh.mesh.transport.driver import stats_replies

    (stats,) = stats_replies(smesh.driver.session, M, 5.0, selector="stats/emulator/*")[0]
    return stats


def test_insider_replays_and_future_rounds_are_dropped_and_counted_and_inferences_stay_correct(smesh):
    """An insider with node 1's certificate (allowed to put on ``tx/1`` and ``out/1``) resends node
    1's recorded frames -- of the round before the one node 1 is in, and of earlier inferences --
    and sends node 1's frames relabelled for rounds it cannot have reached: of an inference the
    driver has not begun, and two rounds ahead of a round still open. The emulator drops each one
    and counts it (``replayed``, ``future`` in its stats), the driver counts the replayed output
    (``stale_outputs``), and every inference equals the centralized model with the senders the
    emulator reported missing silenced, per round."""
    from airgnn_mesh.mesh.core.judge import judge
    from airgnn_mesh.mesh.transport.round_log import RoundLog
    from airgnn_mesh.mesh.transport.waiting import wait_until

    drv, layers = smesh.driver, smesh.ckpt.weights.layers
    rounds_of = [(layer, shift) for layer, lw in enumerate(layers) for shift in range(lw.n_shifts)]
    log = RoundLog(drv.session, M)
    intruder = smesh.open(_conf(smesh.configs["node-1"]))  # node 1's real certificate and key
    recorded: dict = {}  # (inference, layer, shift) -> node 1's tx frame; inference -> its out frame
    replay_previous: dict = {"on": False, "sent": 0}

    def put(key_expr, payload):  # tagged, so that the intruder's own subscribers can tell its puts apart
        intruder.put(key_expr, payload, attachment=TAG, congestion_control=zenoh.CongestionControl.BLOCK)

    def on_tx(sample):
        if sample.attachment is not None:
            return  # the intruder's own put
        f = wire.decode(sample.payload.to_bytes(), expect="tx")
        recorded[f.round_id] = sample.payload.to_bytes()
        k = rounds_of.index((f.layer, f.shift))
        if replay_previous["on"] and k > 0:  # node 1 is in round k: round k-1 is closed, node 1 heard in it
            put(wire.key(M, "tx", 1), recorded[(f.inference, *rounds_of[k - 1])])
            replay_previous["sent"] += 1

    subs = [
        intruder.declare_subscriber(wire.key(M, "tx", 1), on_tx),
        intruder.declare_subscriber(
            wire.key(M, "out", 1),
            lambda s: None if s.attachment is not None else recorded.setdefault(("out", 1), s.payload.to_bytes()),
        ),
    ]

    def checked(inf, x, timeout_s=30.0):
        result = drv.collect_result(inf, x.shape[0], drv.submit(inf, x), timeout_s)
        v = judge(result, x, log.wait(inf, len(rounds_of), 10.0), {1: smesh.ref}, 0)
        assert v.outcome == "correct", (inf, v.detail)
        return v

    base, batch = 200, 2
    for _ in range(20):  # until the intruder's subscription is in place: node 1's frames all recorded
        checked(base, inputs(batch, seed=base))
        if all((base, *r) in recorded for r in rounds_of) and ("out", 1) in recorded:
            break
        base += 1
    base += 1
    checked(base, inputs(batch, seed=base))
    assert all((base, *r) in recorded for r in rounds_of) and all((base - 1, *r) in recorded for r in rounds_of)
    before, stale_before = _emulator_stats(smesh), drv.stale_outputs
    # replays of the round before the one node 1 is in, sent as node 1 enters each round
    replay_previous["on"] = True
    checked(base + 1, inputs(batch, seed=base + 1))
    replay_previous["on"] = False
    assert replay_previous["sent"] == len(rounds_of) - 1
    # replays of node 1's frames of the two earlier inferences and of its output, during an inference
    x = inputs(batch, seed=base + 2)
    targets = drv.submit(base + 2, x)
    old = [recorded[(i, *r)] for i in (base - 1, base) for r in rounds_of]
    for payload in old:
        put(wire.key(M, "tx", 1), payload)
    put(wire.key(M, "out", 1), recorded[("out", 1)])  # node 1's output of an earlier inference
    result = drv.collect_result(base + 2, batch, targets, 30)
    assert judge(result, x, log.wait(base + 2, len(rounds_of), 10.0), {1: smesh.ref}, 0).outcome == "correct"
    # node 1's frame relabelled for every round of an inference the driver has not begun
    template = wire.decode(recorded[(base, 0, 0)], expect="tx")
    future_inference = [
        wire.TxFrame(base + 1000, layer, shift, 1, 1, template.values) for layer, shift in rounds_of if layer == 0
    ]
    for f in future_inference:
        put(wire.key(M, "tx", 1), wire.encode(f))
    # two rounds ahead and more of a round still open: node 5 is stopped, round (0, 0) waits for it
    node5 = smesh.mp.procs["node-5"].pid
    import os
    import signal

    inf = base + 3
    x = inputs(batch, seed=inf)
    os.kill(node5, signal.SIGSTOP)
    try:
        targets = drv.submit(inf, x)
        wait_until(lambda: _emulator_stats(smesh)["open_rounds"] >= 1, 5.0, "round (0, 0) to open", interval_s=0.005)
        ahead = [wire.TxFrame(inf, layer, shift, 1, 1, template.values) for layer, shift in rounds_of[2:]]
        for f in ahead:
            put(wire.key(M, "tx", 1), wire.encode(f))
        result = drv.collect_result(inf, batch, targets, 30)
    finally:
        os.kill(node5, signal.SIGCONT)
    v = judge(result, x, log.wait(inf, len(rounds_of), 10.0), {1: smesh.ref}, 0)
    assert v.outcome == "correct" and 5 in result.missing and 1 not in result.missing, (v.detail, result.missing)
    drv.wait_nodes(N, 30)
    checked(inf + 1, inputs(batch, seed=inf + 1))  # after it all, every node answers, equal to the model
    n_replayed = replay_previous["sent"] + len(old)
    n_future = len(future_inference) + len(ahead)
    try:
        wait_until(
            lambda: _emulator_stats(smesh)["future"] - before["future"] >= n_future, 10.0, "held frames to expire"
        )
    except TimeoutError:
        pass  # the assertions below say what came instead
    after = _emulator_stats(smesh)
    assert after["replayed"] - before["replayed"] == n_replayed, (before, after)
    assert after["future"] - before["future"] == n_future, (before, after)
    assert after["late"] - before["late"] == len(rounds_of)  # node 5's own frames after SIGCONT, none of the above
    # the replayed output, and node 5's own output of inference ``inf``: after SIGCONT it ran every
    # round late (counted above) and answered, after the driver had closed that inference; its
    # output of ``inf + 1``, which ``checked`` waited for, was published after it
    assert drv.stale_outputs - stale_before == 2
    del subs
