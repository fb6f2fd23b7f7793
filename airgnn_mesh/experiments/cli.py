"""``airgnn-mesh reproduce [FIGURE ...|all] [--scale S] [--seeds N] [--first-seed S] [--jobs J] --out DIR``
and ``airgnn-mesh reproduce-merge SRC ... --out DIR`` (:mod:`.merge`).

Registered by ``airgnn_mesh.cli``. ``reproduce`` writes per figure ``DIR/<slug>.csv`` (per seed,
mean, std), ``DIR/<slug>.png`` and ``DIR/<slug>.json``, then ``DIR/REPORT.md`` over every figure
in DIR; the unit cache is ``DIR/units/``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from ..config import ConfigError
from . import figures as F
from .bench import register_bench
from .executors import EXECUTORS, RAY_EXTRA, ClusterLost, ray_available
from .merge import merge_dirs
from .plots import write_figure
from .report_md import CALLS_NAME, portable_command, write_report
from .runner import kind_of, prior_seconds, run_sweep
from .tables import collect, summarize
from .units import is_done, read_result


def register(sub: Any, bench_sub: Any) -> None:
    register_bench(bench_sub)
    p = sub.add_parser(
        "reproduce",
        help="run the paper's experiments (Sec. VII): sweeps, figures, REPORT.md",
        description="Reproduce the figures of Sec. VII as cached units; writes CSV + PNG per figure "
        "and DIR/REPORT.md. A rerun skips done units; an interrupted run resumes.",
    )
    p.add_argument(
        "figures",
        nargs="*",
        default=["all"],
        metavar="FIGURE",
        help=f"figures to reproduce: {', '.join(F.FIGURE_NAMES)} (or 1..11), or all (default)",
    )
    p.add_argument(
        "--scale",
        default="quick",
        choices=tuple(F.SCALES),
        help="quick (smoke scale, minutes on a CPU; default), standard (converged trainings, the "
        "committed reference results), long (standard with twice the steps: the check of a "
        "verdict against the training budget), paper (Sec. VII sizes, 10 seeds), tiny (tests only)",
    )
    p.add_argument("--seeds", type=int, default=None, help="number of seeds (default: the scale's)")
    p.add_argument(
        "--first-seed",
        type=int,
        default=0,
        metavar="S",
        help="seeds S..S+N-1 (default 0): later seeds of a figure go to another DIR, joined by reproduce-merge",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="units in flight: worker processes of the local pool, or Ray tasks (default 1)",
    )
    p.add_argument(
        "--executor",
        default="local",
        choices=EXECUTORS,
        help="local: a pool of --jobs processes on this machine (default); ray: every unit a Ray task "
        f"(one CPU, one GPU with --device cuda) on a Ray cluster (needs {RAY_EXTRA})",
    )
    p.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="with --executor ray: the cluster to join (auto, or HOST:PORT of the head); default: "
        "start a local Ray instance of --jobs CPUs",
    )
    p.add_argument(
        "--variant",
        default=F.DEFAULT_VARIANT,
        choices=tuple(F.VARIANTS),
        help="preconditioned (the reference: the project's training, default); published (the paper's "
        "Algs. 2-3 and Sec. VII optimizer), noise-budget (SNR relative to the power budget), beta-0.8 (the SNR "
        "sweeps at beta = 0.8), bias-free (eq. 7's layers), flocking-paper-data (400/25/25 trajectories); a "
        "variant's outputs belong in their own DIR, by convention REFERENCE_DIR/VARIANT (docs/reproduce.md)",
    )
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda for the trainings")
    p.add_argument("--out", required=True, type=Path, help="output directory (cache in DIR/units)")
    p.add_argument("--dry-run", action="store_true", help="list the units (cached / to run) and exit")
    p.set_defaults(func=handler)
    m = sub.add_parser(
        "reproduce-merge",
        help="join reproduce outputs of disjoint seeds (--first-seed) into one set of figures and REPORT.md",
        description="Join the figure JSONs of reproduce output directories computed for disjoint seeds of the "
        "same scale and grids; writes CSV + PNG + JSON per figure, calls.json and REPORT.md into --out "
        "(which may be one of the sources). Refuses different scales, grids, or a seed with two values.",
    )
    m.add_argument("sources", nargs="+", type=Path, metavar="SRC", help="reproduce output directories")
    m.add_argument("--out", required=True, type=Path, help="output directory")
    m.set_defaults(func=merge_handler)


def log_call(out: Path, call: dict, index: int | None = None) -> int:
    """Append (or, with ``index``, replace) one call's record in ``DIR/calls.json``: its command,
    code revision, start, wall seconds, units computed and status. Returns the record's index."""
    path = out / CALLS_NAME
    calls = json.loads(path.read_text()) if path.is_file() else []
    if index is None:
        calls.append(call)
        index = len(calls) - 1
    else:
        calls[index] = call
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(calls, indent=1))
    tmp.replace(path)
    return index


