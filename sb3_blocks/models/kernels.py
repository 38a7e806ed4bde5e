r"""Fused CPU kernels for the GATv2 rounds (attention, biases, mask, LayerNorm, LeakyReLU), in numba.

On CPU, eager PyTorch computes GATv2's attention (:func:`~sb3_blocks.models.gatv2.gatv2_attention`)
as a dozen passes over a ``(K, B, N, N, H C)`` pair tensor, forward and backward; that
memory traffic was half of a SAC gradient step at ``N = 3`` (``BENCHMARKS.md``).  The two
kernels here loop over the pairs ``(i, j)`` of each sample once and never build the pair
tensor: the forward keeps only the ``(K, B, N, N, H)`` attention weights, the backward
recomputes :math:`u_{ij} = x^r_i + x^l_j` from the node projections.  In
:class:`~sb3_blocks.models.gatv2.DenseGATv2Conv` they also add the projection bias,
the output bias and the mask of the target nodes, and, in
:class:`~sb3_blocks.models.gatv2.DenseGraphNetwork`, apply the LayerNorm and LeakyReLU
that follow each round (the *epilogue*): separate passes over the nodes otherwise.

They are used when numba is installed (``pip install "sb3-blocks[fast]"``), the tensors
are on the CPU and float32 or float64, and the selected kernel (:func:`set_attention_kernel`,
:func:`use_attention_kernel`, or the ``SB3_BLOCKS_ATTENTION_KERNEL`` environment variable)
is ``"auto"`` (default) or ``"numba"``.  Otherwise, and under ``torch.compile``, the
PyTorch implementation runs; both give the same values to float rounding
(``tests/models/test_kernels.py``).  The selection is an implementation choice of this
process, not part of a model: saved models do not record it.  The kernels are
single-threaded whatever ``torch.get_num_threads()`` says.  numba compiles them at their
first call in float32 (~3 s; float64 separately) and caches the result on disk (in
``NUMBA_CACHE_DIR`` when set, else next to this module, else in numba's user-wide cache),
so later processes load them in ~0.2 s.

Layout of the node projections: one contiguous ``z (K, B, N, W)`` whose channels
``[0, HC)`` are :math:`x^l` and ``[r, r + HC)`` are :math:`x^r` (``r = HC``, ``W = 2 HC``
for separate weights; ``r = 0``, ``W = HC`` for shared weights), as
:class:`~sb3_blocks.models.gatv2.DenseGATv2Conv`'s one ``[W_l | W_r]`` matmul makes it.
"""

from __future__ import annotations

import contextlib
import math
import os
from typing import Any, Dict, Iterator, Optional, Tuple

import numpy as np
import torch
from torch import Tensor

#: Values of :func:`set_attention_kernel`.
KERNELS = ("auto", "numba", "torch")
_ENV_VAR = "SB3_BLOCKS_ATTENTION_KERNEL"

try:  # numba is optional: the "fast" extra
    from numba import njit as _njit

    NUMBA_AVAILABLE = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    NUMBA_AVAILABLE = False


def _check_kernel(name: str, source: str) -> str:
    if name not in KERNELS:
        raise ValueError(f"unknown attention kernel {name!r} ({source}); valid values: {', '.join(KERNELS)}")
    if name == "numba" and not NUMBA_AVAILABLE:
        raise ValueError(
            f"attention kernel 'numba' ({source}) needs numba: pip install \"sb3-blocks[fast]\" (or numba)"
        )
    return name


_selected = _check_kernel(os.environ.get(_ENV_VAR, "auto"), f"environment variable {_ENV_VAR}")


def set_attention_kernel(name: str) -> str:
    """Select the GATv2 attention implementation for this process and return the previous
    selection.

    :param name: ``"auto"`` (numba where it applies, else PyTorch), ``"numba"`` (the same,
        but an error if numba is not installed) or ``"torch"`` (always PyTorch)
    :raises ValueError: for another name, or ``"numba"`` without numba
    """
    global _selected
    previous = _selected
    _selected = _check_kernel(name, "set_attention_kernel")
    return previous


def attention_kernel() -> str:
    """The selected kernel (``"auto"``, ``"numba"`` or ``"torch"``)."""
    return _selected


