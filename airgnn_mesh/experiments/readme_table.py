"""The README's results block, generated from a committed reproduction directory.

``python -m airgnn_mesh.experiments.readme_table docs/reproduce README.md`` rewrites the text
between ``<!-- results:begin -->`` and ``<!-- results:end -->`` in README.md from the figure
summaries (``figN.json``) and verdicts of that directory, so the README's numbers are never
copied by hand; ``tests/test_readme_results.py`` fails when they differ.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .claims import STATUSES, evaluate_claims
from .figures import METHOD_LABELS
from .report_md import load_summaries

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
METHODS = ("ideal", "gnn-air", "airgnn-nocsi", "airgnn-csi")
TABLES = (  # (figure, panel, x label, the fixed setting)
    ("fig2", "beta", "beta", "SNR 40 dB, gamma = 0.5"),
    ("fig3", "snr_db", "SNR (dB)", "Rayleigh beta = 1, gamma = 0.5"),
    ("fig7", "beta", "beta", "SNR 40 dB, gamma = 0.5"),
    ("fig8", "snr_db", "SNR (dB)", "Rayleigh beta = 1, gamma = 0.5"),
)


def _curve_table(summary: list[dict], panel: str, xlabel: str, methods: tuple = METHODS) -> list[str]:
    xs = sorted({r["x"] for r in summary if r["panel"] == panel})
    cell = {(r["method"], r["x"]): r for r in summary if r["panel"] == panel}
    lines = [f"| method \\ {xlabel} | " + " | ".join(f"{x:g}" for x in xs) + " |", "|---" * (len(xs) + 1) + "|"]
    for m in methods:
        vals = [cell.get((m, x)) for x in xs]
        if not any(vals):
            continue
        lines.append(f"| {METHOD_LABELS[m]} | " + " | ".join(_fmt(r) if r else "-" for r in vals) + " |")
    return lines


def _fmt(row: dict) -> str:
    """mean ± std with 3 decimals, or 3 significant digits for large values (a diverging controller)."""
    if abs(row["mean"]) >= 10:
        return f"{row['mean']:.3g} ± {row['std']:.3g}"
    return f"{row['mean']:.3f} ± {row['std']:.3f}"


def results_block(report_dir: Path, link: str) -> str:
    """Markdown: per-node test accuracy vs beta (Fig. 2) and vs SNR (Fig. 3), flocking's velocity
    variance vs beta and SNR (Figs. 7, 8) where they were run, and the verdict counts."""
    summaries, metas = load_summaries(Path(report_dir))
    lines = [BEGIN]
    for fig, panel, xlabel, setting in TABLES:
        if fig not in summaries:
            continue
        m = metas[fig]
        what, extra, methods = (
            (
                "Flocking, velocity variance in m^2/s^2, lower is better",
                "50 robots, mean over time and test trajectories",
                (*METHODS, "expert"),
            )
            if fig in ("fig7", "fig8")
            else ("Source localization, per-node test accuracy", "chance is 0.1", METHODS)
        )
        lines += ["", f"{what} (mean ± std over {m['n_seeds']} seeds, {m['scale']} scale; {setting}; {extra}):", ""]
        lines += _curve_table(summaries[fig], panel, xlabel, methods)
    verdicts = evaluate_claims(summaries)
    paper = [v for c, v in verdicts if c.source == "paper"]
    plural = {"holds": "hold", "does not hold": "do not hold"}
    counts = ", ".join(f"{sum(v.status == s for v in paper)} {plural.get(s, s)}" for s in STATUSES)
    lines += [
        "",
        f"The paper's {len(paper)} claims of Sec. VII on these outputs: {counts} "
        f"([REPORT.md]({link}), generated with the figures).",
        "",
        END,
    ]
    return "\n".join(lines)


def update_readme(report_dir: Path, readme: Path, link: str = "docs/reproduce/REPORT.md") -> bool:
    """Replace the results block of ``readme``; returns True when the file changed."""
    text = Path(readme).read_text()
    if BEGIN not in text or END not in text:
        raise ValueError(f"{readme} has no {BEGIN} ... {END} block")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = head + results_block(report_dir, link) + tail
    if new == text:
        return False
    Path(readme).write_text(new)
    return True


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: python -m airgnn_mesh.experiments.readme_table REPORT_DIR README.md", file=sys.stderr)
        return 2
    changed = update_readme(Path(argv[0]), Path(argv[1]))
    print(f"{argv[1]}: results block {'updated' if changed else 'already up to date'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
