"""Every curriculum file shipped in hyperparams/curriculum/ parses, and each stage's
evaluation env fits the model its training env builds (a mismatch would only show when the
first evaluation runs, hours into a run)."""

from pathlib import Path

import pytest

from sb3_blocks.envs.registration import build_env
from sb3_blocks.training.curriculum import Curriculum

ROOT = Path(__file__).resolve().parents[2]
FILES = sorted((ROOT / "hyperparams" / "curriculum").glob("*.yml"))


def spaces(env_id, kwargs):
    env = build_env(env_id, **kwargs)
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def test_the_curricula_are_found():
    assert len(FILES) >= 9 and any(path.name == "paper.yml" for path in FILES), FILES


@pytest.mark.parametrize("path", FILES, ids=lambda path: path.name)
def test_every_stage_evaluates_on_its_training_space(path):
    curriculum = Curriculum.from_file(str(path))
    for index, stage in enumerate(curriculum.stages):
        train = spaces(stage.env, stage.env_kwargs)
        evaluation = spaces(stage.eval_env or stage.env, stage.eval_env_kwargs)
        assert train == evaluation, f"{path.name} stage {index}: training spaces {train}, evaluation {evaluation}"


def test_two_block_first_stage_shares_one_space_so_the_buffer_carries_over():
    curriculum = Curriculum.from_file(str(ROOT / "hyperparams" / "curriculum" / "two_block_first_stage.yml"))
    assert curriculum.keep_replay_buffer
    found = {str(spaces(stage.env, stage.env_kwargs)) for stage in curriculum.stages}
    assert len(found) == 1, found
