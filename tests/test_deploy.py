"""deploy/: every Zenoh config parses, and on loopback the mTLS + ACL router config keeps an
intruder from speaking on keys it does not own.

The ACL test runs the router of ``deploy/acl-router.json5`` and clients of
``deploy/tls-client.json5`` as Zenoh sessions in this process (only the certificate paths and
the endpoints are overridden), with a throw-away CA and one certificate per role made with
``cryptography``. It shows: a client without a certificate, and one with a certificate of
another CA, cannot connect at all; a client holding node 1's certificate can put on its own
``tx/1`` but its puts on ``rx/0`` and on node 0's ``tx/0`` are not delivered, while the
router's (the emulator's) own put on ``rx/0`` is. Delivery, not the sender's view, is what is
checked (a denied put raises nothing). Ordering makes the negative check exact without
sleeping: the intruder's denied puts precede, on the same link, a marker put on a key it may
use; once the marker is delivered, anything sent before it would have been too.
"""

from __future__ import annotations

import json
import queue
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

from airgnn_mesh.mesh.deploy.procs import free_port  # noqa: E402
from airgnn_mesh.mesh.deploy.secure import make_pki  # noqa: E402
from airgnn_mesh.mesh.transport.waiting import wait_matching  # noqa: E402

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
CONFIGS = sorted(DEPLOY.glob("*.json5"))


def test_deploy_has_its_documented_configs():
    names = {p.name for p in CONFIGS}
    assert {
        "local-client.json5",
        "peer-mesh.json5",
        "router.json5",
        "client.json5",
        "tls-router.json5",
        "tls-client.json5",
        "acl-router.json5",
    } <= names
    assert (DEPLOY / "README.md").is_file()


def test_routers_get_a_deeper_tx_queue_unless_their_file_sets_one(tmp_path):
    import argparse

    from airgnn_mesh.mesh.transport import zenoh_config

    key = "transport/link/tx/queue/size/data"
    parser = argparse.ArgumentParser()
    zenoh_config.add_arguments(parser)
    depth = lambda argv, mode: int(zenoh_config.from_args(parser.parse_args(argv), mode).get_json(key))  # noqa: E731
    default = int(zenoh.Config().get_json(key))
    assert depth([], "router") == zenoh_config.ROUTER_TX_QUEUE_DATA != default
    assert depth([], "client") == default
    assert depth(["--zenoh-config", str(DEPLOY / "router.json5")], "router") == zenoh_config.ROUTER_TX_QUEUE_DATA
    own = tmp_path / "own.json5"
    own.write_text('{ mode: "router", transport: { link: { tx: { queue: { size: { data: 8 } } } } } }')
    assert depth(["--zenoh-config", str(own)], "router") == 8  # the file's own value wins


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_config_parses(path):
    conf = zenoh.Config.from_file(str(path))
    mode = json.loads(conf.get_json("mode"))
    assert mode in ("peer", "client", "router")
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False  # nothing found by accident
    if "tls" in path.name or "acl" in path.name:
        tls = json.loads(conf.get_json("transport/link/tls"))
        assert tls["enable_mtls"] is True and tls["root_ca_certificate"]
    if "acl" in path.name:
        acl = json.loads(conf.get_json("access_control"))
        assert acl["enabled"] is True and acl["default_permission"] == "deny"
        rule_ids = {r["id"] for r in acl["rules"]}
        subject_ids = {s["id"] for s in acl["subjects"]}
        for pol in acl["policies"]:
            assert set(pol["rules"]) <= rule_ids and set(pol["subjects"]) <= subject_ids


# ---- certificates: airgnn_mesh.mesh.deploy.secure.make_pki (a CA, one cert per CN, SAN localhost + 127.0.0.1)


def _router_conf(pki: dict, port: int):
    conf = zenoh.Config.from_file(str(DEPLOY / "acl-router.json5"))
    conf.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(pki["ca"][0]))
    conf.insert_json5("transport/link/tls/listen_certificate", json.dumps(pki["emulator"][0]))
    conf.insert_json5("transport/link/tls/listen_private_key", json.dumps(pki["emulator"][1]))
    return conf


def _client_conf(ca: str, port: int, cert: tuple[str, str] | None, timeout_ms: int = 3000):
    conf = zenoh.Config.from_file(str(DEPLOY / "tls-client.json5"))
    conf.insert_json5("connect/endpoints", json.dumps([f"tls/localhost:{port}"]))
    conf.insert_json5("connect/timeout_ms", str(timeout_ms))  # a refused client fails after this
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(ca))
    if cert is None:  # no client certificate at all
        conf.insert_json5("transport/link/tls/connect_certificate", "null")
        conf.insert_json5("transport/link/tls/connect_private_key", "null")
    else:
        conf.insert_json5("transport/link/tls/connect_certificate", json.dumps(cert[0]))
        conf.insert_json5("transport/link/tls/connect_private_key", json.dumps(cert[1]))
    return conf


