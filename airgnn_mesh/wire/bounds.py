"""The wire format's version, its bounds (one constant each) and its one error type."""

from __future__ import annotations

import numpy as np

WIRE_VERSION = 2  # 2: CRC-32 trailer, InputFrame.weights_version, RoundFrame
MAX_BATCH = 1 << 16  # samples in one frame
MAX_FEATURES = 4096  # values per sample
MAX_NODES = 1 << 20  # node ids are below this
MAX_ELEMENTS = 1 << 26  # values in any one array
MAX_ID = 1 << 62  # inference ids and versions
MAX_INDEX = 1024  # layer and shift indices of a round
MAX_ARRAYS = 1024  # arrays in one weights blob
MAX_ROUND_VERSIONS = 64  # distinct weights versions a round report may list
MAX_PAYLOAD = 1 << 30  # bytes of one frame
DTYPES = {"f8": np.dtype("<f8"), "f4": np.dtype("<f4"), "i8": np.dtype("<i8")}
F8 = DTYPES["f8"]
FLOAT_DTYPES = {"f8": F8, "f4": DTYPES["f4"]}


class FrameError(ValueError):
    """A frame that fails to decode or validate (it is dropped and counted)."""
