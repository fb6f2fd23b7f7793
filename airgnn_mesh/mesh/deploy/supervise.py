"""``airgnn-mesh mesh up``: plan this host's part of a mesh, launch it, record it, watch it.

* :func:`plan_host` turns the command's choices into a :class:`MeshSpec`, checked against the
  run's checkpoint (node counts and ids), with this host's Zenoh configs written first on a
  secure mesh (``--secure``: a fresh CA in ``<run>/mesh/secure``; ``--certs DIR``: the
  certificates of ``mesh certs``, configs in ``<run>/mesh/zenoh``).
* :func:`supervise` launches the spec (:func:`airgnn_mesh.mesh.deploy.launch.launch`), writes
  the run's ``mesh/state.json`` (endpoint, mesh name, seed, pids, roles, the secure configs),
  and removes it when the mesh stops.
* :meth:`HostMesh.watch` is the supervision loop: it reports node agents that exit (and
  restarts them on request) until a stop event is set or the emulator or the weights service
  of this host exits.
"""

from __future__ import annotations

import contextlib
import shutil
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from ...checkpoint import load_checkpoint
from ..transport.entry import format_node_ids
from ..transport.run_state import state_path, write_state
from ..transport.runinfo import channel_seed
from . import secure
from .launch import LaunchedMesh, launch
from .procs import ROLES, MeshProcesses, MeshSpec, endpoint_port, free_port

WATCH_S = 0.5  # how often the supervision loop looks at its children


def plan_host(
    run_dir: str | Path,
    n_nodes: int | None = None,
    *,
    mesh: str = "demo",
    port: int = 0,
    seed: int | None = None,
    deadline_ms: float = 1000.0,
    rx_timeout_s: float = 5.0,
    lease_ms: int | None = None,
    roles: tuple = ROLES,
    node_ids: tuple | None = None,
    listen: str | None = None,
    connect: str | None = None,
    secure_ca: bool = False,
    certs: str | None = None,
    nodes_per_process: int = 1,
    emulators: int = 1,
    shards: tuple | None = None,
    peers: tuple = (),
) -> MeshSpec:
    """This host's part of the mesh of ``run_dir``: ``n_nodes`` node agents in the mesh (default
    every node of the checkpoint's graph), of which this host runs ``node_ids`` (default all)
    if ``roles`` has nodes. ``secure_ca``: make a fresh CA for this run; ``certs``: use the
    certificates of ``mesh certs`` (at most one of them; see the module doc). ValueError
    naming the flag when a count or an id does not fit the checkpoint's graph."""
    ckpt = load_checkpoint(run_dir)
    n_mesh = ckpt.graph.n_nodes if n_nodes is None else n_nodes
    if n_mesh > ckpt.graph.n_nodes:
        raise ValueError(f"--nodes must be in 1..{ckpt.graph.n_nodes} (the checkpoint's graph), got {n_mesh}")
    ids = list(node_ids) if node_ids else list(range(n_mesh))
    if ids[-1] >= n_mesh:
        raise ValueError(f"--node-ids must be in 0..{n_mesh - 1}, got {format_node_ids(ids)}")
    if nodes_per_process > 1 and (secure_ca or certs):
        raise ValueError(
            "--nodes-per-process > 1 does not combine with --secure/--certs: the access list gives every "
            "node its own certificate and session"
        )
    if emulators > 1 and (secure_ca or certs):
        raise ValueError("--emulators > 1 does not combine with --secure/--certs (the access list is one router's)")
    if emulators > 1:
        from ..core.partition import partition

        partition(ckpt.graph, emulators)  # ValueError naming --emulators when it does not fit the graph
    if shards is not None and any(not 0 <= s < emulators for s in shards):
        raise ValueError(f"--shard must be in 0..{emulators - 1}, got {format_node_ids(shards)}")
    port = endpoint_port(listen) if listen else (port or (free_port() if "emulator" in roles else 0))
    secure_dir = None
    if secure_ca or certs:
        local = (
            (["emulator"] if "emulator" in roles else [])
            + (["weights"] if "weights" in roles else [])
            + ([f"node-{i}" for i in ids] if "nodes" in roles else [])
        )
        listen_ep = listen or f"tls/127.0.0.1:{port}"
        connect_ep = connect or listen_ep.replace("/0.0.0.0:", "/127.0.0.1:")
        secure_dir = _write_secure_configs(Path(run_dir), certs, local, mesh, n_mesh, listen_ep, connect_ep, lease_ms)
    return MeshSpec(
        Path(run_dir),
        n_mesh,
        mesh=mesh,
        port=port,
        seed=seed,
        deadline_ms=deadline_ms,
        rx_timeout_s=rx_timeout_s,
        lease_ms=lease_ms,
        secure_dir=secure_dir,
        roles=tuple(roles),
        node_ids=tuple(ids),
        listen=listen,
        connect=connect,
        nodes_per_process=nodes_per_process,
        emulators=emulators,
        shards=None if shards is None else tuple(shards),
        peers=tuple(peers),
    )


