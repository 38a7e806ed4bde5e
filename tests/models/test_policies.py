"""GraphSACPolicy: invariances, initialisation, gradients, SAC + HER integration."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import SAC, HerReplayBuffer

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import GraphContinuousCritic, GraphFeaturesExtractor, GraphSAC, GraphSACPolicy
from sb3_blocks.models.policies import FUSED_ADAM, default_optimizer_kwargs
from tests.models.helpers import (
    HER_KWARGS,
    TINY,
    _assert_every_parameter_gets_a_gradient,
    _her_model,
    _observations,
    _outputs,
    _permute_blocks,
    _policy,
    _unpad,
)

torch.set_num_threads(1)

TINY_NORMALIZED = dict(TINY, features_extractor_kwargs=dict(TINY["features_extractor_kwargs"], normalize_input=True))


@pytest.fixture(scope="module")
def three_blocks():
    env = FetchBlockConstructionEnv(n_blocks=3, reward_type="Incremental", case="Singletower", stack_only=True)
    return env, _observations(env)


# ---------------------------------------------------------------------------- structure
def test_structure_and_defaults(three_blocks):
    env, obs = three_blocks
    policy = _policy(env)
    assert isinstance(policy.actor.features_extractor, GraphFeaturesExtractor)
    assert [m.out_features for m in policy.actor.latent_pi if isinstance(m, torch.nn.Linear)] == [64, 64, 64]
    assert isinstance(policy.critic, GraphContinuousCritic) and isinstance(policy.critic_target, GraphContinuousCritic)
    assert policy.critic.n_critics == 2 and policy.critic.graph.node_dim == 28 + 4
    assert policy.critic.q_net.gnn.embed.in_features == 32
    # Target critics as SB3 makes them: a copy, in eval mode, not optimised.
    for p, q in zip(policy.critic.parameters(), policy.critic_target.parameters()):
        assert torch.equal(p, q) and p is not q
    assert not policy.critic_target.training
    policy.set_training_mode(True)
    assert policy.critic.training and not policy.critic_target.training
    optimised = {id(p) for group in policy.critic.optimizer.param_groups for p in group["params"]}
    assert optimised == {id(p) for p in policy.critic.parameters()}
    actions = policy.actor(obs)
    assert actions.shape == (4, 4) and actions.dtype == torch.float32 and torch.all(actions.abs() <= 1)
    q1, q2 = policy.critic(obs, actions)
    assert q1.shape == q2.shape == (4, 1)
    assert torch.equal(policy.critic.q1_forward(obs, actions), q1)


@pytest.mark.skipif(not FUSED_ADAM, reason="fused CPU Adam needs torch >= 2.4")
def test_adam_is_fused_unless_the_caller_chose(three_blocks):
    env, obs = three_blocks
    fused = _policy(env, **TINY)
    for optimizer in (fused.actor.optimizer, fused.critic.optimizer):
        assert isinstance(optimizer, torch.optim.Adam) and optimizer.defaults["fused"] is True
    assert fused.optimizer_kwargs == {"fused": True}  # saved with the model as such
    for kwargs in ({"fused": False}, {"foreach": True}):
        chosen = _policy(env, optimizer_kwargs=dict(kwargs), **TINY)
        assert chosen.optimizer_kwargs == kwargs and chosen.critic.optimizer.defaults["fused"] in (None, False)
    sgd = _policy(env, optimizer_class=torch.optim.SGD, optimizer_kwargs=dict(momentum=0.9), **TINY)
    assert sgd.optimizer_kwargs == {"momentum": 0.9}
    caller = {"weight_decay": 0.0}
    default_optimizer_kwargs(torch.optim.AdamW, caller)
    assert caller == {"weight_decay": 0.0}  # the caller's dict is not modified
    # The fused step is Adam's update: one step of each from the same weights agrees.
    plain = _policy(env, optimizer_kwargs=dict(fused=False), **TINY)
    plain.load_state_dict(fused.state_dict())
    for policy in (fused, plain):
        q1, q2 = policy.critic(obs, policy.actor(obs, deterministic=True).detach())
        policy.critic.optimizer.zero_grad()
        (q1.square().mean() + q2.square().mean()).backward()
        policy.critic.optimizer.step()
    for p, q in zip(fused.critic.parameters(), plain.critic.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


def test_initial_policy_has_zero_mean_and_unit_variance(three_blocks):
    env, obs = three_blocks
    torch.manual_seed(0)
    mean, log_std, _ = _policy(env).actor.get_action_dist_params(obs)
    assert mean.abs().max() < 0.05
    assert log_std.abs().max() < 0.05


def test_critics_are_independent_networks(three_blocks):
    env, obs = three_blocks
    policy = _policy(env, **TINY)
    actions = torch.rand(4, 4) * 2 - 1
    q1, q2 = policy.critic(obs, actions)
    assert not torch.allclose(q1, q2)
    with torch.no_grad():  # perturb only the second critic's weights
        for param in policy.critic.parameters():
            param[1].add_(0.1)
    r1, r2 = policy.critic(obs, actions)
    assert torch.equal(r1, q1) and not torch.allclose(r2, q2)


def test_unfused_critics(three_blocks):
    env, obs = three_blocks
    policy = _policy(env, fuse_critics=False, **TINY)
    assert len(policy.critic.q_networks) == 2 and hasattr(policy.critic, "qf1")
    assert all(q.shape == (4, 1) for q in policy.critic(obs, torch.zeros(4, 4)))


def test_share_features_extractor_is_refused(three_blocks):
    env, _ = three_blocks
    with pytest.raises(ValueError, match="share_features_extractor=False"):
        _policy(env, share_features_extractor=True)
    with pytest.raises(ValueError, match="unknown critic_graph_kwargs"):
        _policy(env, critic_graph_kwargs=dict(depth=3))


# ---------------------------------------------------------------------------- invariances
def test_permuting_blocks_changes_nothing(three_blocks):
    env, obs = three_blocks
    torch.manual_seed(1)
    policy = _policy(env)  # the full-size network
    actions = torch.rand(4, 4) * 2 - 1
    ref_action, (ref_q1, ref_q2) = _outputs(policy, obs, actions)
    for perm in ([1, 2, 0], [2, 1, 0], [0, 2, 1]):
        idx = torch.tensor(perm)
        shuffled = _permute_blocks(obs, idx)
        assert not torch.equal(shuffled["observation"], obs["observation"])
        action, (q1, q2) = _outputs(policy, shuffled, actions)
        torch.testing.assert_close(action, ref_action, rtol=0, atol=1e-5)
        torch.testing.assert_close(q1, ref_q1, rtol=0, atol=1e-5)
        torch.testing.assert_close(q2, ref_q2, rtol=0, atol=1e-5)


def test_policy_for_two_blocks_loads_into_four_blocks():
    small_env, big_env = FetchBlockConstructionEnv(n_blocks=2), FetchBlockConstructionEnv(n_blocks=4)
    small, big = _policy(small_env, **TINY), _policy(big_env, **TINY)
    big.load_state_dict(small.state_dict(), strict=True)
    obs = _observations(big_env, n=2)
    action, (q1, q2) = _outputs(big, obs, torch.zeros(2, 4))
    assert action.shape == (2, 4) and q1.shape == q2.shape == (2, 1)
    assert torch.isfinite(action).all() and torch.isfinite(q1).all()


def test_padded_and_unpadded_observations_give_the_same_outputs():
    padded_env, plain_env = FetchBlockConstructionEnv(n_blocks=2, max_blocks=4), FetchBlockConstructionEnv(n_blocks=2)
    torch.manual_seed(2)
    padded_policy = _policy(padded_env)
    plain_policy = _policy(plain_env)
    plain_policy.load_state_dict(padded_policy.state_dict(), strict=True)
    padded = _observations(padded_env)
    actions = torch.rand(4, 4) * 2 - 1
    a_padded, q_padded = _outputs(padded_policy, padded, actions)
    a_plain, q_plain = _outputs(plain_policy, _unpad(padded, 2), actions)
    torch.testing.assert_close(a_padded, a_plain, rtol=0, atol=1e-5)
    for q_a, q_b in zip(q_padded, q_plain):
        torch.testing.assert_close(q_a, q_b, rtol=0, atol=1e-5)


# ---------------------------------------------------------------------------- gradients
def test_every_parameter_gets_a_gradient(three_blocks):
    env, obs = three_blocks
    policy = _policy(env)
    _assert_every_parameter_gets_a_gradient(policy, obs)


# ---------------------------------------------------------------------------- SB3 integration
def test_short_learn_with_her():
    model = _her_model()
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(150)
    assert model._n_updates > 0
    changed = [not torch.equal(b, p) for b, p in zip(before, model.policy.parameters())]
    assert all(changed[: len(list(model.policy.actor.parameters()))])  # every actor parameter moved
    # Target critics follow the critics by Polyak averaging, they are not equal to them.
    assert any(not torch.equal(p, q) for p, q in zip(model.critic.parameters(), model.critic_target.parameters()))


def test_save_load_round_trip_gives_identical_actions(tmp_path):
    model = _her_model()
    model.learn(120)
    path = tmp_path / "graph_sac.zip"
    model.save(path)
    loaded = SAC.load(path, env=model.get_env(), device="cpu")
    assert type(loaded.policy) is GraphSACPolicy
    for (name, a), (_, b) in zip(model.policy.state_dict().items(), loaded.policy.state_dict().items()):
        assert torch.equal(a, b), name
    env = FetchBlockConstructionEnv(n_blocks=2)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        expected, _ = model.predict(obs, deterministic=True)
        actual, _ = loaded.predict(obs, deterministic=True)
        assert np.array_equal(expected, actual)


def test_input_normalization_trains_saves_and_loads(tmp_path):
    model = _her_model(policy_kwargs=TINY_NORMALIZED)
    actor_norm = model.actor.features_extractor.graph.normalizer
    critic_norm, target_norm = model.critic.graph.normalizer, model.critic_target.graph.normalizer
    assert actor_norm is not None and critic_norm is not None and target_norm is not None
    model.learn(150)
    # Updated from the training batches only (SB3 calls each network on 32-sample batches of 2 blocks).
    assert critic_norm.running_count.item() > 0 and critic_norm.running_count.item() % 64 == 0
    assert actor_norm.running_count.item() > 0
    # SB3 copies the critic's running_* buffers to the target critic at every update.
    for name in ("running_mean", "running_var", "running_count"):
        assert torch.equal(getattr(critic_norm, name), getattr(target_norm, name)), name
    assert (critic_norm.running_var[:3].sqrt() > 0.01).all()  # the gripper moved: real statistics
    path = tmp_path / "normalized.zip"
    model.save(path)
    loaded = SAC.load(path, env=model.get_env(), device="cpu")
    for (name, a), (_, b) in zip(model.policy.state_dict().items(), loaded.policy.state_dict().items()):
        assert torch.equal(a, b), name
    obs, _ = FetchBlockConstructionEnv(n_blocks=2).reset(seed=3)
    assert np.array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    # Prediction (evaluation mode) reads the statistics and leaves them alone.
    count = loaded.actor.features_extractor.graph.normalizer.running_count.clone()
    loaded.predict(obs, deterministic=True)
    assert torch.equal(loaded.actor.features_extractor.graph.normalizer.running_count, count)


def test_normalized_policy_is_permutation_invariant_and_fits_any_number_of_blocks(three_blocks):
    env, obs = three_blocks
    torch.manual_seed(4)
    policy = _policy(env, **TINY_NORMALIZED)
    policy.set_training_mode(True)
    policy.actor(obs)
    policy.critic(obs, torch.zeros(4, 4))  # gather statistics
    policy.set_training_mode(False)
    actions = torch.rand(4, 4) * 2 - 1
    ref_action, ref_q = _outputs(policy, obs, actions)
    action, q = _outputs(policy, _permute_blocks(obs, torch.tensor([2, 0, 1])), actions)
    torch.testing.assert_close(action, ref_action, rtol=0, atol=1e-5)
    torch.testing.assert_close(q[0], ref_q[0], rtol=0, atol=1e-5)
    big_env = FetchBlockConstructionEnv(n_blocks=5)
    big = _policy(big_env, **TINY_NORMALIZED)
    big.load_state_dict(policy.state_dict(), strict=True)
    big.set_training_mode(False)
    assert torch.equal(big.critic.graph.normalizer.running_mean, policy.critic.graph.normalizer.running_mean)
    action, (q1, _) = _outputs(big, _observations(big_env, n=2), torch.zeros(2, 4))
    assert action.shape == (2, 4) and torch.isfinite(q1).all()


def test_short_name_without_touching_sb3_aliases():
    assert "GraphPolicy" not in SAC.policy_aliases
    model = _her_model(cls=GraphSAC, policy="GraphPolicy")
    assert type(model.policy) is GraphSACPolicy
    with pytest.raises(ValueError, match="GraphPolicy"):
        _her_model(policy="GraphPolicy")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda():
    env = TimeLimit(FetchBlockConstructionEnv(n_blocks=2), 100)
    model = SAC(
        GraphSACPolicy,
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=HER_KWARGS,
        learning_starts=110,
        batch_size=32,
        buffer_size=1000,
        policy_kwargs=copy.deepcopy(TINY),
        seed=0,
        device="cuda",
    )
    assert all(p.device.type == "cuda" and p.dtype == torch.float32 for p in model.policy.parameters())
    model.learn(130)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4,)


@pytest.mark.expensive
def test_compiled_networks_match_eager(three_blocks):
    env, obs = three_blocks
    torch.manual_seed(3)
    eager = _policy(env, **TINY)
    compiled = _policy(env, compile_networks=True, **TINY)
    compiled.load_state_dict(eager.state_dict(), strict=True)
    actions = torch.rand(4, 4) * 2 - 1
    (a_e, q_e), (a_c, q_c) = _outputs(eager, obs, actions), _outputs(compiled, obs, actions)
    torch.testing.assert_close(a_c, a_e, rtol=1e-5, atol=1e-5)
    for x, y in zip(q_c, q_e):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-5)


def test_residual_reaches_the_critics_and_survives_save_and_load(tmp_path):
    kwargs = dict(TINY, features_extractor_kwargs=dict(TINY["features_extractor_kwargs"], residual=True))
    model = _her_model(policy_kwargs=kwargs)
    networks = [model.actor.features_extractor.gnn, model.critic.q_net.gnn, model.critic_target.q_net.gnn]
    assert [network.residual for network in networks] == [True, True, True]
    model.learn(120)
    model.save(tmp_path / "residual.zip")
    loaded = SAC.load(tmp_path / "residual.zip", env=model.get_env(), device="cpu")
    assert loaded.actor.features_extractor.gnn.residual and loaded.critic.q_net.gnn.residual
    obs, _ = FetchBlockConstructionEnv(n_blocks=2).reset(seed=3)
    assert np.array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    # Parameter-free: the weights of a model without it fit (how -i starts a residual run from one).
    plain = _her_model()
    plain.policy.load_state_dict(model.policy.state_dict(), strict=True)
    assert not np.array_equal(plain.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_ignore_velocities_reaches_actor_and_critics_and_survives_save_and_load(tmp_path):
    """A policy built with ``ignore_velocities`` acts and rates alike whatever the velocities,
    after training and after load; the weights of one without it fit (``-i``)."""
    kwargs = dict(TINY, features_extractor_kwargs=dict(TINY["features_extractor_kwargs"], ignore_velocities=True))
    model = _her_model(policy_kwargs=kwargs)
    graphs = [model.actor.features_extractor.graph, model.critic.graph, model.critic_target.graph]
    assert [graph.ignore_velocities for graph in graphs] == [True, True, True]
    model.learn(120)
    model.save(tmp_path / "blind.zip")
    loaded = SAC.load(tmp_path / "blind.zip", env=model.get_env(), device="cpu")
    obs, _ = FetchBlockConstructionEnv(n_blocks=2).reset(seed=3)
    moving = {key: value.copy() for key, value in obs.items()}
    moving["observation"][[5, 6, 7, 8, 9, 19, 20, 21, 34, 35, 36]] += 0.5  # robot, block 0 and block 1 velocities
    actions = [m.predict(o, deterministic=True)[0] for m in (model, loaded) for o in (obs, moving)]
    assert all(np.array_equal(actions[0], action) for action in actions[1:])
    tensors = [loaded.policy.obs_to_tensor(o)[0] for o in (obs, moving)]
    action = torch.as_tensor(actions[0])[None]
    q_still, q_moving = (loaded.critic(t, action)[0] for t in tensors)
    assert torch.equal(q_still, q_moving)
    plain = _her_model(policy_kwargs=TINY)
    plain.policy.load_state_dict(model.policy.state_dict(), strict=True)
    assert not np.array_equal(plain.predict(moving, deterministic=True)[0], plain.predict(obs, deterministic=True)[0])


def test_a_model_without_residual_goes_on_with_gated_residual_rounds_unchanged():
    from sb3_blocks.training.warm_start import transfer_state

    source = _her_model()
    source.learn(120)  # optimizer moments and alpha away from their initial values
    gated_kwargs = dict(TINY, features_extractor_kwargs=dict(TINY["features_extractor_kwargs"], residual="gated"))
    target = _her_model(policy_kwargs=gated_kwargs)
    transfer_state(source, target)
    gates = [m.residual_gate for m in target.policy.modules() if getattr(m, "residual_gate", None) is not None]
    assert len(gates) == 3 and all(torch.equal(g, torch.zeros_like(g)) for g in gates)  # actor, critic, target
    env = FetchBlockConstructionEnv(n_blocks=2)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        assert np.array_equal(source.predict(obs, deterministic=True)[0], target.predict(obs, deterministic=True)[0])
    names = dict(target.actor.named_parameters())
    for name, param in source.actor.named_parameters():  # Adam moments follow their parameter by name
        expected = source.actor.optimizer.state[param]["exp_avg"]
        torch.testing.assert_close(target.actor.optimizer.state[names[name]]["exp_avg"], expected, rtol=0, atol=0)
    assert names["features_extractor.gnn.residual_gate"] not in target.actor.optimizer.state
    assert torch.equal(target.log_ent_coef, source.log_ent_coef)
    target.learn(160)  # and it trains (50 gradient steps), gates included
    assert any((g.abs() > 0).any() for g in gates)
    mean_pooling = dict(TINY, features_extractor_kwargs=dict(TINY["features_extractor_kwargs"], pooling="mean"))
    with pytest.raises(KeyError, match="state dict keys that do not match: .*pool.gate.weight"):
        transfer_state(target, _her_model(policy_kwargs=mean_pooling))  # other keys than new gates
    with pytest.raises(ValueError, match=r"cannot widen actor.latent_pi.0.weight from \[16, 16\] to \[8, 16\]"):
        transfer_state(target, _her_model(policy_kwargs=dict(TINY, net_arch=[8])))  # narrower
