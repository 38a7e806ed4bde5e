"""The envs inside SB3's HerReplayBuffer: relabelled rewards stay right, padding included."""

import numpy as np
import pytest
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.her import HerReplayBuffer

from sb3_blocks.envs.rewards import compute_reward
from tests.envs.helpers import make


def fill(buffer, vec_env, steps, seed):
    vec_env.seed(seed)
    obs = vec_env.reset()
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        action = rng.uniform(-1, 1, size=(vec_env.num_envs, 4)).astype(np.float32)
        next_obs, reward, done, infos = vec_env.step(action)
        real_next = {k: v.copy() for k, v in next_obs.items()}
        for i, d in enumerate(done):
            if d:
                for key in real_next:
                    real_next[key][i] = infos[i]["terminal_observation"][key]
        buffer.add(obs, real_next, action, reward, done, infos)
        obs = next_obs


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
def test_relabelled_rewards_match_each_samples_own_block_count(strategy):
    """A diversified env pads every episode to 3 slots; the batched compute_reward on env 0
    (whatever its current N) must give each relabelled sample the reward of its own N."""
    vec_env = DummyVecEnv([lambda: make(3, n_blocks_min=1, reward_type="Incremental", stack_only=True)] * 2)
    buffer = HerReplayBuffer(
        4000,
        vec_env.observation_space,
        vec_env.action_space,
        env=vec_env,
        n_envs=2,
        n_sampled_goal=4,
        goal_selection_strategy=strategy,
    )
    fill(buffer, vec_env, steps=400, seed=0)
    sample = buffer.sample(1024)
    obs = {k: v.cpu().numpy() for k, v in sample.next_observations.items()}
    rewards = sample.rewards.cpu().numpy().ravel()
    counts = obs["block_mask"].sum(axis=1).astype(int)
    assert len(set(counts.tolist())) >= 2, "the sample should mix block counts"
    for i, n in enumerate(counts):
        achieved = np.concatenate([obs["achieved_goal"][i, : 3 * n], obs["achieved_goal"][i, -3:]])
        desired = np.concatenate([obs["desired_goal"][i, : 3 * n], obs["desired_goal"][i, -3:]])
        np.testing.assert_array_equal(obs["achieved_goal"][i, 3 * n : 9], 0.0)
        np.testing.assert_array_equal(obs["desired_goal"][i, 3 * n : 9], 0.0)
        assert rewards[i] == np.float32(compute_reward(achieved, desired, "Incremental")), i
    # Relabelled goals are achieved goals, so some samples reach the +1 / 0 values.
    assert rewards.max() >= 0.0


def test_sac_with_her_learns_a_few_steps_on_the_diversified_env():
    env = make(2, n_blocks_min=1, reward_type="Incremental")
    model = SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
        learning_starts=120,
        batch_size=32,
        buffer_size=1000,
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
        device="cpu",
    )
    model.learn(200)
    assert model.num_timesteps == 200
    assert model.replay_buffer.size() > 0
