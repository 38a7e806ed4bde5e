"""Function-preserving widening of the MLP heads (sb3_blocks.models.widening) and ``-i`` into a
run with a wider ``net_arch`` (warm_start.start_from)."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import GraphSAC, GraphSACPolicy
from sb3_blocks.models.layers import EnsembleLinear
from sb3_blocks.models.widening import widen_moments, widen_state_dict, widened_parameters
from sb3_blocks.training.config import ConfigError
from sb3_blocks.training.warm_start import start_from, transfer_state
from tests.models.helpers import TINY, _her_model, _observations

torch.set_num_threads(1)

NARROW = dict(TINY, net_arch=[16, 16])
WIDE = dict(TINY, net_arch=[40, 24])


def _mlp(widths, ensemble: bool):
    layers = []
    for fan_in, fan_out in zip(widths[:-1], widths[1:]):
        layers += [EnsembleLinear(fan_in, fan_out, 3) if ensemble else nn.Linear(fan_in, fan_out), nn.LeakyReLU()]
    return nn.Sequential(*layers[:-1])


@pytest.mark.parametrize("ensemble", [False, True])
def test_a_widened_mlp_computes_what_it_did(ensemble):
    torch.manual_seed(0)
    source, target = _mlp([5, 8, 6, 2], ensemble), _mlp([5, 20, 11, 2], ensemble)
    for parameter in source.parameters():  # biases too, so that a wrong bias shows
        nn.init.normal_(parameter)
    before = copy.deepcopy(target.state_dict())
    target.load_state_dict(widen_state_dict(source, target))
    x = torch.randn(3, 7, 5) if ensemble else torch.randn(7, 5)
    torch.testing.assert_close(target(x), source(x), rtol=1e-5, atol=1e-5)
    first = target[0].weight
    rows = (slice(None), slice(None), slice(8, None)) if ensemble else (slice(8, None),)
    assert torch.equal(first[rows], before["0.weight"][rows]), "the new units keep their initial incoming weights"
    last = target[4].weight
    new_inputs = (slice(None), slice(6, None)) if ensemble else (slice(None), slice(6, None))
    assert torch.count_nonzero(last[new_inputs]) == 0, "the outputs do not see the new units"


def test_only_wider_linear_layers_are_widened():
    assert widened_parameters(_mlp([5, 8, 2], False), _mlp([5, 8, 2], False)) == {}
    assert widened_parameters(_mlp([5, 8, 2], True), _mlp([5, 9, 2], True)) == {
        "0.weight": 2,
        "0.bias": 1,
        "2.weight": 2,
    }
    with pytest.raises(ValueError, match=r"cannot widen 0.weight from \[8, 5\] to \[4, 5\]: only the MLP heads"):
        widened_parameters(_mlp([5, 8, 2], False), _mlp([5, 4, 2], False))
    with pytest.raises(ValueError, match=r"cannot widen weight from \[2, 5, 8\] to \[3, 5, 9\]"):  # more critics
        widened_parameters(EnsembleLinear(5, 8, 2), EnsembleLinear(5, 9, 3))
    norm = nn.Sequential(nn.LayerNorm(8))
    with pytest.raises(ValueError, match=r"cannot widen 0.weight from \[8\] to \[9\]"):
        widened_parameters(norm, nn.Sequential(nn.LayerNorm(9)))


def test_widened_adam_moments_keep_the_old_entries():
    moments = {"step": torch.tensor(5.0), "exp_avg": torch.ones(2, 3), "exp_avg_sq": torch.tensor([[1.0, 2, 3]] * 2)}
    grown = widen_moments(moments, (2, 3), (4, 3))
    assert grown["step"] is moments["step"]
    assert torch.equal(grown["exp_avg"], torch.tensor([[1.0] * 3] * 2 + [[0.0] * 3] * 2))
    assert torch.equal(grown["exp_avg_sq"], torch.tensor([[1.0, 2, 3]] * 2 + [[2.0] * 3] * 2))


def _q_values(model, obs):
    actions = torch.zeros(obs["observation"].shape[0], 4)
    actions[:, 0] = 0.3
    with torch.no_grad():
        return torch.cat([*model.critic(obs, actions), *model.critic_target(obs, actions)], dim=1)


def test_a_run_with_a_wider_net_arch_starts_from_the_saved_models_function(tmp_path):
    source = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=NARROW)
    source.learn(source.learning_starts + 40)  # trained weights, Adam moments and alpha
    source.save(tmp_path / "narrow.zip")
    target = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=WIDE, seed=1)
    taken = start_from(target, tmp_path / "narrow.zip", GraphSAC, "cpu")
    assert taken is not None and "narrower MLP heads" in taken and "same function" in taken, taken
    assert "critics start fresh" not in taken  # the whole state was taken, not the actor alone
    assert target.actor.latent_pi[0].weight.shape == (40, 16) and target.critic.q_net.head[2].weight.shape == (
        2,
        40,
        24,
    )
    obs = _observations(FetchBlockConstructionEnv(n_blocks=2))
    with torch.no_grad():
        torch.testing.assert_close(
            target.policy._predict(obs, deterministic=True),
            source.policy._predict(obs, deterministic=True),
            rtol=1e-5,
            atol=1e-6,
        )
        mean_and_log_std = [model.actor.get_action_dist_params(obs)[:2] for model in (target, source)]
    for new, old in zip(*mean_and_log_std):
        torch.testing.assert_close(new, old, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(_q_values(target, obs), _q_values(source, obs), rtol=1e-5, atol=1e-5)
    assert torch.equal(target.log_ent_coef, source.log_ent_coef)
    # Adam: the old entries keep their moments, the new ones start at 0 / the tensor's mean
    new_state = target.actor.optimizer.state[target.actor.latent_pi[0].weight]
    old_state = source.actor.optimizer.state[source.actor.latent_pi[0].weight]
    assert torch.equal(new_state["exp_avg"][:16], old_state["exp_avg"])
    assert torch.count_nonzero(new_state["exp_avg"][16:]) == 0
    torch.testing.assert_close(
        new_state["exp_avg_sq"][16:], torch.full((24, 16), float(old_state["exp_avg_sq"].mean()))
    )
    assert torch.equal(new_state["step"], old_state["step"])
    # it trains, the zero weights included, and survives a save / load round trip
    mu_inputs = target.actor.mu.weight
    assert torch.count_nonzero(mu_inputs[:, 16:]) == 0
    target.learn(target.learning_starts + 30)
    assert torch.count_nonzero(target.actor.mu.weight[:, 16:]) > 0
    target.save(tmp_path / "wide.zip")
    loaded = GraphSAC.load(tmp_path / "wide.zip", env=target.get_env(), device="cpu")
    with torch.no_grad():
        assert torch.equal(
            loaded.policy._predict(obs, deterministic=True), target.policy._predict(obs, deterministic=True)
        )


def test_a_narrower_or_otherwise_different_run_is_a_one_line_error(tmp_path):
    source = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=WIDE)
    source.save(tmp_path / "wide.zip")
    narrow = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=NARROW)
    with pytest.raises(
        ConfigError, match=r"does not fit this run's policy .*cannot widen actor.latent_pi.0.weight"
    ) as error:
        start_from(narrow, tmp_path / "wide.zip", GraphSAC, "cpu")
    assert "\n" not in str(error.value)
    wider_gnn = dict(WIDE, features_extractor_kwargs=dict(TINY["features_extractor_kwargs"], embed_dim=32))
    with pytest.raises(ValueError, match="cannot widen actor.features_extractor.gnn"):
        transfer_state(source, _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=wider_gnn))


def test_a_run_with_a_fixed_ent_coef_starts_from_a_model_that_learned_it(tmp_path):
    source = _her_model(cls=GraphSAC, policy=GraphSACPolicy, ent_coef="auto_0.5")
    source.save(tmp_path / "auto.zip")
    target = _her_model(cls=GraphSAC, policy=GraphSACPolicy, ent_coef=0.03, seed=3)
    taken = start_from(target, tmp_path / "auto.zip", GraphSAC, "cpu")
    assert taken is not None and "keeps its fixed ent_coef 0.03" in taken
    assert target.log_ent_coef is None and float(target.ent_coef_tensor) == pytest.approx(0.03)
    for name, value in source.policy.state_dict().items():
        assert torch.equal(target.policy.state_dict()[name], value), name
