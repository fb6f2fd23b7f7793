"""How the mesh grows with N: fitted exponents and a log-log plot of a ``bench mesh`` result.

An exponent is the least-squares slope of log(figure) against log(N) over the measured sizes
(a figure that grows as N^a has slope a): 1 is linear growth, 0 a constant.
"""

from __future__ import annotations

import math

import numpy as np

SERIES = (  # (label, how to read it off a bench result per N)
    ("single-sample latency, ms", lambda r, n: r["latency_ms"][n]),
    ("emulator CPU per round, ms", lambda r, n: r["emulator_cpu_ms_per_round"][n]),
    ("peak RSS, all mesh processes, MB", lambda r, n: r["peak_rss_mb"][n]["mesh_total"]),
    ("peak RSS, driver, MB", lambda r, n: r["peak_rss_mb"][n]["driver"]),
)


def fit_exponent(ns, values) -> float:
    """Slope of log(values) against log(ns) (NaN with fewer than two finite positive points)."""
    pts = [(math.log(n), math.log(v)) for n, v in zip(ns, values) if v and v > 0 and math.isfinite(v)]
    if len(pts) < 2:
        return float("nan")
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def keyed_by_n(result: dict) -> dict:
    """The result with its per-N tables keyed by int N (a result read back from JSON has str keys)."""
    out = {}
    for key, value in result.items():
        if isinstance(value, dict) and value and all(str(k).isdigit() for k in value):
            value = {int(k): v for k, v in value.items()}
        out[key] = value
    return out


def growth_exponents(result: dict) -> dict[str, float]:
    """{series label: fitted exponent} of a bench result's sizes (module doc)."""
    result = keyed_by_n(result)
    ns = sorted(int(n) for n in result["latency_ms"])
    out = {}
    for label, get in SERIES:
        try:
            out[label] = fit_exponent(ns, [get(result, n) for n in ns])
        except (KeyError, TypeError):
            out[label] = float("nan")
    return out


def plot_growth(result: dict, path: str) -> str:
    """Write a log-log plot of the :data:`SERIES` against N, each labelled with its exponent."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    result = keyed_by_n(result)
    ns = sorted(int(n) for n in result["latency_ms"])
    exps = growth_exponents(result)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for k, (label, get) in enumerate(SERIES):
        ax = axes[0] if k < 2 else axes[1]
        ys = [get(result, n) for n in ns]
        ax.loglog(ns, ys, "o-", label=f"{label} (N^{exps[label]:.2f})")
    ref = np.array(ns, dtype=float)
    for ax, what in zip(axes, ("time", "memory")):
        first = ax.get_lines()[0].get_ydata()[0]
        ax.loglog(ref, first * ref / ref[0], "k:", lw=1, label="linear in N")
        ax.set_xlabel("nodes N")
        ax.set_title(
            f"{what}: {result.get('graph', 'sbm')} graph, K = {result.get('nodes_per_process', 1)}, "
            f"E = {result.get('emulators', 1)}"
        )
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
