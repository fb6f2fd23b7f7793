"""PNG of a figure in the paper's layout: x = the swept parameter, one line per method, shaded std.

Fig. 11 is on log-log axes with each seed-mean curve's fitted slope in the legend and a
slope-2 guide (Theorem 1's quadratic prediction) through the curve's first point.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .figures import DEFAULT_VARIANT, FIGURES, METHOD_LABELS, FigureSpec, figure_setting, paper_label
from .tables import write_csv, write_summary_json
from .theory import PREDICTED_SLOPE, fit_loglog_slope

COLORS = {
    "ideal": "k",
    "gnn-air": "tab:red",
    "airgnn-nocsi": "tab:blue",
    "airgnn-csi": "tab:green",
    "measured": "tab:purple",
    "bound": "tab:gray",
    "expert": "0.45",
}
BETA_COLORS = ["tab:orange", "tab:blue", "tab:green", "tab:red", "tab:purple"]


def _style(method: str, methods: list[str]) -> dict:
    if method in COLORS:
        return {"color": COLORS[method], "label": METHOD_LABELS.get(method, method), "ls": "-"}
    # threshold figures: "airgnn-csi beta=0.5" solid, "airgnn-nocsi beta=0.5" dashed, one color per beta
    mode, beta = method.split(" ", 1)
    betas = sorted({m.split(" ", 1)[1] for m in methods if " " in m})
    color = BETA_COLORS[betas.index(beta) % len(BETA_COLORS)]
    label = f"{METHOD_LABELS.get(mode, mode)}, {beta}"
    return {"color": color, "label": label, "ls": "-" if mode == "airgnn-csi" else "--"}


def plot_figure(path: Path, spec: FigureSpec, summary: list[dict], subtitle: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [p for p in spec.panels if any(r["panel"] == p[0] for r in summary)]
    n_lines = 1 + subtitle.count("\n") + bool(subtitle)  # title lines above the panels
    height = 3.6 + 0.15 * max(0, n_lines - 2)
    fig, axes = plt.subplots(1, max(1, len(panels)), figsize=(max(5.4, 4.6 * len(panels)), height), squeeze=False)
    for ax, (panel, xlabel) in zip(axes[0], panels):
        rows = [r for r in summary if r["panel"] == panel]
        methods = list(dict.fromkeys(r["method"] for r in sorted(rows, key=lambda r: r["method"])))
        for m in methods:
            pts = sorted((r for r in rows if r["method"] == m), key=lambda r: r["x"])
            x = np.array([r["x"] for r in pts])
            mean = np.array([r["mean"] for r in pts])
            std = np.array([r["std"] for r in pts])
            st = _style(m, methods)
            label = st["label"]
            if spec.loglog and m == "measured" and np.all(x > 0) and np.all(mean > 0) and x.size >= 2:
                slope, _ = fit_loglog_slope(x, mean)
                label += f" (slope {slope:.2f})"
                guide = mean[0] * (x / x[0]) ** PREDICTED_SLOPE
                ax.plot(x, guide, color="0.6", ls=":", label=f"slope {PREDICTED_SLOPE:g} (Theorem 1)")
            ax.plot(x, mean, color=st["color"], ls=st["ls"], marker="o" if x.size < 30 else None, ms=3, label=label)
            lo = np.maximum(mean - std, mean * 1e-3) if spec.loglog or spec.ylog else mean - std
            ax.fill_between(x, lo, mean + std, color=st["color"], alpha=0.18 if st["ls"] == "-" else 0.06, lw=0)
        if spec.loglog:
            ax.set_xscale("log")
            ax.set_yscale("log")
        elif panel in spec.xlog:
            ax.set_xscale("log", base=2)
        if spec.ylog and not spec.loglog:
            ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(spec.ylabel)
        ax.set_title(panel, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6.5)
    fig.suptitle(
        f"{spec.name} ({paper_label(spec.name)}): {spec.title}" + (f"\n{subtitle}" if subtitle else ""), fontsize=9
    )
    top = 0.82 - 0.05 * max(0, n_lines - 2)
    fig.subplots_adjust(left=0.08 if len(panels) > 1 else 0.13, right=0.98, bottom=0.15, top=top, wspace=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figure(out: Path, name: str, summary: list[dict], meta: dict) -> None:
    """A figure's three outputs in ``out``: ``<slug>.csv`` (per seed, mean, std), ``<slug>.json``
    (the summary and ``meta``) and ``<slug>.png`` (titled with the paper figure it reproduces,
    subtitled with ``meta``'s scale, variant and seed count and the figure's fixed channel)."""
    spec = FIGURES[name]
    write_csv(out / f"{spec.slug}.csv", name, summary)
    write_summary_json(out / f"{spec.slug}.json", name, summary, meta)
    variant = meta.get("variant", DEFAULT_VARIANT)
    setting = figure_setting(name, str(meta["scale"]), variant)
    subtitle = f"scale {meta['scale']}, {meta['n_seeds']} seed(s), variant {variant}; mean ± std (shaded)"
    plot_figure(out / f"{spec.slug}.png", spec, summary, subtitle=subtitle + (f"\n{setting}" if setting else ""))
