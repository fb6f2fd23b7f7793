"""Spawning and supervising the mesh's processes (subprocess: exec, never a bare fork).

Order: the channel emulator (the Zenoh router, listening on ``tcp/127.0.0.1:<port>``), then
the weights service, then one node agent per node, all connecting to the router. All
children share one new process group, so :meth:`MeshProcesses.stop` (SIGTERM, then SIGKILL
after a grace period) leaves no orphan, also when the supervisor's caller fails; logs go to
``<log_dir>/<name>.log``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .runinfo import free_port


@dataclass
class MeshSpec:
    """How to run one local mesh."""

    run_dir: Path
    n_nodes: int
    mesh: str = "demo"
    port: int = 0  # 0: pick a free port
    seed: int | None = None  # channel seed (None: the run's seed)
    deadline_ms: float = 1000.0  # emulator round deadline
    rx_timeout_s: float = 5.0  # node: wait for one round's rx
    log_dir: Path | None = None
    shared_memory: bool = False  # Zenoh shared memory: off (measured faster here, 16 MiB less RSS per process)
    lease_ms: int | None = None  # Zenoh link lease of every process (None: Zenoh's 10 s); hang detection
    weights_state_dir: Path | None = None  # where the weights service keeps published versions

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"


@dataclass
class MeshProcesses:
    """The running children of a mesh; use as a context manager (stop on exit)."""

    spec: MeshSpec
    procs: dict = field(default_factory=dict)  # name -> Popen
    pgid: int | None = None
    restarts: int = 0

    def _spawn(self, name: str, args: list[str]) -> subprocess.Popen:
        log_dir = self.spec.log_dir or (Path(self.spec.run_dir) / "mesh" / "logs")
        log_dir.mkdir(parents=True, exist_ok=True)
        log = open(log_dir / f"{name}.log", "ab")
        kw = {"process_group": 0 if self.pgid is None else self.pgid}
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        args = [*args, "--parent-pid", str(os.getpid())]  # children exit if the supervisor dies
        p = subprocess.Popen([sys.executable, "-m", *args], stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                             env=env, close_fds=True, **kw)
        log.close()
        if self.pgid is None:
            self.pgid = os.getpgid(p.pid)
        self.procs[name] = p
        return p

    def _common_args(self) -> list[str]:
        s = self.spec
        return ([] if s.shared_memory else ["--no-shm"]) + ([] if s.lease_ms is None else ["--lease-ms", str(int(s.lease_ms))])

    def node_args(self, i: int) -> list[str]:
        s = self.spec
        return ["node_agent", "--mesh", s.mesh, "--node", str(i), "--connect", s.endpoint,
                "--rx-timeout", str(s.rx_timeout_s)] + self._common_args()

    def emulator_args(self) -> list[str]:
        s = self.spec
        emu = ["channel_emulator", "--mesh", s.mesh, "--run", str(s.run_dir), "--listen", s.endpoint,
               "--deadline-ms", str(s.deadline_ms)]
        if s.seed is not None:
            emu += ["--seed", str(s.seed)]
        return emu + self._common_args()

    def weights_args(self) -> list[str]:
        s = self.spec
        state = s.weights_state_dir or (Path(s.run_dir) / "mesh" / "weights")
        return ["airgnn_mesh.mesh.serve_weights", "--mesh", s.mesh, "--run", str(s.run_dir), "--connect", s.endpoint,
                "--state-dir", str(state)] + self._common_args()

    def args_of(self, name: str) -> list[str]:
        """The command line (after ``python -m``) of process ``name``: emulator, weights, node-<i>."""
        if name == "emulator":
            return self.emulator_args()
        if name == "weights":
            return self.weights_args()
        if name.startswith("node-") and name[5:].isdigit():
            return self.node_args(int(name[5:]))
        raise ValueError(f"no mesh process is called {name!r}")

    def start(self, timeout_s: float = 30.0) -> "MeshProcesses":
        """Spawn everything; on any failure stop what was already spawned, then re-raise."""
        try:
            return self._start(timeout_s)
        except BaseException:
            self.stop()
            raise

    def _start(self, timeout_s: float) -> "MeshProcesses":
        s = self.spec
        if not s.port:
            s.port = free_port()
        self._spawn("emulator", self.emulator_args())
        wait_listening(s.port, timeout_s, self.procs["emulator"])
        self._spawn("weights", self.weights_args())
        for i in range(s.n_nodes):
            self._spawn(f"node-{i}", self.node_args(i))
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
            wait_listening(self.spec.port, timeout_s, p)
        return p

    def pids(self) -> dict[str, int]:
        return {n: p.pid for n, p in self.procs.items()}

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def restart_crashed(self) -> list[str]:
        """Respawn every node agent that exited; returns their names."""
        out = []
        for name in self.dead():
            if name.startswith("node-"):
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

    def __enter__(self) -> "MeshProcesses":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def wait_listening(port: int, timeout_s: float, proc: subprocess.Popen | None = None) -> None:
    """Block until something accepts on 127.0.0.1:port (TimeoutError; RuntimeError if proc died)."""
    deadline = time.monotonic() + timeout_s
    while True:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process {proc.args[2] if len(proc.args) > 2 else proc.args} exited with {proc.returncode} before listening")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout_s:g} s") from None
            time.sleep(0.02)
