"""The emulator's round reports, collected by inference (a subscriber on ``rounds``).

Every closed round's :class:`airgnn_mesh.wire.RoundFrame` says which senders were missing in
it and which weights versions it mixed: what :func:`airgnn_mesh.mesh.core.judge.judge` needs
to say what a correct inference is. With emulator shards (``shards``: shard -> the nodes it
owns) every shard reports every round; a round counts once every shard reported it, and is
handed on as a :class:`airgnn_mesh.mesh.core.judge.ShardedRound`.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from ... import wire
from ..core.judge import ShardedRound

KEEP_INFERENCES = 256  # inferences whose reports are held; the oldest go first (ids only grow)


class RoundLog:
    """Collects the emulator's RoundFrames (subscriber on ``rounds``), by inference.

    Bounded: reports of at most :data:`KEEP_INFERENCES` inferences are held (those of an
    inference nobody waits for -- one that failed, or another driver's -- would otherwise stay
    for the life of the log), and a :meth:`wait` drops every inference older than the one it
    waited for by more than that."""

    def __init__(self, session: Any, mesh: str, shards: dict | None = None) -> None:
        self._cv = threading.Condition()
        self.shards = self._shard_map(shards)
        self.by_inference: dict[int, dict[tuple, wire.RoundFrame]] = {}  # (layer, shift[, shard]) -> frame
        self.rejected = 0
        self._sub = session.declare_subscriber(wire.key(mesh, "rounds"), self._on_sample)

    @staticmethod
    def _shard_map(shards: dict | None) -> dict[int, tuple[int, ...]] | None:
        return None if shards is None or len(shards) < 2 else {int(s): tuple(n) for s, n in shards.items()}

    def use_shards(self, shards: dict | None) -> None:
        """Judge rounds against these emulator shards (shard -> its nodes; None: one emulator),
        for a log subscribed before the shards were known (a driver waiting for the mesh)."""
        with self._cv:
            self.shards = self._shard_map(shards)

    def _on_sample(self, sample: Any) -> None:
        try:
            f = wire.decode(sample.payload.to_bytes(), expect="round")
        except wire.FrameError:
            with self._cv:
                self.rejected += 1
            return
        key = (f.layer, f.shift) if self.shards is None else (f.layer, f.shift, f.shard)
        if self.shards is not None and f.shard not in self.shards:
            with self._cv:
                self.rejected += 1  # a report of a shard this mesh does not have
            return
        with self._cv:
            self.by_inference.setdefault(f.inference, {})[key] = f
            while len(self.by_inference) > KEEP_INFERENCES:
                del self.by_inference[min(self.by_inference)]
            self._cv.notify_all()

    def wait(self, inference: int, n_rounds: int, timeout_s: float) -> dict | None:
        """The ``n_rounds`` reports of ``inference``, (layer, shift) -> RoundFrame (with shards:
        -> ShardedRound, once every shard reported it); None if they did not all come in time."""
        deadline = time.monotonic() + timeout_s
        want = n_rounds * (1 if self.shards is None else len(self.shards))
        with self._cv:
            for old in [i for i in self.by_inference if i < inference - KEEP_INFERENCES]:
                del self.by_inference[old]
            while len(self.by_inference.get(inference, {})) < want:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(left)
            got = self.by_inference.pop(inference)
        if self.shards is None:
            return dict(got)
        rounds: dict = {}
        for (layer, shift, shard), f in got.items():
            rounds.setdefault((layer, shift), {})[shard] = f
        return {k: ShardedRound(frames, self.shards) for k, frames in rounds.items()}

    def pop(self, inference: int) -> list[wire.RoundFrame]:
        """Whatever reports of ``inference`` came (all shards'), forgetting them."""
        with self._cv:
            return list(self.by_inference.pop(inference, {}).values())
