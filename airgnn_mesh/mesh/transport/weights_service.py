"""The weights service: serves the current weights blob to late joiners, adopts new versions.

Key ``airgnn/<mesh>/weights`` (docs/design.md, "Keys"): a queryable answers late joiners
with the current :class:`airgnn_mesh.wire.WeightsFrame`; a new version is announced by a put
on the same key (:func:`airgnn_mesh.mesh.transport.weights_client.publish_weights`), which
the service verifies (:mod:`airgnn_mesh.mesh.transport.weights_codec`) and adopts, so later
joiners get it. numpy + msgpack only (no torch); it receives an open session.
"""

from __future__ import annotations

import os
import queue
import threading
from pathlib import Path
from typing import Any

import msgpack

from ... import wire
from .weights_codec import decode_weights, verify_frame

STATE_KEEP = 4  # published versions kept in a service's state directory


def save_state(state_dir: Path, payload: bytes, version: int) -> Path:
    """Write a verified blob as ``weights-v<version>.msgpack`` (atomic rename); keep the newest
    :data:`STATE_KEEP`."""
    state_dir = Path(state_dir)
    state_dir.mkdir(parents=True, exist_ok=True)
    path = state_dir / f"weights-v{int(version)}.msgpack"
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(payload)
    os.replace(tmp, path)
    for old in sorted(_state_files(state_dir), reverse=True)[STATE_KEEP:]:
        old[1].unlink(missing_ok=True)
    return path


def _state_files(state_dir: Path) -> list[tuple[int, Path]]:
    out = []
    for f in Path(state_dir).glob("weights-v*.msgpack"):
        tail = f.name[len("weights-v") : -len(".msgpack")]
        if tail.isdigit():
            out.append((int(tail), f))
    return out


def load_state(state_dir: Path | None) -> wire.WeightsFrame | None:
    """The newest blob in ``state_dir`` that decodes and verifies (a corrupt file is skipped)."""
    if state_dir is None or not Path(state_dir).is_dir():
        return None
    for _, f in sorted(_state_files(Path(state_dir)), reverse=True):
        try:
            frame, _ = decode_weights(f.read_bytes())
        except (OSError, ValueError):
            continue
        return frame
    return None


class WeightsService:
    """Serves the newest verified weights blob; adopts newer versions announced by a put.

    Declares: queryable + subscriber on ``weights``, liveliness ``alive/weights/<ident>``. The
    shape of every mesh service: the subscriber only enqueues, :meth:`run` adopts; the
    queryables answer from the current blob.
    ``counters['rejected']`` counts blobs that failed decoding or verification. With
    ``state_dir``, every adopted version is saved there and a restarted service starts from
    the newest saved one that is newer than ``frame`` (a restart loses no published version).
    """

    def __init__(
        self, session: Any, mesh: str, frame: wire.WeightsFrame, ident: str = "0", state_dir: Path | None = None
    ) -> None:
        verify_frame(frame)
        saved = load_state(state_dir)
        if saved is not None and saved.version > frame.version:
            frame = saved
        self.state_dir = None if state_dir is None else Path(state_dir)
        self.mesh = mesh
        self._lock = threading.Lock()
        self._frame = frame
        self._payload = wire.encode(frame)
        self.counters = {"rejected": 0, "served": 0, "versions": 1}
        self._q: queue.SimpleQueue = queue.SimpleQueue()  # published blobs, adopted by run()
        k = wire.key(mesh, "weights")
        self._queryable = session.declare_queryable(k, self._on_query, complete=True)
        self._subscriber = session.declare_subscriber(k, self._on_put)
        self._ident = ident
        self._stats = session.declare_queryable(wire.key(mesh, "stats/weights", ident), self._on_stats, complete=True)
        self._token = session.liveliness().declare_token(wire.alive_key(mesh, "weights", ident))

    @property
    def version(self) -> int:
        return self._frame.version

    def _on_query(self, query: Any) -> None:
        with self._lock:
            payload = self._payload
            self.counters["served"] += 1
        with query:
            query.reply(wire.key(self.mesh, "weights"), payload)

    def _on_stats(self, query: Any) -> None:

        with query:
            query.reply(
                wire.key(self.mesh, "stats/weights", self._ident),
                msgpack.packb({"role": "weights", **self.counters, "version": self.version}),
            )

    def _on_put(self, sample: Any) -> None:
        self._q.put(sample.payload.to_bytes())  # adopted by the run loop

    def adopt(self, payload: bytes) -> bool:
        """Verify a published blob and serve it if it is newer (saved first with ``state_dir``);
        a blob that fails is counted in ``rejected``. True when it was adopted."""
        try:
            frame, _ = decode_weights(payload)
        except ValueError:
            with self._lock:
                self.counters["rejected"] += 1
            return False
        with self._lock:
            if frame.version <= self._frame.version:
                return False
            if self.state_dir is not None:
                save_state(self.state_dir, payload, frame.version)
            self._frame, self._payload = frame, payload
            self.counters["versions"] += 1
        return True

    def run(self, stop: threading.Event, parent_pid: int | None = None) -> int:
        """Adopt published versions until ``stop`` is set or the ``parent_pid`` process is gone."""
        while not stop.is_set():
            if parent_pid is not None and os.getppid() != parent_pid:
                break
            try:
                payload = self._q.get(timeout=0.2)
            except queue.Empty:
                continue
            self.adopt(payload)
        return 0

    def close(self) -> None:
        """Drop the declarations (the token first: the mesh sees the service go)."""
        self._token = self._stats = self._subscriber = self._queryable = None