def _write_secure_configs(
    run_dir: Path,
    certs: str | None,
    local: list[str],
    mesh: str,
    n_mesh: int,
    listen_ep: str,
    connect_ep: str,
    lease_ms: int | None,
) -> Path:
    """This host's Zenoh configs: with ``certs`` None a fresh CA and every identity in
    ``<run>/mesh/secure``, else the configs of the identities in ``local`` (and the driver, if
    its certificate is there) from the certificates in ``certs``, in ``<run>/mesh/zenoh``."""
    if certs is None:
        out = run_dir / "mesh" / "secure"
        shutil.rmtree(out, ignore_errors=True)  # a fresh CA per run
        secure.make_secure_dir(out, n_mesh, mesh, listen_ep, connect_ep, lease_ms=lease_ms)
        return out
    cert_dir = Path(certs) / "certs" if (Path(certs) / "certs").is_dir() else Path(certs)
    driver = ["driver"] if (cert_dir / "driver.pem").is_file() else []
    out = run_dir / "mesh" / "zenoh"
    secure.write_configs(cert_dir, out, local + driver, mesh, n_mesh, listen_ep, connect_ep, lease_ms=lease_ms)
    return out


@dataclass
class HostMesh:
    """This host's running part of a mesh (what :func:`supervise` yields)."""

    launched: LaunchedMesh

    @property
    def procs(self) -> MeshProcesses:
        return self.launched.procs

    @property
    def spec(self) -> MeshSpec:
        return self.launched.spec

    @property
    def ready_s(self) -> float:
        return self.launched.ready_s

    @property
    def node_ids_text(self) -> str:
        """The node agents this host runs, e.g. ``0-5`` or ``0,2,4``."""
        return format_node_ids(i for ids in self.procs.node_processes().values() for i in ids)

    def watch(self, stop: threading.Event, restart_crashed: bool = False) -> Iterator[tuple[str, list[str]]]:
        """Watch the children until ``stop`` is set; yields what happened, as it happens:
        ``("exited", names)`` for node agents that exited (each reported once),
        ``("restarted", [name])`` for one respawned (with ``restart_crashed``), and last
        ``("fatal", names)`` when this host's emulator (a shard of it) or weights service
        exited (the loop ends then: the mesh cannot go on without them)."""
        reported: set = set()
        while not stop.wait(WATCH_S):
            dead = set(self.procs.dead())
            fatal = {n for n in dead if n == "weights" or n.startswith("emulator")}
            if fatal:
                yield "fatal", sorted(fatal)
                return
            if restart_crashed and dead:
                for name in self.procs.restart_crashed():
                    yield "restarted", [name]
            elif dead - reported:
                yield "exited", sorted(dead - reported)
                reported |= dead


def run_state(host: HostMesh) -> dict:
    """What ``mesh/state.json`` records of a running host part (clients find the mesh by it)."""
    spec, procs = host.spec, host.procs
    driver_conf = spec.zenoh_config("driver")
    weights_conf = spec.zenoh_config("weights")
    return {
        "endpoint": spec.endpoint,
        "mesh": spec.mesh,
        "nodes": spec.n_nodes,
        "seed": channel_seed(host.launched.ckpt) if spec.seed is None else spec.seed,
        "pids": procs.pids(),
        "roles": list(spec.roles),
        "node_ids": sorted(i for ids in procs.node_processes().values() for i in ids),
        "secure": spec.secure_dir is not None,
        "emulators": spec.emulators,
        "shards": spec.local_shards() if "emulator" in spec.roles else [],
        "nodes_per_process": spec.nodes_per_process,
        "zenoh_config": str(driver_conf) if driver_conf and driver_conf.is_file() else None,
        # `weights publish` speaks as the weights service (the ACL lets only it put)
        "weights_zenoh_config": str(weights_conf) if weights_conf and weights_conf.is_file() else None,
    }


@contextlib.contextmanager
def supervise(spec: MeshSpec, ready_timeout_s: float = 60.0) -> Iterator[HostMesh]:
    """Launch ``spec`` (no driver kept: clients bring their own), write the run's state file,
    yield the :class:`HostMesh`; on exit stop every process and remove the state file."""
    with launch(spec, ready_timeout_s=ready_timeout_s, keep_driver=False) as lm:
        host = HostMesh(lm)
        write_state(spec.run_dir, run_state(host))
        try:
            yield host
        finally:
            state_path(spec.run_dir).unlink(missing_ok=True)
