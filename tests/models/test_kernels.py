"""The numba kernels of the GATv2 attention: equal to the PyTorch implementation, exact
gradients, and the kernel selection."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from stable_baselines3 import SAC

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import DenseGATv2Conv, DenseGraphNetwork, kernels
from sb3_blocks.models.gatv2 import _GATv2Attention
from sb3_blocks.models.layers import MASK_FILL
from tests.models.helpers import _her_model, _observations, _permute_blocks, _policy

pytest.importorskip("numba")


@pytest.fixture
def kernel_calls(monkeypatch):
    """Counts the numba forward kernel's calls (so that a "numba" run is known to use it)."""
    calls = []
    forward = kernels._forward_kernel

    def counting(*args):
        calls.append(args[0].shape)
        return forward(*args)

    monkeypatch.setattr(kernels, "_forward_kernel", counting)
    return calls


def _mask(batch: int, n: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    mask = torch.rand(batch, n, generator=gen) < 0.7
    mask[:, 0] = True
    mask[-1] = False  # one sample without any real node
    return mask


def _torch_reference(z, offset, z_bias, att, out_bias, mask, mask_targets, slope):
    """The same computation in PyTorch ops: biases added, the PyTorch attention core, masking."""
    hc = att.shape[1] * att.shape[2]
    z = z + z_bias[:, None, None, :]
    out = _GATv2Attention.apply(z[..., :hc], z[..., offset : offset + hc], att, mask, slope)
    out = out + out_bias[:, None, None, :]
    return out * mask[None, :, :, None] if mask_targets else out


@pytest.mark.parametrize("mask_targets", [False, True])
@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("k, batch, n, heads, channels", [(1, 5, 2, 1, 8), (2, 7, 3, 4, 16), (3, 4, 6, 2, 5)])
def test_kernel_equals_the_torch_attention_forward_and_backward(mask_targets, shared, k, batch, n, heads, channels):
    torch.manual_seed(0)
    hc = heads * channels
    offset = 0 if shared else hc
    z = torch.randn(k, batch, n, hc if shared else 2 * hc, requires_grad=True)
    z_bias = torch.randn(k, z.shape[-1], requires_grad=True)
    att = torch.randn(k, heads, channels, requires_grad=True)
    out_bias = torch.randn(k, hc, requires_grad=True)
    mask = _mask(batch, n, seed=1)
    target = torch.randn(k, batch, n, hc)
    inputs = (z, z_bias, att, out_bias)
    out = kernels.GATv2AttentionKernel.apply(z, offset, z_bias, att, out_bias, mask, mask_targets, 0.2, MASK_FILL)
    grads = torch.autograd.grad((out * target).sum(), inputs)
    ref = _torch_reference(z, offset, z_bias, att, out_bias, mask, mask_targets, 0.2)
    ref_grads = torch.autograd.grad((ref * target).sum(), inputs)
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
    for got, expected in zip(grads, ref_grads):
        torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-4)
    assert torch.isfinite(out).all()
    if mask_targets:
        assert torch.count_nonzero(out[:, ~mask]) == 0  # padded nodes output zeros


def test_kernel_without_biases_and_mask_is_the_attention_core():
    torch.manual_seed(4)
    z = torch.randn(2, 3, 4, 16)
    att = torch.randn(2, 2, 4)
    out = kernels.GATv2AttentionKernel.apply(z, 8, None, att, None, None, True, 0.2, MASK_FILL)
    torch.testing.assert_close(out, _GATv2Attention.apply(z[..., :8], z[..., 8:], att, None, 0.2))


def test_kernel_gradients_are_exact():
    torch.manual_seed(1)
    k, batch, n, heads, channels = 2, 3, 4, 2, 3
    hc = heads * channels
    z = torch.randn(k, batch, n, 2 * hc, dtype=torch.double, requires_grad=True)
    z_bias = torch.randn(k, 2 * hc, dtype=torch.double, requires_grad=True)
    att = torch.randn(k, heads, channels, dtype=torch.double, requires_grad=True)
    out_bias = torch.randn(k, hc, dtype=torch.double, requires_grad=True)
    mask = _mask(batch + 1, n, seed=2)[:-1]  # every sample with a real node (no 0/0 ties)
    z_shared = z[..., :hc].detach().clone().requires_grad_()

    def separate(z_, zb_, a_, ob_):
        return kernels.GATv2AttentionKernel.apply(z_, hc, zb_, a_, ob_, mask, True, 0.2, MASK_FILL)

    def shared(z_, a_):
        return kernels.GATv2AttentionKernel.apply(z_, 0, None, a_, None, None, False, 0.1, MASK_FILL)

    assert torch.autograd.gradcheck(separate, (z, z_bias, att, out_bias))
    assert torch.autograd.gradcheck(shared, (z_shared, att))


