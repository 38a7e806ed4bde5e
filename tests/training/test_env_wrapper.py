"""A stage's ``env_wrapper`` (rl-zoo3's format): the training env is wrapped, evaluations are not."""

import pytest

from sb3_blocks.envs.wrappers import ReleaseTakeover, ScriptedTakeover
from sb3_blocks.training.curriculum import Curriculum
from sb3_blocks.training.env_wrappers import parse_wrappers
from tests.training.helpers import (
    ENV1,
    assert_curriculum_refused,
    start_curriculum,
    write_conf,
    write_curriculum,
)

TAKEOVER = "sb3_blocks.envs.wrappers.ScriptedTakeover"


def wrappers_of(env):
    found = []
    while hasattr(env, "env"):
        found.append(type(env).__name__)
        env = env.env
    return found


@pytest.mark.parametrize(
    "spec, expected",
    [
        (None, []),
        (TAKEOVER, [(ScriptedTakeover, {})]),
        ({TAKEOVER: {"probability": 0.5}}, [(ScriptedTakeover, {"probability": 0.5})]),
        ([{TAKEOVER: None}, "gymnasium.wrappers.ClipAction"], None),
        (
            {"sb3_blocks.envs.wrappers.ReleaseTakeover": {"probability": 1.0, "max_releases": 3}},
            [(ReleaseTakeover, {"probability": 1.0, "max_releases": 3})],
        ),
    ],
    ids=["none", "a path", "a path with keywords", "a list", "the release"],
)
def test_the_formats_rl_zoo3_reads(spec, expected):
    parsed = parse_wrappers(spec)
    if expected is not None:
        assert parsed == expected
    else:
        assert [cls.__name__ for cls, _ in parsed] == ["ScriptedTakeover", "ClipAction"]


def test_the_training_env_is_wrapped_inside_its_monitor_and_the_evaluation_env_is_not(tmp_path):
    stages = [{"env": ENV1, "env_wrapper": [{TAKEOVER: {"probability": 1.0, "stall_steps": 3}}]}]
    curriculum = write_curriculum(tmp_path, stages, eval_episodes=1, eval_freq=10_000)
    infos = "dict(n_sampled_goal=2, goal_selection_strategy='future', copy_info_dict=True)"
    trainer = start_curriculum(tmp_path, curriculum, 200, write_conf(tmp_path, replay_buffer_kwargs=infos))
    trainer.run()
    train_chain = wrappers_of(trainer.make_train_env(0).envs[0])
    assert train_chain.index("Monitor") < train_chain.index("ScriptedTakeover"), train_chain
    assert "ScriptedTakeover" not in wrappers_of(trainer.make_eval_env().envs[0])
    kept = Curriculum.from_dict(trainer.curriculum.to_dict()).stages[0].env_wrapper
    assert kept == stages[0]["env_wrapper"], "the run's own copy of the curriculum (resume) keeps the wrapper"
    stored = trainer.model.replay_buffer.infos[:200, 0]
    assert sum(bool(info.get("scripted")) for info in stored) > 100, "the script acted in most stored steps"


@pytest.mark.parametrize(
    "spec, message",
    [
        ("ScriptedTakeover", "env_wrapper entries name a class as 'package.module.Class', got 'ScriptedTakeover'"),
        ("sb3_blocks.nowhere.Wrapper", "env_wrapper 'sb3_blocks.nowhere.Wrapper': cannot import 'sb3_blocks.nowhere'"),
        ("sb3_blocks.envs.FetchBlockConstructionEnv", "is not a gymnasium.Wrapper class in sb3_blocks.envs"),
        ({TAKEOVER: {"chance": 0.5}}, "got an unexpected keyword argument 'chance'"),
        ({TAKEOVER: [0.5]}, "keyword arguments must be a mapping, got [0.5]"),
        ({TAKEOVER: {}, "x.Y": {}}, "an env_wrapper mapping has one key (the class path)"),
    ],
)
def test_a_bad_wrapper_is_a_one_line_error_naming_the_stage(tmp_path, capsys, spec, message):
    path = write_curriculum(tmp_path, [{"name": "one", "env": ENV1, "env_wrapper": spec}])
    assert_curriculum_refused(tmp_path, capsys, path, "stage 'one'", message)
