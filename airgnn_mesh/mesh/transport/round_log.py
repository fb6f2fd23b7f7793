"""The emulator's round reports, collected by inference (a subscriber on ``rounds``).

Every closed round's :class:`airgnn_mesh.wire.RoundFrame` says which senders were missing in
it and which weights versions it mixed: what :func:`airgnn_mesh.mesh.core.judge.judge` needs
to say what a correct inference is.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from ... import wire

KEEP_INFERENCES = 256  # inferences whose reports are held; the oldest go first (ids only grow)


class RoundLog:
    """Collects the emulator's RoundFrames (subscriber on ``rounds``), by inference.

    Bounded: reports of at most :data:`KEEP_INFERENCES` inferences are held (those of an
    inference nobody waits for -- one that failed, or another driver's -- would otherwise stay
    for the life of the log), and a :meth:`wait` drops every inference older than the one it
    waited for by more than that."""

    def __init__(self, session: Any, mesh: str) -> None:
        self._cv = threading.Condition()
        self.by_inference: dict[int, dict[tuple[int, int], wire.RoundFrame]] = {}
        self.rejected = 0
        self._sub = session.declare_subscriber(wire.key(mesh, "rounds"), self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        try:
            f = wire.decode(sample.payload.to_bytes(), expect="round")
        except wire.FrameError:
            with self._cv:
                self.rejected += 1
            return
        with self._cv:
            self.by_inference.setdefault(f.inference, {})[(f.layer, f.shift)] = f
            while len(self.by_inference) > KEEP_INFERENCES:
                del self.by_inference[min(self.by_inference)]
            self._cv.notify_all()

    def wait(self, inference: int, n_rounds: int, timeout_s: float) -> dict | None:
        """The ``n_rounds`` reports of ``inference`` (None if they did not all come in time)."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            for old in [i for i in self.by_inference if i < inference - KEEP_INFERENCES]:
                del self.by_inference[old]
            while len(self.by_inference.get(inference, {})) < n_rounds:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(left)
            return dict(self.by_inference.pop(inference))
