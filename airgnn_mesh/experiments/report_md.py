"""DIR/REPORT.md: what ran, the figures, and every Sec. VII claim with its numbers and verdict.

Built from the ``figN.json`` summaries and ``calls.json`` found in DIR, so figures reproduced
by separate ``reproduce`` calls into one DIR all appear in one report; a variant's outputs in
``DIR/<variant>/`` get their verdicts beside the reference's (:mod:`.variant_report`).
Commands are shown with their output directories relative to the repository, or by their name
when outside it (:func:`portable_command`): a report names no absolute path of the machine.
"""

from __future__ import annotations

import functools
import json
import subprocess
from pathlib import Path

from .claims import (
    DEGENERATE_ENTROPY,
    FAILS,
    HOLDS,
    INCONCLUSIVE,
    NEAR_CHANCE,
    NOT_RUN,
    STATUSES,
    THEORY_PANELS,
    UNTESTABLE,
    bound_ratios,
    evaluate_claims,
    theory_slopes,
)
from .figures import FIGURE_NAMES, FIGURES, figure_setting, paper_label
from .stats import ALPHA, t_quantile
from .tables import expert_gap, read_summary_json
from .variant_report import variant_sections
from .variants import DEFAULT_VARIANT, VARIANTS

CALLS_NAME = "calls.json"


@functools.lru_cache(maxsize=1)
def _repository_root() -> Path:
    """The git work tree of the current directory (the directory itself outside git)."""
    try:
        r = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return Path.cwd().resolve()
    return Path(r.stdout.strip()).resolve() if r.returncode == 0 and r.stdout.strip() else Path.cwd().resolve()


def portable_command(command: str, root: Path | None = None) -> str:
    """``command`` with every absolute path made relative to the repository ``root`` (default: the
    git work tree of the current directory), or, outside it, replaced by its last component."""
    base = Path(root).resolve() if root is not None else _repository_root()
    words = []
    for word in command.split(" "):
        if word.startswith("/"):
            path = Path(word)
            try:
                word = path.resolve().relative_to(base).as_posix() or "."
            except ValueError:
                word = path.name or word
        words.append(word)
    return " ".join(words)


def _cell(text: str) -> str:
    """Text safe inside a Markdown table cell."""
    return text.replace("|", "\\|")


def load_summaries(out: Path) -> tuple[dict[str, list[dict]], dict[str, dict]]:
    summaries, metas = {}, {}
    for name in FIGURE_NAMES:
        p = out / f"{FIGURES[name].slug}.json"
        if p.is_file():
            d = read_summary_json(p)
            summaries[name], metas[name] = d["rows"], d["meta"]
    return summaries, metas


def _counts(verdicts: list, source: str | None = None) -> str:
    sel = [v for c, v in verdicts if source is None or c.source == source]
    n = {s: sum(1 for v in sel if v.status == s) for s in STATUSES}
    return (
        f"**{n[HOLDS]} hold**, **{n[FAILS]} do not hold**, **{n[INCONCLUSIVE]} inconclusive**, "
        f"**{n[UNTESTABLE]} untestable**, {n[NOT_RUN]} not run"
    )


def _theory_section(summary: list[dict], meta: dict) -> list[str]:
    lines = [
        "## Theory check (Fig. 11)",
        "",
        "Theorem 1's right side (leading terms, the paper's constants) against the measured left side, for "
        "the filter alpha_k = 2^-(k+1) (|f| <= 1 - 2^-6 on [-1, 1]^5; C_L on that domain) and symmetric fading "
        "(`airgnn_mesh/experiments/theory.py`). Constants (each seed has its own SBM graph, n = 50; one row "
        "per distinct set):",
        "",
    ]
    consts = meta.get("theory_constants") or []
    if consts:
        lines += [
            "| C_L | C1 = (n+K-1) C_L^2 | C2 = n d C_L^2 | C3 = n C_L^2 | max degree d | eps_abs / eps |",
            "|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {c['C_L']:.4g} | {c['C1']:.4g} | {c['C2']:.4g} | {c['C3']:.4g} | {c['max_degree']} "
            f"| {c['eps_abs_factor']:.4g} |"
            for c in consts
        ]
        lines.append("")
    for panel, what in THEORY_PANELS:
        x, r = bound_ratios(summary, panel)
        if x.size:
            lines.append(
                f"* {what}: measured / bound per point (seed mean) "
                + ", ".join(f"{xi:g}: {ri:.3g}" for xi, ri in zip(x, r.mean(axis=1)))
            )
    lines += [
        "",
        "Log-log least-squares slope of the measured deviation per seed (2 for any filter, to leading order):",
        "",
    ]
    for panel, what in THEORY_PANELS:
        s = theory_slopes(summary, panel)
        if s:
            lines.append(f"* {what}: slopes {', '.join(f'{v:.3f}' for v in s)}")
    return lines + [""]


