"""Population averaging across runs trained side by side (``--population``)."""

from __future__ import annotations

import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_blocks.envs import make_env
from sb3_blocks.train import main
from sb3_blocks.training import checkpoint as ckpt
from sb3_blocks.training import population as population_module
from sb3_blocks.training.config import ConfigError
from sb3_blocks.training.population import PopulationAveraging, newest_weights
from sb3_blocks.training.trainer import TrainArgs, resume, start
from tests.training.helpers import ENV1, cli_args, tiny_args

KWARGS = dict(policy_kwargs=dict(net_arch=[16]), buffer_size=100, learning_starts=10)


def _model(seed, steps=0):
    model = SAC("MultiInputPolicy", make_env(ENV1), seed=seed, **KWARGS)
    model.num_timesteps = steps
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def _floats(model):
    return {name: t.clone() for name, t in model.policy.state_dict().items() if torch.is_floating_point(t)}


def _run_with_checkpoint(folder, model):
    ckpt.save_checkpoint(folder, model, {"stage": 0, "env_id": ENV1}, keep=5, with_buffer=False)
    return folder


def _callback(model, runs, **kwargs):
    callback = PopulationAveraging(runs, **kwargs)
    callback.init_callback(model)
    callback.on_training_start({}, {})
    return callback


def _step_to(callback, model, steps):
    model.num_timesteps = steps
    callback.on_step()


def test_a_pull_moves_every_float_tensor_the_weight_of_the_way_to_the_mean(tmp_path):
    own, b, c = _model(0), _model(1, steps=100), _model(2, steps=80)
    runs = [_run_with_checkpoint(tmp_path / "b", b), _run_with_checkpoint(tmp_path / "c", c)]
    before, theirs = _floats(own), [_floats(b), _floats(c)]
    callback = _callback(own, runs, every=100, weight=0.25)
    assert callback.pull() == 2
    after = _floats(own)
    assert any(name.startswith("critic_target.") for name in after)
    for name, tensor in after.items():
        mean = (before[name].double() + theirs[0][name].double() + theirs[1][name].double()) / 3
        expected = (0.75 * before[name].double() + 0.25 * mean).to(tensor.dtype)
        torch.testing.assert_close(tensor, expected, rtol=0, atol=1e-6)
    # the other runs' files are only read
    assert newest_weights(runs[0])[0] == 100
    for name, tensor in newest_weights(runs[0])[1].items():
        if torch.is_floating_point(tensor):
            assert torch.equal(tensor, theirs[0][name]), name
    # weight 1: the weights become the mean
    own2 = _model(3)
    mean = {n: (t.double() + theirs[0][n].double()) / 2 for n, t in _floats(own2).items()}
    _callback(own2, runs[:1], weight=1.0).pull()
    for name, tensor in _floats(own2).items():
        torch.testing.assert_close(tensor, mean[name].to(tensor.dtype), rtol=0, atol=1e-6)


def test_nothing_changes_while_no_other_run_has_a_checkpoint_and_own_folder_is_left_out(tmp_path):
    own = _model(0)
    (tmp_path / "empty" / "checkpoints").mkdir(parents=True)
    before = _floats(own)
    callback = _callback(own, [tmp_path / "empty", tmp_path / "own"], own_dir=tmp_path / "own")
    assert callback.runs == [tmp_path / "empty"]
    assert callback.pull() == 0
    for name, tensor in _floats(own).items():
        assert torch.equal(tensor, before[name]), name


def test_pulls_fall_on_the_multiples_of_every_from_the_training_start(tmp_path, monkeypatch):
    other = _run_with_checkpoint(tmp_path / "b", _model(1, steps=10_000))
    pulls = []
    monkeypatch.setattr(PopulationAveraging, "pull", lambda self: pulls.append(self.num_timesteps) or 1)
    own = _model(0)
    callback = _callback(own, [other], every=100)
    for step in range(1, 451):
        _step_to(callback, own, step)
        if pulls and pulls[-1] == step:
            callback.last_pull = step  # what pull() records
    assert pulls == [100, 200, 300, 400]
    # a resumed run (started at 250): the next multiple, 300, is its first pull
    pulls.clear()
    own.num_timesteps = 250
    callback = _callback(own, [other], every=100)
    for step in (251, 299, 300, 301, 399, 402):
        _step_to(callback, own, step)
        if pulls and pulls[-1] == step:
            callback.last_pull = step
    assert pulls == [300, 402]  # two envs may step past a multiple: the first step after it


def test_a_pull_waits_for_the_others_to_reach_its_step_then_takes_what_there_is(tmp_path, monkeypatch):
    behind = _run_with_checkpoint(tmp_path / "b", _model(1, steps=100))
    slept = []
    clock = [0.0]
    monkeypatch.setattr(population_module.time, "monotonic", lambda: clock[0])

    def sleep(seconds):
        slept.append(seconds)
        clock[0] += seconds
        if len(slept) == 3:  # the other run writes its checkpoint at 200 meanwhile
            _run_with_checkpoint(tmp_path / "b", _model(2, steps=200))

    monkeypatch.setattr(population_module.time, "sleep", sleep)
    own = _model(0)
    callback = _callback(own, [behind], every=100, wait=60, poll=5)
    own.num_timesteps = 200
    printed = []
    callback.verbose = 1
    monkeypatch.setattr("builtins.print", lambda *args, **kwargs: printed.append(args[0]))
    assert callback.pull() == 1
    assert slept == [5, 5, 5] and "their checkpoints at 200" in printed[0]
    # never past the wait: then the older checkpoint
    slept.clear()
    own.num_timesteps = 300
    assert callback.pull() == 1
    assert sum(slept) == 60 and len(slept) == 12 and "their checkpoints at 200" in printed[-1]


