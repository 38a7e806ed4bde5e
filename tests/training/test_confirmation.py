"""A curriculum's ``confirm_episodes``: an evaluation that reaches the threshold is followed by
more episodes, and the stage passes only if all of them together reach it (BENCHMARKS.md,
thirty-ninth session: two polishing stages passed one evaluation of 100 at 0.91 with a
true rate of ~0.86)."""

import json

import numpy as np
import pytest
import yaml

from sb3_blocks.train import main
from sb3_blocks.training import curriculum as curriculum_module
from sb3_blocks.training.config import ConfigError
from sb3_blocks.training.curriculum import Curriculum
from sb3_blocks.training.trainer import TrainArgs, resume
from tests.training.helpers import ENV1, ENV2, cli_args, write_curriculum

#: Every evaluation episode succeeds: the block counts as placed within 1 m of its goal.
ALWAYS = {"distance_threshold": 1.0}


def two_stages(tmp_path, eval_env_kwargs=ALWAYS, **options):
    stages = [{"name": "one", "env": ENV1, "eval_env_kwargs": eval_env_kwargs}, {"name": "two", "env": ENV2}]
    options = {"threshold": 0.9, "eval_episodes": 2, "eval_freq": 150, "env_kwargs": {"max_blocks": 2}, **options}
    return write_curriculum(tmp_path, stages, **options)


def run_folder(tmp_path):
    return next((tmp_path / "logs" / "sac").iterdir())


def history(run):
    return json.loads((run / "stage_history.json").read_text())


def fake_confirmation(monkeypatch, outcomes):
    """The confirmation's episodes end with these successes (the evaluations themselves stay
    real: EvalCallback calls SB3's own ``evaluate_policy``); returns the episode counts asked for."""
    asked = []

    def evaluate(model, env, n_eval_episodes, deterministic, callback, warn):
        assert deterministic, "the confirmation must judge the deterministic policy, as the evaluation does"
        asked.append(n_eval_episodes)
        for success in outcomes[:n_eval_episodes]:
            callback({"done": True, "info": {"is_success": success}}, {})

    monkeypatch.setattr(curriculum_module, "evaluate_policy", evaluate)
    return asked


def test_a_confirmed_pass_ends_the_stage_and_records_both_rates(tmp_path, capsys):
    path = two_stages(tmp_path, confirm_episodes=3)
    assert main(cli_args(tmp_path, "--curriculum", str(path), "-n", "200", "--verbose", "1")) == 0
    run = run_folder(tmp_path)
    first, second = history(run)
    assert (first["completed_at_step"], first["ended_by"], second["started_at_step"]) == (150, "threshold", 150)
    (evaluation,) = first["evaluations"]
    assert (evaluation["success_rate"], evaluation["confirm_episodes"], evaluation["confirmed_success_rate"]) == (
        1.0,
        3,
        1.0,
    )
    # evaluations.npz keeps each evaluation's own episodes (rl-zoo3's plots read it)
    with np.load(run / "evaluations.npz") as data:
        assert data["results"].shape == (1, 2) and data["successes"].shape == (1, 2)
    assert "success 1.00 return" in capsys.readouterr().out


def test_the_log_line_says_the_pooled_rate_and_its_episode_count(tmp_path, capsys):
    path = two_stages(tmp_path, confirm_episodes=3)
    assert main(cli_args(tmp_path, "--curriculum", str(path), "-n", "200", "--verbose", "1")) == 0
    assert "success 1.00 return" in (out := capsys.readouterr().out) and "1.000 of 5 with the confirmation" in out


