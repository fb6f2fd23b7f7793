"""Keep a router's link closes from blocking Zenoh's receive threads: ``SO_LINGER`` off.

Zenoh 1.10.2 sets ``SO_LINGER`` to 10 s on every TCP and TLS link (a constant of its link
code, no config key). When a peer's cable is cut, the router closes that link at the lease's
expiry, from the link's receive task on Zenoh's RX runtime; the socket still holds data the
peer never acknowledged, so ``close(2)`` blocks that runtime thread until the data is
delivered or for 10 s (kernel stack ``sk_stream_wait_close``). With two or more such closes
every RX worker is blocked and the router reads no frame from any link: the whole mesh
stalls 10 s, and the leases of the other cut sessions expire 10 s late (deploy/README.md,
"Rehearsing several hosts with network namespaces", has the thread stacks).

:class:`LingerOff` turns linger off on the process's own TCP sockets (the kernel's default:
``close`` returns at once and the kernel still tries to deliver what is left, in the
background). It looks at ``/proc/self/fd`` every ``interval_s`` from a daemon thread of its
own (never the caller's loop) and only reads and sets socket options: Zenoh's descriptors are
used through a duplicate, never closed. Linux only (elsewhere :meth:`LingerOff.start` does
nothing).
"""

from __future__ import annotations

import os
import socket
import struct
import threading
import time

LINGER_OFF = struct.pack("ii", 0, 0)  # struct linger {l_onoff = 0, l_linger = 0}


def linger_off(fd: int) -> bool | None:
    """Turn ``SO_LINGER`` off on the TCP socket behind descriptor ``fd`` (through a duplicate).

    True: it was on and is off now; False: it was already off; None: ``fd`` is not (or no
    longer) a TCP socket."""
    try:
        dup = os.dup(fd)
    except OSError:
        return None
    try:
        sock = socket.socket(fileno=dup)  # owns the duplicate only
    except OSError:
        os.close(dup)
        return None
    with sock:
        try:
            if sock.type != socket.SOCK_STREAM or sock.family not in (socket.AF_INET, socket.AF_INET6):
                return None
            onoff, _ = struct.unpack("ii", sock.getsockopt(socket.SOL_SOCKET, socket.SO_LINGER, 8))
            if not onoff:
                return False
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, LINGER_OFF)
            return True
        except OSError:
            return None


class LingerOff:
    """A daemon thread that turns linger off on every TCP socket this process opens or accepts.

    A socket is looked at in every pass for its first ``settle_s`` seconds: Zenoh sets its
    linger only once the link is up (after the TLS handshake), which can be after the first
    look; after that every socket is looked at again each ``recheck_s``."""

    def __init__(self, interval_s: float = 0.2, settle_s: float = 5.0, recheck_s: float = 5.0) -> None:
        self.interval_s, self.settle_s, self.recheck_s = float(interval_s), float(settle_s), float(recheck_s)
        self.changed = 0  # sockets whose linger was turned off
        self._first_seen: dict[tuple[int, str], float] = {}  # (fd, "socket:[inode]") -> monotonic time
        self._last_full = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="linger-off", daemon=True)

    def scan(self) -> int:
        """One pass over ``/proc/self/fd``; returns how many sockets it changed."""
        try:
            fds = os.listdir("/proc/self/fd")
        except OSError:
            return 0
        now = time.monotonic()
        full = now - self._last_full >= self.recheck_s
        if full:
            self._last_full = now
        changed = 0
        seen = {}
        for name in fds:
            try:
                key = (int(name), os.readlink(f"/proc/self/fd/{name}"))
            except (OSError, ValueError):
                continue
            if not key[1].startswith("socket:"):
                continue
            first = seen[key] = self._first_seen.get(key, now)
            if full or now - first <= self.settle_s:
                changed += bool(linger_off(key[0]))
        self._first_seen = seen
        self.changed += changed
        return changed

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self.scan()
            except Exception:  # noqa: BLE001 - a pass that fails must not end the guard
                continue

    def start(self) -> LingerOff:
        if os.path.isdir("/proc/self/fd"):
            self.scan()
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def __enter__(self) -> LingerOff:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