def test_a_run_of_another_layout_and_bad_settings_are_refused_with_what_to_fix(tmp_path):
    wide = SAC("MultiInputPolicy", make_env(ENV1), seed=0, **{**KWARGS, "policy_kwargs": dict(net_arch=[32])})
    run = _run_with_checkpoint(tmp_path / "wide", wide)
    with pytest.raises(ValueError, match=r"population run .*wide: actor.latent_pi.0.weight is of shape \(32, "):
        _callback(_model(0), [run]).pull()
    for kwargs, message in [
        (dict(runs=[]), "needs the folder of at least one other run"),
        (dict(every=0), "every must be a positive number of env steps, got 0"),
        (dict(weight=0.0), r"weight must be in \(0, 1\], got 0.0"),
        (dict(weight=1.5), r"weight must be in \(0, 1\], got 1.5"),
        (dict(wait=-1), "wait must be >= 0 seconds, got -1"),
    ]:
        with pytest.raises(ValueError, match=message):
            PopulationAveraging(**{"runs": [run], **kwargs})


def _policy(path):
    _, params, _ = load_from_zip_file(path, load_data=False)
    return {name: t for name, t in params["policy"].items() if torch.is_floating_point(t)}


def test_two_runs_side_by_side_pull_toward_each_other_and_resume_keeps_the_population(tmp_path, capsys):
    values = dict(env=ENV1, n_timesteps=300, eval_freq=1000, eval_episodes=1, save_freq=100, keep_checkpoints=5)
    first = start(tiny_args(tmp_path, seed=0, **values))
    first_dir = first.run()
    # the second run averages with the first's checkpoints, which are all there already
    second = start(
        tiny_args(tmp_path, seed=1, population=[str(first_dir)], population_every=200, population_wait=0, **values)
    )
    assert second.population_callback().runs == [first_dir]
    pulled = []
    original = PopulationAveraging.pull

    def spy(self):
        before = _floats(self.model)
        used = original(self)
        pulled.append((self.num_timesteps, used, before, _floats(self.model)))
        return used

    PopulationAveraging.pull = spy
    try:
        second_dir = second.run()
    finally:
        PopulationAveraging.pull = original
    assert [(step, used) for step, used, _, _ in pulled] == [(200, 1)]
    _, _, before, after = pulled[0]
    theirs = _policy(first_dir / "checkpoints" / "step_000000000300" / ckpt.MODEL_FILE)  # its newest
    for name, tensor in after.items():
        expected = 0.5 * before[name].double() + 0.5 * (before[name].double() + theirs[name].double()) / 2
        torch.testing.assert_close(tensor, expected.to(tensor.dtype), rtol=0, atol=1e-6)
    # the checkpoint at the pull's step holds the weights from before it (what the others read)
    at_200 = _policy(second_dir / "checkpoints" / "step_000000000200" / ckpt.MODEL_FILE)
    for name, tensor in at_200.items():
        assert torch.equal(tensor, before[name]), name
    # --resume goes on with the population and its settings
    resumed = resume(TrainArgs(resume=str(second_dir), verbose=0))
    assert resumed.args.population == [str(first_dir)]
    assert (resumed.args.population_every, resumed.args.population_weight, resumed.args.population_wait) == (
        200,
        0.5,
        0,
    )
    resumed.close()


def test_population_flags_that_cannot_work_are_one_line_errors(tmp_path, capsys):
    run = str(tmp_path / "other")
    argv = cli_args(tmp_path, "--env", ENV1, "-n", "50", "--save-freq", "100", "--population", run)
    assert main([*argv, "--population-every", "150"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "--population-every (150) must be a multiple of --save-freq (100)" in err
    assert main([*argv, "--population-weight", "2"]) == 2
    assert r"weight must be in (0, 1], got 2.0" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="must be a multiple of --save-freq"):
        start(tiny_args(tmp_path, env=ENV1, population=[run], save_freq=0))
    assert not (tmp_path / "logs").exists()


def test_before_pull_runs_first_so_a_run_off_the_checkpoint_schedule_can_write_its_own(tmp_path, monkeypatch):
    other = _run_with_checkpoint(tmp_path / "b", _model(1, steps=100))
    events = []
    real = population_module.newest_weights
    monkeypatch.setattr(population_module, "newest_weights", lambda run: events.append("read") or real(run))
    own = _model(0, steps=30)
    callback = _callback(own, [other], every=100, before_pull=lambda: events.append("save"))
    for step in (99, 100, 101, 200):
        _step_to(callback, own, step)
    assert events == ["save", "read", "save", "read"]
