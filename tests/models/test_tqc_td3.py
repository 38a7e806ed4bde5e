"""GraphTQCPolicy and GraphTD3Policy: shapes, invariances, N-independence, HER learning,
save / load, short names, the shipped configs and the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.utils import ConstantSchedule

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.envs.registration import build_env
from sb3_blocks.models import (
    GraphContinuousCritic,
    GraphFeaturesExtractor,
    GraphSACPolicy,
    GraphTD3,
    GraphTD3Policy,
    normal_action_noise,
)
from sb3_blocks.models.algorithms import algorithms, load_networks
from sb3_blocks.train import main
from sb3_blocks.training.config import load_file, resolve, resolve_policy, select_entry
from tests.models.helpers import TINY, _her_model, _observations, _permute_blocks
from tests.training.helpers import ENV1

pytest.importorskip("sb3_contrib")
from sb3_contrib import TQC  # noqa: E402
from sb3_contrib.tqc.policies import Actor as TQCActor  # noqa: E402

from sb3_blocks.models import GraphQuantileCritic, GraphTQC, GraphTQCPolicy  # noqa: E402

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[2]
#: TINY with fewer quantiles, for fast tests that still tell quantiles apart.
TINY_TQC = dict(TINY, n_quantiles=5)
POLICIES = {"tqc": (GraphTQCPolicy, TINY_TQC), "td3": (GraphTD3Policy, TINY)}
ALGOS = {"tqc": TQC, "td3": TD3}


def _make(name: str, env, **kwargs):
    policy_class, tiny = POLICIES[name]
    return policy_class(env.observation_space, env.action_space, ConstantSchedule(1e-3), **{**tiny, **kwargs})


def _outputs(policy, obs, actions):
    """Deterministic actions and the critics' output as one tensor (TQC: ``(B, K, Q)``, TD3: ``(B, K)``)."""
    with torch.no_grad():
        values = policy.critic(obs, actions)
        if isinstance(values, tuple):
            values = torch.cat(values, dim=1)
        return policy._predict(obs, deterministic=True), values


def _her(name: str, model_class=None, **kwargs):
    """A tiny TQC / TD3 + HER model on 2 blocks (of ``model_class``, default sb3-contrib's TQC / SB3's TD3)."""
    extra = {"action_noise": normal_action_noise(0.1)} if name == "td3" else {}
    return _her_model(
        cls=model_class or ALGOS[name],
        policy=POLICIES[name][0],
        **{"policy_kwargs": POLICIES[name][1], **extra, **kwargs},
    )


@pytest.fixture(scope="module")
def three_blocks():
    env = FetchBlockConstructionEnv(n_blocks=3, reward_type="Incremental", case="Singletower", stack_only=True)
    return env, _observations(env)


@pytest.fixture(scope="module", params=["tqc", "td3"])
def learned(request):
    """One short HER run per algorithm (200 steps, 90 gradient steps), with the weights before it."""
    model = _her(request.param)
    before = {name: p.detach().clone() for name, p in model.policy.named_parameters()}
    model.learn(200)
    return request.param, model, before


# ---------------------------------------------------------------------------- structure
def test_tqc_structure_and_quantile_shape(three_blocks):
    env, obs = three_blocks
    policy = _make("tqc", env)
    assert isinstance(policy.actor, TQCActor)
    assert isinstance(policy.actor.features_extractor, GraphFeaturesExtractor)
    for critic in (policy.critic, policy.critic_target):
        assert isinstance(critic, GraphQuantileCritic)
        assert critic.n_critics == 2 and critic.n_quantiles == 5 and critic.quantiles_total == 10
    assert policy.critic.q_net.gnn.embed.in_features == 28 + 4  # the action is in every node
    for p, q in zip(policy.critic.parameters(), policy.critic_target.parameters()):
        assert torch.equal(p, q) and p is not q
    assert not policy.critic_target.training
    actions = policy.actor(obs)
    assert actions.shape == (4, 4) and torch.all(actions.abs() <= 1)
    quantiles = policy.critic(obs, actions)
    assert quantiles.shape == (4, 2, 5)  # sb3-contrib's Critic.forward: (batch, n_critics, n_quantiles)
    assert torch.equal(policy.critic.q1_forward(obs, actions), quantiles[:, 0])
    assert not torch.allclose(quantiles[:, :, 0], quantiles[:, :, 1])  # distinct quantile outputs
    assert _make("tqc", env, n_quantiles=25).critic(obs, actions).shape == (4, 2, 25)
    # Saved with the model: the graph options and TQC's own.
    saved = policy._get_constructor_parameters()
    assert saved["n_quantiles"] == 5 and saved["fuse_critics"] is True and saved["head_init_gain"] == 0.01


