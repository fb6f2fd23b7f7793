"""The report of ``airgnn-mesh soak`` (a plain dict, ``--json``), its targets and its text form.

Targets (:func:`targets`): no wrong and no hung inference; every process's resident memory
grows at most 2 MB/h after the warm-up (least squares, processes with at least 3 samples
spanning a third of the run after the warm-up); the throughput of the last windows within 10%
of the first ones (medians of completed inferences per window); after every fault that left
30 s of run behind it, a correct inference within 30 s of its injection and of its recovery.
"""

from __future__ import annotations

import statistics
from typing import Any

RECOVERY_TARGET_S = 30.0
RSS_SLOPE_TARGET_MB_H = 2.0
THROUGHPUT_TOLERANCE = 0.10
EDGE_WINDOWS = 5


def _window_rows(soak: Any) -> list[dict]:
    rows = []
    for w, nxt in zip(soak.windows, [*soak.windows[1:], None]):
        end = nxt.t0 if nxt is not None else soak.now()
        sample = w.end_sample
        rows.append(
            {
                "t_s": round(w.t0, 1),
                "seconds": round(end - w.t0, 1),
                "inferences": sum(w.verdicts.values()),
                **{k: w.verdicts.get(k, 0) for k in ("correct", "failed_clean", "wrong", "hung")},
                "latency_max_s": round(w.latency_max, 3),
                "rounds_per_s": None if sample is None else sample["rounds_per_s"],
                "alive_nodes": None if sample is None else sample["alive_nodes"],
                "no_reply": [] if sample is None else sample["no_reply"],
            }
        )
    return rows


