"""Waiting on mesh state, always with a timeout.

* :func:`wait_matching`: a publisher's first matching subscriber, without polling. A put
  before any subscriber matches is lost (docs/zenoh.md, "Pitfalls": anything published before
  a subscriber exists is lost, so handshake first), so publishers that must not lose their first
  frame wait for a match; a matching listener wakes the wait, no sleep loop.
* :func:`wait_until`: a condition that only a query can see (every process's counters on
  ``stats/**``, the version a service serves, files another process writes), asked again at
  an interval until it holds. Where the state announces itself (liveliness, round reports,
  a matching subscriber), wait on that event instead (``ZenohDriver.wait_nodes`` /
  ``wait_gone``, ``MeshObserver.wait_rounds``, :func:`wait_matching`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def wait_matching(publisher: Any, timeout_s: float) -> bool:
    """Block until ``publisher`` has a matching subscriber (True) or ``timeout_s`` passed (False)."""
    if publisher.matching_status.matching:
        return True
    matched = threading.Event()
    listener = publisher.declare_matching_listener(lambda status: matched.set() if status.matching else None)
    try:  # re-check: a subscriber may have matched before the listener existed
        return publisher.matching_status.matching or matched.wait(max(0.0, timeout_s))
    finally:
        listener.undeclare()  # a callback listener runs in the background until undeclared


def wait_until(
    predicate: Callable[[], T],
    timeout_s: float,
    what: str,
    interval_s: float = 0.02,
    stop: threading.Event | None = None,
) -> T:
    """The first true value of ``predicate()``, asked every ``interval_s`` (each ask may itself
    be a query with its own timeout). TimeoutError naming ``what`` after ``timeout_s``;
    InterruptedError when ``stop`` is set first."""
    pause = stop if stop is not None else threading.Event()
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"{what} not within {timeout_s:g} s")
        if pause.wait(min(interval_s, left)):
            raise InterruptedError(f"stopped while waiting for {what}")
