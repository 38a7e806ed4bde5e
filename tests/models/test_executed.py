"""The graph algorithms store the action an env reports as executed (ExecutedActionMixin)."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import SAC, HerReplayBuffer

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.envs.wrappers import ScriptedTakeover
from sb3_blocks.models import GraphSAC, GraphTD3
from tests.envs.helpers import Recorder

pytest.importorskip("sb3_contrib")
from sb3_blocks.models import GraphTQC  # noqa: E402


def collect(cls, steps=120):
    """``steps`` env steps of collection (no update), taken over from step 7 of each episode."""
    inner = Recorder(gym.wrappers.TimeLimit(FetchBlockConstructionEnv(n_blocks=1, reward_type="Incremental"), 50))
    env = ScriptedTakeover(inner, probability=1.0, stall_steps=5, noise=0.0)
    model = cls(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=2, goal_selection_strategy="future"),
        learning_starts=steps + 1,
        buffer_size=500,
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
        device="cpu",
    )
    model.learn(steps)
    stored = model.replay_buffer.actions[:steps, 0]
    return stored, np.array(inner.actions)


@pytest.mark.parametrize("cls", [GraphSAC, GraphTD3, GraphTQC], ids=["sac", "td3", "tqc"])
def test_the_buffer_holds_the_actions_that_reached_the_env(cls):
    stored, executed = collect(cls)
    np.testing.assert_allclose(stored, executed, atol=1e-6)


def test_sb3s_own_sac_stores_the_proposed_ones():
    """The control: without the mixin the taken-over steps store the agent's action."""
    stored, executed = collect(SAC)
    differs = np.abs(stored - executed).max(axis=1) > 1e-3
    assert differs.mean() > 0.5, "most steps are the script's; SB3 stores the random actions it proposed"