@contextlib.contextmanager
def use_attention_kernel(name: str) -> Iterator[None]:
    """Context manager: :func:`set_attention_kernel` ``(name)`` inside the block, the previous
    selection restored after it (e.g. ``with use_attention_kernel("torch"): model.learn(...)``)."""
    previous = set_attention_kernel(name)
    try:
        yield
    finally:
        set_attention_kernel(previous)


def uses_numba(z: Tensor) -> bool:
    """Whether a GATv2 round on tensors like ``z`` (device, dtype) runs the numba kernels."""
    return (
        _selected != "torch"
        and NUMBA_AVAILABLE
        and z.device.type == "cpu"
        and z.dtype in (torch.float32, torch.float64)
        and not torch.compiler.is_compiling()
    )


def _define_kernels() -> Tuple[Any, Any]:
    njit = _njit(cache=True, fastmath=True, boundscheck=False, nogil=True)
    # the helpers are inlined into the kernels at numba's IR level: called, they cost
    # ~2x in the backward (one call per node pair)
    helper = _njit(cache=True, fastmath=True, boundscheck=False, nogil=True, inline="always")

    @helper
    def unpack_sample(z_b, bias, r, x_l, x_r):  # type: ignore[no-untyped-def]
        # one sample's packed rows z_b (N, W) plus their bias, as contiguous x_l and x_r (N, H C)
        for j in range(x_l.shape[0]):
            for q in range(x_l.shape[1]):
                x_l[j, q] = z_b[j, q] + bias[q]
                x_r[j, q] = z_b[j, r + q] + bias[r + q]

    @helper
    def spread_heads(per_head, n_c, out):  # type: ignore[no-untyped-def]
        # out[h C + c] = per_head[h]: a per-head value on each channel of its head
        for h in range(per_head.shape[0]):
            for c in range(n_c):
                out[h * n_c + c] = per_head[h]

    @helper
    def epilogue_forward(o, w, b, use_norm, use_act, consts, pre):  # type: ignore[no-untyped-def]
        # in place on one node's output o (H C): LayerNorm (affine w, b) and / or LeakyReLU;
        # keeps in pre what the backward needs (the normalised o, or o itself) and returns
        # the reciprocal standard deviation (1 without LayerNorm)
        zero, one, eps, act_slope, inv_hc = consts[0], consts[1], consts[4], consts[5], consts[6]
        hc = o.shape[0]
        inv_std = one
        if use_norm:
            mean = zero
            for q in range(hc):
                mean += o[q]
            mean *= inv_hc
            var = zero
            for q in range(hc):
                var += (o[q] - mean) * (o[q] - mean)
            inv_std = one / math.sqrt(var * inv_hc + eps)
            for q in range(hc):
                pre[q] = (o[q] - mean) * inv_std
                o[q] = pre[q] * w[q] + b[q]
        else:
            for q in range(hc):
                pre[q] = o[q]
        if use_act:
            for q in range(hc):
                o[q] = o[q] if o[q] > zero else o[q] * act_slope  # a select, not a branch
        return inv_std

    @helper
    def epilogue_backward(g, pre, inv_std, w, b, use_norm, use_act, consts, grad_w, grad_b):  # type: ignore[no-untyped-def]
        # in place: the gradient g (H C) at an epilogue's output becomes the one at its input;
        # accumulates the LayerNorm affine's gradients into grad_w, grad_b
        zero, one, act_slope, inv_hc = consts[0], consts[1], consts[5], consts[6]
        hc = g.shape[0]
        if use_act:
            for q in range(hc):
                y = pre[q] * w[q] + b[q] if use_norm else pre[q]
                g[q] *= one if y > zero else act_slope
        if use_norm:
            mean_g = zero
            mean_gx = zero
            for q in range(hc):
                grad_w[q] += g[q] * pre[q]
                grad_b[q] += g[q]
                g[q] *= w[q]
                mean_g += g[q]
                mean_gx += g[q] * pre[q]
            mean_g *= inv_hc
            mean_gx *= inv_hc
            for q in range(hc):
                g[q] = inv_std * (g[q] - mean_g - pre[q] * mean_gx)

    @njit
    def forward(z, r, in_bias, att, out_bias, mask, mask_targets, epilogue, consts, out, alpha):  # type: ignore[no-untyped-def]
        # z (K, B, N, W) without its bias in_bias (K, W); att (K, H, C); out_bias (K, H C);
        # mask (B, N) bool; mask_targets: zero the attention outputs of padded nodes; epilogue
        # = (use_norm, use_act, norm_w, norm_b (K, H C), pre (K, B, N, H C), inv_std (K, B, N)):
        # LayerNorm with norm_w, norm_b if use_norm, LeakyReLU if use_act, pre and inv_std
        # written for the backward; consts [0, 1, slope, fill, eps, act_slope, 1 / (H C)] in
        # z's dtype.  Writes out (K, B, N, H C) and alpha (K, B, N, N, H).
        zero, one, slope, fill = consts[0], consts[1], consts[2], consts[3]
        use_norm, use_act, norm_w, norm_b, pre, inv_std = epilogue
        n_k, n_b, n_n = z.shape[0], z.shape[1], z.shape[2]
        n_h, n_c = att.shape[1], att.shape[2]
        hc = n_h * n_c
        score = np.empty((n_n, n_h), dtype=z.dtype)
        term = np.empty(hc, dtype=z.dtype)
        # one sample's x_l and x_r as contiguous local rows (~15% faster than reading the
        # packed z rows in the loops below)
        x_l = np.empty((n_n, hc), dtype=z.dtype)
        x_r = np.empty((n_n, hc), dtype=z.dtype)
        for k in range(n_k):
            a_k = att[k].reshape(hc)
            bias_k = in_bias[k]
            ob_k = out_bias[k]
            for b in range(n_b):
                unpack_sample(z[k, b], bias_k, r, x_l, x_r)
                for i in range(n_n):
                    o_i = out[k, b, i]
                    if mask_targets and not mask[b, i]:  # a padded target: no attention output
                        for q in range(hc):
                            o_i[q] = zero
                        for j in range(n_n):
                            for h in range(n_h):
                                alpha[k, b, i, j, h] = zero
                    else:
                        xr_i = x_r[i]
                        # scores s_ij = a . LeakyReLU(x_r[i] + x_l[j]), per head
                        for j in range(n_n):
                            if mask[b, j]:
                                xl_j = x_l[j]
                                for q in range(hc):
                                    u = xr_i[q] + xl_j[q]
                                    term[q] = a_k[q] * (u if u > zero else u * slope)
                                for h in range(n_h):
                                    s = zero
                                    for c in range(n_c):
                                        s += term[h * n_c + c]
                                    score[j, h] = s
                            else:
                                for h in range(n_h):
                                    score[j, h] = fill
                        # softmax over the sources j
                        for h in range(n_h):
                            top = score[0, h]
                            for j in range(1, n_n):
                                top = max(top, score[j, h])
                            total = zero
                            for j in range(n_n):
                                e = math.exp(score[j, h] - top)
                                score[j, h] = e
                                total += e
                            inv = one / total
                            for j in range(n_n):
                                score[j, h] *= inv
                                alpha[k, b, i, j, h] = score[j, h]
                        # o_i = sum_j alpha_ij x_l[j] + b, per head
                        for q in range(hc):
                            o_i[q] = ob_k[q]
                        for j in range(n_n):
                            xl_j = x_l[j]
                            for h in range(n_h):
                                w = score[j, h]
                                for c in range(n_c):
                                    o_i[h * n_c + c] += w * xl_j[h * n_c + c]
                    if use_norm or use_act:
                        inv_std[k, b, i] = epilogue_forward(
                            o_i, norm_w[k], norm_b[k], use_norm, use_act, consts, pre[k, b, i]
                        )

    @njit
    def backward(  # type: ignore[no-untyped-def]
        grad, z, r, in_bias, att, alpha, mask, mask_targets, epilogue, consts, grad_z, grad_params
    ):
        # grad (K, B, N, H C) = dL/dout; back through the epilogue (as in forward), then the
        # attention (a masked target's attention output was constant zero with mask_targets,
        # so its gradient stops there); writes grad_z (K, B, N, W) and grad_params = the
        # gradients of (in_bias (K, W), att (K, H, C), out_bias, norm_w, norm_b (K, H C)).
        zero, one, slope = consts[0], consts[1], consts[2]
        use_norm, use_act, norm_w, norm_b, pre, inv_std = epilogue
        grad_in_bias, grad_att, grad_out_bias, grad_norm_w, grad_norm_b = grad_params
        n_k, n_b, n_n = z.shape[0], z.shape[1], z.shape[2]
        n_h, n_c = att.shape[1], att.shape[2]
        hc = n_h * n_c
        g_i = np.empty(hc, dtype=z.dtype)  # the gradient at one target, through its epilogue
        d_alpha = np.empty((n_n, n_h), dtype=z.dtype)
        per_channel = np.empty(hc, dtype=z.dtype)
        prod = np.empty(hc, dtype=z.dtype)
        g_att = np.empty(hc, dtype=z.dtype)
        x_l = np.empty((n_n, hc), dtype=z.dtype)
        x_r = np.empty((n_n, hc), dtype=z.dtype)
        g_l = np.empty((n_n, hc), dtype=z.dtype)
        g_r = np.empty((n_n, hc), dtype=z.dtype)
        for k in range(n_k):
            a_k = att[k].reshape(hc)
            bias_k = in_bias[k]
            g_att[:] = zero
            gib_k = grad_in_bias[k]
            gob_k = grad_out_bias[k]
            gib_k[:] = zero
            gob_k[:] = zero
            gnw_k = grad_norm_w[k]
            gnb_k = grad_norm_b[k]
            gnw_k[:] = zero
            gnb_k[:] = zero
            for b in range(n_b):
                unpack_sample(z[k, b], bias_k, r, x_l, x_r)
                g_l[:] = zero
                g_r[:] = zero
                for i in range(n_n):
                    g_i[:] = grad[k, b, i]
                    if use_norm or use_act:
                        epilogue_backward(
                            g_i,
                            pre[k, b, i],
                            inv_std[k, b, i],
                            norm_w[k],
                            norm_b[k],
                            use_norm,
                            use_act,
                            consts,
                            gnw_k,
                            gnb_k,
                        )
                    if mask_targets and not mask[b, i]:
                        continue
                    al = alpha[k, b, i]
                    xr_i = x_r[i]
                    gr_i = g_r[i]
                    for q in range(hc):
                        gob_k[q] += g_i[q]
                    # through the messages: dx_l[j] += alpha_ij g_i; dalpha_ij = g_i . x_l[j]
                    for j in range(n_n):
                        xl_j = x_l[j]
                        gl_j = g_l[j]
                        spread_heads(al[j], n_c, per_channel)
                        for q in range(hc):
                            prod[q] = g_i[q] * xl_j[q]
                            gl_j[q] += per_channel[q] * g_i[q]
                        for h in range(n_h):
                            s = zero
                            for c in range(n_c):
                                s += prod[h * n_c + c]
                            d_alpha[j, h] = s
                    # through the softmax: ds_ij = alpha_ij (dalpha_ij - sum_j' alpha_ij' dalpha_ij')
                    for h in range(n_h):
                        t = zero
                        for j in range(n_n):
                            t += al[j, h] * d_alpha[j, h]
                        for j in range(n_n):
                            d_alpha[j, h] = al[j, h] * (d_alpha[j, h] - t)
                    # through the scores: du_ij = ds_ij a LeakyReLU'(u_ij); da += ds_ij LeakyReLU(u_ij)
                    for j in range(n_n):
                        xl_j = x_l[j]
                        gl_j = g_l[j]
                        spread_heads(d_alpha[j], n_c, per_channel)
                        for q in range(hc):
                            u = xr_i[q] + xl_j[q]
                            slope_q = one if u > zero else slope
                            ds = per_channel[q] * slope_q
                            g_att[q] += ds * u
                            du = ds * a_k[q]
                            gr_i[q] += du
                            gl_j[q] += du
                # back into the packed layout (shared weights: x_l and x_r are the same channels)
                gz_b = grad_z[k, b]
                for j in range(n_n):
                    if r == 0:
                        for q in range(hc):
                            gz_b[j, q] = g_l[j, q] + g_r[j, q]
                            gib_k[q] += gz_b[j, q]
                    else:
                        for q in range(hc):
                            gz_b[j, q] = g_l[j, q]
                            gz_b[j, r + q] = g_r[j, q]
                            gib_k[q] += g_l[j, q]
                            gib_k[r + q] += g_r[j, q]
            ga_k = grad_att[k].reshape(hc)
            for q in range(hc):
                ga_k[q] = g_att[q]

    return forward, backward


