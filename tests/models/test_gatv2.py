"""The dense GATv2 layers and network (models/gatv2.py) against torch-geometric's (models/pyg.py)."""

from __future__ import annotations

import pytest
import torch
from torch_geometric.nn import GATv2Conv

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.models import (
    DenseGATv2Conv,
    DenseGraphNetwork,
    DensePooling,
    PyGGraphNetwork,
    batched_edge_index,
    kernels,
)
from sb3_blocks.models.gatv2 import _GATv2Attention, gatv2_attention, gatv2_attention_weights
from sb3_blocks.models.layers import MASK_FILL
from tests.models.helpers import random_mask

torch.set_num_threads(1)


# ---------------------------------------------------------------------------- GATv2
def _pyg_copy(dense: DenseGATv2Conv, member: int = 0) -> GATv2Conv:
    hc = dense.heads * dense.out_channels
    conv = GATv2Conv(
        dense.in_channels,
        dense.out_channels,
        heads=dense.heads,
        concat=dense.concat,
        negative_slope=dense.negative_slope,
        add_self_loops=False,
        share_weights=dense.share_weights,
    )
    with torch.no_grad():
        weight, bias = dense.lin.weight[member], dense.lin.bias[member]
        conv.lin_l.weight.copy_(weight[:, :hc].t())
        conv.lin_l.bias.copy_(bias[:hc])
        if not dense.share_weights:
            conv.lin_r.weight.copy_(weight[:, hc:].t())
            conv.lin_r.bias.copy_(bias[hc:])
        conv.att.copy_(dense.att[member : member + 1])
        conv.bias.copy_(dense.bias[member])
    return conv


@pytest.mark.parametrize("concat", [True, False])
@pytest.mark.parametrize("share_weights", [False, True])
def test_dense_gatv2_equals_pyg_on_the_disjoint_union(concat, share_weights):
    torch.manual_seed(0)
    dense = DenseGATv2Conv(28, 16, heads=4, concat=concat, share_weights=share_weights)
    with torch.no_grad():  # non-zero biases, so that they are checked too
        dense.lin.bias.normal_()
        dense.bias.normal_()
    conv = _pyg_copy(dense)
    x = torch.randn(6, 5, 28)
    mask = random_mask(6, 5)
    flat, edge_index, _ = batched_edge_index(x, mask)
    expected = conv(flat, edge_index)
    out = dense(x[None], mask)[0]
    torch.testing.assert_close(out[mask], expected, rtol=1e-5, atol=1e-5)
    assert torch.all(out[~mask] == 0)  # padded nodes receive nothing
    # Unpadded: every node is real.
    flat, edge_index, _ = batched_edge_index(x)
    torch.testing.assert_close(
        dense(x[None])[0].reshape(-1, out.shape[-1]), conv(flat, edge_index), rtol=1e-5, atol=1e-5
    )