def test_tqc_unfused_critics_give_the_same_layout(three_blocks):
    env, obs = three_blocks
    policy = _make("tqc", env, fuse_critics=False, n_critics=3)
    assert len(policy.critic.q_networks) == 3 and hasattr(policy.critic, "qf2")
    actions = torch.rand(4, 4) * 2 - 1
    quantiles = policy.critic(obs, actions)
    assert quantiles.shape == (4, 3, 5)
    with torch.no_grad():
        expected = policy.critic.qf1(*policy.critic._nodes(obs, actions))[0]
    torch.testing.assert_close(quantiles[:, 1], expected, rtol=0, atol=0)


def test_tqc_critics_are_independent(three_blocks):
    env, obs = three_blocks
    policy = _make("tqc", env)
    actions = torch.rand(4, 4) * 2 - 1
    reference = policy.critic(obs, actions).detach()
    with torch.no_grad():  # perturb only the second critic's (stacked) weights
        for param in policy.critic.q_net.parameters():
            param[1].add_(0.1)
    changed = policy.critic(obs, actions).detach()
    assert torch.equal(changed[:, 0], reference[:, 0]) and not torch.allclose(changed[:, 1], reference[:, 1])


def test_td3_structure(three_blocks):
    env, obs = three_blocks
    policy = _make("td3", env)
    for actor in (policy.actor, policy.actor_target):
        assert isinstance(actor.features_extractor, GraphFeaturesExtractor)
    assert policy.actor.features_extractor is not policy.actor_target.features_extractor
    for a, b in zip(policy.actor.parameters(), policy.actor_target.parameters()):
        assert torch.equal(a, b) and a is not b
    for critic in (policy.critic, policy.critic_target):
        assert isinstance(critic, GraphContinuousCritic) and critic.n_outputs == 1
    assert policy.critic.q_net.gnn.embed.in_features == 28 + 4
    actions = policy.actor(obs)
    assert actions.shape == (4, 4) and torch.all(actions.abs() <= 1)
    q1, q2 = policy.critic(obs, actions)
    assert q1.shape == q2.shape == (4, 1) and not torch.allclose(q1, q2)


def test_initial_actions_are_near_zero(three_blocks):
    env, obs = three_blocks
    torch.manual_seed(0)
    assert _make("td3", env, net_arch=[64, 64, 64]).actor(obs).abs().max() < 0.05
    mean, log_std, _ = _make("tqc", env, net_arch=[64, 64, 64]).actor.get_action_dist_params(obs)
    assert mean.abs().max() < 0.05 and log_std.abs().max() < 0.05


def test_bad_arguments_are_refused(three_blocks):
    env, _ = three_blocks
    for name in POLICIES:
        with pytest.raises(ValueError, match="share_features_extractor=False"):
            _make(name, env, share_features_extractor=True)
        with pytest.raises(ValueError, match="unknown critic_graph_kwargs"):
            _make(name, env, critic_graph_kwargs=dict(depth=3))
    with pytest.raises(ValueError, match="n_quantiles >= 1"):
        _make("tqc", env, n_quantiles=0)
    with pytest.raises(ValueError, match="std >= 0"):
        normal_action_noise(-0.1)


def test_every_tqc_parameter_gets_a_gradient(three_blocks):
    env, obs = three_blocks
    policy = _make("tqc", env)
    actions = torch.rand(4, 4) * 2 - 1
    (policy.critic(obs, actions) - torch.randn(4, 1, 5)).square().mean().backward()
    for name, param in policy.critic.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, f"critic parameter {name} got no gradient"
    actions_pi, log_prob = policy.actor.action_log_prob(obs)
    (0.1 * log_prob - policy.critic(obs, actions_pi).mean(dim=(1, 2))).mean().backward()
    for name, param in policy.actor.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, f"actor parameter {name} got no gradient"


