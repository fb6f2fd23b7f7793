"""REPORT.md beside a variant: the verdicts under the reference and under variant V, one mechanism for
every variant; reports and call logs name no absolute path of the machine."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from airgnn_mesh.cli import main
from airgnn_mesh.experiments import claims as C
from airgnn_mesh.experiments.readme_table import results_block
from airgnn_mesh.experiments.report_md import portable_command
from airgnn_mesh.experiments.tables import summarize
from airgnn_mesh.experiments.variant_report import restrict


def test_portable_command_makes_paths_relative_to_the_repository_or_names_them(tmp_path):
    root = tmp_path / "repo"
    (root / "docs").mkdir(parents=True)
    cmd = f"airgnn-mesh reproduce 2 --scale tiny --out {root}/docs/reproduce --ray-address auto"
    assert portable_command(cmd, root) == "airgnn-mesh reproduce 2 --scale tiny --out docs/reproduce --ray-address auto"
    elsewhere = tmp_path / "elsewhere" / "std-s5"  # an absolute path outside the repository: its name only
    assert portable_command(f"airgnn-mesh reproduce 2 --out {elsewhere}", root).endswith("--out std-s5")
    assert portable_command("airgnn-mesh reproduce 2 --out runs/a", root).endswith("--out runs/a")  # as given


def test_restrict_recomputes_the_summary_over_a_subset_of_seeds():
    rows = [{"panel": "beta", "x": 1.0, "method": "m", "seed": s, "value": v} for s, v in enumerate([0.1, 0.3, 0.9])]
    (r,) = restrict(summarize(rows), {0, 1})
    assert r["values"] == {0: 0.1, 1: 0.3} and r["mean"] == pytest.approx(0.2) and r["n"] == 2


@pytest.fixture(scope="module")
def reference_with_a_variant(tmp_path_factory) -> Path:
    """Fig. 2 at the tiny scale, 2 seeds, in REF, and under the bias-free variant in REF/bias-free."""
    ref = tmp_path_factory.mktemp("variants") / "ref"
    base = ["reproduce", "2", "--scale", "tiny", "--seeds", "2", "--jobs", "1"]
    argv = sys.argv
    try:
        for call in ([*base, "--out", str(ref)], [*base, "--variant", "bias-free", "--out", str(ref / "bias-free")]):
            sys.argv = ["airgnn-mesh", *call]  # the command line the call log records, as typed
            assert main(call) == 0
    finally:
        sys.argv = argv
    assert main(["reproduce-merge", str(ref), "--out", str(ref)]) == 0  # the reference report, now beside it
    return ref


def test_the_report_sets_each_claim_of_the_variants_figures_beside_the_reference(reference_with_a_variant):
    ref = reference_with_a_variant
    report = (ref / "REPORT.md").read_text()
    assert "## Verdicts under the variants" in report
    assert "### Bias-free filters and readout (eq. 7) (`bias-free`: fig2 (paper Fig. 2b))" in report
    section = report.split("### Bias-free filters and readout")[1]
    header = "| # | figure | claim | reference, all seeds | reference, seeds 0, 1 | bias-free | moves |"
    assert header in section
    fig2 = [i for i, c in enumerate(C.claims(), 1) if c.figure == "fig2"]
    rows = [line for line in section.splitlines() if line.startswith("| ") and line[2:3].isdigit()]
    assert [int(r.split("|")[1]) for r in rows] == fig2  # one row per claim of Fig. 2, nothing else
    assert all(r.split("|")[-2].strip() in ("no", "**yes**") for r in rows)
    assert f"{fig2[0]}. " in section and "   - bias-free: **" in section and "   - reference, seeds 0, 1: **" in section
    own = (ref / "bias-free" / "REPORT.md").read_text()
    assert "Variant **bias-free**" in own and "model.bias = false" in own
    meta = json.loads((ref / "bias-free" / "fig2_accuracy_vs_beta.json").read_text())["meta"]
    assert meta["variant"] == "bias-free"


def test_reports_and_call_logs_name_no_absolute_path(reference_with_a_variant):
    ref = reference_with_a_variant
    for name in ("REPORT.md", "calls.json", "fig2_accuracy_vs_beta.json"):
        for d in (ref, ref / "bias-free"):
            text = (d / name).read_text()
            assert str(ref.parent) not in text, f"{d / name} names an absolute path"
    calls = json.loads((ref / "calls.json").read_text())
    assert [c["command"] for c in calls] == ["airgnn-mesh reproduce 2 --scale tiny --seeds 2 --jobs 1 --out ref"]


def test_the_readme_block_names_the_variant_of_each_table_and_the_variants_beside_it(reference_with_a_variant):
    block = results_block(reference_with_a_variant, "REPORT.md")
    assert "fig2 (paper Fig. 2b; mean ± std over 2 seeds, tiny scale, variant preconditioned (the reference)" in block
    assert "* variant bias-free (bias-free filters and readout (eq. 7)): fig2 (paper Fig. 2b), 2 seeds;" in block


def test_a_variant_is_not_joined_with_the_reference(reference_with_a_variant, tmp_path, capsys):
    ref = reference_with_a_variant
    assert main(["reproduce-merge", str(ref), str(ref / "bias-free"), "--out", str(tmp_path / "x")]) == 2
    assert "cannot merge variants" in capsys.readouterr().err


def _flocking(values: dict[str, list[float]]) -> list[dict]:
    """Fig. 7 rows: per method the per-seed values at beta = 0.5 and 1 (a small per-seed jitter)."""
    rows = [
        {"panel": "beta", "x": x, "method": m, "seed": s, "value": v + 0.001 * ((s * 7 + i) % 3)}
        for m, vals in values.items()
        for i, x in enumerate((0.5, 1.0))
        for s, v in enumerate(vals)
    ]
    return summarize(rows)


def test_a_variant_is_judged_on_its_own_seeds_of_the_reference_and_shows_the_expert_gap():
    from airgnn_mesh.experiments.variant_report import variant_section
    from airgnn_mesh.experiments.variants import VARIANTS

    common = {"ideal": [0.25] * 5, "gnn-air": [0.30] * 5, "airgnn-csi": [0.28] * 5, "expert": [0.20] * 5}
    ref = _flocking({**common, "airgnn-nocsi": [0.25, 0.25, 0.25, 0.40, 0.40]})  # seeds 3, 4 turn it round
    var = _flocking({**{k: v[:3] for k, v in common.items()}, "ideal": [0.22] * 3, "airgnn-nocsi": [0.35] * 3})
    ref_summaries, var_summaries = {"fig7": ref}, {"fig7": var}
    meta = {"scale": "standard", "seeds": [0, 1, 2]}
    lines = variant_section(
        VARIANTS["flocking-paper-data"],
        (ref_summaries, {"fig7": {"scale": "standard"}}, C.evaluate_claims(ref_summaries)),
        (var_summaries, {"fig7": meta}),
    )
    row = next(line for line in lines if line.startswith("| 23 |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[3:] == ["inconclusive", "holds", "**does not hold**", "**yes**"], cells
    moved = sum(line.startswith("| ") and line.endswith("| **yes** |") for line in lines)
    assert moved >= 1 and f"{moved} verdict(s) move with the variant on the same seeds." in lines
    expert = next(line for line in lines if line.startswith("Flocking, the GNN trained and tested ideal"))
    assert "(mean 1.249); variant learned 0.2210, expert 0.2010" in expert and expert.endswith("(mean 1.100).")
