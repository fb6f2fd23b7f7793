"""Where a running mesh is: the run's ``mesh/state.json``, written by ``mesh up``.

The supervisor records the router's endpoint, the mesh name, the channel seed, the pids, the
roles and, on a secure mesh, the Zenoh configs of the driver and the weights service, so that
``mesh infer``, ``mesh status``, ``weights publish`` and ``train --publish-to`` find the mesh
of a run directory (:func:`find_mesh`). No torch, no config: the node agent may import it.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path


def state_path(run_dir: str | os.PathLike) -> Path:
    return Path(run_dir) / "mesh" / "state.json"


def write_state(run_dir: str | os.PathLike, state: dict) -> Path:
    p = state_path(run_dir)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(".tmp")
    tmp.write_text(json.dumps(state, indent=1))
    os.replace(tmp, p)
    return p


def read_state(run_dir: str | os.PathLike) -> dict | None:
    p = state_path(run_dir)
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


# the state.json key of the Zenoh config each identity of a secure mesh speaks with
STATE_CONFIG_KEYS = {"driver": "zenoh_config", "weights": "weights_zenoh_config"}


@dataclass(frozen=True)
class MeshAddress:
    """Where a running mesh is and how to speak to it: its router ``endpoint``, the ``mesh``
    name, the Zenoh config file of the identity to speak as (None on a plain mesh) and the
    run's ``state`` (``{}`` when none was found)."""

    endpoint: str
    mesh: str
    zenoh_config: str | None = None
    state: dict = field(default_factory=dict)


def find_mesh(
    run_dir: str | os.PathLike,
    connect: str | None = None,
    mesh: str | None = None,
    zenoh_config: str | None = None,
    identity: str | None = "driver",
) -> MeshAddress:
    """The mesh of ``run_dir``: ``connect`` / ``mesh`` / ``zenoh_config`` where given, else what
    its ``mesh/state.json`` says (the mesh name defaults to ``demo``). On a secure mesh the
    state names the config of ``identity`` (driver or weights; None: none of them), used when
    no other config is given and the endpoint is the state's. ValueError when no endpoint is
    known."""
    state = read_state(run_dir) or {}
    endpoint = connect or state.get("endpoint")
    if not endpoint:
        raise ValueError(
            f"no running mesh found for {run_dir} (start 'airgnn-mesh mesh up --run {run_dir}' or pass --connect)"
        )
    own = None if identity is None else state.get(STATE_CONFIG_KEYS[identity])
    if zenoh_config is None and own and (connect is None or connect == endpoint):
        zenoh_config = own  # a secure mesh: that identity's certificate
    return MeshAddress(endpoint, mesh or state.get("mesh") or "demo", zenoh_config, state)
