"""The observation-only pick-and-place controller (:mod:`sb3_blocks.envs.scripted`)."""

import gymnasium as gym
import numpy as np
import pytest

from sb3_blocks.envs.scripted import PickAndPlaceScript
from tests.envs.helpers import env_id, make


def run(env, script, seed, max_steps=None):
    obs, _ = env.reset(seed=seed)
    steps, done, info = 0, False, {}
    while not done and (max_steps is None or steps < max_steps):
        obs, reward, terminated, truncated, info = env.step(script(obs))
        steps += 1
        done = terminated or truncated
    return info, steps


@pytest.mark.parametrize(
    "n_blocks, kwargs, at_least",
    [
        (2, {}, 0.8),
        (3, {}, 0.8),
        (3, {"p_start_at_goal": 1.0, "p_start_above_tower": 1.0}, 0.8),
        (3, {"p_start_at_goal": 1.0, "p_start_holding_top": 1.0}, 0.8),
        (2, {"max_blocks": 4}, 0.8),
    ],
    ids=["2-block tower", "3-block tower", "from above a partial tower", "holding a placed block", "padded"],
)
def test_the_script_builds_towers_from_any_start(n_blocks, kwargs, at_least):
    """From the standard start and from the partial starts a learner stalls in (gripper above
    the placed blocks, or holding the top one), within the time limit; padded slots ignored."""
    env = gym.make(env_id(n_blocks, reward_type="Incremental", stack_only=True), **kwargs)
    script = PickAndPlaceScript(table_height=env.unwrapped.height_offset)
    successes = [run(env, script, seed)[0]["is_success"] for seed in range(10)]
    assert np.mean(successes) >= at_least, f"scripted success {np.mean(successes):.2f} < {at_least}"


def test_a_goal_in_the_air_is_held_there():
    """Stack False, one block: half the goals are in the air; the script must hold the block
    there to the end (letting go would drop it)."""
    env = make(1, reward_type="Incremental")
    script = PickAndPlaceScript(table_height=env.unwrapped.height_offset)
    in_air = solved = 0
    for seed in range(12):
        obs, _ = env.reset(seed=seed)
        air = obs["desired_goal"][2] > env.unwrapped.height_offset + 0.02
        info, _ = run(env, script, seed)
        in_air += air
        solved += bool(info["is_success"]) and air
    assert in_air >= 3, "the seeds must draw some goals in the air"
    assert solved >= in_air - 1, f"held {solved} of {in_air} goals in the air to the end"


def test_actions_are_in_the_box_and_noise_is_seeded():
    env = make(3, reward_type="Incremental", stack_only=True)
    obs, _ = env.reset(seed=0)
    quiet = PickAndPlaceScript()
    a, b = PickAndPlaceScript(noise=0.5, seed=3), PickAndPlaceScript(noise=0.5, seed=3)
    for _ in range(30):
        action = a(obs)
        assert action.shape == (4,) and action.dtype == np.float32
        assert np.all(np.abs(action) <= 1.0)
        np.testing.assert_array_equal(action, b(obs))
        assert action[3] == quiet(obs)[3], "noise moves the arm, never the fingers"
        obs, *_ = env.step(action)
    assert not np.allclose(PickAndPlaceScript(noise=0.5, seed=4)(obs), PickAndPlaceScript(noise=0.5, seed=3)(obs))


@pytest.mark.parametrize(
    "kwargs, message",
    [({"gain": 0}, "gain must be > 0"), ({"noise": -0.1}, "noise must be >= 0")],
)
def test_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PickAndPlaceScript(**kwargs)