def _expert_section(summaries: dict[str, list[dict]]) -> list[str]:
    """Flocking: the ideal-trained controller on the ideal channel against the expert, per seed.

    Both are rolled out from the same test states; the expert uses every robot's velocity (global
    information), the controller only its K-hop neighbourhood, so a gap remains by construction.
    """
    gap = expert_gap(summaries)
    if gap is None:
        return []
    seeds, lv, ev, ratio = gap["seeds"], gap["learned"], gap["expert"], gap["ratio"]
    return [
        "## Flocking: the learned controller against the expert",
        "",
        "Velocity variance (m^2/s^2, mean over the trajectory and the test trajectories) of the GNN trained and "
        "tested on the ideal channel, and of the expert rolled out from the same test states (the expert sees every "
        f"robot, the GNN its K-hop neighbourhood), over {len(seeds)} seed(s):",
        "",
        f"* learned: {lv.mean():.4f} ± {lv.std(ddof=1) if lv.size > 1 else 0.0:.4f}; expert: {ev.mean():.4f} ± "
        f"{ev.std(ddof=1) if ev.size > 1 else 0.0:.4f}; learned / expert per seed: "
        + ", ".join(f"{v:.3f}" for v in ratio)
        + f" (mean {ratio.mean():.3f})",
        "",
    ]


def _calls_section(out: Path) -> list[str]:
    path = out / CALLS_NAME
    if not path.is_file():
        return []
    calls = json.loads(path.read_text())
    lines = [
        "## Calls",
        "",
        "Every `reproduce` call behind these outputs, including calls into directories joined by "
        "`reproduce-merge` (a unit computed once is cached for later calls into the same directory):",
        "",
        "| started | command | code revision | units computed | wall | status |",
        "|---|---|---|---|---|---|",
    ]
    for c in calls:
        wall, command = c.get("wall_seconds"), _cell(portable_command(c.get("command", "?")))
        lines.append(
            f"| {c.get('started', '?')} | `{command}` | {c.get('revision', '?')} "
            f"| {c.get('units_computed', '-')} | {'-' if wall is None else f'{wall / 60:.1f} min'} "
            f"| {_call_status(c.get('status', '?'))} |"
        )
    return lines + [""]


def _call_status(status: str) -> str:
    """A call's status as the table shows it: a record still "running" when the report is written
    is one whose process ended without writing its end (killed, or its machine gone): the units it
    finished are cached and count; a later call resumed from them."""
    return "ended without a record (killed)" if status == "running" else status