@pytest.mark.parametrize(
    "outcomes, pooled, passes",
    [
        # 2 evaluation successes + 7 of 8 = 9 of 10 = 0.9: passes (>=), though the 8 alone are 0.875
        ([1.0] * 7 + [0.0], 0.9, True),
        ([1.0] * 6 + [0.0, 0.0], 0.8, False),
    ],
)
def test_the_stage_passes_on_the_pooled_episodes(tmp_path, monkeypatch, outcomes, pooled, passes):
    asked = fake_confirmation(monkeypatch, outcomes)
    path = two_stages(tmp_path, confirm_episodes=8)
    assert main(cli_args(tmp_path, "--curriculum", str(path), "-n", "320")) == 0
    first = history(run_folder(tmp_path))[0]
    evaluations = first["evaluations"]
    assert evaluations[0]["success_rate"] == 1.0
    assert evaluations[0]["confirmed_success_rate"] == pytest.approx(pooled)
    if passes:
        assert (first["completed_at_step"], first["ended_by"], len(evaluations), asked) == (150, "threshold", 1, [8])
    else:  # both evaluations reached 0.9 on their 2 episodes, neither was confirmed
        assert (first["completed_at_step"], [e["step"] for e in evaluations], asked) == (None, [150, 300], [8, 8])


def test_an_evaluation_below_the_threshold_runs_no_confirmation(tmp_path, monkeypatch):
    asked = fake_confirmation(monkeypatch, [1.0] * 5)
    never = {"distance_threshold": 1e-6}  # no block ends within a micrometre of its goal
    path = two_stages(tmp_path, eval_env_kwargs=never, confirm_episodes=5)
    assert main(cli_args(tmp_path, "--curriculum", str(path), "-n", "200")) == 0
    (evaluation,) = history(run_folder(tmp_path))[0]["evaluations"]
    assert evaluation["success_rate"] == 0.0 and "confirmed_success_rate" not in evaluation and asked == []


def test_without_confirm_episodes_one_evaluation_passes_as_before(tmp_path, monkeypatch):
    asked = fake_confirmation(monkeypatch, [0.0] * 5)
    assert main(cli_args(tmp_path, "--curriculum", str(two_stages(tmp_path)), "-n", "200")) == 0
    first = history(run_folder(tmp_path))[0]
    assert (first["completed_at_step"], asked) == (150, [])
    assert "confirmed_success_rate" not in first["evaluations"][0]


def test_the_option_is_recorded_and_a_resume_can_change_it(tmp_path):
    path = two_stages(tmp_path, eval_env_kwargs={}, threshold=None)
    assert main(cli_args(tmp_path, "--curriculum", str(path), "-n", "100", "--confirm-episodes", "7")) == 0
    run = run_folder(tmp_path)
    assert yaml.safe_load((run / "config.yml").read_text())["curriculum"]["confirm_episodes"] == 7
    assert resume(TrainArgs(resume=str(run), n_timesteps=0, verbose=0)).curriculum.confirm_episodes == 7
    changed = resume(TrainArgs(resume=str(run), n_timesteps=0, verbose=0, confirm_episodes=0))
    assert changed.curriculum.confirm_episodes == 0


def test_a_whole_number_written_as_a_float_is_episodes(tmp_path):
    curriculum = Curriculum.from_file(str(two_stages(tmp_path, confirm_episodes=2e2)))
    assert curriculum.confirm_episodes == 200 and isinstance(curriculum.confirm_episodes, int)
    assert Curriculum.from_file(str(two_stages(tmp_path))).confirm_episodes == 0


RULE = "curriculum confirm_episodes must be a whole number of episodes >= 0 (0: no confirmation), got"


@pytest.mark.parametrize("value", [-1, 1.5, "200", True])
def test_a_bad_confirm_episodes_is_one_line_and_writes_nothing(tmp_path, capsys, value):
    path = two_stages(tmp_path, confirm_episodes=value)
    with pytest.raises(ConfigError) as error:
        Curriculum.from_file(str(path))
    assert str(error.value) == f"{RULE} {value!r}"
    assert main(cli_args(tmp_path, "--curriculum", str(path))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and RULE in err[0], err
    assert not (tmp_path / "logs").exists()


def test_a_bad_confirm_episodes_on_the_command_line_is_one_line(tmp_path, capsys):
    path = two_stages(tmp_path)
    assert main(cli_args(tmp_path, "--curriculum", str(path), "--confirm-episodes", "-3")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{RULE} -3" in err[0], err
    assert not (tmp_path / "logs").exists()