def _interrupt(signum: int, frame: Any) -> None:
    """SIGTERM handler: raise KeyboardInterrupt in the main thread (the workers are stopped, the
    call is logged as interrupted, done units stay cached)."""
    raise KeyboardInterrupt(f"signal {signum}")


def command_line() -> str:
    """The reproduce command as typed (``airgnn-mesh reproduce ...``), an absolute path relative to the
    repository (or by its name outside it: :func:`.report_md.portable_command`)."""
    typed = (
        " ".join(["airgnn-mesh", *sys.argv[1:]])
        if sys.argv and sys.argv[0].endswith("airgnn-mesh")
        else " ".join(["airgnn-mesh", "reproduce", *(a for a in sys.argv[1:] if a != "reproduce")])
    )
    return portable_command(typed)


def code_revision() -> str:
    """``git describe --always --dirty`` of the package's checkout, or "unknown" outside git."""

    try:
        r = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return r.stdout.strip() if r.returncode == 0 and r.stdout.strip() else "unknown"


def merge_handler(args: Any) -> int:
    report = merge_dirs(list(args.sources), args.out)
    print(f"reproduce-merge: joined {len(args.sources)} director(ies) into {args.out}; wrote {report}")
    return 0


def _checked(args: Any) -> tuple[list[str], F.Scale, list[int]]:
    """(figures, scale, seeds) of a reproduce call; ConfigError (exit 2) naming a bad flag value."""
    figures = F.resolve_figures(list(args.figures))
    scale = F.SCALES[args.scale]
    n_seeds = scale.seeds if args.seeds is None else args.seeds
    if n_seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {n_seeds}")
    if args.first_seed < 0:
        raise ConfigError(f"--first-seed must be >= 0, got {args.first_seed}")
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    if args.ray_address and args.executor != "ray":
        raise ConfigError(f"--ray-address {args.ray_address} needs --executor ray")
    if args.executor == "ray" and not ray_available():
        raise ConfigError(f"--executor ray needs the optional ray package: {RAY_EXTRA}")
    if args.device not in ("cpu", "cuda") and not str(args.device).startswith("cuda:"):
        raise ConfigError(f"--device must be cpu or cuda, got {args.device!r}")
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"--device {args.device} but no CUDA device is available")
    return figures, scale, list(range(args.first_seed, args.first_seed + n_seeds))


def _dry_run(b: F.Builder, out: Path, figures: list[str], scale: F.Scale, seeds: list[int]) -> int:
    """List the units (cached / to run) per kind and the compute estimated from cached units."""
    kinds: dict[str, list[int]] = {}
    for k, u in b.units.items():
        c = kinds.setdefault(f"{u.kind} {u.spec.get('task', '')}".strip(), [0, 0])
        c[0 if is_done(out, k) else 1] += 1
    print(
        f"{len(b.units)} units for {', '.join(figures)} at scale {scale.name}, {len(seeds)} seeds "
        f"({seeds[0]}..{seeds[-1]}):"
    )
    for k, (done, todo) in sorted(kinds.items()):
        print(f"  {k}: {done} cached, {todo} to run")
    prior = prior_seconds(b.units, out)  # measured seconds of cached units, per timing class
    todo_by_class: dict[str, int] = {}
    for k, u in b.units.items():
        if not is_done(out, k):
            todo_by_class[kind_of(u)] = todo_by_class.get(kind_of(u), 0) + 1
    known = sum(n * sum(prior[c]) / len(prior[c]) for c, n in todo_by_class.items() if c in prior)
    unknown = sorted(c for c in todo_by_class if c not in prior)
    if unknown and not known:
        print(f"no estimate: no cached unit of {', '.join(unknown)} to time (run a few units first)")
    else:
        print(
            f"estimated compute from cached units of the same class: {known / 60:.1f} min with --jobs 1"
            + (f" (plus {', '.join(unknown)}: no cached unit to time)" if unknown else "")
        )
    return 0