def test_dense_gatv2_gradients_equal_pyg():
    torch.manual_seed(1)
    dense = DenseGATv2Conv(8, 4, heads=2)
    conv = _pyg_copy(dense)
    x = torch.randn(4, 3, 8)
    mask = random_mask(4, 3, seed=2)
    flat, edge_index, _ = batched_edge_index(x, mask)
    target = torch.randn(int(mask.sum()), 8)
    (dense(x[None], mask)[0][mask] * target).sum().backward()
    (conv(flat, edge_index) * target).sum().backward()
    hc = 8
    torch.testing.assert_close(dense.lin.weight.grad[0][:, :hc].t(), conv.lin_l.weight.grad, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(dense.lin.weight.grad[0][:, hc:].t(), conv.lin_r.weight.grad, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(dense.att.grad, conv.att.grad, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(dense.bias.grad[0], conv.bias.grad, rtol=1e-4, atol=1e-5)


def test_ensemble_members_are_independent_layers():
    torch.manual_seed(2)
    stacked = DenseGATv2Conv(8, 4, heads=2, n_ensemble=3)
    x = torch.randn(5, 4, 8)
    mask = random_mask(5, 4)
    out = stacked(x, mask)
    assert out.shape == (3, 5, 4, 8)
    for member in range(3):
        flat, edge_index, _ = batched_edge_index(x, mask)
        torch.testing.assert_close(
            out[member][mask], _pyg_copy(stacked, member)(flat, edge_index), rtol=1e-5, atol=1e-5
        )


@pytest.mark.parametrize("kernel", ["torch", "auto"])  # auto: the numba kernel where installed
def test_attention_backward_is_exact(kernel):
    torch.manual_seed(3)
    k, b, n, h, c = 2, 3, 4, 2, 3
    x_l = torch.randn(k, b, n, h * c, dtype=torch.double, requires_grad=True)
    x_r = torch.randn(k, b, n, h * c, dtype=torch.double, requires_grad=True)
    att = torch.randn(k, h, c, dtype=torch.double, requires_grad=True)
    mask = random_mask(b, n)
    with kernels.use_attention_kernel(kernel):
        assert torch.autograd.gradcheck(lambda a, r, w: gatv2_attention(a, r, w, mask, 0.2), (x_l, x_r, att))
        assert torch.autograd.gradcheck(lambda a, w: gatv2_attention(a, a, w, None, 0.1), (x_l, att))
        # The definition: o_i = sum_j alpha_ij x^l_j, per head.
        alpha = gatv2_attention_weights(x_l, x_r, att, mask, 0.2)  # (K, B, N_i, N_j, H)
        expected = (alpha.unsqueeze(-1) * x_l.view(k, b, 1, n, h, c)).sum(dim=3).reshape(k, b, n, h * c)
        torch.testing.assert_close(gatv2_attention(x_l, x_r, att, mask, 0.2), expected)
        with pytest.raises(ValueError, match="negative_slope"):
            gatv2_attention(x_l, x_r, att, None, -0.1)


def test_one_node_attention_is_the_identity_and_equals_the_full_computation():
    torch.manual_seed(5)
    x_l, x_r = torch.randn(2, 6, 1, 8, requires_grad=True), torch.randn(2, 6, 1, 8, requires_grad=True)
    att = torch.randn(2, 2, 4, requires_grad=True)
    short = gatv2_attention(x_l, x_r, att, None, 0.2)
    assert short is x_l  # no scores computed
    full = _GATv2Attention.apply(x_l, x_r, att, None, 0.2)
    torch.testing.assert_close(short, full, rtol=0, atol=0)
    grad_att = torch.autograd.grad(full.square().sum(), att)[0]
    assert torch.count_nonzero(grad_att) == 0  # the gradient the shortcut leaves out is zero


@pytest.mark.parametrize("masked", [False, True])
def test_one_node_attention_pooling_equals_the_softmax_formula(masked):
    torch.manual_seed(6)
    pool = DensePooling(8, "attention", n_ensemble=2)
    with torch.no_grad():
        pool.value.bias.normal_()
    h = torch.randn(2, 5, 1, 8)
    mask = torch.tensor([[True], [False], [True], [True], [False]]) if masked else None
    m = torch.ones(5, 1, dtype=torch.bool) if mask is None else mask
    gate = pool.gate(h).masked_fill(~m[None, :, :, None], MASK_FILL)
    beta = torch.softmax(gate, dim=2)  # all ones
    expected = pool.value((beta * h * m[None, :, :, None]).sum(dim=2))
    torch.testing.assert_close(pool(h, mask), expected, rtol=1e-6, atol=1e-6)


# ---------------------------------------------------------------------------- networks
def _copy_dense_into_pyg(dense: DenseGraphNetwork, pyg: PyGGraphNetwork) -> None:
    with torch.no_grad():
        pyg.embed.weight.copy_(dense.embed.weight[0].t())
        pyg.embed.bias.copy_(dense.embed.bias[0])
        for conv, ref in zip(dense.convs, pyg.convs):
            ref.load_state_dict(_pyg_copy(conv).state_dict())
        for norm, ref in zip(dense.norms, pyg.norms):
            ref.weight.copy_(norm.weight[0])
            ref.bias.copy_(norm.bias[0])
        pyg.pool.gate_nn.weight.copy_(dense.pool.gate.weight[0].t())
        pyg.pool.nn.weight.copy_(dense.pool.value.weight[0].t())
        pyg.pool.nn.bias.copy_(dense.pool.value.bias[0])


def test_dense_network_equals_pyg_network():
    torch.manual_seed(5)
    kwargs = dict(embed_dim=16, n_rounds=3, heads=4)
    dense, pyg = DenseGraphNetwork(28, **kwargs), PyGGraphNetwork(28, **kwargs)
    with torch.no_grad():
        for param in dense.parameters():  # move away from the zero / one initial biases and norms
            param.add_(0.1 * torch.randn_like(param))
    _copy_dense_into_pyg(dense, pyg)
    x = torch.randn(6, 4, 28)
    mask = random_mask(6, 4)
    torch.testing.assert_close(dense(x, mask), pyg(x, mask), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(dense(x), pyg(x), rtol=1e-4, atol=1e-5)
