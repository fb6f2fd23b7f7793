"""REPORT.md's verdicts under each variant, beside the reference's (one mechanism for every variant).

A reference output directory ``DIR`` (the default variant) may hold one subdirectory per variant,
``DIR/<variant>/``: a ``reproduce --variant V`` output (or a ``reproduce-merge`` of several). For
every variant found there, the report gets a section with one row per claim of the figures computed
under it: the reference's verdict over all its seeds, the reference's verdict on the variant's seeds
only (the same seeds, so the two differ by the variant's choice alone), the variant's verdict, and
under the table the numbers behind the last two.
"""

from __future__ import annotations

from pathlib import Path

from .claims import Claim, Verdict, evaluate_claims
from .figures import FIGURES, figure_setting, paper_label
from .tables import expert_gap, read_summary_json, summarize
from .variants import DEFAULT_VARIANT, VARIANTS, Variant


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def restrict(summary: list[dict], seeds: set[int]) -> list[dict]:
    """The summary rows of a figure over ``seeds`` only (mean and std recomputed)."""
    rows = [
        {"panel": r["panel"], "x": r["x"], "method": r["method"], "seed": s, "value": v}
        for r in summary
        for s, v in r["values"].items()
        if s in seeds
    ]
    return summarize(rows)


def load_variant(out: Path, variant: Variant) -> tuple[dict[str, list[dict]], dict[str, dict]]:
    """The figure summaries and metas of ``out/<variant>/`` whose meta names that variant."""
    summaries, metas = {}, {}
    for name, spec in FIGURES.items():
        p = Path(out) / variant.name / f"{spec.slug}.json"
        if p.is_file():
            d = read_summary_json(p)
            if d["meta"].get("variant", DEFAULT_VARIANT) == variant.name:
                summaries[name], metas[name] = d["rows"], d["meta"]
    return summaries, metas


def _seed_text(seeds: list[int]) -> str:
    if not seeds:
        return "no seeds"
    if seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return "seed" + ("s " if len(seeds) > 1 else " ") + ", ".join(map(str, seeds))


def variant_section(
    variant: Variant,
    ref: tuple[dict[str, list[dict]], dict[str, dict], list[tuple[Claim, Verdict]]],
    var: tuple[dict[str, list[dict]], dict[str, dict]],
) -> list[str]:
    """One variant's section: (reference summaries, metas, verdicts) against (variant summaries, metas)."""
    ref_summaries, ref_metas, ref_verdicts = ref
    var_summaries, var_metas = var
    figs = [f for f in FIGURES if f in var_summaries and f in variant.figures]  # others repeat the reference
    seeds = sorted({int(s) for f in figs for s in var_metas[f].get("seeds", [])})
    same = {f: restrict(ref_summaries[f], set(seeds)) for f in figs if f in ref_summaries}
    ref_same = evaluate_claims(same)
    var_verdicts = evaluate_claims(var_summaries)
    scales = sorted({str(var_metas[f].get("scale")) for f in figs})
    ref_scales = sorted({str(ref_metas[f].get("scale")) for f in figs if f in ref_metas})
    lines = [
        f"### {variant.title} (`{variant.name}`: {', '.join(f'{f} ({paper_label(f)})' for f in figs)})",
        "",
        f"Changes: {variant.changes}. Why: {variant.why}. Outputs: [{variant.name}/REPORT.md]"
        f"({variant.name}/REPORT.md), scale {', '.join(scales)}, {_seed_text(seeds)}.",
    ]
    if scales != ref_scales:
        lines[-1] += f" **The reference is at scale {', '.join(ref_scales) or '-'}: the verdicts do not compare.**"
    settings = [f"{f}: {figure_setting(f, scales[0], variant.name)}" for f in figs if figure_setting(f, scales[0])]
    if settings:
        lines[-1] += " Fixed channel under the variant: " + "; ".join(settings) + "."
    lines += [
        "",
        f"| # | figure | claim | reference, all seeds | reference, {_seed_text(seeds)} | {variant.name} | moves |",
        "|---|---|---|---|---|---|---|",
    ]
    evidence, moved = [], 0
    for i, ((c, all_v), (_, same_v), (_, var_v)) in enumerate(zip(ref_verdicts, ref_same, var_verdicts), 1):
        if c.figure not in figs:
            continue
        moved += same_v.status != var_v.status
        moves = "**yes**" if same_v.status != var_v.status else "no"
        lines.append(
            f"| {i} | {c.figure} | {_cell(c.text)} | {all_v.status} | {same_v.status} | **{var_v.status}** | {moves} |"
        )
        evidence += [
            f"{i}. {c.text}",
            f"   - reference, {_seed_text(seeds)}: **{same_v.status}**: {same_v.evidence}",
            f"   - {variant.name}: **{var_v.status}**: {var_v.evidence}",
            "",
        ]
    lines += ["", f"{moved} verdict(s) move with the variant on the same seeds.", ""]
    lines += _expert_lines(same, var_summaries, seeds)
    lines += ["The numbers behind both:", "", *evidence]
    return lines


def _expert_lines(ref_same: dict[str, list[dict]], var_summaries: dict[str, list[dict]], seeds: list[int]) -> list[str]:
    """Flocking: the learned controller against the expert, under the reference and the variant."""
    ref, var = expert_gap(ref_same), expert_gap(var_summaries)
    if ref is None or var is None:
        return []

    def fmt(g: dict) -> str:
        ratios = ", ".join(f"{v:.3f}" for v in g["ratio"])
        return (
            f"learned {g['learned'].mean():.4f}, expert {g['expert'].mean():.4f}, learned / expert {ratios} "
            f"(mean {g['ratio'].mean():.3f})"
        )

    return [
        f"Flocking, the GNN trained and tested ideal against the expert (velocity variance, m^2/s^2; "
        f"{_seed_text(seeds)}): reference {fmt(ref)}; variant {fmt(var)}.",
        "",
    ]


def variant_sections(
    out: Path, ref_summaries: dict[str, list[dict]], ref_metas: dict[str, dict], ref_verdicts: list
) -> list[str]:
    """Every variant found under ``out`` (``out/<name>/``), each against the reference in ``out``."""
    found = []
    for name, variant in VARIANTS.items():
        if name == DEFAULT_VARIANT or not (Path(out) / name).is_dir():
            continue
        var = load_variant(out, variant)
        if set(var[0]) & set(variant.figures):
            found.append(variant_section(variant, (ref_summaries, ref_metas, ref_verdicts), var))
    if not found:
        return []
    lines = [
        "## Verdicts under the variants",
        "",
        'Each variant changes one choice of the reference (docs/reproduce.md, "Variants") and was computed for the '
        "figures that choice can move, into its own directory next to this report. Per claim of those figures: the "
        "reference's verdict over all its seeds, the reference's verdict on the variant's seeds only (so that it "
        "differs from the variant's by the variant's choice alone, not by the number of seeds), and the variant's; "
        "*moves* compares the last two.",
        "",
    ]
    for section in found:
        lines += section
    return lines
