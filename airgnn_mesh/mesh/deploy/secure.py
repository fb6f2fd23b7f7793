"""Certificates and Zenoh configs of a secure mesh: mutual TLS on every link, ACL at the router.

One CA signs one certificate per identity; the certificate's common name (CN) *is* the
identity the router's access control matches (``cert_common_names``):

=============  ==========================  ===============================================
identity       process                     may send (ingress at the router; anything else is dropped)
=============  ==========================  ===============================================
``emulator``   channel emulator = router   its own session is the router (not checked); as a
                                           client it could put ``rx/**``, ``rounds``
``weights``    weights service             put ``weights``; serve ``weights`` and
                                           ``stats/weights/*``; liveliness ``alive/weights/*``
``driver``     ``mesh infer``, topology    put ``in/**``, ``topology``; query anything
``node-<i>``   node agent *i*              put ``tx/<i>``, ``out/<i>``; liveliness
                                           ``alive/node/<i>``; serve ``stats/node/<i>``;
                                           query ``weights``
anyone         any CA-signed certificate   subscribe, watch and query liveliness
=============  ==========================  ===============================================

Keys are ``airgnn/<mesh>/...`` (``wire.key``, ``wire.alive_key``). Layout of a secure
directory (``airgnn-mesh mesh certs --out DIR``, or ``<run>/mesh/secure`` for
``mesh up --secure``)::

    DIR/certs/ca.pem  ca-key.pem  <id>.pem  <id>-key.pem     (keys PKCS#8 PEM, mode 0600)
    DIR/<id>.json5                                            (one Zenoh config per identity)

The configs name the certificate files by absolute path; ``mesh up --certs DIR`` writes them
again for the host it runs on (:func:`write_configs`), so ``DIR`` may live anywhere there.
Needs the ``cryptography`` package (imported only when certificates are made).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

CA_NAME = "airgnn-mesh CA"
ROLES = ("emulator", "weights", "driver")
DEFAULT_HOSTS = ("localhost", "127.0.0.1")  # subject alternative names of every certificate
CONNECT_TIMEOUT_MS = 10000  # a client gives up (error, no hang) when the router is not reachable
ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]


def identities(n_nodes: int) -> list[str]:
    """``emulator``, ``weights``, ``driver``, ``node-0`` .. ``node-<n-1>``."""
    return [*ROLES, *(f"node-{i}" for i in range(n_nodes))]


# ---- certificates -------------------------------------------------------------------------
def _write_private(path: Path, data: bytes) -> None:
    """Write a private key readable by its owner only (0600, also when the file existed)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
    finally:
        os.close(fd)


