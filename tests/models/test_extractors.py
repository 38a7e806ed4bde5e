"""GraphFeaturesExtractor: defaults, options, initialisation, padding, SB3 integration."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import TD3
from torch import nn

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import DenseGATv2Conv, DenseGraphNetwork, EnsembleLinear, GraphFeaturesExtractor

torch.set_num_threads(1)


def _batch(env: gym.Env, n: int = 4, seed: int = 0):
    obs_list = []
    for k in range(n):
        obs, _ = env.reset(seed=seed + k)
        obs_list.append(obs)
    return {key: torch.as_tensor(np.stack([o[key] for o in obs_list]), dtype=torch.float32) for key in obs_list[0]}


def test_defaults_follow_table_2():
    env = FetchBlockConstructionEnv(n_blocks=3)
    extractor = GraphFeaturesExtractor(env.observation_space)
    gnn = extractor.gnn
    assert extractor.features_dim == 64
    assert isinstance(gnn, DenseGraphNetwork)
    assert gnn.embed.in_features == 28 and gnn.embed.out_features == 64
    assert len(gnn.convs) == 3 and len({id(conv) for conv in gnn.convs}) == 3  # unshared rounds
    assert all(isinstance(conv, DenseGATv2Conv) and conv.heads == 4 for conv in gnn.convs)
    assert all(conv.heads * conv.out_channels == 64 for conv in gnn.convs)
    assert gnn.norms is not None and len(gnn.norms) == 3
    assert isinstance(gnn.act, nn.LeakyReLU)
    assert gnn.pool.pooling == "attention"
    out = extractor(_batch(env))
    assert out.shape == (4, 64) and out.dtype == torch.float32


@pytest.mark.parametrize("pooling", ["attention", "mean", "max", "sum"])
def test_options(pooling):
    env = FetchBlockConstructionEnv(n_blocks=2)
    extractor = GraphFeaturesExtractor(
        env.observation_space,
        embed_dim=16,
        n_rounds=2,
        heads=2,
        concat=False,
        shared_rounds=True,
        layer_norm=False,
        pooling=pooling,
        activation_fn=nn.Tanh,
    )
    assert len(extractor.gnn.convs) == 1 and extractor.gnn.norms is None
    assert isinstance(extractor.gnn.act, nn.Tanh)
    assert extractor(_batch(env)).shape == (4, 16)


def test_shared_rounds_have_fewer_parameters():
    space = FetchBlockConstructionEnv(n_blocks=2).observation_space
    shared = GraphFeaturesExtractor(space, embed_dim=16, shared_rounds=True)
    unshared = GraphFeaturesExtractor(space, embed_dim=16)
    conv = sum(p.numel() for p in shared.gnn.convs[0].parameters()) + 2 * 16
    assert sum(p.numel() for p in unshared.parameters()) - sum(p.numel() for p in shared.parameters()) == 2 * conv


def test_invalid_arguments_raise():
    space = FetchBlockConstructionEnv(n_blocks=2).observation_space
    with pytest.raises(ValueError, match="divisible by heads"):
        GraphFeaturesExtractor(space, embed_dim=10, heads=4)
    with pytest.raises(ValueError, match="unknown pooling"):
        GraphFeaturesExtractor(space, pooling="median")
    with pytest.raises(ValueError, match="unknown backend"):
        GraphFeaturesExtractor(space, backend="jax")
    with pytest.raises(ValueError, match="observation, achieved_goal, desired_goal"):
        GraphFeaturesExtractor(spaces.Box(-1, 1, (55,)))


def test_every_weight_matrix_is_xavier_and_biases_are_zero():
    extractor = GraphFeaturesExtractor(FetchBlockConstructionEnv(n_blocks=2).observation_space)
    checked = 0
    conv_lins = {id(m.lin) for m in extractor.modules() if isinstance(m, DenseGATv2Conv)}
    for module in extractor.modules():
        if isinstance(module, EnsembleLinear) and id(module) not in conv_lins:
            fan_in, fan_out = module.in_features, module.out_features
            bound = math.sqrt(6.0 / (fan_in + fan_out))
            assert module.weight.abs().max() <= bound + 1e-6
            assert module.weight.std() > 0.4 * bound  # not a tiny or constant init (U(-a, a): std a / sqrt 3)
            if module.bias is not None:
                assert torch.all(module.bias == 0)
            checked += 1
        if isinstance(module, DenseGATv2Conv):
            hc = module.heads * module.out_channels
            bound = math.sqrt(6.0 / (module.in_channels + hc))  # each projection is one Xavier matrix
            assert module.lin.weight.abs().max() <= bound + 1e-6
            assert module.lin.weight.std() > 0.4 * bound
            att_bound = math.sqrt(6.0 / (module.heads + module.out_channels))
            assert module.att.abs().max() <= att_bound + 1e-6
            assert torch.all(module.bias == 0)
            checked += 1
    assert checked == 1 + 2 + 3  # embedding, gate and value of the pooling, three GATv2 layers


def test_padded_and_unpadded_observations_give_the_same_features():
    padded_env = FetchBlockConstructionEnv(n_blocks=2, max_blocks=4)
    plain_space = FetchBlockConstructionEnv(n_blocks=2).observation_space
    padded = _batch(padded_env)
    plain = {
        "observation": padded["observation"][:, : 10 + 15 * 2],
        "achieved_goal": torch.cat([padded["achieved_goal"][:, :6], padded["achieved_goal"][:, -3:]], 1),
        "desired_goal": torch.cat([padded["desired_goal"][:, :6], padded["desired_goal"][:, -3:]], 1),
    }
    torch.manual_seed(0)
    extractor_padded = GraphFeaturesExtractor(padded_env.observation_space)
    extractor_plain = GraphFeaturesExtractor(plain_space)
    extractor_plain.load_state_dict(extractor_padded.state_dict(), strict=True)
    torch.testing.assert_close(extractor_padded(padded), extractor_plain(plain), rtol=1e-5, atol=1e-6)
    # Whatever a padded slot holds, it changes nothing.
    noisy = {key: value.clone() for key, value in padded.items()}
    noisy["observation"][:, 10 + 15 * 2 :] = torch.randn(4, 30)
    noisy["desired_goal"][:, 6:12] = torch.randn(4, 6)
    torch.testing.assert_close(extractor_padded(noisy), extractor_padded(padded), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    "env_id",
    [
        "FetchBlockConstruction_1Blocks_SparseReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1",
        "FetchBlockConstruction_5Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_PyramidCase-v1",
        "FetchBlockConstruction_2Blocks_SparseReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase_4Maxblocks-v1",
    ],
)
def test_registered_envs_work_as_is(env_id):
    env = gym.make(env_id)
    extractor = GraphFeaturesExtractor(env.observation_space, embed_dim=16)
    out = extractor(_batch(env.unwrapped, n=2))
    assert out.shape == (2, 16) and torch.isfinite(out).all()


def test_state_dict_is_independent_of_the_number_of_blocks():
    small = GraphFeaturesExtractor(FetchBlockConstructionEnv(n_blocks=2).observation_space, embed_dim=16)
    big_env = FetchBlockConstructionEnv(n_blocks=4)
    big = GraphFeaturesExtractor(big_env.observation_space, embed_dim=16)
    big.load_state_dict(small.state_dict(), strict=True)
    assert big(_batch(big_env, n=2)).shape == (2, 16)


def test_pyg_backend_runs():
    env = FetchBlockConstructionEnv(n_blocks=2, max_blocks=3)
    extractor = GraphFeaturesExtractor(env.observation_space, embed_dim=16, backend="pyg")
    out = extractor(_batch(env, n=3))
    assert out.shape == (3, 16) and torch.isfinite(out).all()


def test_extractor_under_td3_multi_input_policy():
    env = TimeLimit(FetchBlockConstructionEnv(n_blocks=2), 100)
    model = TD3(
        "MultiInputPolicy",
        env,
        policy_kwargs=dict(
            features_extractor_class=GraphFeaturesExtractor,
            features_extractor_kwargs=dict(embed_dim=16, n_rounds=2),
            net_arch=[16],
        ),
        learning_starts=20,
        batch_size=16,
        buffer_size=200,
        seed=0,
        device="cpu",
    )
    assert isinstance(model.policy.actor.features_extractor, GraphFeaturesExtractor)
    assert isinstance(model.policy.critic.features_extractor, GraphFeaturesExtractor)
    model.learn(40)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4,) and np.all(np.abs(action) <= 1)


def test_reset_parameters_restores_the_construction_time_xavier_bounds():
    from sb3_blocks.models import DenseGraphNetwork

    torch.manual_seed(0)
    net = DenseGraphNetwork(28, embed_dim=64, heads=4)
    bound = lambda w: w.abs().max().item()  # noqa: E731
    before = [bound(conv.lin.weight) for conv in net.convs]
    net.reset_parameters()
    after = [bound(conv.lin.weight) for conv in net.convs]
    expected = (6.0 / (64 + 64)) ** 0.5  # per projection: fan_in 64, fan_out H * C = 64
    for b, a in zip(before, after):
        assert 0.9 * expected < a <= expected + 1e-6 and 0.9 * expected < b <= expected + 1e-6


def _pool_inputs(network: DenseGraphNetwork, x: torch.Tensor) -> torch.Tensor:
    """The node embeddings that reach the pooling, ``(K, B, N, F)``."""
    seen = []
    handle = network.pool.register_forward_pre_hook(lambda _module, args: seen.append(args[0].detach()))
    network(x)
    handle.remove()
    return seen[0]


def test_residual_rounds_keep_the_nodes_apart_when_attention_ignores_the_target():
    torch.manual_seed(0)
    plain, residual = DenseGraphNetwork(28, embed_dim=16, heads=2), DenseGraphNetwork(28, embed_dim=16, heads=2)
    residual.residual = True  # a residual network has no parameters of its own:
    residual.load_state_dict(plain.state_dict(), strict=True)
    with torch.no_grad():
        for network in (plain, residual):
            for conv in network.convs:
                conv.att.zero_()  # every score 0: attention uniform whatever the target node
    x = torch.randn(3, 2, 28)
    h_plain, h_residual = _pool_inputs(plain, x), _pool_inputs(residual, x)
    # Without the residual every node of a sample ends with the same embedding ...
    torch.testing.assert_close(h_plain[:, :, 0], h_plain[:, :, 1], rtol=0, atol=1e-6)
    # ... with it each keeps its own: the pooling (and the policy) can tell the blocks apart.
    assert ((h_residual[:, :, 0] - h_residual[:, :, 1]).norm(dim=-1) > 0.1).all()
    # The residual is the sum of the round outputs on top of the embedding.
    embedded = residual.act(residual.embed(x.unsqueeze(0)))
    assert not torch.allclose(h_residual, embedded)


def test_residual_extractor_is_permutation_invariant_and_equals_the_pyg_backend():
    env = FetchBlockConstructionEnv(n_blocks=3)
    obs = _batch(env, n=3)
    torch.manual_seed(1)
    dense = GraphFeaturesExtractor(env.observation_space, embed_dim=16, residual=True)
    pyg = GraphFeaturesExtractor(env.observation_space, embed_dim=16, residual=True, backend="pyg")
    assert dense.gnn.residual and pyg.gnn.residual
    with torch.no_grad():  # the same weights in both backends (layouts as in tests/models/test_graph.py)
        from tests.models.test_gatv2 import _copy_dense_into_pyg

        _copy_dense_into_pyg(dense.gnn, pyg.gnn)
    out = dense(obs)
    torch.testing.assert_close(out, pyg(obs), rtol=1e-4, atol=1e-5)
    order = [2, 0, 1]
    permuted = {key: value.clone() for key, value in obs.items()}
    blocks = obs["observation"][:, 10:].reshape(3, 3, 15)[:, order]
    permuted["observation"][:, 10:] = blocks.reshape(3, 45)
    for key in ("achieved_goal", "desired_goal"):
        goals = obs[key][:, :9].reshape(3, 3, 3)[:, order]
        permuted[key][:, :9] = goals.reshape(3, 9)
    torch.testing.assert_close(dense(permuted), out, rtol=1e-5, atol=1e-5)


def test_residual_does_not_apply_to_other_networks():
    space = FetchBlockConstructionEnv(n_blocks=2).observation_space
    with pytest.raises(ValueError, match="residual=True does not apply to network='deepset'"):
        GraphFeaturesExtractor(space, network="deepset", residual=True)


def test_gated_residual_starts_as_the_plain_network_and_learns_its_gates():
    torch.manual_seed(2)
    plain = DenseGraphNetwork(28, embed_dim=16, heads=2, n_ensemble=2)
    gated = DenseGraphNetwork(28, embed_dim=16, heads=2, n_ensemble=2, residual="gated")
    assert gated.residual == "gated" and gated.residual_gate.shape == (3, 2)
    missing, unexpected = gated.load_state_dict(plain.state_dict(), strict=False)
    assert missing == ["residual_gate"] and unexpected == []
    x = torch.randn(5, 3, 28)
    torch.testing.assert_close(gated(x), plain(x), rtol=0, atol=0)  # gates at 0: the same function
    gated(x).square().sum().backward()
    assert gated.residual_gate.grad is not None and (gated.residual_gate.grad.abs() > 0).all()
    with torch.no_grad():
        gated.residual_gate.fill_(1.0)  # gates at 1: the identity residual
    identity = DenseGraphNetwork(28, embed_dim=16, heads=2, n_ensemble=2, residual=True)
    identity.load_state_dict(plain.state_dict(), strict=True)
    torch.testing.assert_close(gated(x), identity(x), rtol=1e-6, atol=1e-6)
    gated.reset_parameters()
    assert torch.equal(gated.residual_gate, torch.zeros(3, 2))
    with pytest.raises(ValueError, match="residual must be False, True or 'gated', got 'yes'"):
        DenseGraphNetwork(28, residual="yes")


def test_keywords_for_a_switch_of_core_keep_what_the_core_takes_and_name_the_rest():
    kwargs = dict(heads=4, embed_dim=32, normalize_input=True, residual=True)
    kept, dropped = GraphFeaturesExtractor.keywords_for("deepset", kwargs)
    assert kept == dict(embed_dim=32, normalize_input=True, network="deepset")
    assert dropped == dict(heads=4, residual=True)
    kept, dropped = GraphFeaturesExtractor.keywords_for("gatv2", kwargs)
    assert kept == dict(kwargs, network="gatv2") and dropped == {}
    with pytest.raises(ValueError, match="unknown network 'gcn'"):
        GraphFeaturesExtractor.keywords_for("gcn", kwargs)
