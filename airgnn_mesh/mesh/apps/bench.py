"""``airgnn-mesh bench mesh``: the mesh against raw Zenoh rounds and the centralized model.

Measured in one run, medians (docs/benchmarks.md):

* ``raw_round_ms[N]``: one synchronized round of N client processes through one relay
  (:mod:`airgnn_mesh.mesh.apps.raw_round`), frames the size of the mesh's single-sample tx frame.
* ``latency_ms[N]``: single-sample inference on an N-node mesh; ``latency_to_raw_ratio[N]`` =
  latency / (L x K raw rounds). Raw rounds and mesh inferences alternate in ``pairs`` blocks
  (the mesh stays up, idle, while a raw block runs); each block gives a ratio of figures
  measured minutes apart at most, and the medians over blocks are reported
  (``latency_to_raw_ratio_blocks`` keeps each block's), so a slower spell of a shared machine
  moves both sides of a ratio rather than one.
* ``samples_per_s`` / ``centralized_samples_per_s`` / ``throughput_ratio`` on the largest N, B
  samples per frame, for ``fading_block`` frame (and ``samples_per_s_by_fading_block``),
  the centralized figure being the float64 torch model in one process on the same keyed draws.
* ``floor_to_raw_ratio[N]``: the real emulator with N nodes that cost nothing
  (:func:`airgnn_mesh.mesh.apps.raw_round.node`; frames as large as the raw round's) against the
  raw round of the same block, median over blocks (``floor_to_raw_ratio_blocks``); the part
  of ``latency_to_raw_ratio`` no node implementation can remove. ``floor_round_ms[N]`` =
  that ratio x ``raw_round_ms[N]``.
* ``ready_seconds`` (spawn to ready, largest N), ``node_rss_mb`` (largest node agent RSS),
  ``emulator_round_ms`` (``apply_round`` at ``emulator_nodes`` nodes, F = 32, B = 1 and 100).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ... import channel as ch
from ... import wire
from ...checkpoint import load_checkpoint, save_checkpoint
from ...config import resolve
from ...graph import Graph, sbm_adjacency
from ...local import ModelWeights
from ..core.emulation import Topology, apply_round
from ..deploy.launch import launch
from ..deploy.procs import MeshProcesses, MeshSpec, free_port, wait_listening
from ..transport.runinfo import channel_seed, run_test_channel
from .flocking_loop import channel_to_dict
from .reference import CentralizedReference


def _sbm_graph(n: int, seed: int = 0, mean_degree: float | None = None):

    communities = 10 if n % 10 == 0 and n >= 20 else 2
    p_in, p_out = 0.8, 0.2
    if mean_degree is not None:  # scale both probabilities to a target mean degree
        scale = mean_degree / (p_in * n / communities + p_out * n * (1 - 1 / communities))
        p_in, p_out = min(1.0, p_in * scale), min(1.0, p_out * scale)
    rng = np.random.default_rng([seed, n])
    adj, _ = sbm_adjacency(rng, n, communities, p_in, p_out)
    return Graph.from_dense(adj, positions=rng.uniform(-5, 5, (n, 2))).normalized()


def _bench_run_dir(root: Path, n: int) -> Path:
    """A checkpoint with the quick preset's architecture (untrained) on an n-node SBM graph."""
    import torch

    from ...filters import AirGNN

    run = resolve(
        "source-localization",
        "airgnn-nocsi",
        preset="quick",
        overrides={"model": {"dtype": "float64"}, "data": {"n_nodes": n, "n_communities": 10 if n % 10 == 0 else 2}},
    )
    torch.manual_seed(0)
    weights = AirGNN(run.model, input_scale=50.0).export_weights()
    d = root / f"n{n}"
    save_checkpoint(d / "model.npz", run.to_dict(), _sbm_graph(n), weights)
    return d