def _on_both_paths(module, x, mask, target):
    """``{"numba" | "torch": (output, {parameter name: gradient of (output * target).sum()})}``."""
    results = {}
    for name in ("numba", "torch"):
        module.zero_grad()
        with kernels.use_attention_kernel(name):
            out = module(x, mask)
        (out * target).sum().backward()
        results[name] = (out.detach(), {p_name: p.grad.clone() for p_name, p in module.named_parameters()})
    return results


@pytest.mark.parametrize("share_weights", [False, True])
def test_layer_outputs_and_parameter_gradients_match_across_kernels(share_weights, kernel_calls):
    torch.manual_seed(2)
    conv = DenseGATv2Conv(8, 4, heads=2, share_weights=share_weights, n_ensemble=2)
    x = torch.randn(6, 3, 8)
    mask = _mask(6, 3, seed=3)
    target = torch.randn(2, 6, 3, 8)
    results = _on_both_paths(conv, x, mask, target)
    assert len(kernel_calls) == 1  # numba ran once, torch not at all
    torch.testing.assert_close(results["numba"][0], results["torch"][0], rtol=1e-5, atol=1e-6)
    for p_name, grad in results["torch"][1].items():
        torch.testing.assert_close(results["numba"][1][p_name], grad, rtol=1e-4, atol=1e-5, msg=p_name)
    assert torch.count_nonzero(results["numba"][0][:, -1]) == 0  # the sample without nodes outputs zeros


