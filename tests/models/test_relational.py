"""Relational ablation networks (DeepSet, MHSA, graph network, MLP) next to GATv2:
invariances, padding, N-independence, gradients, save/load, selection by name."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import SAC

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import (
    GRAPH_KWARGS,
    NETWORKS,
    DeepSetNetwork,
    DenseGraphNetwork,
    EnsembleLinear,
    GraphFeaturesExtractor,
    GraphNetworkBlock,
    GraphSACPolicy,
    MLPNetwork,
    SelfAttentionBlock,
    SelfAttentionNetwork,
    make_graph_network,
)
from sb3_blocks.training.config import evaluate_string
from tests.models.helpers import (
    _assert_every_parameter_gets_a_gradient,
    _observations,
    _outputs,
    _permute_blocks,
    _policy,
    _unpad,
)

torch.set_num_threads(1)

#: Permutation invariant, N-independent networks (the MLP baseline is tested on its own).
RELATIONAL = ["gatv2", "deepset", "mhsa", "graph_network"]
CLASSES = {
    "gatv2": DenseGraphNetwork,
    "deepset": DeepSetNetwork,
    "mhsa": SelfAttentionNetwork,
    "graph_network": GraphNetworkBlock,
    "mlp": MLPNetwork,
}


def _graph_kwargs(network: str) -> dict:
    """Tiny settings of each network (only arguments it takes)."""
    kwargs: dict = dict(network=network, embed_dim=16)
    if network != "mlp":
        kwargs["n_rounds"] = 2
    if network in ("gatv2", "mhsa"):
        kwargs["heads"] = 2
    if network == "mlp":
        kwargs["mlp_layers"] = [32]
    return kwargs


def _tiny(network: str) -> dict:
    return dict(net_arch=[16], features_extractor_kwargs=_graph_kwargs(network))


@pytest.fixture(scope="module")
def three_blocks():
    env = FetchBlockConstructionEnv(n_blocks=3, reward_type="Incremental", case="Singletower", stack_only=True)
    return env, _observations(env)


@pytest.fixture(scope="module")
def padded_three_blocks():
    env = FetchBlockConstructionEnv(n_blocks=3, max_blocks=5)
    return env, _observations(env, seed=10)


# ---------------------------------------------------------------------------- selection
@pytest.mark.parametrize("network", NETWORKS)
def test_actor_and_critics_use_the_selected_network(three_blocks, network):
    env, obs = three_blocks
    policy = _policy(env, **_tiny(network))
    extractor = policy.actor.features_extractor
    assert isinstance(extractor, GraphFeaturesExtractor) and extractor.network == network
    assert type(extractor.gnn) is CLASSES[network]
    for critic in (policy.critic, policy.critic_target):
        gnn = critic.q_net.gnn  # fused: both critics in one ensemble network
        assert type(gnn) is CLASSES[network] and gnn.n_ensemble == 2
    assert network in repr(policy) or CLASSES[network].__name__ in repr(policy)
    actions = policy.actor(obs)
    q1, q2 = policy.critic(obs, actions)
    assert actions.shape == (4, 4) and q1.shape == q2.shape == (4, 1)
    assert not torch.allclose(q1, q2)  # independent critics
    unfused = _policy(env, fuse_critics=False, **_tiny(network))
    assert all(type(q.gnn) is CLASSES[network] for q in unfused.critic.q_networks)
    assert all(q.shape == (4, 1) for q in unfused.critic(obs, actions))


def test_critics_may_use_another_network(three_blocks):
    env, obs = three_blocks
    policy = _policy(
        env,
        net_arch=[16],
        features_extractor_kwargs=dict(network="deepset", embed_dim=16),
        critic_graph_kwargs=dict(network="mhsa", embed_dim=16, heads=2, n_rounds=1),
    )
    assert isinstance(policy.actor.features_extractor.gnn, DeepSetNetwork)
    assert isinstance(policy.critic.q_net.gnn, SelfAttentionNetwork)
    assert "network" in GRAPH_KWARGS


def test_selection_from_a_config_string(three_blocks):
    env, obs = three_blocks
    policy_kwargs = evaluate_string(
        "dict(net_arch=[16], features_extractor_kwargs=dict(network='graph_network', "
        "embed_dim=16, n_rounds=1, readout='nodes', pooling='sum'))"
    )
    policy = _policy(env, **policy_kwargs)
    assert isinstance(policy.critic.q_net.gnn, GraphNetworkBlock) and policy.critic.q_net.gnn.readout == "nodes"
    assert policy.actor(obs).shape == (4, 4)


def test_invalid_selections_raise_clear_errors():
    space = FetchBlockConstructionEnv(n_blocks=2).observation_space
    with pytest.raises(
        ValueError, match="unknown network 'gcn'; valid values: gatv2, deepset, mhsa, graph_network, mlp"
    ):
        GraphFeaturesExtractor(space, network="gcn")
    with pytest.raises(ValueError, match="heads=2 does not apply to network='deepset'"):
        GraphFeaturesExtractor(space, network="deepset", heads=2)
    with pytest.raises(ValueError, match=r"unknown keyword argument\(s\) \['rho_layer'\].*valid: .*rho_layers"):
        GraphFeaturesExtractor(space, network="deepset", rho_layer=2)
    with pytest.raises(ValueError, match=r"unknown keyword argument\(s\) \['ff_dim'\] for network='gatv2'"):
        GraphFeaturesExtractor(space, ff_dim=32)
    with pytest.raises(ValueError, match=r"\['readout'\] for network='gatv2'; valid: embed_dim"):
        _policy(FetchBlockConstructionEnv(n_blocks=2), critic_graph_kwargs=dict(readout="nodes"))
    with pytest.raises(ValueError, match="exists only for network='gatv2'"):
        GraphFeaturesExtractor(space, network="mhsa", backend="pyg")
    with pytest.raises(ValueError, match="divisible by heads"):
        GraphFeaturesExtractor(space, network="mhsa", embed_dim=10, heads=4)
    with pytest.raises(ValueError, match="only with readout='nodes'"):
        GraphFeaturesExtractor(space, network="graph_network", pooling="mean")
    with pytest.raises(ValueError, match="unknown readout"):
        GraphFeaturesExtractor(space, network="graph_network", readout="edges")
    with pytest.raises(ValueError, match="pooling='max' does not apply to network='mlp'"):
        GraphFeaturesExtractor(space, network="mlp", pooling="max")
    with pytest.raises(ValueError, match="needs n_nodes"):
        make_graph_network(28, network="mlp")
    env = FetchBlockConstructionEnv(n_blocks=2)
    with pytest.raises(ValueError, match="does not apply to network='mlp'"):
        _policy(env, features_extractor_kwargs=dict(network="mlp"), critic_graph_kwargs=dict(network="mlp", n_rounds=1))


# ---------------------------------------------------------------------------- invariances
@pytest.mark.parametrize("network", RELATIONAL)
def test_permuting_blocks_changes_nothing(three_blocks, network):
    env, obs = three_blocks
    torch.manual_seed(1)
    policy = _policy(env, **_tiny(network))
    actions = torch.rand(4, 4) * 2 - 1
    ref_action, (ref_q1, ref_q2) = _outputs(policy, obs, actions)
    for perm in ([1, 2, 0], [2, 1, 0], [0, 2, 1]):
        shuffled = _permute_blocks(obs, torch.tensor(perm))
        assert not torch.equal(shuffled["observation"], obs["observation"])
        action, (q1, q2) = _outputs(policy, shuffled, actions)
        torch.testing.assert_close(action, ref_action, rtol=0, atol=1e-5)
        torch.testing.assert_close(q1, ref_q1, rtol=0, atol=1e-5)
        torch.testing.assert_close(q2, ref_q2, rtol=0, atol=1e-5)


@pytest.mark.parametrize("network", RELATIONAL)
def test_policy_for_two_blocks_loads_into_four_blocks(network):
    small_env, big_env = FetchBlockConstructionEnv(n_blocks=2), FetchBlockConstructionEnv(n_blocks=4)
    small, big = _policy(small_env, **_tiny(network)), _policy(big_env, **_tiny(network))
    big.load_state_dict(small.state_dict(), strict=True)
    obs = _observations(big_env, n=2)
    action, (q1, q2) = _outputs(big, obs, torch.zeros(2, 4))
    assert action.shape == (2, 4) and q1.shape == q2.shape == (2, 1)
    assert torch.isfinite(action).all() and torch.isfinite(q1).all() and torch.isfinite(q2).all()


@pytest.mark.parametrize("network", RELATIONAL)
def test_padded_and_unpadded_observations_give_the_same_outputs(padded_three_blocks, network):
    padded_env, padded = padded_three_blocks
    plain_env = FetchBlockConstructionEnv(n_blocks=3)
    torch.manual_seed(2)
    padded_policy = _policy(padded_env, **_tiny(network))
    plain_policy = _policy(plain_env, **_tiny(network))
    plain_policy.load_state_dict(padded_policy.state_dict(), strict=True)
    actions = torch.rand(4, 4) * 2 - 1
    a_padded, q_padded = _outputs(padded_policy, padded, actions)
    a_plain, q_plain = _outputs(plain_policy, _unpad(padded, 3), actions)
    torch.testing.assert_close(a_padded, a_plain, rtol=0, atol=1e-5)
    for q_a, q_b in zip(q_padded, q_plain):
        torch.testing.assert_close(q_a, q_b, rtol=0, atol=1e-5)
    # Whatever a padded slot holds, it changes nothing.
    noisy = {key: value.clone() for key, value in padded.items()}
    noisy["observation"][:, 10 + 15 * 3 :] = 10 * torch.randn(4, 30)
    noisy["desired_goal"][:, 9:15] = 10 * torch.randn(4, 6)
    a_noisy, q_noisy = _outputs(padded_policy, noisy, actions)
    torch.testing.assert_close(a_noisy, a_padded, rtol=0, atol=1e-5)
    for q_a, q_b in zip(q_noisy, q_padded):
        torch.testing.assert_close(q_a, q_b, rtol=0, atol=1e-5)


@pytest.mark.parametrize("network", NETWORKS)
def test_samples_without_real_nodes_give_finite_values(network):
    gnn = make_graph_network(
        12,
        network=network,
        n_nodes=3,
        n_ensemble=2,
        **{k: v for k, v in _graph_kwargs(network).items() if k != "network"},
    )
    x = torch.randn(1, 3, 3, 12, requires_grad=True)
    mask = torch.tensor([[True, True, False], [False, False, False], [True, False, False]])
    out = gnn(x, mask)
    assert out.shape == (2, 3, 16) and torch.isfinite(out).all()
    out.sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()
    assert torch.all(x.grad[0, ~mask] == 0)  # padded nodes reach nothing


@pytest.mark.parametrize("network", RELATIONAL)
def test_one_node_equals_one_real_node_among_padding(network):
    """N = 1 takes single-node shortcuts (a softmax over one entry is 1); the general path,
    one real node next to padded ones, gives the same outputs and input gradients."""
    kwargs = {k: v for k, v in _graph_kwargs(network).items() if k != "network"}
    torch.manual_seed(7)
    gnn = make_graph_network(12, network=network, n_nodes=3, n_ensemble=2, **kwargs)
    with torch.no_grad():  # non-zero biases, so that a dropped term would show
        for name, value in gnn.named_parameters():
            if name.endswith("bias"):
                value.normal_()
    one = torch.randn(1, 6, 1, 12, requires_grad=True)
    padded = torch.cat([one.detach(), torch.randn(1, 6, 2, 12)], dim=2).requires_grad_(True)
    mask = torch.zeros(6, 3, dtype=torch.bool)
    mask[:, 0] = True
    out_one, out_padded = gnn(one), gnn(padded, mask)
    torch.testing.assert_close(out_one, out_padded, rtol=1e-5, atol=1e-5)
    target = torch.randn_like(out_one)
    (out_one * target).sum().backward()
    (out_padded * target).sum().backward()
    torch.testing.assert_close(one.grad[:, :, 0], padded.grad[:, :, 0], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("network", NETWORKS)
def test_ensemble_members_are_independent_networks(network):
    """Member k of a K = 2 network equals a single network with member k's weights."""
    kwargs = {k: v for k, v in _graph_kwargs(network).items() if k != "network"}
    torch.manual_seed(0)
    ensemble = make_graph_network(12, network=network, n_nodes=3, n_ensemble=2, **kwargs)
    single = make_graph_network(12, network=network, n_nodes=3, n_ensemble=1, **kwargs)
    x, mask = torch.randn(1, 5, 3, 12), torch.rand(5, 3) > 0.3
    mask[:, 0] = True
    out = ensemble(x, mask)
    state = ensemble.state_dict()
    for k in range(2):
        single.load_state_dict({name: value[k : k + 1] for name, value in state.items()}, strict=True)
        torch.testing.assert_close(single(x, mask)[0], out[k], rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------------------- MLP baseline
def test_mlp_baseline_is_not_n_independent():
    small = _policy(FetchBlockConstructionEnv(n_blocks=2), **_tiny("mlp"))
    big = _policy(FetchBlockConstructionEnv(n_blocks=4), **_tiny("mlp"))
    with pytest.raises(RuntimeError, match="MLP baseline .* is not N-independent: this state dict is for 2 nodes"):
        big.load_state_dict(small.state_dict(), strict=True)
    gnn = small.actor.features_extractor.gnn
    with pytest.raises(ValueError, match="built for 2 nodes"):
        gnn(torch.zeros(1, 3, 4, 28))


def test_mlp_baseline_is_not_permutation_invariant(three_blocks):
    env, obs = three_blocks
    torch.manual_seed(1)
    policy = _policy(env, **_tiny("mlp"))
    actions = torch.rand(4, 4) * 2 - 1
    extractor = policy.actor.features_extractor
    with torch.no_grad():
        ref, (ref_q1, _) = extractor(obs), policy.critic(obs, actions)
        shuffled = _permute_blocks(obs, torch.tensor([1, 2, 0]))
        out, (q1, _) = extractor(shuffled), policy.critic(shuffled, actions)
    assert (out - ref).abs().max() > 1e-3
    assert (q1 - ref_q1).abs().max() > 1e-4


def test_mlp_baseline_zeroes_padded_slots(padded_three_blocks):
    env, padded = padded_three_blocks
    extractor = GraphFeaturesExtractor(env.observation_space, network="mlp", embed_dim=16, mlp_layers=[32])
    noisy = {key: value.clone() for key, value in padded.items()}
    noisy["observation"][:, 10 + 15 * 3 :] = torch.randn(4, 30)
    with torch.no_grad():
        torch.testing.assert_close(extractor(noisy), extractor(padded), rtol=0, atol=0)


# ---------------------------------------------------------------------------- initialisation
@pytest.mark.parametrize("network", ["deepset", "mhsa", "graph_network", "mlp"])
def test_weights_are_xavier_biases_zero_and_reset_reinitialises(network):
    gnn = make_graph_network(28, network=network, n_nodes=3, n_ensemble=2, embed_dim=32)
    qkv = {id(m.qkv) for m in gnn.modules() if isinstance(m, SelfAttentionBlock)}
    linears = [m for m in gnn.modules() if isinstance(m, EnsembleLinear)]
    assert linears
    for module in linears:
        fan_out = module.out_features // 3 if id(module) in qkv else module.out_features  # Xavier per projection
        bound = math.sqrt(6.0 / (module.in_features + fan_out))
        assert module.weight.abs().max() <= bound + 1e-6
        assert module.weight.std() > 0.4 * bound
        assert module.bias is None or torch.all(module.bias == 0)
    before = [p.detach().clone() for p in gnn.parameters()]
    with torch.no_grad():
        for p in gnn.parameters():
            p.add_(1.0)
    gnn.reset_parameters()
    for module in linears:
        fan_out = module.out_features // 3 if id(module) in qkv else module.out_features
        assert module.weight.abs().max() <= math.sqrt(6.0 / (module.in_features + fan_out)) + 1e-6
        assert module.bias is None or torch.all(module.bias == 0)
    assert any(not torch.equal(b, p) for b, p in zip(before, gnn.parameters()))
    assert type(gnn).__name__ in repr(gnn) and "embed_dim=32" in repr(gnn)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(network="deepset", shared_rounds=True, layer_norm=False, pooling="max", rho_layers=0),
        dict(network="mhsa", shared_rounds=True, layer_norm=False, pooling="mean", ff_dim=8, heads=1),
        dict(network="graph_network", shared_rounds=True, readout="nodes", pooling="sum", n_rounds=1),
        dict(network="graph_network", shared_rounds=True, readout="nodes", n_rounds=3),
        dict(network="graph_network", layer_norm=False, readout="nodes", pooling="mean"),
        dict(network="mlp", layer_norm=False, mlp_layers=[8, 8]),
    ],
)
def test_options(kwargs):
    env = FetchBlockConstructionEnv(n_blocks=2, max_blocks=3)
    extractor = GraphFeaturesExtractor(env.observation_space, embed_dim=16, **kwargs)
    obs = _observations(env, n=2)
    out = extractor(obs)
    assert out.shape == (2, 16) and torch.isfinite(out).all()
    out.sum().backward()
    for name, param in extractor.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, f"{name} got no gradient"


