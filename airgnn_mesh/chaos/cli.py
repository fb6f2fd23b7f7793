"""``airgnn-mesh chaos [--run DIR] [--nodes 50] [--json]``: the fault scenarios, checked;
``airgnn-mesh soak --minutes M [--nodes N] [--fault-every S] [--json]``: hours under rolling faults.

Registered by ``airgnn_mesh.cli``. ``chaos`` exits 0 when no inference was wrong or hung, 1
otherwise; ``soak`` exits 0 when every target of its report is met
(:mod:`airgnn_mesh.chaos.soak_report`), 1 otherwise.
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
from .soak_faults import KINDS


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
    _register_soak(sub)


def _register_soak(sub: Any) -> None:
    p = sub.add_parser(
        "soak", help="a mesh under continuous inference and a fault every few seconds, for minutes or hours"
    )
    p.add_argument("--minutes", type=float, required=True, help="how long inferences run (fractions allowed)")
    p.add_argument("--nodes", type=int, default=50, help="mesh size (the run's graph size when --run is given)")
    p.add_argument("--run", default=None, help="run directory (default: an untrained model on a --nodes SBM graph)")
    p.add_argument("--fault-every", type=float, default=30.0, help="seconds between faults (0: none; default 30)")
    p.add_argument("--faults", default=",".join(KINDS), help=f"comma list of fault kinds: {', '.join(KINDS)}")
    p.add_argument("--rate", type=float, default=1.0, help="inferences started per second (default 1)")
    p.add_argument("--batch", type=int, default=1, help="samples per inference")
    p.add_argument("--sample-every", type=float, default=60.0, help="seconds between resource samples (default 60)")
    p.add_argument(
        "--warmup-minutes", type=float, default=10.0, help="memory slopes count the samples after this (default 10)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the fault draws and the inputs")
    p.add_argument("--out", default=None, help="also write the JSON report to this file")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_soak)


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


def _check_soak_args(args: Any) -> tuple:
    """The fault kinds of ``--faults``; ValueError naming the first bad flag value."""
    checks = [
        ("--minutes", args.minutes, args.minutes > 0),
        ("--fault-every", args.fault_every, args.fault_every >= 0),
        ("--rate", args.rate, 0 < args.rate <= 100),
        ("--batch", args.batch, args.batch >= 1),
        ("--sample-every", args.sample_every, args.sample_every >= 1),
        ("--warmup-minutes", args.warmup_minutes, args.warmup_minutes >= 0),
    ]
    for flag, value, ok in checks:
        if not ok:
            raise ValueError(f"{flag} out of range, got {value:g}")
    kinds = tuple(k.strip() for k in args.faults.split(",") if k.strip())
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise ValueError(f"--faults: unknown {', '.join(bad) or '(none given)'}; choose from {', '.join(KINDS)}")
    return kinds


def cmd_soak(args: Any) -> int:
    from ..mesh.deploy.launch import stop_on_signals
    from .soak import Soak
    from .soak_report import format_report

    kinds = _check_soak_args(args)
    out = None if args.out is None else Path(args.out)
    if out is not None and not out.parent.is_dir():
        raise ValueError(f"--out {args.out}: no such directory {out.parent}")
    log = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else (lambda m: print(m, flush=True))
    with tempfile.TemporaryDirectory(prefix="airgnn-soak-") as tmp, stop_on_signals() as stop:
        run_dir = _soak_run_dir(args, Path(tmp))
        soak = Soak(
            run_dir,
            args.nodes,
            args.minutes,
            fault_every_s=args.fault_every,
            rate_per_s=args.rate,
            seed=args.seed,
            batch=args.batch,
            sample_every_s=args.sample_every,
            warmup_s=args.warmup_minutes * 60.0,
            kinds=kinds,
            log=log,
            work_dir=Path(tmp),
            stop=stop,
        )
        report = soak.run()  # SIGINT / SIGTERM end it early, with a report of what ran
    if out is not None:
        out.write_text(json.dumps(report, indent=1, sort_keys=True, default=str) + "\n")
    print(json.dumps(report, indent=1, sort_keys=True, default=str) if args.json else format_report(report))
    return 0 if report["targets_met"] else 1


def _soak_run_dir(args: Any, tmp: Path) -> Path:
    """``--run`` (checked), or an untrained model of the quick architecture on a ``--nodes`` SBM graph."""
    if args.run is None:
        if not 2 <= args.nodes <= 1000:
            raise ValueError(f"--nodes must be in 2..1000, got {args.nodes}")
        return _bench_run_dir(tmp, args.nodes)
    n_graph = load_checkpoint(args.run).graph.n_nodes  # CheckpointError names a bad run
    if args.nodes not in (50, n_graph):
        raise ValueError(f"--nodes {args.nodes} differs from the run's graph ({n_graph} nodes)")
    args.nodes = n_graph
    return Path(args.run)
