"""The moving average of the policy's weights that a run's evaluations judge (``ema_horizon``)."""

import math

import pytest
import stable_baselines3.common.callbacks as sb3_callbacks
import torch
import yaml
from stable_baselines3.common.save_util import load_from_zip_file
from torch import nn

from sb3_blocks.train import main
from sb3_blocks.training import checkpoint as ckpt
from sb3_blocks.training.config import ConfigError
from sb3_blocks.training.curriculum import Curriculum
from sb3_blocks.training.ema import PolicyEMA
from sb3_blocks.training.trainer import TrainArgs, Trainer, resume, start
from tests.training.helpers import ENV1, ENV2, start_curriculum, tiny_args, write_conf, write_curriculum


class Tiny(nn.Module):
    def __init__(self):
        super().__init__()
        self.linear = nn.Linear(3, 2)
        self.register_buffer("running_mean", torch.zeros(3, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.int64))


def fill(module, value):
    with torch.no_grad():
        module.linear.weight.fill_(value)
        module.linear.bias.fill_(value)
        module.running_mean.fill_(value)
        module.count.fill_(int(value))


def test_the_average_weighs_a_step_k_steps_back_by_exp_minus_k_over_h():
    module = Tiny()
    fill(module, 1.0)
    ema = PolicyEMA(module, horizon=10)
    assert ema.names == ["running_mean", "linear.weight", "linear.bias"]  # floating-point tensors only
    fill(module, 3.0)
    for _ in range(7):
        ema.update()
    expected = 3.0 + (1.0 - 3.0) * math.exp(-7 / 10)
    for name, tensor in ema.average.items():
        torch.testing.assert_close(tensor, torch.full_like(tensor, expected), rtol=0, atol=1e-6, msg=name)
    # Seven parallel envs stepped once fold in the same weights as seven steps of one env.
    again = PolicyEMA(module, horizon=10)
    fill(module, 1.0)
    again.reset(module)
    fill(module, 3.0)
    again.update(steps=7)
    for name in ema.names:
        torch.testing.assert_close(again.average[name], ema.average[name], rtol=0, atol=1e-6)
    # The average is a copy: the policy's own weights are still 3.
    assert module.linear.weight.eq(3.0).all() and module.count.item() == 3
    # reset() starts again at the current weights.
    ema.reset(module)
    assert all(tensor.eq(3.0).all() for tensor in ema.average.values())
    assert repr(ema) == "PolicyEMA(horizon=10, tensors=3)"


def test_swapped_in_holds_the_average_and_then_the_weights_bit_for_bit():
    torch.manual_seed(0)
    module = Tiny()
    ema = PolicyEMA(module, horizon=4)
    with torch.no_grad():
        module.linear.weight.add_(torch.randn(2, 3))
        module.running_mean.add_(torch.randn(3, dtype=torch.float64))
    ema.update()
    before = {name: tensor.clone() for name, tensor in module.state_dict().items()}
    with ema.swapped_in():
        for name, tensor in ema.average.items():
            assert torch.equal(module.state_dict()[name], tensor), name
        assert not torch.equal(module.linear.weight, before["linear.weight"])
    for name, tensor in module.state_dict().items():
        assert torch.equal(tensor, before[name]), name
    with pytest.raises(RuntimeError, match="inside"), ema.swapped_in():
        raise RuntimeError("inside")
    for name, tensor in module.state_dict().items():
        assert torch.equal(tensor, before[name]), name  # put back after an error too


@pytest.mark.parametrize("horizon", [0, -5, "long", True])
def test_a_horizon_that_is_not_a_positive_number_is_refused(horizon):
    with pytest.raises(ValueError, match="the EMA horizon must be a positive number of env steps"):
        PolicyEMA(Tiny(), horizon)
    with pytest.raises(ConfigError, match="curriculum ema_horizon must be a positive number of env steps"):
        Curriculum.from_dict({"ema_horizon": horizon, "stages": [{"env": ENV1}]})


def test_a_saved_average_that_does_not_fit_names_the_tensor():
    ema = PolicyEMA(Tiny(), 10)
    state = Tiny().state_dict()
    state["linear.weight"] = torch.zeros(4, 3)
    with pytest.raises(ValueError, match=r"linear\.weight is of shape \(4, 3\), not \(2, 3\)"):
        ema.load_policy_state(state)
    del state["linear.bias"]
    state["linear.weight"] = torch.zeros(2, 3)
    with pytest.raises(ValueError, match="linear.bias is missing"):
        ema.load_policy_state(state)


def run_args(tmp_path, **overrides):
    values = dict(env=ENV1, n_timesteps=300, eval_freq=100, eval_episodes=1, save_freq=100, keep_checkpoints=5)
    return tiny_args(tmp_path, **{**values, **overrides})


def policy_state(path):
    _, params, _ = load_from_zip_file(path, load_data=False)
    return params["policy"]


