"""Measured run: kill -9 of a fraction of the node agents during `mesh infer` on a local mesh.

    python deploy/dead_nodes_run.py [--run runs/demo-quick] [--samples 400] [--kill 10] [--at 100] [--out FILE]

Starts ``airgnn-mesh mesh up --run RUN`` (training the demo model first if RUN has none, as
``make demo`` does), takes ``mesh status --json``, then runs the test set one sample per
inference through the same evaluation as ``mesh infer`` (``run_test_set``: every inference
judged per round against the centralized model) and, once inference ``--at`` is judged, kills
``--kill`` node agents with SIGKILL. Prints (and with ``--out`` writes) one JSON object: the
status before, the killed nodes, the report (verdict counts, the inferences that failed
cleanly, ``max_abs_diff`` over the correct ones) and the status after. The mesh is stopped
with SIGTERM at the end, also on errors.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

from airgnn_mesh.checkpoint import CHECKPOINT_NAME, load_checkpoint
from airgnn_mesh.mesh.apps.evaluate import run_test_set
from airgnn_mesh.mesh.apps.infer import load_test_set
from airgnn_mesh.mesh.deploy.proc_output import output_lines, wait_line
from airgnn_mesh.mesh.transport.driver import ZenohDriver
from airgnn_mesh.mesh.transport.run_state import read_state
from airgnn_mesh.mesh.transport.runinfo import channel_seed, run_test_channel
from airgnn_mesh.mesh.transport.session import open_client
from airgnn_mesh.mesh.transport.status import MeshObserver
from airgnn_mesh.tasks.source_localization import per_node_accuracy

CLI = [sys.executable, "-m", "airgnn_mesh.cli"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", default="runs/demo-quick")
    ap.add_argument("--samples", type=int, default=400)
    ap.add_argument("--kill", type=int, default=10, help="node agents to kill with -9")
    ap.add_argument("--at", type=int, default=100, help="kill once this inference is judged")
    ap.add_argument("--seed", type=int, default=0, help="which nodes are killed")
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    run = Path(args.run)
    if not (run / CHECKPOINT_NAME).exists():
        train = ["train", "--mode", "airgnn-nocsi", "--preset", "quick", "--seed", "0", "--threads", "1", "--quiet"]
        subprocess.run([*CLI, *train, "--out", str(run)], check=True, timeout=1800)
    up = subprocess.Popen(
        [*CLI, "mesh", "up", "--run", str(run)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        ready = wait_line(output_lines(up), "ready in", 600).strip()
        state = read_state(run)
        ckpt = load_checkpoint(run)
        n = ckpt.graph.n_nodes
        victims = sorted(random.Random(args.seed).sample(range(n), args.kill))
        x, y = load_test_set(ckpt, args.samples)
        # the observer on a session of its own: the driver's holds a liveliness subscriber, and a
        # liveliness query on such a session can lose tokens (docs/zenoh.md)
        with (
            open_client(state["endpoint"], state.get("zenoh_config")) as session,
            open_client(state["endpoint"], state.get("zenoh_config")) as observer_session,
        ):
            observer = MeshObserver(observer_session, state["mesh"], n)
            before = observer.snapshot(args.timeout)
            driver = ZenohDriver(session, state["mesh"], n, ckpt.weights.n_outputs)
            driver.wait_ready(n, args.timeout)

            def kill_at(k: int) -> None:
                if k == args.at:
                    for i in victims:
                        os.kill(state["pids"][f"node-{i}"], signal.SIGKILL)

            report = run_test_set(
                driver,
                ckpt,
                run_test_channel(ckpt),
                channel_seed(ckpt),
                x,
                y,
                batch=1,
                window=2,
                timeout_s=args.timeout,
                base=driver.next_inference(),
                on_inference=kill_at,
                accuracy=per_node_accuracy,
            )
            after = observer.snapshot(args.timeout)
        keep = ("alive_nodes", "not_alive", "weights_versions", "served_weights_version", "rounds_per_s")
        result = {
            "command": "python deploy/dead_nodes_run.py " + " ".join(argv if argv is not None else sys.argv[1:]),
            "mesh_up": ready,
            "status_before": {k: before[k] for k in keep},
            "killed": victims,
            "killed_after_inference": args.at,
            "report": report,
            "status_after": {k: after[k] for k in keep},
        }
        text = json.dumps(result, indent=1, sort_keys=True, default=float)
        print(text)
        if args.out:
            Path(args.out).write_text(text + "\n")
        return 0 if report["verdicts"]["wrong"] == 0 else 1
    finally:
        up.send_signal(signal.SIGTERM)
        try:
            up.wait(timeout=60)
        except subprocess.TimeoutExpired:
            up.kill()


if __name__ == "__main__":
    sys.exit(main())
