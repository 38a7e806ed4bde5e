"""Distillation of a trained agent into networks of another architecture
(sb3_blocks.training.distillation, ``train -i --replay-buffer --distill-steps``)."""

from __future__ import annotations

import pytest
import torch
import yaml

from sb3_blocks.models import GraphSAC, GraphSACPolicy
from sb3_blocks.models.algorithms import load_networks
from sb3_blocks.models.teacher import gaussian_kl
from sb3_blocks.train import main
from sb3_blocks.training import checkpoint as ckpt
from sb3_blocks.training.config import ConfigError
from sb3_blocks.training.distillation import distill
from sb3_blocks.training.trainer import DISTILLED_FILE, start
from tests.models.helpers import TINY, _her_model
from tests.training.helpers import ENV1, cli_args, tiny_args, write_conf

torch.set_num_threads(1)

NORMALIZED = dict(TINY, features_extractor_kwargs=dict(TINY["features_extractor_kwargs"], normalize_input=True))
#: another graph-network width and depth: nothing of the teacher's weights fits
WIDER = dict(net_arch=[24], features_extractor_kwargs=dict(embed_dim=32, n_rounds=1, heads=4, normalize_input=True))


def _gaps(teacher, student, obs, actions):
    with torch.no_grad():
        mean_t, log_std_t, _ = teacher.actor.get_action_dist_params(obs)
        mean_s, log_std_s, _ = student.actor.get_action_dist_params(obs)
        q_t = torch.cat(teacher.critic(obs, actions), dim=1)
        q_s = torch.cat(student.critic(obs, actions), dim=1)
    return float(gaussian_kl(mean_t, log_std_t, mean_s, log_std_s).mean()), float(((q_s - q_t) ** 2).mean())


def test_distillation_fits_another_architecture_to_the_teacher():
    teacher = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=NORMALIZED, learning_rate=3e-3)
    teacher.learn(teacher.learning_starts + 300)  # trained weights, normaliser statistics and alpha
    student = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=WIDER, seed=1)
    batch = teacher.replay_buffer.sample(64, env=None)
    obs, actions = batch.observations, batch.actions
    before = _gaps(teacher, student, obs, actions)
    teacher_state = {k: v.clone() for k, v in teacher.policy.state_dict().items()}
    lines = []
    report = distill(
        teacher, student, teacher.replay_buffer, steps=400, learning_rate=3e-3, log=lines.append, log_every=200
    )
    after = _gaps(teacher, student, obs, actions)
    assert after[0] < before[0] / 10 and after[1] < before[1] / 10, (before, after)
    assert (
        report.steps == 400 and report.actor_kl[1] < report.actor_kl[0] and report.critic_mse[1] < report.critic_mse[0]
    )
    assert len(lines) == 2 and lines[-1].startswith("distillation step 400/400: actor KL ")
    assert "distilled for 400 steps" in report.line()
    # the teacher is not changed; the student's targets, alpha and running statistics are set
    assert all(torch.equal(v, teacher_state[k]) for k, v in teacher.policy.state_dict().items())
    for name, value in student.critic.state_dict().items():
        assert torch.equal(value, student.critic_target.state_dict()[name]), name
    assert torch.equal(student.log_ent_coef, teacher.log_ent_coef)
    normalizer = "features_extractor.graph.normalizer.running_mean"
    assert torch.equal(student.actor.state_dict()[normalizer], teacher.actor.state_dict()[normalizer])
    assert report.statistics >= 2
    # it trains from there
    student.learn(student.learning_starts + 20)


def test_distillation_refuses_what_cannot_be_fitted():
    teacher = _her_model(cls=GraphSAC, policy=GraphSACPolicy)
    student = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=WIDER)
    with pytest.raises(ValueError, match="needs a replay buffer with transitions"):
        distill(teacher, student, steps=5)
    teacher.learn(teacher.learning_starts + 5)
    with pytest.raises(ValueError, match="steps must be an integer >= 1, got 0"):
        distill(teacher, student, teacher.replay_buffer, steps=0)
    three = _her_model(cls=GraphSAC, policy=GraphSACPolicy, policy_kwargs=dict(WIDER, n_critics=3))
    with pytest.raises(ValueError, match="the student's critics give 3 values per sample, the teacher's 2"):
        distill(teacher, three, teacher.replay_buffer, steps=1)


GRAPH = dict(policy="GraphPolicy", policy_kwargs="dict(net_arch=[16], features_extractor_kwargs=dict(embed_dim=16))")


def _teacher_run(tmp_path):
    """A finished tiny graph-policy run (its model and buffer) that the distilled runs start from."""
    conf = str(write_conf(tmp_path, **GRAPH))
    run = start(
        tiny_args(tmp_path, env=ENV1, conf_file=conf, log_folder=str(tmp_path / "teacher"), n_timesteps=300)
    ).run()
    return run / "model.zip", ckpt.latest_checkpoint(run)


WIDE_GNN = "policy_kwargs:dict(net_arch=[24], features_extractor_kwargs=dict(embed_dim=32))"


def test_a_run_distils_its_start_into_a_wider_graph_network(tmp_path, capsys):
    model_zip, checkpoint = _teacher_run(tmp_path)
    # without distillation the weights do not fit, and the error says what to do
    conf = str(tmp_path / "tiny.yml")  # the teacher's (GraphPolicy)
    refused = ["-f", str(tmp_path / "logs"), "-conf", conf, "--verbose", "0", "--env", ENV1, "-n", "50"]
    refused += ["-i", str(model_zip), "-params", WIDE_GNN]
    assert main(refused) == 2
    assert "--distill-steps" in capsys.readouterr().err
    args = [*refused, "--replay-buffer", str(checkpoint), "--distill-steps", "60", "--verbose", "1"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "distilled for 60 steps" in out, out
    run = next((tmp_path / "logs" / "sac").iterdir())
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["distill_steps"] == 60 and config["distill_lr"] == 1e-3
    distilled = load_networks(GraphSAC, run / DISTILLED_FILE)
    assert distilled.policy.actor.features_extractor.features_dim == 32
    assert distilled.num_timesteps == 0  # saved before training; the run then trained its 50 steps
    assert load_networks(GraphSAC, run / "model.zip").num_timesteps == 50


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--distill-steps", "10"], "give both"),
        (["--distill-steps", "-1"], "--distill-steps must be an integer >= 0"),
        (["--distill-steps", "10", "--distill-lr", "0"], "--distill-lr must be a number > 0"),
    ],
)
def test_distillation_flags_are_checked_before_a_run_folder_is_made(tmp_path, capsys, extra, message):
    assert main(cli_args(tmp_path, "--env", ENV1, "-n", "50", *extra)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "logs").exists()


def test_resume_refuses_distillation(tmp_path):
    from sb3_blocks.training.trainer import resume

    with pytest.raises(ConfigError, match="--distill-steps starts a new run"):
        resume(tiny_args(tmp_path, resume=str(tmp_path), distill_steps=5))
