"""The README's results block, and docs/flocking.md's table, generated from a committed
reproduction directory.

``python -m airgnn_mesh.experiments.readme_table docs/reproduce README.md docs/flocking.md``
rewrites, in each file, the text between ``<!-- results:begin -->`` and ``<!-- results:end -->``
(the README's curves and verdict counts) and between ``<!-- flocking-table:begin -->`` and
``<!-- flocking-table:end -->`` (velocity variance per test channel, Figs. 7 and 8) from the
figure summaries (``figN.json``) and verdicts of that directory, so these numbers are never
copied by hand; ``tests/test_readme_results.py`` fails when they differ.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .claims import STATUSES, evaluate_claims
from .figures import METHOD_LABELS, figure_setting, paper_label
from .report_md import load_summaries
from .variant_report import load_variant
from .variants import DEFAULT_VARIANT, VARIANTS

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
FLOCKING_BEGIN, FLOCKING_END = "<!-- flocking-table:begin -->", "<!-- flocking-table:end -->"
FLOCKING_ROWS = (  # (figure, panel, x, row label) of docs/flocking.md's table
    ("fig7", "beta", 0.5, "beta = 0.5"),
    ("fig7", "beta", 0.8, "beta = 0.8"),
    ("fig7", "beta", 1.0, "beta = 1"),
    ("fig7", "beta", 1.5, "beta = 1.5"),
    ("fig8", "snr_db", 10.0, "beta = 1, 10 dB"),
    ("fig8", "snr_db", 0.0, "beta = 1, 0 dB"),
)
CHANNEL_FREE = ("expert", "ideal")  # the same at every test channel: shown in the first row only
METHODS = ("ideal", "gnn-air", "airgnn-nocsi", "airgnn-csi")
TABLES = (  # (figure, panel, x label); the fixed channel is the figure's (figures.figure_setting)
    ("fig2", "beta", "beta"),
    ("fig3", "snr_db", "SNR (dB)"),
    ("fig7", "beta", "beta"),
    ("fig8", "snr_db", "SNR (dB)"),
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


def _variant_of(meta: dict) -> str:
    name = meta.get("variant", DEFAULT_VARIANT)
    return f"variant {name}" + (" (the reference)" if name == DEFAULT_VARIANT else "")


def _variant_lines(report_dir: Path, link: str) -> list[str]:
    """One line per variant found in ``report_dir/<variant>/``: its figures, seeds and how many verdicts move."""
    from .variant_report import restrict

    summaries, _ = load_summaries(Path(report_dir))
    lines = []
    for name, variant in VARIANTS.items():
        if name == DEFAULT_VARIANT:
            continue
        var, var_metas = load_variant(Path(report_dir), variant)
        var = {f: rows for f, rows in var.items() if f in variant.figures}
        if not var:
            continue
        seeds = sorted({int(s) for f, m in var_metas.items() if f in var for s in m.get("seeds", [])})
        ref = evaluate_claims({f: restrict(summaries[f], set(seeds)) for f in var if f in summaries})
        got = evaluate_claims(var)
        pairs = [(a, b) for (c, a), (_, b) in zip(ref, got) if c.figure in var]
        moved = sum(a.status != b.status for a, b in pairs)
        figs = ", ".join(f"{f} ({paper_label(f)})" for f in var)
        lines.append(
            f"* variant {name} ({variant.title.lower()}): {figs}, {len(seeds)} seeds; {moved} of {len(pairs)} "
            f'verdicts move against the reference on the same seeds ([REPORT.md]({link}), "Verdicts under the '
            f'variants").'
        )
    return (
        ["", "The same claims under the variants (each changes one choice of the reference):", "", *lines]
        if lines
        else []
    )


def results_block(report_dir: Path, link: str) -> str:
    """Markdown: per-node test accuracy vs beta (Fig. 2) and vs SNR (Fig. 3), flocking's velocity
    variance vs beta and SNR (Figs. 7, 8) where they were run, and the verdict counts; each table
    names its variant and fixed channel, and each variant computed next to the reference gets a line."""
    summaries, metas = load_summaries(Path(report_dir))
    lines = [BEGIN]
    for fig, panel, xlabel in TABLES:
        if fig not in summaries:
            continue
        m = metas[fig]
        setting = figure_setting(fig, str(m.get("scale")), m.get("variant", DEFAULT_VARIANT))
        what, extra, methods = (
            (
                "Flocking, velocity variance in m^2/s^2, lower is better",
                "50 robots, mean over time and test trajectories",
                (*METHODS, "expert"),
            )
            if fig in ("fig7", "fig8")
            else ("Source localization, per-node test accuracy", "chance is 0.1", METHODS)
        )
        lines += [
            "",
            f"{what}, {fig} ({paper_label(fig)}; mean ± std over {m['n_seeds']} seeds, {m['scale']} "
            f"scale, {_variant_of(m)}; {setting}; {extra}):",
            "",
        ]
        lines += _curve_table(summaries[fig], panel, xlabel, methods)
    verdicts = evaluate_claims(summaries)
    paper = [v for c, v in verdicts if c.source == "paper"]
    plural = {"holds": "hold", "does not hold": "do not hold"}
    counts = ", ".join(f"{sum(v.status == s for v in paper)} {plural.get(s, s)}" for s in STATUSES)
    lines += [
        "",
        f"The paper's {len(paper)} claims of Sec. VII on these outputs: {counts} "
        f"([REPORT.md]({link}), generated with the figures).",
        *_variant_lines(Path(report_dir), link),
        "",
        END,
    ]
    return "\n".join(lines)


def flocking_table(report_dir: Path) -> str:
    """Markdown: velocity variance (m^2/s^2, mean ± std over seeds) of the expert and the four
    methods per test channel (``FLOCKING_ROWS``: Fig. 7's beta points at 40 dB, Fig. 8's 10 and
    0 dB at beta = 1), between the flocking-table markers."""
    summaries, metas = load_summaries(Path(report_dir))
    missing = sorted({fig for fig, *_ in FLOCKING_ROWS} - set(summaries))
    if missing:
        raise ValueError(f"{report_dir} has no {', '.join(missing)}: the flocking table needs Figs. 7 and 8")
    seeds = sorted({metas[fig]["n_seeds"] for fig, *_ in FLOCKING_ROWS})
    methods = ("expert", "ideal", "gnn-air", "airgnn-nocsi", "airgnn-csi")
    lines = [
        FLOCKING_BEGIN,
        f"Mean ± std over {' / '.join(map(str, seeds))} seeds ({metas['fig7']['scale']} scale, "
        f"{_variant_of(metas['fig7'])}; Figs. 7 and 8 are the paper's Fig. 4a-b):",
        "",
        "| test channel | " + " | ".join(METHOD_LABELS[m] for m in methods) + " |",
        "|---" * (len(methods) + 1) + "|",
    ]
    for i, (fig, panel, x, label) in enumerate(FLOCKING_ROWS):
        cell = {r["method"]: r for r in summaries[fig] if r["panel"] == panel and r["x"] == x}
        if not cell:
            raise ValueError(f"{report_dir}: {fig} has no point {panel} = {x:g}")
        row = ["" if (m in CHANNEL_FREE and i) else (_fmt(cell[m]) if m in cell else "-") for m in methods]
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    return "\n".join([*lines, FLOCKING_END])


def _replace_block(text: str, path: Path, begin: str, end: str, block: str) -> str:
    if text.count(begin) != 1 or text.count(end) != 1:
        raise ValueError(f"{path} needs exactly one {begin} ... {end} block")
    head, rest = text.split(begin, 1)
    return head + block + rest.split(end, 1)[1]


def update_readme(report_dir: Path, readme: Path, link: str = "docs/reproduce/REPORT.md") -> bool:
    """Replace the results block and/or the flocking table of ``readme`` (whichever it has; at
    least one); returns True when the file changed."""
    text = Path(readme).read_text()
    has_results, has_flocking = (BEGIN in text or END in text), (FLOCKING_BEGIN in text or FLOCKING_END in text)
    if not (has_results or has_flocking):
        raise ValueError(f"{readme} has no {BEGIN} ... {END} or {FLOCKING_BEGIN} ... {FLOCKING_END} block")
    new = text
    if has_results:
        new = _replace_block(new, readme, BEGIN, END, results_block(report_dir, link))
    if has_flocking:
        new = _replace_block(new, readme, FLOCKING_BEGIN, FLOCKING_END, flocking_table(report_dir))
    if new == text:
        return False
    Path(readme).write_text(new)
    return True


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print("usage: python -m airgnn_mesh.experiments.readme_table REPORT_DIR FILE.md [FILE.md ...]", file=sys.stderr)
        return 2
    for name in argv[1:]:
        changed = update_readme(Path(argv[0]), Path(name))
        print(f"{name}: generated blocks {'updated' if changed else 'already up to date'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
