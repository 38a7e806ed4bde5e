"""benchmarks/replay_by_start.py reads the newest episodes, also from a buffer that wrapped."""

import pickle

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.her import HerReplayBuffer

import sb3_blocks  # noqa: F401  (registers the envs)
from tests.benchmarks.helpers import load_script
from tests.training.helpers import ENV1


def test_the_newest_episodes_of_a_wrapped_buffer_are_read(tmp_path):
    """Seven 50-step episodes into a 250-step ring: four from the table, then three with the
    block in the gripper.  The ring then holds episodes 3..7, oldest at pos (index 100); the
    newest two (6 and 7, indices 0-99) are in-gripper starts, while the two highest indices
    hold episodes 4 (table) and 5."""
    table = gym.make(ENV1, max_blocks=2)
    gripper = gym.make(ENV1, max_blocks=2, p_start_in_gripper=1.0)
    buffer = HerReplayBuffer(
        250, table.observation_space, table.action_space, DummyVecEnv([lambda: table]), device="cpu"
    )
    for episode in range(7):
        env = table if episode < 4 else gripper
        obs, _ = env.reset(seed=episode)
        for step in range(50):
            new, _, _, _, info = env.step(np.zeros(4, dtype=np.float32))
            done = step == 49
            buffer.add(
                {k: v[None] for k, v in obs.items()},
                {k: v[None] for k, v in new.items()},
                np.zeros((1, 4), dtype=np.float32),
                np.zeros(1),
                np.array([done]),
                [{**info, "TimeLimit.truncated": done}],
            )
            obs = new
    assert buffer.full and buffer.pos == 100
    path = tmp_path / "replay_buffer.pkl"
    with open(path, "wb") as file:
        pickle.dump(buffer, file)
    script = load_script("replay_by_start")
    total, classes = script.classify(str(path), 0.4)
    assert total == 2 and {kind for _, kind in classes} == {"in_gripper"}, classes
    total, classes = script.classify(str(path), 1.0)
    kinds = sorted(kind for (_, kind), placed in classes.items() for _ in placed)
    assert total == 5 and kinds.count("in_gripper") == 3, classes  # episodes 5-7 of 3-7
