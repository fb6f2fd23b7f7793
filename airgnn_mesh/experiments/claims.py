"""The qualitative claims of Sec. VII, tested on our numbers.

Every claim is either the paper's (``source = "paper"``, with the sentence it tests) or added
by this project (``"added"``, with why). Verdicts: holds / does not hold / inconclusive /
untestable / not run.

Decision rule (stated in REPORT.md). Every test reduces to per-seed paired differences d_s
(the methods of one seed share its data, graph and test draws), oriented so that d > 0 is
what the claim says, and is a two-sided Student t test of mean(d) with S - 1 degrees of freedom
at 5%, Holm-corrected over the tests of one claim (:mod:`.stats`):

* ``+`` (supports) when the mean is significantly above 0, ``-`` (contradicts) when significantly
  below, ``~`` otherwise; with one seed there is no spread and every comparison is ``~``.
* "consistently" claims hold when every point is ``+``, do not hold when any point is ``-``;
  "in most cases" claims hold when more than half of the points are ``+`` and do not hold when
  at least half are ``-``; trends compare the two ends of the grid; "first increases then
  decreases" needs the peak of the seed mean inside the grid, ``+`` against both ends.
* Source localization only: a point where the baseline of a comparison is *degenerate* (its
  predicted classes have a normalized entropy below ``DEGENERATE_ENTROPY``, fewer than two
  effective classes of ten: it predicts about one class) or where both sides are at chance
  (within ``NEAR_CHANCE`` of 0.1) is marked ``d`` resp. ``c`` and not counted: a win there only
  shows that a model beats chance. A claim none of whose points count, a trend whose better end
  (by the claim) is at chance or degenerate, or an optimum over a curve that is at chance
  everywhere is ``untestable``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..convergence import CONVERGED_TOL, CONVERGED_WINDOW, MIN_LATE_POINTS
from .figures import entropy_panel
from .stats import Family, mark, paired_test
from .tables import series
from .theory import fit_loglog_slope

CHANCE = 0.1  # source localization: 10 communities
GOOD_MARGIN = 0.1  # "maintains a good performance": worst point at least this far above chance
NEAR_CHANCE = 0.05  # "close to a random classifier": within this of chance
DEGENERATE_ENTROPY = math.log(2) / math.log(10)  # < 2 effective predicted classes of 10
HOLDS, FAILS, INCONCLUSIVE, UNTESTABLE, NOT_RUN = "holds", "does not hold", "inconclusive", "untestable", "not run"
STATUSES = (HOLDS, FAILS, INCONCLUSIVE, UNTESTABLE, NOT_RUN)


@dataclass
class Verdict:
    """A claim's verdict; ``tests``: the t tests of its family (set by :func:`evaluate_claims`)."""

    status: str
    evidence: str
    tests: int = 0


def paired(d: np.ndarray, null: float = 0.0) -> tuple[float, float, int]:
    """(mean, standard error, mark) of per-seed differences against ``null``: the mark is +1, -1 or 0
    by a two-sided t test at ``ALPHA`` (Holm-corrected within the claim being evaluated; module doc)."""
    test = paired_test(d, null)
    return test.mean, test.se, mark(test, null)


def _mark(sign: int) -> str:
    return {1: "+", -1: "-", 0: "~"}[sign]


def _ms(v: np.ndarray) -> str:
    v = np.asarray(v, dtype=float)
    return f"{v.mean():.3g}±{v.std(ddof=1) if v.size > 1 else 0.0:.2g}"


def _diff(m: float, se: float) -> str:
    return f"{m:+.3g} (se {se:.2g})" if math.isfinite(se) else f"{m:+.3g} (1 seed)"


