"""A HER buffer carried into an env of another reward trains on that reward only."""

import gymnasium as gym
import numpy as np
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.her import HerReplayBuffer

from sb3_blocks.training.warm_start import hand_over, recompute_rewards

ENV2 = "FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1"


def filled_buffer(steps=200):
    """A HER buffer of ``steps`` random-action transitions of 2-block Incremental episodes."""
    env = DummyVecEnv([lambda: gym.make(ENV2, max_episode_steps=50)])
    model = SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        learning_starts=10_000,
        buffer_size=1_000,
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
    )
    model.learn(steps)
    return model.replay_buffer


def other_reward_env():
    return DummyVecEnv([lambda: gym.make(ENV2.replace("Incremental", "Block1Only"), max_episode_steps=50)])


def test_hand_over_recomputes_every_stored_reward_under_the_new_env():
    buffer = filled_buffer()
    size = buffer.size()
    old = buffer.rewards[:size, 0].copy()
    assert set(np.unique(old)) <= {-2.0, -1.0, 0.0, 1.0} and np.any(old == -2.0), "Incremental's values"
    new_env = other_reward_env()
    hand_over(buffer, new_env)
    unwrapped = new_env.envs[0].unwrapped
    achieved = buffer.next_observations["achieved_goal"][:size, 0]
    desired = buffer.observations["desired_goal"][:size, 0]
    expected = [unwrapped.compute_reward(a, d, {}) for a, d in zip(achieved, desired)]  # one by one
    np.testing.assert_array_equal(buffer.rewards[:size, 0], expected)
    assert set(np.unique(buffer.rewards[:size, 0])) <= {-1.0, 0.0}, "Block1Only's values only"
    # what SAC trains on: real and relabelled samples alike pay the new reward
    batch = buffer.sample(256, env=None)
    assert set(np.unique(batch.rewards.numpy())) <= {-1.0, 0.0}
    assert buffer.env is new_env


def test_recompute_rewards_in_chunks_equals_one_pass_and_leaves_the_rest():
    buffer = filled_buffer(150)
    env = other_reward_env()
    recompute_rewards(buffer, env)
    whole = buffer.rewards.copy()
    buffer.rewards[:] = 7.0
    recompute_rewards(buffer, env, chunk=16)
    np.testing.assert_array_equal(buffer.rewards[:150], whole[:150])
    assert np.all(buffer.rewards[150:] == 7.0), "slots never filled are not touched"


def test_recomputed_rewards_under_the_same_reward_are_the_stored_ones():
    buffer = filled_buffer(100)
    before = buffer.rewards[:100].copy()
    recompute_rewards(buffer, DummyVecEnv([lambda: gym.make(ENV2, max_episode_steps=50)]))
    np.testing.assert_array_equal(buffer.rewards[:100], before)
