"""Every curriculum file shipped in hyperparams/curriculum/ parses, and each stage's
evaluation env fits the model its training env builds (a mismatch would only show when the
first evaluation runs, hours into a run)."""

from pathlib import Path

import pytest
import yaml

from sb3_blocks.envs.registration import build_env
from sb3_blocks.training.curriculum import Curriculum
from sb3_blocks.training.slots import widening_problem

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


def padded(path):
    raw = yaml.safe_load(path.read_text())
    return raw.get("keep_replay_buffer", True) and "max_blocks" in (raw.get("env_kwargs") or {})


#: padded curricula whose buffer should carry over into every stage
PADDED = [path for path in FILES if padded(path)]


def test_the_padded_curricula_are_found():
    names = {path.name for path in PADDED}
    assert {"two_block_first_stage.yml", "paper.yml"} <= names, names


@pytest.mark.parametrize("path", PADDED, ids=lambda path: path.name)
def test_a_padded_curriculum_carries_its_buffer_into_every_stage(path):
    # keep_replay_buffer carries the buffer between stages of one observation space, or into
    # a stage padded to more block slots (widened); any other change starts a fresh buffer
    curriculum = Curriculum.from_file(str(path))
    found = [spaces(stage.env, stage.env_kwargs) for stage in curriculum.stages]
    for index, ((before, _), (after, _)) in enumerate(zip(found, found[1:]), start=1):
        problem = None if before == after else widening_problem(before, after)
        assert problem is None, f"{path.name} stage {index}: the buffer would not carry over: {problem}"
