"""deploy/: every Zenoh config parses, and on loopback the mTLS + ACL router config keeps an
intruder from speaking on keys it does not own (issue 6, "Security").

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

import datetime
import ipaddress
import json
import queue
import socket
import threading
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
CONFIGS = sorted(DEPLOY.glob("*.json5"))


def test_deploy_has_the_configs_of_the_issue():
    names = {p.name for p in CONFIGS}
    assert {"local-peer.json5", "peer-mesh.json5", "router.json5", "client.json5", "tls-router.json5",
            "tls-client.json5", "acl-router.json5"} <= names
    assert (DEPLOY / "README.md").is_file()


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


# ---- certificates -----------------------------------------------------------------------
def _pki(root: Path, names: list[str], ca_name: str = "airgnn-mesh test CA") -> dict[str, tuple[str, str]]:
    """A CA and one (cert, key) PEM pair per CN in ``names`` (SAN localhost, 127.0.0.1)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    root.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)

    def write_key(key, path: Path) -> str:
        path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
        return str(path)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ca_name)])
    ca = (x509.CertificateBuilder().subject_name(ca_subject).issuer_name(ca_subject).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
          .not_valid_after(now + datetime.timedelta(days=1))
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    (root / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    out = {"ca": (str(root / "ca.pem"), write_key(ca_key, root / "ca-key.pem"))}
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
                .issuer_name(ca_subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=1))
                .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost"),
                                                            x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]), critical=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .sign(ca_key, hashes.SHA256()))
        (root / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        out[name] = (str(root / f"{name}.pem"), write_key(key, root / f"{name}-key.pem"))
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
    matched = threading.Event()
    listener = pub.declare_matching_listener(lambda status: matched.set() if status.matching else None)
    try:
        if not pub.matching_status.matching and not matched.wait(timeout_s):
            raise AssertionError(f"no subscriber matched {pub.key_expr} within {timeout_s} s")
    finally:
        listener.undeclare()


@pytest.fixture()
def acl_router(tmp_path):
    pki = _pki(tmp_path / "certs", ["emulator", "node-0", "node-1", "driver"])
    port = _free_port()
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
    foreign = _pki(tmp / "foreign", ["node-0"], ca_name="someone else's CA")
    with pytest.raises(zenoh.ZError):
        zenoh.open(_client_conf(pki["ca"][0], port, foreign["node-0"], timeout_ms=1000)).close()


def test_intruder_with_another_nodes_cert_cannot_inject(acl_router):
    router, client, pki, port, _ = acl_router
    M = "acl"
    got: queue.Queue = queue.Queue()
    node0 = client("node-0")
    subs = [node0.declare_subscriber(f"airgnn/{M}/rx/0", lambda s: got.put((str(s.key_expr), s.payload.to_bytes()))),
            node0.declare_subscriber(f"airgnn/{M}/tx/*", lambda s: got.put((str(s.key_expr), s.payload.to_bytes())))]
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
