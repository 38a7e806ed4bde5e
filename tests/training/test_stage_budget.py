"""A curriculum stage that ends after its own ``max_steps`` env steps, whatever its success,
or at its own ``threshold``
(e.g. a 2-block stage of partial stacks before one of standard starts: BENCHMARKS.md, runs
P1F then P1FS)."""

import json

import pytest

from sb3_blocks.train import main
from sb3_blocks.training import checkpoint as ckpt
from sb3_blocks.training.config import ConfigError
from sb3_blocks.training.curriculum import Curriculum
from sb3_blocks.training.trainer import TrainArgs, resume
from tests.training.helpers import ENV1, ENV2, cli_args, write_curriculum


def budgeted(tmp_path, max_steps=130):
    """Two stages that no evaluation can end (the first evaluation would come at step 1000):
    only the first stage's ``max_steps`` moves the run on."""
    stages = [{"name": "one", "env": ENV1, "max_steps": max_steps}, {"name": "two", "env": ENV2}]
    return write_curriculum(
        tmp_path, stages, threshold=0.9, eval_episodes=2, eval_freq=1000, env_kwargs={"max_blocks": 2}
    )


def history(run):
    return json.loads((run / "stage_history.json").read_text())


def test_a_stage_ends_after_its_max_steps_and_the_next_begins_there(tmp_path, capsys):
    args = cli_args(tmp_path, "--curriculum", str(budgeted(tmp_path)), "-n", "200", "--verbose", "1")
    assert main(args) == 0
    run = next((tmp_path / "logs" / "sac").iterdir())
    first, second = history(run)
    assert (first["completed_at_step"], first["ended_by"], first["evaluations"]) == (130, "max_steps", [])
    assert (second["started_at_step"], second["completed_at_step"]) == (130, None)
    assert (run / "stages" / "stage0.zip").is_file()
    state = ckpt.read_state(ckpt.latest_checkpoint(run))
    assert (state["stage"], ckpt.read_manifest(ckpt.latest_checkpoint(run))["num_timesteps"]) == (1, 200)
    assert "stage 0 (one) ends after its max_steps 130" in capsys.readouterr().out


def test_a_resumed_run_ends_the_stage_at_the_same_step(tmp_path):
    """The budget counts from the stage's start in the stage history, not from the resume."""
    args = cli_args(tmp_path, "--curriculum", str(budgeted(tmp_path)), "-n", "100", "--save-freq", "50")
    assert main(args) == 0
    run = next((tmp_path / "logs" / "sac").iterdir())
    assert history(run)[0]["completed_at_step"] is None
    trainer = resume(TrainArgs(resume=str(run), n_timesteps=60, verbose=0))
    assert trainer.model.num_timesteps == 100 and trainer.stage_end_step == 130
    trainer.run()
    first, second = history(run)
    assert (first["completed_at_step"], first["ended_by"], second["started_at_step"]) == (130, "max_steps", 130)
    assert trainer.model.num_timesteps == 160 and trainer.stage == 1


def test_the_threshold_still_ends_a_stage_before_its_max_steps(tmp_path):
    stages = [
        # every evaluation succeeds at a 1 m distance threshold
        {"name": "one", "env": ENV1, "eval_env_kwargs": {"distance_threshold": 1.0}, "max_steps": 10_000},
        {"name": "two", "env": ENV2},
    ]
    path = write_curriculum(
        tmp_path, stages, threshold=0.9, eval_episodes=2, eval_freq=150, env_kwargs={"max_blocks": 2}
    )
    assert main(cli_args(tmp_path, "--curriculum", str(path), "-n", "200")) == 0
    run = next((tmp_path / "logs" / "sac").iterdir())
    first = history(run)[0]
    assert (first["completed_at_step"], first["ended_by"], first["success_rate"]) == (150, "threshold", 1.0)


def test_a_whole_number_written_as_a_float_is_steps(tmp_path):
    curriculum = Curriculum.from_file(str(budgeted(tmp_path, 150000.0)))
    assert curriculum.stages[0].max_steps == 150000 and isinstance(curriculum.stages[0].max_steps, int)
    assert curriculum.stages[1].max_steps is None


STEPS = "max_steps must be a positive integer (env steps)"
RATE = "threshold must be a success rate in (0, 1] (omit it for the curriculum's)"


@pytest.mark.parametrize(
    "key, value, rule",
    [("max_steps", value, STEPS) for value in (0, -5, 1.5, "10k", True)]
    + [("threshold", value, RATE) for value in (0, 1.5, -0.1, "0.9", True)],
)
def test_a_bad_stage_budget_or_threshold_is_one_line_naming_the_stage(tmp_path, capsys, key, value, rule):
    path = write_curriculum(tmp_path, [{"name": "one", "env": ENV1, key: value}, {"name": "two", "env": ENV2}])
    message = f"stage 'one': {rule}, got {value!r}"
    with pytest.raises(ConfigError) as error:
        Curriculum.from_file(str(path))
    assert str(error.value) == message
    assert main(cli_args(tmp_path, "--curriculum", str(path))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "logs").exists()


def test_a_stage_threshold_ends_that_stage_and_the_next_keeps_the_curriculums(tmp_path):
    """The curriculum never advances (threshold null), but its first stage has its own 0.9:
    its first evaluation (all successes at a 1 m distance) ends it, and the second stage,
    which inherits null, runs to the end of the budget despite the same successes."""
    stages = [
        {"name": "one", "env": ENV1, "eval_env_kwargs": {"distance_threshold": 1.0}, "threshold": 0.9},
        {"name": "two", "env": ENV1, "eval_env_kwargs": {"distance_threshold": 1.0}},
    ]
    path = write_curriculum(tmp_path, stages, threshold=None, eval_episodes=2, eval_freq=150)
    assert main(cli_args(tmp_path, "--curriculum", str(path), "-n", "460")) == 0
    run = next((tmp_path / "logs" / "sac").iterdir())
    first, second = history(run)
    assert (first["completed_at_step"], first["ended_by"], first["success_rate"]) == (150, "threshold", 1.0)
    assert second["completed_at_step"] is None and [e["success_rate"] for e in second["evaluations"]] == [1.0, 1.0]
    resumed = resume(TrainArgs(resume=str(run), n_timesteps=0, verbose=0))
    assert [s.threshold for s in resumed.curriculum.stages] == [0.9, None]
    assert resumed.curriculum.threshold_of(resumed.curriculum.stages[1]) is None


def test_a_stage_threshold_overrides_the_curriculums_for_that_stage_only(tmp_path):
    stages = [{"name": "one", "env": ENV1, "threshold": 0.95}, {"name": "two", "env": ENV2, "threshold": 1}]
    curriculum = Curriculum.from_file(str(write_curriculum(tmp_path, stages + [{"env": ENV2}], threshold=0.8)))
    assert [curriculum.threshold_of(stage) for stage in curriculum.stages] == [0.95, 1.0, 0.8]
    assert Curriculum.from_dict(curriculum.to_dict()).stages[0].threshold == 0.95