if NUMBA_AVAILABLE:
    _forward_kernel, _backward_kernel = _define_kernels()


_CONSTS: Dict[Tuple[float, ...], np.ndarray] = {}


def _consts(
    negative_slope: float, dtype: torch.dtype, fill: float, channels: int, eps: float = 0.0, act_slope: float = 0.0
) -> np.ndarray:
    """The kernels' scalar arguments as an array in the tensors' dtype (cached: read-only)."""
    key = (negative_slope, float(dtype == torch.float32), fill, channels, eps, act_slope)
    consts = _CONSTS.get(key)
    if consts is None:
        values = [0.0, 1.0, negative_slope, fill, eps, act_slope, 1.0 / channels]
        consts = _CONSTS[key] = np.array(values, dtype=np.float32 if dtype == torch.float32 else np.float64)
    return consts


def _prepared(t: Optional[Tensor], shape: Tuple[int, ...], dtype: torch.dtype) -> Tensor:
    """``t`` detached as a contiguous ``shape`` tensor of ``dtype`` (zeros for ``None``), with no
    conversion call where it already is one (the common case)."""
    if t is None:
        return torch.zeros(shape, dtype=dtype)
    t = t.detach()
    if t.dtype != dtype:
        t = t.to(dtype)
    if t.shape != shape:
        t = t.reshape(shape)
    return t if t.is_contiguous() else t.contiguous()


