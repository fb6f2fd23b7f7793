"""Flocking in closed loop over the mesh: a world simulator driving the node agents.

Each step t the world simulator (here: the driver process, which plays the world)

1. computes every robot's 6 local features ``World.features(state)`` (N, 6) and the current
   communication graph ``World.graph(state)`` (S = A / lambda_max, paper Sec. VII-A);
2. sends the graph to the channel emulator as ``TopologyFrame(version = inference + 2, ...)``
   (with the channel config and seed), acknowledged, so every round of step t uses it
   (the checkpoint's graph is version 1; versions and inference ids only grow);
3. feeds robot i its features as inference ``inference_base + t`` (input (1, N, 6));
4. collects the (N, 2) accelerations the node agents computed through the emulated channel
   (``OutFrame`` of each node), and integrates ``World.step`` (clipping) -- then repeats.

The transport is a small interface (:class:`MeshTransport`: ``set_topology`` and ``infer``),
implemented over the in-process runtime (:class:`InProcessTransport`: the same node and
emulator state machines, frames encoded/decoded, no Zenoh) and over the Zenoh processes
(:class:`ZenohTransport` around :class:`airgnn_mesh.mesh.transport.driver.ZenohDriver`), so one loop
(:func:`mesh_rollout`) runs on both.

The centralized comparison (:func:`centralized_rollout`) is the float64 torch model of the
same weights on the same keyed draws ``channel.round_rng(seed, inference, layer, shift)``
(``flocking_control.model_controller(..., keyed_seed=seed)``, its step t shifted to the mesh's
inference id), so the two trajectories must agree to float rounding. The demo that runs both
from a trained run and draws them is :mod:`airgnn_mesh.mesh.apps.flocking_demo`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ... import channel as ch
from ... import wire
from ...config import channel_from_dict
from ...graph import Graph
from ...local import ModelWeights
from ...tasks import flocking as fl
from ..core.inprocess import InProcessMesh
from ..deploy.launch import launch
from ..deploy.procs import MeshSpec
from ..transport.driver import MeshNodeError
from .reference import model_config_of

TOPOLOGY_VERSION_OFFSET = 2  # step with inference id i sends topology version i + 2 (the checkpoint's is 1)


def channel_to_dict(c: ch.ChannelConfig) -> dict:
    """ChannelConfig as a msgpack/JSON-safe dict for a TopologyFrame (inf as 'inf')."""
    return {k: ("inf" if isinstance(v, float) and math.isinf(v) else v) for k, v in dataclasses.asdict(c).items()}


class MeshTransport(Protocol):
    """What the world simulator needs from a mesh runtime."""

    def set_topology(self, frame: wire.TopologyFrame) -> None:
        """Make ``frame`` the emulator's topology for rounds opened from now on (acknowledged)."""

    def infer(self, inference: int, x: np.ndarray) -> tuple[np.ndarray, set]:
        """Inputs x (B, N, F0) -> (outputs (B, N, C), missing senders)."""


