"""Key expressions: ``airgnn/<mesh>/<kind>[/<ident>]`` and the liveliness keys."""

from __future__ import annotations

from typing import Any

from .bounds import MAX_NODES, FrameError


def key(mesh: str, kind: str, ident: Any = None) -> str:
    """``airgnn/<mesh>/<kind>[/<ident>]``, e.g. ``key("m", "tx", 3) == "airgnn/m/tx/3"``."""
    return f"airgnn/{mesh}/{kind}" if ident is None else f"airgnn/{mesh}/{kind}/{ident}"


def alive_key(mesh: str, role: str, ident: Any = "*") -> str:
    """Liveliness token key ``airgnn/<mesh>/alive/<role>/<id>`` (role: node, emulator, weights)."""
    return f"airgnn/{mesh}/alive/{role}/{ident}"


def node_of_key(key_expr: str) -> int:
    """The node id at the end of a per-node key; FrameError if it is not an integer."""
    tail = str(key_expr).rsplit("/", 1)[-1]
    try:
        node = int(tail)
    except ValueError:
        raise FrameError(f"key {key_expr!r} does not end in a node id") from None
    if not 0 <= node < MAX_NODES:
        raise FrameError(f"node id {node} out of range")
    return node
