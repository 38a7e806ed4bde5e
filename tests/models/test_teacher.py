"""A trained policy, or the pick-and-place script, as a teacher of GraphSAC's actor
(sb3_blocks.models.teacher, kickstarting)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.envs.scripted import PickAndPlaceScript
from sb3_blocks.models import GraphSAC, GraphSACPolicy
from sb3_blocks.models.algorithms import load_networks
from sb3_blocks.models.teacher import (
    FUNNEL_SCRIPT_TEACHER,
    SCRIPT_CLIP,
    SCRIPT_STD,
    ScriptTeacherTerm,
    TeacherTerm,
    gaussian_kl,
    load_policy,
    script_actions,
    teacher_term,
)
from tests.models.helpers import TINY, _her_model, _observations

torch.set_num_threads(1)


def test_gaussian_kl_is_zero_for_equal_gaussians_and_matches_the_closed_form():
    mean, log_std = torch.tensor([[0.5, -1.0]]), torch.tensor([[0.0, -0.5]])
    torch.testing.assert_close(gaussian_kl(mean, log_std, mean, log_std), torch.zeros(1))
    # KL(N(0, 1) || N(1, 2^2)) = log 2 + (1 + 1) / 8 - 1/2
    kl = gaussian_kl(torch.zeros(1, 1), torch.zeros(1, 1), torch.ones(1, 1), torch.full((1, 1), math.log(2)))
    torch.testing.assert_close(kl, torch.tensor([math.log(2) + 0.25 - 0.5]))


def test_the_weight_decays_linearly_to_zero_or_stays():
    assert [TeacherTerm("t.zip", 2.0, 100).coef_at(n) for n in (0, 50, 100, 150)] == [2.0, 1.0, 0.0, 0.0]
    assert TeacherTerm("t.zip", 2.0).coef_at(10**6) == 2.0
    with pytest.raises(ValueError, match="teacher_coef must be a finite number > 0 with a teacher, got 0"):
        TeacherTerm("t.zip", 0)
    with pytest.raises(ValueError, match="teacher_steps must be an integer >= 0"):
        TeacherTerm("t.zip", 1.0, -1)
    with pytest.raises(ValueError, match="teacher_coef must be"):
        _her_model(cls=GraphSAC, policy=GraphSACPolicy, teacher="t.zip", teacher_coef=float("nan"))


@pytest.fixture(scope="module")
def teacher_zip(tmp_path_factory):
    model = _her_model(cls=GraphSAC, policy=GraphSACPolicy, learning_rate=3e-3)
    model.learn(model.learning_starts + 150)
    path = tmp_path_factory.mktemp("teacher") / "teacher.zip"
    model.save(path)
    return path


def _kl_to(teacher_policy, student, obs):
    with torch.no_grad():
        mean_t, log_std_t, _ = teacher_policy.actor.get_action_dist_params(obs)
        mean_s, log_std_s, _ = student.actor.get_action_dist_params(obs)
    return float(gaussian_kl(mean_t, log_std_t, mean_s, log_std_s).mean())


def test_load_policy_gives_the_saved_policy_frozen(teacher_zip):
    policy = load_policy(teacher_zip)
    saved = load_networks(GraphSAC, teacher_zip)
    for name, value in saved.policy.state_dict().items():
        assert torch.equal(policy.state_dict()[name], value), name
    assert not any(p.requires_grad for p in policy.parameters()) and not policy.training


def test_a_teacher_pulls_the_actor_toward_it_and_its_path_survives_save_and_load(teacher_zip, tmp_path):
    teacher_policy = load_policy(teacher_zip)
    students = {}
    for coef in (None, 50.0):
        kwargs = {} if coef is None else dict(teacher=str(teacher_zip), teacher_coef=coef, teacher_steps=10_000)
        student = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=TINY, seed=1, **kwargs)
        student.learn(student.learning_starts + 120)
        students[coef] = student
    obs = students[None].replay_buffer.sample(64, env=None).observations
    plain, taught = _kl_to(teacher_policy, students[None], obs), _kl_to(teacher_policy, students[50.0], obs)
    assert taught < plain / 3, (plain, taught)
    logged = students[50.0].logger.name_to_value
    assert "train/teacher_kl" in logged and 0 < logged["train/teacher_coef"] < 50.0
    students[50.0].save(tmp_path / "student.zip")
    loaded = GraphSAC.load(tmp_path / "student.zip", env=students[50.0].get_env())
    assert (loaded.teacher, loaded.teacher_coef, loaded.teacher_steps) == (str(teacher_zip), 50.0, 10_000)
    assert loaded.teacher_term is None  # the teacher is not saved with the model: it is loaded again
    loaded.replay_buffer = students[50.0].replay_buffer  # the buffer is not in the zip either
    loaded.learn(20, reset_num_timesteps=False)
    assert loaded.teacher_term is not None and loaded.teacher_term.path == str(teacher_zip)


def test_a_teacher_needs_graph_sacs_step(teacher_zip):
    model = _her_model(cls=GraphSAC, policy=GraphSACPolicy, teacher=str(teacher_zip))
    model.fast_train = False
    with pytest.raises(ValueError, match="a teacher needs GraphSAC's own step"):
        model.learn(model.learning_starts + 5)


def test_teacher_warmup_settings_are_checked():
    with pytest.raises(ValueError, match="teacher_warmup_steps=10 needs a teacher"):
        _her_model(cls=GraphSAC, policy=GraphSACPolicy, teacher_warmup_steps=10)
    with pytest.raises(ValueError, match="teacher_warmup_steps=100 must be below teacher_steps=100"):
        _her_model(cls=GraphSAC, policy=GraphSACPolicy, teacher="t.zip", teacher_steps=100, teacher_warmup_steps=100)
    with pytest.raises(ValueError, match="teacher_warmup_steps must be an integer >= 0"):
        _her_model(cls=GraphSAC, policy=GraphSACPolicy, teacher="t.zip", teacher_warmup_steps=-1)


def test_in_the_teacher_warmup_the_actor_imitates_and_the_entropy_coefficient_keeps_its_value(teacher_zip, tmp_path):
    teacher_policy = load_policy(teacher_zip)
    student = _her_model(
        cls=GraphSAC,
        policy=GraphSACPolicy,
        policy_kwargs=TINY,
        seed=1,
        teacher=str(teacher_zip),
        teacher_coef=1.0,
        teacher_warmup_steps=10_000,
        teacher_divergence="reverse",
    )
    student.learn(student.learning_starts)  # fills the buffer, no update yet
    obs = student.replay_buffer.sample(64, env=None).observations
    before = _kl_to(teacher_policy, student, obs)
    log_ent_coef = student.log_ent_coef.detach().clone()
    critic = [p.detach().clone() for p in student.critic.parameters()]
    student.learn(120, reset_num_timesteps=False)
    assert 0 < student._n_updates < 10_000
    assert torch.equal(student.log_ent_coef.detach(), log_ent_coef)
    assert any(not torch.equal(p, q) for p, q in zip(student.critic.parameters(), critic))
    logged = student.logger.name_to_value
    assert "train/actor_loss" not in logged and "train/ent_coef_loss" not in logged and "train/teacher_kl" in logged
    assert _kl_to(teacher_policy, student, obs) < before / 2
    student.save(tmp_path / "student.zip")
    loaded = GraphSAC.load(tmp_path / "student.zip", env=student.get_env())
    assert (loaded.teacher_warmup_steps, loaded.teacher_divergence) == (10_000, "reverse")
    # past the warm-up the actor follows SAC's loss too and the coefficient learns again
    loaded.replay_buffer, loaded.teacher_warmup_steps = student.replay_buffer, loaded._n_updates
    loaded.learn(20, reset_num_timesteps=False)
    assert not torch.equal(loaded.log_ent_coef.detach(), log_ent_coef)
    assert "train/actor_loss" in loaded.logger.name_to_value


def test_the_reverse_divergence_is_the_kl_from_the_student_and_is_checked(teacher_zip):
    policy = load_policy(teacher_zip)
    obs = {k: torch.as_tensor(v) for k, v in policy.observation_space.sample().items()}
    obs = {k: v.unsqueeze(0).float() for k, v in obs.items()}
    with torch.no_grad():
        mean_t, log_std_t, _ = policy.actor.get_action_dist_params(obs)
    mean, log_std = mean_t + 0.5, log_std_t - 1.0  # a student narrower than the teacher, off its mean
    forward = TeacherTerm(str(teacher_zip), 2.0).loss(obs, mean, log_std, 0)
    reverse = TeacherTerm(str(teacher_zip), 2.0, divergence="reverse").loss(obs, mean, log_std, 0)
    torch.testing.assert_close(forward, 2.0 * gaussian_kl(mean_t, log_std_t, mean, log_std).mean())
    torch.testing.assert_close(reverse, 2.0 * gaussian_kl(mean, log_std, mean_t, log_std_t).mean())
    assert not torch.allclose(forward, reverse)
    with pytest.raises(ValueError, match="teacher_divergence must be one of forward, reverse, got 'js'"):
        _her_model(cls=GraphSAC, policy=GraphSACPolicy, teacher="t.zip", teacher_divergence="js")


def test_the_script_term_is_the_kl_from_a_narrow_gaussian_on_the_scripts_noiseless_clipped_action():
    env = FetchBlockConstructionEnv(n_blocks=2)
    obs = _observations(env, n=6)
    script = PickAndPlaceScript()
    expected = np.stack(
        [script({key: value[b].numpy() for key, value in obs.items()}) for b in range(6)]
    )  # the script's own call, one state at a time (noise 0)
    labels = script_actions(script, obs)
    assert labels.shape == (6, 4) and labels.dtype == torch.float32
    np.testing.assert_allclose(labels.numpy(), expected, atol=1e-6)
    assert labels.abs().max() <= 1.0 and (labels[:, 3].abs() == 1.0).all()  # the fingers open or close
    term = ScriptTeacherTerm(3.0, steps=100)
    mean_t, log_std_t = term.gaussian(obs)
    torch.testing.assert_close(mean_t, torch.atanh(labels.clamp(-SCRIPT_CLIP, SCRIPT_CLIP)))
    torch.testing.assert_close(log_std_t, torch.full((6, 4), math.log(SCRIPT_STD)))
    assert (mean_t[:, 3].abs() - math.atanh(SCRIPT_CLIP)).abs().max() < 1e-5  # +-1 has no finite mean
    mean, log_std = torch.randn(6, 4), torch.randn(6, 4) - 1
    kl = gaussian_kl(mean_t, log_std_t, mean, log_std).mean()
    torch.testing.assert_close(term.loss(obs, mean, log_std, 0), 3.0 * kl)
    torch.testing.assert_close(term.loss(obs, mean, log_std, 50), 1.5 * kl)
    assert term.loss(obs, mean, log_std, 100) is None
    reverse = ScriptTeacherTerm(1.0, divergence="reverse").loss(obs, mean, log_std, 0)
    torch.testing.assert_close(reverse, gaussian_kl(mean, log_std, mean_t, log_std_t).mean())
    # a student on the script's Gaussian pays nothing
    torch.testing.assert_close(term.loss(obs, mean_t, log_std_t, 0), torch.tensor(0.0), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="the script teaches 4-dimensional Fetch actions, the student's are \\(3,\\)"):
        term.loss(obs, torch.zeros(6, 3), torch.zeros(6, 3), 0)
    with pytest.raises(ValueError, match="teacher_divergence must be one of forward, reverse, got 'js'"):
        _her_model(cls=GraphSAC, policy=GraphSACPolicy, teacher="script", teacher_divergence="js")
    with pytest.raises(ValueError, match="teacher_coef must be a finite number > 0 with a teacher, got -1"):
        ScriptTeacherTerm(-1)


def test_the_funnel_script_teaches_its_own_actions_and_the_model_keeps_the_choice(tmp_path):
    env = FetchBlockConstructionEnv(n_blocks=2)
    script, states = PickAndPlaceScript(), []
    observation, _ = env.reset(seed=0)
    for _ in range(16):  # the default script's approach to a block: rise, over, descend
        states.append(observation)
        observation, *_ = env.step(script(observation))
    obs = {key: torch.as_tensor(np.stack([s[key] for s in states]), dtype=torch.float32) for key in states[0]}
    term = teacher_term(FUNNEL_SCRIPT_TEACHER, 1.0)
    assert isinstance(term, ScriptTeacherTerm) and term.path == "script:funnel" and term.script.funnel
    labels = script_actions(PickAndPlaceScript(funnel=True), obs)
    torch.testing.assert_close(term.gaussian(obs)[0], torch.atanh(labels.clamp(-SCRIPT_CLIP, SCRIPT_CLIP)))
    assert not torch.allclose(labels, script_actions(PickAndPlaceScript(), obs)), "the two scripts move alike"
    with pytest.raises(
        ValueError, match=r"unknown script teacher 'script:fast': use one of \['script', 'script:funnel'\]"
    ):
        teacher_term("script:fast", 1.0)
    model = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=TINY, teacher="script:funnel")
    model.save(tmp_path / "model.zip")
    loaded = GraphSAC.load(tmp_path / "model.zip", env=model.get_env())
    assert loaded.teacher == "script:funnel" and loaded._teacher_term().script.funnel


def _script_kl(student, obs) -> float:
    with torch.no_grad():
        mean, log_std, _ = student.actor.get_action_dist_params(obs)
    mean_t, log_std_t = ScriptTeacherTerm(1.0).gaussian(obs)
    return float(gaussian_kl(mean_t, log_std_t, mean, log_std).mean())


def test_the_script_as_teacher_pulls_the_actor_to_its_actions_and_survives_save_and_load(tmp_path):
    student = _her_model(
        cls=GraphSAC,
        policy=GraphSACPolicy,
        policy_kwargs=TINY,
        seed=1,
        learning_rate=3e-3,
        teacher="script",
        teacher_coef=1.0,
        teacher_warmup_steps=10_000,
    )
    student.learn(student.learning_starts)  # fills the buffer, no update yet
    obs = student.replay_buffer.sample(64, env=None).observations
    before = _script_kl(student, obs)
    student.learn(150, reset_num_timesteps=False)
    assert _script_kl(student, obs) < before / 2, (before, _script_kl(student, obs))
    logged = student.logger.name_to_value
    assert "train/teacher_kl" in logged and "train/actor_loss" not in logged
    student.save(tmp_path / "student.zip")
    loaded = GraphSAC.load(tmp_path / "student.zip", env=student.get_env())
    assert (loaded.teacher, loaded.teacher_coef, loaded.teacher_warmup_steps) == ("script", 1.0, 10_000)
    loaded.replay_buffer = student.replay_buffer  # the buffer is not in the zip
    loaded.learn(20, reset_num_timesteps=False)
    assert isinstance(loaded.teacher_term, ScriptTeacherTerm)
