"""Arrays on the wire (``{"dt", "sh", "b"}`` records) and the per-field validators of the full path."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .bounds import DTYPES, F8, MAX_BATCH, MAX_ELEMENTS, MAX_FEATURES, MAX_ID, MAX_NODES, FrameError


def pack_array(a: np.ndarray) -> dict:
    """Array -> wire map (float64, float32 or int64 only)."""
    if type(a) is np.ndarray and a.dtype is F8:  # the frames' common case: no conversion
        return {"dt": "f8", "sh": list(a.shape), "b": a.tobytes()}
    arr = np.asarray(a)
    if arr.dtype.kind == "f" and arr.dtype.itemsize == 4:
        name = "f4"
    elif arr.dtype.kind in "iub":
        name = "i8"
    else:
        name = "f8"
    return {"dt": name, "sh": list(arr.shape), "b": np.ascontiguousarray(arr, dtype=DTYPES[name]).tobytes()}


def unpack_array(obj: Any, what: str, ndim: int | None = None, float_only: bool = True) -> np.ndarray:
    """Wire map -> read-only array, validated (dtype, shape bounds, byte count, finite)."""
    if type(obj) is not dict or len(obj) != 3:
        raise FrameError(f"{what}: not an array record")
    name, shape, buf = obj.get("dt"), obj.get("sh"), obj.get("b")
    dt = DTYPES.get(name) if type(name) is str else None
    if dt is None or (float_only and name == "i8"):
        raise FrameError(f"{what}: dtype {name!r} not allowed")
    if type(shape) is not list or len(shape) > 4 or (ndim is not None and len(shape) != ndim):
        raise FrameError(f"{what}: bad shape {shape!r} (expected {ndim} dimensions)")
    n = 1
    for d in shape:
        if type(d) is not int or d < 0:
            raise FrameError(f"{what}: bad shape {shape!r}")
        n *= d
    if n > MAX_ELEMENTS:
        raise FrameError(f"{what}: {n} elements exceed the bound {MAX_ELEMENTS}")
    if type(buf) is not bytes or len(buf) != n * dt.itemsize:
        raise FrameError(f"{what}: {len(buf) if isinstance(buf, bytes) else '?'} bytes for shape {shape} {name}")
    arr = np.frombuffer(buf, dtype=dt).reshape(shape)
    # all finite <=> the sum is finite, except when the sum overflows: then check exactly
    if dt.kind == "f" and not math.isfinite(float(arr.sum())) and not np.isfinite(arr).all():
        raise FrameError(f"{what}: non-finite values")
    return arr


def frame_values(obj: Any, what: str, max_features: int = MAX_FEATURES) -> np.ndarray:
    arr = unpack_array(obj, what, ndim=2)
    if not (1 <= arr.shape[0] <= MAX_BATCH and 1 <= arr.shape[1] <= max_features):
        raise FrameError(f"{what}: shape {arr.shape} outside (1..{MAX_BATCH}, 1..{max_features})")
    return arr


def field_int(d: dict, name: str, lo: int = 0, hi: int = MAX_ID) -> int:
    v = d.get(name)
    if type(v) is not int or not lo <= v <= hi:
        raise FrameError(f"field {name!r} must be an int in [{lo}, {hi}], got {v!r}")
    return v


def field_str(d: dict, name: str, max_len: int = 4096, optional: bool = False) -> str | None:
    v = d.get(name)
    if v is None and optional:
        return None
    if not isinstance(v, str) or len(v) > max_len:
        raise FrameError(f"field {name!r} must be a string of at most {max_len} chars")
    return v


def ids_below(values: list, bound: int) -> bool:
    for v in values:
        if type(v) is not int or not 0 <= v < bound:
            return False
    return True


def node_list(d: dict, name: str) -> tuple[int, ...]:
    v = d.get(name, [])
    if type(v) is not list or len(v) > MAX_NODES or not ids_below(v, MAX_NODES):
        raise FrameError(f"field {name!r} must be a list of node ids")
    return tuple(v)
