"""Reading a supervisor's output: the lines of a child process, and waiting for one of them.

Used where a script or a test drives ``airgnn-mesh mesh up`` as a child process and waits for
its "ready in" line (deploy/*.py, the tests). Every wait has a timeout.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any


def output_lines(proc: Any) -> queue.Queue:
    """A queue of ``proc``'s stdout lines (None at EOF), filled by a daemon thread."""
    lines: queue.Queue = queue.Queue()

    def pump() -> None:
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return lines


def wait_line(
    lines: queue.Queue,
    match: str | Callable[[str], bool],
    timeout_s: float,
    on_line: Callable[[str], Any] | None = None,
) -> str:
    """The first line from ``lines`` (see :func:`output_lines`) that contains ``match`` (or for
    which ``match(line)`` is true); ``on_line`` sees every line read. TimeoutError naming what
    came instead after ``timeout_s``; EOFError if the process ended first."""
    test = (lambda line: match in line) if isinstance(match, str) else match
    deadline = time.monotonic() + timeout_s
    seen: list[str] = []
    while True:
        try:
            line = lines.get(timeout=max(0.01, deadline - time.monotonic()))
        except queue.Empty:
            raise TimeoutError(f"no line matching {match!r} within {timeout_s:g} s; got {seen[-20:]}") from None
        if line is None:
            raise EOFError(f"the process ended before a line matching {match!r}; got {seen[-20:]}")
        seen.append(line)
        if on_line is not None:
            on_line(line)
        if test(line):
            return line