# ---------------------------------------------------------------------------- gradients
@pytest.mark.parametrize("network", NETWORKS)
def test_every_parameter_gets_a_gradient(three_blocks, network):
    env, obs = three_blocks
    policy = _policy(env, **_tiny(network))
    _assert_every_parameter_gets_a_gradient(policy, obs)


# ---------------------------------------------------------------------------- SB3 integration
@pytest.mark.parametrize("network", NETWORKS)
def test_save_load_round_trip_gives_identical_actions(tmp_path, network):
    env = TimeLimit(FetchBlockConstructionEnv(n_blocks=2), 30)
    model = SAC(
        GraphSACPolicy,
        env,
        policy_kwargs=_tiny(network),
        learning_starts=30,
        batch_size=16,
        buffer_size=200,
        seed=0,
        device="cpu",
    )
    model.learn(40)
    assert model._n_updates > 0
    path = tmp_path / f"{network}.zip"
    model.save(path)
    loaded = SAC.load(path, env=model.get_env(), device="cpu")
    assert type(loaded.policy) is GraphSACPolicy
    assert type(loaded.policy.actor.features_extractor.gnn) is CLASSES[network]
    assert type(loaded.critic.q_net.gnn) is CLASSES[network]
    for (name, a), (_, b) in zip(model.policy.state_dict().items(), loaded.policy.state_dict().items()):
        assert torch.equal(a, b), name
    plain = FetchBlockConstructionEnv(n_blocks=2)
    for seed in range(3):
        obs, _ = plain.reset(seed=seed)
        expected, _ = model.predict(obs, deterministic=True)
        actual, _ = loaded.predict(obs, deterministic=True)
        assert np.array_equal(expected, actual)


@pytest.mark.expensive
@pytest.mark.parametrize("network", ["deepset", "mhsa", "graph_network", "mlp"])
def test_compiled_networks_match_eager(three_blocks, network):
    env, obs = three_blocks
    torch.manual_seed(3)
    eager = _policy(env, **_tiny(network))
    compiled = _policy(env, compile_networks=True, **_tiny(network))
    compiled.load_state_dict(eager.state_dict(), strict=True)
    actions = torch.rand(4, 4) * 2 - 1
    (a_e, q_e), (a_c, q_c) = _outputs(eager, obs, actions), _outputs(compiled, obs, actions)
    torch.testing.assert_close(a_c, a_e, rtol=1e-5, atol=1e-5)
    for x, y in zip(q_c, q_e):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-5)
