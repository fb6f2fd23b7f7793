"""An AirGNN layer in one's own torch training loop, on a PyG-style ``edge_index``.

A 30-node random geometric graph; every node holds two values; the target at node i is a
two-hop diffusion, ``y = S x_1 + S^2 x_2`` (S the normalized shift operator). A network of
one ``AirGF`` layer (K = 3 shifts over the air) and a per-node ``torch.nn.Linear`` learns it
with a plain Adam loop while every minibatch sees a fresh Rayleigh-fading, 30 dB channel draw;
it is then tested over the air (one draw per sample: the channel it was trained for) and on the
ideal channel (gains 1 instead of their mean 1.25: a mismatch, for comparison).

    python examples/01_layer_in_own_loop.py [--epochs 20] [--json]

Runs in a few seconds on a CPU. Nothing here is specific to the paper's tasks.
"""

from __future__ import annotations

import argparse
import json

import torch

from airgnn_mesh.nn import AirGF, ChannelConfig, ChannelDraw, Graph, mean_effective_gain


def random_geometric_edge_index(n_nodes: int, radius: float, generator: torch.Generator) -> torch.Tensor:
    """PyG's (2, E) convention: row 0 the source j, row 1 the target i; both directions, no self-loops."""
    pos = torch.rand(n_nodes, 2, generator=generator)
    close = torch.cdist(pos, pos) < radius
    close.fill_diagonal_(False)
    target, source = close.nonzero(as_tuple=True)
    return torch.stack([source, target])


class Net(torch.nn.Module):
    """One AirGNN layer, then a readout shared by all nodes (each node computes its own output)."""

    def __init__(self, in_features: int, hidden: int, n_shifts: int, tap_gain: float) -> None:
        super().__init__()
        self.air = AirGF(in_features, hidden, n_shifts, nonlinearity="relu", tap_gain=tap_gain)
        self.head = torch.nn.Linear(hidden, 1)

    def forward(self, x: torch.Tensor, graph: Graph, draw: ChannelDraw | None = None) -> torch.Tensor:
        return self.head(self.air(x, graph, draw=draw))  # (B, N, F) -> (B, N, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--json", action="store_true", help="print the result as one JSON line")
    args = parser.parse_args()

    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    n_nodes = 30
    edge_index = random_geometric_edge_index(n_nodes, 0.35, gen)
    graph = Graph.from_edge_index(edge_index, num_nodes=n_nodes).normalized()  # S = A / lambda_max

    s = torch.as_tensor(graph.to_dense(), dtype=torch.float32)
    x = torch.randn(768, n_nodes, 2, generator=gen)
    y = (s @ x[..., :1]) + (s @ (s @ x[..., 1:]))  # (samples, N, 1)
    x_train, y_train, x_test, y_test = x[:512], y[:512], x[512:], y[512:]

    channel = ChannelConfig(fading="rayleigh", beta=1.0, snr_db=30.0)
    train_draw = ChannelDraw(channel, torch.Generator().manual_seed(1))  # one draw per minibatch
    # preconditioning: tap k is trained as alpha_k E[g]^k (a channel statistic; optional)
    net = Net(2, 16, n_shifts=3, tap_gain=mean_effective_gain(channel))
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)

    def test_mse(draw: ChannelDraw | None) -> float:
        with torch.no_grad():
            return torch.mean((net(x_test, graph, draw=draw) - y_test) ** 2).item()

    start = test_mse(None)
    for _ in range(args.epochs):
        for idx in torch.randperm(512, generator=gen).split(32):
            loss = torch.mean((net(x_train[idx], graph, draw=train_draw) - y_train[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
    air_test = ChannelDraw(channel, torch.Generator().manual_seed(2), per_sample=True)
    result = {
        "n_edges": graph.n_edges,
        "epochs": args.epochs,
        "test_mse_start": start,
        "test_mse_ideal": test_mse(None),
        "test_mse_air": test_mse(air_test),
        "target_variance": torch.var(y_test).item(),
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{graph.n_edges} edges; test MSE {result['test_mse_start']:.4f} before training; after: "
            f"{result['test_mse_air']:.4f} over the air, {result['test_mse_ideal']:.4f} on the ideal channel "
            f"(target variance {result['target_variance']:.4f})"
        )


if __name__ == "__main__":
    main()
