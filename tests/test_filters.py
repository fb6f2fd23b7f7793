"""AirGF / AirGNN: ideal filter equals the polynomial, explicit realizations, locality."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from airgnn_mesh import channel as ch
from airgnn_mesh import local
from airgnn_mesh.filters import (
    AirGF,
    AirGNN,
    ChannelDraw,
    ModelConfig,
    ideal_realizations,
    keyed_realizations,
    model_from_weights,
    realization_to_torch,
)
from airgnn_mesh.graph import Graph


def _model(cfg: ModelConfig, seed: int = 0) -> AirGNN:
    torch.manual_seed(seed)
    return AirGNN(cfg)


def test_ideal_airgf_equals_polynomial_filter_bank(small_graph):
    """u_f = sum_g sum_k alpha_k^{fg} S^k x_g + b_f to float64 precision."""
    layer = AirGF(3, 4, n_shifts=5, nonlinearity="identity", dtype=torch.float64)
    with torch.no_grad():
        layer.bias.normal_()
    x = torch.randn(2, 12, 3, dtype=torch.float64)
    reals = ideal_realizations(
        ModelConfig(in_features=3, hidden=(4,), n_shifts=5), small_graph, 2, "cpu", torch.float64
    )[0]
    got = layer(x, small_graph, reals).detach().numpy()
    s = small_graph.to_dense()
    alpha = layer.taps.detach().numpy()  # (K+1, F_in, F_out)
    want = np.zeros((2, 12, 4))
    xk = x.numpy()
    for k in range(6):
        want += np.einsum("bng,gf->bnf", xk, alpha[k])
        xk = np.einsum("ij,bjg->big", s, xk)
    want += layer.bias.detach().numpy()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


@pytest.mark.filterwarnings("ignore::airgnn_mesh.filters.ShiftOperatorWarning")  # unit weights on purpose
def test_explicit_realization_forward_equals_hand_computation(four_node_graph):
    """One AirGF, K = 2, one feature, on 4 nodes with given gains and noise."""
    g = four_node_graph
    layer = AirGF(1, 1, n_shifts=2, nonlinearity="relu", dtype=torch.float64)
    with torch.no_grad():
        layer.taps.copy_(torch.tensor([[[0.5]], [[-1.0]], [[0.25]]], dtype=torch.float64))
        layer.bias.fill_(0.1)
    gains1 = np.array([0.5, 2.0, 1.0, 0.0, 3.0, 1.5, 1.0, 0.25])
    gains2 = np.array([1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0])
    noise1 = np.array([0.1, 0.0, -0.2, 0.3])
    reals = [
        ch.Realization(gains1[None, :, None], noise1[None, :, None], np.full(4, 1.0)),
        ch.Realization(gains2[None, :, None], None, None),
    ]
    x = np.array([1.0, 2.0, 3.0, 4.0])
    out = layer(torch.as_tensor(x)[None, :, None], g, [realization_to_torch(r, "cpu", torch.float64) for r in reals])
    rms = np.sqrt(np.mean(x**2))
    z1 = np.array([0.5 * 2, 2 * 1 + 1 * 3 + 0 * 4, 3 * 2 + 1.5 * 4, 1 * 2 + 0.25 * 3]) + rms * noise1
    # second shift: edges (1->0):1, (0->1):1, (2->1):0, (3->1):1, (1->2):1, (3->2):0, (1->3):1, (2->3):1
    z2 = np.array([z1[1], z1[0] + z1[3], z1[1], z1[1] + z1[2]])
    want = np.maximum(0.5 * x - 1.0 * z1 + 0.25 * z2 + 0.1, 0.0)
    np.testing.assert_allclose(out.detach().numpy()[0, :, 0], want, atol=1e-12)


@pytest.mark.filterwarnings("ignore::airgnn_mesh.filters.ShiftOperatorWarning")  # unit weights on purpose
def test_node_outputs_depend_only_on_their_L_times_K_hop_neighbourhood():
    """Path of 12 nodes, L = 2, K = 1: node 0's output ignores inputs 3 or more hops away."""
    n = 12
    g = Graph.from_edges(n, list(range(n - 1)) + list(range(1, n)), list(range(1, n)) + list(range(n - 1)))
    model = _model(ModelConfig(in_features=1, hidden=(4, 4), n_shifts=1, readout=3, dtype="float64"))
    x = torch.randn(1, n, 1, dtype=torch.float64)
    base = model(x, g)
    far = x.clone()
    far[0, 3:, 0] += 5.0
    near = x.clone()
    near[0, 2, 0] += 5.0
    assert torch.allclose(model(far, g)[0, 0], base[0, 0])
    assert not torch.allclose(model(near, g)[0, 0], base[0, 0])


