"""Masked pooling (models/pooling.py) against torch-geometric's aggregations."""

from __future__ import annotations

import pytest
import torch
from torch_geometric.nn import aggr

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.models import (
    DenseGraphNetwork,
    DensePooling,
    batched_edge_index,
)
from tests.models.helpers import random_mask

torch.set_num_threads(1)


# ---------------------------------------------------------------------------- pooling
@pytest.mark.parametrize("pooling", ["attention", "mean", "max", "sum"])
def test_dense_pooling_equals_pyg_aggregation(pooling):
    torch.manual_seed(4)
    pool = DensePooling(8, pooling)
    h = torch.randn(5, 4, 8)
    mask = random_mask(5, 4)
    flat, _, batch = batched_edge_index(h, mask)
    if pooling == "attention":
        reference = aggr.AttentionalAggregation(gate_nn=torch.nn.Linear(8, 1, bias=False), nn=torch.nn.Linear(8, 8))
        with torch.no_grad():
            pool.value.bias.normal_()
            reference.gate_nn.weight.copy_(pool.gate.weight[0].t())
            reference.nn.weight.copy_(pool.value.weight[0].t())
            reference.nn.bias.copy_(pool.value.bias[0])
    else:
        reference = {"mean": aggr.MeanAggregation, "max": aggr.MaxAggregation, "sum": aggr.SumAggregation}[pooling]()
    torch.testing.assert_close(pool(h[None], mask)[0], reference(flat, batch, dim_size=5), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("pooling", ["attention", "mean", "max", "sum"])
def test_no_nan_without_real_nodes(pooling):
    net = DenseGraphNetwork(28, embed_dim=16, pooling=pooling)
    mask = torch.zeros(2, 3, dtype=torch.bool)
    out = net(torch.randn(2, 3, 28), mask)
    assert torch.isfinite(out).all()
