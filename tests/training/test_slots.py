"""Widening a replay buffer to more block slots: the same buffer the wider env would fill."""

import copy

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.her import HerReplayBuffer

from sb3_blocks.training.slots import widen_buffer, widening_problem
from tests.training.helpers import ENV2

ENV_1TO2 = ENV2.replace("_2Blocks_", "_1to2Blocks_").replace("FalseStackonly", "TrueStackonly")


def fill(buffer, env, steps, seed=3):
    """Random actions from ``env.reset(seed)``; returns the observations seen, in order."""
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=seed)
    seen = []
    for _ in range(steps):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        new, reward, terminated, truncated, info = env.step(action)
        if buffer is not None:  # as a VecEnv reports it: done at either end, timeouts marked
            batch = {k: v[None] for k, v in obs.items()}, {k: v[None] for k, v in new.items()}
            info = {**info, "TimeLimit.truncated": truncated and not terminated}
            buffer.add(*batch, action[None], np.array([reward]), np.array([terminated or truncated]), [info])
        seen.append((obs, new))
        obs = new
        if terminated or truncated:
            obs, _ = env.reset()
    return seen


@pytest.mark.parametrize(
    "env_id, narrow, wide",
    [
        (ENV_1TO2, {"max_blocks": 2}, {"max_blocks": 3}),  # padded 2 -> padded 3, 1 or 2 blocks
        (ENV2, {}, {"max_blocks": 4}),  # unpadded 2 -> padded 4
        (ENV2, {}, {"max_blocks": 2}),  # unpadded 2 -> padded 2: only a block_mask of ones
    ],
)
def test_widened_buffer_equals_what_the_wider_env_stores(env_id, narrow, wide):
    """The same seed and actions in the env padded to more slots give exactly the widened
    observations, at every step and across resets (episodes of 1 and 2 blocks)."""
    narrow_env, wide_env = gym.make(env_id, **narrow), gym.make(env_id, **wide)
    buffer = DictReplayBuffer(300, narrow_env.observation_space, narrow_env.action_space, device="cpu")
    fill(buffer, narrow_env, 260)
    expected = fill(None, wide_env, 260)
    assert widen_buffer(buffer, wide_env.observation_space) is True
    assert buffer.observation_space == wide_env.observation_space
    assert buffer.obs_shape == {k: s.shape for k, s in wide_env.observation_space.spaces.items()}
    for key in wide_env.observation_space.spaces:
        for stored, index in ((buffer.observations, 0), (buffer.next_observations, 1)):
            want = np.stack([pair[index][key] for pair in expected])
            assert stored[key].dtype == want.dtype
            np.testing.assert_array_equal(stored[key][:260, 0], want, err_msg=key)
    assert widen_buffer(buffer, wide_env.observation_space) is False  # already that space


def test_her_samples_of_a_widened_buffer_have_the_same_rewards_and_relabelled_goals():
    """HER relabels from the same episodes: with the same random state, the widened buffer
    under the wider env samples the same transitions, goals and rewards, re-padded."""
    narrow = DummyVecEnv([lambda: gym.make(ENV_1TO2, max_blocks=2)])
    wide = DummyVecEnv([lambda: gym.make(ENV_1TO2, max_blocks=3)])
    her = HerReplayBuffer(400, narrow.observation_space, narrow.action_space, narrow, device="cpu", n_sampled_goal=4)
    fill(her, narrow.envs[0], 350)
    widened = copy.deepcopy(her)
    widened.env = None  # set_env refuses a buffer that has one
    widen_buffer(widened, wide.observation_space)
    widened.set_env(wide)
    np.random.seed(5)
    before = her.sample(64)
    np.random.seed(5)
    after = widened.sample(64)
    np.testing.assert_array_equal(before.rewards.numpy(), after.rewards.numpy())
    assert not np.all(before.rewards.numpy() == before.rewards.numpy()[0])  # a sample that can differ
    for key in ("observation", "desired_goal", "achieved_goal"):
        old, new = before.observations[key].numpy(), after.observations[key].numpy()
        width = old.shape[1] - (3 if key != "observation" else 0)
        np.testing.assert_array_equal(new[:, :width], old[:, :width], err_msg=key)
        if key != "observation":  # the gripper slot stays last
            np.testing.assert_array_equal(new[:, -3:], old[:, -3:], err_msg=key)
        assert np.all(new[:, width : new.shape[1] - (3 if key != "observation" else 0)] == 0.0)
    np.testing.assert_array_equal(after.observations["block_mask"].numpy()[:, 2], 0.0)


@pytest.mark.parametrize(
    "source, target, message",
    [
        ({"max_blocks": 3}, {"max_blocks": 2}, "the buffer has 3 block slots, the env only 2"),
        ({}, {"env": ENV2.replace("_2Blocks_", "_3Blocks_")}, "make it padded (max_blocks: 3)"),
        ({"max_blocks": 2}, {}, "the buffer is padded (has block_mask) and the env is not"),
    ],
)
def test_a_buffer_that_cannot_be_widened_is_refused_and_left_as_it_was(source, target, message):
    source_env = gym.make(ENV2, **source)
    target_env = gym.make(target.pop("env", ENV2), **target)
    buffer = DictReplayBuffer(50, source_env.observation_space, source_env.action_space, device="cpu")
    fill(buffer, source_env, 20)
    kept = copy.deepcopy(buffer.observations)
    assert message in widening_problem(source_env.observation_space, target_env.observation_space)
    with pytest.raises(ValueError, match="cannot widen the replay buffer") as error:
        widen_buffer(buffer, target_env.observation_space)
    assert message in str(error.value) and "\n" not in str(error.value)
    assert buffer.observation_space == source_env.observation_space
    for key, value in kept.items():
        np.testing.assert_array_equal(buffer.observations[key], value)


def test_spaces_that_are_not_block_observations_are_named():
    box = gym.spaces.Dict({"observation": gym.spaces.Box(-1, 1, (7,))})
    assert "expected a FetchBlockConstruction Dict observation space" in widening_problem(
        box, gym.make(ENV2).observation_space
    )
