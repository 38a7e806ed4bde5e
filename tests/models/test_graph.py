"""The block graph of an observation (models/graph.py): slots, nodes, normalisation, edges."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import (
    BlockGraph,
    RunningNormalizer,
    batched_edge_index,
    block_slots,
    complete_edge_index,
)

torch.set_num_threads(1)


def _obs_tensors(obs):
    return {key: torch.as_tensor(np.asarray(value), dtype=torch.float32)[None] for key, value in obs.items()}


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


def test_ignore_velocities_zeroes_exactly_the_velocity_channels_and_keeps_the_state_dict():
    """Robot channels 5-9 (gripper and finger velocities) and block channels 9-14 (linear and
    angular velocities) are zeroed, the rest kept; with the normaliser too; no new weights."""
    from sb3_blocks.models.graph import VELOCITY_CHANNELS

    env = FetchBlockConstructionEnv(n_blocks=3)
    obs, _ = env.reset(seed=1)
    for _ in range(3):
        obs, *_ = env.step(np.array([1.0, -1.0, 0.5, -1.0]))  # moving: velocities are non-zero
    batch = _obs_tensors(obs)
    plain, _ = BlockGraph(env.observation_space)(batch)
    blind = BlockGraph(env.observation_space, ignore_velocities=True)
    nodes, _ = blind(batch)
    assert VELOCITY_CHANNELS == (5, 6, 7, 8, 9, 19, 20, 21, 22, 23, 24)
    velocity = torch.zeros(28, dtype=torch.bool)
    velocity[list(VELOCITY_CHANNELS)] = True
    assert plain[..., velocity].abs().amax() > 1e-3, "the env must move for the test to mean anything"
    assert torch.equal(nodes[..., velocity], torch.zeros_like(nodes[..., velocity]))
    assert torch.equal(nodes[..., ~velocity], plain[..., ~velocity])
    normalized = BlockGraph(env.observation_space, normalize=True, ignore_velocities=True).eval()
    assert torch.equal(normalized(batch)[0][..., velocity], torch.zeros_like(nodes[..., velocity]))
    assert blind.state_dict().keys() == BlockGraph(env.observation_space).state_dict().keys()
    assert "ignore_velocities=True" in repr(blind)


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
