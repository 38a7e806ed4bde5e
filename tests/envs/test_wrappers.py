"""ScriptedTakeover: when the script takes over, what it reports, and the extra steps."""

import gymnasium as gym
import numpy as np
import pytest

from sb3_blocks.envs.scripted import PickAndPlaceScript
from sb3_blocks.envs.wrappers import EXECUTED_ACTION, ScriptedTakeover
from tests.envs.helpers import Recorder, env_id

E1 = env_id(1, reward_type="Incremental")
E3 = env_id(3, reward_type="Incremental", stack_only=True)
STILL = np.zeros(4, dtype=np.float32)  # an agent that never moves: the reward never rises


def test_a_stalled_guided_episode_is_taken_over_after_stall_steps():
    """The first step sets the best reward; ``stall_steps`` more without a better one and the
    script acts from the next step on, reporting the action that reached the env."""
    inner = Recorder(gym.make(E3))
    env = ScriptedTakeover(inner, probability=1.0, stall_steps=7, noise=0.0)
    quiet = PickAndPlaceScript(table_height=env.unwrapped.height_offset)
    obs, _ = env.reset(seed=0)
    scripted = []
    for _ in range(30):
        expected = quiet(obs)
        obs, _, _, _, info = env.step(STILL)
        scripted.append(bool(info.get("scripted")))
        if info.get("scripted"):
            np.testing.assert_array_equal(info[EXECUTED_ACTION], inner.actions[-1])
            np.testing.assert_array_equal(info[EXECUTED_ACTION], expected)
        else:
            assert EXECUTED_ACTION not in info
            np.testing.assert_array_equal(inner.actions[-1], STILL)
    assert scripted.index(True) == 8, "steps 1..8 are the agent's (best at step 1, 7 steps without better)"
    assert all(scripted[8:]), "once taken over, the script acts to the episode's end"


def test_probability_zero_never_takes_over_and_changes_nothing():
    plain, wrapped = gym.make(E3), ScriptedTakeover(gym.make(E3), probability=0.0, stall_steps=1)
    a, _ = plain.reset(seed=5)
    b, _ = wrapped.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(40):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        a, *_, info_a = plain.step(action)
        b, *_, info_b = wrapped.step(action)
        np.testing.assert_array_equal(a["observation"], b["observation"])
        assert "scripted" not in info_b
    assert not wrapped.guided


def test_the_share_of_guided_episodes_and_the_env_starts_are_kept():
    """About ``probability`` of the resets are guided, the same seeds draw the same ones, and
    the wrapper's draws leave the env's own starts as they are unwrapped."""
    plain, env = gym.make(E3), ScriptedTakeover(gym.make(E3), probability=0.3)
    guided = []
    for seed in range(200):
        obs, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(obs["observation"], plain.reset(seed=seed)[0]["observation"])
        guided.append(env.guided)
    again = ScriptedTakeover(gym.make(E3), probability=0.3)
    assert guided == [(again.reset(seed=s), again.guided)[1] for s in range(200)]
    assert 0.2 < np.mean(guided) < 0.4, np.mean(guided)


def test_extra_steps_let_the_script_finish_past_the_time_limit():
    """One block, 50-step limit, taken over at step 42: without extra steps the episode ends
    at 50 unsolved; with them it goes on until the block is placed."""
    lengths, solved = {}, {}
    for extra in (0, 60):
        env = ScriptedTakeover(gym.make(E1), probability=1.0, stall_steps=40, noise=0.0, extra_steps=extra)
        env.reset(seed=1)
        done, steps = False, 0
        while not done:
            _, _, terminated, truncated, info = env.step(STILL)
            steps += 1
            done = terminated or truncated
        lengths[extra], solved[extra] = steps, info["is_success"]
    assert lengths[0] == 50 and solved[0] == 0.0
    assert 50 < lengths[60] < 110 and solved[60] == 1.0, (lengths, solved)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"probability": 1.5}, "probability must be a share of episodes in \\[0, 1\\], got 1.5"),
        ({"stall_steps": 0}, "stall_steps must be a positive integer, got 0"),
        ({"extra_steps": -1}, "extra_steps must be an integer >= 0, got -1"),
    ],
)
def test_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ScriptedTakeover(gym.make(E1), **kwargs)


def test_a_non_construction_env_is_refused():
    with pytest.raises(ValueError, match="needs a FetchBlockConstruction env"):
        ScriptedTakeover(gym.make("Pendulum-v1"))
