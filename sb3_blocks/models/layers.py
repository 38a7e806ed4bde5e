"""Building blocks shared by the graph networks: ensemble layers and argument checks.

Every dense layer of :mod:`sb3_blocks.models` carries an *ensemble* axis ``K`` of
independent copies (``n_ensemble``), so that several networks with their own weights (the
two critics) run as one batched pass.  Weight matrices are Xavier-uniform initialised
(Azize 2021, section 7.2.1), biases zero.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

#: Score given to masked (padded) nodes before a softmax: finite, so no NaN anywhere.
MASK_FILL = -1e9


def xavier_uniform_(weight: Tensor, fan_in: int, fan_out: int, gain: float = 1.0) -> Tensor:
    """Fill ``weight`` (any shape, e.g. a stack ``(K, fan_in, fan_out)``) in place from
    :math:`U(-a, a)`, :math:`a = \\text{gain} \\sqrt{6 / (\\text{fan\\_in} + \\text{fan\\_out})}`."""
    bound = gain * math.sqrt(6.0 / (fan_in + fan_out))
    with torch.no_grad():
        return weight.uniform_(-bound, bound)


def check_positive(name: str, value: int) -> int:
    """``value`` as an ``int`` if it is a positive integer (not a bool), else a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def check_choice(name: str, value: str, valid: Sequence[str]) -> str:
    """``value`` if it is one of ``valid``, else a ``ValueError`` naming ``name`` and the valid values."""
    if value not in valid:
        raise ValueError(f"unknown {name} {value!r}; valid values: {', '.join(valid)}")
    return value


def _broadcast_ensemble(x: Tensor, n_ensemble: int) -> Tensor:
    """``(K | 1, ..., F)`` -> ``(K, R, F)`` (a view when possible)."""
    if x.shape[0] not in (1, n_ensemble):
        raise ValueError(
            f"input has ensemble size {x.shape[0]}, expected 1 or {n_ensemble} (inputs are (K, ..., F) or (1, ..., F))"
        )
    flat = x.reshape(x.shape[0], -1, x.shape[-1])
    return flat.expand(n_ensemble, -1, -1) if flat.shape[0] != n_ensemble else flat


class EnsembleLinear(nn.Module):
    r""":math:`y^{(k)} = x^{(k)} W^{(k)} + b^{(k)}` for ``K`` independent copies.

    :param in_features: input size ``F``
    :param out_features: output size ``O``
    :param n_ensemble: number of copies ``K``
    :param bias: add a learnable bias
    :param gain: Xavier gain of the initial weights

    Shapes:
        - **input:** ``(K, *, F)`` or ``(1, *, F)`` (the same input for every copy)
        - **output:** ``(K, *, O)``
    """

    def __init__(
        self, in_features: int, out_features: int, n_ensemble: int = 1, bias: bool = True, gain: float = 1.0
    ) -> None:
        super().__init__()
        self.in_features = check_positive("in_features", in_features)
        self.out_features = check_positive("out_features", out_features)
        self.n_ensemble = check_positive("n_ensemble", n_ensemble)
        self.gain = float(gain)
        self.weight = nn.Parameter(torch.empty(n_ensemble, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(n_ensemble, out_features)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        xavier_uniform_(self.weight, self.in_features, self.out_features, self.gain)
        if self.bias is not None:
            nn.init.zeros_(self.bias)

    def forward(self, x: Tensor, add_bias: bool = True) -> Tensor:
        """:param x: ``(K, *, F)`` or ``(1, *, F)``
        :param add_bias: False: return :math:`x W` only (for a consumer that adds the bias
            itself, e.g. the fused attention kernel)"""
        lead = x.shape[1:-1]
        k = self.n_ensemble
        bias = self.bias if add_bias else None
        if k == 1 and x.shape[0] == 1:
            flat = x.reshape(-1, self.in_features)
            out = flat @ self.weight[0] if bias is None else torch.addmm(bias[0], flat, self.weight[0])
        else:
            flat = _broadcast_ensemble(x, k)
            out = torch.bmm(flat, self.weight) if bias is None else torch.baddbmm(bias[:, None, :], flat, self.weight)
        return out.reshape(k, *lead, self.out_features)

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}({self.in_features}, {self.out_features}, "
            f"n_ensemble={self.n_ensemble}, bias={self.bias is not None})"
        )


class EnsembleLayerNorm(nn.Module):
    r"""LayerNorm over the last axis with an affine transform per ensemble member.

    :param channels: normalised size ``F``
    :param n_ensemble: number of copies ``K``
    :param eps: added to the variance

    Shapes:
        - **input / output:** ``(K, *, F)``
    """

    def __init__(self, channels: int, n_ensemble: int = 1, eps: float = 1e-5) -> None:
        super().__init__()
        self.channels = check_positive("channels", channels)
        self.n_ensemble = check_positive("n_ensemble", n_ensemble)
        self.eps = float(eps)
        self.weight = nn.Parameter(torch.empty(n_ensemble, channels))
        self.bias = nn.Parameter(torch.empty(n_ensemble, channels))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.ones_(self.weight)
        nn.init.zeros_(self.bias)

    def forward(self, x: Tensor) -> Tensor:
        if self.n_ensemble == 1:
            return F.layer_norm(x, (self.channels,), self.weight[0], self.bias[0], self.eps)
        shape = (self.n_ensemble,) + (1,) * (x.dim() - 2) + (self.channels,)
        normed = F.layer_norm(x, (self.channels,), None, None, self.eps)
        return torch.addcmul(self.bias.view(shape), normed, self.weight.view(shape))

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.channels}, n_ensemble={self.n_ensemble})"


__all__ = [
    "MASK_FILL",
    "EnsembleLayerNorm",
    "EnsembleLinear",
    "check_choice",
    "check_positive",
    "xavier_uniform_",
]
