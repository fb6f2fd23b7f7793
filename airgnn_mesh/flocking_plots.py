"""Flocking pictures: velocity variance over time (PNG) and an animation of the swarm (GIF).

``write_flocking_figures(out_dir, runs)`` rolls out, from the same test initial states, the
expert and each labelled trained run under its channel (per-step draws from a seeded
generator), and writes next to the results:

* ``flocking_variance.png``: mean over the test trajectories of ``sigma^2(t)`` (definition in
  :mod:`airgnn_mesh.tasks.flocking`) against time, log scale, one line per controller;
* ``flocking_swarm.gif``: the first test trajectory of one controller (robots, velocity
  arrows, communication links).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .checkpoint import load_checkpoint
from .config import RunConfig, channels_for_mode
from .tasks import flocking as fl


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_variance_curves(curves: dict[str, np.ndarray], dt_s: float, path: Path, title: str = "") -> Path:
    """One line per label: ``curves[label]`` (T+1,) m^2/s^2 against t = k * dt_s (s)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for label, c in curves.items():
        c = np.asarray(c)
        ax.semilogy(np.arange(c.shape[0]) * dt_s, c, label=label, lw=1.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("velocity variance (m$^2$/s$^2$)")
    ax.set_title(title or "Flocking: velocity variance over time")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def animate_swarm(
    pos: np.ndarray, vel: np.ndarray, comm_radius_m: float, dt_s: float, path: Path, every: int = 2, title: str = ""
) -> Path:
    """GIF of one trajectory: ``pos``, ``vel`` (T+1, N, 2); a frame every ``every`` steps."""
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.collections import LineCollection

    frames = list(range(0, pos.shape[0], every))
    fig, ax = plt.subplots(figsize=(4.5, 4.5), dpi=70)
    pad = 1.0
    ax.set_xlim(pos[..., 0].min() - pad, pos[..., 0].max() + pad)
    ax.set_ylim(pos[..., 1].min() - pad, pos[..., 1].max() + pad)
    ax.set_aspect("equal")
    links = LineCollection([], colors="0.8", linewidths=0.5)
    ax.add_collection(links)
    dots = ax.scatter(pos[0, :, 0], pos[0, :, 1], s=12, c="tab:blue", zorder=3)
    arrows = ax.quiver(
        pos[0, :, 0],
        pos[0, :, 1],
        vel[0, :, 0],
        vel[0, :, 1],
        angles="xy",
        scale_units="xy",
        scale=4.0,
        width=0.004,
        color="tab:red",
        zorder=4,
    )
    label = ax.set_title("", fontsize=8)

    def update(k: int):
        p, v = pos[k], vel[k]
        d = p[:, None, :] - p[None, :, :]
        i, j = np.nonzero(np.triu((d * d).sum(-1) < comm_radius_m**2, 1))
        links.set_segments(np.stack([p[i], p[j]], 1))
        dots.set_offsets(p)
        arrows.set_offsets(p)
        arrows.set_UVC(v[:, 0], v[:, 1])
        dev = v - v.mean(0)
        label.set_text(f"{title} t = {k * dt_s:.2f} s, var = {(dev * dev).sum(1).mean():.3f}")
        return dots, arrows, links, label

    anim = FuncAnimation(fig, update, frames=frames, blit=False)
    path = Path(path)
    anim.save(path, writer=PillowWriter(fps=12))
    plt.close(fig)
    return path


def write_flocking_figures(
    out_dir: Path,
    runs: dict[str, tuple[Path, dict]],
    n_traj: int = 5,
    gif_label: str | None = None,
    draw_seed: int = 12345,
) -> dict[str, Any]:
    """Roll out each ``runs[label] = (run_dir, overrides)`` and the expert; write PNG and GIF.

    ``overrides`` as for :func:`airgnn_mesh.training.flocking.evaluate_flocking` (e.g.
    ``{"mode": "gnn-air", "channel": {"beta": 1.5}}``). All runs must share the data config
    and seed (same test states). Returns the paths and each label's mean velocity variance.
    """
    import torch

    from .filters import model_from_weights
    from .flocking_control import model_controller

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    curves: dict[str, np.ndarray] = {}
    trajs = {}
    dcfg = None
    for label, (run_dir, overrides) in runs.items():
        ck = load_checkpoint(run_dir)
        cfg = RunConfig.from_dict(ck.config).with_overrides(overrides or {})
        dcfg = cfg.data
        _, test_ch = channels_for_mode(cfg)
        pos0, vel0 = fl.split_initial_states(dcfg, cfg.seed, "test")
        model = model_from_weights(cfg.model, ck.weights)
        gen = torch.Generator().manual_seed(draw_seed)
        t = fl.rollout(model_controller(model, dcfg, test_ch, gen), pos0[:n_traj], vel0[:n_traj], dcfg)
        trajs[label] = t
        curves[label] = t.velocity_variance_curve().mean(0)
    expert = fl.rollout(fl.expert_controller(dcfg), pos0[:n_traj], vel0[:n_traj], dcfg)
    trajs = {"expert": expert, **trajs}
    curves = {"expert": expert.velocity_variance_curve().mean(0), **curves}
    png = plot_variance_curves(
        curves,
        dcfg.sampling_time_s,
        out_dir / "flocking_variance.png",
        f"Flocking, {dcfg.n_robots} robots, mean of {n_traj} test trajectories",
    )
    gif_label = gif_label or list(runs)[-1]
    g = trajs[gif_label]
    gif = animate_swarm(
        g.pos[0], g.vel[0], dcfg.comm_radius_m, dcfg.sampling_time_s, out_dir / "flocking_swarm.gif", title=gif_label
    )
    return {"png": str(png), "gif": str(gif), "velocity_variance": {k: float(np.mean(c)) for k, c in curves.items()}}