class GATv2AttentionKernel(torch.autograd.Function):
    r"""GATv2 attention on packed projections with the numba kernels, forward and backward,
    optionally followed by LayerNorm and LeakyReLU (the *epilogue*):

    .. math::

        o_i = m_i^{t} \Big(\textstyle\sum_j \operatorname{softmax}_j\big(a^\top
            \operatorname{LeakyReLU}(x^r_i + x^l_j)\big)\, x^l_j + b\Big), \qquad
        [x^l \,|\, x^r] = z + b_z, \qquad
        \text{out}_i = \sigma\big(\operatorname{LN}(o_i)\big)

    per head, masked sources sending nothing (see the module docstring for ``z``'s layout);
    :math:`m_i^{t}` is the mask of the targets with ``mask_targets`` (padded nodes' attention
    outputs are zero), else 1; ``LN`` (weights ``norm_weight``, ``norm_bias``) and the
    LeakyReLU :math:`\sigma` (slope ``activation_slope``) are each left out when ``None``.

    Arguments of ``apply``, in order: ``z (K, B, N, W)`` (the projections without their
    bias), ``r`` (offset of :math:`x^r` in ``W``), ``z_bias (K, W)``, ``att (K, H, C)``,
    ``out_bias (K, H C)``, ``mask (B, N)`` bool, ``mask_targets``, ``negative_slope``,
    ``fill`` (score of masked sources), ``norm_weight (K, H C)``, ``norm_bias (K, H C)``,
    ``norm_eps``, ``activation_slope``; every tensor after ``z`` and ``att`` may be ``None``
    (zero biases, all nodes real, no LayerNorm).  Returns ``(K, B, N, H C)``.  Not twice
    differentiable.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any,
        z: Tensor,
        r: int,
        z_bias: Optional[Tensor],
        att: Tensor,
        out_bias: Optional[Tensor],
        mask: Optional[Tensor],
        mask_targets: bool,
        negative_slope: float,
        fill: float,
        norm_weight: Optional[Tensor] = None,
        norm_bias: Optional[Tensor] = None,
        norm_eps: float = 1e-5,
        activation_slope: Optional[float] = None,
    ) -> Tensor:
        k, batch, n, width = z.shape
        heads, channels = att.shape[1], att.shape[2]
        hc = heads * channels
        if (r, width) not in ((0, hc), (hc, 2 * hc)) or att.shape[0] != k:
            raise ValueError(
                f"z (K, B, N, W) = {tuple(z.shape)} with r = {r} does not fit att (K, H, C) = {tuple(att.shape)}: "
                "expected W = H C with r = 0 (shared weights) or W = 2 H C with r = H C, and the same K"
            )
        if (norm_weight is None) != (norm_bias is None):
            raise ValueError("norm_weight and norm_bias go together: pass both (LayerNorm) or neither")
        dtype = z.dtype
        ctx.dtypes = [None if t is None else t.dtype for t in (z_bias, att, out_bias, norm_weight, norm_bias)]
        z = _prepared(z, (k, batch, n, width), dtype)
        tensors = [
            _prepared(z_bias, (k, width), dtype),
            _prepared(att, (k, heads, channels), dtype),
            _prepared(out_bias, (k, hc), dtype),
            _prepared(norm_weight, (k, hc), dtype),
            _prepared(norm_bias, (k, hc), dtype),
        ]
        if mask is None:
            mask_ = torch.ones(batch, n, dtype=torch.bool)
        else:
            mask_ = _prepared(mask if mask.device.type == "cpu" else mask.cpu(), (batch, n), torch.bool)
        use_norm, use_act = norm_weight is not None, activation_slope is not None
        kept = (k, batch, n) if use_norm or use_act else (1, 1, 1)  # what the epilogue keeps
        out = torch.empty(k, batch, n, hc, dtype=dtype)
        alpha = torch.empty(k, batch, n, n, heads, dtype=dtype)
        pre = torch.empty(*kept, hc, dtype=dtype)
        inv_std = torch.empty(kept, dtype=dtype)
        consts = _consts(negative_slope, dtype, fill, hc, norm_eps, activation_slope or 0.0)
        z_bias_, att_, out_bias_, norm_w, norm_b = tensors
        _forward_kernel(
            z.numpy(),
            int(r),
            z_bias_.numpy(),
            att_.numpy(),
            out_bias_.numpy(),
            mask_.numpy(),
            bool(mask_targets),
            (use_norm, use_act, norm_w.numpy(), norm_b.numpy(), pre.numpy(), inv_std.numpy()),
            consts,
            out.numpy(),
            alpha.numpy(),
        )
        ctx.save_for_backward(z, z_bias_, att_, norm_w, norm_b, alpha, mask_, pre, inv_std)
        ctx.flags = (int(r), bool(mask_targets), use_norm, use_act)
        ctx.consts = consts
        return out

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> Tuple[Optional[Tensor], ...]:  # type: ignore[override]
        z, z_bias, att, norm_w, norm_b, alpha, mask, pre, inv_std = ctx.saved_tensors
        r, mask_targets, use_norm, use_act = ctx.flags
        grad_out = _prepared(grad_out, tuple(alpha.shape[:3]) + (att.shape[1] * att.shape[2],), z.dtype)
        grad_z = torch.empty_like(z)
        # z_bias, att, out_bias, norm_weight, norm_bias
        grads = [torch.empty_like(z_bias), torch.empty_like(att), *(torch.empty_like(norm_w) for _ in range(3))]
        _backward_kernel(
            grad_out.numpy(),
            z.numpy(),
            r,
            z_bias.numpy(),
            att.numpy(),
            alpha.numpy(),
            mask.numpy(),
            mask_targets,
            (use_norm, use_act, norm_w.numpy(), norm_b.numpy(), pre.numpy(), inv_std.numpy()),
            ctx.consts,
            grad_z.numpy(),
            tuple(g.numpy() for g in grads),
        )
        grad_z_bias, grad_att, grad_out_bias, grad_norm_w, grad_norm_b = (
            g.to(dtype) if dtype is not None and ctx.needs_input_grad[index] else None
            for g, dtype, index in zip(grads, ctx.dtypes, (2, 3, 4, 9, 10))
        )
        return (grad_z, None, grad_z_bias, grad_att, grad_out_bias, None, None, None, None) + (
            grad_norm_w,
            grad_norm_b,
            None,
            None,
        )
