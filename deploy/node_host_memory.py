"""Measured: resident memory of N node agents as N processes against one node host of N nodes.

    python deploy/node_host_memory.py [--nodes 50] [--hosts 1] [--inferences 20] [--out FILE]

Builds the bench's untrained quick-architecture model on an N-node SBM graph
(``airgnn_mesh.mesh.apps.bench``), then for ``--nodes-per-process`` 1 and N / ``--hosts``
launches the mesh, runs ``--inferences`` single-sample inferences (so every node has run its
protocol and holds its buffers), and sums the resident memory of the node-agent processes
(RSS, and PSS: shared pages split among the processes sharing them; psutil); the emulator and
the weights service are reported apart. Prints (and with ``--out``
writes) one JSON object: per K the process count, the RSS sum and RSS per node, the ready
time, and the largest output difference to the centralized model.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import psutil

from airgnn_mesh.checkpoint import load_checkpoint
from airgnn_mesh.mesh.apps.bench import _bench_run_dir
from airgnn_mesh.mesh.apps.reference import CentralizedReference
from airgnn_mesh.mesh.deploy.launch import launch
from airgnn_mesh.mesh.deploy.procs import MeshSpec
from airgnn_mesh.mesh.transport.runinfo import channel_seed, run_test_channel


def rss_mb(pids, kind: str = "rss") -> float:
    """The sum over ``pids`` of their resident memory (``rss``: shared pages counted in every
    process; ``pss``: shared pages split among the processes sharing them), MiB."""
    total = 0
    for pid in pids:
        try:
            p = psutil.Process(pid)
            total += p.memory_info().rss if kind == "rss" else p.memory_full_info().pss
        except psutil.NoSuchProcess:
            pass
    return total / 2**20


def measure(run_dir: Path, n: int, k: int, inferences: int) -> dict:
    ckpt = load_checkpoint(run_dir)
    ref = CentralizedReference(ckpt.weights, ckpt.graph, run_test_channel(ckpt), channel_seed(ckpt))
    rng = np.random.default_rng(0)
    with launch(MeshSpec(run_dir, n, mesh=f"rss{k}", nodes_per_process=k), ready_timeout_s=300) as lm:
        diff = 0.0
        for inf in range(inferences):
            x = rng.normal(size=(1, n, ckpt.weights.n_inputs)) * 0.1
            out, missing = lm.driver.infer(inf, x, timeout_s=60)
            assert not missing, missing
            diff = max(diff, float(np.max(np.abs(out - ref.outputs(inf, x)))))
        groups = lm.procs.node_processes()
        node_pids = [lm.procs.procs[name].pid for name in groups]
        nodes_mb = rss_mb(node_pids)
        return {
            "nodes_per_process": k,
            "node_processes": len(groups),
            "nodes_rss_mb": round(nodes_mb, 1),
            "rss_mb_per_node": round(nodes_mb / n, 2),
            "nodes_pss_mb": round(rss_mb(node_pids, "pss"), 1),
            "emulator_rss_mb": round(rss_mb([lm.procs.procs["emulator"].pid]), 1),
            "weights_rss_mb": round(rss_mb([lm.procs.procs["weights"].pid]), 1),
            "ready_seconds": round(lm.ready_s, 2),
            "max_abs_diff": diff,
        }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--nodes", type=int, default=50)
    p.add_argument("--hosts", type=int, default=1, help="node hosts of the second mesh (N / hosts nodes each)")
    p.add_argument("--inferences", type=int, default=20)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    if args.nodes < 2 or not 1 <= args.hosts <= args.nodes:
        p.error(f"need --nodes >= 2 and 1 <= --hosts <= --nodes, got {args.nodes} and {args.hosts}")
    with tempfile.TemporaryDirectory(prefix="airgnn-rss-") as tmp:
        run_dir = _bench_run_dir(Path(tmp), args.nodes)
        k_host = -(-args.nodes // args.hosts)
        result = {
            "nodes": args.nodes,
            "inferences": args.inferences,
            "runs": [measure(run_dir, args.nodes, k, args.inferences) for k in (1, k_host)],
        }
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
