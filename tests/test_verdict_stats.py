"""The marks behind the verdicts: Student t with n - 1 degrees of freedom, Holm within a claim."""

from __future__ import annotations

import math

import numpy as np
import pytest

from airgnn_mesh.experiments import claims as C
from airgnn_mesh.experiments.stats import Family, holm, mark, paired_test, t_quantile
from airgnn_mesh.experiments.tables import summarize


def test_t_quantiles_are_students_with_n_minus_1_degrees_of_freedom():
    assert t_quantile(10) == pytest.approx(2.2622, abs=1e-4)
    assert t_quantile(5) == pytest.approx(2.7764, abs=1e-4)
    assert t_quantile(2) == pytest.approx(12.7062, abs=1e-4)
    assert t_quantile(1) == math.inf


def test_a_mark_needs_the_t_quantile_not_two_standard_errors():
    rng = np.random.default_rng(0)
    e = rng.standard_normal(10)
    e = (e - e.mean()) / e.std(ddof=1)  # mean 0, sd 1: se = 1 / sqrt(10)
    se = 1 / math.sqrt(10)
    for t_value, want in ((2.1, 0), (2.4, 1), (-2.4, -1)):  # 2 se < 2.1 se < 2.262 se < 2.4 se
        test = paired_test(t_value * se + e)
        assert test.se == pytest.approx(se) and mark(test) == want
    assert paired_test([0.3]).p == 1.0 and mark(paired_test([0.3])) == 0  # one seed: no spread
    assert mark(paired_test([0.2, 0.2, 0.2])) == 1 and mark(paired_test([0.0, 0.0])) == 0  # no spread
    assert mark(paired_test(0.03 + 0.1 * e, null=0.02)) == 0 and mark(paired_test(0.2 + 0.1 * e, null=0.02)) == 1


def test_holm_by_hand_and_the_family_marks_with_the_adjusted_p_values():
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.001]) == pytest.approx([0.5, 0.002])
    e = np.random.default_rng(2).standard_normal(10)
    e = (e - e.mean()) / e.std(ddof=1)
    # a strong test, and two at t = 2.5 (p = 0.034 each): Holm multiplies the smallest by 3, then 2, then 1
    tests = [paired_test(d) for d in ([0.10, 0.12, 0.11, 0.13, 0.09], 2.5 / math.sqrt(10) + e, 2.5 / math.sqrt(10) - e)]
    family = Family()
    with family.recording():
        raw = [mark(t) for t in tests]
    with family.adjusting():
        adjusted = [mark(t) for t in tests]
    assert family.size == 3 and tests[1].p == pytest.approx(tests[2].p) and tests[1].p < 0.05 < 2 * tests[1].p
    assert raw == [1, 1, 1] and adjusted == [1, 0, 0]


def test_a_claim_whose_points_pass_alone_is_inconclusive_after_holm():
    """Claim 5 (no CSI consistently beats the GNN over the channel) on three points at t = 2.5 each:
    every point passes its own 5% test, but not Holm over the claim's three."""
    e = np.random.default_rng(1).standard_normal(10)
    e = (e - e.mean()) / e.std(ddof=1)
    d = 2.5 / math.sqrt(10) + e  # t = 2.5: p = 0.034 alone, 0.10 after Holm over 3
    rows = [
        {"panel": "beta", "x": x, "method": m, "seed": s, "value": 0.5 + (0.01 * d[s] if m == "airgnn-nocsi" else 0)}
        for x in (0.5, 1.0, 2.0)
        for m in ("airgnn-nocsi", "gnn-air")
        for s in range(10)
    ]
    summary = summarize(rows)
    alone = C.better(summary, "beta", "airgnn-nocsi", "gnn-air")
    assert alone.status == C.HOLDS  # uncorrected, outside a claim's family
    claim, verdict = C.evaluate_claims({"fig2": summary})[4]
    assert claim.text.startswith("The AirGNN without CSI consistently outperforms")
    assert verdict.status == C.INCONCLUSIVE and verdict.tests == 3 and "[~]" in verdict.evidence
