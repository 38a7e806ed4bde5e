r"""The ``"pyg"`` backend: :class:`~sb3_blocks.models.gatv2.DenseGraphNetwork`'s network
with torch-geometric's ``GATv2Conv`` and aggregations, on the disjoint union of the samples'
graphs (the straightforward prototype; slower than the dense backend, and the reference
that the dense layers are tested against)."""

from __future__ import annotations

from typing import Optional, Type, Union

import torch
from torch import Tensor, nn

from sb3_blocks.models.gatv2 import check_residual, round_sizes
from sb3_blocks.models.graph import batched_edge_index
from sb3_blocks.models.layers import check_choice, check_positive, xavier_uniform_
from sb3_blocks.models.pooling import POOLINGS


class PyGGraphNetwork(nn.Module):
    r"""The same network as :class:`DenseGraphNetwork` with torch-geometric layers.

    Builds the disjoint union of the samples' graphs (:func:`batched_edge_index`, padded
    nodes removed) and runs ``GATv2Conv`` (explicit sizes, ``add_self_loops=False`` since the
    edges hold the self loops), ``LayerNorm`` per node, and ``AttentionalAggregation`` /
    ``MeanAggregation`` / ``MaxAggregation`` / ``SumAggregation``.  Only ``n_ensemble = 1``.
    Parameters as :class:`DenseGraphNetwork`.

    Shapes:
        - **input:** nodes ``(B, N, in_channels)``, mask ``(B, N)`` bool or ``None``
        - **output:** ``(1, B, embed_dim)``
    """

    def __init__(
        self,
        in_channels: int,
        embed_dim: int = 64,
        n_rounds: int = 3,
        heads: int = 4,
        concat: bool = True,
        shared_rounds: bool = False,
        layer_norm: bool = True,
        pooling: str = "attention",
        activation_fn: Type[nn.Module] = nn.LeakyReLU,
        negative_slope: float = 0.2,
        n_ensemble: int = 1,
        residual: Union[bool, str] = False,
    ) -> None:
        super().__init__()
        from torch_geometric.nn import GATv2Conv, aggr

        if n_ensemble != 1:
            raise ValueError(f"the pyg backend runs one network (n_ensemble=1), got n_ensemble={n_ensemble}")
        self.in_channels = check_positive("in_channels", in_channels)
        self.embed_dim = check_positive("embed_dim", embed_dim)
        self.n_rounds = check_positive("n_rounds", n_rounds)
        self.shared_rounds = bool(shared_rounds)
        self.n_ensemble = 1
        self.residual = check_residual(residual)
        head_dim = round_sizes(embed_dim, heads, concat)
        check_choice("pooling", pooling, POOLINGS)
        self.embed = nn.Linear(in_channels, embed_dim)
        n_layers = 1 if shared_rounds else n_rounds
        self.convs = nn.ModuleList(
            GATv2Conv(
                embed_dim, head_dim, heads=heads, concat=concat, negative_slope=negative_slope, add_self_loops=False
            )
            for _ in range(n_layers)
        )
        self.norms = nn.ModuleList(nn.LayerNorm(embed_dim) for _ in range(n_layers)) if layer_norm else None
        self.act = activation_fn()
        if pooling == "attention":
            self.pool = aggr.AttentionalAggregation(
                gate_nn=nn.Linear(embed_dim, 1, bias=False), nn=nn.Linear(embed_dim, embed_dim)
            )
        else:
            self.pool = {"mean": aggr.MeanAggregation, "max": aggr.MaxAggregation, "sum": aggr.SumAggregation}[
                pooling
            ]()
        self.residual_gate = nn.Parameter(torch.zeros(n_layers)) if self.residual == "gated" else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for module in self.modules():
            if isinstance(module, nn.Linear):
                xavier_uniform_(module.weight, module.in_features, module.out_features)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
        for conv in self.convs:
            getattr(conv, "reset_parameters")()  # noqa: B009  (glorot weights and attention, zero biases)
        if self.residual_gate is not None:
            nn.init.zeros_(self.residual_gate)

    def forward(self, x: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        if x.dim() == 4:
            if x.shape[0] != 1:
                raise ValueError(f"the pyg backend takes (B, N, F) nodes, got {tuple(x.shape)}")
            x = x[0]
        batch_size = x.shape[0]
        flat, edge_index, batch = batched_edge_index(x, mask)
        h = self.act(self.embed(flat))
        for t in range(self.n_rounds):
            layer = 0 if self.shared_rounds else t
            out = self.convs[layer](h, edge_index)
            if self.norms is not None:
                out = self.norms[layer](out)
            out = self.act(out)
            if self.residual_gate is not None:
                h = out + self.residual_gate[layer] * h
            else:
                h = h + out if self.residual else out
        return self.pool(h, batch, dim_size=batch_size).unsqueeze(0)


__all__ = ["PyGGraphNetwork"]
