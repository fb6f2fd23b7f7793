"""Dead nodes on a real mesh: ``mesh up``, ``kill -9`` node agents, ``mesh infer``, per fraction.

    python deploy/dead_nodes_mesh.py --run runs/plain-s0 [--fractions 0 0.05 0.1 0.2] [--set 0]
        [--seed 0] [--samples M] [--mesh NAME] [--out FILE.json]

Brings up one local mesh of every node of the run (``airgnn-mesh mesh up``), then for each
fraction in increasing order kills (SIGKILL) the node agents of dead set ``--set`` of
``airgnn_mesh.dead_nodes.dead_set`` (the sets of one index are nested, so each fraction
only kills more agents), waits until ``mesh up`` reports them exited and runs ``airgnn-mesh
mesh infer --nodes <survivors> --json``. Each row gives the mesh's accuracy over the
surviving nodes, the centralized model's on the mesh's own keyed channel draws with the
senders the mesh reported missing silenced, their largest output difference, whether the
missing senders are exactly the killed ones, and ``airgnn-mesh evaluate-dead-nodes``'s accuracy of
the same dead set on the run's test draws (other channel draws: close, not equal). The mesh
is stopped (SIGTERM, then SIGKILL of its process group) whatever happens.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import queue
import signal
import subprocess
import sys
from pathlib import Path

from airgnn_mesh.checkpoint import load_checkpoint
from airgnn_mesh.dead_nodes import dead_set
from airgnn_mesh.mesh.deploy.proc_output import output_lines, wait_line
from airgnn_mesh.mesh.transport.run_state import read_state
from airgnn_mesh.training.evaluate import DEFAULT_FRACTIONS, evaluate_dead_nodes

CLI = [sys.executable, "-m", "airgnn_mesh.cli"]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="source-localization run directory")
    p.add_argument("--fractions", type=float, nargs="+", default=list(DEFAULT_FRACTIONS), help="dead fractions")
    p.add_argument("--set", dest="index", type=int, default=0, help="index of the dead set (default 0)")
    p.add_argument("--seed", type=int, default=0, help="seed of the dead sets (default 0, as evaluate-dead-nodes)")
    p.add_argument("--samples", type=int, default=None, help="test samples per inference run (default: all)")
    p.add_argument("--mesh", default="dead-nodes", help="mesh name (default dead-nodes)")
    p.add_argument("--ready-timeout", type=float, default=180.0, help="seconds for the mesh to come up")
    p.add_argument("--out", default=None, help="also write the rows as JSON here")
    return p.parse_args(argv)


def wait_for(lines: queue.Queue, done, timeout_s: float, what: str) -> None:
    """Read ``mesh up``'s lines (echoed to stderr) until ``done(line)``; RuntimeError naming
    ``what`` after ``timeout_s`` or when it exits."""
    try:
        wait_line(lines, done, timeout_s, on_line=lambda line: sys.stderr.write(f"  [mesh up] {line}"))
    except (TimeoutError, EOFError) as exc:
        raise RuntimeError(f"no {what}: {exc}") from None


def exits_reported(reported: set, expected: set):
    """A ``done`` for :func:`wait_for`: adds the names of ``node agents exited: [...]`` lines to
    ``reported``, true once every name in ``expected`` is there."""

    def done(line: str) -> bool:
        if "node agents exited:" in line:
            reported.update(ast.literal_eval(line.split("node agents exited:", 1)[1].strip()))
        return expected <= reported

    return done


def mesh_infer(run: str, survivors: int, samples: int | None) -> dict:
    cmd = [*CLI, "mesh", "infer", "--run", run, "--nodes", str(survivors), "--json", "--timeout", "60"]
    if samples is not None:
        cmd += ["--samples", str(samples)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    if done.returncode != 0:
        raise RuntimeError(f"mesh infer failed ({done.returncode}): {done.stderr.strip()}")
    return json.loads(done.stdout)


def stop(up: subprocess.Popen) -> None:
    """SIGTERM the ``mesh up`` supervisor (it stops its children), SIGKILL its group if it hangs."""
    if up.poll() is None:
        up.send_signal(signal.SIGTERM)
        try:
            up.wait(timeout=60)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(up.pid, signal.SIGKILL)  # the group of this supervisor only (process_group=0)
    except ProcessLookupError:
        pass
    up.wait(timeout=10)


def measure(args: argparse.Namespace) -> list[dict]:
    n = load_checkpoint(args.run).graph.n_nodes
    fractions = sorted(args.fractions)
    central = evaluate_dead_nodes(args.run, fractions, n_sets=args.index + 1, seed=args.seed)
    up = subprocess.Popen(
        [*CLI, "mesh", "up", "--run", args.run, "--mesh", args.mesh, "--ready-timeout", str(args.ready_timeout)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        process_group=0,
    )
    rows, killed, reported = [], set(), set()
    try:
        lines = output_lines(up)
        wait_for(lines, lambda line: "ready in" in line, args.ready_timeout + 30, "'ready in'")
        pids = read_state(args.run)["pids"]
        for fraction, row in zip(fractions, central["rows"]):
            dead = dead_set(n, fraction, args.seed, args.index)
            for i in sorted(set(dead) - killed):
                os.kill(pids[f"node-{i}"], signal.SIGKILL)
            killed |= set(dead)
            expected = {f"node-{i}" for i in killed}
            if not expected <= reported:
                wait_for(lines, exits_reported(reported, expected), 30, f"exit reports of {sorted(expected)}")
            report = mesh_infer(args.run, n - len(killed), args.samples)
            set_index = args.index if row["n_dead"] else 0
            rows.append(
                {
                    "fraction": fraction,
                    "dead": dead,
                    "missing_senders": report["missing_senders"],
                    "missing_is_dead_set": report["missing_senders"] == dead,
                    "nodes_counted": report["nodes"],
                    "samples": report["samples"],
                    "accuracy_mesh": report["accuracy_mesh"],
                    "accuracy_centralized_mesh_draws": report["accuracy_centralized"],
                    "max_abs_diff": report["max_abs_diff"],
                    "accuracy_centralized_test_draws": row["accuracies"][set_index],
                    "inferences": report["inferences"],
                }
            )
            r = rows[-1]
            print(
                f"dead {fraction:g} ({len(dead)} nodes): mesh {r['accuracy_mesh']:.4f}  centralized (mesh draws) "
                f"{r['accuracy_centralized_mesh_draws']:.4f}  max |diff| {r['max_abs_diff']:.3g}  missing == dead "
                f"{r['missing_is_dead_set']}  evaluate-dead-nodes (test draws) "
                f"{r['accuracy_centralized_test_draws']:.4f}",
                flush=True,
            )
    finally:
        stop(up)
    return rows


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    rows = measure(args)
    if args.out:
        Path(args.out).write_text(json.dumps({"run": args.run, "set": args.index, "seed": args.seed, "rows": rows}))
    return 0 if all(r["missing_is_dead_set"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
