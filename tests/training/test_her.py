"""MovedGoalHerReplayBuffer: no "nothing moved" relabelled goals, SB3's HER otherwise."""

import numpy as np
import pytest
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import GraphSACPolicy
from sb3_blocks.training.her import MovedGoalHerReplayBuffer

GOAL = np.array([1.4, 0.8, 0.5])


def _buffer(**kwargs) -> MovedGoalHerReplayBuffer:
    env = DummyVecEnv([lambda: FetchBlockConstructionEnv(n_blocks=1, reward_type="Block1Only")])
    return MovedGoalHerReplayBuffer(
        200,
        env.observation_space,
        env.action_space,
        env=env,
        n_sampled_goal=4,
        goal_selection_strategy="future",
        **kwargs,
    )


def _obs(block, grip):
    return {
        "observation": np.zeros((1, 25)),
        "achieved_goal": np.concatenate([block, grip])[None],
        "desired_goal": np.concatenate([GOAL, np.zeros(3)])[None],
    }


def _add_episode(buffer, blocks):
    """One 1-block episode with the given block positions (the gripper moves every step)."""
    for t in range(len(blocks) - 1):
        done = t == len(blocks) - 2
        buffer.add(
            _obs(blocks[t], [1.0, 0.5, 0.6 + 0.01 * t]),
            _obs(blocks[t + 1], [1.0, 0.5, 0.61 + 0.01 * t]),
            np.zeros((1, 4)),
            np.array([-1.0]),
            np.array([done]),
            [{"TimeLimit.truncated": done}],
        )


def test_static_goals_get_their_real_goal_back_and_moved_ones_stay():
    np.random.seed(0)
    buffer = _buffer()
    still = np.tile([1.3, 0.7, 0.425], (11, 1))  # the block never moves
    _add_episode(buffer, still)
    samples = buffer.sample(256)
    np.testing.assert_array_equal(samples.observations["desired_goal"][:, :3].numpy(), np.tile(GOAL, (256, 1)))
    assert (samples.rewards.numpy() == -1.0).all(), "the real goal is not reached: every reward is -1"

    moving = np.array([[1.3 + 0.02 * t, 0.7, 0.425] for t in range(11)])  # 2 cm per step
    buffer = _buffer()
    _add_episode(buffer, moving)
    samples = buffer.sample(512)
    goals = samples.observations["desired_goal"][:, :3].numpy()
    achieved = samples.observations["achieved_goal"][:, :3].numpy()
    relabelled = ~np.all(goals == GOAL, axis=1)
    assert 0.6 < relabelled.mean() < 0.95, "about 80% of the samples are relabelled (n_sampled_goal=4)"
    assert (np.linalg.norm(goals[relabelled] - achieved[relabelled], axis=1) > 0.01).all(), "no static goal is kept"
    # The rewards are those of the goals kept: 0 where the next block position is the goal.
    next_achieved = samples.next_observations["achieved_goal"][:, :3].numpy()
    expected = np.where(np.linalg.norm(next_achieved - goals, axis=1) <= 0.05, 0.0, -1.0)
    np.testing.assert_array_equal(samples.rewards.numpy().ravel(), expected)


def test_p_keep_static_one_is_sb3s_her():
    np.random.seed(1)
    buffer = _buffer(p_keep_static=1.0)
    _add_episode(buffer, np.tile([1.3, 0.7, 0.425], (11, 1)))
    samples = buffer.sample(512)
    relabelled = ~np.all(samples.observations["desired_goal"][:, :3].numpy() == GOAL, axis=1)
    assert 0.6 < relabelled.mean() < 0.95


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(static_threshold=-0.1), "static_threshold must be >= 0"),
        (dict(p_keep_static=2.0), "p_keep_static must be"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        _buffer(**kwargs)


def test_sac_learns_with_it_and_saves_the_class(tmp_path):
    env = FetchBlockConstructionEnv(n_blocks=1, reward_type="Block1Only")
    from gymnasium.wrappers import TimeLimit

    model = SAC(
        GraphSACPolicy,
        TimeLimit(env, 50),
        replay_buffer_class=MovedGoalHerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future", p_keep_static=0.1),
        learning_starts=60,
        batch_size=16,
        buffer_size=500,
        policy_kwargs=dict(net_arch=[16], features_extractor_kwargs=dict(embed_dim=8, heads=2, n_rounds=1)),
        seed=0,
        device="cpu",
    )
    model.learn(100)
    assert model._n_updates > 0 and isinstance(model.replay_buffer, MovedGoalHerReplayBuffer)
    model.save(tmp_path / "m.zip")
    loaded = SAC.load(tmp_path / "m.zip", env=model.get_env())
    assert isinstance(loaded.replay_buffer, MovedGoalHerReplayBuffer) and loaded.replay_buffer.p_keep_static == 0.1
