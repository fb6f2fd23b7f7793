"""Join reproduction outputs computed for disjoint seeds: ``airgnn-mesh reproduce-merge SRC ... --out DIR``.

A figure's seeds may come from separate ``reproduce`` calls into separate directories (``--first-seed``),
for example seeds 0..4 in one session and 5..9 in another. Each seed's value of a (panel, x, method)
point depends on that seed alone, so the figure over all seeds is the union of the per-seed values.
This module joins the figure JSONs (``<slug>.json``: per seed values, see :mod:`.tables`) and writes the
CSV, JSON, PNG of every figure and ``REPORT.md`` into ``DIR``, as ``reproduce`` would have over all seeds.

It refuses, naming the figure and the value, to join figures of different scales or grids, or a seed
whose value differs between two sources (the same seed computed twice must agree exactly). Joining a
directory with itself, or re-joining into one of the sources, changes nothing. Recorded commands are
written with their output directories relative to the repository (or by name outside it), so the
joined outputs name no absolute path of the machines they ran on.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..config import ConfigError
from .figures import DEFAULT_VARIANT, FIGURE_NAMES, FIGURES
from .plots import write_figure
from .report_md import CALLS_NAME, portable_command, write_report
from .tables import read_summary_json, summarize

PART_TOTALS = ("units", "units_done", "compute_seconds")


def _parts(meta: dict, seeds: list[int]) -> list[dict]:
    """The reproduce calls behind one figure JSON: its own meta, or the parts of an earlier merge."""
    if "parts" in meta:
        parts = list(meta["parts"])
    else:
        keys = ("scale", "command", "revision", "device", "trainings_converged", *PART_TOTALS)
        parts = [{**{k: meta.get(k) for k in keys}, "seeds": sorted(meta.get("seeds") or seeds)}]
    return [{**p, "command": portable_command(str(p.get("command")))} if p.get("command") else p for p in parts]


def _seeds_of(rows: list[dict]) -> list[int]:
    return sorted({int(s) for r in rows for s in r["values"]})


def merge_figure(name: str, sources: list[tuple[Path, dict]]) -> tuple[list[dict], dict]:
    """(summary rows, meta) of figure ``name`` over the seeds of all ``sources`` ((dir, figure JSON) pairs).

    Raises:
        ConfigError: the sources differ in scale or in their (panel, x, method) grid, or one seed has two
            different values.
    """
    scales = {d["meta"].get("scale") for _, d in sources}
    if len(scales) != 1:
        raise ConfigError(
            f"{name}: cannot merge scales {sorted(map(str, scales))} ({', '.join(str(p) for p, _ in sources)})"
        )
    variants = {d["meta"].get("variant", DEFAULT_VARIANT) for _, d in sources}
    if len(variants) != 1:
        raise ConfigError(f"{name}: cannot merge variants {sorted(variants)} ({', '.join(str(p) for p, _ in sources)})")
    variant = variants.pop()
    grid0 = {(r["panel"], r["x"], r["method"]) for r in sources[0][1]["rows"]}
    for path, d in sources[1:]:
        grid = {(r["panel"], r["x"], r["method"]) for r in d["rows"]}
        if grid != grid0:
            diff = sorted(grid ^ grid0, key=str)[:3]
            raise ConfigError(
                f"{name}: the grid in {path} differs from {sources[0][0]}, e.g. (panel, x, method) {diff}"
            )
    values: dict[tuple, dict[int, tuple[float, Path]]] = {}
    for path, d in sources:
        for r in d["rows"]:
            g = (r["panel"], r["x"], r["method"])
            got = values.setdefault(g, {})
            for seed, v in r["values"].items():
                seed = int(seed)
                if seed in got and got[seed][0] != v:
                    raise ConfigError(
                        f"{name}: seed {seed} of {g} is {got[seed][0]!r} in {got[seed][1]} but {v!r} in {path}"
                    )
                got[seed] = (float(v), path)
    rows = [
        {"panel": p, "x": x, "method": m, "seed": s, "value": v}
        for (p, x, m), by_seed in values.items()
        for s, (v, _) in sorted(by_seed.items())
    ]
    summary = summarize(rows)
    parts: list[dict] = []
    for _, d in sources:
        for part in _parts(d["meta"], _seeds_of(d["rows"])):
            if part not in parts:
                parts.append(part)
    seeds = _seeds_of(summary)
    conv = [p["trainings_converged"] for p in parts if p.get("trainings_converged")]
    meta = {
        "scale": scales.pop(),
        **({"variant": variant} if variant != DEFAULT_VARIANT else {}),
        "n_seeds": len(seeds),
        "seeds": seeds,
        **{k: sum(p.get(k) or 0 for p in parts) for k in PART_TOTALS},
        "device": ", ".join(sorted({str(p.get("device")) for p in parts})),
        "command": " + ".join(str(p.get("command")) for p in parts),
        "revision": ", ".join(dict.fromkeys(str(p.get("revision")) for p in parts)),
        "trainings_converged": [sum(c[0] for c in conv), sum(c[1] for c in conv)],
        "parts": parts,
    }
    constants = {json.dumps(c, sort_keys=True) for _, d in sources for c in d["meta"].get("theory_constants", [])}
    if constants:
        meta["theory_constants"] = [json.loads(c) for c in sorted(constants)]
    return summary, meta


def _read_figure(path: Path) -> dict:
    """A figure JSON that ``reproduce`` wrote ({figure, meta, rows}); ConfigError naming the file otherwise."""
    try:
        d = read_summary_json(path)
        missing = [k for r in d["rows"] for k in ("panel", "x", "method") if k not in r]
        if missing or not isinstance(d["meta"], dict):
            raise ValueError(f"a row without {missing[0]!r}" if missing else "meta is not a map")
    except (KeyError, TypeError, AttributeError, ValueError) as exc:
        raise ConfigError(
            f"reproduce-merge: {path} is not a figure JSON of reproduce ({type(exc).__name__}: {exc})"
        ) from None
    return d


def _merged_calls(sources: list[Path]) -> list[dict]:
    """The calls of all sources, one per (start, command): a finished or interrupted record replaces the
    "running" record of the same call that an earlier join copied."""
    calls: dict[tuple, dict] = {}
    for src in sources:
        p = src / CALLS_NAME
        for c in json.loads(p.read_text()) if p.is_file() else []:
            key = (c.get("started"), c.get("command"))
            if key not in calls or calls[key].get("status") == "running":
                calls[key] = c
    out = sorted(calls.values(), key=lambda c: str(c.get("started", "")))
    return [{**c, "command": portable_command(str(c["command"]))} if "command" in c else c for c in out]


def merge_dirs(sources: list[Path], out: Path) -> Path:
    """Join the figures of ``sources`` into ``out`` (CSV, JSON, PNG per figure, calls.json, REPORT.md).

    Every source is read before anything is written, so ``out`` may be one of them. Returns the report's path.
    """
    sources = [Path(s) for s in sources]
    for s in sources:
        if not s.is_dir():
            raise ConfigError(f"reproduce-merge: {s} is not a directory")
    merged: dict[str, tuple[list[dict], dict]] = {}
    for name in FIGURE_NAMES:
        paths = [(s, s / f"{FIGURES[name].slug}.json") for s in sources]
        found = [(s, _read_figure(p)) for s, p in paths if p.is_file()]
        if found:
            merged[name] = merge_figure(name, found)
    if not merged:
        raise ConfigError(f"reproduce-merge: no figure JSON in {', '.join(map(str, sources))}")
    calls = _merged_calls(sources)
    out.mkdir(parents=True, exist_ok=True)
    for name, (summary, meta) in merged.items():
        write_figure(out, name, summary, meta)
    (out / CALLS_NAME).write_text(json.dumps(calls, indent=1))
    return write_report(out)
