"""Per-figure tables: collect the points' values, mean and std over seeds, CSV and JSON.

A figure's summary is a list of rows ``{panel, x, method, n, mean, std, values}`` where
``values`` maps seed -> value; ``std`` is the sample standard deviation over seeds
(``ddof = 1``; 0 with a single seed). The CSV has one line per (panel, x, method) with the
mean, std and one column per seed, so both the seeds and their summary are on disk.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from .figures import Point
from .units import is_done, read_result


def collect(points: list[Point], root: Path) -> list[dict]:
    """The (figure, panel, x, method, seed, value) rows of the points whose unit is done."""
    rows = []
    cache: dict[str, dict] = {}
    for p in points:
        if p.key not in cache:
            if not is_done(root, p.key):
                continue
            cache[p.key] = read_result(root, p.key)
        r = cache[p.key]
        base = {"figure": p.figure, "panel": p.panel, "method": p.method, "seed": p.seed}
        if p.metric.startswith("series:"):
            s = r["series"][p.metric.split(":", 1)[1]]
            rows.extend({**base, "x": float(x), "value": float(y)} for x, y in zip(s["x"], s["y"]))
        else:
            rows.append({**base, "x": p.x, "value": float(r[p.metric])})
    return rows


def summarize(rows: list[dict]) -> list[dict]:
    """Group rows by (panel, x, method): n, mean, sample std (ddof 1) and the per-seed values."""
    groups: dict[tuple, dict[int, float]] = {}
    order: list[tuple] = []
    for r in rows:
        g = (r["panel"], r["x"], r["method"])
        if g not in groups:
            groups[g] = {}
            order.append(g)
        groups[g][int(r["seed"])] = float(r["value"])
    out = []
    for panel, x, method in order:
        vals = groups[(panel, x, method)]
        v = np.array([vals[s] for s in sorted(vals)])
        out.append(
            {
                "panel": panel,
                "x": x,
                "method": method,
                "n": int(v.size),
                "mean": float(v.mean()),
                "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
                "values": {int(s): vals[s] for s in sorted(vals)},
            }
        )
    out.sort(key=lambda r: (r["panel"], r["method"], r["x"]))
    return out


def write_csv(path: Path, figure: str, summary: list[dict]) -> None:
    seeds = sorted({s for r in summary for s in r["values"]})
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["figure", "panel", "x", "method", "n_seeds", "mean", "std", *[f"seed_{s}" for s in seeds]])
        for r in summary:
            w.writerow(
                [
                    figure,
                    r["panel"],
                    f"{r['x']:g}",
                    r["method"],
                    r["n"],
                    f"{r['mean']:.6g}",
                    f"{r['std']:.6g}",
                    *[f"{r['values'][s]:.6g}" if s in r["values"] else "" for s in seeds],
                ]
            )


def write_summary_json(path: Path, figure: str, summary: list[dict], meta: dict) -> None:
    path.write_text(json.dumps({"figure": figure, "meta": meta, "rows": summary}, indent=1))


def read_summary_json(path: Path) -> dict:
    d = json.loads(Path(path).read_text())
    for r in d["rows"]:
        r["values"] = {int(k): v for k, v in r["values"].items()}
    return d


def series(summary: list[dict], panel: str, method: str) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(x (X,), per-seed values (X, S), seeds) of one line; seeds present at every x only."""
    rows = sorted((r for r in summary if r["panel"] == panel and r["method"] == method), key=lambda r: r["x"])
    if not rows:
        return np.zeros(0), np.zeros((0, 0)), []
    seeds = sorted(set.intersection(*(set(r["values"]) for r in rows)))
    return (
        np.array([r["x"] for r in rows]),
        np.array([[r["values"][s] for s in seeds] for r in rows]).reshape(len(rows), len(seeds)),
        seeds,
    )


def expert_gap(summaries: dict[str, list[dict]]) -> dict | None:
    """Flocking: the ideal-trained controller on the ideal channel against the expert, per seed.

    Returns ``{"seeds", "learned", "expert", "ratio"}`` (arrays over the seeds both have, read from
    Fig. 7 or else Fig. 8: the same per-seed values at every x) or None without both methods.
    """
    rows = next((summaries[f] for f in ("fig7", "fig8") if f in summaries), None)
    if not rows:
        return None
    by_method: dict[str, dict] = {}
    for r in rows:  # the same per-seed values at every x: take the first point of each
        by_method.setdefault(r["method"], r["values"])
    learned, expert = by_method.get("ideal"), by_method.get("expert")
    if not learned or not expert:
        return None
    seeds = sorted(set(learned) & set(expert))
    lv, ev = np.array([learned[s] for s in seeds]), np.array([expert[s] for s in seeds])
    return {"seeds": seeds, "learned": lv, "expert": ev, "ratio": lv / ev}
