r"""Relational cores for ablations of the GATv2 network: DeepSet, multi-head self-attention,
a full graph-network block, and a flat MLP baseline.

Every network takes the nodes of :class:`~sb3_blocks.models.graph.BlockGraph` and the mask of
the real nodes, and returns one vector per sample, with an ensemble axis ``K`` of
independent copies as :class:`~sb3_blocks.models.gatv2.DenseGraphNetwork` (so that the
critics run as one batched pass):

* **input:** nodes :math:`X \in \mathbb{R}^{(K | 1) \times B \times N \times F}` (or
  ``(B, N, F)``), mask :math:`m \in \{0, 1\}^{B \times N}` (``None``: every node is real);
* **output:** :math:`z \in \mathbb{R}^{K \times B \times d}`, ``d = embed_dim``.

Below, :math:`\sigma` is the activation (LeakyReLU by default), ``LN`` a LayerNorm
(identity with ``layer_norm=False``), ``pool`` the masked pooling of
:class:`~sb3_blocks.models.pooling.DensePooling` (attention, mean, max or sum) and every
:math:`W` an :class:`~sb3_blocks.models.layers.EnsembleLinear` (Xavier-uniform weights,
zero biases).  All but the MLP are permutation invariant and have parameters that do not
depend on ``N`` (a state dict fits every number of blocks); padded nodes send and receive
nothing and are left out of every sum and of the pooling.

:class:`DeepSetNetwork` (no interaction between the nodes; Zaheer et al. 2017):

.. math::

    h_i^{(0)} = \sigma(W_0 X_i), \quad
    h_i^{(t+1)} = \sigma(\operatorname{LN}(W_{t+1} h_i^{(t)})), \quad
    z = \rho\big(\operatorname{pool}_{i : m_i = 1} h_i^{(T)}\big)

:class:`SelfAttentionNetwork` (Zambaldi et al. 2019's relational module, a post-LN
transformer encoder over the set of nodes; ``C = d / H`` channels per head):

.. math::

    q_i^{k}, k_i^{k}, v_i^{k} &= W_{q,k,v}^{(t, k)} h_i^{(t)}, \qquad
    a_i = W_o \Big\Vert_{k=1}^{H} \textstyle\sum_j
        \operatorname{softmax}_{j : m_j = 1}\big(q_i^{k\top} k_j^{k} / \sqrt{C}\big)\, v_j^{k} \\
    \tilde h_i &= \operatorname{LN}(h_i^{(t)} + a_i), \qquad
    h_i^{(t+1)} = m_i \operatorname{LN}\big(\tilde h_i + W_2\, \sigma(W_1 \tilde h_i)\big),
    \qquad z = \operatorname{pool}_i h_i^{(T)}

:class:`GraphNetworkBlock` (Battaglia et al. 2018's full GN block on the complete graph
with self loops of the real nodes, edge ``e_ij`` from sender ``j`` to receiver ``i``,
:math:`\phi(x) = \sigma(\operatorname{LN}(W_2 \sigma(W_1 x)))`):

.. math::

    v_i &\leftarrow \sigma(W_v X_i), \quad
    e_{ij} \leftarrow \sigma(W_r X_i + W_s X_j), \quad
    u \leftarrow \sigma\big(W_u \operatorname{mean}_{i : m_i = 1} X_i\big) \\
    e_{ij}' &= m_i m_j\, \phi_e([e_{ij}, v_i, v_j, u]), \qquad
    v_i' = m_i\, \phi_v\big([v_i, \textstyle\sum_j e_{ij}', u]\big), \qquad
    u' = \phi_u\big([u, \textstyle\sum_i v_i', \sum_{ij} e_{ij}']\big)

iterated ``T`` times; the output is the global :math:`u^{(T)}` (``readout="global"``) or
:math:`\operatorname{pool}_i v_i^{(T)}` (``readout="nodes"``).

:class:`MLPNetwork` (the non-relational baseline; neither permutation invariant nor
``N``-independent, by design): the padded slots set to zero, the ``N`` nodes flattened,
:math:`z = \operatorname{MLP}([m_1 X_1, \dots, m_N X_N]) \in \mathbb{R}^d` for the fixed ``N``
of the observation space.

:func:`~sb3_blocks.models.registry.make_graph_network` builds one by name (``network=``) and
checks its keyword arguments against the class's own signature.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple, Type, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sb3_blocks.models.layers import (
    MASK_FILL,
    EnsembleLayerNorm,
    EnsembleLinear,
    check_choice,
    check_positive,
    xavier_uniform_,
)
from sb3_blocks.models.pooling import POOLINGS, DensePooling

READOUTS = ("global", "nodes")


def _as_ensemble(x: Tensor) -> Tensor:
    """``(B, N, F)`` -> ``(1, B, N, F)``; ``(K, B, N, F)`` unchanged."""
    if x.dim() == 3:
        return x.unsqueeze(0)
    if x.dim() != 4:
        raise ValueError(f"expected nodes of shape (B, N, F) or (K, B, N, F), got {tuple(x.shape)}")
    return x


def _node_mask(mask: Optional[Tensor], like: Tensor) -> Optional[Tensor]:
    """``(B, N)`` bool -> ``(1, B, N, 1)`` float of ``like``'s dtype (``None`` stays ``None``)."""
    return None if mask is None else mask[None, :, :, None].to(like.dtype)


