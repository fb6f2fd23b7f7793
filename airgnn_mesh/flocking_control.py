"""The AirGNN as a flocking controller: local features in, accelerations out (paper Sec. VII-B).

The world, the expert and the features are numpy (:mod:`airgnn_mesh.tasks.flocking`); this is
the torch side that runs a model in a rollout, used by the training (DAgger, test), the
figures and the mesh's centralized comparison.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .filters import ChannelDraw, keyed_realizations
from .tasks import flocking as fl


def model_controller(
    model: Any, cfg: fl.FlockingConfig, channel: Any = None, generator: Any = None, keyed_seed: int | None = None
) -> fl.Controller:
    """A controller running an AirGNN on the local features over ``channel``, drawn per step.

    Every step the M swarms' graphs are joined (``tasks.flocking.batch_graph``) and the model
    runs once on input (1, M*N, 6). Draws: from ``generator`` (a ``torch.Generator``; fresh per step, per
    link, per shift, independent across swarms), or -- with ``keyed_seed`` and M = 1 -- the
    mesh's keyed draws ``round_rng(keyed_seed, t, layer, shift)`` (``filters.keyed_realizations``)
    so a decentralized rollout can be compared draw for draw. ``channel=None``: ideal.
    The model maps raw features to accelerations in m/s^2 (its output_scale).
    """

    def control(pos: np.ndarray, vel: np.ndarray, t: int) -> np.ndarray:
        m, n, _ = pos.shape
        graph = fl.batch_graph(pos, cfg)
        x = torch.as_tensor(fl.local_features(pos, vel, cfg.comm_radius_m).reshape(1, m * n, 6), dtype=model.dtype)
        with torch.no_grad():
            if channel is None or channel.is_ideal:
                out = model(x, graph)
            elif keyed_seed is not None:
                if m != 1:
                    raise ValueError(f"keyed draws need one swarm per rollout, got {m}")
                reals = keyed_realizations(model.cfg, graph, channel, keyed_seed, t, 1)
                out = model(x, graph, realizations=reals)
            else:
                if generator is None:
                    raise ValueError("a noisy channel needs a torch.Generator (or keyed_seed)")
                out = model(x, graph, draw=ChannelDraw(channel, generator, per_sample=True))
        return out.reshape(m, n, -1).double().numpy()

    return control
