"""A mesh driven from Python: start one for a run, or attach to a running ``mesh up``; ``infer(x)``.

::

    from airgnn_mesh import Mesh

    with Mesh.start("runs/mine", nodes=12) as mesh:  # spawns emulator, weights service, node agents
        got = mesh.infer(x)                          # x (S, N, F0) -> got.outputs (S, N, C)
        assert got.ok                                # every inference equal to the centralized model
    # here every process it started is stopped

    with Mesh.attach("runs/mine") as mesh:           # the mesh of `airgnn-mesh mesh up --run runs/mine`
        report = mesh.run_test_set()                 # what `mesh infer --json` prints
    # attach stops nothing: it closes its own Zenoh session only

:meth:`Mesh.start` is ``mesh up`` in-process: it plans the host
(:func:`airgnn_mesh.mesh.deploy.supervise.plan_host`), launches and records it
(:func:`~airgnn_mesh.mesh.deploy.supervise.supervise`: ``<run>/mesh/state.json``, so ``mesh
status``, ``mesh infer`` and ``train --publish-to`` find it while it runs) and attaches to it;
on exit it stops every process it spawned and removes the state file. :meth:`Mesh.attach` opens
a driver session to the mesh the run's state file (or ``connect``) names and waits until it is
ready. Every :meth:`Mesh.infer` pins the weights version the mesh serves when it starts and
judges every inference against the centralized model on the same keyed channel draws
(:func:`airgnn_mesh.mesh.apps.evaluate.judge_inputs`), as ``mesh infer`` does. Inference ids
continue above every id the mesh has seen (a node drops an id it has passed), so drivers may take
turns on one mesh; two driving it at the same moment would share ids.
Importing this module imports neither torch nor zenoh; the first inference imports torch (the
centralized reference).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...checkpoint import Checkpoint, load_checkpoint
from ..transport.run_state import MeshAddress, find_mesh, read_state
from ..transport.runinfo import channel_seed, run_test_channel


@dataclass
class MeshOutputs:
    """What :meth:`Mesh.infer` gave.

    ``outputs``: the mesh's outputs, (S, N, C) for inputs (S, N, F0), (N, C) for one sample
    (N, F0); NaN rows for nodes that gave none, NaN samples where an inference gave no result.
    ``centralized``: the centralized model's outputs the judge compared them with (the same keyed
    channel draws, each round's missing senders silenced; NaN where no comparison was made).
    ``report``: what ``mesh infer --json`` prints (verdict counts, failed and wrong inferences,
    ``max_abs_diff``, latency, ``missing_senders``, ``frames_rejected``, the weights version;
    with labels, the score of mesh and centralized model). ``inferences``: one verdict per
    inference (``inference``, ``outcome``, ``detail``, ``max_abs_diff``, ``answered``)."""

    outputs: np.ndarray
    centralized: np.ndarray
    report: dict
    inferences: list[dict]

    @property
    def verdicts(self) -> dict:
        """Inferences per outcome: ``{"correct": k, "failed_clean": k, "wrong": k}``."""
        return self.report["verdicts"]

    @property
    def missing_senders(self) -> list[int]:
        """Nodes missing from some round of some inference (dead, or late past the deadline)."""
        return self.report["missing_senders"]

    @property
    def max_abs_diff(self) -> float:
        """The largest |mesh - centralized| over the correct inferences."""
        return self.report["max_abs_diff"]

    @property
    def ok(self) -> bool:
        """Every inference correct (none wrong, none failed)."""
        c = self.verdicts
        return c["wrong"] == 0 and c["failed_clean"] == 0 and c["correct"] > 0


class Mesh:
    """A running mesh of a trained run, driven from this process (module docstring).

    Made by :meth:`start` or :meth:`attach` (context managers), never directly. Attributes:
    ``run_dir``, ``ckpt`` (the run's checkpoint), ``address`` (endpoint, mesh name, state),
    ``seed`` (the channel seed), ``channel`` (the run's test channel), ``n_nodes`` (node agents
    waited for), ``driver`` (the :class:`~airgnn_mesh.mesh.transport.driver.ZenohDriver`),
    ``host`` (the processes this object started; None when attached)."""

    def __init__(
        self,
        run_dir: Path,
        ckpt: Checkpoint,
        address: MeshAddress,
        driver: Any,
        rounds: Any,
        *,
        seed: int,
        n_nodes: int,
        timeout_s: float,
        batch: int,
        window: int,
    ) -> None:
        self.run_dir, self.ckpt, self.address, self.driver, self._rounds = run_dir, ckpt, address, driver, rounds
        self.seed, self.n_nodes, self.timeout_s = int(seed), int(n_nodes), float(timeout_s)
        self.batch, self.window = int(batch), int(window)  # the defaults of infer
        self.channel = run_test_channel(ckpt)
        self.host: Any = None  # the HostMesh of start (None when attached)
        self._next_inference = 0  # above every id this object used (the mesh's own count is asked too)

    # ---- opening ------------------------------------------------------------------------------
    @classmethod
    @contextlib.contextmanager
    def attach(
        cls,
        run_dir: str | os.PathLike,
        *,
        connect: str | None = None,
        mesh: str | None = None,
        zenoh_config: str | None = None,
        address: MeshAddress | None = None,
        nodes: int | None = None,
        seed: int | None = None,
        timeout_s: float = 30.0,
        batch: int = 100,
        window: int = 2,
    ) -> Iterator[Mesh]:
        """Attach to the running mesh of ``run_dir`` (a ``mesh up --run`` directory: its
        ``mesh/state.json`` names endpoint, mesh name, seed, node count and, on a secure mesh,
        the driver's Zenoh config; ``connect`` / ``mesh`` / ``zenoh_config`` or a
        :class:`MeshAddress` override it) and wait until ``nodes`` node agents (default the
        mesh's), the emulator and the weights service are ready. ``seed``: the channel seed
        (default the mesh's). ``timeout_s`` bounds every wait. On exit only the Zenoh
        session it opened is closed. ValueError when no mesh is known or nothing answers; MeshTimeoutError when it
        is not ready in time."""
        from ..transport.driver import ZenohDriver
        from ..transport.round_log import RoundLog
        from ..transport.session import open_client

        ckpt = load_checkpoint(run_dir)
        address = find_mesh(run_dir, connect, mesh, zenoh_config) if address is None else address
        seed = address.state.get("seed", channel_seed(ckpt)) if seed is None else seed
        n_nodes = int(address.state.get("nodes", ckpt.graph.n_nodes)) if nodes is None else int(nodes)
        with open_client(address.endpoint, address.zenoh_config) as session:
            driver = ZenohDriver(session, address.mesh, ckpt.graph.n_nodes, ckpt.weights.n_outputs)
            rounds = RoundLog(session, address.mesh)  # subscribed before the first round
            driver.wait_ready(n_nodes, timeout_s)
            rounds.use_shards(driver.emulator_shards())  # with shards: a round counts once each reported it
            yield cls(
                Path(run_dir),
                ckpt,
                address,
                driver,
                rounds,
                seed=seed,
                n_nodes=n_nodes,
                timeout_s=timeout_s,
                batch=batch,
                window=window,
            )

    @classmethod
    @contextlib.contextmanager
    def start(
        cls,
        run_dir: str | os.PathLike,
        nodes: int | None = None,
        *,
        mesh: str = "demo",
        seed: int | None = None,
        deadline_ms: float = 1000.0,
        rx_timeout_s: float = 5.0,
        ready_timeout_s: float = 60.0,
        timeout_s: float = 30.0,
        batch: int = 100,
        window: int = 2,
        nodes_per_process: int = 1,
        emulators: int = 1,
    ) -> Iterator[Mesh]:
        """Start the mesh of ``run_dir`` on this host, as ``airgnn-mesh mesh up`` does: the
        channel emulator (the Zenoh router, on a free loopback port), the weights service and
        ``nodes`` node agents (default every node of the checkpoint's graph), each its own
        process; then :meth:`attach`. ``seed``, ``deadline_ms``, ``rx_timeout_s``,
        ``nodes_per_process``, ``emulators``: as ``mesh up``'s ``--seed``, ``--deadline-ms``,
        ``--rx-timeout``, ``--nodes-per-process`` (node hosts), ``--emulators`` (shards). On exit (or any failure on the
        way) every process it started is stopped and ``mesh/state.json`` removed. ValueError
        when a mesh of ``run_dir`` is running already (attach to it instead)."""
        from ..deploy.supervise import plan_host, supervise

        refuse_running(run_dir)
        spec = plan_host(
            run_dir,
            nodes,
            mesh=mesh,
            seed=seed,
            deadline_ms=deadline_ms,
            rx_timeout_s=rx_timeout_s,
            nodes_per_process=nodes_per_process,
            emulators=emulators,
        )
        with supervise(spec, ready_timeout_s=ready_timeout_s) as host:
            with cls.attach(run_dir, timeout_s=timeout_s, batch=batch, window=window) as m:
                m.host = host
                yield m

    # ---- inference ----------------------------------------------------------------------------
    def infer(
        self,
        x: Any,
        *,
        batch: int | None = None,
        window: int | None = None,
        labels: np.ndarray | None = None,
        score: Callable[[np.ndarray, np.ndarray], float] | None = None,
        metric: str | None = None,
    ) -> MeshOutputs:
        """Run inputs x (S, N, F0) -- or one sample (N, F0) -- through the mesh in batches of
        ``batch`` samples (default the session's), ``window`` inferences in flight, every
        inference judged; a :class:`MeshOutputs`. It raises only for bad inputs (ValueError
        naming the dtype, shape or first NaN); a timeout or a node error is an inference
        ``failed_clean`` in the result. With ``labels`` and a ``score(outputs, labels)`` named
        ``metric`` the report scores mesh and centralized model (``<metric>_mesh``, ...)."""
        from .evaluate import judge_inputs, judged_report
        from .inputs import check_inputs

        a = np.asarray(x)
        single = a.ndim == 2
        xs = check_inputs(a[None] if single else a, self.ckpt, "x")
        judged = judge_inputs(
            self.driver,
            self.ckpt,
            self.channel,
            self.seed,
            xs,
            self.batch if batch is None else int(batch),
            self.window if window is None else int(window),
            self.timeout_s,
            base=max(self._next_inference, self.driver.next_inference()),  # above another driver's too
            rounds=self._rounds,
        )
        self._next_inference = judged.base + len(judged.verdicts)
        rejected = int(self.driver.frames_rejected()) + self._rounds.rejected
        report = judged_report(judged, self.channel, self.seed, rejected, labels, score, metric)
        outputs, centralized = (
            (judged.outputs[0], judged.centralized[0]) if single else (judged.outputs, judged.centralized)
        )
        return MeshOutputs(outputs, centralized, report, judged.verdicts)

    def run_test_set(self, samples: int | None = None, *, batch: int | None = None, window: int | None = None) -> dict:
        """The run's test set (its first ``samples``) through the mesh: the report of ``mesh
        infer`` with the task's score (accuracy; rmse for a regression run)."""
        from .inputs import scored_test_set

        ts = scored_test_set(self.ckpt, samples)
        return self.infer(ts.x, batch=batch, window=window, labels=ts.y, score=ts.score, metric=ts.metric).report

    def wait_weights_version(self, version: int, timeout_s: float | None = None) -> None:
        """Wait until every alive node agent reports weights ``version`` as its newest (after
        ``weights publish`` or ``train --publish-to``). TimeoutError after ``timeout_s``
        (default the session's)."""
        from ..transport.waiting import wait_until

        def every_node_on_it() -> bool:
            nodes = [s for s in self.driver.stats() if s.get("role") == "node"]
            return len(nodes) >= self.n_nodes and all(int(s.get("weights_version", -1)) == version for s in nodes)

        wait_until(every_node_on_it, self.timeout_s if timeout_s is None else timeout_s, f"weights version {version}")

    # ---- views --------------------------------------------------------------------------------
    @property
    def endpoint(self) -> str:
        return self.address.endpoint

    @property
    def name(self) -> str:
        """The mesh name (its keys are ``airgnn/<name>/...``)."""
        return self.address.mesh

    @property
    def ready_s(self) -> float | None:
        """Seconds :meth:`start` took from the first spawn to a ready mesh (None when attached)."""
        return None if self.host is None else self.host.ready_s

    @property
    def started(self) -> bool:
        """Whether this object started the mesh (and stops it on exit)."""
        return self.host is not None

    def stats(self) -> list[dict]:
        """The counters every process of the mesh answers now (``mesh status`` reads them)."""
        return self.driver.stats()

    def __repr__(self) -> str:
        how = "started" if self.started else "attached"
        return f"Mesh({str(self.run_dir)!r}, {self.n_nodes} nodes, {how}, {self.endpoint})"


def refuse_running(run_dir: str | os.PathLike) -> None:
    """ValueError when ``run_dir``'s state file names a channel emulator that still runs (a
    ``mesh up`` or :meth:`Mesh.start` of this run: a second one would take its state file)."""
    import psutil

    state = read_state(run_dir) or {}
    pid = (state.get("pids") or {}).get("emulator")
    try:
        running = pid is not None and "channel_emulator" in " ".join(psutil.Process(int(pid)).cmdline())
    except (psutil.Error, ValueError):
        running = False
    if running:
        raise ValueError(
            f"a mesh of {run_dir} is running (emulator pid {pid}, {state.get('endpoint')}): "
            "attach to it (Mesh.attach) or stop it first"
        )
