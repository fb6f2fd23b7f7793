"""A fault-injecting wrapper around a publisher: drop, duplicate, delay, reorder, truncate.

Used by a node agent started with ``--inject SPEC`` (``python -m airgnn_mesh.chaos.faulty_node
... --inject "drop=0.05,dup=0.05,seed=3"``, spawned for the nodes of ``MeshSpec.inject``) to
misbehave on its own ``tx`` key, so the scenarios of ``airgnn-mesh chaos`` exercise the
emulator's and the other nodes' handling of a faulty sender over real Zenoh links.
numpy-free (a node agent stays light).

SPEC is ``name=value`` pairs, comma-separated; probabilities are per put:

* ``drop`` P: the frame is not sent (the sender is late, then missing, for that round);
* ``dup`` P: the frame is sent twice (the second copy must be rejected as a duplicate);
* ``delay`` P with ``delay_s`` S: the put waits S seconds first (a slow sender, past the
  round deadline when S exceeds it);
* ``reorder`` P: the frame is held and sent after the next one;
* ``truncate`` P: only the first half of the bytes is sent (must fail to decode);
* ``seed`` N: the generator's seed.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass
from typing import Any

_PROBS = ("drop", "dup", "delay", "reorder", "truncate")


@dataclass(frozen=True)
class FaultSpec:
    drop: float = 0.0
    dup: float = 0.0
    delay: float = 0.0
    reorder: float = 0.0
    truncate: float = 0.0
    delay_s: float = 0.0
    seed: int = 0

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """``"drop=0.05,dup=0.1,seed=3"`` -> FaultSpec (ValueError naming the bad item)."""
        values: dict = {}
        for item in (t.strip() for t in text.split(",")):
            if not item:
                continue
            name, sep, raw = item.partition("=")
            if not sep or name not in (*_PROBS, "delay_s", "seed"):
                raise ValueError(
                    f"fault spec item {item!r}: expected one of {', '.join((*_PROBS, 'delay_s', 'seed'))}=VALUE"
                )
            try:
                value = int(raw) if name == "seed" else float(raw)
            except ValueError:
                raise ValueError(f"fault spec item {item!r}: {raw!r} is not a number") from None
            if name in _PROBS and not 0.0 <= value <= 1.0:
                raise ValueError(f"fault spec item {item!r}: a probability must be in [0, 1]")
            if name == "delay_s" and not 0.0 <= value <= 60.0:
                raise ValueError(f"fault spec item {item!r}: delay_s must be in [0, 60]")
            values[name] = value
        return cls(**values)


class FaultyPublisher:
    """``put(payload)`` like a Zenoh publisher, with the faults of ``spec``; ``counts`` says
    how many of each were injected."""

    def __init__(self, publisher: Any, spec: FaultSpec) -> None:
        self._pub, self.spec = publisher, spec
        self._rng = random.Random(spec.seed)
        self._held: bytes | None = None
        self.counts = {name: 0 for name in _PROBS}

    def _hit(self, name: str) -> bool:
        p = getattr(self.spec, name)
        if p > 0.0 and self._rng.random() < p:
            self.counts[name] += 1
            return True
        return False

    def put(self, payload: bytes) -> None:
        if self._hit("drop"):
            return
        if self._hit("truncate"):
            payload = payload[: len(payload) // 2]
        if self._hit("delay"):
            time.sleep(self.spec.delay_s)
        if self._held is None and self._hit("reorder"):
            self._held = payload
            return
        self._pub.put(payload)
        if self._hit("dup"):
            self._pub.put(payload)
        if self._held is not None:
            held, self._held = self._held, None
            self._pub.put(held)
