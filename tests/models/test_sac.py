"""GraphSAC's gradient step equals SB3's SAC.train; GraphSACPolicy.set_training_mode."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.models import GraphSAC
from sb3_blocks.models.sac import foreach_polyak_update, frozen
from tests.models.helpers import TINY, _her_model

torch.set_num_threads(1)

NORMALIZED = dict(TINY, features_extractor_kwargs=dict(TINY["features_extractor_kwargs"], normalize_input=True))
GATED = dict(TINY, features_extractor_kwargs=dict(TINY["features_extractor_kwargs"], residual="gated"))


def _filled_pair(policy_kwargs, policy="GraphPolicy", **kwargs):
    """Two identical GraphSAC models (same seed) whose replay buffers hold the same 150
    random-action transitions; no gradient step taken yet."""
    models = []
    for _ in range(2):
        model = _her_model(cls=GraphSAC, policy=policy, policy_kwargs=policy_kwargs, learning_starts=10_000, **kwargs)
        model.learn(150)
        model.set_logger(Logger(folder=None, output_formats=[]))
        models.append(model)
    a, b = models
    for key in ("observation", "desired_goal", "achieved_goal"):
        np.testing.assert_array_equal(a.replay_buffer.observations[key], b.replay_buffer.observations[key])
    return a, b


def _train(model, fast: bool, steps: int, batch: int, seed: int = 7):
    torch.manual_seed(seed)
    np.random.seed(seed)
    if fast:
        model.train(steps, batch)
    else:
        SAC.train(model, steps, batch)
    return dict(model.logger.name_to_value)


def _assert_same_state(a, b):
    state_a, state_b = a.policy.state_dict(), b.policy.state_dict()
    assert state_a.keys() == state_b.keys()
    for key in state_a:  # parameters, target critics, running statistics of the normalisers
        torch.testing.assert_close(state_a[key], state_b[key], msg=lambda m, key=key: f"{key}: {m}")
    for name in ("actor", "critic"):
        opt_a, opt_b = getattr(a, name).optimizer.state_dict(), getattr(b, name).optimizer.state_dict()
        assert opt_a["state"].keys() == opt_b["state"].keys(), f"{name} optimiser holds different parameters"
        for index, slots in opt_a["state"].items():
            for slot, value in slots.items():
                where = f"{name} optimiser {slot}"
                torch.testing.assert_close(value, opt_b["state"][index][slot], msg=lambda m, w=where: f"{w}: {m}")
    torch.testing.assert_close(a.log_ent_coef, b.log_ent_coef)


@pytest.mark.parametrize(
    "policy_kwargs",
    [TINY, NORMALIZED, GATED],
    ids=["plain", "normalize_input", "gated_residual"],
)
def test_fast_step_equals_sb3_step(policy_kwargs):
    sb3, fast = _filled_pair(policy_kwargs, target_update_interval=2)
    before = {k: v.clone() for k, v in fast.policy.state_dict().items()}
    logged_sb3 = _train(sb3, fast=False, steps=4, batch=32)
    logged_fast = _train(fast, fast=True, steps=4, batch=32)
    # The same keys and values logged, and the same state after four updates.
    assert logged_fast.keys() == logged_sb3.keys()
    assert {"train/actor_loss", "train/critic_loss", "train/ent_coef", "train/ent_coef_loss", "train/n_updates"} <= set(
        logged_fast
    )
    for key, value in logged_sb3.items():
        assert logged_fast[key] == pytest.approx(value, rel=1e-5, abs=1e-7), key
    _assert_same_state(sb3, fast)
    assert fast._n_updates == sb3._n_updates == 4
    # ... and the step did something: every actor and critic parameter moved.
    after = fast.policy.state_dict()
    moved = [k for k in before if k.startswith(("actor.", "critic.")) and not torch.equal(before[k], after[k])]
    trainable = [n for n, p in fast.policy.named_parameters() if n.startswith(("actor.", "critic."))]
    assert set(trainable) <= set(moved), sorted(set(trainable) - set(moved))
    # The critics' parameters require gradients again after the frozen actor-loss pass.
    assert all(p.requires_grad for p in fast.critic.parameters())


def test_fast_step_equals_sb3_step_for_the_mlp_policy_and_a_fixed_entropy_coefficient():
    sb3, fast = _filled_pair(dict(net_arch=[16]), policy="MultiInputPolicy", ent_coef=0.1)
    logged_sb3 = _train(sb3, fast=False, steps=3, batch=32)
    logged_fast = _train(fast, fast=True, steps=3, batch=32)
    assert "train/ent_coef_loss" not in logged_fast and logged_fast.keys() == logged_sb3.keys()
    for key, value in logged_sb3.items():
        assert logged_fast[key] == pytest.approx(value, rel=1e-5, abs=1e-7), key
    _assert_same_state(sb3, fast)


def test_fast_train_false_runs_sb3s_step(monkeypatch):
    model = _her_model(cls=GraphSAC, policy="GraphPolicy", learning_starts=10_000)
    model.learn(120)
    model.set_logger(Logger(folder=None, output_formats=[]))
    calls = []
    monkeypatch.setattr(SAC, "train", lambda self, steps, batch_size=64: calls.append((steps, batch_size)))
    model.fast_train = False
    model.train(2, 16)
    assert calls == [(2, 16)]
    model.fast_train = True
    model.train(1, 16)
    assert calls == [(2, 16)] and model._n_updates == 1


def _params(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def _changed(before, module):
    """Names of the state entries of ``module`` that differ from ``before``."""
    return {k for k, v in module.state_dict().items() if not torch.equal(v, before[k])}


def test_critic_warmup_trains_only_the_critics_then_the_actor_too(tmp_path):
    model = _her_model(cls=GraphSAC, policy="GraphPolicy", learning_starts=10_000, critic_warmup_steps=5)
    model.learn(150)
    model.set_logger(Logger(folder=None, output_formats=[]))
    actor, critic, alpha = _params(model.actor), _params(model.critic), model.log_ent_coef.detach().clone()
    model.train(3, 32)
    assert _changed(actor, model.actor) == set(), "the actor moved during the critic warm-up"
    assert torch.equal(model.log_ent_coef, alpha), "the entropy coefficient moved during the warm-up"
    assert model.actor.optimizer.state_dict()["state"] == {}
    assert {k for k in _changed(critic, model.critic) if "weight" in k}, "the critics did not learn in the warm-up"
    logged = dict(model.logger.name_to_value)
    assert "train/actor_loss" not in logged and "train/ent_coef_loss" not in logged
    assert logged["train/n_updates"] == 3 and "train/critic_loss" in logged

    # Saved inside the warm-up, the loaded model goes on counting from update 3.
    model.save(tmp_path / "warm")
    loaded = GraphSAC.load(tmp_path / "warm", env=model.get_env())
    assert loaded.critic_warmup_steps == 5 and loaded._n_updates == 3
    loaded.replay_buffer = model.replay_buffer
    loaded.set_logger(Logger(folder=None, output_formats=[]))
    loaded.train(2, 32)  # updates 3 and 4: still the warm-up
    assert _changed(actor, loaded.actor) == set()
    loaded.train(1, 32)  # update 5: the actor and the coefficient learn
    assert {k for k in _changed(actor, loaded.actor) if "weight" in k}
    assert not torch.equal(loaded.log_ent_coef, alpha)
    assert "train/actor_loss" in loaded.logger.name_to_value


def test_critic_warmup_rejects_bad_values_and_sb3s_step():
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="critic_warmup_steps must be"):
            _her_model(cls=GraphSAC, policy="GraphPolicy", critic_warmup_steps=bad)
    model = _her_model(cls=GraphSAC, policy="GraphPolicy", learning_starts=10_000, critic_warmup_steps=2)
    model.learn(120)
    model.fast_train = False
    with pytest.raises(ValueError, match="needs GraphSAC's own step"):
        model.train(1, 16)


def test_warmup_actions_policy_collects_with_the_policy_before_learning_starts(tmp_path, monkeypatch):
    constant = np.array([[0.5, -0.25, 0.125, 1.0]], dtype=np.float32)
    stored = {}
    for mode in ("random", "policy"):
        model = _her_model(cls=GraphSAC, policy="GraphPolicy", learning_starts=10_000, warmup_actions=mode)
        monkeypatch.setattr(model, "predict", lambda obs, deterministic=False: (constant, None))
        model.learn(60)  # all before learning_starts: no update
        assert model._n_updates == 0
        stored[mode] = model.replay_buffer.actions[: model.replay_buffer.pos, 0]
    np.testing.assert_array_equal(stored["policy"], np.repeat(constant, 60, axis=0))
    assert not np.isclose(stored["random"], constant).all(axis=-1).any(), "SB3's warm-up should sample uniformly"
    # Saved and loaded, the model keeps the setting.
    model.save(tmp_path / "policy_warmup")
    assert GraphSAC.load(tmp_path / "policy_warmup", env=model.get_env()).warmup_actions == "policy"


def test_warmup_actions_rejects_other_values():
    for bad in ("uniform", None, 1):
        with pytest.raises(ValueError, match="warmup_actions must be one of random, policy, got"):
            _her_model(cls=GraphSAC, policy="GraphPolicy", warmup_actions=bad)


def test_the_cli_trains_with_graph_sac():
    from sb3_blocks.models.algorithms import algorithms
    from sb3_blocks.training.config import valid_keys

    assert algorithms()["sac"] is GraphSAC
    # GraphSAC takes SAC's arguments, the warm-up, behaviour-cloning and teacher ones: the config checker sees them all.
    extra = {"critic_warmup_steps", "warmup_actions", "bc_coef", "bc_batch_size", "bc_q_filter"}
    extra |= {"teacher", "teacher_coef", "teacher_steps", "teacher_warmup_steps", "teacher_divergence"}
    assert set(valid_keys(GraphSAC)) == set(valid_keys(SAC)) | extra
    assert "learning_starts" in valid_keys(GraphSAC)


def test_frozen_restores_flags_and_records_no_parameter_gradient():
    w = torch.nn.Parameter(torch.ones(3))
    v = torch.nn.Parameter(torch.ones(3), requires_grad=False)
    x = torch.ones(3, requires_grad=True)
    with frozen([w, v]):
        y = (w * x).sum()
    assert w.requires_grad and not v.requires_grad
    y.backward()
    assert w.grad is None and torch.equal(x.grad, torch.ones(3))
    with pytest.raises(RuntimeError, match="boom"), frozen([w]):
        raise RuntimeError("boom")
    assert w.requires_grad


def test_foreach_polyak_update_matches_the_formula():
    params = [torch.randn(4, 3), torch.randn(5)]
    targets = [torch.randn(4, 3), torch.randn(5)]
    expected = [0.95 * t + 0.05 * p for p, t in zip(params, targets)]
    foreach_polyak_update(params, targets, 0.05)
    for t, e in zip(targets, expected):
        torch.testing.assert_close(t, e)
    foreach_polyak_update(params, targets, 1.0)
    assert all(torch.equal(t, p) for p, t in zip(params, targets))
    with pytest.raises(ValueError, match="2 tensors into 1 targets"):
        foreach_polyak_update(params, targets[:1], 0.5)


def test_set_training_mode_sets_every_actor_and_critic_module_and_leaves_the_targets_in_eval():
    model = _her_model(cls=GraphSAC, policy="GraphPolicy")
    policy = model.policy
    for mode in (True, False, True):
        policy.set_training_mode(mode)
        assert policy.training is mode
        assert all(m.training is mode for m in [*policy.actor.modules(), *policy.critic.modules()])
        assert not any(m.training for m in policy.critic_target.modules())
    # A replaced actor is picked up (the module list is cached per actor and critic).
    policy.actor = policy.make_actor()
    policy.set_training_mode(False)
    assert not any(m.training for m in policy.actor.modules())
    policy.set_training_mode(True)
    assert all(m.training for m in policy.actor.modules())
