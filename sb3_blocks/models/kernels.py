r"""Fused CPU kernels for the GATv2 attention core, compiled with numba.

On CPU, eager PyTorch computes GATv2's attention (:func:`~sb3_blocks.models.extractors.gatv2_attention`)
as a dozen passes over a ``(K, B, N, N, H C)`` pair tensor, forward and backward; that
memory traffic was half of a SAC gradient step at ``N = 3`` (``BENCHMARKS.md``).  The two
kernels here loop over the pairs ``(i, j)`` of each sample once and never build the pair
tensor: the forward keeps only the ``(K, B, N, N, H)`` attention weights, the backward
recomputes :math:`u_{ij} = x^r_i + x^l_j` from the node projections.  In
:class:`~sb3_blocks.models.extractors.DenseGATv2Conv` they also add the projection bias,
the output bias and the mask of the target nodes, which are separate passes otherwise.

They are used when numba is installed (``pip install "sb3-blocks[fast]"``), the tensors
are on the CPU and float32 or float64, and the selected kernel (:func:`set_attention_kernel`,
:func:`use_attention_kernel`, or the ``SB3_BLOCKS_ATTENTION_KERNEL`` environment variable)
is ``"auto"`` (default) or ``"numba"``.  Otherwise, and under ``torch.compile``, the
PyTorch implementation runs; both give the same values to float rounding
(``tests/models/test_kernels.py``).  The selection is an implementation choice of this
process, not part of a model: saved models do not record it.  The kernels are
single-threaded whatever ``torch.get_num_threads()`` says.  numba compiles them at their
first call in float32 (~3 s; float64 separately) and caches the result on disk next to
this module (or in numba's user cache when that is read-only), so later processes load
them in ~0.2 s.

Layout of the node projections: one contiguous ``z (K, B, N, W)`` whose channels
``[0, HC)`` are :math:`x^l` and ``[r, r + HC)`` are :math:`x^r` (``r = HC``, ``W = 2 HC``
for separate weights; ``r = 0``, ``W = HC`` for shared weights), as
:class:`~sb3_blocks.models.extractors.DenseGATv2Conv`'s one ``[W_l | W_r]`` matmul makes it.
"""

from __future__ import annotations

import contextlib
import math
import os
from typing import Any, Iterator, Optional, Tuple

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
    """Whether the attention on node projections ``z`` runs the numba kernels."""
    return (
        _selected != "torch"
        and NUMBA_AVAILABLE
        and z.device.type == "cpu"
        and z.dtype in (torch.float32, torch.float64)
        and not torch.compiler.is_compiling()
    )


def _define_kernels() -> Tuple[Any, Any]:
    njit = _njit(cache=True, fastmath=True, boundscheck=False, nogil=True)

    @njit
    def unpack_sample(z_b, bias, r, x_l, x_r):  # type: ignore[no-untyped-def]
        # one sample's packed rows z_b (N, W) plus their bias, as contiguous x_l and x_r (N, H C)
        for j in range(x_l.shape[0]):
            for q in range(x_l.shape[1]):
                x_l[j, q] = z_b[j, q] + bias[q]
                x_r[j, q] = z_b[j, r + q] + bias[r + q]

    @njit
    def spread_heads(per_head, n_c, out):  # type: ignore[no-untyped-def]
        # out[h C + c] = per_head[h]: a per-head value on each channel of its head
        for h in range(per_head.shape[0]):
            for c in range(n_c):
                out[h * n_c + c] = per_head[h]

    @njit
    def forward(z, r, in_bias, att, out_bias, mask, mask_targets, consts, out, alpha):  # type: ignore[no-untyped-def]
        # z (K, B, N, W) without its bias in_bias (K, W); att (K, H, C); out_bias (K, H C);
        # mask (B, N) bool; mask_targets: zero the outputs of padded nodes; consts
        # [0, 1, slope, fill] in z's dtype; out (K, B, N, H C) and alpha (K, B, N, N, H) are written.
        zero, one, slope, fill = consts[0], consts[1], consts[2], consts[3]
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
                    xr_i = x_r[i]
                    o_i = out[k, b, i]
                    if mask_targets and not mask[b, i]:
                        for q in range(hc):
                            o_i[q] = zero
                        for j in range(n_n):
                            for h in range(n_h):
                                alpha[k, b, i, j, h] = zero
                        continue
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

    @njit
    def backward(  # type: ignore[no-untyped-def]
        grad, z, r, in_bias, att, alpha, mask, mask_targets, consts, grad_z, grad_in_bias, grad_att, grad_out_bias
    ):
        # grad (K, B, N, H C) = dL/do (a masked target's output was constant zero with
        # mask_targets, so its gradient is dropped); writes grad_z (K, B, N, W),
        # grad_in_bias (K, W), grad_att (K, H, C) and grad_out_bias (K, H C).
        zero, one, slope = consts[0], consts[1], consts[2]
        n_k, n_b, n_n = z.shape[0], z.shape[1], z.shape[2]
        n_h, n_c = att.shape[1], att.shape[2]
        hc = n_h * n_c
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
            for b in range(n_b):
                unpack_sample(z[k, b], bias_k, r, x_l, x_r)
                g_l[:] = zero
                g_r[:] = zero
                for i in range(n_n):
                    if mask_targets and not mask[b, i]:
                        continue
                    al = alpha[k, b, i]
                    g_i = grad[k, b, i]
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


