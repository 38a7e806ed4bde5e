"""Block graph construction and the dense layers against torch-geometric."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch_geometric.nn import GATv2Conv, aggr

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import (
    BlockGraph,
    DenseGATv2Conv,
    DenseGraphNetwork,
    DensePooling,
    PyGGraphNetwork,
    RunningNormalizer,
    batched_edge_index,
    block_slots,
    complete_edge_index,
    kernels,
)
from sb3_blocks.models.gatv2 import _gatv2_attention_autograd, _GATv2Attention, gatv2_attention
from sb3_blocks.models.layers import MASK_FILL

torch.set_num_threads(1)


def _obs_tensors(obs):
    return {key: torch.as_tensor(np.asarray(value), dtype=torch.float32)[None] for key, value in obs.items()}


def _random_mask(batch: int, n: int, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    mask = torch.rand(batch, n, generator=generator) > 0.4
    mask[:, 0] = True  # at least one real block per sample
    return mask


# ---------------------------------------------------------------------------- spaces
def test_block_slots_unpadded_and_padded():
    assert block_slots(FetchBlockConstructionEnv(n_blocks=3).observation_space) == (3, False)
    assert block_slots(FetchBlockConstructionEnv(n_blocks=2, max_blocks=4).observation_space) == (4, True)


def test_block_slots_rejects_other_spaces():
    with pytest.raises(ValueError, match="observation, achieved_goal, desired_goal"):
        block_slots(spaces.Box(-1, 1, (55,)))
    with pytest.raises(ValueError, match="missing \\['desired_goal'\\]"):
        block_slots(spaces.Dict({"observation": spaces.Box(-1, 1, (25,)), "achieved_goal": spaces.Box(-1, 1, (6,))}))
    bad = spaces.Dict(
        {
            "observation": spaces.Box(-1, 1, (26,)),
            "achieved_goal": spaces.Box(-1, 1, (6,)),
            "desired_goal": spaces.Box(-1, 1, (6,)),
        }
    )
    with pytest.raises(ValueError, match="10 \\+ 15 M"):
        block_slots(bad)
    bad_goal = spaces.Dict(
        {
            "observation": spaces.Box(-1, 1, (40,)),
            "achieved_goal": spaces.Box(-1, 1, (9,)),
            "desired_goal": spaces.Box(-1, 1, (6,)),
        }
    )
    with pytest.raises(ValueError, match="desired_goal has 6 entries"):
        block_slots(bad_goal)


# ---------------------------------------------------------------------------- nodes
def test_nodes_hold_robot_block_and_goal_and_drop_the_gripper_slot():
    env = FetchBlockConstructionEnv(n_blocks=3)
    obs, _ = env.reset(seed=1)
    graph = BlockGraph(env.observation_space)
    nodes, mask = graph(_obs_tensors(obs))
    assert nodes.shape == (1, 3, 28) and mask is None
    for i in range(3):
        expected = np.concatenate(
            [
                obs["observation"][:10],
                obs["observation"][10 + 15 * i : 25 + 15 * i],
                obs["desired_goal"][3 * i : 3 * i + 3],
            ]
        )
        np.testing.assert_allclose(nodes[0, i].numpy(), expected, rtol=1e-6, atol=1e-6)
    # The gripper slot of desired_goal (HER relabels it) never reaches the nodes.
    changed = _obs_tensors(obs)
    changed["desired_goal"][0, -3:] = 123.0
    assert torch.equal(graph(changed)[0], nodes)


def test_nodes_with_action_and_mask():
    env = FetchBlockConstructionEnv(n_blocks=2, max_blocks=4)
    obs, _ = env.reset(seed=0)
    graph = BlockGraph(env.observation_space, action_dim=4)
    action = torch.tensor([[0.1, -0.2, 0.3, -0.4]])
    nodes, mask = graph(_obs_tensors(obs), action)
    assert nodes.shape == (1, 4, 32)
    assert mask.tolist() == [[True, True, False, False]]
    assert torch.equal(nodes[0, :, 28:], action.expand(4, 4))
    with pytest.raises(ValueError, match="expected an action"):
        graph(_obs_tensors(obs))


# ---------------------------------------------------------------------------- edges
# ---------------------------------------------------------------------------- normalisation
def test_running_normalizer_statistics_equal_those_of_all_rows_seen():
    rng = np.random.default_rng(0)
    norm = RunningNormalizer(3, eps=1e-6, clip=100.0)
    x = torch.as_tensor(rng.normal([1.3, 0.75, 0.4], [0.1, 0.2, 0.001], (50, 3)), dtype=torch.float32)
    norm.eval()
    torch.testing.assert_close(norm(x), x, rtol=0, atol=0)  # identity before any statistics
    norm.train()
    rows = [rng.normal([1.3, 0.75, 0.4], [0.1, 0.2, 0.001], (k, 3)) for k in (7, 1, 40, 13)]
    for batch in rows:
        norm(torch.as_tensor(batch))
    seen = np.concatenate(rows)
    assert norm.running_count.item() == len(seen)
    np.testing.assert_allclose(norm.running_mean.numpy(), seen.mean(0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(norm.running_var.numpy(), seen.var(0), rtol=1e-10, atol=0)
    norm.eval()
    before = norm.running_mean.clone()
    y = norm(x)
    assert torch.equal(norm.running_mean, before), "evaluation mode must not update the statistics"
    expected = (x.double() - torch.from_numpy(seen.mean(0))) / torch.from_numpy(np.sqrt(seen.var(0)))
    torch.testing.assert_close(y, expected.float(), rtol=0, atol=1e-4)  # float32 inputs


def test_running_normalizer_floor_and_clip():
    norm = RunningNormalizer(2, eps=0.01, clip=5.0)
    norm(torch.tensor([[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]]))  # constant channels: std 0
    norm.eval()
    out = norm(torch.tensor([[0.02, 2.0], [-0.001, 1.0]]))
    torch.testing.assert_close(out, torch.tensor([[2.0, 5.0], [-0.1, 0.0]]))  # / 0.01, then clipped
    with pytest.raises(ValueError, match="eps > 0"):
        RunningNormalizer(2, eps=0.0)
    norm.reset_parameters()
    assert norm.running_count.item() == 0 and torch.equal(norm.running_var, torch.ones(2, dtype=torch.float64))


def test_normalized_nodes_share_statistics_and_ignore_padding():
    padded_env = FetchBlockConstructionEnv(n_blocks=2, max_blocks=4)
    plain_env = FetchBlockConstructionEnv(n_blocks=2)
    obs_padded, obs_plain = [], []
    for seed in range(3):
        obs_padded.append(_obs_tensors(padded_env.reset(seed=seed)[0]))
        obs_plain.append(_obs_tensors(plain_env.reset(seed=seed)[0]))
    padded = {k: torch.cat([o[k] for o in obs_padded]) for k in obs_padded[0]}
    plain = {k: torch.cat([o[k] for o in obs_plain]) for k in obs_plain[0]}
    graph_padded = BlockGraph(padded_env.observation_space, action_dim=4, normalize=True)
    graph_plain = BlockGraph(plain_env.observation_space, action_dim=4, normalize=True)
    actions = torch.rand(3, 4) * 2 - 1
    nodes_padded, mask = graph_padded(padded, actions)
    nodes_plain, _ = graph_plain(plain, actions)
    # One set of 28 statistics over the 6 real nodes; padded slots update nothing.
    assert graph_padded.normalizer.running_count.item() == graph_plain.normalizer.running_count.item() == 6
    torch.testing.assert_close(graph_padded.normalizer.running_mean, graph_plain.normalizer.running_mean)
    torch.testing.assert_close(nodes_padded[mask], nodes_plain.reshape(6, -1))
    raw, _ = BlockGraph(plain_env.observation_space, action_dim=4)(plain, actions)
    torch.testing.assert_close(nodes_plain[..., 28:], raw[..., 28:], rtol=0, atol=0)  # the action is untouched
    real = nodes_plain[..., :28].reshape(6, 28)
    varying = raw[..., :28].reshape(6, 28).std(0) > 0.05  # channels whose std is above the floor
    torch.testing.assert_close(real.mean(0), torch.zeros(28), rtol=0, atol=1e-5)
    torch.testing.assert_close(
        real[:, varying].std(0, unbiased=False), torch.ones(int(varying.sum())), rtol=0, atol=1e-4
    )
    assert "normalizer" not in dict(BlockGraph(plain_env.observation_space).named_children())


def test_complete_edge_index_is_cached_and_complete():
    edges = complete_edge_index(3, 2)
    assert edges is complete_edge_index(3, 2)
    pairs = set(map(tuple, edges.t().tolist()))
    expected = {(j + 3 * g, i + 3 * g) for g in range(2) for i in range(3) for j in range(3)}
    assert pairs == expected  # self loops included, nothing across graphs


def test_batched_edge_index_removes_padded_nodes():
    nodes = torch.randn(3, 4, 5)
    mask = torch.tensor([[1, 1, 0, 0], [1, 1, 1, 1], [1, 0, 1, 0]], dtype=torch.bool)
    x, edge_index, batch = batched_edge_index(nodes, mask)
    assert torch.equal(x, nodes[mask])
    assert batch.tolist() == [0, 0, 1, 1, 1, 1, 2, 2]
    assert edge_index.shape[1] == 4 + 16 + 4
    assert torch.equal(batch[edge_index[0]], batch[edge_index[1]])  # no message crosses samples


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
    mask = _random_mask(6, 5)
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
    mask = _random_mask(4, 3, seed=2)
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
    mask = _random_mask(5, 4)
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
    mask = _random_mask(b, n)
    with kernels.use_attention_kernel(kernel):
        assert torch.autograd.gradcheck(lambda a, r, w: gatv2_attention(a, r, w, mask, 0.2), (x_l, x_r, att))
        assert torch.autograd.gradcheck(lambda a, w: gatv2_attention(a, a, w, None, 0.1), (x_l, att))
        torch.testing.assert_close(
            gatv2_attention(x_l, x_r, att, mask, 0.2), _gatv2_attention_autograd(x_l, x_r, att, mask, 0.2)
        )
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


# ---------------------------------------------------------------------------- pooling
@pytest.mark.parametrize("pooling", ["attention", "mean", "max", "sum"])
def test_dense_pooling_equals_pyg_aggregation(pooling):
    torch.manual_seed(4)
    pool = DensePooling(8, pooling)
    h = torch.randn(5, 4, 8)
    mask = _random_mask(5, 4)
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
    mask = _random_mask(6, 4)
    torch.testing.assert_close(dense(x, mask), pyg(x, mask), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(dense(x), pyg(x), rtol=1e-4, atol=1e-5)
