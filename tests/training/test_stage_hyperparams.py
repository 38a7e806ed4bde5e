"""A curriculum stage's own algorithm settings (``hyperparams``), e.g. a first stage at
``train_freq: 2`` before the 2-block stages at 1 (BENCHMARKS.md, twelfth session), or a
3-block stage at a longer horizon (``gamma: 0.98``, twentieth session)."""

import pytest
import yaml

from sb3_blocks.train import main
from sb3_blocks.training import checkpoint as ckpt
from sb3_blocks.training.trainer import TrainArgs, Trainer, resume, start
from tests.training.helpers import ENV1, ENV2, assert_curriculum_refused, cli_args, write_conf, write_curriculum

FIRST = {"train_freq": 2, "gradient_steps": 3, "batch_size": 8, "learning_rate": 0.01, "gamma": 0.9}


def settings(model):
    return {
        "train_freq": model.train_freq.frequency,
        "gradient_steps": model.gradient_steps,
        "batch_size": model.batch_size,
        "learning_rate": model.lr_schedule(1.0),
        "gamma": model.gamma,
        "optimizer_lr": model.actor.optimizer.param_groups[0]["lr"],
        "updates": model._n_updates,
    }


def settings_around_advance(monkeypatch):
    """A dict that gets the model's settings just before (``first``) and after (``second``)
    the run's stage advance."""
    seen = {}
    original = Trainer._advance

    def advance(self):
        seen["first"] = settings(self.model)
        result = original(self)
        seen["second"] = settings(self.model)
        return result

    monkeypatch.setattr(Trainer, "_advance", advance)
    return seen


def two_stages(tmp_path, first=FIRST):
    stages = [
        {"name": "one", "env": ENV1, "eval_env_kwargs": {"distance_threshold": 1.0}, "hyperparams": first},
        {"name": "two", "env": ENV2},
    ]
    return write_curriculum(
        tmp_path, stages, threshold=0.9, eval_episodes=2, eval_freq=150, env_kwargs={"max_blocks": 2}
    )


def test_a_stage_trains_with_its_settings_and_the_next_with_the_runs(tmp_path, monkeypatch, capsys):
    args = TrainArgs(
        curriculum=str(two_stages(tmp_path)),
        n_timesteps=300,
        conf_file=str(write_conf(tmp_path, learning_rate=0.002, gamma=0.97)),
        log_folder=str(tmp_path / "logs"),
        verbose=1,
        save_freq=0,
    )
    trainer = start(args)
    seen = settings_around_advance(monkeypatch)
    trainer.run()
    first, second, end = seen["first"], seen["second"], settings(trainer.model)
    assert {k: first[k] for k in FIRST} == FIRST and first["optimizer_lr"] == 0.01
    # 3 updates after each 2-step rollout that ends past learning_starts (120): at 122, 124,
    # ..., 148 (the rollout that ends the stage at 150 stops before its update)
    assert first["updates"] == 3 * len(range(122, 150, 2))
    # stage two is back to the run's settings (the config file's, then SB3's defaults)
    assert {k: second[k] for k in FIRST} == {
        "train_freq": 1,
        "gradient_steps": 1,
        "batch_size": 16,
        "learning_rate": 0.002,
        "gamma": 0.97,
    }
    assert end["optimizer_lr"] == 0.002 and end["updates"] - second["updates"] == 300 - 150
    assert (
        "stage 0 trains with batch_size 8, gamma 0.9, gradient_steps 3, learning_rate 0.01, train_freq 2"
        in capsys.readouterr().out
    )


def test_a_resumed_run_goes_on_with_its_stage_settings(tmp_path):
    """The settings live in the run's config.yml, so --resume applies them again, also where
    the checkpoint's model was saved with other values."""
    args = cli_args(tmp_path, "--curriculum", str(two_stages(tmp_path)), "-n", "100", "--save-freq", "50")
    assert main(args) == 0
    run = next((tmp_path / "logs" / "sac").iterdir())
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["curriculum"]["stages"][0]["hyperparams"] == FIRST
    assert config["curriculum"]["stages"][1]["hyperparams"] == {}
    trainer = resume(TrainArgs(resume=str(run), n_timesteps=20, verbose=0))
    trainer.model.train_freq, trainer.model.batch_size, trainer.model.gamma = 1, 256, 0.5  # as if saved otherwise
    trainer.model._convert_train_freq()
    trainer.run()
    assert {k: settings(trainer.model)[k] for k in FIRST} == FIRST
    assert ckpt.read_state(ckpt.latest_checkpoint(run))["stage"] == 0