def _norm(channels: int, n_ensemble: int, layer_norm: bool) -> nn.Module:
    return EnsembleLayerNorm(channels, n_ensemble) if layer_norm else nn.Identity()


def _weight_part(layer: EnsembleLinear, start: int, stop: int) -> Tensor:
    """Rows ``start:stop`` of an ensemble weight, ``(K, stop - start, O)``: the block of a
    linear layer on a concatenation ``[x_1, x_2, ...]`` that multiplies one of its parts."""
    return layer.weight[:, start:stop]


def _matmul(x: Tensor, weight: Tensor) -> Tensor:
    """``(K | 1, *, F) @ (K, F, O)`` -> ``(K, *, O)`` (no bias)."""
    lead = x.shape[1:-1]
    flat = x.reshape(x.shape[0], -1, x.shape[-1])
    return torch.matmul(flat, weight).reshape(weight.shape[0], *lead, weight.shape[-1])


def _reset_children(module: nn.Module) -> None:
    """Call ``reset_parameters()`` of the outermost submodules that have one (each module is
    reset once, by its nearest resettable ancestor, so a module's own initialisation of its
    children, e.g. Xavier per projection, is not overwritten)."""
    for child in module.children():
        reset = getattr(child, "reset_parameters", None)
        if callable(reset):
            reset()
        else:
            _reset_children(child)


class _ResetMixin:
    """``reset_parameters()`` of a composite network: that of every submodule."""

    def reset_parameters(self) -> None:
        _reset_children(self)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- DeepSet
