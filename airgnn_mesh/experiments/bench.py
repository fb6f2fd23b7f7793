"""``airgnn-mesh bench reproduce``: the same sweep on the local pool and on Ray, interleaved.

Every repeat computes the sweep from scratch once per executor, into a fresh temporary cache,
alternating which executor goes first so that a slow spell of the machine hits both alike.
Reported per executor: the median wall seconds over repeats (Ray's includes starting and
stopping its local instance, which a user pays too), units per hour, and the ratio of Ray's
median to the local pool's.
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from ..config import ConfigError
from . import figures as F
from .executors import EXECUTORS, RAY_EXTRA, ray_available
from .runner import run_sweep


def register_bench(bench_sub: Any) -> None:
    p = bench_sub.add_parser("reproduce", help="units per hour of one sweep: --executor local vs ray, interleaved")
    p.add_argument("figures", nargs="*", default=["fig2"], metavar="FIGURE", help="figures of the sweep (default fig2)")
    p.add_argument("--scale", default="quick", choices=tuple(F.SCALES), help="scale of the sweep (default quick)")
    p.add_argument("--seeds", type=int, default=1, help="seeds 0..N-1 (default 1)")
    p.add_argument("--jobs", type=int, default=2, help="local worker processes = Ray CPUs (default 2)")
    p.add_argument("--repeats", type=int, default=3, help="sweeps per executor; the median is reported (default 3)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=cmd_bench_reproduce)


def bench_executors(figures: list[str], scale: str, seeds: int, jobs: int, repeats: int) -> dict:
    """Wall seconds of the sweep per executor and repeat (each from an empty cache)."""
    b = F.build(F.resolve_figures(figures), F.SCALES[scale], list(range(seeds)))
    walls: dict[str, list[float]] = {e: [] for e in EXECUTORS}
    for rep in range(repeats):
        order = EXECUTORS if rep % 2 == 0 else tuple(reversed(EXECUTORS))
        for executor in order:
            with tempfile.TemporaryDirectory(prefix=f"airgnn-bench-{executor}-") as tmp:
                t0 = time.perf_counter()
                res = run_sweep(b.units, Path(tmp), jobs=jobs, stream=None, executor=executor)
                walls[executor].append(time.perf_counter() - t0)
            if res.failed or res.blocked:
                raise RuntimeError(f"bench sweep on {executor} failed: {next(iter(res.failed.values()), 'blocked')}")
    units = len(b.units)
    med = {e: statistics.median(w) for e, w in walls.items()}
    return {
        "figures": figures,
        "scale": scale,
        "seeds": seeds,
        "jobs": jobs,
        "repeats": repeats,
        "units": units,
        "wall_seconds": walls,
        "median_seconds": med,
        "units_per_hour": {e: units * 3600.0 / med[e] for e in EXECUTORS},
        "ratio_ray_over_local": med["ray"] / med["local"],
    }


def cmd_bench_reproduce(args: Any) -> int:
    if not ray_available():
        raise ConfigError(f"bench reproduce compares with Ray and needs the optional ray package: {RAY_EXTRA}")
    for name, v in (("--seeds", args.seeds), ("--jobs", args.jobs), ("--repeats", args.repeats)):
        if v < 1:
            raise ConfigError(f"{name} must be >= 1, got {v}")
    r = bench_executors(list(args.figures), args.scale, args.seeds, args.jobs, args.repeats)
    if args.json:
        print(json.dumps(r, indent=1))
        return 0
    print(
        f"sweep: {', '.join(r['figures'])} at scale {r['scale']}, {r['seeds']} seed(s), {r['units']} units, "
        f"jobs {r['jobs']}, {r['repeats']} repeats per executor (interleaved, each from an empty cache)"
    )
    for e in EXECUTORS:
        walls = ", ".join(f"{w:.1f}" for w in r["wall_seconds"][e])
        print(f"  {e:5s}: median {r['median_seconds'][e]:.1f} s ({walls}), {r['units_per_hour'][e]:.0f} units/h")
    print(f"  ratio ray / local (median wall): {r['ratio_ray_over_local']:.3f}")
    return 0