def _aligned(summary: list[dict], panel: str, a: str, b: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xa, ya, sa = series(summary, panel, a)
    xb, yb, sb = series(summary, panel, b)
    xs = np.array(sorted(set(xa.tolist()) & set(xb.tolist())))
    seeds = sorted(set(sa) & set(sb))
    if xs.size == 0 or not seeds:
        return xs, np.zeros((0, 0)), np.zeros((0, 0))
    pick = lambda x, y, s: np.array([[y[list(x).index(v), s.index(k)] for k in seeds] for v in xs])  # noqa: E731
    return xs, pick(xa, ya, sa), pick(xb, yb, sb)


def mean_entropy(summary: list[dict], panel: str, method: str) -> dict[float, float]:
    """x -> seed-mean prediction entropy of ``method`` (empty: not a classification panel)."""
    ep = entropy_panel(panel)
    return {r["x"]: r["mean"] for r in summary if r["panel"] == ep and r["method"] == method}


def is_classification(summary: list[dict], panel: str) -> bool:
    """True when the panel's points carry prediction entropies (source localization)."""
    ep = entropy_panel(panel)
    return any(r["panel"] == ep for r in summary)


def at_chance(values: np.ndarray) -> bool:
    return abs(float(np.mean(values)) - CHANCE) <= NEAR_CHANCE


# --------------------------------------------------------------------------------------------
# the tests
# --------------------------------------------------------------------------------------------
def point_signs(summary: list[dict], panel: str, a: str, b: str, higher: bool = True) -> list[tuple]:
    """Per common x: (x, mark, a's per-seed values, b's) of ``a`` better than ``b``.

    ``mark`` is +1 / -1 / 0 (module doc), or "d" (b degenerate) / "c" (both at chance) on a
    classification panel: such points do not count.
    """
    xs, ya, yb = _aligned(summary, panel, a, b)
    orient = 1.0 if higher else -1.0
    classify = is_classification(summary, panel)
    ent_b = mean_entropy(summary, panel, b)
    out = []
    for i, x in enumerate(xs):
        mark: int | str
        if classify and ent_b.get(x, 1.0) < DEGENERATE_ENTROPY:
            mark = "d"  # not counted, so not tested (no place in the claim's family)
        elif classify and at_chance(ya[i]) and at_chance(yb[i]):
            mark = "c"
        else:
            mark = paired(orient * (ya[i] - yb[i]))[2]
        out.append((x, mark, ya[i], yb[i]))
    return out


def _mark_any(m: int | str) -> str:
    return m if isinstance(m, str) else _mark(m)


def better(summary: list[dict], panel: str, a: str, b: str, higher: bool = True, quantifier: str = "all") -> Verdict:
    """Method ``a`` better than ``b`` at every point (``all``) or at most points (``most``)."""
    pts = point_signs(summary, panel, a, b, higher)
    if not pts:
        return Verdict(NOT_RUN, f"no common points of {a} and {b} in panel {panel}")
    signs = [p[1] for p in pts if not isinstance(p[1], str)]
    parts = [f"{panel}={x:g}: {_ms(va)} vs {_ms(vb)} [{_mark_any(sg)}]" for x, sg, va, vb in pts]
    n_plus, n_minus = signs.count(1), signs.count(-1)
    n_deg = sum(p[1] == "d" for p in pts)
    n_chance = sum(p[1] == "c" for p in pts)
    if not signs:
        status = UNTESTABLE
    elif quantifier == "all":
        status = HOLDS if n_plus == len(signs) else FAILS if n_minus else INCONCLUSIVE
    else:
        status = HOLDS if n_plus > len(signs) / 2 else FAILS if n_minus >= len(signs) / 2 else INCONCLUSIVE
    head = f"{a} vs {b} ({'higher' if higher else 'lower'} is better; {n_plus}+ / {n_minus}- of {len(signs)} counted"
    if n_deg or n_chance:
        head += (
            f"; not counted: {n_deg} point(s) where {b} is degenerate [d] (a win there only beats chance), "
            f"{n_chance} where both are at chance [c]"
        )
    return Verdict(status, head + "): " + "; ".join(parts))


def trend(summary: list[dict], panel: str, method: str, direction: int) -> Verdict:
    """``method`` increases (direction +1) or decreases (-1) from the first to the last x."""
    x, y, seeds = series(summary, panel, method)
    if x.size < 2 or not seeds:
        return Verdict(NOT_RUN, f"{method}: fewer than two points in panel {panel}")
    curve = ", ".join(f"{xi:g}: {_ms(yi)}" for xi, yi in zip(x, y))
    if is_classification(summary, panel):
        good = -1 if direction > 0 else 0  # the end the claim says is better
        if at_chance(y[good]) or mean_entropy(summary, panel, method).get(x[good], 1.0) < DEGENERATE_ENTROPY:
            return Verdict(  # nothing to test (no place in the claim's family)
                UNTESTABLE,
                f"{method} over {panel} [{curve}]; last - first = {_ms(y[-1] - y[0])}, not tested: "
                f"at the end the claim says is better, {panel}={x[good]:g}, {method} is "
                f"{'at chance' if at_chance(y[good]) else 'degenerate'} (nothing to degrade)",
            )
    m, se, sign = paired(direction * (y[-1] - y[0]))
    return Verdict(
        {1: HOLDS, -1: FAILS, 0: INCONCLUSIVE}[sign],
        f"{method} over {panel} [{curve}]; last - first = {_diff(direction * m, se)} "
        f"in the claimed direction [{_mark(sign)}]",
    )


def peak(summary: list[dict], panel: str, method: str, higher: bool = True) -> Verdict:
    """``method`` first improves then worsens over x: the seed-mean optimum is interior and
    ``+`` against both ends (``higher=False``: a minimum, e.g. velocity variance)."""
    x, y, seeds = series(summary, panel, method)
    if x.size < 3 or not seeds:
        return Verdict(NOT_RUN, f"{method}: fewer than three points in panel {panel}")
    yo = y if higher else -y
    mean = yo.mean(axis=1)
    i = int(np.argmax(mean))
    curve = ", ".join(f"{xi:g}: {_ms(yi)}" for xi, yi in zip(x, y))
    if is_classification(summary, panel) and all(at_chance(row) for row in y):
        return Verdict(UNTESTABLE, f"{method} over {panel} [{curve}]: at chance at every point")
    if i in (0, x.size - 1):
        j = 1 + int(np.argmax(mean[1:-1]))
        _, se, sign = paired(yo[i] - yo[j])
        status = FAILS if sign == 1 else INCONCLUSIVE
        return Verdict(
            status,
            f"{method} over {panel} [{curve}]; best at the end {panel}={x[i]:g} "
            f"({'beyond' if sign == 1 else 'within'} the spread of the best interior point)",
        )
    _, _, s_left = paired(yo[i] - yo[0])
    _, _, s_right = paired(yo[i] - yo[-1])
    status = HOLDS if s_left == 1 and s_right == 1 else FAILS if -1 in (s_left, s_right) else INCONCLUSIVE
    return Verdict(
        status,
        f"{method} over {panel} [{curve}]; best at {panel}={x[i]:g}, vs first "
        f"[{_mark(s_left)}], vs last [{_mark(s_right)}]",
    )


def worst_vs(summary: list[dict], panel: str, method: str, level: float, above: bool) -> Verdict:
    """The worst grid point of ``method`` (per seed, the minimum over x) above / below ``level``."""
    x, y, seeds = series(summary, panel, method)
    if x.size == 0 or not seeds:
        return Verdict(NOT_RUN, f"no points of {method} in panel {panel}")
    worst = y.min(axis=0)  # (S,)
    m, se, sign = paired((worst - level) if above else (level - worst))
    i = int(np.argmin(y.mean(axis=1)))
    return Verdict(
        {1: HOLDS, -1: FAILS, 0: INCONCLUSIVE}[sign],
        f"{method}: worst point {_ms(worst)} (seed-mean worst at {panel}={x[i]:g}); "
        f"{'above' if above else 'below'} {level:g} by {_diff(m, se)} [{_mark(sign)}]",
    )


def close_at(summary: list[dict], panel: str, x: float, a: str, ref: str, tol: float) -> Verdict:
    """``a`` within ``tol`` below ``ref`` at ``x`` (e.g. the GNN over a mild channel vs ideal)."""
    xs, ya, yr = _aligned(summary, panel, a, ref)
    if x not in xs.tolist():
        return Verdict(NOT_RUN, f"no point {panel}={x:g}")
    i = xs.tolist().index(x)
    test = paired_test(yr[i] - ya[i], null=tol)
    m, se = test.mean, test.se
    if m <= tol:
        status = HOLDS  # within the tolerance: no test
    elif mark(test, tol) == 1:  # the gap significantly above the tolerance
        status = FAILS
    else:
        status = INCONCLUSIVE
    return Verdict(
        status, f"{panel}={x:g}: {a} {_ms(ya[i])} vs {ref} {_ms(yr[i])}; gap {_diff(m, se)}, tolerance {tol:g}"
    )


def slope_near(slopes: list[float], target: float, tol: float, what: str) -> Verdict:
    """Fitted log-log slopes (one per seed) within ``tol`` of ``target``."""
    s = np.asarray(slopes, dtype=float)
    if s.size == 0:
        return Verdict(NOT_RUN, f"no {what} slopes")
    m = float(np.mean(s - target))
    status = HOLDS if abs(m) <= tol else FAILS if np.all(np.abs(s - target) > tol) else INCONCLUSIVE
    return Verdict(
        status, f"{what}: fitted slope {_ms(s)} over {s.size} seed(s) (Theorem 1: {target:g}, tolerance ±{tol:g})"
    )


def theory_slopes(summary: list[dict], panel: str) -> list[float]:

    x, y, seeds = series(summary, panel, "measured")
    return [fit_loglog_slope(x, y[:, j])[0] for j in range(len(seeds))] if x.size >= 2 else []


THEORY_PANELS = (("mu", "1 - mu"), ("delta", "delta"), ("noise", "noise std eps"))


def bound_ratios(summary: list[dict], panel: str) -> tuple[np.ndarray, np.ndarray]:
    """(x (X,), measured / bound (X, S)) of one theory panel (empty without a bound series)."""
    x, ratio_m, ratio_b = _aligned(summary, panel, "measured", "bound")
    if x.size == 0:
        return x, np.zeros((0, 0))
    return x, ratio_m / ratio_b


def _bound_holds(summary: list[dict]) -> Verdict:
    parts, worst = [], 0.0
    for panel, what in THEORY_PANELS:
        x, r = bound_ratios(summary, panel)
        if x.size == 0:
            return Verdict(NOT_RUN, f"no bound series in panel {panel}")
        worst = max(worst, float(r.max()))
        parts.append(
            f"{what}: measured / bound {r.min():.3g} .. {r.max():.3g} over {x.size} points x {r.shape[1]} seeds"
        )
    status = HOLDS if worst <= 1.0 else FAILS
    return Verdict(status, "; ".join(parts) + f"; largest ratio {worst:.3g} (the bound holds where <= 1)")


# --------------------------------------------------------------------------------------------
# the claims of Sec. VII
# --------------------------------------------------------------------------------------------
@dataclass
class Claim:
    """One claim: ``source`` "paper" (``quote`` is the paper's sentence) or "added" (``quote`` says why)."""

    figure: str
    text: str
    check: Callable[[list[dict]], Verdict]
    source: str = "paper"
    quote: str = ""


STATIONARY = 0.2  # "approaches a stationary solution": the last third of the curve moves < 20% of the total drop


def _cost_decreases(summary: list[dict]) -> Verdict:
    parts, signs, stationary = [], [], []
    for method in ("airgnn-nocsi", "airgnn-csi"):
        x, y, seeds = series(summary, "validation cost", method)
        if x.size < 3:
            return Verdict(NOT_RUN, "no validation history")
        m, se, sign = paired(y[0] - y[-1])
        mean = y.mean(axis=1)
        k = max(2, math.ceil(x.size / 3) + 1)  # points of the last third, both ends included
        late = abs(mean[-1] - mean[-k]) / max(mean[0] - mean[-1], 1e-12)
        signs.append(sign)
        stationary.append(late < STATIONARY)
        parts.append(
            f"{method}: validation cost {_ms(y[0])} at t={x[0]:g} -> {_ms(y[-1])} at t={x[-1]:g} "
            f"(drop {_diff(m, se)} [{_mark(sign)}]); over the last third (t={x[-k]:g}..{x[-1]:g}) it moves "
            f"{late:.0%} of the drop ({'stationary' if late < STATIONARY else 'still moving'}: "
            f"threshold {STATIONARY:.0%})"
        )
    if -1 in signs:
        status = FAILS
    elif all(s == 1 for s in signs) and all(stationary):
        status = HOLDS
    else:
        status = INCONCLUSIVE
    return Verdict(status, "; ".join(parts))


def _trainings_converged(summary: list[dict]) -> Verdict:
    """Every Fig. 1 training meets ``train.convergence`` (the validation accuracy of the last
    20% of the steps within 1 point of the run's best), read from its validation curve; a
    window with fewer than ``MIN_LATE_POINTS`` validation points is too short to judge."""
    parts, n_ok, n_all = [], 0, 0
    for method in ("airgnn-nocsi", "airgnn-csi"):
        x, y, seeds = series(summary, "validation accuracy", method)
        if x.size == 0:
            return Verdict(NOT_RUN, "no validation accuracy history")
        late = x > (1.0 - CONVERGED_WINDOW) * x.max()
        if int(late.sum()) < MIN_LATE_POINTS:
            return Verdict(
                UNTESTABLE,
                f"too short to judge: {int(late.sum())} validation point(s) in the last {CONVERGED_WINDOW:.0%} of "
                f"the steps, the criterion needs {MIN_LATE_POINTS}",
            )
        gaps = y.max(axis=0) - y[late].min(axis=0)  # (S,)
        n_ok += int(np.sum(gaps <= CONVERGED_TOL))
        n_all += gaps.size
        parts.append(f"{method}: best - worst late validation accuracy per seed {', '.join(f'{g:.3f}' for g in gaps)}")
    status = HOLDS if n_ok == n_all else FAILS
    return Verdict(
        status,
        f"{n_ok} of {n_all} trainings converged (tolerance {CONVERGED_TOL:g} over the last "
        f"{CONVERGED_WINDOW:.0%} of the steps); " + "; ".join(parts),
    )


def _csi_lower_cost(summary: list[dict]) -> Verdict:
    x1, y1, s1 = series(summary, "validation cost", "airgnn-nocsi")
    x2, y2, s2 = series(summary, "validation cost", "airgnn-csi")
    seeds = sorted(set(s1) & set(s2))
    if not seeds or x1.size == 0 or x2.size == 0:
        return Verdict(NOT_RUN, "no validation history")
    a = np.array([y1[-1, s1.index(s)] for s in seeds])
    b = np.array([y2[-1, s2.index(s)] for s in seeds])
    m, se, sign = paired(a - b)
    return Verdict(
        {1: HOLDS, -1: FAILS, 0: INCONCLUSIVE}[sign],
        f"final validation cost without CSI {_ms(a)}, with CSI {_ms(b)}; difference {_diff(m, se)} [{_mark(sign)}]",
    )


def _all_of(*verdicts: Verdict) -> Verdict:
    """Combined: not run > does not hold > untestable > inconclusive > holds (all must hold)."""
    st = [v.status for v in verdicts]
    for s in (NOT_RUN, FAILS, UNTESTABLE, INCONCLUSIVE):
        if s in st:
            status = s
            break
    else:
        status = HOLDS
    return Verdict(status, " || ".join(v.evidence for v in verdicts))


Q_BEST = "The GNN without fading and noise exhibits the best performance as expected"
Q_CONSISTENT = "The AirGNN either with or without CSI consistently outperforms the GNN with fading and noise."
Q_CSI = (
    "The AirGNN with CSI exhibits a better performance than the AirGNN without CSI, when the cut-off threshold "
    "of truncated power control strategy gamma is appropriately selected based on the channel condition."
)
Q_SEVERE = (
    "the AirGNN maintains a good performance in different channel conditions, while the GNN suffers more "
    "degradation in severe channels when beta is small / large or SNR is small and yields a performance close "
    "to a random classifier."
)
Q_FL = (
    "The GNN without fading and noise performs best [...] The AirGNN without CSI consistently outperforms the GNN "
    "with fading and noise [...] The AirGNN with CSI achieves a lower velocity variance than the GNN with fading and "
    "noise in most cases, but performs worse in communication scenarios with small beta."
)
Q_THR = (
    "the performance of the AirGNN with CSI decreases as the threshold gamma increases for beta = 0.5 [...] its "
    "performance increases with the threshold gamma for beta=1.5 [...] The performance for beta = 1 first "
    "increases with gamma and then decreases at large gamma [...] the AirGNN with CSI does not always outperform "
    "the AirGNN without CSI"
)
Q_FL_THR = (
    "the performance of the AirGNN with CSI improves rapidly with the decreasing of gamma for [...] beta = 0.5 "
    "[...] Similar phenomenon is observed for [...] beta=1 [...] the performance for [...] beta=1.5 first "
    "increases and then decreases as the threshold gamma decreases. It achieves the lowest velocity variance "
    "at gamma = 0.4"
)
Q_STAB = (
    "when channel conditions are stable, i.e., mean mu approaches one, standard deviation delta approaches zero, "
    "and SNR becomes large, the GNN under channel impairments maintains a comparable classification accuracy to "
    "that assuming ideal communications [...] However, the performance degrades when channel conditions get "
    "worse, i.e., mu decreases, delta increases, and SNR decreases."
)
Q_THM1 = (
    "Theorem 1: E||H_air(S) x - H(S) x||^2 <= (C1 (1-mu)^2 + C2 delta^2) ||x||^2 + C3 eps^2 + h.o.t., "
    "C1 = (n+K-1) C_L^2, C2 = n d C_L^2, C3 = n C_L^2, for an integral Lipschitz AirGF with |f| <= 1."
)


def claims() -> list[Claim]:
    """Every claim, in the order of REPORT.md's numbering."""
    return [
        *_fig1_claims(),
        *_channel_claims(),
        *_source_claims(),
        *_flocking_claims(),
        *_stability_claims(),
        *_theory_claims(),
    ]


def _fig1_claims() -> list[Claim]:
    """Fig. 1 (the paper's Fig. 2a): convergence."""
    out = [
        Claim(
            "fig1",
            "The training / validation cost decreases with the iterations and approaches a stationary "
            "solution, with and without CSI (beta = 1).",
            _cost_decreases,
            quote="We see that the training / validation cost decreases with the number of iterations t and "
            "approaches a stationary solution in both cases",
        ),
        Claim(
            "fig1",
            "The convergent cost is lower with CSI than without CSI.",
            _csi_lower_cost,
            quote="The convergent cost increases from the AirGNN with CSI to the one without CSI.",
        ),
        Claim(
            "fig1",
            "Every training of Fig. 1 meets the convergence criterion (validation accuracy over the last 20% "
            "of the steps within 0.01 of its best).",
            _trainings_converged,
            source="added",
            quote="an audit of this reproduction: a verdict on undertrained models says nothing about the paper",
        ),
    ]
    return out


def _channel_claims() -> list[Claim]:
    """Figs. 2 and 3 (the paper's Fig. 2b-c): the four methods over beta and over the SNR."""
    out: list[Claim] = []
    for fig, panel, what in (("fig2", "beta", "Rayleigh scale"), ("fig3", "snr_db", "SNR")):
        out += [
            Claim(
                fig,
                f"The GNN with ideal communications performs best (vs {what}).",
                lambda s, p=panel: _all_of(
                    *(better(s, p, "ideal", m) for m in ("gnn-air", "airgnn-nocsi", "airgnn-csi"))
                ),
                quote=Q_BEST,
            ),
            Claim(
                fig,
                f"The AirGNN without CSI consistently outperforms the GNN with fading and noise (vs {what}).",
                lambda s, p=panel: better(s, p, "airgnn-nocsi", "gnn-air"),
                quote=Q_CONSISTENT,
            ),
            Claim(
                fig,
                f"The AirGNN with CSI consistently outperforms the GNN with fading and noise (vs {what}).",
                lambda s, p=panel: better(s, p, "airgnn-csi", "gnn-air"),
                quote=Q_CONSISTENT,
            ),
            Claim(
                fig,
                f"The AirGNN with CSI (gamma = 0.5) performs better than without CSI (vs {what}; the paper: "
                "when gamma suits the channel, so tested as 'in most cases').",
                lambda s, p=panel: better(s, p, "airgnn-csi", "airgnn-nocsi", quantifier="most"),
                quote=Q_CSI,
            ),
        ]
    return out


def _source_claims() -> list[Claim]:
    """Figs. 2-6 (the paper's Figs. 2b-c, 3a-c): robustness, SNR, thresholds, filters, nodes."""
    return [
        Claim(
            "fig2",
            f"The AirGNN (with and without CSI) maintains a good performance over all beta: its worst "
            f"grid point stays above chance ({CHANCE:g}) + {GOOD_MARGIN:g}.",
            lambda s: _all_of(
                worst_vs(s, "beta", "airgnn-nocsi", CHANCE + GOOD_MARGIN, above=True),
                worst_vs(s, "beta", "airgnn-csi", CHANCE + GOOD_MARGIN, above=True),
            ),
            quote=Q_SEVERE,
        ),
        Claim(
            "fig2",
            "The GNN over the channel degrades when beta is small or large: its best beta is inside the grid, "
            "better than both ends.",
            lambda s: peak(s, "beta", "gnn-air"),
            quote=Q_SEVERE,
        ),
        Claim(
            "fig2",
            f"The GNN over the channel yields a performance close to a random classifier in severe channels: "
            f"its worst grid point is below chance + {NEAR_CHANCE:g}.",
            lambda s: worst_vs(s, "beta", "gnn-air", CHANCE + NEAR_CHANCE, above=False),
            quote=Q_SEVERE,
        ),
        Claim(
            "fig3",
            "The GNN over the channel degrades as the SNR decreases.",
            lambda s: trend(s, "snr_db", "gnn-air", +1),
            quote=Q_SEVERE,
        ),
        Claim(
            "fig4",
            "For beta = 0.5 the accuracy with CSI decreases as gamma grows.",
            lambda s: trend(s, "gamma", "airgnn-csi beta=0.5", -1),
            quote=Q_THR,
        ),
        Claim(
            "fig4",
            "For beta = 1.5 the accuracy with CSI increases as gamma grows.",
            lambda s: trend(s, "gamma", "airgnn-csi beta=1.5", +1),
            quote=Q_THR,
        ),
        Claim(
            "fig4",
            "For beta = 1 the accuracy with CSI first increases then decreases with gamma.",
            lambda s: peak(s, "gamma", "airgnn-csi beta=1"),
            quote=Q_THR,
        ),
        Claim(
            "fig4",
            "The AirGNN with CSI does not always outperform the AirGNN without CSI (some (beta, gamma) "
            "where no-CSI is at least as good).",
            _csi_not_always_better,
            quote=Q_THR,
        ),
        Claim(
            "fig5",
            "The accuracy first increases and then decreases with the number of filters F.",
            lambda s: _all_of(peak(s, "F", "airgnn-nocsi"), peak(s, "F", "airgnn-csi")),
            quote="the classification accuracy first increases and then decreases with the number of filters F",
        ),
        Claim(
            "fig6",
            "The accuracy decreases with the number of nodes n.",
            lambda s: _all_of(trend(s, "n", "airgnn-nocsi", -1), trend(s, "n", "airgnn-csi", -1)),
            quote="the classification accuracy decreases with the number of nodes n",
        ),
    ]


def _flocking_claims() -> list[Claim]:
    """Figs. 7-9 (the paper's Fig. 4a-d): flocking."""
    out: list[Claim] = []
    for fig, panel, what in (("fig7", "beta", "Rayleigh scale"), ("fig8", "snr_db", "SNR")):
        out += [
            Claim(
                fig,
                f"Flocking: the GNN without fading and noise performs best (lowest velocity variance; vs {what}).",
                lambda s, p=panel: _all_of(
                    *(better(s, p, "ideal", m, higher=False) for m in ("gnn-air", "airgnn-nocsi", "airgnn-csi"))
                ),
                quote=Q_FL,
            ),
            Claim(
                fig,
                f"Flocking: the AirGNN without CSI consistently outperforms the GNN with fading and noise (vs {what}).",
                lambda s, p=panel: better(s, p, "airgnn-nocsi", "gnn-air", higher=False),
                quote=Q_FL,
            ),
            Claim(
                fig,
                f"Flocking: the AirGNN with CSI beats the GNN with fading and noise in most cases (vs {what}).",
                lambda s, p=panel: better(s, p, "airgnn-csi", "gnn-air", higher=False, quantifier="most"),
                quote=Q_FL,
            ),
        ]
    out += [
        Claim(
            "fig7",
            "Flocking: the AirGNN with CSI (gamma = 0.5) performs worse than the GNN with fading and noise "
            "at small beta.",
            _csi_worse_small_beta,
            quote=Q_FL,
        ),
        Claim(
            "fig9",
            "Flocking, beta = 0.5: the velocity variance with CSI improves (decreases) as gamma decreases.",
            lambda s: trend(s, "gamma", "airgnn-csi beta=0.5", +1),
            quote=Q_FL_THR,
        ),
        Claim(
            "fig9",
            "Flocking, beta = 1: the same (improves as gamma decreases).",
            lambda s: trend(s, "gamma", "airgnn-csi beta=1", +1),
            quote=Q_FL_THR,
        ),
        Claim(
            "fig9",
            "Flocking, beta = 1.5: the velocity variance first improves then worsens as gamma decreases "
            "(an interior best gamma; the paper: 0.4).",
            lambda s: peak(s, "gamma", "airgnn-csi beta=1.5", higher=False),
            quote=Q_FL_THR,
        ),
    ]
    return out


def _stability_claims() -> list[Claim]:
    """Fig. 10 (the paper's Fig. 5a-c): the GNN trained ideal over Gaussian fading."""
    return [
        Claim(
            "fig10",
            "Stability: at the mildest point of each sweep (largest mu, smallest delta, largest SNR; the other "
            "two at mu = 0.9, delta = 0.1, SNR 50 dB) the ideal-trained GNN keeps an accuracy comparable "
            "to ideal communications (within 0.02).",
            lambda s: _all_of(
                close_at(s, "mu", _end(s, "mu", max), "gnn-air", "ideal", 0.02),
                close_at(s, "delta", _end(s, "delta", min), "gnn-air", "ideal", 0.02),
                close_at(s, "snr_db", _end(s, "snr_db", max), "gnn-air", "ideal", 0.02),
            ),
            quote=Q_STAB,
        ),
        Claim(
            "fig10",
            "Stability: the accuracy degrades as mu decreases, as delta increases and as the SNR decreases.",
            lambda s: _all_of(
                trend(s, "mu", "gnn-air", +1), trend(s, "delta", "gnn-air", -1), trend(s, "snr_db", "gnn-air", +1)
            ),
            quote=Q_STAB,
        ),
        Claim(
            "fig10",
            "Stability, each sweep with the other fading parameter ideal (delta = 0 for the mu sweep, mu = 1 "
            "for the delta and SNR sweeps): comparable to ideal at the mildest point (within 0.02).",
            lambda s: _all_of(
                close_at(s, "mu", _end(s, "mu", max), "gnn-air delta=0", "ideal", 0.02),
                close_at(s, "delta", _end(s, "delta", min), "gnn-air mu=1", "ideal", 0.02),
                close_at(s, "snr_db", _end(s, "snr_db", max), "gnn-air mu=1,delta=0", "ideal", 0.02),
            ),
            source="added",
            quote="separates the effects: around the paper's default mu = 0.9 a gain bias alone "
            "moves this task's features past its class margins",
        ),
        Claim(
            "fig10",
            "Stability, the same sweeps: the accuracy degrades as mu decreases, as delta increases and as the "
            "SNR decreases.",
            lambda s: _all_of(
                trend(s, "mu", "gnn-air delta=0", +1),
                trend(s, "delta", "gnn-air mu=1", -1),
                trend(s, "snr_db", "gnn-air mu=1,delta=0", +1),
            ),
            source="added",
            quote="as above",
        ),
    ]


def _theory_claims() -> list[Claim]:
    """Fig. 11 (added: the paper has no such figure): Theorem 1's bound and the simulation's slopes."""
    out = [
        Claim(
            "fig11",
            "Theorem 1: the measured E||H_air x - H x||^2 is below the bound's leading terms with the paper's "
            "constants C1, C2, C3 (a filter with |f| <= 1 on [-1, 1]^K, symmetric fading; theory.py).",
            _bound_holds,
            source="added",
            quote="the paper proves Theorem 1 but reports no experiment on its bound; this checks it on measured "
            "deviations. " + Q_THM1,
        ),
    ]
    for panel, what in THEORY_PANELS:
        out.append(
            Claim(
                "fig11",
                f"The measured deviation grows quadratically in {what} (log-log slope 2 within ±0.25).",
                lambda s, p=panel, w=what: slope_near(theory_slopes(s, p), 2.0, 0.25, w),
                source="added",
                quote="a check of the simulation, not of the theorem: by a Taylor expansion the slope is 2 "
                "for any filter",
            )
        )
    return out


def _end(summary: list[dict], panel: str, pick: Callable) -> float:
    xs = [r["x"] for r in summary if r["panel"] == panel]
    return pick(xs) if xs else math.nan


def _csi_not_always_better(summary: list[dict]) -> Verdict:
    methods = sorted({r["method"] for r in summary if r["method"].startswith("airgnn-csi beta=")})
    if not methods:
        return Verdict(NOT_RUN, "no threshold sweep")
    parts, found_not_better, all_csi_plus = [], False, True
    for m in methods:
        beta = m.split(" ", 1)[1]
        signs = [_mark_any(p[1]) for p in point_signs(summary, "gamma", m, f"airgnn-nocsi {beta}")]
        found_not_better |= "-" in signs
        all_csi_plus &= all(x == "+" for x in signs)
        parts.append(f"{beta}: {''.join(signs)} (per gamma, + = CSI better)")
    status = HOLDS if found_not_better else FAILS if all_csi_plus else INCONCLUSIVE
    return Verdict(status, "; ".join(parts))


def _csi_worse_small_beta(summary: list[dict]) -> Verdict:
    xs = sorted({r["x"] for r in summary if r["panel"] == "beta" and r["method"] == "airgnn-csi"})
    if not xs:
        return Verdict(NOT_RUN, "no beta sweep")
    sub = [r for r in summary if r["panel"] == "beta" and r["x"] == xs[0]]
    v = better(sub, "beta", "gnn-air", "airgnn-csi", higher=False)
    return Verdict(v.status, f"smallest beta = {xs[0]:g}: " + v.evidence)


def evaluate_claims(summaries: dict[str, list[dict]]) -> list[tuple[Claim, Verdict]]:
    """Every claim with its verdict (``not run`` when its figure has no summary).

    Each check runs twice (:class:`.stats.Family`): first recording the p-values of its t tests,
    then marking each with its Holm-adjusted p-value; the verdict is the second pass's."""
    out = []
    for c in claims():
        if c.figure not in summaries:
            out.append((c, Verdict(NOT_RUN, f"{c.figure} was not run")))
            continue
        family = Family()
        try:
            with family.recording():
                c.check(summaries[c.figure])
            with family.adjusting():
                verdict = c.check(summaries[c.figure])
        except (ValueError, IndexError, KeyError) as exc:  # a partial figure (missing points)
            verdict = Verdict(INCONCLUSIVE, f"could not evaluate: {exc}")
        verdict.tests = family.size
        out.append((c, verdict))
    return out
