"""Spawning and supervising the mesh's processes (subprocess: exec, never a bare fork).

Order: the channel emulator (the Zenoh router, listening on ``tcp/127.0.0.1:<port>``), then
the weights service, then the node agents (one process per node, or node hosts of
``MeshSpec.nodes_per_process``), all connecting to the router (a multi-host deployment runs a
part of this list per host: ``MeshSpec.roles``; with ``MeshSpec.secure_dir`` every process gets
its own Zenoh config: mutual TLS, ACL). With ``MeshSpec.emulators`` E > 1 the emulator is E
shards ``emulator-<s>``, each the router of the nodes it owns, linked router to router; the
node processes dial their shard's router, the weights service and the driver shard 0's. All
children share one new process group, so :meth:`MeshProcesses.stop` (SIGTERM, then SIGKILL
after a grace period) leaves no orphan, also when the supervisor's caller fails; logs go to
``<log_dir>/<name>.log``.
"""

from __future__ import annotations

import compileall
import importlib.util
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ..transport.entry import format_node_ids

ROLES = ("emulator", "weights", "nodes")  # the parts of a mesh one host may run (MeshSpec.roles)


def ensure_bytecode() -> bool:
    """Byte-compile the packages the children import, once, before spawning them.

    Where ``PYTHONDONTWRITEBYTECODE`` is set (or after a source edit), every child would
    otherwise compile the same modules from source: at 100 nodes on 2 cores that is seconds
    of start-up. Up-to-date caches cost one stat per file. Returns False where the package
    directories are not writable (nothing is lost: the children then compile in memory).
    """

    ok = True
    for pkg in ("airgnn_mesh", "node_agent", "channel_emulator"):
        spec = importlib.util.find_spec(pkg)
        if spec is None or not spec.submodule_search_locations:
            continue
        for d in spec.submodule_search_locations:
            try:
                ok = bool(compileall.compile_dir(d, quiet=2)) and ok
            except OSError:
                ok = False
    return ok


