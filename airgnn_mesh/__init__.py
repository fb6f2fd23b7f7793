"""airgnn-mesh: graph neural networks over the air, trained centrally, run as a Zenoh mesh.

This package's top level imports neither torch nor zenoh, so node agents stay light. It
exports the torch-free pieces directly (:class:`Graph`, :class:`ChannelConfig`, :data:`IDEAL`,
the numpy channel draws) and the torch API of ``airgnn_mesh.nn`` (``AirGSO``, ``AirGF``,
``AirGNN``, ``ModelConfig``, ``ChannelDraw``, ``load_run``, ``export_program``, ...) on first
use, which imports torch only then; and :class:`Mesh` (``airgnn_mesh.mesh.apps.session``: start
or attach to a mesh of a trained run, ``infer(x)``), whose module imports neither. docs/api.md
shows the API on one page.
"""

from __future__ import annotations

from typing import Any

from .channel import IDEAL, ChannelConfig, Realization, apply, draw_realization, round_rng
from .graph import Graph

__version__ = "0.1.0"

# names of airgnn_mesh.nn served lazily (importing them imports torch)
_TORCH_API = (
    "AirGF",
    "AirGNN",
    "AirGSO",
    "ChannelDraw",
    "IdealAirGNN",
    "ModelConfig",
    "ShiftOperatorWarning",
    "draw_realization_torch",
    "export_onnx",
    "export_program",
    "load_run",
)

_MESH_API = ("Mesh", "MeshOutputs")  # served lazily from airgnn_mesh.mesh.apps.session

__all__ = [
    "IDEAL",
    "ChannelConfig",
    "Graph",
    "Realization",
    "apply",
    "draw_realization",
    "round_rng",
    *_TORCH_API,
    *_MESH_API,
]


def __getattr__(name: str) -> Any:
    if name in _TORCH_API:
        from . import nn

        return getattr(nn, name)
    if name in _MESH_API:
        from .mesh.apps import session

        return getattr(session, name)
    raise AttributeError(f"module 'airgnn_mesh' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_TORCH_API, *_MESH_API])
