"""The convergence criterion of a training run (shown per run in metrics.json and in Fig. 1).

A run has converged when every validation accuracy measured in the last ``CONVERGED_WINDOW``
of its steps is within ``CONVERGED_TOL`` of its best validation accuracy: the model kept
(the best on validation) is then not an early snapshot of a curve that is still rising or
swinging. numpy only.
"""

from __future__ import annotations

import numpy as np

CONVERGED_WINDOW = 0.2  # the last 20% of the training steps
CONVERGED_TOL = 0.01  # ... stay within 1 accuracy point of the best validation accuracy


def convergence(history: dict, window: float = CONVERGED_WINDOW, tol: float = CONVERGED_TOL) -> dict:
    """Convergence criterion of a training: every validation accuracy measured in the last
    ``window`` of the steps is within ``tol`` of the best validation accuracy of the run.

    Returns ``{"converged", "best", "worst_late", "gap", "late_points", "window", "tol"}``
    (``gap`` = best - worst late value; ``converged`` False with fewer than one late point).
    """
    its, acc = np.asarray(history["val_iteration"], dtype=float), np.asarray(history["val_accuracy"], dtype=float)
    if acc.size == 0:
        return {
            "converged": False,
            "best": None,
            "worst_late": None,
            "gap": None,
            "late_points": 0,
            "window": window,
            "tol": tol,
        }
    late = acc[its > (1.0 - window) * its.max()]
    if late.size == 0:
        late = acc[-1:]
    best, worst = float(acc.max()), float(late.min())
    return {
        "converged": bool(best - worst <= tol),
        "best": best,
        "worst_late": worst,
        "gap": best - worst,
        "late_points": int(late.size),
        "window": window,
        "tol": tol,
    }