def test_policy_outputs_match_across_kernels_and_stay_permutation_invariant(kernel_calls):
    torch.manual_seed(3)
    env = FetchBlockConstructionEnv(n_blocks=3, reward_type="Incremental", case="Singletower", stack_only=True)
    policy = _policy(env)
    obs = _observations(env, n=4)
    actions = torch.rand(4, 4) * 2 - 1
    outputs = {}
    for name in ("numba", "torch"):
        with kernels.use_attention_kernel(name), torch.no_grad():
            act = policy.actor(obs, deterministic=True)
            q_values = torch.cat(policy.critic(obs, actions), dim=1)
            q_shuffled = torch.cat(policy.critic(_permute_blocks(obs, torch.tensor([2, 0, 1])), actions), dim=1)
        outputs[name] = (act, q_values)
        assert len(kernel_calls) == 9  # 3 rounds each of the actor, the critics, the shuffled critics
        torch.testing.assert_close(q_shuffled, q_values, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(outputs["numba"][0], outputs["torch"][0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(outputs["numba"][1], outputs["torch"][1], rtol=1e-5, atol=1e-5)


def test_kernel_selection():
    z = torch.zeros(1, 2, 3, 8)
    assert kernels.attention_kernel() == "auto"
    assert kernels.uses_numba(z)
    with kernels.use_attention_kernel("torch"):
        assert kernels.attention_kernel() == "torch"
        assert not kernels.uses_numba(z)
    assert kernels.attention_kernel() == "auto"
    assert not kernels.uses_numba(z.to(torch.bfloat16))  # only float32 / float64
    with pytest.raises(ValueError, match="unknown attention kernel 'cuda'.*valid values: auto, numba, torch"):
        kernels.set_attention_kernel("cuda")
    assert kernels.attention_kernel() == "auto"  # a refused name changes nothing


def test_numba_kernel_without_numba_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(kernels, "NUMBA_AVAILABLE", False)
    with pytest.raises(ValueError, match=r'needs numba: pip install "sb3-blocks\[fast\]"'):
        kernels.set_attention_kernel("numba")
    assert not kernels.uses_numba(torch.zeros(1, 2, 3, 8))  # "auto" falls back to PyTorch


def test_kernel_refuses_a_layout_that_does_not_fit():
    with pytest.raises(ValueError, match=r"expected W = H C with r = 0 .* or W = 2 H C with r = H C"):
        kernels.GATv2AttentionKernel.apply(
            torch.zeros(1, 2, 3, 24), 16, None, torch.zeros(1, 2, 4), None, None, True, 0.2, MASK_FILL
        )


def test_captured_attention_weights_match_across_kernels():
    torch.manual_seed(5)
    conv = DenseGATv2Conv(8, 4, heads=2, n_ensemble=2)
    conv.capture_attention = True
    x, mask = torch.randn(4, 3, 8), _mask(4, 3, seed=4)
    weights = {}
    for name in ("numba", "torch"):
        with kernels.use_attention_kernel(name):
            conv(x, mask)
        weights[name] = conv.attention
    assert weights["numba"].shape == (2, 4, 3, 3, 2)
    torch.testing.assert_close(weights["numba"], weights["torch"])
    torch.testing.assert_close(weights["numba"][:, :-1].sum(dim=3), torch.ones(2, 3, 3, 2))  # rows sum to 1


@pytest.mark.parametrize("use_norm, act_slope", [(True, 0.01), (True, None), (False, 0.3)])
def test_kernel_epilogue_gradients_are_exact(use_norm, act_slope):
    torch.manual_seed(6)
    k, batch, n, heads, channels = 2, 3, 3, 2, 3
    hc = heads * channels
    mask = _mask(batch + 1, n, seed=5)  # the last sample has no real node
    z = torch.randn(k, batch + 1, n, 2 * hc, dtype=torch.double, requires_grad=True)
    att = torch.randn(k, heads, channels, dtype=torch.double, requires_grad=True)
    norm_w = torch.randn(k, hc, dtype=torch.double, requires_grad=True)
    norm_b = torch.randn(k, hc, dtype=torch.double, requires_grad=True)

    def fused(z_, a_, w_=None, b_=None):
        return kernels.GATv2AttentionKernel.apply(
            z_, hc, None, a_, None, mask, True, 0.2, MASK_FILL, w_, b_, 1e-5, act_slope
        )

    assert torch.autograd.gradcheck(fused, (z, att, norm_w, norm_b) if use_norm else (z, att))


@pytest.mark.parametrize("activation", [torch.nn.LeakyReLU, torch.nn.Tanh])
@pytest.mark.parametrize("layer_norm", [True, False])
def test_network_with_fused_epilogue_matches_the_torch_path(layer_norm, activation, kernel_calls):
    torch.manual_seed(7)
    net = DenseGraphNetwork(
        12, embed_dim=16, n_rounds=2, heads=4, layer_norm=layer_norm, activation_fn=activation, n_ensemble=2
    )
    with torch.no_grad():  # non-trivial LayerNorm affine and biases
        for name, param in net.named_parameters():
            if "norms" in name or name.endswith("bias"):
                param.normal_()
    x, mask = torch.randn(5, 3, 12), _mask(5, 3, seed=6)
    target = torch.randn(2, 5, 16)
    results = _on_both_paths(net, x, mask, target)
    assert len(kernel_calls) == 2  # one fused call per round, numba only
    torch.testing.assert_close(results["numba"][0], results["torch"][0], rtol=1e-5, atol=1e-5)
    for p_name, grad in results["torch"][1].items():
        torch.testing.assert_close(results["numba"][1][p_name], grad, rtol=1e-4, atol=1e-5, msg=p_name)


def test_without_numba_the_package_runs_on_pytorch_ops():
    code = (
        "import sys; sys.modules['numba'] = None\n"  # makes `import numba` fail
        "import torch\n"
        "from sb3_blocks.models import DenseGraphNetwork, kernels\n"
        "assert not kernels.NUMBA_AVAILABLE and kernels.attention_kernel() == 'auto'\n"
        "net = DenseGraphNetwork(6, embed_dim=8, n_rounds=1, heads=2)\n"
        "net(torch.randn(2, 3, 6)).sum().backward()\n"
        "assert not kernels.uses_numba(torch.zeros(1))\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]
    env = dict(os.environ, SB3_BLOCKS_ATTENTION_KERNEL="numba")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode != 0 and 'needs numba: pip install "sb3-blocks[fast]"' in done.stderr
    env = dict(os.environ, SB3_BLOCKS_ATTENTION_KERNEL="cuda")
    done = subprocess.run([sys.executable, "-c", "import sb3_blocks.models"], capture_output=True, text=True, env=env)
    assert done.returncode != 0
    assert "unknown attention kernel 'cuda' (environment variable SB3_BLOCKS_ATTENTION_KERNEL)" in done.stderr


def test_a_model_trained_with_the_kernels_loads_and_acts_the_same_on_pytorch_ops(tmp_path, kernel_calls):
    model = _her_model()  # 2 blocks: the kernels run
    model.learn(120)
    assert kernel_calls  # training used them
    model.save(tmp_path / "graph_sac.zip")
    with kernels.use_attention_kernel("torch"):
        loaded = SAC.load(tmp_path / "graph_sac.zip", env=model.get_env(), device="cpu")
        env = FetchBlockConstructionEnv(n_blocks=2)
        for seed in range(3):
            obs, _ = env.reset(seed=seed)
            with kernels.use_attention_kernel("auto"):
                expected, _ = model.predict(obs, deterministic=True)
            actual, _ = loaded.predict(obs, deterministic=True)
            np.testing.assert_allclose(actual, expected, rtol=1e-5, atol=1e-5)