# ---------------------------------------------------------------------------- invariances
@pytest.mark.parametrize("name", ["tqc", "td3"])
def test_permuting_blocks_changes_nothing(three_blocks, name):
    env, obs = three_blocks
    torch.manual_seed(1)
    policy = _make(name, env, net_arch=[64, 64, 64], features_extractor_kwargs={})  # the full-size network
    actions = torch.rand(4, 4) * 2 - 1
    ref_action, ref_values = _outputs(policy, obs, actions)
    for perm in ([1, 2, 0], [2, 1, 0], [0, 2, 1]):
        shuffled = _permute_blocks(obs, torch.tensor(perm))
        assert not torch.equal(shuffled["observation"], obs["observation"])
        action, values = _outputs(policy, shuffled, actions)
        torch.testing.assert_close(action, ref_action, rtol=0, atol=1e-5)
        torch.testing.assert_close(values, ref_values, rtol=0, atol=1e-5)


@pytest.mark.parametrize("name", ["tqc", "td3"])
def test_policy_for_two_blocks_loads_into_four_blocks(name):
    small_env, big_env = FetchBlockConstructionEnv(n_blocks=2), FetchBlockConstructionEnv(n_blocks=4)
    small, big = _make(name, small_env), _make(name, big_env)
    big.load_state_dict(small.state_dict(), strict=True)
    obs = _observations(big_env, n=2)
    action, values = _outputs(big, obs, torch.zeros(2, 4))
    assert action.shape == (2, 4) and values.shape == ((2, 2, 5) if name == "tqc" else (2, 2))
    assert torch.isfinite(action).all() and torch.isfinite(values).all()
    # And back: the weights that ran 4 blocks give the 2-block policy's own answers.
    back = _make(name, small_env)
    back.load_state_dict(big.state_dict(), strict=True)
    obs = _observations(small_env, n=2)
    for x, y in zip(_outputs(small, obs, torch.zeros(2, 4)), _outputs(back, obs, torch.zeros(2, 4))):
        assert torch.equal(x, y)


# ---------------------------------------------------------------------------- SB3 integration
def test_short_her_learn_updates_actor_critics_and_targets(learned):
    name, model, before = learned
    assert model._n_updates > 0 and model.num_timesteps == 200
    actor_names = [f"actor.{n}" for n, _ in model.actor.named_parameters()]
    moved = [n for n in actor_names if not torch.equal(before[n], model.policy.get_parameter(n))]
    assert moved == actor_names  # TD3 too: its delayed actor updates ran 45 times
    critic_names = [f"critic.{n}" for n, _ in model.critic.named_parameters()]
    assert all(not torch.equal(before[n], model.policy.get_parameter(n)) for n in critic_names)
    # Target networks follow by Polyak averaging: moved, but not equal to the online ones.
    targets = [(model.critic, model.critic_target)] + ([(model.actor, model.actor_target)] if name == "td3" else [])
    for online, target in targets:
        assert any(not torch.equal(p, q) for p, q in zip(online.parameters(), target.parameters()))
    target_names = [f"critic_target.{n}" for n, _ in model.critic_target.named_parameters()]
    assert any(not torch.equal(before[n], model.policy.get_parameter(n)) for n in target_names)


def test_save_load_round_trip_gives_identical_actions(learned, tmp_path):
    name, model, _ = learned
    path = tmp_path / f"graph_{name}.zip"
    model.save(path)
    loaded = ALGOS[name].load(path, env=model.get_env(), device="cpu")
    assert type(loaded.policy) is POLICIES[name][0]
    assert loaded.policy.critic_graph_kwargs == model.policy.critic_graph_kwargs
    saved, restored = model.policy.state_dict(), loaded.policy.state_dict()
    assert list(saved) == list(restored)
    assert [key for key in saved if not torch.equal(saved[key], restored[key])] == []
    # Deterministic actions on a batch of real 2-block states (after random steps), through predict.
    batch = {key: value.numpy() for key, value in _observations(FetchBlockConstructionEnv(n_blocks=2), n=5).items()}
    expected, actual = model.predict(batch, deterministic=True)[0], loaded.predict(batch, deterministic=True)[0]
    assert expected.shape == (5, 4) and np.array_equal(expected, actual)
    assert len(np.unique(expected.round(6), axis=0)) == 5  # the states (and actions) differ


