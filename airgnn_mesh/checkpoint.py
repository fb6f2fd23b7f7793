"""Checkpoints: a trained model, its graph and its full config in one checksummed file.

Format: a numpy ``.npz`` (loaded with ``allow_pickle=False``, so loading runs no code) with
arrays ``graph/*`` and ``weights/*`` and one JSON document ``meta`` (format name and version,
the full resolved run config, the model config, the weights' metadata, a SHA-256 over every
array and the meta). Nothing in it needs the training code or torch to read: the weights
service and the mesh rebuild the model from it, and ``filters.model_from_weights`` rebuilds
the torch model. A file that fails any check is rejected with :class:`CheckpointError`
before any of it is used.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .graph import Graph
from .local import LayerWeights, ModelWeights

FORMAT = "airgnn-mesh-checkpoint"
FORMAT_VERSION = 1
CHECKPOINT_NAME = "model.npz"


class CheckpointError(ValueError):
    """A checkpoint or weights blob that is missing, corrupt or inconsistent."""


@dataclass
class Checkpoint:
    """What a checkpoint holds: ``config`` (full run config as a dict), graph, weights."""

    config: dict
    graph: Graph
    weights: ModelWeights
    extra: dict

    @property
    def model_config(self) -> dict:
        return self.config["model"]


# ---- weights <-> plain arrays (shared with the wire's weights blob) ------------------------
def weights_to_arrays(weights: ModelWeights) -> tuple[dict[str, np.ndarray], dict]:
    """Split ModelWeights into float64 arrays and a JSON-able header."""
    arrays: dict[str, np.ndarray] = {}
    for i, layer in enumerate(weights.layers):
        arrays[f"layer{i}/taps"] = np.ascontiguousarray(layer.taps, dtype=np.float64)
        arrays[f"layer{i}/bias"] = np.ascontiguousarray(layer.bias, dtype=np.float64)
    if weights.readout_weight is not None:
        arrays["readout/weight"] = np.ascontiguousarray(weights.readout_weight, dtype=np.float64)
        arrays["readout/bias"] = np.ascontiguousarray(weights.readout_bias, dtype=np.float64)
    header = {
        "n_layers": len(weights.layers),
        "nonlinearities": [layer.nonlinearity for layer in weights.layers],
        "output_nonlinearity": weights.output_nonlinearity,
        "input_scale": float(weights.input_scale),
        "output_scale": float(weights.output_scale),
        "version": int(weights.version),
        "meta": weights.meta,
    }
    return arrays, header


def weights_from_arrays(arrays: dict[str, Any], header: dict) -> ModelWeights:
    """Inverse of :func:`weights_to_arrays`; validates shapes and values (CheckpointError)."""
    try:
        n_layers = int(header["n_layers"])
        nonlin = list(header["nonlinearities"])
        if n_layers < 1 or len(nonlin) != n_layers:
            raise CheckpointError(f"weights header has n_layers={n_layers} with {len(nonlin)} nonlinearities")
        layers = []
        for i in range(n_layers):
            layers.append(
                LayerWeights(
                    np.asarray(arrays[f"layer{i}/taps"], dtype=np.float64),
                    np.asarray(arrays[f"layer{i}/bias"], dtype=np.float64),
                    str(nonlin[i]),
                )
            )
        has_readout = "readout/weight" in arrays
        weights = ModelWeights(
            layers=layers,
            readout_weight=np.asarray(arrays["readout/weight"], dtype=np.float64) if has_readout else None,
            readout_bias=np.asarray(arrays["readout/bias"], dtype=np.float64) if has_readout else None,
            output_nonlinearity=str(header["output_nonlinearity"]),
            input_scale=float(header["input_scale"]),
            output_scale=float(header["output_scale"]),
            version=int(header["version"]),
            meta=dict(header.get("meta") or {}),
        )
    except KeyError as exc:
        raise CheckpointError(f"weights lack {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        if isinstance(exc, CheckpointError):
            raise
        raise CheckpointError(f"weights are malformed: {exc}") from None
    try:
        weights.validate()
    except ValueError as exc:
        raise CheckpointError(f"weights are inconsistent: {exc}") from None
    return weights


def digest(arrays: dict[str, np.ndarray], header: Any) -> str:
    """SHA-256 over the sorted arrays (name, dtype, shape, bytes) and the JSON header."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(json.dumps(header, sort_keys=True).encode())
    return h.hexdigest()


# ---- files ----------------------------------------------------------------------------------
def save_checkpoint(
    path: str | os.PathLike, config: dict, graph: Graph, weights: ModelWeights, extra: dict | None = None
) -> Path:
    """Write a checkpoint atomically (temp file + rename). Returns the path."""
    path = Path(path)
    warrays, wheader = weights_to_arrays(weights)
    arrays = {f"weights/{k}": v for k, v in warrays.items()}
    arrays.update({f"graph/{k}": np.asarray(v) for k, v in graph.to_arrays().items()})
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": config,
        "weights": wheader,
        "extra": extra or {},
    }
    meta["sha256"] = digest(arrays, {k: v for k, v in meta.items() if k != "sha256"})
    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """Read and verify a checkpoint (file or run directory). Raises CheckpointError."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            files = {k: data[k] for k in data.files}
    except Exception as exc:  # zipfile.BadZipFile, ValueError, OSError, EOFError ...
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if "meta" not in files:
        raise CheckpointError(f"{path} has no meta record")
    try:
        meta = json.loads(str(files.pop("meta")))
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f"{path} meta is not JSON: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an {FORMAT} file")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has format_version {meta.get('format_version')!r}, this code reads {FORMAT_VERSION}"
        )
    want = meta.get("sha256")
    got = digest(files, {k: v for k, v in meta.items() if k != "sha256"})
    if want != got:
        raise CheckpointError(f"{path} checksum mismatch (stored {str(want)[:12]}..., computed {got[:12]}...)")
    weights = weights_from_arrays(
        {k[len("weights/") :]: v for k, v in files.items() if k.startswith("weights/")}, meta["weights"]
    )
    try:
        graph = Graph.from_arrays({k[len("graph/") :]: v for k, v in files.items() if k.startswith("graph/")})
    except ValueError as exc:
        raise CheckpointError(f"{path} graph is invalid: {exc}") from None
    if not isinstance(meta.get("config"), dict) or "model" not in meta["config"]:
        raise CheckpointError(f"{path} config lacks the model section")
    return Checkpoint(meta["config"], graph, weights, meta.get("extra") or {})
