"""Weights service: a checkpoint's weights as a versioned, checksummed blob over Zenoh.

Key ``airgnn/<mesh>/weights`` (DESIGN.md "The mesh runtime"): a queryable answers late joiners
with the current :class:`airgnn_mesh.wire.WeightsFrame`; a new version is announced by a put
on the same key (``airgnn-mesh weights publish``), which the service also adopts, so later
joiners get it. A receiver checks, with :func:`verify_frame`, that the header's version
matches the frame's and that the SHA-256 (:func:`airgnn_mesh.checkpoint.digest` over the
arrays and header) matches, then rebuilds the weights (shapes validated); a blob failing any
check is rejected and the old weights stay. numpy + msgpack only (no torch); library code here
receives an open session and never builds a Zenoh config.
"""

from __future__ import annotations

import os
import queue
import threading
from pathlib import Path
from typing import Any

import msgpack

from ... import wire
from ...checkpoint import CheckpointError, digest, weights_from_arrays, weights_to_arrays
from ...local import ModelWeights
from .waiting import wait_matching


def weights_frame(weights: ModelWeights, version: int | None = None) -> wire.WeightsFrame:
    """The blob of ``weights`` (its own version unless ``version`` is given)."""
    arrays, header = weights_to_arrays(weights)
    if version is not None:
        header["version"] = int(version)
    return wire.WeightsFrame(int(header["version"]), digest(arrays, header), header, arrays)


def verify_frame(frame: wire.WeightsFrame) -> ModelWeights:
    """Check version and checksum and rebuild the weights. Raises CheckpointError."""
    if frame.header.get("version") != frame.version:
        raise CheckpointError(
            f"weights frame version {frame.version} != header version {frame.header.get('version')!r}"
        )
    try:
        got = digest(frame.arrays, frame.header)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"weights header not hashable: {exc}") from None
    if got != frame.sha256:
        raise CheckpointError(f"weights checksum mismatch (frame {frame.sha256[:12]}..., computed {got[:12]}...)")
    return weights_from_arrays(frame.arrays, frame.header)


def decode_weights(payload: bytes) -> tuple[wire.WeightsFrame, ModelWeights]:
    """Decode + verify; raises FrameError or CheckpointError (both ValueError)."""
    frame = wire.decode(payload, expect="weights")
    return frame, verify_frame(frame)


def fetch_weights(session: Any, mesh: str, timeout_s: float = 5.0) -> tuple[wire.WeightsFrame, ModelWeights] | None:
    """Ask the weights service for the current blob (late joiner). None if none answered
    with a valid blob within ``timeout_s``."""
    best = None
    for reply in session.get(wire.key(mesh, "weights"), timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            frame, w = decode_weights(reply.ok.payload.to_bytes())
        except ValueError:
            continue
        if best is None or frame.version > best[0].version:
            best = (frame, w)
    return best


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


def current_version(session: Any, mesh: str, timeout_s: float = 3.0) -> int | None:
    """Version the mesh's weights service serves now (None when none answers)."""
    got = fetch_weights(session, mesh, timeout_s)
    return None if got is None else got[0].version


def publish_weights(
    session: Any, mesh: str, weights: ModelWeights, version: int | None = None, timeout_s: float = 5.0
) -> int:
    """Announce ``weights`` as a new version (default: served version + 1). Waits until a
    subscriber matches (a put before that is lost), then puts. Returns the version."""
    import zenoh

    if version is None:
        cur = current_version(session, mesh, timeout_s)
        version = max(int(weights.version), (cur or 0) + 1)
    frame = weights_frame(weights, version)
    pub = session.declare_publisher(wire.key(mesh, "weights"), congestion_control=zenoh.CongestionControl.BLOCK)
    if not wait_matching(pub, timeout_s):
        raise TimeoutError(f"no subscriber on {wire.key(mesh, 'weights')} within {timeout_s:g} s (is the mesh up?)")
    pub.put(wire.encode(frame))
    return frame.version
