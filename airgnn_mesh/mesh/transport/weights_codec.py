"""The weights blob: a checkpoint's weights as a versioned, checksummed WeightsFrame.

:func:`weights_frame` builds the blob of a :class:`airgnn_mesh.local.ModelWeights`;
:func:`verify_frame` checks, before anything is used, that the header's version matches the
frame's and that the SHA-256 (:func:`airgnn_mesh.checkpoint.digest` over the arrays and the
header) matches, then rebuilds the weights (shapes validated); a blob failing any check raises
CheckpointError and its receiver keeps the weights it has. numpy + msgpack only (no I/O).
"""

from __future__ import annotations

from ... import wire
from ...checkpoint import CheckpointError, digest, weights_from_arrays, weights_to_arrays
from ...local import ModelWeights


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