def raw_round_ms(n: int, rounds: int, size: int) -> float:

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    mod = [sys.executable, "-m", "airgnn_mesh.mesh.apps.raw_round"]
    relay = subprocess.Popen(
        mod + ["relay", "--endpoint", ep, "--n", str(n), "--rounds", str(rounds)],
        stdout=subprocess.PIPE,
        text=True,
        process_group=0,
    )
    clients = []
    try:
        wait_listening(port, 30, relay)
        clients = [
            subprocess.Popen(
                mod + ["client", "--endpoint", ep, "--id", str(i), "--rounds", str(rounds), "--size", str(size)],
                process_group=relay.pid,
            )
            for i in range(n)
        ]
        out, _ = relay.communicate(timeout=300)
        return _median_ms(out)
    finally:
        _reap([relay, *clients])


def _median_ms(stdout: str) -> float:
    """The median of the JSON list of seconds on the last line of ``stdout``, in ms."""
    return float(np.median(json.loads(stdout.strip().splitlines()[-1])) * 1e3)


def _reap(procs: list) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()


def floor_round_ms(run_dir: Path, n: int, rounds: int, features: list[int], shifts: int, decode: bool = False) -> float:
    """The round period of the real ``channel_emulator`` with N nodes that cost nothing
    (:func:`airgnn_mesh.mesh.apps.raw_round.node`): what the emulator alone adds to a raw round.
    ``decode``: the nodes also decode each rx and encode the next tx from it (no protocol)."""

    mod = [
        sys.executable,
        "-m",
        "airgnn_mesh.mesh.apps.raw_round",
        "node",
        "--n",
        str(n),
        "--rounds",
        str(rounds),
        "--mesh",
        f"floor{n}",
        "--features",
        ",".join(map(str, features)),
        "--shifts",
        str(shifts),
    ] + (["--decode"] if decode else [])
    with (
        tempfile.TemporaryDirectory(prefix="airgnn-floor-") as logs,
        MeshProcesses(MeshSpec(run_dir, n, mesh=f"floor{n}", roles=("emulator",), log_dir=Path(logs))) as mp,
    ):
        mp.start(timeout_s=30)
        ep = mp.spec.endpoint
        clients = [
            subprocess.Popen(
                mod + ["--endpoint", ep, "--id", str(i)] + (["--report"] if i == 0 else []),
                stdout=subprocess.PIPE if i == 0 else subprocess.DEVNULL,
                text=True,
                process_group=mp.pgid,
            )
            for i in range(n)
        ]
        try:
            out, _ = clients[0].communicate(timeout=300)
            if clients[0].returncode != 0:
                raise RuntimeError(f"floor node 0 exited with {clients[0].returncode}")
            return _median_ms(out)
        finally:
            _reap(clients)


def emulator_round_ms(n: int, f: int = 32, batch: int = 1, repeats: int = 5) -> float:

    g = _sbm_graph(n, mean_degree=20)
    topo = Topology(1, g, ch.ChannelConfig(snr_db=20.0), 0)
    rng = np.random.default_rng(0)
    values = {i: rng.normal(size=(batch, f)) for i in range(n)}
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        apply_round(topo, (r, 0, 0), values, (batch, f))
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def _node_rss_mb(pids) -> float:
    import psutil

    rss = []
    for pid in pids:
        try:
            rss.append(psutil.Process(pid).memory_info().rss / 2**20)
        except psutil.NoSuchProcess:
            pass
    return float(max(rss, default=float("nan")))


def run_bench(
    nodes=(20, 100),
    rounds: int = 200,
    repeats: int = 30,
    batch: int = 500,
    emulator_nodes: int = 1000,
    run_dir: str | None = None,
    throughput_inferences: int = 4,
    pairs: int = 3,
) -> dict:
    """Every figure of the module doc, for each mesh size in ``nodes`` (the largest also gives
    the throughput, readiness and memory figures); ``run_dir``: use its model where its graph
    has the size (else an untrained quick-size model on an SBM graph)."""
    nodes = sorted(set(int(n) for n in nodes))
    res: dict = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores, {platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "raw_round_ms": {},
        "latency_ms": {},
        "latency_to_raw_ratio": {},
        "batch": batch,
    }
    with tempfile.TemporaryDirectory(prefix="airgnn-bench-") as tmp:
        for n in nodes:
            d = (
                Path(run_dir)
                if run_dir and load_checkpoint(run_dir).graph.n_nodes == n
                else _bench_run_dir(Path(tmp), n)
            )
            ckpt = load_checkpoint(d)
            with launch(MeshSpec(d, n, mesh=f"bench{n}", rx_timeout_s=60.0), ready_timeout_s=120) as lm:
                inf = _latency_blocks(res, lm.driver, d, ckpt.weights, n, rounds, repeats, pairs)
                if n == nodes[-1]:
                    res["ready_seconds"] = lm.ready_s
                    res["nodes_throughput"] = n
                    res["node_rss_mb"] = _node_rss_mb(
                        p.pid for name, p in lm.procs.procs.items() if name.startswith("node-")
                    )
                    _throughput(res, lm.driver, ckpt, n, batch, throughput_inferences, base=inf + 10)
    res["emulator_nodes"] = emulator_nodes
    res["emulator_round_ms"] = {
        "B=1": emulator_round_ms(emulator_nodes, 32, 1),
        "B=100": emulator_round_ms(emulator_nodes, 32, 100, repeats=3),
    }
    return res