def _throughput(rows: list[dict]) -> dict:
    """Completed inferences per minute: median of the first and of the last full windows."""
    full = [r for r in rows if r["seconds"] > 0.9 * max((x["seconds"] for x in rows), default=0)]
    per_min = [60.0 * r["inferences"] / r["seconds"] for r in full if r["seconds"] > 0]
    if len(per_min) < 2:
        return {"start_per_min": None, "end_per_min": None, "end_vs_start": None}
    k = min(EDGE_WINDOWS, max(1, len(per_min) // 3))
    start, end = statistics.median(per_min[:k]), statistics.median(per_min[-k:])
    return {
        "windows_each": k,
        "start_per_min": round(start, 2),
        "end_per_min": round(end, 2),
        "end_vs_start": None if start <= 0 else round(end / start, 4),
    }


def targets(report: dict) -> dict:
    """Each target: met (bool) and the figure it was judged on."""
    inf = report["inferences"]
    slopes = [
        (name, s["rss_slope_mb_per_h"])
        for name, s in report["resources"]["rss_slope"].items()
        if s["rss_slope_mb_per_h"] is not None and s["span_s"] >= report["resources"]["min_span_s"]
    ]
    worst = max(slopes, key=lambda kv: kv[1], default=(None, None))
    tp = report["throughput"]["end_vs_start"]
    judged = [f for f in report["faults"]["records"] if f["inject_t"] <= report["wall_s"] - RECOVERY_TARGET_S]
    late = [
        f
        for f in judged
        if f["error"] is not None
        or f["first_correct_after_inject_s"] is None
        or f["first_correct_after_inject_s"] > RECOVERY_TARGET_S
        or (f["recover_t"] is not None and (f["first_correct_after_recover_s"] or 1e9) > RECOVERY_TARGET_S)
    ]
    return {
        "no_wrong": {"met": inf["wrong"] == 0, "wrong": inf["wrong"]},
        "no_hung": {"met": inf["hung"] == 0, "hung": inf["hung"]},
        "rss_slope_at_most_2_mb_per_h": {
            "met": bool(slopes) and worst[1] <= RSS_SLOPE_TARGET_MB_H,
            "worst_process": worst[0],
            "worst_mb_per_h": worst[1],
            "processes_judged": len(slopes),
        },
        "throughput_end_within_10pct_of_start": {
            "met": tp is not None and abs(tp - 1.0) <= THROUGHPUT_TOLERANCE,
            "end_vs_start": tp,
        },
        "correct_within_30s_of_every_fault": {
            "met": not late,
            "faults_judged": len(judged),
            "late_or_failed": [f"{f['kind']} {f['target']} at {f['inject_t']:.0f} s" for f in late][:20],
        },
    }


def build_report(soak: Any, cm: Any, runner: Any) -> dict:
    t = soak.tally
    rows = _window_rows(soak)
    faults = [r.as_dict() for r in runner.records]
    after_inject = [f["first_correct_after_inject_s"] for f in faults if f["first_correct_after_inject_s"] is not None]
    after_recover = [
        f["first_correct_after_recover_s"] for f in faults if f["first_correct_after_recover_s"] is not None
    ]
    warmup = min(soak.warmup_s, soak.minutes * 60.0 / 2)  # short runs: the second half
    wall = soak.now()
    report = {
        "nodes": soak.n,
        "minutes": soak.minutes,
        "fault_every_s": soak.fault_every_s,
        "rate_per_s": soak.rate_per_s,
        "batch": soak.batch,
        "seed": soak.seed,
        "sample_every_s": soak.sample_every_s,
        "ready_s": round(cm.ready_s, 2),
        "wall_s": round(wall, 1),
        "inferences": {k: getattr(t, k) for k in ("attempted", "correct", "failed_clean", "wrong", "hung")},
        "problems": t.problems,
        "frames_rejected_at_end": _rejected(cm),
        "latency_s": {
            "max": round(soak.latency.max, 3),
            "p50": _round(soak.latency.quantile(0.5)),
            "p99": _round(soak.latency.quantile(0.99)),
            "max_correct": round(soak.latency_correct.max, 3),
        },
        "faults": {
            "injected": len(faults),
            "by_kind": dict(sorted(_count(f["kind"] for f in faults).items())),
            "script_errors": sum(f["error"] is not None for f in faults),
            "max_first_correct_after_inject_s": max(after_inject, default=None),
            "max_first_correct_after_recover_s": max(after_recover, default=None),
            "records": faults,
        },
        "throughput": {**_throughput(rows), "windows": rows},
        "resources": {
            "warmup_s": warmup,
            "min_span_s": round((wall - warmup) / 3, 1),
            "rss_slope": soak.resources.slopes(warmup),
            "series": {n: {str(pid): pts for pid, pts in s.items()} for n, s in soak.resources.series.items()},
        },
    }
    report["targets"] = targets(report)
    report["targets_met"] = all(v["met"] for v in report["targets"].values())
    return report


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 3)


def _count(items) -> dict:
    out: dict = {}
    for i in items:
        out[i] = out.get(i, 0) + 1
    return out


def _rejected(cm: Any) -> int | None:
    try:
        return int(cm.rejected_total())
    except (TimeoutError, RuntimeError):
        return None


def format_report(r: dict) -> str:
    inf, lat, f, tp = r["inferences"], r["latency_s"], r["faults"], r["throughput"]
    slopes = {n: s["rss_slope_mb_per_h"] for n, s in r["resources"]["rss_slope"].items()}
    worst = sorted(((v, n) for n, v in slopes.items() if v is not None), reverse=True)[:3]
    lines = [
        f"soak: {r['nodes']} nodes, {r['wall_s'] / 60:.1f} min, a fault every {r['fault_every_s']:g} s, "
        f"{r['rate_per_s']:g} inferences/s",
        f"  inferences {inf['attempted']}: {inf['correct']} correct, {inf['failed_clean']} failed cleanly, "
        f"{inf['wrong']} wrong, {inf['hung']} hung",
        f"  faults {f['injected']} ({', '.join(f'{k} {n}' for k, n in f['by_kind'].items()) or 'none'}); "
        f"script errors {f['script_errors']}; first correct after a fault: at most "
        f"{f['max_first_correct_after_inject_s']} s after injection, {f['max_first_correct_after_recover_s']} s "
        "after recovery",
        f"  latency max {lat['max']} s (p50 {lat['p50']}, p99 {lat['p99']}); throughput start "
        f"{tp['start_per_min']}/min, end {tp['end_per_min']}/min",
        "  RSS slope after the warm-up (MB/h), largest: " + ", ".join(f"{n} {v:+.2f}" for v, n in worst),
    ]
    for name, t in r["targets"].items():
        lines.append(
            f"  target {name}: {'met' if t['met'] else 'NOT met'} { ({k: v for k, v in t.items() if k != 'met'}) }"
        )
    return "\n".join(lines)
