"""Paced start-up of a local mesh's node agents: at most a few start at once.

Started all at once, 100 node agents on 2 cores spent ~12% more CPU in total to start (each
one's imports run with caches thrashed by the others) and the mesh was ready ~8% later than
with 2-4 starting at a time (docs/mesh.md, start pacing). :class:`StartPacer` is the
``node_gate`` of :meth:`airgnn_mesh.mesh.deploy.procs.MeshProcesses.start`, set by
:func:`airgnn_mesh.mesh.deploy.launch.launch`: before spawning the k-th node-agent process it
waits, through a driver's liveliness view, until at most ``limit`` spawned processes are not yet
up, i.e. until every node of the processes spawned ``limit`` or more places before it is alive
with its weights (one process per node: at most ``limit`` nodes are starting).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

START_CONCURRENCY = max(2, 2 * (os.cpu_count() or 1))  # node agents starting at once
STALL_S = 10.0  # no node came up for this long: stop pacing (the readiness wait reports why)


class StartPacer:
    """``node_gate(k, spawned)``: before the k-th node-agent process, with ``spawned`` node
    agents in the k processes before it, blocks until fewer than ``limit`` of those processes
    are still starting. ``open_driver()`` gives a :class:`airgnn_mesh.mesh.transport.driver.ZenohDriver`,
    called once, at the first gate (the emulator, the router, listens by then). If no node
    comes up for ``stall_s`` (a broken weights service, say), pacing stops and the rest are
    spawned at once, so a failing start fails in the readiness wait, not 100 stalls later.
    ``limit`` <= 0: no pacing."""

    def __init__(
        self, open_driver: Callable[[], Any], limit: int = START_CONCURRENCY, stall_s: float = STALL_S
    ) -> None:
        self.open_driver = open_driver
        self.limit = int(limit)
        self.stall_s = float(stall_s)
        self.driver: Any = None
        self.stalled = False
        self.spawned: list[int] = [0]  # spawned[j]: node agents in the first j processes

    def __call__(self, k: int, spawned: int | None = None) -> None:
        spawned = k if spawned is None else int(spawned)
        if len(self.spawned) == k:
            self.spawned.append(spawned)
        if self.limit <= 0 or self.stalled or k < self.limit:
            return
        if self.driver is None:
            self.driver = self.open_driver()
        # every node of the first k - limit + 1 processes must be up: at most `limit` processes start at once
        if not self.driver.wait_nodes(self.spawned[k - self.limit + 1], self.stall_s):
            self.stalled = True