def test_a_run_evaluates_the_average_saves_it_in_every_checkpoint_and_resumes_it(tmp_path, monkeypatch):
    trainer = start(run_args(tmp_path, ema_horizon=50))
    judged = []
    evaluate = sb3_callbacks.evaluate_policy

    def spy(model, *args, **kwargs):
        state = model.policy.state_dict()
        judged.append(all(torch.equal(state[name], tensor) for name, tensor in trainer.ema.average.items()))
        return evaluate(model, *args, **kwargs)

    monkeypatch.setattr(sb3_callbacks, "evaluate_policy", spy)
    run = trainer.run()
    assert judged == [True, True, True], "every evaluation sees the average"
    # Training never sees it: the trained weights differ from the average, and model.zip holds them.
    average, trained = trainer.ema.average, trainer.model.policy.state_dict()
    assert any(not torch.equal(average[name], trained[name]) for name in average)
    for name, tensor in policy_state(run / "model.zip").items():
        assert torch.equal(tensor, trained[name]), name
    for name, tensor in average.items():
        assert torch.equal(policy_state(run / ckpt.EMA_FILE)[name], tensor), name
    # best_model.zip is what an evaluation judged: an average (never the trained weights at 300).
    best = policy_state(run / "best_model.zip")
    assert any(not torch.equal(best[name], trained[name]) for name in average)
    # Every checkpoint holds the average of its step, hashed in its manifest.
    checkpoints = ckpt.list_checkpoints(run)
    assert [ckpt.read_manifest(p)["num_timesteps"] for p in checkpoints] == [100, 200, 300]
    for path in checkpoints:
        assert ckpt.EMA_FILE in ckpt.read_manifest(path)["files"]
    latest = policy_state(checkpoints[-1] / ckpt.EMA_FILE)
    # Resume takes the saved average back bit for bit, with the run's horizon or a new one.
    resumed = resume(TrainArgs(resume=str(run), verbose=0))
    assert resumed.ema is not None and resumed.ema.horizon == 50
    for name, tensor in resumed.ema.average.items():
        assert torch.equal(tensor, latest[name]), name
    resumed.close()
    longer = resume(TrainArgs(resume=str(run), verbose=0, ema_horizon=500, n_timesteps=100))
    assert longer.ema.horizon == 500
    longer.run()
    again = resume(TrainArgs(resume=str(run), verbose=0))  # a later resume keeps the new horizon
    assert again.model.num_timesteps == 400 and again.ema.horizon == 500
    again.close()


def test_the_average_changes_what_is_evaluated_not_what_is_trained(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    plain = start(run_args(tmp_path / "a")).run()
    averaged = start(run_args(tmp_path / "b", ema_horizon=50)).run()
    a, b = policy_state(plain / "model.zip"), policy_state(averaged / "model.zip")
    for name, tensor in a.items():
        assert torch.equal(tensor, b[name]), name
    # Without ema_horizon nothing of it is written.
    assert not (plain / ckpt.EMA_FILE).exists()
    assert all(ckpt.EMA_FILE not in ckpt.read_manifest(p)["files"] for p in ckpt.list_checkpoints(plain))
    # Asked for on resume, the average starts at the checkpoint's weights and is saved from then on.
    later = resume(TrainArgs(resume=str(plain), verbose=0, ema_horizon=50, n_timesteps=50))
    assert later.ema is None
    later.run()
    assert later.ema is not None and (plain / ckpt.EMA_FILE).is_file()
    assert ckpt.EMA_FILE in ckpt.read_manifest(ckpt.latest_checkpoint(plain))["files"]


def test_a_stage_model_is_the_average_that_passed_and_the_next_stage_starts_a_new_one(tmp_path, monkeypatch):
    stages = [
        {"name": "easy", "env": ENV1, "eval_env_kwargs": {"distance_threshold": 1.0}},
        {"name": "two", "env": ENV2},
    ]
    curriculum = write_curriculum(
        tmp_path, stages, threshold=0.9, eval_episodes=2, eval_freq=150, env_kwargs={"max_blocks": 2}, ema_horizon=40
    )
    trainer = start_curriculum(tmp_path, curriculum, 300)
    seen = {}
    original = Trainer._advance

    def advance(self):
        seen["average"] = {name: t.clone() for name, t in self.ema.average.items()}
        result = original(self)
        seen["after"] = {name: t.clone() for name, t in self.ema.average.items()}
        seen["weights"] = {name: t.clone() for name, t in self.model.policy.state_dict().items()}
        return result

    monkeypatch.setattr(Trainer, "_advance", advance)
    run = trainer.run()
    assert yaml.safe_load((run / "config.yml").read_text())["curriculum"]["ema_horizon"] == 40
    passed = policy_state(run / "stages" / "stage0.zip")
    for name, tensor in seen["average"].items():
        assert torch.equal(passed[name], tensor), name
    for name, tensor in seen["after"].items():
        assert torch.equal(tensor, seen["weights"][name]), name  # restarted at the weights of the advance
    assert load_from_zip_file(run / ckpt.EMA_FILE)[0]["num_timesteps"] == 300


def test_cli_flag_and_its_bad_values(tmp_path, capsys):
    assert main(["--env", ENV1, "-conf", str(write_conf(tmp_path)), "-f", str(tmp_path), "--ema-horizon", "0"]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: curriculum ema_horizon must be a positive number of env steps (omit it for no EMA), got 0.0"
    )
    assert not any(tmp_path.glob("sac/*")), "nothing is created"
