"""``airgnn-mesh demo flocking``: a trained flocking run in closed loop over the Zenoh mesh.

From the first initial state of the run's test split (:func:`airgnn_mesh.tasks.flocking.split_initial_states`),
with ``n_robots`` robots of the run's world and its test channel and seed, three rollouts: over
the mesh (:func:`airgnn_mesh.mesh.apps.flocking_loop.mesh_rollout`, every acceleration
computed by the node agents), the centralized float64 model on the same keyed draws, and the
expert. Writes ``flocking_mesh.json`` and, with ``figures``, ``flocking_mesh_variance.png``
(velocity variance over time, m^2/s^2) and ``flocking_mesh_swarm.gif`` into the run directory.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from ...checkpoint import load_checkpoint
from ...config import RunConfig
from ...flocking_plots import animate_swarm, plot_variance_curves
from ...local import ModelWeights
from ...tasks import flocking as fl
from ..transport.runinfo import channel_seed, run_test_channel
from .flocking_loop import (
    MeshRollout,
    centralized_rollout,
    expert_rollout,
    max_abs_diff,
    mesh_rollout,
    zenoh_flocking_mesh,
)


@dataclasses.dataclass(frozen=True)
class FlockingDemo:
    """What the three rollouts of the demo share: the world, its first test state, the channel."""

    run_dir: Path
    run: RunConfig
    weights: ModelWeights  # the run's trained weights (what the node agents are served too)
    cfg: fl.FlockingConfig  # the run's world with the demo's number of robots
    steps: int
    state0: fl.FlockState
    channel: Any  # ChannelConfig: the run's test channel
    seed: int  # the channel seed: keys every round's draws


def demo_setup(run_dir: Path, n_robots: int | None = None, n_steps: int | None = None) -> FlockingDemo:
    """The demo of flocking run ``run_dir`` (ValueError when the run is not a flocking one)."""
    run_dir = Path(run_dir)
    ckpt = load_checkpoint(run_dir)
    rcfg = RunConfig.from_dict(ckpt.config)
    if rcfg.task != "flocking":
        raise ValueError(f"{run_dir} holds a {rcfg.task} model, not a flocking one")
    cfg = dataclasses.replace(rcfg.data, n_robots=int(n_robots or rcfg.data.n_robots))
    pos0, vel0 = fl.split_initial_states(cfg, rcfg.seed, "test", 1)
    return FlockingDemo(
        run_dir,
        rcfg,
        ckpt.weights,
        cfg,
        int(n_steps or rcfg.data.n_steps),
        fl.FlockState(pos0[0], vel0[0], 0),
        run_test_channel(ckpt),
        channel_seed(ckpt),
    )


def run_flocking_demo(
    run_dir: Path,
    n_robots: int | None = None,
    n_steps: int | None = None,
    mesh: str = "flocking",
    timeout_s: float = 60.0,
    figures: bool = True,
    log: Any = None,
) -> dict:
    """Mesh rollout vs centralized rollout (same keyed draws) vs expert, from one test state;
    returns the report (also written as ``flocking_mesh.json``). ``log``: progress lines."""

    def say(msg: str) -> None:
        if log is not None:
            print(msg, file=log, flush=True)

    demo = demo_setup(run_dir, n_robots, n_steps)
    cfg = demo.cfg
    with zenoh_flocking_mesh(demo.run_dir, cfg.n_robots, mesh, timeout_s) as (transport, ready, _):
        say(f"mesh up: {cfg.n_robots} node agents + channel emulator + weights service in {ready:.1f} s")
        m = mesh_rollout(transport, cfg, demo.state0, demo.steps, demo.channel, demo.seed)
    say("mesh shut down")
    c_traj, c_actions = centralized_rollout(demo.weights, cfg, demo.state0, demo.steps, demo.channel, demo.seed)
    e_traj = expert_rollout(cfg, demo.state0, demo.steps)
    curves = {
        "expert": e_traj.velocity_variance_curve()[0],
        "centralized": c_traj.velocity_variance_curve()[0],
        "mesh": m.traj.velocity_variance_curve()[0],
    }
    report = demo_report(demo, m, (c_traj, c_actions), e_traj, curves, ready)
    if figures:
        report["png"], report["gif"] = write_demo_figures(demo, m, curves)
    (demo.run_dir / "flocking_mesh.json").write_text(json.dumps(report, indent=1, default=float))
    return report


def demo_report(
    demo: FlockingDemo,
    m: MeshRollout,
    centralized: tuple[fl.Trajectories, np.ndarray],
    expert: fl.Trajectories,
    curves: dict[str, np.ndarray],
    ready_s: float,
) -> dict:
    """The demo's figures: velocity variance (m^2/s^2) and minimum distance (m) of each rollout,
    the largest mesh - centralized difference, latency per step (ms)."""
    c_traj, c_actions = centralized
    ms = np.asarray(m.step_s) * 1e3
    mi = np.asarray(m.infer_s) * 1e3
    return {
        "robots": demo.cfg.n_robots,
        "steps": demo.steps,
        "channel": demo.channel.describe(),
        "channel_seed": demo.seed,
        "mode": demo.run.mode,
        "run": str(demo.run_dir),
        "ready_seconds": ready_s,
        "velocity_variance_mesh": float(curves["mesh"].mean()),
        "velocity_variance_centralized": float(curves["centralized"].mean()),
        "velocity_variance_expert": float(curves["expert"].mean()),
        "velocity_variance_final_mesh": float(curves["mesh"][-1]),
        "velocity_variance_final_centralized": float(curves["centralized"][-1]),
        "velocity_variance_final_expert": float(curves["expert"][-1]),
        "velocity_variance_initial": float(curves["expert"][0]),
        "min_distance_mesh": float(m.traj.min_distance_curve().min()),
        "min_distance_centralized": float(c_traj.min_distance_curve().min()),
        "min_distance_expert": float(expert.min_distance_curve().min()),
        "max_abs_diff": max_abs_diff(m.traj, m.actions, c_traj, c_actions),
        "max_abs_diff_actions": float(np.max(np.abs(m.actions - c_actions))),
        "latency_ms_per_step_p50": float(np.percentile(ms, 50)),
        "latency_ms_per_step_p99": float(np.percentile(ms, 99)),
        "latency_ms_per_step_mean": float(ms.mean()),
        "inference_ms_p50": float(np.percentile(mi, 50)),
        "topology_ms_p50": float(np.percentile(np.asarray(m.topology_s) * 1e3, 50)),
        "missing_senders": sorted(m.missing),
    }


def write_demo_figures(demo: FlockingDemo, m: MeshRollout, curves: dict[str, np.ndarray]) -> tuple[str, str]:
    """``flocking_mesh_variance.png`` (the three variance curves) and ``flocking_mesh_swarm.gif``
    (the mesh's swarm) in the run directory; returns their paths."""
    cfg = demo.cfg
    png = plot_variance_curves(
        curves,
        cfg.sampling_time_s,
        demo.run_dir / "flocking_mesh_variance.png",
        f"Flocking over the mesh, {cfg.n_robots} robots, {demo.channel.describe()}",
    )
    gif = animate_swarm(
        m.traj.pos[0],
        m.traj.vel[0],
        cfg.comm_radius_m,
        cfg.sampling_time_s,
        demo.run_dir / "flocking_mesh_swarm.gif",
        title="mesh",
    )
    return str(png), str(gif)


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
