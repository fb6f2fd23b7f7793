"""The statistics behind a verdict's marks: paired Student t tests, Holm's correction within a claim.

Every comparison of a claim reduces to per-seed paired differences d_s, s = 1..n (the methods of
one seed share its data, graph and test draws), oriented so that d > 0 is what the claim says.
A comparison is a two-sided one-sample Student t test of mean(d) against a null value (0, or a
tolerance) with n - 1 degrees of freedom (``scipy.stats.t``), at level ``ALPHA = 0.05``.

The family: the tests behind one claim's verdict (its points, and every sub-comparison of a
composite claim). A verdict reads several marks at once ("every point is +", "any point is -"),
so within a claim the marks are corrected with Holm's step-down procedure: the probability that
any mark behind a verdict is wrong stays at most ``ALPHA`` whatever the dependence between the
points (the points of a curve share seeds). Claims are not corrected against each other: each is
a statement of its own about one sentence of the paper, and no conclusion of the report combines
several of them.

Holm needs every p-value of the family before any mark is decided, so a claim's check runs twice
(:class:`Family`): once recording its p-values in call order, once marking each test with its
adjusted p-value. Outside a family (e.g. a check called directly), a mark is the uncorrected test.
"""

from __future__ import annotations

import math
from contextvars import ContextVar
from dataclasses import dataclass, field

import numpy as np

ALPHA = 0.05


@dataclass(frozen=True)
class Paired:
    """A paired test: mean and standard error of the differences, seeds n, two-sided p-value."""

    mean: float
    se: float
    n: int
    p: float


def t_quantile(n: int) -> float:
    """The two-sided ``1 - ALPHA`` Student t quantile with n - 1 degrees of freedom (inf for n < 2):
    2.262 for 10 seeds, 2.776 for 5, 12.71 for 2."""
    if n < 2:
        return math.inf
    from scipy.stats import t

    return float(t.ppf(1.0 - ALPHA / 2.0, n - 1))


def paired_test(d: np.ndarray, null: float = 0.0) -> Paired:
    """The t test of mean(d) = ``null`` over the per-seed differences ``d`` (two-sided).

    One seed: p = 1 (no spread to judge). Zero spread: p = 0 when the mean differs from the
    null, else 1.
    """
    d = np.asarray(d, dtype=float).ravel()
    m = float(d.mean())
    if d.size < 2:
        return Paired(m, math.inf, int(d.size), 1.0)
    se = float(d.std(ddof=1) / math.sqrt(d.size))
    if se == 0.0:
        return Paired(m, se, int(d.size), 0.0 if m != null else 1.0)
    from scipy.stats import t

    p = float(2.0 * t.sf(abs(m - null) / se, d.size - 1))
    return Paired(m, se, int(d.size), p)


def holm(pvalues: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the order given: the i-th smallest p times (m - i + 1),
    made monotone, capped at 1."""
    m = len(pvalues)
    order = sorted(range(m), key=lambda i: pvalues[i])
    adjusted = [1.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        adjusted[i] = running
    return adjusted


@dataclass
class Family:
    """The tests of one claim. ``with family.recording():`` collects p-values in call order;
    ``with family.adjusting():`` then marks the i-th test with its Holm-adjusted p-value."""

    pvalues: list = field(default_factory=list)
    adjusted: list | None = None
    _next: int = 0

    @property
    def size(self) -> int:
        return len(self.pvalues)

    def recording(self) -> _Active:
        self.pvalues, self.adjusted = [], None
        return _Active(self)

    def adjusting(self) -> _Active:
        self.adjusted, self._next = holm(self.pvalues), 0
        return _Active(self)

    def p_for(self, p: float) -> float:
        """The p-value that decides this test's mark (raw while recording, adjusted after)."""
        if self.adjusted is None:
            self.pvalues.append(p)
            return p
        if self._next >= len(self.adjusted):
            raise RuntimeError("a claim's check made more tests on its second pass than on its first")
        out = self.adjusted[self._next]
        self._next += 1
        return out


_FAMILY: ContextVar[Family | None] = ContextVar("claim_family", default=None)


class _Active:
    def __init__(self, family: Family) -> None:
        self.family, self.token = family, None

    def __enter__(self) -> Family:
        self.token = _FAMILY.set(self.family)
        return self.family

    def __exit__(self, *exc: object) -> None:
        _FAMILY.reset(self.token)


def mark(test: Paired, null: float = 0.0) -> int:
    """+1 (the mean is significantly above ``null``), -1 (below) or 0, at ``ALPHA`` after the
    correction of the current :class:`Family` (uncorrected outside one)."""
    family = _FAMILY.get()
    p = family.p_for(test.p) if family is not None else test.p
    if p >= ALPHA:
        return 0
    return 1 if test.mean > null else -1
