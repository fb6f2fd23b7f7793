"""Multi-robot flocking (paper Sec. VII-B; Tolstaya et al. 2020, "Learning decentralized
controllers for robot swarms with graph neural networks", CoRL 2019 / PMLR 100).

World (double integrator, sampling time ``Ts``; units m, s)
--------------------------------------------------------
Robot i has position ``r_i`` (m) and velocity ``v_i`` (m/s) in the plane. With the commanded
acceleration clipped per component to ``[-a_max, a_max]`` (both signs: a value below
``-a_max`` becomes ``-a_max``), one step is the exact zero-order-hold update

    v_i(t+1) = v_i(t) + Ts u_i(t),        r_i(t+1) = r_i(t) + Ts v_i(t) + Ts^2/2 u_i(t).

Communication graph: directed edges j -> i (both directions) between robots closer than the
communication radius R (1.5 m, paper); it changes as robots move. Shift operator
``S = A / lambda_max(A)`` per time step (``graph_norm = "lambda_max"``) or ``S = A``.

Expert (Tolstaya et al. 2020; the centralized optimum of velocity alignment plus a
collision-avoidance potential ``U(r_ij) = 1/|r_ij|^2 - log |r_ij|^2`` for ``|r_ij| < R_rep``,
constant beyond), with ``r_ij = r_i - r_j`` and ``v_ij = v_i - v_j`` over ALL robots j:

    u_i* = - sum_j v_ij  - sum_{j: |r_ij| < R_rep} grad_{r_i} U(r_ij)
         = - sum_j v_ij  + 2 sum_{j: |r_ij| < R_rep} r_ij (1/|r_ij|^4 + 1/|r_ij|^2),

then clipped to ``[-a_max, a_max]`` per component.

Local features of robot i (Tolstaya et al. 2020), over its neighbours N_i within R:

    x_i = [ sum_{j in N_i} v_ij,  sum_{j in N_i} r_ij / |r_ij|^4,  sum_{j in N_i} r_ij / |r_ij|^2 ]

six numbers in that order: ``[vx, vy, r4x, r4y, r2x, r2y]`` (m/s, m^-3, m^-1). The expert's
local truncation is a linear function of them: ``-x[0:2] + 2 x[2:4] + 2 x[4:6]`` (when
R_rep <= R).

Metrics (exact definitions)
---------------------------
* velocity variance at step t: ``sigma^2(t) = (1/N) sum_i |v_i(t) - vbar(t)|^2`` with
  ``vbar(t) = (1/N) sum_i v_i(t)`` (m^2/s^2; the squared distance from consensus).
  The velocity variance of a trajectory is its mean over the T + 1 states t = 0..T; results
  report its mean over the test trajectories.
* minimum distance: ``min_{t, i != j} |r_i(t) - r_j(t)|`` over a trajectory (m); results
  report the minimum over the test trajectories and the mean of the per-trajectory minima.

numpy only: the controller that runs an AirGNN on these features is
:func:`airgnn_mesh.flocking_control.model_controller`. The world API the mesh's world
simulator needs is :class:`World`: ``features(state)``,
``graph(state)``, ``step(state, accel)``, ``expert(state)``, ``initial_states(rng, m)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..graph import Graph, is_connected, radius_edges

GRAPH_NORMS = ("lambda_max", "none")


@dataclass(frozen=True)
class FlockingConfig:
    """World, expert and dataset of the flocking task (paper Sec. VII-B)."""

    n_robots: int = 50  # paper: 50 robots
    comm_radius_m: float = 1.5  # paper: communication radius r = 1.5 m
    repel_radius_m: float = 1.0  # R_rep of the potential (Tolstaya et al. / alegnn: 1 m); <= comm radius
    sampling_time_s: float = 0.01  # Ts (paper silent; Tolstaya/alegnn use 0.01 s): 100 steps = 1 s
    n_steps: int = 100  # T: steps per trajectory (paper: 100)
    accel_max: float = (
        30.0  # |u| clip per component, m/s^2 (paper silent; alegnn's 10 cannot avoid near-collisions: docs/flocking.md)
    )
    init_vel_max: float = 3.0  # initial velocities uniform in [-3, 3]^2 m/s (paper)
    init_vel_bias_max: float = 3.0  # plus a common bias uniform in [-b, b]^2 (paper silent)
    init_min_dist_m: float = 0.5  # minimum initial inter-robot distance (paper silent; alegnn 0.1; docs/flocking.md)
    init_spacing_m: float = 0.9  # initial square side = spacing * sqrt(N) (6.4 m for 50; keeps the graph connected)
    graph_norm: str = "lambda_max"  # S = A / lambda_max(A) per step (as in Sec. VII-A); "none": S = A
    n_train: int = 400  # trajectories (paper: 450 split 400 / 25 / 25)
    n_val: int = 25
    n_test: int = 25
    normalize_features: bool = True  # per-feature-pair scale 1/rms(train), folded into layer-0 taps
    dagger_rounds: int = (
        0  # DAgger rounds after the initial epochs (0 = behaviour cloning, as the paper; 2 helps: docs)
    )
    dagger_trajectories: int = 50  # learner rollouts added per DAgger round
    dagger_epochs: int = 1  # epochs over the aggregated data after each DAgger round
    eval_trajectories: int = 25  # test trajectories rolled out for the metrics (<= n_test)

    def __post_init__(self) -> None:
        if self.n_robots < 2:
            raise ValueError(f"data.n_robots must be >= 2, got {self.n_robots}")
        for name in (
            "comm_radius_m",
            "repel_radius_m",
            "sampling_time_s",
            "accel_max",
            "init_vel_max",
            "init_spacing_m",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"data.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.init_vel_bias_max >= 0 or not self.init_min_dist_m >= 0:
            raise ValueError("data.init_vel_bias_max and data.init_min_dist_m must be >= 0")
        if self.init_min_dist_m >= self.comm_radius_m:
            raise ValueError(
                f"data.init_min_dist_m={self.init_min_dist_m} must be < comm_radius_m={self.comm_radius_m}"
            )
        if self.n_steps < 1 or min(self.n_train, self.n_val, self.n_test) < 1:
            raise ValueError("data.n_steps, n_train, n_val and n_test must be >= 1")
        if self.graph_norm not in GRAPH_NORMS:
            raise ValueError(f"data.graph_norm must be one of {GRAPH_NORMS}, got {self.graph_norm!r}")
        if self.dagger_rounds < 0 or self.dagger_trajectories < 1 or self.dagger_epochs < 1:
            raise ValueError("data.dagger_rounds must be >= 0, dagger_trajectories and dagger_epochs >= 1")
        if not 1 <= self.eval_trajectories <= self.n_test:
            raise ValueError(f"data.eval_trajectories must be in 1..n_test={self.n_test}, got {self.eval_trajectories}")


# --------------------------------------------------------------------------------------------
# Physics, expert, features (vectorized over any leading dims: (..., N, 2))
# --------------------------------------------------------------------------------------------
def clip_accel(accel: np.ndarray, accel_max: float) -> np.ndarray:
    """Clip every component to ``[-accel_max, accel_max]`` (both signs), same shape."""
    return np.clip(accel, -accel_max, accel_max)


def integrate(
    pos: np.ndarray, vel: np.ndarray, accel: np.ndarray, dt: float, accel_max: float
) -> tuple[np.ndarray, np.ndarray]:
    """One double-integrator step with clipped acceleration (module docstring).

    Shapes: pos, vel, accel (..., N, 2) in m, m/s, m/s^2 -> (pos', vel').
    """
    u = clip_accel(accel, accel_max)
    return pos + dt * vel + 0.5 * dt * dt * u, vel + dt * u


def pairwise(pos: np.ndarray, vel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``r_ij = r_i - r_j``, ``v_ij = v_i - v_j`` (..., N, N, 2) and ``|r_ij|^2`` (..., N, N)."""
    r = pos[..., :, None, :] - pos[..., None, :, :]  # (..., N, N, 2)
    v = vel[..., :, None, :] - vel[..., None, :, :]  # (..., N, N, 2)
    return r, v, (r * r).sum(-1)