def _figures_section(metas: dict[str, dict]) -> list[str]:
    """The table of figures (with the paper figure and panel each reproduces and its fixed channel),
    the provenance of those fixed values, and the PNGs."""
    lines = [
        "## Figures",
        "",
        "| figure | paper | fixed channel | scale | seeds | units | trainings converged | compute s (sum over its "
        "units) | last command | revision | CSV | PNG |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in FIGURE_NAMES:
        spec = FIGURES[name]
        if name not in metas:
            lines.append(
                f"| {name}: {_cell(spec.title)} | {spec.paper} | - | - | - | - | - | - | - | - | - | not run |"
            )
            continue
        m = metas[name]
        conv = m.get("trainings_converged")
        conv_s = f"{conv[0]} of {conv[1]}" if conv and conv[1] else "-"
        setting = figure_setting(name, str(m.get("scale")), m.get("variant", DEFAULT_VARIANT)) or "-"
        lines.append(
            f"| {name}: {_cell(spec.title)} | {spec.paper} | {setting} | {m.get('scale')} | {m.get('n_seeds')} "
            f"| {m.get('units')} | {conv_s} | {m.get('compute_seconds', 0):.0f} "
            f"| `{_cell(portable_command(str(m.get('command', '-'))))}` | {m.get('revision', '-')} "
            f"| [{spec.slug}.csv]({spec.slug}.csv) | [{spec.slug}.png]({spec.slug}.png) |"
        )
    lines += ["", "Where the fixed values come from (the paper numbers its experiment figures 2-5, with panels):", ""]
    lines += [f"* {name} ({paper_label(name)}): {FIGURES[name].why}" for name in FIGURE_NAMES if name in metas]
    lines += ["", *[f"![{name}]({FIGURES[name].slug}.png)" for name in FIGURE_NAMES if name in metas], ""]
    return lines


def rule_text() -> str:
    """The decision rule of the marks and verdicts, as REPORT.md states it."""
    return (
        "Rule: per seed, the paired difference that the claim predicts to be positive (the methods of one seed share "
        f"its data, graph and test draws); a two-sided Student t test of its mean over the n seeds, n - 1 degrees of "
        f"freedom, at {ALPHA:g}: `+` when the mean is significantly above 0, `-` when significantly below, `~` "
        f"otherwise (one seed: always `~`). With 10 seeds a mark needs |mean| > {t_quantile(10):.3f} standard errors, "
        f"with 5 seeds {t_quantile(5):.3f}, with 2 seeds {t_quantile(2):.1f}. The family of comparisons is one claim: "
        "its marks are Holm-corrected over the tests behind its verdict (column *tests*), so the chance that any mark "
        f"of a verdict is wrong is at most {ALPHA:g} whatever the dependence between its points; claims are not "
        "corrected against each other (each is a statement of its own, and no conclusion here combines several). "
        "A 'consistently' claim holds when all points are `+` and does not hold when any is `-`; 'in most cases' "
        "needs more than half `+`; trends compare the ends of the grid; 'first increases then decreases' needs an "
        "interior optimum `+` against both ends. Source localization: a point whose baseline is degenerate "
        f"(normalized entropy of its predicted classes below {DEGENERATE_ENTROPY:.2f}: fewer than two effective "
        f"classes of ten) is marked `d`, one where both sides are within {NEAR_CHANCE:g} of chance `c`; neither is "
        "tested or counted (a win there only shows that a model beats chance), and a claim with no point left, a "
        "trend whose better end (by the claim) is at chance or degenerate, or an optimum of a curve at chance "
        "everywhere is **untestable**. Values are mean±std over seeds. *Source*: `paper` claims quote Sec. VII (the "
        "sentence is under Evidence); `added` checks are this project's (including the Theorem 1 check: the paper "
        "proves the theorem but reports no experiment on it)."
    )


def _claims_section(verdicts: list) -> list[str]:
    lines = [
        "## Claims",
        "",
        rule_text(),
        "",
        "| # | figure | source | claim | tests | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for i, (c, v) in enumerate(verdicts, 1):
        lines.append(
            f"| {i} | {c.figure} ({paper_label(c.figure)}) | {c.source} | {_cell(c.text)} | {v.tests} "
            f"| **{v.status}** |"
        )
    lines += ["", "### Evidence", ""]
    for i, (c, v) in enumerate(verdicts, 1):
        why = "the paper: " if c.source == "paper" else "added: "
        lines += [
            f"{i}. **{v.status}** ({c.figure}, {c.source}) {c.text}",
            f'   - {why}"{c.quote}"' if c.source == "paper" else f"   - {why}{c.quote}",
            f"   - {v.evidence}",
            "",
        ]
    return lines


def _variant_line(metas: dict[str, dict]) -> list[str]:
    """For a variant's own report: which variant, and what it changes."""
    names = {m.get("variant", DEFAULT_VARIANT) for m in metas.values()}
    if names == {DEFAULT_VARIANT} or len(names) != 1:
        return []
    v = VARIANTS.get(names.pop())
    return [f"Variant **{v.name}** ({v.title}): {v.changes}.", ""] if v else []


def write_report(out: Path) -> Path:
    out = Path(out)
    summaries, metas = load_summaries(out)
    verdicts = evaluate_claims(summaries)
    lines = [
        "# Reproduction report (paper Sec. VII)",
        "",
        "Generated by `airgnn-mesh reproduce`; numbers from the CSVs next to this file. Scales, grids, timings and "
        "a discussion of the verdicts (why a claim does not hold): `docs/reproduce.md` in the repository.",
        "",
        *_variant_line(metas),
        f"The paper's claims: {_counts(verdicts, 'paper')}. Added checks: {_counts(verdicts, 'added')}.",
        "",
        *_figures_section(metas),
        *_calls_section(out),
    ]
    if "fig11" in summaries:
        lines += _theory_section(summaries["fig11"], metas.get("fig11", {}))
    lines += _expert_section(summaries)
    lines += _claims_section(verdicts)
    lines += variant_sections(out, summaries, metas, verdicts)
    path = out / "REPORT.md"
    path.write_text("\n".join(lines))
    return path
