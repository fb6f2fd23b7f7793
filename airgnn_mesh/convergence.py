"""The convergence criterion of a training run (shown per run in metrics.json and in Fig. 1).

A run has converged when every validation accuracy measured in the last ``CONVERGED_WINDOW``
of its steps is within ``CONVERGED_TOL`` of its best validation accuracy: the model kept
(the best on validation) is then not an early snapshot of a curve that is still rising or
swinging. The window must hold at least ``MIN_LATE_POINTS`` validation points; a shorter run
(e.g. 3 epochs validated once each: one point in the last 20%) is *too short to judge*, since one
point cannot show that the curve stays. numpy only.
"""

from __future__ import annotations

import numpy as np

CONVERGED_WINDOW = 0.2  # the last 20% of the training steps
CONVERGED_TOL = 0.01  # ... stay within 1 accuracy point of the best validation accuracy
MIN_LATE_POINTS = 2  # ... measured at least this many times (the standard scale has 2: epochs 9 and 10)
TOO_SHORT = "too short to judge"


def convergence(history: dict, window: float = CONVERGED_WINDOW, tol: float = CONVERGED_TOL) -> dict:
    """Convergence criterion of a training: every validation accuracy measured in the last
    ``window`` of the steps is within ``tol`` of the best validation accuracy of the run.

    Returns ``{"converged", "judged", "verdict", "best", "worst_late", "gap", "late_points",
    "min_late_points", "window", "tol"}`` (``gap`` = best - worst late value). With fewer than
    ``MIN_LATE_POINTS`` late points ``judged`` is False, ``converged`` False and ``verdict``
    "too short to judge"; otherwise ``verdict`` is "converged" or "not converged".
    """
    its, acc = np.asarray(history["val_iteration"], dtype=float), np.asarray(history["val_accuracy"], dtype=float)
    late = acc[its > (1.0 - window) * its.max()] if acc.size else acc
    base = {"late_points": int(late.size), "min_late_points": MIN_LATE_POINTS, "window": window, "tol": tol}
    if acc.size == 0:
        none = {"best": None, "worst_late": None, "gap": None}
        return {"converged": False, "judged": False, "verdict": TOO_SHORT, **none, **base}
    best = float(acc.max())
    worst = float(late.min()) if late.size else float(acc[-1])
    judged = late.size >= MIN_LATE_POINTS
    converged = judged and best - worst <= tol
    verdict = TOO_SHORT if not judged else "converged" if converged else "not converged"
    return {
        "converged": bool(converged),
        "judged": bool(judged),
        "verdict": verdict,
        "best": best,
        "worst_late": worst,
        "gap": best - worst,
        **base,
    }
