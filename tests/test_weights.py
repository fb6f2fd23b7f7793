"""Weights blobs (airgnn_mesh/mesh/transport/weights_codec.py): fuzzed blobs are rejected with the documented errors.

Strategies in fuzz_strategies.py, which says how the fuzzing works.
"""

from __future__ import annotations

from fuzz_strategies import FUZZ, N_CASES, ignore_runtime_warnings, mutated_frame, pack
from hypothesis import given, settings
from hypothesis import strategies as st

from airgnn_mesh import wire
from airgnn_mesh.checkpoint import CheckpointError, digest
from airgnn_mesh.mesh.transport.weights_codec import decode_weights

pytestmark = ignore_runtime_warnings


@settings(max_examples=N_CASES["weights_blobs"], **FUZZ)
@given(mutated_frame("weights"), st.booleans())
def test_weights_blobs_rejected_with_value_errors(d, rehash):
    if rehash:  # a well-formed, correctly checksummed blob of bad contents: verification must still hold
        try:
            frame = wire.decode(pack(d), expect="weights")
            d["sha"] = digest(frame.arrays, frame.header)
            d["hdr"] = {**frame.header, "version": frame.version} if isinstance(frame.header, dict) else frame.header
            d["sha"] = digest(frame.arrays, d["hdr"])
        except (wire.FrameError, TypeError, ValueError):
            pass
    try:
        _, w = decode_weights(pack(d))
    except (wire.FrameError, CheckpointError):
        return
    w.validate()
