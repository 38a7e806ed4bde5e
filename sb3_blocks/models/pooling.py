r"""Masked pooling of a graph's nodes to one vector per sample (the readout of every network)."""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from sb3_blocks.models.layers import MASK_FILL, EnsembleLinear, check_choice, check_positive

POOLINGS = ("attention", "mean", "max", "sum")


class DensePooling(nn.Module):
    r"""Masked pooling of the nodes to one vector per sample.

    * ``"attention"`` (self-attention pooling, PyG's ``AttentionalAggregation`` with
      ``gate_nn = Linear(F, 1, bias=False)`` and ``nn = Linear(F, F)``):
      :math:`z = \sum_i \operatorname{softmax}_{i : m_i = 1}(w_g^\top h_i)\,(W_p h_i + b_p)`,
      computed as :math:`W_p (\sum_i \beta_i h_i) + b_p` since the weights sum to one
      (a gate bias would cancel in the softmax, so there is none);
    * ``"mean"``, ``"max"``, ``"sum"`` over the real nodes.

    A sample without any real node pools to zeros (never NaN).  With one node slot
    (``N = 1``) attention pooling's weight is exactly 1 and is not computed (the gate
    then gets no gradient, which is exactly zero anyway).

    :param channels: node size ``F`` (also the output size)
    :param pooling: ``"attention"``, ``"mean"``, ``"max"`` or ``"sum"``
    :param n_ensemble: number of independent copies ``K``

    Shapes:
        - **input:** ``h (K, B, N, F)`` or ``(B, N, F)``, ``mask (B, N)`` bool or ``None``
        - **output:** ``(K, B, F)``
    """

    def __init__(self, channels: int, pooling: str = "attention", n_ensemble: int = 1) -> None:
        super().__init__()
        self.channels = check_positive("channels", channels)
        self.pooling = check_choice("pooling", pooling, POOLINGS)
        self.n_ensemble = check_positive("n_ensemble", n_ensemble)
        self.gate: Optional[EnsembleLinear] = None
        self.value: Optional[EnsembleLinear] = None
        if pooling == "attention":
            self.gate = EnsembleLinear(channels, 1, n_ensemble, bias=False)
            self.value = EnsembleLinear(channels, channels, n_ensemble)

    def reset_parameters(self) -> None:
        if self.gate is not None and self.value is not None:
            self.gate.reset_parameters()
            self.value.reset_parameters()

    def forward(self, h: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        if h.dim() == 3:
            h = h.unsqueeze(0)
        if self.pooling == "attention":
            assert self.gate is not None and self.value is not None
            if h.shape[2] == 1:  # softmax over one node: beta = 1
                return self.value(h[:, :, 0] if mask is None else h[:, :, 0] * mask[None, :, :1].to(h.dtype))
            gate = self.gate(h)  # (K, B, N, 1)
            if mask is not None:
                m = mask[None, :, :, None]  # (1, B, N, 1)
                gate = gate.masked_fill(~m, MASK_FILL)
                h = h * m.to(h.dtype)
            beta = torch.softmax(gate, dim=2)
            pooled = (beta * h).sum(dim=2)  # (K, B, F); 2-3x faster than a (1, N) @ (N, F) bmm at small N
            return self.value(pooled)
        if mask is None:
            if self.pooling == "max":
                return h.amax(dim=2)
            return h.mean(dim=2) if self.pooling == "mean" else h.sum(dim=2)
        m = mask[None, :, :, None]
        if self.pooling == "max":
            pooled = h.masked_fill(~m, MASK_FILL).amax(dim=2)
            return pooled.masked_fill(~mask.any(dim=1)[None, :, None], 0.0)
        pooled = (h * m.to(h.dtype)).sum(dim=2)
        if self.pooling == "mean":
            count = mask.sum(dim=1).clamp(min=1).to(h.dtype)
            return pooled / count[None, :, None]
        return pooled

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.channels}, pooling={self.pooling!r}, n_ensemble={self.n_ensemble})"


__all__ = ["POOLINGS", "DensePooling"]
