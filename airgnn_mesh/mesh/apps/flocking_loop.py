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
(``flocking.model_controller(..., keyed_seed=seed)``, its step t shifted to the mesh's
inference id), so the two trajectories must agree to float rounding.
"""

from __future__ import annotations

import dataclasses
import json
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
from ...checkpoint import load_checkpoint
from ...config import RunConfig, channel_from_dict
from ...flocking_plots import animate_swarm, plot_variance_curves
from ...graph import Graph
from ...local import ModelWeights
from ...tasks import flocking as fl
from ..core.inprocess import InProcessMesh
from ..deploy.launch import launch
from ..deploy.procs import MeshSpec
from ..transport.driver import MeshNodeError
from ..transport.runinfo import channel_seed, run_test_channel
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

    model = model_from_weights(model_config_of(weights, "float64"), weights)
    inner = fl.model_controller(model, cfg, None if channel.is_ideal else channel, keyed_seed=int(seed))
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


# ---- the demo ---------------------------------------------------------------------------------
def run_flocking_demo(
    run_dir: Path,
    n_robots: int | None = None,
    n_steps: int | None = None,
    mesh: str = "flocking",
    timeout_s: float = 60.0,
    figures: bool = True,
    log: Any = None,
) -> dict:
    """Mesh rollout vs centralized rollout (same keyed draws) vs expert, from one test state.

    The world is the run's data config with ``n_robots`` robots; the initial state is the
    first of the run's test split (:func:`airgnn_mesh.tasks.flocking.split_initial_states`); the channel is
    the run's test channel, the channel seed the run's seed. Writes ``flocking_mesh.json``,
    ``flocking_mesh_variance.png`` and ``flocking_mesh_swarm.gif`` into ``run_dir``.
    """

    run_dir = Path(run_dir)
    ckpt = load_checkpoint(run_dir)
    rcfg = RunConfig.from_dict(ckpt.config)
    if rcfg.task != "flocking":
        raise ValueError(f"{run_dir} holds a {rcfg.task} model, not a flocking one")
    dcfg = rcfg.data
    cfg = dataclasses.replace(dcfg, n_robots=int(n_robots or dcfg.n_robots))
    steps = int(n_steps or dcfg.n_steps)
    channel = run_test_channel(ckpt)
    seed = channel_seed(ckpt)
    pos0, vel0 = fl.split_initial_states(cfg, rcfg.seed, "test", 1)
    state0 = fl.FlockState(pos0[0], vel0[0], 0)

    def say(msg: str) -> None:
        if log is not None:
            print(msg, file=log, flush=True)

    with zenoh_flocking_mesh(run_dir, cfg.n_robots, mesh, timeout_s) as (transport, ready, _):
        say(f"mesh up: {cfg.n_robots} node agents + channel emulator + weights service in {ready:.1f} s")
        m = mesh_rollout(transport, cfg, state0, steps, channel, seed)
    say("mesh shut down")
    c_traj, c_actions = centralized_rollout(ckpt.weights, cfg, state0, steps, channel, seed)
    e_traj = expert_rollout(cfg, state0, steps)
    curves = {
        "expert": e_traj.velocity_variance_curve()[0],
        "centralized": c_traj.velocity_variance_curve()[0],
        "mesh": m.traj.velocity_variance_curve()[0],
    }
    ms = np.asarray(m.step_s) * 1e3
    mi = np.asarray(m.infer_s) * 1e3
    report = {
        "robots": cfg.n_robots,
        "steps": steps,
        "channel": channel.describe(),
        "channel_seed": seed,
        "mode": rcfg.mode,
        "run": str(run_dir),
        "ready_seconds": ready,
        "velocity_variance_mesh": float(curves["mesh"].mean()),
        "velocity_variance_centralized": float(curves["centralized"].mean()),
        "velocity_variance_expert": float(curves["expert"].mean()),
        "velocity_variance_final_mesh": float(curves["mesh"][-1]),
        "velocity_variance_final_centralized": float(curves["centralized"][-1]),
        "velocity_variance_final_expert": float(curves["expert"][-1]),
        "velocity_variance_initial": float(curves["expert"][0]),
        "min_distance_mesh": float(m.traj.min_distance_curve().min()),
        "min_distance_centralized": float(c_traj.min_distance_curve().min()),
        "min_distance_expert": float(e_traj.min_distance_curve().min()),
        "max_abs_diff": max_abs_diff(m.traj, m.actions, c_traj, c_actions),
        "max_abs_diff_actions": float(np.max(np.abs(m.actions - c_actions))),
        "latency_ms_per_step_p50": float(np.percentile(ms, 50)),
        "latency_ms_per_step_p99": float(np.percentile(ms, 99)),
        "latency_ms_per_step_mean": float(ms.mean()),
        "inference_ms_p50": float(np.percentile(mi, 50)),
        "topology_ms_p50": float(np.percentile(np.asarray(m.topology_s) * 1e3, 50)),
        "missing_senders": sorted(m.missing),
    }
    if figures:
        png = plot_variance_curves(
            curves,
            cfg.sampling_time_s,
            run_dir / "flocking_mesh_variance.png",
            f"Flocking over the mesh, {cfg.n_robots} robots, {channel.describe()}",
        )
        gif = animate_swarm(
            m.traj.pos[0],
            m.traj.vel[0],
            cfg.comm_radius_m,
            cfg.sampling_time_s,
            run_dir / "flocking_mesh_swarm.gif",
            title="mesh",
        )
        report["png"], report["gif"] = str(png), str(gif)

    (run_dir / "flocking_mesh.json").write_text(json.dumps(report, indent=1, default=float))
    return report


def format_flocking_report(r: dict) -> str:
    return "\n".join(
        [
            f"flocking over the mesh: {r['robots']} robots, {r['steps']} steps, channel {r['channel']} (seed "
            f"{r['channel_seed']})",
            f"  velocity variance  mesh {r['velocity_variance_mesh']:.4f}   centralized "
            f"{r['velocity_variance_centralized']:.4f}"
            f"   expert {r['velocity_variance_expert']:.4f}   (initial {r['velocity_variance_initial']:.4f} m^2/s^2)",
            f"  min distance       mesh {r['min_distance_mesh']:.3f} m   centralized "
            f"{r['min_distance_centralized']:.3f} m"
            f"   expert {r['min_distance_expert']:.3f} m",
            f"  max |mesh - centralized| (positions, velocities, actions) {r['max_abs_diff']:.2e}",
            f"  latency per step p50 {r['latency_ms_per_step_p50']:.1f} ms   p99 {r['latency_ms_per_step_p99']:.1f} ms"
            f"   (inference p50 {r['inference_ms_p50']:.1f} ms, topology p50 {r['topology_ms_p50']:.1f} ms)",
            f"  missing senders {r['missing_senders'] or 'none'}",
        ]
        + ([f"  figures {r['png']}, {r['gif']}"] if "png" in r else [])
    )