def _latency_blocks(
    res: dict, drv: Any, d: Path, w: ModelWeights, n: int, rounds: int, repeats: int, pairs: int
) -> int:
    """The latency figures of the running n-node mesh of run ``d`` (weights ``w``) into ``res``; returns the
    next free inference id. Raw rounds and mesh inferences alternate in ``pairs`` blocks, so
    that a slower or faster spell of a shared machine moves both sides of each ratio alike (the
    idle mesh, timers only, stays up while the raw round runs); next to each raw block, the
    floor round of the same size."""
    f_max = max(layer.in_features for layer in w.layers)
    size = len(wire.encode(wire.TxFrame(0, 0, 0, n - 1, 1, np.zeros((1, f_max)))))
    lk = sum(layer.n_shifts for layer in w.layers)
    x1 = np.random.default_rng(0).normal(size=(1, n, 1)) * 0.02
    for r in range(3):  # warm-up
        drv.infer(r, x1, timeout_s=60)
    raws, lats, ratios, floors, inf = [], [], [], [], 3
    per_block = max(1, repeats // pairs)
    air = [layer for layer in w.layers if layer.n_shifts]  # layers that use the air
    for _ in range(pairs):
        raws.append(raw_round_ms(n, rounds, size))
        if air and len({layer.n_shifts for layer in air}) == 1 and "floor_error" not in res:
            # the emulator with nodes that cost nothing, frames as large as the raw
            # round's, next to it: what the emulator's work adds to a raw round
            try:
                floors.append(floor_round_ms(d, n, rounds, [f_max] * len(air), air[0].n_shifts) / raws[-1])
            except Exception as exc:  # noqa: BLE001 - a reference figure: keep the others
                res["floor_error"] = f"{type(exc).__name__}: {exc}"
        block = []
        for _ in range(per_block):
            t0 = time.perf_counter()
            drv.infer(inf, x1, timeout_s=60)
            block.append(time.perf_counter() - t0)
            inf += 1
        lats.append(float(np.median(block) * 1e3))
        ratios.append(lats[-1] / (lk * raws[-1]))
    res["raw_round_ms"][n] = float(np.median(raws))
    if floors:
        res.setdefault("floor_to_raw_ratio", {})[n] = float(np.median(floors))
        res.setdefault("floor_to_raw_ratio_blocks", {})[n] = floors
        res.setdefault("floor_round_ms", {})[n] = float(np.median(floors)) * res["raw_round_ms"][n]
    res["latency_ms"][n] = float(np.median(lats))
    res["latency_to_raw_ratio"][n] = float(np.median(ratios))
    res.setdefault("latency_to_raw_ratio_blocks", {})[n] = ratios
    emu = next((st for st in drv.stats() if st.get("role") == "emulator"), None)
    if emu and emu.get("rounds"):  # where a single-sample round's time goes (means)
        res.setdefault("emulator_live_ms_per_round", {})[n] = {
            "collect": 1e3 * emu["collect_s"] / max(1, emu["rounds"] - 3),
            "apply": 1e3 * emu["apply_s"] / max(1, emu["rounds"] - 3),
        }
    res.setdefault("rounds_per_inference", lk)
    res.setdefault("tx_frame_bytes", {})[n] = size
    return inf


def _throughput(res: dict, drv: Any, ckpt: Any, n: int, batch: int, throughput_inferences: int, base: int) -> None:
    """Samples per second of the running mesh on B-sample frames, per ``fading_block``, against
    the centralized model in one process on the same keyed draws, into ``res`` (an error is
    reported as ``throughput_error``, the figures measured so far kept)."""
    try:
        xb = np.random.default_rng(1).normal(size=(batch, n, 1)) * 0.02
        sps, cen = {}, {}
        version = 2
        for block in ch.FADING_BLOCKS:
            chan = dataclasses.replace(run_test_channel(ckpt), fading_block=block)
            drv.set_topology(
                wire.TopologyFrame(version, ckpt.graph.to_arrays(), channel_to_dict(chan), channel_seed(ckpt))
            )
            version += 1
            jobs = [(base + j, xb) for j in range(throughput_inferences)]
            base += throughput_inferences
            t0 = time.perf_counter()
            for _ in drv.run(jobs, window=2, timeout_s=120):
                pass
            sps[block] = batch * throughput_inferences / (time.perf_counter() - t0)
            ref = CentralizedReference(ckpt.weights, ckpt.graph, chan, channel_seed(ckpt))
            t0 = time.perf_counter()
            for inf, xx in jobs[:2]:
                ref.outputs(inf, xx)
            cen[block] = batch * 2 / (time.perf_counter() - t0)
        res["samples_per_s_by_fading_block"] = sps
        res["centralized_samples_per_s_by_fading_block"] = cen
        res["samples_per_s"] = sps["frame"]
        res["centralized_samples_per_s"] = cen["frame"]
        res["throughput_ratio"] = sps["frame"] / cen["frame"]
        res["throughput_ratio_by_fading_block"] = {b: sps[b] / cen[b] for b in sps}
    except Exception as exc:  # noqa: BLE001 - report what was measured so far
        res["throughput_error"] = f"{type(exc).__name__}: {exc}"


def format_bench(r: dict) -> str:
    lines = [f"bench mesh on {r['machine']} (python {r['python']}); medians"]
    for n in r["latency_ms"]:
        blocks = r.get("latency_to_raw_ratio_blocks", {}).get(n, [])
        lines.append(
            f"  N={n:>4}: raw round {r['raw_round_ms'][n]:.2f} ms x {r['rounds_per_inference']} rounds; "
            f"mesh single-sample latency {r['latency_ms'][n]:.1f} ms (ratio {r['latency_to_raw_ratio'][n]:.2f}"
            + (f", blocks {' '.join(f'{b:.2f}' for b in blocks)})" if blocks else ")")
        )
        if n in r.get("floor_round_ms", {}):
            lines.append(
                "          floor (the real emulator, nodes that cost nothing): "
                f"{r['floor_to_raw_ratio'][n]:.2f} x the raw "
                f"round (blocks {' '.join(f'{b:.2f}' for b in r['floor_to_raw_ratio_blocks'][n])})"
            )
        live = r.get("emulator_live_ms_per_round", {}).get(n)
        if live:
            lines.append(
                f"          emulator per round: first-to-last tx {live['collect']:.2f} ms, draw+apply "
                f"{live['apply']:.2f} ms"
            )
    if "samples_per_s" in r:
        for b, v in r["samples_per_s_by_fading_block"].items():
            c = r["centralized_samples_per_s_by_fading_block"][b]
            lines.append(
                f"  throughput N={r['nodes_throughput']}, B={r['batch']}, fading_block={b}: mesh {v:.0f} samples/s, "
                f"centralized {c:.0f} samples/s (ratio {v / c:.2f})"
            )
    if "ready_seconds" in r:
        lines.append(
            f"  ready {r['ready_seconds']:.1f} s for N={r['nodes_throughput']}; largest node agent RSS "
            f"{r['node_rss_mb']:.1f} MB"
        )
    for key in ("floor_error", "throughput_error"):
        if key in r:
            lines.append(f"  {key.replace('_', ' ')}: {r[key]}")
    lines.append(
        f"  emulator compute per round at {r['emulator_nodes']} nodes, F=32: "
        + ", ".join(f"{k} {v:.1f} ms" for k, v in r["emulator_round_ms"].items())
    )
    return "\n".join(lines)
