"""benchmarks/failure_states.py keeps the states of failed episodes from the first placed
block on, and writes a file the env starts from."""

import numpy as np
import pytest

import sb3_blocks  # noqa: F401  (registers the envs)
from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.envs.snapshots import StartStates, get_state
from tests.benchmarks.helpers import load_script

SIMPLE2 = (
    "FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase_Simple-v1"
)


class StandStill:
    """Never moves: block 0 stays at its goal (the Simple case), block 1 never reaches its own."""

    def predict(self, obs, deterministic=True):
        return np.zeros(4, dtype=np.float32), None


@pytest.fixture
def script(monkeypatch):
    module = load_script("failure_states")
    monkeypatch.setattr(module, "load_model", lambda path: None)
    monkeypatch.setattr(module, "policy_for", lambda model, space: StandStill())
    return module


def test_every_tenth_step_of_a_failed_episode_is_kept_from_the_first_placed_block(script):
    """Block 0 is at its goal from the first step of these 100-step episodes, which all fail:
    steps 1, 11, ..., 91 of each are kept, with their episode's seed."""
    states, counts = script.failure_states("unused.zip", SIMPLE2, 2, 50, {}, every=10, after=1)
    assert counts == {"episodes": 2, "failures": 2, "failures_kept": 2, "states": 20}
    assert states.step.tolist() == list(range(1, 100, 10)) * 2
    assert states.seed.tolist() == [50] * 10 + [51] * 10
    assert states.n_blocks.tolist() == [2] * 20


def test_no_state_is_kept_before_enough_blocks_are_placed(script):
    states, counts = script.failure_states("unused.zip", SIMPLE2, 2, 50, {}, every=10, after=2)
    assert states is None
    assert counts == {"episodes": 2, "failures": 2, "failures_kept": 0, "states": 0}


def test_the_written_file_starts_episodes_of_the_env(script, tmp_path, monkeypatch, capsys):
    path = tmp_path / "failures.npz"
    script.main(
        ["unused.zip", "--env", SIMPLE2, "--episodes", "1", "--seed", "7", "--every", "50", "--output", str(path)]
    )
    assert "episodes=1  failures=1  failures_kept=1  states=2" in capsys.readouterr().out
    saved = StartStates.load(path)
    env = FetchBlockConstructionEnv(
        n_blocks=2,
        reward_type="Incremental",
        stack_only=True,
        simple_case=True,
        start_states=str(path),
        p_start_from_states=1.0,
    )
    env.reset(seed=0)
    assert any(np.array_equal(get_state(env.model, env.data), s) for s in saved.state)


def test_bad_arguments_are_one_line_errors(script):
    with pytest.raises(ValueError, match="--every must be >= 1"):
        script.failure_states("unused.zip", SIMPLE2, 1, 0, {}, every=0)
    with pytest.raises(ValueError, match="--after must be >= 0"):
        script.failure_states("unused.zip", SIMPLE2, 1, 0, {}, after=-1)
