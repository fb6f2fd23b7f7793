"""Shared helpers of the tests: a tiny float64 model on a 12-node graph, checkpointed; a
running mesh; process clean-up; a child's output lines.

Imported by tests/conftest.py (the fixtures built on these) and by the test modules that call
them directly.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from pathlib import Path

import numpy as np

from airgnn_mesh import channel as ch
from airgnn_mesh.graph import Graph, sbm_adjacency

N_NODES = 12
CHANNELS = {
    "ideal": ch.IDEAL,
    "nocsi": ch.ChannelConfig(fading="rayleigh", beta=1.0, snr_db=20.0, csi=False),
    "csi": ch.ChannelConfig(fading="rayleigh", beta=1.0, snr_db=20.0, csi=True, gamma=0.5),
    "csi-pathloss": ch.ChannelConfig(fading="rayleigh", beta=1.0, snr_db=20.0, csi=True, gamma=0.5, path_loss=True),
}


def tiny_graph(n_nodes: int = N_NODES, seed: int = 3) -> Graph:
    rng = np.random.default_rng(seed)
    adj, _ = sbm_adjacency(rng, n_nodes, 2, 0.6, 0.2)
    pos = rng.uniform(-5, 5, size=(n_nodes, 2))
    return Graph.from_dense(adj, positions=pos).normalized()


def tiny_weights(seed: int = 0, hidden=(4, 3), n_shifts: int = 2, readout: int = 2, version: int = 1):
    import torch

    from airgnn_mesh.filters import AirGNN, ModelConfig

    torch.manual_seed(seed)
    cfg = ModelConfig(in_features=1, hidden=tuple(hidden), n_shifts=n_shifts, readout=readout, dtype="float64")
    model = AirGNN(cfg, input_scale=3.0)
    with torch.no_grad():
        for layer in model.layers:
            layer.bias.uniform_(-0.3, 0.3)
    return cfg, model.export_weights(version=version)


def make_run_dir(path: Path, channel: str = "nocsi", n_nodes: int = N_NODES, seed: int = 0, n_test: int = 8) -> Path:
    """A checkpoint whose config is a resolved source-localization config adjusted to it."""
    from airgnn_mesh.checkpoint import save_checkpoint
    from airgnn_mesh.config import resolve

    cfg, weights = tiny_weights()
    c = CHANNELS[channel]
    mode = {"ideal": "ideal", "nocsi": "airgnn-nocsi", "csi": "airgnn-csi"}[channel]
    run = resolve(
        "source-localization",
        mode,
        preset="quick",
        seed=seed,
        overrides={
            "model": {"hidden": list(cfg.hidden), "n_shifts": cfg.n_shifts, "readout": cfg.readout, "dtype": "float64"},
            "channel": {"snr_db": c.snr_db if not math.isinf(c.snr_db) else 20.0, "gamma": c.gamma},
            "data": {"n_nodes": n_nodes, "n_communities": 2, "n_train": 16, "n_val": 8, "n_test": n_test},
        },
    )
    save_checkpoint(Path(path) / "model.npz", run.to_dict(), tiny_graph(n_nodes), weights)
    return Path(path)


def inputs(batch: int, n_nodes: int = N_NODES, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(batch, n_nodes, 1)) * 0.1  # (B, N, 1)


def with_graph(channel_name: str) -> ch.ChannelConfig:
    return dataclasses.replace(CHANNELS[channel_name])


def channel_dict(c: ch.ChannelConfig) -> dict:
    """ChannelConfig as a JSON/msgpack-safe dict (inf as the string 'inf'), as a TopologyFrame carries it."""
    from airgnn_mesh.mesh.apps.flocking_loop import channel_to_dict

    return channel_to_dict(c)


def assert_no_process_left(pids) -> None:
    import psutil

    alive = []
    for pid in pids:
        try:
            p = psutil.Process(pid)
            if p.status() != psutil.STATUS_ZOMBIE:
                alive.append((pid, p.cmdline()[:4]))
        except psutil.NoSuchProcess:
            pass
    assert not alive, f"processes left behind: {alive}"


class ZenohMesh:
    """A running local mesh (processes + a driver session) for tests; always stopped."""

    def __init__(self, run_dir: Path, n_nodes: int, mesh: str, **spec_kw) -> None:
        from airgnn_mesh.mesh.deploy.launch import launch
        from airgnn_mesh.mesh.deploy.procs import MeshSpec

        spec = MeshSpec(Path(run_dir), n_nodes, mesh=mesh, log_dir=Path(run_dir) / "logs", **spec_kw)
        self._running = contextlib.ExitStack()
        lm = self._running.enter_context(launch(spec, ready_timeout_s=60))
        self.ckpt, self.procs, self.session, self.driver = lm.ckpt, lm.procs, lm.session, lm.driver

    def close(self) -> list[int]:
        """Stop everything (again: a no-op); the pids of every process the mesh ran."""
        pids = list(self.procs.pids().values())
        self._running.close()
        self.session = None
        return pids


def output_lines(proc):
    """A queue of ``proc``'s stdout lines (None at EOF): airgnn_mesh.mesh.deploy.proc_output."""
    from airgnn_mesh.mesh.deploy.proc_output import output_lines as lines_of

    return lines_of(proc)


def wait_line(q, needle: str, timeout_s: float, what: str = "") -> str:
    """The first line from ``q`` containing ``needle``; AssertionError (with ``what`` and the
    lines that came instead) after ``timeout_s`` or at EOF."""
    from airgnn_mesh.mesh.deploy.proc_output import wait_line as first_line

    try:
        return first_line(q, needle, timeout_s)
    except (TimeoutError, EOFError) as exc:
        raise AssertionError(f"{what}{exc}") from None


def stop_host_parts(procs: dict, root: Path, endpoint: str, secure: bool, pids: set) -> None:
    """SIGTERM to the ``mesh up`` supervisor of every host part (``procs``: host -> Popen, its
    run under ``root/<host>/run``); asserts each part ran on ``endpoint`` (``secure``: over TLS),
    that the 14 mesh processes (emulator, weights service, 12 node agents) were theirs, that each
    supervisor exits 0 and removes its state, and that no process is left. ``pids`` collects
    every pid seen (for a reap on failure)."""
    import json
    import signal

    import psutil

    for host, p in procs.items():
        state = json.loads((root / host / "run" / "mesh" / "state.json").read_text())
        pids |= set(state["pids"].values()) | {c.pid for c in psutil.Process(p.pid).children(recursive=True)}
        assert state["endpoint"] == endpoint and state["secure"] == secure
    assert len(pids) == 14  # emulator, weights service, 12 node agents
    pids |= {p.pid for p in procs.values()}
    for p in procs.values():
        p.send_signal(signal.SIGTERM)
    for host, p in procs.items():
        assert p.wait(timeout=30) == 0, host
        assert not (root / host / "run" / "mesh" / "state.json").exists()
    assert_no_process_left(pids)


def reap(procs, pids=()) -> None:
    """Kill what a test started, whatever happened: the supervisors ``procs`` (Popen) and
    every process id in ``pids`` (their children)."""
    import os
    import signal

    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=10)
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
