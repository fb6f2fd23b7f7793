"""``airgnn-mesh bench train``: training-step cost by mode, and edge list vs dense AirGSO.

All figures are measured in one process, interleaving the variants inside every repeat so
that machine noise hits them alike; the median over repeats is reported with ratios against
the baseline measured in the same run (ideal step; dense shift).
"""

from __future__ import annotations

import platform
import statistics
import time
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from . import channel as ch
from .config import channels_for_mode, resolve
from .filters import ChannelDraw
from .graph import Graph, sbm_adjacency
from .tasks import source_localization as sl
from .train import build_model, make_generator

MODES = ("ideal", "airgnn-nocsi", "airgnn-csi")


def _time_steps(
    model: Any,
    opt: Any,
    draw: ChannelDraw,
    graph: Graph,
    x: torch.Tensor,
    y: torch.Tensor,
    steps: int,
    batch: int,
    rng: np.random.Generator,
) -> float:
    n = graph.n_nodes
    t0 = time.perf_counter()
    for _ in range(steps):
        idx = torch.as_tensor(rng.integers(0, x.shape[0], size=batch))
        logits = model(x[idx], graph, draw=draw)
        loss = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), y[idx].repeat_interleave(n))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return (time.perf_counter() - t0) / steps


def bench_steps(repeats: int, steps: int) -> dict:
    """Seconds per training step of the paper-size source-localization model, per mode."""
    base = resolve("source-localization", "ideal", "paper", 0)
    data = sl.make_data(base.data, 0)
    x = torch.as_tensor(data.x_train, dtype=torch.float32)
    y = torch.as_tensor(data.y_train)
    setups = {}
    for mode in MODES:
        cfg = resolve("source-localization", mode, "paper", 0)
        model = build_model(cfg.model, 0, data.input_scale())
        opt = torch.optim.Adam(model.parameters(), lr=cfg.train.lr)
        draw = ChannelDraw(channels_for_mode(cfg)[0], make_generator(torch.device("cpu"), 0, 1), False)
        setups[mode] = (model, opt, draw)
    rng = np.random.default_rng(0)
    for model, opt, draw in setups.values():  # warm-up
        _time_steps(model, opt, draw, data.graph, x, y, 2, base.train.batch_size, rng)
    samples: dict[str, list[float]] = {m: [] for m in MODES}
    for _ in range(repeats):
        for mode, (model, opt, draw) in setups.items():
            samples[mode].append(_time_steps(model, opt, draw, data.graph, x, y, steps, base.train.batch_size, rng))
    med = {m: statistics.median(v) for m, v in samples.items()}
    return {
        "step_seconds": med,
        "ratio_to_ideal": {m: med[m] / med["ideal"] for m in MODES},
        "step_seconds_all": samples,
        "graph": {"n_nodes": data.graph.n_nodes, "n_edges": data.graph.n_edges},
        "batch_size": base.train.batch_size,
    }


def _dense_shift(x: torch.Tensor, gain: torch.Tensor, graph: Graph) -> torch.Tensor:
    """Baseline only: the same S_air x with a dense (N, N) matrix (not used by the model)."""
    s_air = torch.zeros((graph.n_nodes, graph.n_nodes), dtype=x.dtype)
    s_air[torch.as_tensor(graph.receivers), torch.as_tensor(graph.senders)] = gain.reshape(-1) * torch.as_tensor(
        graph.weights, dtype=x.dtype
    )
    return torch.einsum("ij,bjf->bif", s_air, x)


def bench_edge_vs_dense(
    n_nodes: int, repeats: int, mean_degree: float = 25.0, batch: int = 50, features: int = 32, shifts: int = 5
) -> dict:
    """K shifts forward + backward over a fresh per-minibatch Rayleigh draw, edge list vs dense.

    Graph: a 10-community SBM whose edge probabilities are scaled to ``mean_degree``
    neighbours per node (the paper's n = 100 graph has about 25).
    """
    rng = np.random.default_rng(1)
    p_out = mean_degree / (0.9 * n_nodes * 1.0 + 0.1 * n_nodes * 4.0)
    p_in = min(1.0, 4.0 * p_out)
    adj, _ = sbm_adjacency(rng, n_nodes, 10, p_in, p_out)
    graph = Graph.from_dense(adj).normalized()
    cfg = ch.ChannelConfig(snr_db=float("inf"))
    gen = torch.Generator().manual_seed(0)
    x0 = torch.randn(batch, n_nodes, features, generator=gen, requires_grad=True)

    def run(shift_fn: Any) -> float:
        t0 = time.perf_counter()
        z = x0
        for _ in range(shifts):
            real = ch.draw_realization_torch(gen, graph, cfg, batch, features, per_sample=False)
            z = shift_fn(z, real)
        z.square().sum().backward()
        return time.perf_counter() - t0

    edge = lambda z, r: ch.apply(z, r, graph)  # noqa: E731
    dense = lambda z, r: _dense_shift(z, r.edge_gain, graph)  # noqa: E731
    run(edge), run(dense)  # warm-up
    t_edge, t_dense = [], []
    for _ in range(repeats):
        t_edge.append(run(edge))
        t_dense.append(run(dense))
    return {
        "n_nodes": n_nodes,
        "n_edges": graph.n_edges,
        "edge_seconds": statistics.median(t_edge),
        "dense_seconds": statistics.median(t_dense),
        "speedup": statistics.median(t_dense) / statistics.median(t_edge),
    }


def run_bench(repeats: int = 5, steps: int = 20, dense_sizes: tuple[int, ...] = (100, 2000)) -> dict:
    if repeats < 1 or steps < 1:
        raise ValueError(f"--repeats and --steps must be >= 1, got {repeats}, {steps}")
    steps_result = bench_steps(repeats, steps)
    dense = {str(n): bench_edge_vs_dense(n, repeats) for n in dense_sizes}
    return {
        **steps_result,
        "edge_vs_dense": dense,
        "edge_vs_dense_speedup": {n: d["speedup"] for n, d in dense.items()},
        "repeats": repeats,
        "steps_per_repeat": steps,
        "environment": {
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "machine": platform.machine(),
            "python": platform.python_version(),
        },
    }


def format_bench(r: dict) -> str:
    lines = [
        f"training step, paper-size source localization (N={r['graph']['n_nodes']}, |E|={r['graph']['n_edges']},"
        f" batch {r['batch_size']}), median of {r['repeats']} x {r['steps_per_repeat']} steps:"
    ]
    for mode, sec in r["step_seconds"].items():
        lines.append(f"  {mode:14s} {sec * 1e3:8.2f} ms/step   x{r['ratio_to_ideal'][mode]:.2f} of ideal")
    lines.append("AirGSO, 5 shifts forward+backward, batch 50, F=32, mean degree 25:")
    for n, d in r["edge_vs_dense"].items():
        lines.append(
            f"  N={n:>5} |E|={d['n_edges']:>7}: edge list {d['edge_seconds'] * 1e3:8.2f} ms, dense "
            f"{d['dense_seconds'] * 1e3:8.2f} ms, edge list x{d['speedup']:.1f} faster"
        )
    lines.append(f"(torch {r['environment']['torch']}, {r['environment']['threads']} threads)")
    return "\n".join(lines)