def _wait_matching(pub, timeout_s: float = 10.0) -> None:
    """Until a subscriber matches ``pub`` (Zenoh drops puts nobody subscribed to yet)."""
    if not wait_matching(pub, timeout_s):
        raise AssertionError(f"no subscriber matched {pub.key_expr} within {timeout_s} s")


@pytest.fixture()
def acl_router(tmp_path):
    pki = make_pki(tmp_path / "certs", ["emulator", "node-0", "node-1", "driver"])
    port = free_port()
    sessions = []

    def client(cert_name: str | None, timeout_ms: int = 3000):
        s = zenoh.open(_client_conf(pki["ca"][0], port, None if cert_name is None else pki[cert_name], timeout_ms))
        sessions.append(s)
        return s

    router = zenoh.open(_router_conf(pki, port))
    sessions.append(router)
    try:
        yield router, client, pki, port, tmp_path
    finally:
        for s in reversed(sessions):
            s.close()


def test_no_certificate_or_foreign_ca_cannot_connect(acl_router):
    router, client, pki, port, tmp = acl_router
    client("node-0")  # the legitimate one connects
    with pytest.raises(zenoh.ZError):
        client(None, timeout_ms=1000)
    foreign = make_pki(tmp / "foreign", ["node-0"], ca_name="someone else's CA")
    with pytest.raises(zenoh.ZError):
        zenoh.open(_client_conf(pki["ca"][0], port, foreign["node-0"], timeout_ms=1000)).close()


def test_intruder_with_another_nodes_cert_cannot_inject(acl_router):
    router, client, pki, port, _ = acl_router
    M = "acl"
    got: queue.Queue = queue.Queue()
    node0 = client("node-0")
    subs = [
        node0.declare_subscriber(f"airgnn/{M}/rx/0", lambda s: got.put((str(s.key_expr), s.payload.to_bytes()))),
        node0.declare_subscriber(f"airgnn/{M}/tx/*", lambda s: got.put((str(s.key_expr), s.payload.to_bytes()))),
    ]
    intruder = client("node-1")
    evil_rx = intruder.declare_publisher(f"airgnn/{M}/rx/0")
    evil_tx = intruder.declare_publisher(f"airgnn/{M}/tx/0")
    marker = intruder.declare_publisher(f"airgnn/{M}/tx/1")
    for pub in (evil_rx, evil_tx, marker):
        _wait_matching(pub)
    evil_rx.put(b"evil rx from node-1")
    evil_tx.put(b"evil tx/0 from node-1")
    marker.put(b"node-1 on its own tx/1")  # allowed: arrives, after anything sent before it
    seen = []
    while not seen or seen[-1][1] != b"node-1 on its own tx/1":
        try:
            seen.append(got.get(timeout=10))
        except queue.Empty:
            raise AssertionError(f"the intruder's own tx/1 was not delivered; saw {seen}") from None
    assert seen == [(f"airgnn/{M}/tx/1", b"node-1 on its own tx/1")], seen
    # the emulator (the router's own session) may put on rx/0
    good = router.declare_publisher(f"airgnn/{M}/rx/0")
    _wait_matching(good)
    good.put(b"rx from the emulator")
    assert got.get(timeout=10) == (f"airgnn/{M}/rx/0", b"rx from the emulator")
    assert got.empty()
    del subs


def test_secure_dir_of_mesh_up_parses_and_its_acl_is_an_allow_list(tmp_path):
    from airgnn_mesh.mesh.deploy import secure

    ep = "tls/127.0.0.1:7448"
    paths = secure.make_secure_dir(tmp_path / "s", 5, "m", ep, ep)
    assert set(paths) == set(secure.identities(5))
    for name, path in paths.items():
        conf = zenoh.Config.from_file(str(path))
        tls = json.loads(conf.get_json("transport/link/tls"))
        assert tls["enable_mtls"] is True and Path(tls["root_ca_certificate"]).is_file()
        mode = json.loads(conf.get_json("mode"))
        assert mode == ("router" if name == "emulator" else "client")
        if mode == "client":
            assert Path(tls["connect_certificate"]).name == f"{name}.pem" and tls["verify_name_on_connect"] is True
            assert (Path(tls["connect_private_key"]).stat().st_mode & 0o777) == 0o600
    acl = json.loads(zenoh.Config.from_file(str(paths["emulator"])).get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert all(r["permission"] == "allow" for r in rules.values())
    for pol in acl["policies"]:
        assert set(pol["rules"]) <= set(rules) and set(pol["subjects"]) <= {s["id"] for s in acl["subjects"]}
    assert rules["node-3"]["key_exprs"] == ["airgnn/m/tx/3", "airgnn/m/out/3"]
    assert rules["node-3"]["messages"] == ["put"] and rules["node-3"]["flows"] == ["ingress"]
    puts = {r["id"] for r in rules.values() if "put" in r["messages"] and r["flows"] == ["ingress"]}
    assert puts == {"emulator", "weights", "driver", *(f"node-{i}" for i in range(5))}
