"""A misbehaving Zenoh session on the mesh's own keys (no access control on a plain mesh).

It copies frames it sees on ``in``, ``tx``, ``rx`` and ``out`` and sends them again on the same
key: duplicated at once, replayed after the round deadline (late), held back behind a later
frame (reordered), truncated, or with one bit flipped (corrupted); and it puts garbage on every
key, ``weights`` and ``topology`` included. Every receiver must reject or ignore all of it: a
copy always arrives after its original (the first frame per round and sender counts), a
damaged one fails its CRC-32 or validation. Forged frames that arrive *first* are a security
matter, kept out by mutual TLS and access control (``airgnn-mesh mesh up --secure``).
"""

from __future__ import annotations

import heapq
import random
import threading
import time
from typing import Any

from .. import wire

ACTIONS = ("dup", "late", "reorder", "truncate", "flip")
MARK = b"hostile"


class HostileActor:
    """Start with :meth:`start`, stop with :meth:`stop`; ``counts`` by action."""

    def __init__(self, session: Any, mesh: str, late_s: float, rate: float = 0.3, seed: int = 0) -> None:
        self.session, self.mesh, self.late_s, self.rate = session, mesh, float(late_s), float(rate)
        self._rng = random.Random(seed)
        self._heap: list = []
        self._held: dict[str, bytes] = {}
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._seq = 0
        self.counts = {a: 0 for a in (*ACTIONS, "garbage")}
        self._subs: list = []
        self._thread = threading.Thread(target=self._loop, name="hostile", daemon=True)

    def start(self) -> HostileActor:
        for kind in ("in", "tx", "rx", "out"):
            self._subs.append(
                self.session.declare_subscriber(
                    wire.key(self.mesh, kind, "*"),
                    lambda s: (
                        None if s.attachment is not None else self._on_sample(str(s.key_expr), s.payload.to_bytes())
                    ),
                )
            )
        self._thread.start()
        return self

    def _schedule(self, at: float, key: str, payload: bytes, action: str) -> None:
        with self._cv:
            self._seq += 1
            heapq.heappush(self._heap, (at, self._seq, key, payload))
            self.counts[action] += 1
            self._cv.notify()

    def _on_sample(self, key: str, payload: bytes) -> None:  # Zenoh callback: decide and enqueue only
        with self._cv:
            held = self._held.pop(key, None)
            r = self._rng.random()
            action = self._rng.choice(ACTIONS) if r < self.rate else None
        now = time.monotonic()
        if held is not None:
            self._schedule(now, key, held, "reorder")
        if action == "dup":
            self._schedule(now, key, payload, "dup")
        elif action == "late":
            self._schedule(now + self.late_s, key, payload, "late")
        elif action == "reorder":
            with self._cv:
                self._held[key] = payload  # sent after the next frame on this key
        elif action == "truncate" and len(payload) > 1:
            self._schedule(now, key, payload[: self._rng.randrange(1, len(payload))], "truncate")
        elif action == "flip" and payload:
            buf = bytearray(payload)
            buf[self._rng.randrange(len(buf))] ^= 1 << self._rng.randrange(8)
            self._schedule(now, key, bytes(buf), "flip")

    def garbage(self, n_nodes: int) -> None:
        """One garbage frame on every key kind (a node's, the weights, the topology)."""
        node = self._rng.randrange(n_nodes)
        now = time.monotonic()
        for k in (
            wire.key(self.mesh, "in", node),
            wire.key(self.mesh, "tx", node),
            wire.key(self.mesh, "rx", node),
            wire.key(self.mesh, "out", node),
            wire.key(self.mesh, "weights"),
            wire.key(self.mesh, "topology"),
        ):
            self._schedule(
                now, k, bytes(self._rng.randrange(256) for _ in range(self._rng.randrange(1, 64))), "garbage"
            )

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._cv:
                while not self._heap and not self._stop.is_set():
                    self._cv.wait(0.2)
                if self._stop.is_set():
                    return
                at, _, key, payload = self._heap[0]
                wait = at - time.monotonic()
                if wait > 0:
                    self._cv.wait(min(wait, 0.2))
                    continue
                heapq.heappop(self._heap)
            self.session.put(key, payload, attachment=MARK)  # marked: its own copies are not copied again

    def stop(self) -> dict:
        """Undeclare, stop the sender thread (bounded wait); returns ``counts``."""
        self._subs.clear()
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        self._thread.join(timeout=5)
        return dict(self.counts)