def free_port() -> int:
    """A TCP port on 127.0.0.1 free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def endpoint_port(endpoint: str) -> int:
    """The port of ``proto/host:port`` (ValueError with the endpoint otherwise)."""
    try:
        port = int(endpoint.rsplit(":", 1)[1])
    except (IndexError, ValueError):
        raise ValueError(f"endpoint must look like tcp/HOST:PORT or tls/HOST:PORT, got {endpoint!r}") from None
    if not 0 < port < 65536:
        raise ValueError(f"endpoint needs a port in 1..65535, got {endpoint!r}")
    return port


@dataclass
class MeshSpec:
    """How to run one local mesh."""

    run_dir: Path
    n_nodes: int
    mesh: str = "demo"
    port: int = 0  # 0: pick a free port
    seed: int | None = None  # channel seed (None: the run's seed)
    deadline_ms: float = 1000.0  # emulator round deadline
    draw_ahead_min: int | None = (
        None  # emulator: rounds of at least this many values are drawn ahead (None: its default)
    )
    rx_timeout_s: float = 5.0  # node: wait for one round's rx
    log_dir: Path | None = None
    shared_memory: bool = False  # Zenoh shared memory: off (measured faster here, 16 MiB less RSS per process)
    lease_ms: int | None = None  # Zenoh link lease of every process (None: Zenoh's 10 s); hang detection
    weights_state_dir: Path | None = None  # where the weights service keeps published versions
    inject: dict = field(default_factory=dict)  # node id -> fault spec of its tx (airgnn_mesh.chaos.inject)
    # security (mesh/secure.py): a folder of Zenoh configs, <identity>.json5 per process (certificate
    # paths, mutual TLS, the router's ACL); every link is then tls/ instead of tcp/
    secure_dir: Path | None = None
    # multi-host: the part of the mesh this host runs, and where the router is
    roles: tuple = ROLES  # any of emulator, weights, nodes
    node_ids: tuple | None = None  # node agents to run (None: 0 .. n_nodes-1)
    listen: str | None = None  # the router's listen endpoint (None: <tcp|tls>/127.0.0.1:<port>)
    connect: str | None = None  # the endpoint clients dial (None: the listen endpoint, 0.0.0.0 -> 127.0.0.1)
    # node hosts: up to this many node agents per process, one Zenoh session (1: one process per node)
    nodes_per_process: int = 1
    # sharded channel emulation (core/sharding.py): E emulator shards, each the router of the nodes it
    # owns; a multi-host part runs the shards `shards` (and their nodes), its routers linked to `peers`
    emulators: int = 1
    shards: tuple | None = None  # the shards this host runs (None: all)
    peers: tuple = ()  # router endpoints of the shards on other hosts

    def local_shards(self) -> list[int]:
        """The emulator shards this host runs (and whose nodes it runs, with the nodes role)."""
        return list(range(self.emulators)) if self.shards is None else [int(s) for s in self.shards]

    def emulator_name(self, shard: int) -> str:
        """``emulator`` with one emulator, ``emulator-<s>`` for shard s of several."""
        return "emulator" if self.emulators == 1 else f"emulator-{shard}"

    @property
    def scheme(self) -> str:
        return "tcp" if self.secure_dir is None else "tls"

    @property
    def listen_endpoint(self) -> str:
        return self.listen or f"{self.scheme}/127.0.0.1:{self.port}"

    @property
    def endpoint(self) -> str:
        """What clients (nodes, weights service, drivers) connect to."""
        if self.connect:
            return self.connect
        proto, _, addr = self.listen_endpoint.partition("/")
        host, _, port = addr.rpartition(":")
        return f"{proto}/{'127.0.0.1' if host in ('0.0.0.0', '[::]') else host}:{port}"

    @property
    def listen_host(self) -> str:
        """The address this host reaches its own router at: the listen address (0.0.0.0 / [::]: loopback)."""
        host = self.listen_endpoint.partition("/")[2].rpartition(":")[0].strip("[]")
        return {"0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host)

    def nodes(self) -> list[int]:
        """The node agents this spec runs."""
        if "nodes" not in self.roles:
            return []
        return list(range(self.n_nodes)) if self.node_ids is None else [int(i) for i in self.node_ids]

    def node_processes(self, owned: list | None = None) -> dict[str, tuple[int, ...]]:
        """The node-agent processes this spec runs, in start order: name -> its node ids.

        One process per node (``node-<i>``) with ``nodes_per_process`` 1; else consecutive blocks
        of :meth:`nodes` of up to that many (``nodes-<first>-<last>``; a block of one is
        ``node-<i>``). With emulator shards, ``owned`` (the nodes of each shard, as
        :func:`airgnn_mesh.mesh.core.partition.partition` gives them) splits them first: a
        process only runs nodes of one shard (they dial its router), and only of the shards this
        host runs. A node with injected faults (``inject``) always runs alone: a fault that
        delays its puts must not hold up the other nodes of a host."""
        k = int(self.nodes_per_process)
        if k < 1:
            raise ValueError(f"--nodes-per-process must be >= 1, got {k}")
        mine = set(self.nodes())
        if owned is None:
            per_shard = [sorted(mine)]
        else:
            per_shard = [sorted(mine & {int(i) for i in owned[s]}) for s in self.local_shards()]
        blocks: list[tuple[int, ...]] = []
        for nodes in per_shard:
            plain = [i for i in nodes if i not in self.inject]
            blocks += [tuple(plain[a : a + k]) for a in range(0, len(plain), k)]
        blocks += [(i,) for i in self.nodes() if i in self.inject and any(i in n for n in per_shard)]
        return {node_process_name(b): b for b in blocks}

    def zenoh_config(self, identity: str) -> Path | None:
        """The secure config file of ``identity`` (emulator, weights, driver, node-<i>), or None."""
        return None if self.secure_dir is None else Path(self.secure_dir) / f"{identity}.json5"


def node_process_name(ids: tuple[int, ...]) -> str:
    """``node-<i>`` for one node, ``nodes-<first>-<last>`` for a node host."""
    return f"node-{ids[0]}" if len(ids) == 1 else f"nodes-{ids[0]}-{ids[-1]}"


@dataclass
class MeshProcesses:
    """The running children of a mesh; use as a context manager (stop on exit)."""

    spec: MeshSpec
    procs: dict = field(default_factory=dict)  # name -> Popen
    pgid: int | None = None
    restarts: int = 0
    _groups: dict | None = field(default=None, repr=False)  # node-agent process name -> node ids
    _owned: list | None = field(default=None, repr=False)  # the nodes of each emulator shard
    shard_ports: dict = field(default_factory=dict)  # local shard -> the port its router listens on

    def _spawn(self, name: str, args: list[str]) -> subprocess.Popen:
        log_dir = self.spec.log_dir or (Path(self.spec.run_dir) / "mesh" / "logs")
        log_dir.mkdir(parents=True, exist_ok=True)
        log = open(log_dir / f"{name}.log", "ab")
        kw = {"process_group": 0 if self.pgid is None else self.pgid}
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        args = [*args, "--parent-pid", str(os.getpid())]  # children exit if the supervisor dies
        p = subprocess.Popen(
            [sys.executable, "-m", *args],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=log,
            env=env,
            close_fds=True,
            **kw,
        )
        log.close()
        if self.pgid is None:
            self.pgid = os.getpgid(p.pid)
        self.procs[name] = p
        return p

    def _common_args(self, identity: str | None = None) -> list[str]:
        s = self.spec
        conf = s.zenoh_config(identity) if identity else None
        return (
            ([] if s.shared_memory else ["--no-shm"])
            + ([] if s.lease_ms is None else ["--lease-ms", str(int(s.lease_ms))])
            + ([] if conf is None else ["--zenoh-config", str(conf)])
        )

    def owned(self) -> list | None:
        """The nodes each emulator shard owns (None with one emulator): the partition of the
        run's graph (:func:`airgnn_mesh.mesh.core.partition.partition`), as every shard computes it."""
        if self.spec.emulators == 1:
            return None
        if self._owned is None:
            from ...checkpoint import load_checkpoint
            from ..core.partition import partition

            self._owned = partition(load_checkpoint(self.spec.run_dir).graph, self.spec.emulators)
        return self._owned

    def shard_of_node(self, node: int) -> int:
        owned = self.owned()
        return 0 if owned is None else next(s for s, nodes in enumerate(owned) if node in set(nodes.tolist()))

    def router_of(self, shard: int) -> str:
        """The endpoint clients of shard ``shard`` dial: its router on this host, else ``--connect``."""
        s = self.spec
        if shard in self.shard_ports and s.emulators > 1:
            return f"{s.scheme}/{s.listen_host}:{self.shard_ports[shard]}"
        return s.endpoint

    def node_args(self, ids: int | tuple[int, ...]) -> list[str]:
        """The command line of the node agent of node ``ids`` (an int), or of the node host of
        the node ids ``ids`` (a tuple): it dials the router of its nodes' emulator shard."""
        s = self.spec
        ids = (ids,) if isinstance(ids, int) else tuple(ids)
        single = len(ids) == 1
        which = ["--node", str(ids[0])] if single else ["--node-ids", format_node_ids(ids)]
        injected = single and ids[0] in s.inject
        return (
            ["airgnn_mesh.chaos.faulty_node" if injected else "node_agent", "--mesh", s.mesh, *which]
            + ["--connect", self.router_of(self.shard_of_node(ids[0])), "--rx-timeout", str(s.rx_timeout_s)]
            + self._common_args(f"node-{ids[0]}" if single else None)
            + (["--inject", s.inject[ids[0]]] if injected else [])
        )

    def node_processes(self) -> dict[str, tuple[int, ...]]:
        """name -> node ids of every node-agent process of the spec (:meth:`MeshSpec.node_processes`)."""
        if self._groups is None:
            self._groups = self.spec.node_processes(self.owned())
        return self._groups

    def process_of(self, node: int) -> str:
        """The name of the process that runs node ``node`` (KeyError if none here does)."""
        for name, ids in self.node_processes().items():
            if node in ids:
                return name
        raise KeyError(f"no process of this mesh runs node {node}")

    def nodes_of(self, name: str) -> tuple[int, ...]:
        """The node ids process ``name`` runs (empty for the emulator and the weights service)."""
        return self.node_processes().get(name, ())

    def emulator_args(self, shard: int = 0) -> list[str]:
        """The command line of the emulator (of shard ``shard``: it listens on its own port and
        links to the routers of the shards before it on this host and to ``spec.peers``)."""
        s = self.spec
        listen = s.listen_endpoint
        if s.emulators > 1:
            listen = self._shard_listen(shard)
        emu = [
            "channel_emulator",
            "--mesh",
            s.mesh,
            "--run",
            str(s.run_dir),
            "--listen",
            listen,
            "--deadline-ms",
            str(s.deadline_ms),
        ]
        if s.emulators > 1:
            emu += ["--shard", str(shard), "--shards", str(s.emulators)]
            links = [self.router_of(t) for t in s.local_shards() if t < shard] + list(s.peers)
            for ep in links:
                emu += ["--connect", ep]
        if s.seed is not None:
            emu += ["--seed", str(s.seed)]
        if s.draw_ahead_min is not None:
            emu += ["--draw-ahead-min", str(int(s.draw_ahead_min))]
        return emu + self._common_args("emulator")

    def _shard_listen(self, shard: int) -> str:
        s = self.spec
        proto, _, addr = s.listen_endpoint.partition("/")
        return f"{proto}/{addr.rpartition(':')[0]}:{self.shard_ports[shard]}"

    def weights_args(self) -> list[str]:
        s = self.spec
        state = s.weights_state_dir or (Path(s.run_dir) / "mesh" / "weights")
        return [
            "airgnn_mesh.mesh.transport.serve_weights",
            "--mesh",
            s.mesh,
            "--run",
            str(s.run_dir),
            "--connect",
            s.endpoint,
            "--state-dir",
            str(state),
        ] + self._common_args("weights")

    def args_of(self, name: str) -> list[str]:
        """The command line (after ``python -m``) of process ``name``: emulator (or emulator-<s>),
        weights, node-<i>, nodes-<a>-<b>."""
        if name == "emulator":
            return self.emulator_args()
        if name.startswith("emulator-") and name[9:].isdigit():
            return self.emulator_args(int(name[9:]))
        if name == "weights":
            return self.weights_args()
        if name in self.node_processes():
            return self.node_args(self.node_processes()[name])
        if name.startswith("node-") and name[5:].isdigit():  # a faulty node spawned alone after start
            return self.node_args(int(name[5:]))
        raise ValueError(f"no mesh process is called {name!r}")

    def start(self, timeout_s: float = 30.0, node_gate: Callable[[int], None] | None = None) -> MeshProcesses:
        """Spawn everything; on any failure stop what was already spawned, then re-raise.

        ``node_gate(k, spawned)``, if given, is called before the k-th node-agent process
        (0-based) is spawned, after the emulator and the weights service, with the number of
        node agents in the processes spawned before it: it may block to pace the start-up."""
        try:
            return self._start(timeout_s, node_gate)
        except BaseException:
            self.stop()
            raise

    def _start(self, timeout_s: float, node_gate: Callable[[int], None] | None = None) -> MeshProcesses:
        s = self.spec
        unknown = set(s.roles) - set(ROLES)
        if unknown:
            raise ValueError(f"roles must be among {', '.join(ROLES)}, got {sorted(unknown)}")
        if s.listen:
            s.port = endpoint_port(s.listen)
        elif not s.port and "emulator" in s.roles:
            s.port = free_port()
        if "emulator" not in s.roles and not (s.connect or s.listen or s.port):
            raise ValueError("a host without the emulator needs the router's endpoint (--connect)")
        if s.secure_dir is not None and s.emulators > 1:
            raise ValueError("--emulators > 1 does not combine with --secure/--certs (one router holds the ACL)")
        self._groups = None  # the node blocks of the spec as it is now
        groups = self.node_processes()
        if s.secure_dir is not None and any(len(ids) > 1 for ids in groups.values()):
            raise ValueError(
                "--nodes-per-process > 1 does not combine with --secure/--certs: the access list "
                "gives every node its own certificate and session"
            )
        shards = s.local_shards() if "emulator" in s.roles else []
        for k, shard in enumerate(shards):
            self.shard_ports[shard] = s.port if k == 0 else free_port()
        names = (
            [s.emulator_name(shard) for shard in shards] + (["weights"] if "weights" in s.roles else []) + list(groups)
        )
        ensure_bytecode()
        for name in names:
            conf = s.zenoh_config(name)
            if conf is not None and not conf.is_file():
                raise ValueError(
                    f"no Zenoh config {conf} for {name} (secure mesh: see airgnn_mesh/mesh/deploy/secure.py)"
                )
        for shard in shards:  # shard s links to the routers of 0..s-1: they listen by then
            name = s.emulator_name(shard)
            self._spawn(name, self.emulator_args(shard))
            wait_listening(self.shard_ports[shard], timeout_s, self.procs[name], s.listen_host)
        if "weights" in s.roles:
            self._spawn("weights", self.weights_args())
        spawned = 0  # node agents in the processes spawned so far
        for k, (name, ids) in enumerate(groups.items()):
            if node_gate is not None:
                node_gate(k, spawned)
            self._spawn(name, self.node_args(ids))
            spawned += len(ids)
        return self

    def restart(self, name: str, timeout_s: float = 30.0) -> subprocess.Popen:
        """Start process ``name`` again (after it died or was killed); the old one must be gone.
        The emulator comes back on the same port (the others reconnect to it)."""
        old = self.procs.get(name)
        if old is not None and old.poll() is None:
            raise RuntimeError(f"{name} (pid {old.pid}) is still running")
        p = self._spawn(name, self.args_of(name))
        self.restarts += 1
        if name == "emulator":
            wait_listening(self.spec.port, timeout_s, p, self.spec.listen_host)
        elif name.startswith("emulator-"):
            wait_listening(self.shard_ports[int(name[9:])], timeout_s, p, self.spec.listen_host)
        return p

    def respawn_nodes(self, old: list[str], groups: list[tuple[int, ...]]) -> list[str]:
        """Replace the node-agent processes ``old`` (gone already: RuntimeError otherwise) by one
        process per node block of ``groups`` (together the same nodes), spawned now; returns
        their names. A host split so that one of its nodes can run alone, and joined again."""
        nodes = sorted(i for name in old for i in self.nodes_of(name))
        if sorted(i for g in groups for i in g) != nodes:
            raise ValueError(f"the blocks {groups} are not the nodes {nodes} of {old}")
        for name in old:
            p = self.procs.get(name)
            if p is not None and p.poll() is None:
                raise RuntimeError(f"{name} (pid {p.pid}) is still running")
            self.procs.pop(name, None)
            self.node_processes().pop(name)
        names = []
        for ids in groups:
            name = node_process_name(tuple(ids))
            self.node_processes()[name] = tuple(ids)
            self._spawn(name, self.node_args(tuple(ids)))
            self.restarts += 1
            names.append(name)
        return names

    def pids(self) -> dict[str, int]:
        return {n: p.pid for n, p in self.procs.items()}

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def restart_crashed(self) -> list[str]:
        """Respawn every node agent that exited; returns their names."""
        out = []
        for name in self.dead():
            if name.startswith(("node-", "nodes-")):
                self.restart(name)
                out.append(name)
        return out

    def stop(self, grace_s: float = 5.0) -> None:
        """SIGTERM every child, wait up to ``grace_s``, SIGKILL what is left (whole group)."""
        if self.pgid is None:
            return
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(self.pgid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        for p in self.procs.values():
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass

    def __enter__(self) -> MeshProcesses:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def wait_listening(port: int, timeout_s: float, proc: subprocess.Popen | None = None, host: str = "127.0.0.1") -> None:
    """Block until something accepts on host:port (TimeoutError; RuntimeError if proc died)."""
    deadline = time.monotonic() + timeout_s
    while True:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(
                f"process {proc.args[2] if len(proc.args) > 2 else proc.args} exited with {proc.returncode} "
                "before listening"
            )
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(f"nothing listens on {host}:{port} after {timeout_s:g} s") from None
            time.sleep(0.02)
