"""An in-memory fake of the part of ``zenoh.Session`` the node agent, the emulator and the driver use.

:class:`FakeSession` stands in for the session the real process loops (``node_agent.agent.run_node``,
``channel_emulator.service.run_emulator``) and :class:`~airgnn_mesh.mesh.transport.driver.ZenohDriver` are
given, so their frame handling and counters run without a router. :class:`Loop` runs a process loop
in a thread over one, :func:`wait` takes from a queue with a timeout that fails the test.
"""

from __future__ import annotations

import queue
import threading

import msgpack


class _Payload:
    def __init__(self, b: bytes) -> None:
        self._b = b

    def to_bytes(self) -> bytes:
        return self._b


class _Sample:
    def __init__(self, key_expr: str, payload: bytes = b"", kind=None) -> None:
        self.key_expr, self.payload, self.kind = key_expr, _Payload(payload), kind


class _Query:
    def __init__(self) -> None:
        self.replies: list = []
        self.payload = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def reply(self, key_expr, payload) -> None:
        self.replies.append(msgpack.unpackb(payload))


class _Reply:
    def __init__(self, payload: bytes) -> None:
        self.ok, self.err = _Sample("w", payload), None


class FakeSession:
    """The part of ``zenoh.Session`` the node agent, the emulator and the driver use, in memory.

    * publishers: every put on a declared publisher is appended to ``puts`` as ``(key, payload)``
      and passed to ``on_put(key, payload)`` when one is given;
    * subscribers: :meth:`deliver` calls the handlers of the subscribers whose key expression is
      the key itself or ``<prefix>/*`` of it;
    * queryables: :meth:`stats` queries the one declared on a key and returns its (msgpack) reply;
    * liveliness: a subscriber on ``.../alive/weights/...`` is told at once that the weights
      service is up (a PUT sample); other liveliness subscribers and tokens see nothing;
    * ``get`` answers with ``weights_payload`` (the weights service's blob) when one is given.
    """

    def __init__(self, weights_payload: bytes | None = None, on_put=None) -> None:
        self.subs: dict[str, list] = {}
        self.queryables: dict[str, object] = {}
        self.puts: list[tuple[str, bytes]] = []
        self.weights_payload = weights_payload
        self.on_put = on_put or (lambda k, p: None)

    # session API
    def declare_subscriber(self, key_expr, handler, **kw):
        self.subs.setdefault(key_expr, []).append(handler)
        return object()

    def declare_publisher(self, key_expr, **kw):
        session = self

        class Pub:
            def put(self, payload):
                session.puts.append((key_expr, bytes(payload)))
                session.on_put(key_expr, bytes(payload))

        return Pub()

    def declare_queryable(self, key_expr, handler, **kw):
        self.queryables[key_expr] = handler
        return object()

    def liveliness(self):
        class Liveliness:
            def declare_subscriber(self, key_expr, handler, history=False):
                if "/alive/weights/" in key_expr:  # the weights service is up
                    import zenoh

                    handler(_Sample(key_expr.replace("*", "0"), kind=zenoh.SampleKind.PUT))
                return object()

            def declare_token(self, key_expr):
                return object()

        return Liveliness()

    def get(self, selector, timeout=None):
        return [_Reply(self.weights_payload)] if self.weights_payload else []

    # test side
    def deliver(self, key_expr: str, payload: bytes) -> None:
        for pattern, handlers in self.subs.items():
            if pattern == key_expr or (pattern.endswith("/*") and key_expr.rsplit("/", 1)[0] == pattern[:-2]):
                for h in handlers:
                    h(_Sample(key_expr, payload))

    def stats(self, key_expr: str) -> dict:
        q = _Query()
        self.queryables[key_expr](q)
        return q.replies[0]


class Loop:
    """Runs a process loop in a thread over a FakeSession; stopped and joined at teardown."""

    def __init__(self, target, session, *args, **kw) -> None:
        self.stop = threading.Event()
        self.session = session
        self.thread = threading.Thread(target=target, args=(session, *args, self.stop), kwargs=kw, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        assert not self.thread.is_alive(), "process loop did not stop"


def wait(q: queue.Queue, what: str, timeout_s: float = 10.0):
    """The next item of ``q``; fails the test naming ``what`` after ``timeout_s``."""
    try:
        return q.get(timeout=timeout_s)
    except queue.Empty:
        raise AssertionError(f"timed out waiting for {what}") from None
