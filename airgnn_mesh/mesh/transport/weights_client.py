"""The receiving and publishing side of the weights service (key ``airgnn/<mesh>/weights``).

A late joiner asks the service for the current blob (:func:`fetch_weights`); a node agent
also takes every put on the key and keeps a blob only after :func:`decode_weights` verified it;
``weights publish`` and ``train --publish-to`` announce a new version with a put
(:func:`publish_weights`), which the service adopts for later joiners. Library code here
receives an open session and never builds a Zenoh config; the node agent imports this module,
never the service's.
"""

from __future__ import annotations

from typing import Any

from ... import wire
from ...checkpoint import load_checkpoint
from ...local import ModelWeights
from .run_state import MeshAddress
from .session import open_client
from .waiting import wait_matching
from .weights_codec import decode_weights, weights_frame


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


def publish_run_weights(address: MeshAddress, run_dir: str, version: int | None = None, timeout_s: float = 5.0) -> int:
    """``weights publish``: announce the weights of ``run_dir``'s checkpoint (read and verified
    before any network wait) to the mesh at ``address``; returns the version published."""
    weights = load_checkpoint(run_dir).weights
    with open_client(address.endpoint, address.zenoh_config) as session:
        return publish_weights(session, address.mesh, weights, version, timeout_s)