def _sweep(args: Any, b: F.Builder, out: Path, call: dict) -> tuple[Any, float]:
    """Run the sweep, logging the call (running, then finished / failed / interrupted / cluster lost).

    Returns (SweepResult, wall seconds); raises ClusterLost after logging it."""
    index = log_call(out, call)
    t0 = time.perf_counter()
    previous = signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM stops the sweep like Ctrl-C
    try:
        res = run_sweep(
            b.units, out, jobs=args.jobs, executor=args.executor, ray_address=args.ray_address, device=args.device
        )
    except ClusterLost:
        log_call(out, {**call, "status": "cluster lost", "wall_seconds": time.perf_counter() - t0}, index)
        raise
    except BaseException:
        log_call(out, {**call, "status": "interrupted", "wall_seconds": time.perf_counter() - t0}, index)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    wall = time.perf_counter() - t0
    log_call(
        out,
        {
            **call,
            "status": "failed" if (res.failed or res.blocked) else "finished",
            "wall_seconds": wall,
            "units_computed": res.computed,
            "units_cached": res.cached,
            "units_failed": len(res.failed),
        },
        index,
    )
    return res, wall


def _write_figures(b: F.Builder, figures: list[str], out: Path, args: Any, call: dict, seeds: list[int]) -> None:
    """Every figure's CSV, JSON and PNG from the units done in ``out`` (a figure without any: a note)."""
    for fig in figures:
        pts = [p for p in b.points if p.figure == fig]
        keys = {p.key for p in pts}
        keys |= {d for k in list(keys) for d in b.units[k].deps}
        rows = collect(pts, out)
        if not rows:
            print(f"reproduce: {fig} has no finished units; no CSV/PNG", file=sys.stderr)
            continue
        done = [read_result(out, k) for k in keys if is_done(out, k)]
        trainings = [r for r in done if "convergence" in r]
        meta = {
            "scale": call["scale"],
            **({"variant": args.variant} if args.variant != F.DEFAULT_VARIANT else {}),
            "n_seeds": len(seeds),
            "seeds": seeds,
            "units": len(keys),
            "compute_seconds": sum(r.get("seconds", 0.0) for r in done),
            "units_done": len(done),
            "device": args.device,
            "command": call["command"],
            "revision": call["revision"],
            "trainings_converged": [sum(bool(r["convergence"]["converged"]) for r in trainings), len(trainings)],
        }
        theory = [r for r in done if "constants" in r]
        if theory:
            unique = {json.dumps(r["constants"], sort_keys=True) for r in theory}  # one per seed (its graph)
            meta["theory_constants"] = [json.loads(c) for c in sorted(unique)]
        write_figure(out, fig, summarize(rows), meta)


def handler(args: Any) -> int:
    figures, scale, seeds = _checked(args)
    out: Path = args.out
    b = F.build(figures, scale, seeds, args.device, args.variant)
    if args.dry_run:  # a dry run writes nothing
        return _dry_run(b, out, figures, scale, seeds)
    out.mkdir(parents=True, exist_ok=True)
    if args.jobs == 1 and args.executor == "local":
        import torch

        torch.set_num_threads(1)  # the inline worker (cores are shared; workers of --jobs > 1 do the same)
    call = {
        "command": command_line(),
        "revision": code_revision(),
        "figures": figures,
        "scale": scale.name,
        **({"variant": args.variant} if args.variant != F.DEFAULT_VARIANT else {}),
        "seeds": len(seeds),
        "first_seed": args.first_seed,
        "jobs": args.jobs,
        "executor": args.executor,
        "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "status": "running",
    }
    try:
        res, wall = _sweep(args, b, out, call)
    except ClusterLost as exc:
        done = sum(is_done(out, k) for k in b.units)
        print(
            f"reproduce: lost the Ray cluster ({exc}); {done} of {len(b.units)} units are done and cached in "
            f"{out}: rerun the same command to resume once the cluster is back (or with --executor local)",
            file=sys.stderr,
        )
        return 1
    _write_figures(b, figures, out, args, call, seeds)
    report = write_report(out)
    print(
        f"reproduce: {len(figures)} figure(s), {res.computed} units computed, {res.cached} cached, "
        f"{len(res.failed)} failed, {len(res.blocked)} blocked, wall {wall:.0f} s; wrote {report}"
    )
    if res.failed or res.blocked:
        for k, err in res.failed.items():
            print(f"  failed {b.units[k].label or k}: {err}", file=sys.stderr)
        print("reproduce: rerun the same command to resume (done units are skipped)", file=sys.stderr)
        return 1
    return 0