def test_short_names_without_touching_the_libraries_aliases():
    assert "GraphPolicy" not in TQC.policy_aliases and "GraphPolicy" not in TD3.policy_aliases
    for cls, policy_class, name in ((GraphTQC, GraphTQCPolicy, "tqc"), (GraphTD3, GraphTD3Policy, "td3")):
        model = _her_model(cls=cls, policy="GraphPolicy", policy_kwargs=POLICIES[name][1])
        assert type(model.policy) is policy_class


def test_config_resolves_graph_policy_per_algorithm():
    assert resolve_policy("GraphPolicy", SAC) is GraphSACPolicy
    assert resolve_policy("GraphPolicy", TQC) is GraphTQCPolicy
    assert resolve_policy("GraphPolicy", TD3) is GraphTD3Policy
    assert resolve_policy("GraphPolicy", GraphTD3) is GraphTD3Policy  # subclasses too
    assert resolve_policy("MultiInputPolicy", TQC) is TQC.policy_aliases["MultiInputPolicy"]


@pytest.mark.parametrize("name", ["tqc", "td3"])
def test_shipped_config_matches_sac_where_it_should(name):
    entry = select_entry(load_file(str(ROOT / "hyperparams" / f"{name}.yml")), ENV1)
    sac = yaml.safe_load((ROOT / "hyperparams" / "sac.yml").read_text())["default"]
    for key in ("learning_rate", "buffer_size", "batch_size", "gamma", "tau", "env_kwargs", "replay_buffer_kwargs"):
        assert entry[key] == sac[key], key
    resolved = resolve(entry, ALGOS[name])
    assert resolved["policy"] is POLICIES[name][0]
    kwargs = resolved["policy_kwargs"]
    assert kwargs["net_arch"] == [64, 64, 64] and kwargs["features_extractor_kwargs"] == {"normalize_input": True}
    if name == "tqc":
        assert kwargs["n_quantiles"] == 25 and kwargs["n_critics"] == 2
        assert resolved["top_quantiles_to_drop_per_net"] == 2
    else:
        noise = resolved["action_noise"]
        assert isinstance(noise, NormalActionNoise)
        assert np.array_equal(noise._mu, np.zeros(4)) and np.array_equal(noise._sigma, np.full(4, 0.1))


@pytest.mark.parametrize("name", ["tqc", "td3"])
def test_cli_tiny_run_with_the_shipped_config(name, tmp_path):
    params = ["learning_starts:100", "batch_size:16", "buffer_size:1000"]
    argv = ["--algo", name, "-n", "300", "-f", str(tmp_path / "logs"), "--verbose", "0", "-params", *params]
    assert main(argv) == 0
    (run,) = (tmp_path / "logs" / name).iterdir()
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["algo"] == name and config["hyperparams"]["policy"] == "GraphPolicy"
    assert config["conf_file"].endswith(f"{name}.yml")
    model = load_networks(ALGOS[name], run / "model.zip")
    assert type(model).__name__ == ALGOS[name].__name__ and type(model.policy) is POLICIES[name][0]
    assert model.num_timesteps == 300 and model._n_updates > 0
    if name == "td3":
        assert isinstance(model.action_noise, NormalActionNoise)
    stage = config["curriculum"]["stages"][0]  # the default curriculum's first stage (padded)
    obs, _ = build_env(stage["env"], **stage["env_kwargs"]).reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4,) and np.all(np.abs(action) <= 1)