def _consts(negative_slope: float, dtype: torch.dtype, fill: float) -> np.ndarray:
    return np.array([0.0, 1.0, negative_slope, fill], dtype=np.float32 if dtype == torch.float32 else np.float64)


class GATv2AttentionKernel(torch.autograd.Function):
    r"""GATv2 attention on packed projections with the numba kernels, forward and backward:

    .. math::

        o_i = m_i^{t} \Big(\textstyle\sum_j \operatorname{softmax}_j\big(a^\top
            \operatorname{LeakyReLU}(x^r_i + x^l_j)\big)\, x^l_j + b\Big), \qquad
        [x^l \,|\, x^r] = z + b_z

    per head, masked sources sending nothing (see the module docstring for ``z``'s layout);
    :math:`m_i^{t}` is the mask of the targets with ``mask_targets`` (padded nodes output
    zeros), else 1.

    Arguments of ``apply``: ``z (K, B, N, W)`` (the projections without their bias),
    ``r`` (offset of :math:`x^r` in ``W``), ``z_bias (K, W)`` or ``None`` (zero),
    ``att (K, H, C)``, ``out_bias (K, H C)`` or ``None`` (zero), ``mask (B, N)`` bool or
    ``None`` (all real), ``mask_targets``, ``negative_slope``, ``fill`` (score of masked
    sources).  Returns ``(K, B, N, H C)``.  Not twice differentiable.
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
    ) -> Tensor:
        k, batch, n, width = z.shape
        heads, channels = att.shape[1], att.shape[2]
        hc = heads * channels
        if (r, width) not in ((0, hc), (hc, 2 * hc)) or att.shape[0] != k:
            raise ValueError(
                f"z (K, B, N, W) = {tuple(z.shape)} with r = {r} does not fit att (K, H, C) = {tuple(att.shape)}: "
                "expected W = H C with r = 0 (shared weights) or W = 2 H C with r = H C, and the same K"
            )
        dtype = z.dtype
        ctx.dtypes = [t.dtype if t is not None else None for t in (z_bias, att, out_bias)]
        z = z.detach().contiguous()
        z_bias_ = torch.zeros(k, width, dtype=dtype) if z_bias is None else z_bias.detach().to(dtype).contiguous()
        att_ = att.detach().to(dtype).contiguous()
        out_bias_ = torch.zeros(k, hc, dtype=dtype) if out_bias is None else out_bias.detach().to(dtype).contiguous()
        mask_ = torch.ones(batch, n, dtype=torch.bool) if mask is None else mask.detach().to("cpu", torch.bool)
        mask_ = mask_.contiguous()
        out = torch.empty(k, batch, n, hc, dtype=dtype)
        alpha = torch.empty(k, batch, n, n, heads, dtype=dtype)
        consts = _consts(negative_slope, dtype, fill)
        _forward_kernel(
            z.numpy(),
            int(r),
            z_bias_.numpy(),
            att_.numpy(),
            out_bias_.numpy(),
            mask_.numpy(),
            bool(mask_targets),
            consts,
            out.numpy(),
            alpha.numpy(),
        )
        ctx.save_for_backward(z, z_bias_, att_, alpha, mask_)
        ctx.r = int(r)
        ctx.mask_targets = bool(mask_targets)
        ctx.consts = consts
        return out

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> Tuple[Optional[Tensor], ...]:  # type: ignore[override]
        z, z_bias, att, alpha, mask = ctx.saved_tensors
        grad_out = grad_out.detach().to(z.dtype).contiguous()
        grad_z = torch.empty_like(z)
        grad_out_bias = torch.empty(att.shape[0], grad_out.shape[-1], dtype=z.dtype)
        grads = [torch.empty_like(z_bias), torch.empty_like(att), grad_out_bias]
        _backward_kernel(
            grad_out.numpy(),
            z.numpy(),
            ctx.r,
            z_bias.numpy(),
            att.numpy(),
            alpha.numpy(),
            mask.numpy(),
            ctx.mask_targets,
            ctx.consts,
            grad_z.numpy(),
            *(g.numpy() for g in grads),
        )
        grad_z_bias, grad_att, grad_bias = (
            g.to(dtype) if dtype is not None and ctx.needs_input_grad[index] else None
            for g, dtype, index in zip(grads, ctx.dtypes, (2, 3, 4))
        )
        return grad_z, None, grad_z_bias, grad_att, grad_bias, None, None, None, None
