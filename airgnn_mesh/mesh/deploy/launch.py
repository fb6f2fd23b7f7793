"""Start a local mesh and hold it: its processes, a driver session, readiness, clean stop.

Every caller that runs a mesh on this host goes through :func:`launch` (``mesh up``, the
demos, ``bench mesh``, the fault scenarios, the flocking loop and the tests), so the spawn ->
driver session -> paced start -> readiness -> stop sequence exists once:

    with launch(MeshSpec(run_dir, 12, mesh="demo")) as lm:
        lm.driver.run(jobs)  # a ready mesh: every node holds weights and matches its input

A part of a multi-host mesh (``spec.roles`` without all of emulator, weights and nodes, or
only some of the emulator's shards) is ready once spawned (and its routers listen): the
readiness of the whole mesh is the driver's business on the host that runs it. Zenoh sessions are opened only by
:func:`airgnn_mesh.mesh.transport.session.open_client` and at the processes' entry points.
The paced node agents are spawned while the driver session is open: each is a fresh
interpreter (subprocess: fork, then exec at once), so no child runs on a copy of the session
(docs/zenoh.md, "Pitfalls": never fork after opening a session and keep running).
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from ...checkpoint import Checkpoint, load_checkpoint
from ..transport.driver import ZenohDriver
from ..transport.session import open_client
from .pacing import START_CONCURRENCY, StartPacer
from .procs import ROLES, MeshProcesses, MeshSpec


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An Event set by SIGINT/SIGTERM while the block runs (the old handlers are restored)."""
    stop = threading.Event()
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:
        signal.signal(s, lambda *_: stop.set())
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@dataclass
class LaunchedMesh:
    """A mesh started by :func:`launch`: the processes, and on a full host a driver.

    ``driver`` / ``session``: None on a part of a multi-host mesh and when the caller asked
    for no driver (``keep_driver=False``: the readiness session is closed once ready).
    ``ready_s``: seconds from the first spawn to ready."""

    procs: MeshProcesses
    ckpt: Checkpoint
    ready_s: float
    session: Any = None
    driver: ZenohDriver | None = None

    @property
    def spec(self) -> MeshSpec:
        return self.procs.spec


@contextlib.contextmanager
def launch(
    spec: MeshSpec,
    *,
    ready_timeout_s: float = 60.0,
    start_concurrency: int | None = None,
    keep_driver: bool = True,
    driver_nodes: int | None = None,
) -> Iterator[LaunchedMesh]:
    """Spawn ``spec``'s processes, wait until the mesh is ready, yield a :class:`LaunchedMesh`;
    on exit (or any failure on the way) close the driver session and stop every process.

    On a host that runs every role, the driver session (the driver's identity on a secure mesh,
    the spec's lease) paces the node agents' start (``start_concurrency`` at once, default
    ``pacing.START_CONCURRENCY``; 0: all at once) and waits for every node to hold weights.
    ``driver_nodes``: the driver's node count (default the checkpoint graph's size; the flocking
    loop's robots replace the graph every step). Raises ValueError when the spec asks for more
    nodes than the checkpoint's graph has."""
    ckpt = load_checkpoint(spec.run_dir)
    n_driver = ckpt.graph.n_nodes if driver_nodes is None else int(driver_nodes)
    if not 1 <= spec.n_nodes <= n_driver:
        raise ValueError(f"--nodes must be in 1..{n_driver} (the checkpoint's graph), got {spec.n_nodes}")
    procs = MeshProcesses(spec)
    t0 = time.monotonic()
    with contextlib.ExitStack() as stack:
        stack.callback(procs.stop)
        launched = LaunchedMesh(procs, ckpt, 0.0)
        if not set(ROLES) <= set(spec.roles) or len(spec.local_shards()) < spec.emulators:
            procs.start(timeout_s=ready_timeout_s)
        else:
            drivers: list = []
            session_stack = contextlib.ExitStack()
            stack.enter_context(session_stack)

            def driver() -> ZenohDriver:  # opened at the first paced node: the router listens by then
                if not drivers:
                    session = session_stack.enter_context(
                        open_client(spec.endpoint, config_file=spec.zenoh_config("driver"), lease_ms=spec.lease_ms)
                    )
                    drivers.append((session, ZenohDriver(session, spec.mesh, n_driver, ckpt.weights.n_outputs)))
                return drivers[0][1]

            limit = START_CONCURRENCY if start_concurrency is None else start_concurrency
            procs.start(timeout_s=ready_timeout_s, node_gate=StartPacer(driver, limit))
            driver().wait_ready(len(spec.nodes()), ready_timeout_s, n_emulators=spec.emulators)
            if keep_driver:
                launched.session, launched.driver = drivers[0]
            else:
                session_stack.close()
        launched.ready_s = time.monotonic() - t0
        yield launched
