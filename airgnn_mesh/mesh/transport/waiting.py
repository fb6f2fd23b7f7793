"""Waiting on Zenoh state without polling: a publisher's first matching subscriber.

A put before any subscriber matches is lost (ZENOH-NOTES.md, "Anything published before a
subscriber exists is lost: handshake first"), so publishers that must not lose their first
frame wait for a match; a matching listener wakes the wait, no sleep loop.
"""

from __future__ import annotations

import threading
from typing import Any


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
