"""The qualitative claims of Sec. VII, tested on our numbers: holds / does not hold / inconclusive.

Decision rule (stated in REPORT.md). Every test reduces to per-seed paired differences d_s
(the methods of one seed share its data, graph and test draws), oriented so that d > 0 is
what the claim says. With mean m and standard error se = std(d, ddof=1) / sqrt(S):

* ``+`` (supports) when m > Z se with Z = 2, ``-`` (contradicts) when m < -Z se, ``~`` otherwise;
  with one seed se is unknown and every comparison is ``~``.
* "consistently" claims hold when every point is ``+``, do not hold when any point is ``-``;
  "in most cases" claims hold when more than half of the points are ``+`` and do not hold when
  at least half are ``-``; trends compare the two ends of the grid; "first increases then
  decreases" needs the peak of the seed mean inside the grid, ``+`` against both ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .tables import series

Z = 2.0
CHANCE = 0.1  # source localization: 10 communities
GOOD_MARGIN = 0.1  # "maintains a good performance": worst point at least this far above chance
NEAR_CHANCE = 0.05  # "close to a random classifier": within this of chance
HOLDS, FAILS, INCONCLUSIVE, NOT_RUN = "holds", "does not hold", "inconclusive", "not run"


@dataclass
class Verdict:
    status: str
    evidence: str


def paired(d: np.ndarray) -> tuple[float, float, int]:
    """(mean, standard error, sign) of per-seed differences (sign: +1, -1 or 0; see module doc)."""
    d = np.asarray(d, dtype=float).ravel()
    m = float(d.mean())
    se = float(d.std(ddof=1) / math.sqrt(d.size)) if d.size > 1 else math.inf
    sign = 1 if m > Z * se else -1 if m < -Z * se else 0
    return m, se, sign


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


# --------------------------------------------------------------------------------------------
# the tests
# --------------------------------------------------------------------------------------------
def point_signs(summary: list[dict], panel: str, a: str, b: str, higher: bool = True) -> list[tuple]:
    """Per common x: (x, sign, a's per-seed values, b's) of ``a`` better than ``b``."""
    xs, ya, yb = _aligned(summary, panel, a, b)
    orient = 1.0 if higher else -1.0
    return [(x, paired(orient * (ya[i] - yb[i]))[2], ya[i], yb[i]) for i, x in enumerate(xs)]


def better(summary: list[dict], panel: str, a: str, b: str, higher: bool = True, quantifier: str = "all") -> Verdict:
    """Method ``a`` better than ``b`` at every point (``all``) or at most points (``most``)."""
    pts = point_signs(summary, panel, a, b, higher)
    if not pts:
        return Verdict(NOT_RUN, f"no common points of {a} and {b} in panel {panel}")
    signs = [p[1] for p in pts]
    parts = [f"{panel}={x:g}: {_ms(va)} vs {_ms(vb)} [{_mark(sg)}]" for x, sg, va, vb in pts]
    n_plus, n_minus = signs.count(1), signs.count(-1)
    if quantifier == "all":
        status = HOLDS if n_plus == len(signs) else FAILS if n_minus else INCONCLUSIVE
    else:
        status = HOLDS if n_plus > len(signs) / 2 else FAILS if n_minus >= len(signs) / 2 else INCONCLUSIVE
    head = f"{a} vs {b} ({'higher' if higher else 'lower'} is better; {n_plus}+ / {n_minus}- of {len(signs)}): "
    return Verdict(status, head + "; ".join(parts))


def trend(summary: list[dict], panel: str, method: str, direction: int) -> Verdict:
    """``method`` increases (direction +1) or decreases (-1) from the first to the last x."""
    x, y, seeds = series(summary, panel, method)
    if x.size < 2 or not seeds:
        return Verdict(NOT_RUN, f"{method}: fewer than two points in panel {panel}")
    m, se, sign = paired(direction * (y[-1] - y[0]))
    status = {1: HOLDS, -1: FAILS, 0: INCONCLUSIVE}[sign]
    curve = ", ".join(f"{xi:g}: {_ms(yi)}" for xi, yi in zip(x, y))
    return Verdict(status, f"{method} over {panel} [{curve}]; last - first = {_diff(direction * m, se)} "
                           f"in the claimed direction [{_mark(sign)}]")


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
    if i in (0, x.size - 1):
        j = 1 + int(np.argmax(mean[1:-1]))
        _, se, sign = paired(yo[i] - yo[j])
        status = FAILS if sign == 1 else INCONCLUSIVE
        return Verdict(status, f"{method} over {panel} [{curve}]; best at the end {panel}={x[i]:g} "
                               f"({'beyond' if sign == 1 else 'within'} the spread of the best interior point)")
    _, _, s_left = paired(yo[i] - yo[0])
    _, _, s_right = paired(yo[i] - yo[-1])
    status = HOLDS if s_left == 1 and s_right == 1 else FAILS if -1 in (s_left, s_right) else INCONCLUSIVE
    return Verdict(status, f"{method} over {panel} [{curve}]; best at {panel}={x[i]:g}, vs first "
                           f"[{_mark(s_left)}], vs last [{_mark(s_right)}]")


def worst_vs(summary: list[dict], panel: str, method: str, level: float, above: bool) -> Verdict:
    """The worst grid point of ``method`` (per seed, the minimum over x) above / below ``level``."""
    x, y, seeds = series(summary, panel, method)
    if x.size == 0 or not seeds:
        return Verdict(NOT_RUN, f"no points of {method} in panel {panel}")
    worst = y.min(axis=0)  # (S,)
    m, se, sign = paired((worst - level) if above else (level - worst))
    i = int(np.argmin(y.mean(axis=1)))
    return Verdict({1: HOLDS, -1: FAILS, 0: INCONCLUSIVE}[sign],
                   f"{method}: worst point {_ms(worst)} (seed-mean worst at {panel}={x[i]:g}); "
                   f"{'above' if above else 'below'} {level:g} by {_diff(m, se)} [{_mark(sign)}]")


def close_at(summary: list[dict], panel: str, x: float, a: str, ref: str, tol: float) -> Verdict:
    """``a`` within ``tol`` below ``ref`` at ``x`` (e.g. the GNN over a mild channel vs ideal)."""
    xs, ya, yr = _aligned(summary, panel, a, ref)
    if x not in xs.tolist():
        return Verdict(NOT_RUN, f"no point {panel}={x:g}")
    i = xs.tolist().index(x)
    m, se, _ = paired(yr[i] - ya[i])
    if m <= tol:
        status = HOLDS
    elif math.isfinite(se) and m > tol + Z * se:
        status = FAILS
    else:
        status = INCONCLUSIVE
    return Verdict(status, f"{panel}={x:g}: {a} {_ms(ya[i])} vs {ref} {_ms(yr[i])}; gap {_diff(m, se)}, "
                           f"tolerance {tol:g}")


def slope_near(slopes: list[float], target: float, tol: float, what: str) -> Verdict:
    """Fitted log-log slopes (one per seed) within ``tol`` of ``target``."""
    s = np.asarray(slopes, dtype=float)
    if s.size == 0:
        return Verdict(NOT_RUN, f"no {what} slopes")
    m, se, _ = paired(s - target)
    status = HOLDS if abs(m) <= tol else FAILS if np.all(np.abs(s - target) > tol) else INCONCLUSIVE
    return Verdict(status, f"{what}: fitted slope {_ms(s)} over {s.size} seed(s) (Theorem 1: {target:g}, "
                           f"tolerance ±{tol:g})")


def theory_slopes(summary: list[dict], panel: str) -> list[float]:
    from .theory import fit_loglog_slope

    x, y, seeds = series(summary, panel, "measured")
    return [fit_loglog_slope(x, y[:, j])[0] for j in range(len(seeds))] if x.size >= 2 else []


# --------------------------------------------------------------------------------------------
# the claims of Sec. VII
# --------------------------------------------------------------------------------------------
@dataclass
class Claim:
    figure: str
    text: str
    check: Callable[[list[dict]], Verdict]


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
        parts.append(f"{method}: validation cost {_ms(y[0])} at t={x[0]:g} -> {_ms(y[-1])} at t={x[-1]:g} "
                     f"(drop {_diff(m, se)} [{_mark(sign)}]); over the last third (t={x[-k]:g}..{x[-1]:g}) it moves "
                     f"{late:.0%} of the drop ({'stationary' if late < STATIONARY else 'still moving'}: "
                     f"threshold {STATIONARY:.0%})")
    if -1 in signs:
        status = FAILS
    elif all(s == 1 for s in signs) and all(stationary):
        status = HOLDS
    else:
        status = INCONCLUSIVE
    return Verdict(status, "; ".join(parts))


def _csi_lower_cost(summary: list[dict]) -> Verdict:
    x1, y1, s1 = series(summary, "validation cost", "airgnn-nocsi")
    x2, y2, s2 = series(summary, "validation cost", "airgnn-csi")
    seeds = sorted(set(s1) & set(s2))
    if not seeds or x1.size == 0 or x2.size == 0:
        return Verdict(NOT_RUN, "no validation history")
    a = np.array([y1[-1, s1.index(s)] for s in seeds])
    b = np.array([y2[-1, s2.index(s)] for s in seeds])
    m, se, sign = paired(a - b)
    return Verdict({1: HOLDS, -1: FAILS, 0: INCONCLUSIVE}[sign],
                   f"final validation cost without CSI {_ms(a)}, with CSI {_ms(b)}; difference {_diff(m, se)} [{_mark(sign)}]")


def _all_of(*verdicts: Verdict) -> Verdict:
    st = [v.status for v in verdicts]
    status = NOT_RUN if NOT_RUN in st else FAILS if FAILS in st else HOLDS if all(s == HOLDS for s in st) else INCONCLUSIVE
    return Verdict(status, " || ".join(v.evidence for v in verdicts))


def claims() -> list[Claim]:
    out = [
        Claim("fig1", "The training / validation cost decreases with the iterations and approaches a stationary "
                      "solution, with and without CSI (beta = 1).", _cost_decreases),
        Claim("fig1", "The convergent cost is lower with CSI than without CSI.", _csi_lower_cost),
    ]
    for fig, panel, what in (("fig2", "beta", "Rayleigh scale"), ("fig3", "snr_db", "SNR")):
        out += [
            Claim(fig, f"The GNN with ideal communications performs best (vs {what}).",
                  lambda s, p=panel: _all_of(*(better(s, p, "ideal", m) for m in ("gnn-air", "airgnn-nocsi", "airgnn-csi")))),
            Claim(fig, f"The AirGNN without CSI consistently outperforms the GNN with fading and noise (vs {what}).",
                  lambda s, p=panel: better(s, p, "airgnn-nocsi", "gnn-air")),
            Claim(fig, f"The AirGNN with CSI consistently outperforms the GNN with fading and noise (vs {what}).",
                  lambda s, p=panel: better(s, p, "airgnn-csi", "gnn-air")),
            Claim(fig, f"The AirGNN with CSI (gamma = 0.5) performs better than without CSI (vs {what}; the paper: "
                       "when gamma suits the channel, so tested as 'in most cases').",
                  lambda s, p=panel: better(s, p, "airgnn-csi", "airgnn-nocsi", quantifier="most")),
        ]
    out += [
        Claim("fig2", f"The AirGNN (with and without CSI) maintains a good performance over all beta: its worst "
                      f"grid point stays above chance ({CHANCE:g}) + {GOOD_MARGIN:g}.",
              lambda s: _all_of(worst_vs(s, "beta", "airgnn-nocsi", CHANCE + GOOD_MARGIN, above=True),
                                worst_vs(s, "beta", "airgnn-csi", CHANCE + GOOD_MARGIN, above=True))),
        Claim("fig2", f"The GNN over the channel yields a performance close to a random classifier in severe channels: "
                      f"its worst grid point is below chance + {NEAR_CHANCE:g}.",
              lambda s: worst_vs(s, "beta", "gnn-air", CHANCE + NEAR_CHANCE, above=False)),
        Claim("fig3", "The GNN over the channel degrades as the SNR decreases.",
              lambda s: trend(s, "snr_db", "gnn-air", +1)),
        Claim("fig4", "For beta = 0.5 the accuracy with CSI decreases as gamma grows.",
              lambda s: trend(s, "gamma", "airgnn-csi beta=0.5", -1)),
        Claim("fig4", "For beta = 1.5 the accuracy with CSI increases as gamma grows.",
              lambda s: trend(s, "gamma", "airgnn-csi beta=1.5", +1)),
        Claim("fig4", "For beta = 1 the accuracy with CSI first increases then decreases with gamma.",
              lambda s: peak(s, "gamma", "airgnn-csi beta=1")),
        Claim("fig4", "The AirGNN with CSI does not always outperform the AirGNN without CSI (some (beta, gamma) "
                      "where no-CSI is at least as good).", _csi_not_always_better),
        Claim("fig5", "The accuracy first increases and then decreases with the number of filters F.",
              lambda s: _all_of(peak(s, "F", "airgnn-nocsi"), peak(s, "F", "airgnn-csi"))),
        Claim("fig6", "The accuracy decreases with the number of nodes n.",
              lambda s: _all_of(trend(s, "n", "airgnn-nocsi", -1), trend(s, "n", "airgnn-csi", -1))),
    ]
    for fig, panel, what in (("fig7", "beta", "Rayleigh scale"), ("fig8", "snr_db", "SNR")):
        out += [
            Claim(fig, f"Flocking: the GNN without fading and noise performs best (lowest velocity variance; vs {what}).",
                  lambda s, p=panel: _all_of(*(better(s, p, "ideal", m, higher=False)
                                               for m in ("gnn-air", "airgnn-nocsi", "airgnn-csi")))),
            Claim(fig, f"Flocking: the AirGNN without CSI consistently outperforms the GNN with fading and noise (vs {what}).",
                  lambda s, p=panel: better(s, p, "airgnn-nocsi", "gnn-air", higher=False)),
            Claim(fig, f"Flocking: the AirGNN with CSI beats the GNN with fading and noise in most cases (vs {what}).",
                  lambda s, p=panel: better(s, p, "airgnn-csi", "gnn-air", higher=False, quantifier="most")),
        ]
    out += [
        Claim("fig7", "Flocking: the AirGNN with CSI (gamma = 0.5) performs worse than the GNN with fading and noise "
                      "at small beta.", _csi_worse_small_beta),
        Claim("fig9", "Flocking, beta = 0.5: the velocity variance with CSI improves (decreases) as gamma decreases.",
              lambda s: trend(s, "gamma", "airgnn-csi beta=0.5", +1)),
        Claim("fig9", "Flocking, beta = 1: the same (improves as gamma decreases).",
              lambda s: trend(s, "gamma", "airgnn-csi beta=1", +1)),
        Claim("fig9", "Flocking, beta = 1.5: the velocity variance first improves then worsens as gamma decreases "
                      "(an interior best gamma; the paper: 0.4).",
              lambda s: peak(s, "gamma", "airgnn-csi beta=1.5", higher=False)),
        Claim("fig10", "Stability: at the mildest point of each sweep (largest mu, smallest delta, largest SNR; the other "
                       "two at mu = 0.9, delta = 0.1, SNR 50 dB) the ideal-trained GNN keeps an accuracy comparable "
                       "to ideal communications (within 0.02).",
              lambda s: _all_of(close_at(s, "mu", _end(s, "mu", max), "gnn-air", "ideal", 0.02),
                                close_at(s, "delta", _end(s, "delta", min), "gnn-air", "ideal", 0.02),
                                close_at(s, "snr_db", _end(s, "snr_db", max), "gnn-air", "ideal", 0.02))),
        Claim("fig10", "Stability: the accuracy degrades as mu decreases, as delta increases and as the SNR decreases.",
              lambda s: _all_of(trend(s, "mu", "gnn-air", +1), trend(s, "delta", "gnn-air", -1),
                                trend(s, "snr_db", "gnn-air", +1))),
        Claim("fig10", "Stability, each sweep with the other fading parameter ideal (delta = 0 for the mu sweep, mu = 1 "
                       "for the delta and SNR sweeps; not in the paper, added to separate the effects): comparable to "
                       "ideal at the mildest point (within 0.02).",
              lambda s: _all_of(close_at(s, "mu", _end(s, "mu", max), "gnn-air delta=0", "ideal", 0.02),
                                close_at(s, "delta", _end(s, "delta", min), "gnn-air mu=1", "ideal", 0.02),
                                close_at(s, "snr_db", _end(s, "snr_db", max), "gnn-air mu=1,delta=0", "ideal", 0.02))),
        Claim("fig10", "Stability, the same sweeps: the accuracy degrades as mu decreases, as delta increases and as the "
                       "SNR decreases.",
              lambda s: _all_of(trend(s, "mu", "gnn-air delta=0", +1), trend(s, "delta", "gnn-air mu=1", -1),
                                trend(s, "snr_db", "gnn-air mu=1,delta=0", +1))),
    ]
    for panel, what in (("mu", "1 - mu"), ("delta", "delta"), ("noise", "noise std")):
        out.append(Claim("fig11", f"Theorem 1: the output deviation grows quadratically in {what} (log-log slope 2 "
                                  "within ±0.25).",
                         lambda s, p=panel, w=what: slope_near(theory_slopes(s, p), 2.0, 0.25, w)))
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
        signs = [_mark(p[1]) for p in point_signs(summary, "gamma", m, f"airgnn-nocsi {beta}")]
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
    """Every claim with its verdict (``not run`` when its figure has no summary)."""
    out = []
    for c in claims():
        if c.figure not in summaries:
            out.append((c, Verdict(NOT_RUN, f"{c.figure} was not run")))
            continue
        try:
            out.append((c, c.check(summaries[c.figure])))
        except (ValueError, IndexError, KeyError) as exc:  # a partial figure (missing points)
            out.append((c, Verdict(INCONCLUSIVE, f"could not evaluate: {exc}")))
    return out
