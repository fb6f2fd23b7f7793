"""Which transmissions the emulator admits into a round: replays and frames ahead of their time are not.

An insider holding a node's certificate may put anything on that node's ``tx`` key. What the
round protocol itself rules out, this module drops and counts, before the frame reaches a round
(:class:`airgnn_mesh.mesh.core.emulation.EmulatorCore` asks :meth:`TxAdmission.check` first):

* **replayed**: a frame of a closed round in which its sender was already heard (a node sends
  each round once), or of an inference older than anything the emulator still tracks (older
  than its :data:`CLOSED_ROUNDS` closed rounds, or than every inference the driver began);
* **future**: a frame its sender cannot have computed yet: of a round of an inference whose
  input the driver has not sent that node (a node transmits in inference i only after its input
  i), or of a round ahead of a round of its inference that is still open (a node needs the rx
  of every earlier round first). A round that opens while a later round of its inference is
  open shows that the later one was opened by such a frame: it is dropped, its frames counted.
* **late** (as before): a frame of a closed round in which its sender was not heard.

The inputs come from the driver's ``in/<i>`` frames, which the emulator sees as the router
(:meth:`TxAdmission.on_input`). Until the first input is seen (a mesh driven by other means,
the bench's floor) the input check is off. A frame that arrives before its input -- the
emulator may see a node's answer before its own copy of the input -- is held up to ``hold_s``
and admitted when the input comes, else counted ``future``.

Not covered: a frame forged for a round its node has reached (the insider holds the node's
key; a node cannot be told from a copy of itself), and one forged less than ``hold_s`` before
the driver begins its inference. numpy-free, no I/O; bounded memory (:data:`CLOSED_ROUNDS`
rounds, :data:`BEGUN_INFERENCES` inferences, :data:`MAX_HELD` frames).
"""

from __future__ import annotations

from collections import OrderedDict

from ...wire import TxFrame

CLOSED_ROUNDS = 1024  # closed rounds remembered with the senders heard in them (100 inferences of 10 rounds)
BEGUN_INFERENCES = 256  # inferences whose inputs are remembered (which nodes got one)
MAX_HELD = 4096  # frames held for their input at most

ADMIT, HELD, LATE, REPLAYED, FUTURE = "admit", "held", "late", "replayed", "future"


class TxAdmission:
    """The emulator's admission of transmissions; ``counters`` holds ``replayed``, ``future``, ``held``."""

    def __init__(self, hold_s: float = 1.0) -> None:
        self.hold_s = float(hold_s)
        self.closed: OrderedDict[tuple, int] = OrderedDict()  # round id -> bitmap of the senders heard
        self.forgotten = -1  # the newest inference of a closed round no longer remembered
        self.begun: OrderedDict[int, int] = OrderedDict()  # inference -> bitmap of the nodes given its input
        self.held: OrderedDict[tuple, list] = OrderedDict()  # (inference, node) -> [(deadline, TxFrame)]
        self.n_held = 0
        self.counters = {"replayed": 0, "future": 0, "held": 0}

    # ---- what the emulator learns --------------------------------------------------------
    def on_input(self, inference: int, node: int) -> list[TxFrame]:
        """The driver sent ``node`` its input of ``inference``; returns the frames held for it."""
        if inference not in self.begun and self.begun and inference < next(iter(self.begun)):
            return []  # an input older than every one remembered (a replayed input): nothing to learn
        self.begun[inference] = self.begun.get(inference, 0) | (1 << node)  # first seen first: ids only grow
        while len(self.begun) > BEGUN_INFERENCES:
            self.begun.popitem(last=False)
        released = [f for _, f in self.held.pop((inference, node), [])]
        self.n_held -= len(released)
        return released

    def closed_round(self, round_id: tuple, heard) -> None:
        """Round ``round_id`` closed with the frames of ``heard`` (node ids)."""
        bits = 0
        for node in heard:
            bits |= 1 << node
        self.closed[round_id] = bits
        while len(self.closed) > CLOSED_ROUNDS:
            old, _ = self.closed.popitem(last=False)
            self.forgotten = max(self.forgotten, old[0])

    def is_closed(self, round_id: tuple) -> bool:
        """Whether round ``round_id`` closed (remembered, or of an inference too old to be)."""
        return round_id in self.closed or round_id[0] <= self.forgotten

    def expire(self, now: float) -> None:
        """Frames held past their time: their input never came, they were ahead of it."""
        for key in list(self.held):
            keep = [(t, f) for t, f in self.held[key] if t > now]
            gone = len(self.held[key]) - len(keep)
            if gone:
                self.counters["future"] += gone
                self.n_held -= gone
                if keep:
                    self.held[key] = keep
                else:
                    del self.held[key]

    # ---- the check ----------------------------------------------------------------------------
    def check(self, frame: TxFrame, open_rounds: dict, now: float) -> str:
        """What to do with ``frame``: :data:`ADMIT` it, or it was :data:`HELD`, or it is
        :data:`LATE`, :data:`REPLAYED` or :data:`FUTURE` (the last two are counted here)."""
        rid, node = frame.round_id, frame.node
        bits = self.closed.get(rid)
        if bits is not None:
            if bits >> node & 1:
                return self._count(REPLAYED)
            return LATE
        if rid not in open_rounds and frame.inference <= self.forgotten:
            return self._count(REPLAYED)  # its rounds are too old to be remembered
        if self.begun and not (self.begun.get(frame.inference, 0) >> node & 1):
            if frame.inference < next(iter(self.begun)):
                return self._count(REPLAYED)  # older than every inference the driver began
            return self._hold(frame, now)
        if rid not in open_rounds and any(r[0] == frame.inference and r < rid for r in open_rounds):
            return self._count(FUTURE)  # an earlier round of its inference is still open
        return ADMIT

    def superseded(self, round_id: tuple, open_rounds: dict) -> list[tuple]:
        """The open rounds of ``round_id``'s inference that come after it: opened by frames ahead
        of their time (``round_id`` opens now, so no node can have reached them)."""
        inf = round_id[0]
        return [r for r in open_rounds if r[0] == inf and r > round_id]

    def drop(self, n_frames: int) -> None:
        """``n_frames`` frames of a superseded round, counted as ahead of their time."""
        self.counters["future"] += n_frames

    def _hold(self, frame: TxFrame, now: float) -> str:
        if self.n_held >= MAX_HELD:
            return self._count(FUTURE)
        self.held.setdefault((frame.inference, frame.node), []).append((now + self.hold_s, frame))
        self.n_held += 1
        self.counters["held"] += 1
        return HELD

    def _count(self, what: str) -> str:
        self.counters[what] += 1
        return what
