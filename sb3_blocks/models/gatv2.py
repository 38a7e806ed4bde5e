r"""GATv2 message passing over the blocks of a FetchBlockConstruction observation.

The network of Azize 2021 (section 5.2, Table 2).  With nodes :math:`X_i` from
:class:`~sb3_blocks.models.graph.BlockGraph` and a mask :math:`m_i` of the real nodes:

.. math::

    h_i^{(0)} &= \sigma(W_e X_i + b_e) \\
    e_{ij}^{(t, k)} &= a^{(t, k)\top} \operatorname{LeakyReLU}_{0.2}
        \big(W_r^{(t, k)} h_i^{(t)} + W_l^{(t, k)} h_j^{(t)} + b_r + b_l\big) \\
    \alpha_{ij}^{(t, k)} &= \frac{m_j \exp e_{ij}^{(t, k)}}{\sum_{j'} m_{j'} \exp e_{ij'}^{(t, k)}} \\
    h_i^{(t+1)} &= [h_i^{(t)}] + \sigma\Big(\operatorname{LN}\big(m_i \big(\big\Vert_{k=1}^{H}
        \textstyle\sum_j \alpha_{ij}^{(t, k)} (W_l^{(t, k)} h_j^{(t)} + b_l) + b^{(t)}\big)\big)\Big),
        \qquad t = 0 .. T-1 \\
    z &= \sum_i \operatorname{softmax}_i\big(m_i,\, w_g^\top h_i^{(T)}\big)\, \big(W_p h_i^{(T)} + b_p\big)

(GATv2 attention, Brody et al. 2022, over the complete graph with self loops of each
sample: a padded node (:math:`m_j = 0`) sends nothing, receives nothing and is left out
of the pooling, so its values never reach a real node; ``LN`` is LayerNorm, applied after
every round; :math:`\sigma` the activation, LeakyReLU by default; ``T = 3`` rounds with
unshared weights, ``H = 4`` heads of 16 channels, concatenated; all sizes 64; the bracketed
residual term :math:`[h_i^{(t)}]` only with ``residual=True``, as :math:`[\gamma_t h_i^{(t)}]`
with ``residual="gated"``, neither in Table 2).  Pooling may
instead be the masked mean, max or sum of the :math:`h_i^{(T)}`.

Two backends compute this: this module's dense layers, and torch-geometric's
(:class:`~sb3_blocks.models.pyg.PyGGraphNetwork`); :func:`~sb3_blocks.models.registry.make_graph_network`
selects one by name.

* ``"dense"`` (default): the batch as ``(B, N, F)`` tensors and a ``(B, N)`` mask; no edge
  index, no scatter, no per-sample Python.  :class:`DenseGATv2Conv` equals PyG's
  ``GATv2Conv`` on the disjoint union of the samples' graphs (``tests/models/test_graph.py``).
  Every dense layer also carries an *ensemble* axis ``K`` of independent copies
  (``n_ensemble``), so that the two critics run as one batched pass with their own weights.
  On CPU, with numba installed (the ``fast`` extra), each round's attention, biases, mask,
  LayerNorm and LeakyReLU run as one fused kernel forward and one backward
  (:mod:`sb3_blocks.models.kernels`), without the ``(K, B, N, N, H C)`` pair tensor of the
  PyTorch implementation.
* ``"pyg"``: torch-geometric's ``GATv2Conv`` and aggregations on
  :func:`~sb3_blocks.models.graph.batched_edge_index` (the straightforward prototype; slower).

Every weight matrix is Xavier-uniform initialised (section 7.2.1), biases are zero.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple, Type, Union

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sb3_blocks.models import kernels
from sb3_blocks.models.layers import MASK_FILL, EnsembleLayerNorm, EnsembleLinear, check_positive, xavier_uniform_
from sb3_blocks.models.pooling import DensePooling

_EXPAND_CACHE: Dict[Tuple[int, int, torch.dtype, str], Tensor] = {}


def _head_expand(heads: int, channels: int, like: Tensor) -> Tensor:
    """0/1 matrix ``(H, H C)`` that copies a per-head value to the channels of its head
    (cached per size, dtype and device)."""
    key = (heads, channels, like.dtype, str(like.device))
    expand = _EXPAND_CACHE.get(key)
    if expand is None:
        expand = torch.eye(heads, dtype=like.dtype, device=like.device).repeat_interleave(channels, dim=1)
        _EXPAND_CACHE[key] = expand
    return expand


class _GATv2Attention(torch.autograd.Function):
    r"""The GATv2 attention core with a hand-written backward (fewer passes over the
    ``(K, B, N, N, H C)`` pair tensor than autograd's, and no broadcast-reduction kernels).

    Forward, per ensemble member, sample and head (``i`` targets, ``j`` sources):

    .. math::

        v_{ij} = \operatorname{LeakyReLU}(x^r_i + x^l_j), \quad
        s_{ij} = a^\top v_{ij}, \quad
        \alpha_{ij} = \operatorname{softmax}_j(s_{ij}), \quad
        o_i = \textstyle\sum_j \alpha_{ij} x^l_j

    Backward, with :math:`g_i = \partial L / \partial o_i`:
    :math:`\partial x^l_j \mathrel{+}= \sum_i \alpha_{ij} g_i`,
    :math:`\partial \alpha_{ij} = g_i^\top x^l_j`,
    :math:`\partial s_{ij} = \alpha_{ij} (\partial \alpha_{ij} - \sum_{j'} \alpha_{ij'} \partial \alpha_{ij'})`,
    :math:`\partial a = \sum \partial s_{ij} v_{ij}`,
    :math:`\partial u_{ij} = \partial s_{ij}\, a \odot \operatorname{LeakyReLU}'`,
    :math:`\partial x^r_i = \sum_j \partial u_{ij}`, :math:`\partial x^l_j \mathrel{+}= \sum_i \partial u_{ij}`.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any, x_l: Tensor, x_r: Tensor, att: Tensor, mask: Optional[Tensor], negative_slope: float
    ) -> Tensor:
        k, batch, n, hc = x_l.shape
        heads, channels = att.shape[1], att.shape[2]
        expand = _head_expand(heads, channels, x_l)  # (H, HC)
        att_block = att.reshape(k, hc, 1) * expand.t()  # (K, HC, H) block diagonal
        pair = x_r.unsqueeze(3) + x_l.unsqueeze(2)  # (K, B, N_i, N_j, HC)
        F.leaky_relu_(pair, negative_slope)
        score = torch.bmm(pair.view(k, -1, hc), att_block).view(k, batch, n, n, heads)
        if mask is not None:
            score.masked_fill_(~mask[None, :, None, :, None], MASK_FILL)
        alpha = torch.softmax(score, dim=3)
        weights = (alpha.view(-1, heads) @ expand).view(k, batch, n, n, hc)
        out = weights.mul_(x_l.unsqueeze(2)).sum(dim=3)
        ctx.save_for_backward(x_l, pair, alpha, att_block, expand)
        ctx.negative_slope = negative_slope
        return out

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> Tuple[Optional[Tensor], ...]:  # type: ignore[override]
        x_l, pair, alpha, att_block, expand = ctx.saved_tensors
        k, batch, n, _, hc = pair.shape
        heads = alpha.shape[-1]
        grad_out = grad_out.contiguous()
        g_i = grad_out.unsqueeze(3)  # (K, B, N_i, 1, HC)
        weights = (alpha.view(-1, heads) @ expand).view(k, batch, n, n, hc)
        grad_xl = weights.mul_(g_i).sum(dim=2)  # messages: sum_i alpha_ij g_i
        grad_alpha = ((g_i * x_l.unsqueeze(2)).view(-1, hc) @ expand.t()).view(k, batch, n, n, heads)
        grad_score = alpha * (grad_alpha - (alpha * grad_alpha).sum(dim=3, keepdim=True))
        grad_score_flat = grad_score.view(k, -1, heads)
        grad_att = None
        if ctx.needs_input_grad[2]:
            grad_block = torch.bmm(pair.view(k, -1, hc).transpose(1, 2), grad_score_flat)  # (K, HC, H)
            grad_att = (grad_block * expand.t()).sum(dim=-1).view(k, heads, hc // heads)
        grad_pair = torch.bmm(grad_score_flat, att_block.transpose(1, 2)).view(k, batch, n, n, hc)
        grad_pair = torch.ops.aten.leaky_relu_backward(grad_pair, pair, ctx.negative_slope, True)
        grad_xr = grad_pair.sum(dim=3)
        grad_xl = grad_xl + grad_pair.sum(dim=2)
        return grad_xl, grad_xr, grad_att, None, None


def gatv2_attention(
    x_l: Tensor, x_r: Tensor, att: Tensor, mask: Optional[Tensor] = None, negative_slope: float = 0.2
) -> Tensor:
    r"""Masked dense GATv2 attention: :math:`o_i = \sum_j \alpha_{ij} x^l_j` per head.

    :param x_l: source projections :math:`W_l x + b_l`, ``(K, B, N, H C)``
    :param x_r: target projections :math:`W_r x + b_r`, ``(K, B, N, H C)``
    :param att: attention vectors ``(K, H, C)``
    :param mask: ``(B, N)`` bool of the real nodes (others send nothing), or ``None``
    :param negative_slope: LeakyReLU slope (>= 0)
    :return: ``(K, B, N, H C)``, heads concatenated, without output bias

    With one node (``N = 1``, e.g. the first curriculum stage) every softmax is over one
    score, so :math:`\alpha = 1` and :math:`o = x^l` exactly: that is returned without
    computing the scores (``att`` then gets no gradient, which is exactly zero anyway).
    """
    if negative_slope < 0:
        raise ValueError(f"negative_slope must be >= 0, got {negative_slope}")
    if x_l.shape[2] == 1:
        return x_l
    if kernels.uses_numba(x_l):
        z = torch.cat([x_l, x_r], dim=-1)
        return kernels.GATv2AttentionKernel.apply(
            z, x_l.shape[-1], None, att, None, mask, False, float(negative_slope), MASK_FILL
        )
    return _GATv2Attention.apply(x_l, x_r, att, mask, float(negative_slope))


def gatv2_attention_weights(
    x_l: Tensor, x_r: Tensor, att: Tensor, mask: Optional[Tensor] = None, negative_slope: float = 0.2
) -> Tensor:
    r"""The attention coefficients :math:`\alpha_{ij}` of :func:`gatv2_attention`,
    ``(K, B, N_i, N_j, H)``: row ``i`` is how target ``i`` weighs each source ``j``
    (zero for padded sources; each row sums to 1)."""
    k, batch, n, hc = x_l.shape
    heads, channels = att.shape[1], att.shape[2]
    pair = F.leaky_relu(x_r.unsqueeze(3) + x_l.unsqueeze(2), negative_slope)
    score = (pair.view(k, batch, n, n, heads, channels) * att.view(k, 1, 1, 1, heads, channels)).sum(-1)
    if mask is not None:
        score = score.masked_fill(~mask[None, :, None, :, None], MASK_FILL)
    return torch.softmax(score, dim=3)


class DenseGATv2Conv(nn.Module):
    r"""GATv2 attention (Brody et al. 2022) on dense, masked, fully connected graphs.

    For every sample, over the real nodes (mask ``m``) and with self loops:

    .. math::

        \alpha_{ij}^{k} = \operatorname{softmax}_{j : m_j = 1}\Big(
            a^{k\top} \operatorname{LeakyReLU}\big(W_r^k x_i + b_r^k + W_l^k x_j + b_l^k\big)\Big),
        \qquad
        x_i' = m_i \Big(\big\Vert_{k=1}^{H} \textstyle\sum_j \alpha_{ij}^{k}
            (W_l^k x_j + b_l^k)\Big) + b

    (mean over heads instead of concatenation with ``concat=False``).  The same as
    ``torch_geometric.nn.GATv2Conv(in_channels, out_channels, heads, concat, negative_slope,
    add_self_loops=False, share_weights=share_weights)`` on the disjoint union of the
    samples' complete graphs with self loops (``lin_l``: ``weight[..., :H C]``, ``lin_r``:
    ``weight[..., H C:]``), except that padded nodes output zeros instead of not existing.
    ``K`` independent copies (``n_ensemble``) run in one batched pass.

    :param in_channels: input size ``F``
    :param out_channels: size ``C`` of each head
    :param heads: number of attention heads ``H``
    :param concat: concatenate the heads (output ``H C``) or average them (output ``C``)
    :param negative_slope: slope of the LeakyReLU inside the attention
    :param share_weights: use the same matrix for sources and targets (:math:`W_l = W_r`)
    :param bias: add the learnable output bias ``b`` (``W_l``, ``W_r`` always have biases)
    :param n_ensemble: number of independent copies ``K``

    Shapes:
        - **input:** ``x (K | 1, B, N, F)`` or ``(B, N, F)``, ``mask (B, N)`` bool or ``None``
          (all real)
        - **output:** ``(K, B, N, H C)`` or ``(K, B, N, C)``
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        heads: int = 1,
        concat: bool = True,
        negative_slope: float = 0.2,
        share_weights: bool = False,
        bias: bool = True,
        n_ensemble: int = 1,
    ) -> None:
        super().__init__()
        self.in_channels = check_positive("in_channels", in_channels)
        self.out_channels = check_positive("out_channels", out_channels)
        self.heads = check_positive("heads", heads)
        self.concat = bool(concat)
        self.negative_slope = float(negative_slope)
        self.share_weights = bool(share_weights)
        self.n_ensemble = check_positive("n_ensemble", n_ensemble)
        hc = heads * out_channels
        # One matrix for both projections: [W_l | W_r] (one matmul per layer).
        self.lin = EnsembleLinear(in_channels, hc if share_weights else 2 * hc, n_ensemble)
        self.att = nn.Parameter(torch.empty(n_ensemble, heads, out_channels))
        self.bias = nn.Parameter(torch.empty(n_ensemble, hc if concat else out_channels)) if bias else None
        #: Set True to keep the attention weights of the next forward passes in :attr:`attention`
        #: (``(K, B, N_i, N_j, H)``, detached; for inspection, e.g. attention maps).
        self.capture_attention = False
        self.attention: Optional[Tensor] = None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        hc = self.heads * self.out_channels
        # Xavier per projection, as two separate (F, H C) matrices.
        xavier_uniform_(self.lin.weight, self.in_channels, hc)
        if self.lin.bias is not None:
            nn.init.zeros_(self.lin.bias)
        xavier_uniform_(self.att, self.heads, self.out_channels)
        if self.bias is not None:
            nn.init.zeros_(self.bias)

    def forward(
        self,
        x: Tensor,
        mask: Optional[Tensor] = None,
        norm: Optional[EnsembleLayerNorm] = None,
        activation: Optional[nn.Module] = None,
    ) -> Tensor:
        """:param x: ``(K | 1, B, N, F)`` or ``(B, N, F)``
        :param mask: ``(B, N)`` bool of the real nodes, or ``None`` (all real)
        :param norm: applied to the output (e.g. the LayerNorm that follows this layer in
            :class:`DenseGraphNetwork`), fused into the CPU kernel where it runs
        :param activation: applied last, fused as well when it is an ``nn.LeakyReLU``
        """
        if x.dim() == 3:
            x = x.unsqueeze(0)
        k, h, c = self.n_ensemble, self.heads, self.out_channels
        hc = h * c
        batch, n = x.shape[1], x.shape[2]
        if n > 1 and self.concat and kernels.uses_numba(x):
            # The fused CPU kernel: reads the packed [x_l | x_r] product and adds its bias,
            # the output bias, the target mask, the LayerNorm and a LeakyReLU itself.
            fuse_act = type(activation) is nn.LeakyReLU
            z = self.lin(x, add_bias=False)
            out = kernels.GATv2AttentionKernel.apply(
                z,
                0 if self.share_weights else hc,
                self.lin.bias,
                self.att,
                self.bias,
                mask,
                True,
                self.negative_slope,
                MASK_FILL,
                None if norm is None else norm.weight,
                None if norm is None else norm.bias,
                1e-5 if norm is None else norm.eps,
                getattr(activation, "negative_slope", None) if fuse_act else None,
            )
            if self.capture_attention:
                with torch.no_grad():
                    z = self.lin(x)
                    x_l, x_r = (z, z) if self.share_weights else z.split(hc, dim=-1)
                    self.attention = gatv2_attention_weights(x_l, x_r, self.att, mask, self.negative_slope)
            return out if activation is None or fuse_act else activation(out)
        z = self.lin(x)  # (K, B, N, HC or 2 HC): [x_l | x_r]
        x_l, x_r = (z, z) if self.share_weights else z.split(hc, dim=-1)
        out = gatv2_attention(x_l, x_r, self.att, mask, self.negative_slope)  # (K, B, N, HC)
        if self.capture_attention:
            with torch.no_grad():
                self.attention = gatv2_attention_weights(x_l, x_r, self.att, mask, self.negative_slope)
        if not self.concat:
            out = out.view(k, batch, n, h, c).mean(dim=3)
        if self.bias is not None:
            out = out + self.bias.view(k, 1, 1, -1)
        if mask is not None:
            out = out * mask[None, :, :, None].to(out.dtype)
        if norm is not None:
            out = norm(out)
        return out if activation is None else activation(out)

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, heads={self.heads}, "
            f"concat={self.concat}, n_ensemble={self.n_ensemble})"
        )


def check_residual(value: Any) -> Union[bool, str]:
    """``residual`` as ``False``, ``True`` or ``"gated"``."""
    if value is False or value is True or value == "gated":
        return value if isinstance(value, str) else bool(value)
    raise ValueError(f"residual must be False, True or 'gated', got {value!r}")


def round_sizes(embed_dim: int, heads: int, concat: bool) -> int:
    """Per-head size so that every round outputs ``embed_dim`` channels."""
    if concat:
        if embed_dim % heads:
            raise ValueError(
                f"embed_dim ({embed_dim}) must be divisible by heads ({heads}) when the heads are "
                "concatenated (concat=True)"
            )
        return embed_dim // heads
    return embed_dim


class DenseGraphNetwork(nn.Module):
    r"""Embedding, ``n_rounds`` of masked dense GATv2 message passing, pooling.

    See the module docstring for the equations.  Every round maps ``embed_dim`` to
    ``embed_dim`` channels (``embed_dim / heads`` per head when concatenating).

    :param in_channels: node size (28 for the actor, 28 + action size for the critics)
    :param embed_dim: size of the input embedding, of every round and of the pooled vector
    :param n_rounds: number of message-passing rounds ``T``
    :param heads: attention heads per round
    :param concat: concatenate (True) or average (False) the heads
    :param shared_rounds: one GATv2 layer and LayerNorm applied ``n_rounds`` times (weight
        sharing) instead of one per round
    :param layer_norm: LayerNorm after every round
    :param pooling: ``"attention"``, ``"mean"``, ``"max"`` or ``"sum"``
    :param activation_fn: activation class (instantiated without arguments)
    :param negative_slope: LeakyReLU slope inside the attention
    :param n_ensemble: number of independent copies ``K`` (batched)
    :param residual: add each round's input to its output: ``True``,
        :math:`h^{(t+1)} = h^{(t)} + \sigma(\operatorname{LN}(\ldots))` (no parameters), or
        ``"gated"``, :math:`h^{(t+1)} = \gamma_t h^{(t)} + \sigma(\operatorname{LN}(\ldots))` with
        one learned scalar :math:`\gamma_t` per round (and ensemble member) that starts at 0,
        so that the network starts as the one without residual and a model trained without
        it goes on with its function intact.  Without a residual, a round whose attention
        does not depend on the target node (GATv2 in the linear part of its LeakyReLU)
        gives every node the same output, and after a few rounds the pooling sees identical
        nodes: measured on the first-stage model with two blocks (BENCHMARKS.md, "Past one
        block").  ``False`` by default (Table 2 and the saved models have none)

    Shapes:
        - **input:** nodes ``(B, N, in_channels)`` or ``(K, B, N, in_channels)``,
          mask ``(B, N)`` bool or ``None``
        - **output:** ``(K, B, embed_dim)``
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
        self.in_channels = check_positive("in_channels", in_channels)
        self.embed_dim = check_positive("embed_dim", embed_dim)
        self.n_rounds = check_positive("n_rounds", n_rounds)
        self.heads = check_positive("heads", heads)
        self.residual = check_residual(residual)
        self.n_ensemble = check_positive("n_ensemble", n_ensemble)
        self.shared_rounds = bool(shared_rounds)
        head_dim = round_sizes(embed_dim, heads, concat)
        self.embed = EnsembleLinear(in_channels, embed_dim, n_ensemble)
        n_layers = 1 if shared_rounds else n_rounds
        self.convs = nn.ModuleList(
            DenseGATv2Conv(embed_dim, head_dim, heads, concat, negative_slope, n_ensemble=n_ensemble)
            for _ in range(n_layers)
        )
        self.norms = (
            nn.ModuleList(EnsembleLayerNorm(embed_dim, n_ensemble) for _ in range(n_layers)) if layer_norm else None
        )
        self.act = activation_fn()
        self.pool = DensePooling(embed_dim, pooling, n_ensemble)
        #: gamma_t of ``residual="gated"``, ``(rounds, K)``, starting at 0.
        self.residual_gate = nn.Parameter(torch.zeros(n_layers, n_ensemble)) if self.residual == "gated" else None

    def reset_parameters(self) -> None:
        # Each child resets its own parameters (a DenseGATv2Conv sizes the Xavier bound of
        # its combined [W_l | W_r] matrix per projection; resetting its inner EnsembleLinear
        # directly would use the combined width).
        children: List[Any] = [self.embed, *self.convs, *(self.norms or ()), self.pool]
        for child in children:
            child.reset_parameters()
        if self.residual_gate is not None:
            nn.init.zeros_(self.residual_gate)

    def forward(self, x: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        if x.dim() == 3:
            x = x.unsqueeze(0)
        h = self.act(self.embed(x))
        for t in range(self.n_rounds):
            layer = 0 if self.shared_rounds else t
            norm = None if self.norms is None else self.norms[layer]
            out = self.convs[layer](h, mask, norm=norm, activation=self.act)  # conv, LayerNorm, activation
            if self.residual_gate is not None:
                h = out + self.residual_gate[layer].view(-1, 1, 1, 1) * h
            else:
                h = h + out if self.residual else out
        return self.pool(h, mask)


__all__ = [
    "DenseGATv2Conv",
    "DenseGraphNetwork",
    "check_residual",
    "gatv2_attention",
    "gatv2_attention_weights",
    "round_sizes",
]
