"""The models committed in models/ load and do what models/README.md says of them."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import yaml

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.evaluation.suite import load_model, policy_for, run_episodes
from sb3_blocks.training.config import evaluate_string

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]
FIRST_STAGE = (
    "FetchBlockConstruction_1Blocks_Block1OnlyReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase-v1"
)


def test_first_stage_model_places_the_block_from_the_table():
    """models/first_stage passed the stage (0.94 on the curriculum's 100 episodes; 0.86 on
    300 fresh ones): on 20 fixed fresh episodes it places the block in most of them."""
    model = load_model(str(ROOT / "models" / "first_stage" / "model.zip"))
    assert model.num_timesteps == 190_000
    env = gym.make(FIRST_STAGE)
    episodes = run_episodes(model.policy, env, n_episodes=20, seed=100)
    rate = float(np.mean([e.success for e in episodes]))
    assert rate >= 0.7, f"models/first_stage succeeded in {rate:.2f} of 20 episodes (0.86 expected)"
    history = yaml.safe_load((ROOT / "models" / "first_stage" / "stage_history.json").read_text())
    assert history[0]["completed_at_step"] == 190_000 and history[0]["success_rate"] >= 0.9


def _value(entry):
    """A config value as the trainer resolves it (``"dict(...)"`` strings evaluated)."""
    return evaluate_string(entry) if isinstance(entry, str) and entry.startswith("dict(") else entry


def test_first_stage_residual_was_trained_with_the_shipped_network_and_the_graph_policy_runs_on_more_blocks():
    # sac.yml's network is first_stage_residual's
    config = yaml.safe_load((ROOT / "models" / "first_stage_residual" / "config.yml").read_text())
    shipped = yaml.safe_load((ROOT / "hyperparams" / "sac.yml").read_text())["default"]
    for key in ("policy", "learning_rate", "batch_size", "gamma", "tau", "policy_kwargs", "replay_buffer_kwargs"):
        trained, ours = (_value(config["hyperparams"][key]), _value(shipped[key]))
        assert trained == ours, f"models/first_stage_residual was trained with {key}={trained!r}, sac.yml has {ours!r}"
    assert config["env_kwargs"] == shipped["env_kwargs"]
    model = load_model(str(ROOT / "models" / "first_stage" / "model.zip"))
    env = gym.make(FIRST_STAGE.replace("1Blocks", "3Blocks"))
    policy = policy_for(model, env.observation_space)  # the graph policy fits 3 blocks
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs, deterministic=True)
    assert action.shape == (4,) and np.all(np.abs(action) <= 1)


TWO_BLOCK_STACK = (
    "FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1"
)


def _two_block_stack_rate(model) -> float:
    """Success of ``model`` on 20 fixed fresh 2-block stack-True standard starts (seeds from
    1000), padded to 2 slots as the 2-block models were trained."""
    env = gym.make(TWO_BLOCK_STACK, max_blocks=2)
    episodes = run_episodes(policy_for(model, env.observation_space), env, n_episodes=20, seed=1000)
    return float(np.mean([e.success for e in episodes]))


def test_two_block_stack_model_stacks_two_blocks_from_the_standard_start():
    """models/two_block_stack passed the 2-block stack-True stage (0.93 on the curriculum's
    100 episodes; 0.89 on 300 fresh ones): on 20 fixed fresh standard starts it builds the
    tower in most of them, padded to its 2 slots as it was trained."""
    model = load_model(str(ROOT / "models" / "two_block_stack" / "model.zip"))
    assert model.num_timesteps == 240_000
    rate = _two_block_stack_rate(model)
    assert rate >= 0.7, f"models/two_block_stack succeeded in {rate:.2f} of 20 episodes (0.89 expected)"
    history = yaml.safe_load((ROOT / "models" / "two_block_stack" / "stage_history.json").read_text())
    assert history[1]["completed_at_step"] == 240_000 and history[1]["success_rate"] >= 0.9
    assert history[1]["ended_by"] == "threshold"


def test_two_block_stack_v2_model_stacks_two_blocks_from_the_standard_start():
    """models/two_block_stack_v2 (run P2B5: two_block_stack trained on with a 2-block buffer
    at batch 512, 1e-4 from 48k) stacks 2 blocks in 0.92 of 900 fresh standard starts: on 20
    fixed fresh ones it builds the tower in most of them, padded to its 2 slots."""
    folder = ROOT / "models" / "two_block_stack_v2"
    model = load_model(str(folder / "model.zip"))
    assert model.num_timesteps == 78_338, (
        f"models/two_block_stack_v2 is the 78,338-step checkpoint, got {model.num_timesteps}"
    )
    assert model.batch_size == 512 and model.learning_rate == 1e-4, (
        f"models/two_block_stack_v2 ends at batch 512 and 1e-4, got {model.batch_size} and {model.learning_rate}"
    )
    rate = _two_block_stack_rate(model)
    assert rate >= 0.75, f"models/two_block_stack_v2 succeeded in {rate:.2f} of 20 episodes (0.92 expected)"
