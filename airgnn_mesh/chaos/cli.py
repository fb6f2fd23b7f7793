"""``airgnn-mesh chaos [--run DIR] [--nodes 50] [--json]``: the fault scenarios, checked.

Registered by ``airgnn_mesh.cli``. Exits 0 when no inference was wrong or hung, 1 otherwise.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from ..checkpoint import load_checkpoint
from ..mesh.apps.bench import _bench_run_dir
from .scenarios import SCENARIOS, ChaosMesh, run_scenarios


def register(sub: Any) -> None:
    p = sub.add_parser("chaos", help="drive a local mesh through fault scenarios; check every inference")
    p.add_argument("--run", default=None, help="run directory (default: an untrained model on a --nodes SBM graph)")
    p.add_argument("--nodes", type=int, default=50, help="mesh size (the run's graph size when --run is given)")
    p.add_argument("--inferences", type=int, default=24, help="inferences per scenario (>= 6)")
    p.add_argument("--scenarios", default=",".join(SCENARIOS), help=f"comma list of: {', '.join(SCENARIOS)}")
    p.add_argument("--batch", type=int, default=1, help="samples per inference")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault schedule and the inputs")
    p.add_argument(
        "--nodes-per-process",
        type=int,
        default=1,
        metavar="K",
        help="node hosts of up to K nodes per process (a fault aimed at a node then hits its host; default 1)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_chaos)


def _parse_scenarios(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in names if s not in SCENARIOS]
    if bad or not names:
        raise ValueError(f"--scenarios: unknown {', '.join(bad) or '(none given)'}; choose from {', '.join(SCENARIOS)}")
    return names


def cmd_chaos(args: Any) -> int:

    names = _parse_scenarios(args.scenarios)
    if args.inferences < 6:
        raise ValueError(f"--inferences must be >= 6, got {args.inferences}")
    if args.batch < 1:
        raise ValueError(f"--batch must be >= 1, got {args.batch}")
    if args.nodes_per_process < 1:
        raise ValueError(f"--nodes-per-process must be >= 1, got {args.nodes_per_process}")
    with tempfile.TemporaryDirectory(prefix="airgnn-chaos-") as tmp:
        if args.run is None:
            if not 2 <= args.nodes <= 1000:
                raise ValueError(f"--nodes must be in 2..1000, got {args.nodes}")
            run_dir = _bench_run_dir(Path(tmp), args.nodes)
        else:
            run_dir = Path(args.run)
            n_graph = load_checkpoint(run_dir).graph.n_nodes  # CheckpointError names a bad run
            if args.nodes not in (50, n_graph):
                raise ValueError(f"--nodes {args.nodes} differs from the run's graph ({n_graph} nodes)")
            args.nodes = n_graph
        log = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else (lambda m: print(m, flush=True))
        with ChaosMesh(
            run_dir,
            args.nodes,
            batch=args.batch,
            seed=args.seed,
            log_dir=Path(tmp) / "logs",
            work_dir=Path(tmp),
            nodes_per_process=args.nodes_per_process,
        ) as cm:  # nothing is written into a --run directory
            log(
                f"chaos: {args.nodes}-node mesh ready in {cm.ready_s:.1f} s; {len(names)} scenarios x "
                f"{args.inferences} inferences"
            )
            scenarios = run_scenarios(cm, names, args.inferences, progress=log)
    keys = ("attempted", "correct", "failed_clean", "wrong", "hung", "frames_rejected")
    total = {k: sum(s[k] for s in scenarios.values()) for k in keys}
    errors = {n: s["notes"]["error"] for n, s in scenarios.items() if "error" in s["notes"]}
    report = {
        "nodes": args.nodes,
        "inferences_per_scenario": args.inferences,
        "batch": args.batch,
        "seed": args.seed,
        "nodes_per_process": args.nodes_per_process,
        "scenarios": scenarios,
        "total": total,
        "scenario_errors": errors,
    }
    if args.json:
        print(json.dumps(report, indent=1, sort_keys=True, default=str))
    else:
        print(
            f"total: {total['attempted']} attempted, {total['correct']} correct, {total['failed_clean']} "
            "failed cleanly, "
            f"{total['wrong']} wrong, {total['hung']} hung, {total['frames_rejected']} frames rejected"
        )
        for name, err in errors.items():
            print(f"scenario {name} could not finish its script: {err}")
    return 0 if total["wrong"] == 0 and total["hung"] == 0 and not errors else 1