class InProcessTransport:
    """The in-process runtime (:class:`airgnn_mesh.mesh.core.inprocess.InProcessMesh`) as a transport.

    Starts on an edgeless placeholder graph; every step's TopologyFrame (encoded and decoded,
    as over the wire) replaces it in the emulator core.
    """

    def __init__(self, weights: ModelWeights, n_robots: int, deadline_s: float = 1.0) -> None:

        empty = Graph.from_edges(n_robots, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        self.mesh = InProcessMesh(empty, weights, ch.IDEAL, 0, deadline_s=deadline_s, parse_channel=channel_from_dict)

    def set_topology(self, frame: wire.TopologyFrame) -> None:
        self.mesh.emulator.set_topology(wire.decode(wire.encode(frame), expect="topology"))

    def infer(self, inference: int, x: np.ndarray) -> tuple[np.ndarray, set]:
        return self.mesh.infer(inference, x)


class ZenohTransport:
    """The Zenoh processes (node agents + channel emulator) through a :class:`ZenohDriver`."""

    def __init__(self, driver: Any, timeout_s: float = 20.0) -> None:
        self.driver, self.timeout_s = driver, float(timeout_s)

    def set_topology(self, frame: wire.TopologyFrame) -> None:
        self.driver.set_topology(frame, timeout_s=self.timeout_s)

    def infer(self, inference: int, x: np.ndarray) -> tuple[np.ndarray, set]:
        return self.driver.infer(inference, x, timeout_s=self.timeout_s)


@dataclass
class MeshRollout:
    """One closed-loop run: ``traj`` (M = 1) with clipped accelerations, the raw model outputs
    ``actions`` (T, N, 2) m/s^2, per-step timings (s) and the union of missing senders."""

    traj: fl.Trajectories
    actions: np.ndarray
    step_s: np.ndarray  # (T,) topology + inference + world step
    infer_s: np.ndarray  # (T,) inference only (features in -> accelerations out)
    topology_s: np.ndarray  # (T,) sending and acknowledging the topology
    missing: set = field(default_factory=set)


def mesh_rollout(
    transport: MeshTransport,
    cfg: fl.FlockingConfig,
    state0: fl.FlockState,
    n_steps: int,
    channel: ch.ChannelConfig,
    seed: int,
    inference_base: int = 0,
) -> MeshRollout:
    """Run the swarm ``n_steps`` steps with every acceleration computed by the mesh.

    Step t is inference ``inference_base + t`` with topology version ``inference_base + t + 2``.
    Raises MeshNodeError (a RuntimeError) if any node gives no acceleration (NaN) at some step.
    """
    world = fl.World(cfg)
    n = cfg.n_robots
    pos = np.empty((1, n_steps + 1, n, 2))
    vel = np.empty((1, n_steps + 1, n, 2))
    acc = np.empty((1, n_steps, n, 2))
    raw = np.empty((n_steps, n, 2))
    step_s, infer_s, topo_s = np.empty(n_steps), np.empty(n_steps), np.empty(n_steps)
    missing: set = set()
    chan = channel_to_dict(channel)
    state = state0
    pos[0, 0], vel[0, 0] = state.pos, state.vel
    for t in range(n_steps):
        inference = inference_base + t
        t0 = time.perf_counter()
        x = world.features(state)[None]  # (1, N, 6): robot i gets row i only
        frame = wire.TopologyFrame(inference + TOPOLOGY_VERSION_OFFSET, world.graph(state).to_arrays(), chan, int(seed))
        transport.set_topology(frame)
        t1 = time.perf_counter()
        out, miss = transport.infer(inference, x)  # (1, N, 2)
        t2 = time.perf_counter()
        u = out[0]
        if not np.all(np.isfinite(u)):
            bad = sorted(np.nonzero(~np.isfinite(u).all(-1))[0].tolist())
            raise MeshNodeError(f"step {t} (inference {inference}): robots {bad[:10]} gave no acceleration")
        missing |= set(miss)
        raw[t] = u
        state = world.step(state, u)
        acc[0, t] = fl.clip_accel(u, cfg.accel_max)
        pos[0, t + 1], vel[0, t + 1] = state.pos, state.vel
        step_s[t], infer_s[t], topo_s[t] = time.perf_counter() - t0, t2 - t1, t1 - t0
    return MeshRollout(fl.Trajectories(pos, vel, acc), raw, step_s, infer_s, topo_s, missing)


def centralized_rollout(
    weights: ModelWeights,
    cfg: fl.FlockingConfig,
    state0: fl.FlockState,
    n_steps: int,
    channel: ch.ChannelConfig,
    seed: int,
    inference_base: int = 0,
) -> tuple[fl.Trajectories, np.ndarray]:
    """The float64 torch model of ``weights`` in closed loop on the mesh's keyed draws.

    Returns (trajectories (M = 1), raw model outputs (T, N, 2) m/s^2).
    """
    from ...filters import model_from_weights
    from ...flocking_control import model_controller

    model = model_from_weights(model_config_of(weights, "float64"), weights)
    inner = model_controller(model, cfg, None if channel.is_ideal else channel, keyed_seed=int(seed))
    raw: list[np.ndarray] = []

    def control(p: np.ndarray, v: np.ndarray, t: int) -> np.ndarray:
        u = inner(p, v, inference_base + t)
        raw.append(u[0].copy())
        return u

    traj = fl.rollout(control, state0.pos[None], state0.vel[None], cfg, n_steps)
    return traj, np.stack(raw)


def expert_rollout(cfg: fl.FlockingConfig, state0: fl.FlockState, n_steps: int) -> fl.Trajectories:
    return fl.rollout(fl.expert_controller(cfg), state0.pos[None], state0.vel[None], cfg, n_steps)


def max_abs_diff(a: fl.Trajectories, a_actions: np.ndarray, b: fl.Trajectories, b_actions: np.ndarray) -> float:
    """Largest |difference| over positions, velocities and raw actions of two rollouts."""
    return float(
        max(np.max(np.abs(a.pos - b.pos)), np.max(np.abs(a.vel - b.vel)), np.max(np.abs(a_actions - b_actions)))
    )


# ---- the Zenoh processes for N robots ----------------------------------------------------------
@contextmanager
def zenoh_flocking_mesh(
    run_dir: Path, n_robots: int, mesh: str = "flocking", timeout_s: float = 60.0, rx_timeout_s: float = 5.0
) -> Iterator[tuple[ZenohTransport, float, Any]]:
    """Spawn the channel emulator, weights service and ``n_robots`` node agents of ``run_dir``.

    Yields (transport, ready seconds, MeshProcesses); everything is stopped on exit, also on
    errors. The checkpoint's graph only seeds the emulator (version 1): each step's topology
    replaces it, so ``n_robots`` need not equal the checkpoint graph's size.
    """
    spec = MeshSpec(Path(run_dir), int(n_robots), mesh=mesh, rx_timeout_s=rx_timeout_s)
    with launch(spec, ready_timeout_s=timeout_s, driver_nodes=int(n_robots)) as lm:
        yield ZenohTransport(lm.driver, timeout_s), lm.ready_s, lm.procs