class DeepSetNetwork(_ResetMixin, nn.Module):
    r"""DeepSet: a per-node MLP :math:`\phi`, masked pooling, a decoder :math:`\rho`.

    .. math::

        h_i^{(0)} = \sigma(W_0 X_i + b_0), \qquad
        h_i^{(t+1)} = \sigma\big(\operatorname{LN}(W_{t+1} h_i^{(t)} + b_{t+1})\big),
        \quad t = 0 .. T-1, \qquad
        z = \rho\big(\operatorname{pool}_{i : m_i = 1} h_i^{(T)}\big)

    with :math:`\rho(p) = W_\rho\, \sigma(\dots \sigma(W_1 p + b_1) \dots) + b_\rho`
    (``rho_layers`` hidden layers of ``embed_dim``).  The nodes never see each other: the
    ablation of message passing in :class:`~sb3_blocks.models.gatv2.DenseGraphNetwork`
    (same embedding, per-node layers instead of GATv2 rounds, same pooling).

    :param in_channels: node size ``F`` (28 for the actor, 28 + action size for the critics)
    :param embed_dim: width of every layer and of the output ``d``
    :param n_rounds: per-node layers ``T`` after the embedding
    :param shared_rounds: one per-node layer applied ``T`` times
    :param layer_norm: LayerNorm in every per-node layer
    :param pooling: ``"attention"``, ``"mean"``, ``"max"`` or ``"sum"``
    :param activation_fn: activation class (instantiated without arguments)
    :param rho_layers: hidden layers of the decoder :math:`\rho` (0: a single linear map)
    :param n_ensemble: number of independent copies ``K``

    Shapes:
        - **input:** nodes ``(K | 1, B, N, in_channels)`` or ``(B, N, in_channels)``,
          mask ``(B, N)`` bool or ``None``
        - **output:** ``(K, B, embed_dim)``
    """

    def __init__(
        self,
        in_channels: int,
        embed_dim: int = 64,
        n_rounds: int = 3,
        shared_rounds: bool = False,
        layer_norm: bool = True,
        pooling: str = "attention",
        activation_fn: Type[nn.Module] = nn.LeakyReLU,
        rho_layers: int = 1,
        n_ensemble: int = 1,
    ) -> None:
        super().__init__()
        self.in_channels = check_positive("in_channels", in_channels)
        self.embed_dim = check_positive("embed_dim", embed_dim)
        self.n_rounds = check_positive("n_rounds", n_rounds)
        self.n_ensemble = check_positive("n_ensemble", n_ensemble)
        if isinstance(rho_layers, bool) or int(rho_layers) != rho_layers or rho_layers < 0:
            raise ValueError(f"rho_layers must be a non-negative integer, got {rho_layers!r}")
        self.rho_layers = int(rho_layers)
        self.shared_rounds = bool(shared_rounds)
        self.layer_norm = bool(layer_norm)
        n_layers = 1 if shared_rounds else n_rounds
        self.embed = EnsembleLinear(in_channels, embed_dim, n_ensemble)
        self.phi = nn.ModuleList(EnsembleLinear(embed_dim, embed_dim, n_ensemble) for _ in range(n_layers))
        self.norms = nn.ModuleList(_norm(embed_dim, n_ensemble, layer_norm) for _ in range(n_layers))
        self.act = activation_fn()
        self.pool = DensePooling(embed_dim, pooling, n_ensemble)
        rho: List[nn.Module] = []
        for _ in range(self.rho_layers):
            rho += [EnsembleLinear(embed_dim, embed_dim, n_ensemble), activation_fn()]
        rho.append(EnsembleLinear(embed_dim, embed_dim, n_ensemble))
        self.rho = nn.Sequential(*rho)

    def forward(self, x: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        h = self.act(self.embed(_as_ensemble(x)))
        for t in range(self.n_rounds):
            layer = 0 if self.shared_rounds else t
            h = self.act(self.norms[layer](self.phi[layer](h)))
        return self.rho(self.pool(h, mask))

    def extra_repr(self) -> str:
        return (
            f"in_channels={self.in_channels}, embed_dim={self.embed_dim}, n_rounds={self.n_rounds}, "
            f"shared_rounds={self.shared_rounds}, layer_norm={self.layer_norm}, "
            f"pooling={self.pool.pooling!r}, rho_layers={self.rho_layers}, n_ensemble={self.n_ensemble}"
        )


# ---------------------------------------------------------------- self-attention
class SelfAttentionBlock(_ResetMixin, nn.Module):
    r"""One round of masked multi-head dot-product self-attention over the nodes, transformer
    style (post-LN): attention with a residual and LayerNorm, then a per-node MLP with a
    residual and LayerNorm.

    .. math::

        [q^k_i, k^k_i, v^k_i] &= W_{qkv}^{k} h_i + b_{qkv}^{k}, \qquad
        \alpha^k_{ij} = \operatorname{softmax}_{j : m_j = 1}\big(q^{k\top}_i k^k_j / \sqrt{C}\big) \\
        \tilde h_i &= \operatorname{LN}_1\Big(h_i + W_o \big\Vert_{k=1}^{H}
            \textstyle\sum_j \alpha^k_{ij} v^k_j + b_o\Big), \qquad
        h_i' = m_i \operatorname{LN}_2\big(\tilde h_i + W_2\, \sigma(W_1 \tilde h_i + b_1) + b_2\big)

    A padded node (:math:`m_j = 0`) is no key (it sends nothing) and its own output is zero;
    a sample without any real node gives zeros, never NaN.

    :param channels: node size ``d`` (input and output)
    :param heads: attention heads ``H``; ``d`` must be divisible by ``H`` (``C = d / H``)
    :param ff_dim: hidden size of the per-node MLP
    :param layer_norm: the two LayerNorms (False: residuals only)
    :param activation_fn: activation class of the per-node MLP
    :param n_ensemble: number of independent copies ``K``

    Shapes:
        - **input:** ``h (K | 1, B, N, d)``, ``mask (B, N)`` bool or ``None``
        - **output:** ``(K, B, N, d)``
    """

    def __init__(
        self,
        channels: int,
        heads: int = 4,
        ff_dim: int = 128,
        layer_norm: bool = True,
        activation_fn: Type[nn.Module] = nn.LeakyReLU,
        n_ensemble: int = 1,
    ) -> None:
        super().__init__()
        self.channels = check_positive("channels", channels)
        self.heads = check_positive("heads", heads)
        self.ff_dim = check_positive("ff_dim", ff_dim)
        self.n_ensemble = check_positive("n_ensemble", n_ensemble)
        if channels % heads:
            raise ValueError(f"embed_dim ({channels}) must be divisible by heads ({heads}) for self-attention")
        self.qkv = EnsembleLinear(channels, 3 * channels, n_ensemble)
        self.out = EnsembleLinear(channels, channels, n_ensemble)
        self.norm1 = _norm(channels, n_ensemble, layer_norm)
        self.ff1 = EnsembleLinear(channels, ff_dim, n_ensemble)
        self.ff2 = EnsembleLinear(ff_dim, channels, n_ensemble)
        self.norm2 = _norm(channels, n_ensemble, layer_norm)
        self.act = activation_fn()
        self.reset_parameters()

    def reset_parameters(self) -> None:
        super().reset_parameters()
        # Xavier per projection: queries, keys and values are three (d, d) matrices.
        xavier_uniform_(self.qkv.weight, self.channels, self.channels)

    def forward(self, h: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        h = _as_ensemble(h)
        k, d, heads = self.n_ensemble, self.channels, self.heads
        if h.shape[0] != k:
            h = h.expand(k, *h.shape[1:])
        batch, n = h.shape[1], h.shape[2]
        qkv = self.qkv(h).view(k * batch, n, 3, heads, d // heads).permute(2, 0, 3, 1, 4)
        query, key, value = qkv.unbind(0)  # (K B, H, N, C)
        bias = None
        if mask is not None:
            bias = torch.zeros(batch, n, dtype=h.dtype, device=h.device).masked_fill(~mask, MASK_FILL)
            bias = bias[None, :, None, None, :].expand(k, batch, 1, 1, n).reshape(k * batch, 1, 1, n)
        # (K B, H, N, C); with one node the softmax over one key is 1: the output is the value.
        att = value if n == 1 else F.scaled_dot_product_attention(query, key, value, attn_mask=bias)
        att = att.transpose(1, 2).reshape(k, batch, n, d)
        h = self.norm1(h + self.out(att))
        h = self.norm2(h + self.ff2(self.act(self.ff1(h))))
        node = _node_mask(mask, h)
        return h if node is None else h * node

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}({self.channels}, heads={self.heads}, ff_dim={self.ff_dim}, "
            f"layer_norm={isinstance(self.norm1, EnsembleLayerNorm)}, n_ensemble={self.n_ensemble})"
        )


class SelfAttentionNetwork(_ResetMixin, nn.Module):
    r"""Embedding, ``n_rounds`` of :class:`SelfAttentionBlock`, masked pooling.

    .. math::

        h_i^{(0)} = \sigma(W_e X_i + b_e), \qquad
        h^{(t+1)} = \operatorname{MHSA}^{(t)}(h^{(t)}, m), \qquad
        z = \operatorname{pool}_{i : m_i = 1} h_i^{(T)}

    (the relational module of Zambaldi et al. 2019; the set-attention blocks of Lee et al.
    2019 without inducing points).  The ablation of GATv2's additive attention by
    dot-product attention with residuals and a per-node MLP.

    :param in_channels: node size ``F``
    :param embed_dim: size ``d`` of the embedding, of every round and of the output
    :param n_rounds: attention rounds ``T``
    :param heads: attention heads (``embed_dim / heads`` channels each)
    :param shared_rounds: one block applied ``T`` times
    :param layer_norm: the LayerNorms of every block
    :param pooling: ``"attention"``, ``"mean"``, ``"max"`` or ``"sum"``
    :param activation_fn: activation class
    :param ff_dim: hidden size of the per-node MLP of every block (default ``2 embed_dim``)
    :param n_ensemble: number of independent copies ``K``

    Shapes:
        - **input:** nodes ``(K | 1, B, N, in_channels)`` or ``(B, N, in_channels)``,
          mask ``(B, N)`` bool or ``None``
        - **output:** ``(K, B, embed_dim)``
    """

    def __init__(
        self,
        in_channels: int,
        embed_dim: int = 64,
        n_rounds: int = 3,
        heads: int = 4,
        shared_rounds: bool = False,
        layer_norm: bool = True,
        pooling: str = "attention",
        activation_fn: Type[nn.Module] = nn.LeakyReLU,
        ff_dim: Optional[int] = None,
        n_ensemble: int = 1,
    ) -> None:
        super().__init__()
        self.in_channels = check_positive("in_channels", in_channels)
        self.embed_dim = check_positive("embed_dim", embed_dim)
        self.n_rounds = check_positive("n_rounds", n_rounds)
        self.heads = check_positive("heads", heads)
        self.n_ensemble = check_positive("n_ensemble", n_ensemble)
        self.shared_rounds = bool(shared_rounds)
        self.ff_dim = 2 * embed_dim if ff_dim is None else check_positive("ff_dim", ff_dim)
        self.embed = EnsembleLinear(in_channels, embed_dim, n_ensemble)
        self.act = activation_fn()
        self.blocks = nn.ModuleList(
            SelfAttentionBlock(embed_dim, heads, self.ff_dim, layer_norm, activation_fn, n_ensemble)
            for _ in range(1 if shared_rounds else n_rounds)
        )
        self.pool = DensePooling(embed_dim, pooling, n_ensemble)

    def forward(self, x: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        h = self.act(self.embed(_as_ensemble(x)))
        for t in range(self.n_rounds):
            h = self.blocks[0 if self.shared_rounds else t](h, mask)
        return self.pool(h, mask)

    def extra_repr(self) -> str:
        return (
            f"in_channels={self.in_channels}, embed_dim={self.embed_dim}, n_rounds={self.n_rounds}, "
            f"heads={self.heads}, ff_dim={self.ff_dim}, shared_rounds={self.shared_rounds}, "
            f"pooling={self.pool.pooling!r}, n_ensemble={self.n_ensemble}"
        )


# ------------------------------------------------------------------ graph network
class _GNUpdate(_ResetMixin, nn.Module):
    r""":math:`\phi([x_1, \dots, x_P]) = \sigma(\operatorname{LN}(W_2\, \sigma(W_1 [x_1, \dots, x_P] + b_1) + b_2))`
    with :math:`W_1` kept as one Xavier matrix of fan-in :math:`P d` and applied part by part
    (:meth:`first`), so that broadcast parts (a sender, a receiver, the global) are never
    copied into a concatenation."""

    def __init__(
        self, n_parts: int, channels: int, layer_norm: bool, activation_fn: Type[nn.Module], n_ensemble: int
    ) -> None:
        super().__init__()
        self.n_parts = n_parts
        self.channels = channels
        self.lin1 = EnsembleLinear(n_parts * channels, channels, n_ensemble)
        self.lin2 = EnsembleLinear(channels, channels, n_ensemble)
        self.norm = _norm(channels, n_ensemble, layer_norm)
        self.act = activation_fn()

    def part(self, x: Tensor, index: int) -> Tensor:
        """:math:`W_1^{(index)} x`, the contribution of part ``index`` (no bias)."""
        c = self.channels
        return _matmul(x, _weight_part(self.lin1, index * c, (index + 1) * c))

    def bias_shape(self, dims: int) -> Tensor:
        assert self.lin1.bias is not None
        return self.lin1.bias.view(self.lin1.n_ensemble, *([1] * (dims - 2)), self.channels)

    def finish(self, pre: Tensor) -> Tensor:
        """The rest of :math:`\\phi` from :math:`W_1 [\\dots]` (without its bias)."""
        hidden = self.act(pre + self.bias_shape(pre.dim()))
        return self.act(self.norm(self.lin2(hidden)))


class GraphNetworkBlock(_ResetMixin, nn.Module):
    r"""Full graph-network block (Battaglia et al. 2018) with edge, node and global updates
    and sum aggregation, iterated over the complete graph with self loops of the real nodes.

    With :math:`\phi(x) = \sigma(\operatorname{LN}(W_2\, \sigma(W_1 x + b_1) + b_2))`, nodes
    :math:`v_i`, edges :math:`e_{ij}` (sender ``j`` to receiver ``i``) and the global
    :math:`u`, all of size ``d``:

    .. math::

        v_i^{(0)} &= \sigma(W_v X_i + b_v), \quad
        e_{ij}^{(0)} = \sigma(W_r X_i + W_s X_j + b_e), \quad
        u^{(0)} = \sigma\Big(W_u \tfrac{1}{\sum_i m_i} \textstyle\sum_i m_i X_i + b_u\Big) \\
        e_{ij}^{(t+1)} &= m_i m_j\, \phi_e^{(t)}\big([e_{ij}^{(t)}, v_i^{(t)}, v_j^{(t)}, u^{(t)}]\big) \\
        v_i^{(t+1)} &= m_i\, \phi_v^{(t)}\big([v_i^{(t)}, \textstyle\sum_j e_{ij}^{(t+1)}, u^{(t)}]\big) \\
        u^{(t+1)} &= \phi_u^{(t)}\big([u^{(t)}, \textstyle\sum_i v_i^{(t+1)}, \sum_{i, j} e_{ij}^{(t+1)}]\big)

    for :math:`t = 0 .. T-1`, then :math:`z = u^{(T)}` (``readout="global"``) or
    :math:`z = \operatorname{pool}_{i : m_i = 1} v_i^{(T)}` (``readout="nodes"``, the last
    global update is then skipped: nothing would read it).  Padded nodes and their edges are
    zero and never enter a sum.  The first layer of each :math:`\phi` is applied part by
    part (receivers, senders and the global are projected once per node / sample and
    broadcast), so a round costs :math:`O(B N^2 d^2)` for the edges.

    :param in_channels: node size ``F``
    :param embed_dim: size ``d`` of nodes, edges, global and output
    :param n_rounds: GN rounds ``T``
    :param shared_rounds: one set of :math:`\phi_e, \phi_v, \phi_u` applied ``T`` times
    :param layer_norm: LayerNorm in every :math:`\phi`
    :param pooling: node pooling with ``readout="nodes"``: ``"attention"``, ``"mean"``,
        ``"max"`` or ``"sum"`` (with ``readout="global"`` only the default is accepted)
    :param activation_fn: activation class
    :param readout: ``"global"`` (default) or ``"nodes"``
    :param n_ensemble: number of independent copies ``K``

    Shapes:
        - **input:** nodes ``(K | 1, B, N, in_channels)`` or ``(B, N, in_channels)``,
          mask ``(B, N)`` bool or ``None``
        - **output:** ``(K, B, embed_dim)``
    """

    def __init__(
        self,
        in_channels: int,
        embed_dim: int = 64,
        n_rounds: int = 3,
        shared_rounds: bool = False,
        layer_norm: bool = True,
        pooling: str = "attention",
        activation_fn: Type[nn.Module] = nn.LeakyReLU,
        readout: str = "global",
        n_ensemble: int = 1,
    ) -> None:
        super().__init__()
        self.in_channels = check_positive("in_channels", in_channels)
        self.embed_dim = check_positive("embed_dim", embed_dim)
        self.n_rounds = check_positive("n_rounds", n_rounds)
        self.n_ensemble = check_positive("n_ensemble", n_ensemble)
        self.shared_rounds = bool(shared_rounds)
        self.layer_norm = bool(layer_norm)
        self.readout = check_choice("readout", readout, READOUTS)
        check_choice("pooling", pooling, POOLINGS)
        if readout == "global" and pooling != "attention":
            raise ValueError(
                f"pooling={pooling!r} applies to the graph network only with readout='nodes' "
                "(readout='global' outputs the global vector u)"
            )
        d, k = embed_dim, n_ensemble
        self.node_encoder = EnsembleLinear(in_channels, d, k)
        self.edge_encoder = EnsembleLinear(2 * in_channels, d, k)  # [W_r | W_s] on [X_i, X_j]
        self.global_encoder = EnsembleLinear(in_channels, d, k)
        self.act = activation_fn()
        n_layers = 1 if shared_rounds else n_rounds
        self.edge_models = nn.ModuleList(_GNUpdate(4, d, layer_norm, activation_fn, k) for _ in range(n_layers))
        self.node_models = nn.ModuleList(_GNUpdate(3, d, layer_norm, activation_fn, k) for _ in range(n_layers))
        # Global updates that something reads: all with readout="global", all but the last otherwise.
        n_global = n_layers if readout == "global" else (min(1, n_rounds - 1) if shared_rounds else n_rounds - 1)
        self.global_models = nn.ModuleList(_GNUpdate(3, d, layer_norm, activation_fn, k) for _ in range(n_global))
        self.pool = DensePooling(d, pooling, k) if readout == "nodes" else None

    def _encode(self, x: Tensor, mask: Optional[Tensor]) -> Tuple[Tensor, Tensor, Tensor]:
        f = self.in_channels
        v = self.act(self.node_encoder(x))  # (K, B, N, d)
        receiver = _matmul(x, _weight_part(self.edge_encoder, 0, f))
        sender = _matmul(x, _weight_part(self.edge_encoder, f, 2 * f))
        assert self.edge_encoder.bias is not None
        e_bias = self.edge_encoder.bias[:, None, None, None, :]
        e = self.act(receiver.unsqueeze(3) + sender.unsqueeze(2) + e_bias)  # (K, B, N_i, N_j, d)
        if mask is None:
            mean = x.mean(dim=2)
        else:
            node = _node_mask(mask, x)
            assert node is not None
            count = mask.sum(dim=1).clamp(min=1).to(x.dtype)[None, :, None]
            mean = (x * node).sum(dim=2) / count
        u = self.act(self.global_encoder(mean))  # (K, B, d)
        return v, e, u

    def forward(self, x: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        x = _as_ensemble(x)
        node = _node_mask(mask, x)  # (1, B, N, 1)
        pair = None if node is None else node.unsqueeze(3) * node.unsqueeze(2)  # (1, B, N_i, N_j, 1)
        v, e, u = self._encode(x, mask)
        if node is not None and pair is not None:
            v = v * node
            e = e * pair
        for t in range(self.n_rounds):
            layer = 0 if self.shared_rounds else t
            phi_e = cast(_GNUpdate, self.edge_models[layer])
            phi_v = cast(_GNUpdate, self.node_models[layer])
            # Edge update: [e_ij, v_i (receiver), v_j (sender), u].
            u_e = phi_e.part(u, 3)[:, :, None, None, :]
            pre = phi_e.part(e, 0) + phi_e.part(v, 1).unsqueeze(3) + phi_e.part(v, 2).unsqueeze(2) + u_e
            e = phi_e.finish(pre)
            if pair is not None:
                e = e * pair
            # Node update: [v_i, sum_j e_ij, u].
            incoming = e.sum(dim=3)
            pre = phi_v.part(v, 0) + phi_v.part(incoming, 1) + phi_v.part(u, 2).unsqueeze(2)
            v = phi_v.finish(pre)
            if node is not None:
                v = v * node
            # Global update: [u, sum_i v_i, sum_ij e_ij] (skipped when nothing reads it).
            if t < self.n_rounds - 1 or self.readout == "global":
                phi_u = cast(_GNUpdate, self.global_models[0 if self.shared_rounds else t])
                pre = phi_u.part(u, 0) + phi_u.part(v.sum(dim=2), 1) + phi_u.part(incoming.sum(dim=2), 2)
                u = phi_u.finish(pre)
        if self.pool is not None:
            return self.pool(v, mask)
        return u

    def extra_repr(self) -> str:
        return (
            f"in_channels={self.in_channels}, embed_dim={self.embed_dim}, n_rounds={self.n_rounds}, "
            f"shared_rounds={self.shared_rounds}, layer_norm={self.layer_norm}, readout={self.readout!r}, "
            f"n_ensemble={self.n_ensemble}"
        )


# ---------------------------------------------------------------------- MLP baseline
class MLPNetwork(_ResetMixin, nn.Module):
    r"""Non-relational baseline: an MLP on the flattened node set of a fixed ``N``.

    .. math::

        z = W_L\, \sigma\big(\operatorname{LN}(\dots \sigma(\operatorname{LN}(
            W_1 [m_1 X_1, \dots, m_N X_N] + b_1)) \dots)\big) + b_L

    The padded slots enter as zeros, so padded and unpadded observations of the same state
    differ only in ``N``.  **Neither permutation invariant nor N-independent**: the first
    layer has ``N F`` inputs, ordered by slot, so a state dict fits only the ``N`` it was
    made for (loading another raises an error saying so) and listing the blocks in another
    order changes the output.  That is the point of the comparison.

    :param in_channels: node size ``F``
    :param n_nodes: the fixed number of node slots ``N`` (that of the observation space)
    :param embed_dim: output size ``d``
    :param mlp_layers: hidden sizes (default ``(256, 256)``)
    :param layer_norm: LayerNorm after every hidden layer
    :param activation_fn: activation class
    :param n_ensemble: number of independent copies ``K``

    Shapes:
        - **input:** nodes ``(K | 1, B, n_nodes, in_channels)`` or ``(B, n_nodes, in_channels)``,
          mask ``(B, n_nodes)`` bool or ``None``
        - **output:** ``(K, B, embed_dim)``
    """

    def __init__(
        self,
        in_channels: int,
        n_nodes: Optional[int] = None,
        embed_dim: int = 64,
        mlp_layers: Sequence[int] = (256, 256),
        layer_norm: bool = True,
        activation_fn: Type[nn.Module] = nn.LeakyReLU,
        n_ensemble: int = 1,
    ) -> None:
        super().__init__()
        if n_nodes is None:
            raise ValueError(
                "network='mlp' needs n_nodes, the fixed number of blocks of the observation space "
                "(GraphFeaturesExtractor and GraphSACPolicy pass it)"
            )
        self.in_channels = check_positive("in_channels", in_channels)
        self.n_nodes = check_positive("n_nodes", n_nodes)
        self.embed_dim = check_positive("embed_dim", embed_dim)
        self.n_ensemble = check_positive("n_ensemble", n_ensemble)
        self.mlp_layers = tuple(check_positive("mlp_layers entry", size) for size in mlp_layers)
        self.layer_norm = bool(layer_norm)
        sizes = [self.n_nodes * self.in_channels, *self.mlp_layers]
        layers: List[nn.Module] = []
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            layers += [EnsembleLinear(fan_in, fan_out, n_ensemble), _norm(fan_out, n_ensemble, layer_norm)]
            layers.append(activation_fn())
        layers.append(EnsembleLinear(sizes[-1], embed_dim, n_ensemble))
        self.layers = nn.Sequential(*layers)

    def forward(self, x: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        x = _as_ensemble(x)
        if x.shape[2] != self.n_nodes or x.shape[3] != self.in_channels:
            raise ValueError(
                f"this MLP baseline was built for {self.n_nodes} nodes of {self.in_channels} features, got "
                f"{x.shape[2]} of {x.shape[3]}: the MLP baseline is not N-independent"
            )
        node = _node_mask(mask, x)
        if node is not None:
            x = x * node
        return self.layers(x.reshape(x.shape[0], x.shape[1], self.n_nodes * self.in_channels))

    def _load_from_state_dict(  # type: ignore[override]
        self,
        state_dict: Dict[str, Any],
        prefix: str,
        local_metadata: Any,
        strict: bool,
        missing_keys: List[str],
        unexpected_keys: List[str],
        error_msgs: List[str],
    ) -> None:
        first = state_dict.get(prefix + "layers.0.weight")
        if isinstance(first, Tensor) and first.dim() == 3 and first.shape[1] != self.n_nodes * self.in_channels:
            fan_in = int(first.shape[1])
            got = f"{fan_in // self.in_channels} nodes" if fan_in % self.in_channels == 0 else f"{fan_in} inputs"
            error_msgs.append(
                f"the MLP baseline ({prefix or 'network'}) is not N-independent: this state dict is for "
                f"{got} of {self.in_channels} features, this network takes {self.n_nodes} nodes; "
                "use a relational network (gatv2, deepset, mhsa, graph_network) to transfer across N"
            )
        super()._load_from_state_dict(  # type: ignore[misc]
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )

    def extra_repr(self) -> str:
        return (
            f"in_channels={self.in_channels}, n_nodes={self.n_nodes}, embed_dim={self.embed_dim}, "
            f"mlp_layers={list(self.mlp_layers)}, layer_norm={self.layer_norm}, n_ensemble={self.n_ensemble}"
        )


__all__ = [
    "READOUTS",
    "DeepSetNetwork",
    "GraphNetworkBlock",
    "MLPNetwork",
    "SelfAttentionBlock",
    "SelfAttentionNetwork",
]