def test_evaluation_loads_each_zip_as_the_algorithm_that_saved_it(learned, tmp_path):
    from sb3_blocks.evaluation import load_model

    name, model, _ = learned
    model.save(tmp_path / "model.zip")
    loaded = load_model(str(tmp_path / "model.zip"))
    # GraphTQC / GraphTD3 (the algorithms, storing executed actions), not SAC, which accepts TQC zips
    assert type(loaded) is algorithms()[name] and issubclass(type(loaded), ALGOS[name])
    assert type(loaded.policy) is POLICIES[name][0]
    obs, _ = FetchBlockConstructionEnv(n_blocks=2).reset(seed=1)
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def _state(module) -> dict:
    return {name: value.detach().clone() for name, value in module.state_dict().items()}


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_tqc_critic_warmup_trains_only_the_critics_then_everything(tmp_path):
    model = _her("tqc", critic_warmup_steps=20, model_class=GraphTQC)
    actor, critic, coef = _state(model.actor), _state(model.critic), model.log_ent_coef.detach().clone()
    model.learn(model.learning_starts + 15)  # 15 updates, all in the warm-up
    assert model._n_updates == 15
    assert _same(_state(model.actor), actor) and torch.equal(model.log_ent_coef, coef)
    assert model.actor.optimizer.state_dict()["state"] == {}, "the actor's Adam moments never moved"
    assert not _same(_state(model.critic), critic), "the critics learned"
    model.learn(10, reset_num_timesteps=False)  # updates 16..25: the warm-up ends after 20
    assert model._n_updates == 25 and not _same(_state(model.actor), actor)
    assert not torch.equal(model.log_ent_coef, coef)
    assert type(model.actor.optimizer).step is torch.optim.Adam.step and "step" not in vars(model.actor.optimizer)
    model.save(tmp_path / "tqc.zip")
    assert load_networks(GraphTQC, tmp_path / "tqc.zip").critic_warmup_steps == 20
    with pytest.raises(ValueError, match="critic_warmup_steps must be an integer >= 0"):
        _her("tqc", critic_warmup_steps=1.5, model_class=GraphTQC)


def test_a_tqc_run_from_a_sac_model_takes_its_actor_and_alpha_with_fresh_critics(tmp_path):
    from sb3_blocks.models import GraphSAC
    from sb3_blocks.training.config import ConfigError
    from sb3_blocks.training.warm_start import start_from

    sac = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=TINY)
    sac.learn(sac.learning_starts + 20)  # a trained actor, alpha and Adam moments
    sac.save(tmp_path / "sac.zip")
    tqc = _her("tqc", model_class=GraphTQC, critic_warmup_steps=7)
    critic = _state(tqc.critic)
    taken = start_from(tqc, tmp_path / "sac.zip", GraphTQC, "cpu")
    assert taken is not None and "GraphSAC model" in taken and "critics start fresh" in taken, taken
    assert "critic_warmup_steps: 7" in taken
    assert _same(_state(tqc.actor), _state(sac.actor))
    assert _same(_state(tqc.critic), critic), "the quantile critics keep their fresh weights"
    assert torch.equal(tqc.log_ent_coef, sac.log_ent_coef) and not torch.equal(sac.log_ent_coef, torch.zeros(1))
    moments = tqc.actor.optimizer.state_dict()["state"]
    assert moments and all(
        torch.equal(moments[i]["exp_avg"], s["exp_avg"]) for i, s in sac.actor.optimizer.state_dict()["state"].items()
    )
    assert tqc.num_timesteps == tqc._n_updates == 0
    obs = _observations(FetchBlockConstructionEnv(n_blocks=2))
    with torch.no_grad():
        assert torch.equal(tqc.policy._predict(obs, deterministic=True), sac.policy._predict(obs, deterministic=True))
    # and back: a SAC run from the TQC model's actor
    tqc.save(tmp_path / "tqc.zip")
    other = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=TINY, seed=1)
    assert "GraphTQC model" in start_from(other, tmp_path / "tqc.zip", GraphSAC, "cpu")
    assert _same(_state(other.actor), _state(tqc.actor))
    # the same algorithm: the whole state, no line
    again = _her("tqc", model_class=GraphTQC)
    assert start_from(again, tmp_path / "tqc.zip", GraphTQC, "cpu") is None
    assert _same(_state(again.critic), _state(tqc.critic))
    # a TD3 model has no squashed-Gaussian actor: one line naming the zip
    td3 = _her("td3")
    td3.save(tmp_path / "td3.zip")
    with pytest.raises(ConfigError, match=r"td3\.zip") as error:
        start_from(_her("tqc", model_class=GraphTQC), tmp_path / "td3.zip", GraphTQC, "cpu")
    assert "\n" not in str(error.value)