def _inverse(d2: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``1/d2`` where ``mask`` (and d2 > 0), else 0."""
    ok = mask & (d2 > 0)
    out = np.zeros_like(d2)
    out[ok] = 1.0 / d2[ok]
    return out


def expert_accel(pos: np.ndarray, vel: np.ndarray, cfg: FlockingConfig) -> np.ndarray:
    """The centralized expert ``u_i*`` (module docstring; Tolstaya et al. 2020), clipped.

    Shapes: pos, vel (..., N, 2) -> (..., N, 2) m/s^2.
    """
    r, v, d2 = pairwise(pos, vel)
    inv = _inverse(d2, d2 < cfg.repel_radius_m**2)  # (..., N, N), 0 on the diagonal
    u = -v.sum(-2) + 2.0 * (r * (inv * inv + inv)[..., None]).sum(-2)  # (..., N, 2)
    return clip_accel(u, cfg.accel_max)


def local_features(pos: np.ndarray, vel: np.ndarray, comm_radius_m: float) -> np.ndarray:
    """The 6 local features of every robot (module docstring; Tolstaya et al. 2020).

    Shapes: pos, vel (..., N, 2) -> (..., N, 6) ``[sum v_ij, sum r_ij/|r_ij|^4, sum r_ij/|r_ij|^2]``.
    """
    r, v, d2 = pairwise(pos, vel)
    near = d2 < comm_radius_m**2
    inv = _inverse(d2, near)  # (..., N, N)
    nb = (near & (d2 > 0))[..., None]
    f_v = (v * nb).sum(-2)
    f_4 = (r * (inv * inv)[..., None]).sum(-2)
    f_2 = (r * inv[..., None]).sum(-2)
    return np.concatenate([f_v, f_4, f_2], axis=-1)


def comm_graph(pos: np.ndarray, cfg: FlockingConfig) -> Graph:
    """Communication graph of one state: edges j -> i for ``|r_ij| < R``; S per ``graph_norm``.

    pos (N, 2) m. Positions are stored in the graph (for path loss, in m).
    """
    s, r = radius_edges(pos, cfg.comm_radius_m)
    g = Graph.from_edges(pos.shape[0], s, r, None, pos)
    if cfg.graph_norm == "lambda_max" and g.n_edges:
        return g.normalized()
    return g


def edge_weights(adjacency: np.ndarray, graph_norm: str) -> np.ndarray:
    """Per-state shift scale ``1/lambda_max(A)`` (or 1), for a stack of symmetric A (M, N, N)."""
    if graph_norm == "none":
        return np.ones(adjacency.shape[0])
    lam = np.abs(np.linalg.eigvalsh(adjacency)).max(-1)  # (M,)
    return np.where(lam > 0, 1.0 / np.where(lam > 0, lam, 1.0), 1.0)


def velocity_variance(vel: np.ndarray) -> np.ndarray:
    """``sigma^2 = (1/N) sum_i |v_i - vbar|^2`` per state: (..., N, 2) -> (...,) m^2/s^2."""
    dev = vel - vel.mean(-2, keepdims=True)
    return (dev * dev).sum(-1).mean(-1)


def min_distance(pos: np.ndarray) -> np.ndarray:
    """``min_{i != j} |r_i - r_j|`` per state: (..., N, 2) -> (...,) m."""
    _, _, d2 = pairwise(pos, pos)
    n = pos.shape[-2]
    d2 = d2 + np.where(np.eye(n, dtype=bool), np.inf, 0.0)
    return np.sqrt(d2.min(-1).min(-1))


# --------------------------------------------------------------------------------------------
# Initial states and the world API
# --------------------------------------------------------------------------------------------
def initial_states(
    rng: np.random.Generator, cfg: FlockingConfig, count: int, max_tries: int = 1000
) -> tuple[np.ndarray, np.ndarray]:
    """``count`` initial states: positions (count, N, 2) m and velocities (count, N, 2) m/s.

    Positions: uniform in a square of side ``init_spacing_m * sqrt(N)``, drawn robot by robot
    with rejection so that every pair is at least ``init_min_dist_m`` apart, redrawn until the
    radius-R graph is connected. Velocities: uniform in ``[-init_vel_max, init_vel_max]^2``
    plus one common bias uniform in ``[-init_vel_bias_max, init_vel_bias_max]^2`` per state.
    """
    n = cfg.n_robots
    side = cfg.init_spacing_m * np.sqrt(n)
    pos = np.empty((count, n, 2))
    for m in range(count):
        for _ in range(max_tries):
            p = np.empty((n, 2))
            k = 0
            tries = 0
            while k < n and tries < 100 * n:
                cand = rng.uniform(-side / 2, side / 2, size=2)
                tries += 1
                if k == 0 or np.min(((p[:k] - cand) ** 2).sum(-1)) >= cfg.init_min_dist_m**2:
                    p[k] = cand
                    k += 1
            if k < n:
                continue
            s, r = radius_edges(p, cfg.comm_radius_m)
            adj = np.zeros((n, n))
            adj[r, s] = 1.0
            if is_connected(adj):
                pos[m] = p
                break
        else:
            raise ValueError(f"no connected initial placement in {max_tries} tries (side {side:.2f} m)")
    vel = rng.uniform(-cfg.init_vel_max, cfg.init_vel_max, size=(count, n, 2))
    bias = rng.uniform(-cfg.init_vel_bias_max, cfg.init_vel_bias_max, size=(count, 1, 2))
    return pos, vel + bias


@dataclass
class FlockState:
    """One swarm state: ``pos`` (N, 2) m, ``vel`` (N, 2) m/s, step index ``t``."""

    pos: np.ndarray
    vel: np.ndarray
    t: int = 0


class World:
    """The flocking world as pure functions of a :class:`FlockState` (no I/O, no RNG inside).

    This is the API the mesh's world simulator drives: each step it publishes
    ``features(state)`` (N, 6) to the robots and ``graph(state)`` as the topology, collects
    the robots' accelerations (N, 2) and calls ``step(state, accel)``.
    """

    def __init__(self, cfg: FlockingConfig) -> None:
        self.cfg = cfg

    def features(self, state: FlockState) -> np.ndarray:
        """(N, 6) local features (module docstring)."""
        return local_features(state.pos, state.vel, self.cfg.comm_radius_m)

    def graph(self, state: FlockState) -> Graph:
        """The communication graph of the state (changes as robots move)."""
        return comm_graph(state.pos, self.cfg)

    def expert(self, state: FlockState) -> np.ndarray:
        """(N, 2) expert acceleration, clipped."""
        return expert_accel(state.pos, state.vel, self.cfg)

    def step(self, state: FlockState, accel: np.ndarray) -> FlockState:
        """Integrate one step with the clipped acceleration (N, 2)."""
        pos, vel = integrate(
            state.pos, state.vel, np.asarray(accel, dtype=np.float64), self.cfg.sampling_time_s, self.cfg.accel_max
        )
        return FlockState(pos, vel, state.t + 1)

    def initial_state(self, rng: np.random.Generator) -> FlockState:
        pos, vel = initial_states(rng, self.cfg, 1)
        return FlockState(pos[0], vel[0], 0)


# --------------------------------------------------------------------------------------------
# Rollouts
# --------------------------------------------------------------------------------------------
@dataclass
class Trajectories:
    """M rollouts of T steps: ``pos``, ``vel`` (M, T+1, N, 2); ``accel`` (M, T, N, 2) (clipped)."""

    pos: np.ndarray
    vel: np.ndarray
    accel: np.ndarray

    def velocity_variance_curve(self) -> np.ndarray:
        """(M, T+1) ``sigma^2(t)``."""
        return velocity_variance(self.vel)

    def min_distance_curve(self) -> np.ndarray:
        """(M, T+1) minimum pairwise distance per state."""
        return min_distance(self.pos)

    def metrics(self) -> dict:
        """Velocity variance (mean over t and trajectories), final variance, minimum distances."""
        var = self.velocity_variance_curve()
        dmin = self.min_distance_curve().min(-1)  # (M,)
        return {
            "velocity_variance": float(var.mean()),
            "velocity_variance_std": float(var.mean(-1).std()),  # over trajectories
            "velocity_variance_final": float(var[:, -1].mean()),
            "min_distance": float(dmin.min()),
            "min_distance_mean": float(dmin.mean()),
        }


Controller = Callable[[np.ndarray, np.ndarray, int], np.ndarray]
"""``controller(pos (M, N, 2), vel (M, N, 2), t) -> accel (M, N, 2)`` (clipped by the world)."""


def rollout(
    controller: Controller, pos0: np.ndarray, vel0: np.ndarray, cfg: FlockingConfig, n_steps: int | None = None
) -> Trajectories:
    """Run M swarms from (pos0, vel0) (M, N, 2) for ``n_steps`` (default ``cfg.n_steps``)."""
    t_max = cfg.n_steps if n_steps is None else int(n_steps)
    m, n, _ = pos0.shape
    pos = np.empty((m, t_max + 1, n, 2))
    vel = np.empty((m, t_max + 1, n, 2))
    acc = np.empty((m, t_max, n, 2))
    pos[:, 0], vel[:, 0] = pos0, vel0
    for t in range(t_max):
        u = clip_accel(np.asarray(controller(pos[:, t], vel[:, t], t), dtype=np.float64), cfg.accel_max)
        acc[:, t] = u
        pos[:, t + 1], vel[:, t + 1] = integrate(pos[:, t], vel[:, t], u, cfg.sampling_time_s, cfg.accel_max)
    return Trajectories(pos, vel, acc)


def expert_controller(cfg: FlockingConfig) -> Controller:
    return lambda pos, vel, t: expert_accel(pos, vel, cfg)


def batch_graph(pos: np.ndarray, cfg: FlockingConfig) -> Graph:
    """Disjoint union of the M communication graphs of ``pos`` (M, N, 2) (one group per swarm)."""
    return Graph.disjoint_union([comm_graph(p, cfg) for p in pos])


SPLIT_IDS = {"train": 0, "val": 1, "test": 2, "dagger": 3}  # the data splits' keys in the seed


def split_initial_states(
    cfg: FlockingConfig, seed: int, split: str, count: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Initial states of a split, from ``default_rng([seed, 1, split_id])`` (deterministic)."""
    sizes = {"train": cfg.n_train, "val": cfg.n_val, "test": cfg.n_test}
    count = sizes[split] if count is None else count
    return initial_states(np.random.default_rng([int(seed), 1, SPLIT_IDS[split]]), cfg, count)
