"""A model's outputs on a dataset over a channel, and the metrics of node-level tasks."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from ..channel import ChannelConfig
from ..filters import AirGNN, ChannelDraw
from ..graph import Graph
from ..tasks import source_localization as sl


@torch.no_grad()
def predict(
    model: AirGNN,
    graph: Graph,
    x: np.ndarray,
    channel: ChannelConfig,
    generator: torch.Generator,
    batch_size: int = 500,
    per_sample: bool = True,
    tx_mask: torch.Tensor | None = None,
) -> np.ndarray:
    """Every node's outputs for every sample: x (M, N, F0) -> (M, N, C), fresh channel draws.

    ``tx_mask``: (N,) 0/1 on the generator's device, 0 for a sender silenced in every round
    (``AirGNN.forward``); None: every node transmits.
    """
    model.eval()
    device = generator.device
    draw = ChannelDraw(channel, generator, per_sample)
    out = []
    for start in range(0, x.shape[0], batch_size):
        xb = torch.as_tensor(x[start : start + batch_size], device=device, dtype=model.dtype)
        out.append(model(xb, graph, draw=draw, tx_mask=tx_mask).cpu().numpy())
    return np.concatenate(out)


def classification_metrics(logits: np.ndarray, labels: np.ndarray) -> dict:
    """Source localization (one label per sample, every node decides it): per-node accuracy,
    majority-vote accuracy, mean per-node cross-entropy, and the normalized entropy of the
    predicted classes (:func:`prediction_entropy`). logits (M, N, C), labels (M,)."""
    t = torch.as_tensor(logits, dtype=torch.float64)
    n = logits.shape[1]
    loss = F.cross_entropy(t.reshape(-1, logits.shape[-1]), torch.as_tensor(labels).repeat_interleave(n)).item()
    return {
        "accuracy": sl.per_node_accuracy(logits, labels),
        "accuracy_majority": sl.majority_accuracy(logits, labels),
        "loss": loss,
        "prediction_entropy": prediction_entropy(logits),
    }


def node_classification_metrics(logits: np.ndarray, labels: np.ndarray) -> dict:
    """Node classification (a label per node): accuracy over (sample, node) pairs, mean
    cross-entropy, prediction entropy. logits (M, N, C), labels (M, N) int."""
    t = torch.as_tensor(logits, dtype=torch.float64)
    loss = F.cross_entropy(t.reshape(-1, logits.shape[-1]), torch.as_tensor(labels, dtype=torch.int64).reshape(-1))
    return {
        "accuracy": float(np.mean(np.argmax(logits, axis=-1) == labels)),
        "loss": loss.item(),
        "prediction_entropy": prediction_entropy(logits),
    }


def node_regression_metrics(out: np.ndarray, target: np.ndarray) -> dict:
    """Node regression: mean squared error (the loss) and its root over (sample, node, output)
    entries, in the target's units. out, target (M, N, C)."""
    mse = float(np.mean((np.asarray(out, dtype=np.float64) - target) ** 2))
    return {"loss": mse, "rmse": math.sqrt(mse)}


def prediction_entropy(logits: np.ndarray) -> float:
    """Entropy of the histogram of predicted classes over all (sample, node) pairs, divided by
    log C: 1 when every class is predicted equally often, 0 for a model that predicts one class
    (a degenerate classifier whose accuracy is the frequency of that class). logits (M, N, C)."""
    c = logits.shape[-1]
    counts = np.bincount(np.asarray(logits).argmax(-1).ravel(), minlength=c).astype(np.float64)
    p = counts[counts > 0] / counts.sum()
    return float(-(p * np.log(p)).sum() / math.log(c)) if c > 1 else 0.0