def make_pki(
    certs_dir: str | os.PathLike,
    names: Iterable[str],
    ca_name: str = CA_NAME,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    days: int = 365,
) -> dict[str, tuple[str, str]]:
    """A new CA and one (certificate, key) PEM pair per CN in ``names``, signed by it.

    Returns ``{"ca": (ca.pem, ca-key.pem), name: (name.pem, name-key.pem), ...}``. Keys are EC
    P-256, PKCS#8, mode 0600; every certificate has SAN ``hosts`` (DNS names or IPs: the
    router's must contain the name clients dial) and extended key usage serverAuth +
    clientAuth."""
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise ValueError("making certificates needs the 'cryptography' package (pip install cryptography)") from None

    root = Path(certs_dir)
    root.mkdir(parents=True, exist_ok=True)
    os.chmod(root, 0o700)
    now = datetime.datetime.now(datetime.timezone.utc)
    valid = dict(not_before=now - datetime.timedelta(minutes=5), not_after=now + datetime.timedelta(days=days))
    san = []
    for h in hosts:
        try:
            san.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            san.append(x509.DNSName(h))

    def write_key(key, path: Path) -> str:
        _write_private(
            path,
            key.private_bytes(
                serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
            ),
        )
        return str(path)

    def builder(subject, issuer, public_key):
        return (
            x509.CertificateBuilder()
            .subject_name(subject)
            .issuer_name(issuer)
            .public_key(public_key)
            .serial_number(x509.random_serial_number())
            .not_valid_before(valid["not_before"])
            .not_valid_after(valid["not_after"])
        )

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ca_name)])
    ca = (
        builder(ca_subject, ca_subject, ca_key.public_key())
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    (root / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    out = {"ca": (str(root / "ca.pem"), write_key(ca_key, root / "ca-key.pem"))}
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            builder(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]), ca_subject, key.public_key())
            .add_extension(x509.SubjectAlternativeName(san), critical=False)
            .add_extension(
                x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                critical=False,
            )
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .sign(ca_key, hashes.SHA256())
        )
        (root / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        out[name] = (str(root / f"{name}.pem"), write_key(key, root / f"{name}-key.pem"))
    return out


# ---- access control -----------------------------------------------------------------------
def acl(mesh: str, n_nodes: int) -> dict:
    """The router's ``access_control`` section: default deny, one allow policy per identity."""
    k = f"airgnn/{mesh}"

    def rule(ident, messages, keys, flows=("ingress",)):
        return {
            "id": ident,
            "permission": "allow",
            "flows": list(flows),
            "messages": list(messages),
            "key_exprs": [f"{k}/{x}" for x in keys],
        }

    serve = ["declare_queryable", "reply"]
    rules = [
        # what the router forwards to its clients (rx to nodes, out and stats replies to drivers ...)
        rule("egress", ALL_MESSAGES, ["**"], flows=("egress",)),
        # anybody authenticated may subscribe and watch liveliness
        rule("listen", ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"], ["**"]),
        rule("emulator", ["put"], ["rx/**", "rounds"]),
        rule("emulator-serve", [*serve, "liveliness_token"], ["topology", "stats/emulator/**", "alive/emulator/**"]),
        rule("weights", ["put", "query", *serve], ["weights"]),
        rule("weights-serve", [*serve, "liveliness_token"], ["stats/weights/**", "alive/weights/**"]),
        rule("driver", ["put"], ["in/**", "topology"]),
        rule("driver-ask", ["query"], ["**"]),
        rule("node-ask", ["query"], ["weights"]),
    ]
    subjects = [{"id": "anyone"}] + [{"id": r, "cert_common_names": [r]} for r in ROLES]
    policies = [
        {"rules": ["egress", "listen"], "subjects": ["anyone"]},
        {"rules": ["emulator", "emulator-serve"], "subjects": ["emulator"]},
        {"rules": ["weights", "weights-serve"], "subjects": ["weights"]},
        {"rules": ["driver", "driver-ask"], "subjects": ["driver"]},
    ]
    for i in range(n_nodes):
        name = f"node-{i}"
        rules += [
            rule(name, ["put"], [f"tx/{i}", f"out/{i}"]),
            rule(f"{name}-serve", [*serve, "liveliness_token"], [f"stats/node/{i}", f"alive/node/{i}"]),
        ]
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"rules": [name, f"{name}-serve", "node-ask"], "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


# ---- Zenoh configs ------------------------------------------------------------------------
def _transport(tls: dict, lease_ms: int | None) -> dict:
    link: dict = {"tls": tls}
    if lease_ms is not None:
        link["tx"] = {"lease": int(lease_ms)}
    return {"shared_memory": {"enabled": False}, "link": link}


def router_config(
    certs_dir: str | os.PathLike, mesh: str, n_nodes: int, listen: str, lease_ms: int | None = None
) -> dict:
    """The emulator's config: router, listens on ``listen`` (tls/HOST:PORT), mTLS, ACL."""
    c = Path(certs_dir).resolve()
    tls = {
        "root_ca_certificate": str(c / "ca.pem"),
        "listen_certificate": str(c / "emulator.pem"),
        "listen_private_key": str(c / "emulator-key.pem"),
        "enable_mtls": True,
    }
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": _transport(tls, lease_ms),
        "access_control": acl(mesh, n_nodes),
    }


def client_config(certs_dir: str | os.PathLike, name: str, connect: str, lease_ms: int | None = None) -> dict:
    """A client's config: connects to ``connect`` with certificate ``name``; verifies the router's name."""
    c = Path(certs_dir).resolve()
    tls = {
        "root_ca_certificate": str(c / "ca.pem"),
        "connect_certificate": str(c / f"{name}.pem"),
        "connect_private_key": str(c / f"{name}-key.pem"),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    return {
        "mode": "client",
        "connect": {"endpoints": [connect], "timeout_ms": CONNECT_TIMEOUT_MS},
        "scouting": {"multicast": {"enabled": False}},
        "transport": _transport(tls, lease_ms),
    }


def write_configs(
    certs_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    names: Iterable[str],
    mesh: str,
    n_nodes: int,
    listen: str,
    connect: str,
    lease_ms: int | None = None,
) -> dict[str, Path]:
    """``out_dir/<name>.json5`` for each identity in ``names`` whose certificate is in
    ``certs_dir`` (ValueError naming the missing file otherwise). ``n_nodes``: the ACL's node
    rules (``node-0`` .. ``node-<n-1>``)."""
    certs, out = Path(certs_dir), Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    for name in names:
        for f in ("ca.pem", f"{name}.pem", f"{name}-key.pem"):
            if not (certs / f).is_file():
                raise ValueError(f"no {f} in {certs} (make them with 'airgnn-mesh mesh certs')")
        conf = (
            router_config(certs, mesh, n_nodes, listen, lease_ms)
            if name == "emulator"
            else client_config(certs, name, connect, lease_ms)
        )
        p = out / f"{name}.json5"
        p.write_text(
            f"// {name} of mesh '{mesh}' (written by airgnn_mesh.mesh.deploy.secure)\n"
            + json.dumps(conf, indent=1)
            + "\n"
        )
        written[name] = p
    return written


def make_secure_dir(
    out_dir: str | os.PathLike,
    n_nodes: int,
    mesh: str,
    listen: str,
    connect: str,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    lease_ms: int | None = None,
) -> dict[str, Path]:
    """A fresh CA, every identity's certificate in ``out_dir/certs`` and every config in ``out_dir``."""
    if n_nodes < 1:
        raise ValueError(f"--nodes must be >= 1, got {n_nodes}")
    names = identities(n_nodes)
    make_pki(Path(out_dir) / "certs", names, hosts=hosts)
    return write_configs(Path(out_dir) / "certs", out_dir, names, mesh, n_nodes, listen, connect, lease_ms)


@dataclass(frozen=True)
class CertsDir:
    """What :func:`make_certs_dir` made: the configs written, the certificates' SANs, the
    endpoint the clients dial."""

    written: dict[str, Path]
    hosts: list[str]
    connect: str


def make_certs_dir(
    out_dir: str | os.PathLike,
    n_nodes: int,
    mesh: str,
    listen: str,
    connect: str | None = None,
    san: Sequence[str] = (),
    force: bool = False,
) -> CertsDir:
    """``mesh certs``: a CA, every identity's certificate and config in ``out_dir``, for a
    (multi-host) mesh whose router listens on ``listen`` and is dialled at ``connect``
    (default ``listen``, 0.0.0.0 read as 127.0.0.1). ``san``: names or IPs added to
    :data:`DEFAULT_HOSTS`. ValueError when ``out_dir`` holds a CA already, unless ``force``."""
    out = Path(out_dir)
    if (out / "certs" / "ca.pem").exists() and not force:
        raise ValueError(f"{out / 'certs'} already holds a CA (pass --force to replace every certificate)")
    hosts = list(dict.fromkeys([*DEFAULT_HOSTS, *san]))
    connect = connect or listen.replace("/0.0.0.0:", "/127.0.0.1:")
    return CertsDir(make_secure_dir(out, n_nodes, mesh, listen, connect, hosts=hosts), hosts, connect)
