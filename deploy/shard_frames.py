"""Measured: frames and CPU per emulator process with 1, 2, ... emulator shards.

    python deploy/shard_frames.py [--nodes 1000] [--nodes-per-process 50] [--emulators 1 2]
                                  [--inferences 20] [--batch 1] [--out FILE]

Builds the bench's untrained quick-architecture model (L = 2, K = 5, F = 32, float64, Rayleigh
fading without CSI at 40 dB) on an N-node SBM graph scaled to mean degree 20
(``airgnn_mesh.mesh.apps.bench._sbm_graph``), then for each E launches the mesh with E
emulator shards and node hosts of K nodes, runs ``--inferences`` inferences of ``--batch``
samples after 3 warm-ups, and reports per E: per shard the frames it handled and published
per round (``frames_in`` / ``frames_out`` of its stats: tx of its own nodes and its peers'
bundles in; rx and its own bundle out), its CPU time per round (psutil, user + system, over
the measured inferences), the median latency, and the largest difference to the centralized
model. One JSON object on stdout (and in ``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

from airgnn_mesh.checkpoint import load_checkpoint, save_checkpoint
from airgnn_mesh.mesh.apps.bench import _bench_run_dir, _sbm_graph
from airgnn_mesh.mesh.apps.reference import CentralizedReference
from airgnn_mesh.mesh.deploy.launch import launch
from airgnn_mesh.mesh.deploy.procs import MeshSpec
from airgnn_mesh.mesh.transport.runinfo import channel_seed, run_test_channel

WARM = 3


def run_dir_of(root: Path, n: int) -> Path:
    """The bench model on an n-node SBM graph of mean degree about 20."""
    d = _bench_run_dir(root, n)
    ckpt = load_checkpoint(d)
    save_checkpoint(d / "model.npz", ckpt.config, _sbm_graph(n, mean_degree=20), ckpt.weights)
    return d


def cpu_s(pid: int) -> float:
    t = psutil.Process(pid).cpu_times()
    return t.user + t.system


def measure(run_dir: Path, n: int, k: int, e: int, inferences: int, batch: int) -> dict:
    ckpt = load_checkpoint(run_dir)
    ref = CentralizedReference(ckpt.weights, ckpt.graph, run_test_channel(ckpt), channel_seed(ckpt))
    n_rounds = sum(layer.n_shifts for layer in ckpt.weights.layers)
    rng = np.random.default_rng(0)
    spec = MeshSpec(run_dir, n, mesh=f"frames{e}", nodes_per_process=k, emulators=e, rx_timeout_s=60.0)
    with launch(spec, ready_timeout_s=600) as lm:
        names = [spec.emulator_name(s) for s in range(e)]
        pids = {s: lm.procs.procs[name].pid for s, name in enumerate(names)}
        xs = [rng.normal(size=(batch, n, ckpt.weights.n_inputs)) * 0.1 for _ in range(WARM + inferences)]
        for inf in range(WARM):
            lm.driver.infer(inf, xs[inf], timeout_s=60)
        before = {s: cpu_s(pid) for s, pid in pids.items()}
        stats0 = {int(st.get("shard", 0)): st for st in lm.driver.stats() if st.get("role") == "emulator"}
        lat, diff = [], 0.0
        for inf in range(WARM, WARM + inferences):
            t0 = time.perf_counter()
            out, missing = lm.driver.infer(inf, xs[inf], timeout_s=60)
            lat.append(time.perf_counter() - t0)
            assert not missing, missing
            diff = max(diff, float(np.max(np.abs(out - ref.outputs(inf, xs[inf])))))
        rounds = inferences * n_rounds
        cpu = {s: (cpu_s(pid) - before[s]) / rounds * 1e3 for s, pid in pids.items()}
        stats = {int(st.get("shard", 0)): st for st in lm.driver.stats() if st.get("role") == "emulator"}
        shards = [
            {
                "shard": s,
                "nodes": len(stats[s].get("owned", range(n))),
                "frames_in_per_round": (stats[s]["frames_in"] - stats0[s]["frames_in"]) / rounds,
                "frames_out_per_round": (stats[s]["frames_out"] - stats0[s]["frames_out"]) / rounds,
                "cpu_ms_per_round": round(cpu[s], 3),
                # draw + channel (the core's apply_s; its first rounds are not counted)
                "apply_ms_per_round": round((stats[s]["apply_s"] - stats0[s]["apply_s"]) / rounds * 1e3, 3),
            }
            for s in range(e)
        ]
        return {
            "emulators": e,
            "nodes_per_process": k,
            "node_processes": len(lm.procs.node_processes()),
            "ready_seconds": round(lm.ready_s, 2),
            "latency_ms_p50": round(float(np.median(lat)) * 1e3, 2),
            "max_abs_diff": diff,
            "shards": shards,
        }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--nodes", type=int, default=1000)
    p.add_argument("--nodes-per-process", type=int, default=50)
    p.add_argument("--emulators", type=int, nargs="+", default=[1, 2])
    p.add_argument("--inferences", type=int, default=20)
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="airgnn-frames-") as tmp:
        run_dir = run_dir_of(Path(tmp), args.nodes)
        g = load_checkpoint(run_dir).graph
        result = {
            "nodes": args.nodes,
            "edges": int(g.n_edges),
            "batch": args.batch,
            "inferences": args.inferences,
            "runs": [
                measure(run_dir, args.nodes, args.nodes_per_process, e, args.inferences, args.batch)
                for e in args.emulators
            ],
        }
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