def test_numpy_local_path_equals_torch_model_on_keyed_draws(small_graph):
    """Centralized torch model == numpy (channel.apply + local.finish_layer) on the same keyed draws."""
    cfg = ModelConfig(in_features=2, hidden=(5, 3), n_shifts=3, readout=4, dtype="float64")
    model = _model(cfg)
    weights = model.export_weights()
    channel = ch.ChannelConfig(beta=1.0, snr_db=30.0, csi=True, gamma=0.5)
    x = np.random.default_rng(0).standard_normal((3, 12, 2))
    reals = keyed_realizations(cfg, small_graph, channel, seed=11, inference=4, batch=3)
    want = model(torch.as_tensor(x), small_graph, realizations=reals).detach().numpy()
    h = x * weights.input_scale
    for layer_idx, lw in enumerate(weights.layers):
        taps = [h]
        for shift in range(lw.n_shifts):
            real = ch.draw_realization(ch.round_rng(11, 4, layer_idx, shift), small_graph, channel, 3, h.shape[-1])
            taps.append(ch.apply(taps[-1], real, small_graph))
        h = local.finish_layer(np.stack(taps, axis=-2), lw)
    got = local.finish_output(h, weights)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_tx_mask_silences_a_node(small_graph):
    # one layer, one shift: a silent node's only transmission is its input
    cfg = ModelConfig(in_features=1, hidden=(4,), n_shifts=1, readout=2, dtype="float64")
    model = _model(cfg)
    x = torch.randn(2, 12, 1, dtype=torch.float64)
    mask = torch.ones(12, dtype=torch.float64)
    mask[5] = 0.0
    silenced_input = x.clone()
    silenced_input[:, 5] = 0.0
    # silencing node 5 equals zeroing what it transmits; its own local taps still see its input
    a = model(x, small_graph, tx_mask=mask)
    b = model(silenced_input, small_graph)
    others = [i for i in range(12) if i != 5]
    assert torch.allclose(a[:, others], b[:, others])
    assert not torch.allclose(a[:, others], model(x, small_graph)[:, others])


def test_drawn_channel_per_sample_vs_per_batch(small_graph):
    cfg = ModelConfig(in_features=1, hidden=(4,), n_shifts=2, readout=2, dtype="float64")
    model = _model(cfg)
    x = torch.ones(2, 12, 1, dtype=torch.float64)  # two identical samples
    noiseless = ch.ChannelConfig(snr_db=float("inf"))
    shared = model(x, small_graph, draw=ChannelDraw(noiseless, torch.Generator().manual_seed(0), per_sample=False))
    own = model(x, small_graph, draw=ChannelDraw(noiseless, torch.Generator().manual_seed(0), per_sample=True))
    assert torch.allclose(shared[0], shared[1])
    assert not torch.allclose(own[0], own[1])


def test_float32_default_float64_on_request_and_repr(small_graph):
    m32 = _model(ModelConfig(readout=10))
    m64 = _model(ModelConfig(dtype="float64"))
    assert m32.layers[0].taps.dtype == torch.float32 and m64.layers[0].taps.dtype == torch.float64
    assert repr(m32.layers[0]) == "AirGF(1, 32, K=5, relu)"
    x = torch.randn(2, 12, 1)
    assert m32(x, small_graph).dtype == torch.float32
    assert m32(x, small_graph).shape == (2, 12, 10)
    with pytest.raises(ValueError, match="shape"):
        m32(torch.randn(2, 11, 1), small_graph)


def test_weights_round_trip_rebuilds_the_same_model(small_graph):
    cfg = ModelConfig(in_features=1, hidden=(4, 4), n_shifts=2, readout=3, dtype="float64")
    model = _model(cfg, seed=3)
    rebuilt = model_from_weights(cfg, model.export_weights())
    x = torch.randn(2, 12, 1, dtype=torch.float64)
    assert torch.equal(model(x, small_graph), rebuilt(x, small_graph))
    with pytest.raises(ValueError, match="taps"):
        model_from_weights(dataclasses.replace(cfg, n_shifts=3), model.export_weights())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.gpu
def test_cuda_forward_matches_cpu(small_graph):
    cfg = ModelConfig(dtype="float64")
    model = _model(cfg)
    x = torch.randn(3, 12, 1, dtype=torch.float64)
    reals = keyed_realizations(cfg, small_graph, ch.ChannelConfig(), 1, 0, 3)
    cpu = model(x, small_graph, realizations=reals)
    gpu_reals = [
        [
            realization_to_torch(
                ch.Realization(r.edge_gain.numpy(), r.noise.numpy(), r.noise_scale.numpy()), "cuda", torch.float64
            )
            for r in row
        ]
        for row in reals
    ]
    gpu = model.cuda()(x.cuda(), small_graph, realizations=gpu_reals)
    np.testing.assert_allclose(gpu.cpu().detach().numpy(), cpu.detach().numpy(), atol=1e-10)