@pytest.mark.parametrize(
    "first, message",
    [
        ({"tau": 0.01}, "hyperparams ['tau'] cannot change per stage; valid: train_freq, gradient_steps"),
        ({"gamma": 1.5}, "hyperparams gamma must be a number in (0, 1], got 1.5"),
        ({"gamma": 0}, "hyperparams gamma must be a number in (0, 1], got 0"),
        ({"train_freq": 0}, "hyperparams train_freq must be a positive integer (env steps between updates), got 0"),
        ({"batch_size": 1.5}, "hyperparams batch_size must be a positive integer, got 1.5"),
        ({"gradient_steps": True}, "hyperparams gradient_steps must be a positive integer, got True"),
        ({"learning_rate": "1e-3"}, "hyperparams learning_rate must be a positive number, got '1e-3'"),
        ([2], "hyperparams must be a mapping, e.g. {train_freq: 2}"),
    ],
)
def test_bad_stage_settings_are_one_line_naming_the_stage(tmp_path, capsys, first, message):
    path = two_stages(tmp_path, first)
    assert_curriculum_refused(tmp_path, capsys, path, "stage 0 of", message)


def test_stage_params_replace_every_stages_setting_and_config_yml_records_them(tmp_path, monkeypatch, capsys):
    """``--stage-params learning_rate:...`` runs a curriculum at another rate without a copy
    of its file: stage one's own 0.01 and stage two's run value both give way; the stage's
    other settings stay."""
    args = cli_args(
        tmp_path,
        "--curriculum",
        str(two_stages(tmp_path)),
        "-n",
        "300",
        "--stage-params",
        "learning_rate:5e-4",
        "--verbose",
        "1",
    )
    seen = settings_around_advance(monkeypatch)
    assert main(args) == 0
    assert seen["first"]["learning_rate"] == 5e-4 and seen["first"]["optimizer_lr"] == 5e-4
    assert seen["first"]["batch_size"] == FIRST["batch_size"] and seen["first"]["gamma"] == FIRST["gamma"]
    assert seen["second"]["learning_rate"] == 5e-4 and seen["second"]["batch_size"] == 16
    run = next((tmp_path / "logs" / "sac").iterdir())
    stages = yaml.safe_load((run / "config.yml").read_text())["curriculum"]["stages"]
    assert stages[0]["hyperparams"] == {**FIRST, "learning_rate": 5e-4}
    assert stages[1]["hyperparams"] == {"learning_rate": 5e-4}
    assert "stage 1 trains with learning_rate 0.0005" in capsys.readouterr().out


def test_stage_params_given_on_resume_apply_there_and_later_resumes_keep_them(tmp_path):
    args = cli_args(tmp_path, "--curriculum", str(two_stages(tmp_path)), "-n", "100", "--save-freq", "50")
    assert main(args) == 0
    run = next((tmp_path / "logs" / "sac").iterdir())
    config_before = (run / "config.yml").read_bytes()
    trainer = resume(TrainArgs(resume=str(run), n_timesteps=30, verbose=0, stage_hyperparams={"batch_size": 4}))
    trainer.run()
    assert settings(trainer.model)["batch_size"] == 4
    assert ckpt.read_state(ckpt.latest_checkpoint(run))["stage_hyperparams"] == {"batch_size": 4}
    assert (run / "config.yml").read_bytes() == config_before  # config.yml is never rewritten
    later = resume(TrainArgs(resume=str(run), n_timesteps=10, verbose=0, stage_hyperparams={"gamma": 0.5}))
    later.run()
    assert {k: settings(later.model)[k] for k in FIRST} == {**FIRST, "batch_size": 4, "gamma": 0.5}


@pytest.mark.parametrize(
    "item, message",
    [
        ("tau:0.01", "error: --stage-params: hyperparams ['tau'] cannot change per stage; valid: train_freq"),
        ("learning_rate:-1", "error: --stage-params: hyperparams learning_rate must be a positive number, got -1"),
        ("gamma", "error: stage hyperparameter override 'gamma' must look like key:value"),
    ],
)
def test_bad_stage_params_are_one_line_and_make_no_run(tmp_path, capsys, item, message):
    args = cli_args(tmp_path, "--curriculum", str(two_stages(tmp_path)), "-n", "100", "--stage-params", item)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == 1
    assert not (tmp_path / "logs").exists()
