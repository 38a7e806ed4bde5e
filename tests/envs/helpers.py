"""Small builders shared by the env tests."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

import sb3_blocks  # noqa: F401  (registers the ids)
from sb3_blocks.envs import EnvId, format_env_id
from sb3_blocks.envs.rewards import split_goal


def env_id(n_blocks: int = 1, **fields: Any) -> str:
    """The canonical id with the given fields (defaults: Sparse, Singletower, stack False)."""
    return format_env_id(EnvId(n_blocks=n_blocks, **fields))


def make(n_blocks: int = 1, **fields: Any) -> gym.Env:
    return gym.make(env_id(n_blocks, **fields))


class Recorder(gym.Wrapper):
    """Keeps every action that reached the env (``actions``, float32 copies)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.actions: list = []

    def step(self, action: Any) -> Any:
        self.actions.append(np.array(action, dtype=np.float32))
        return self.env.step(action)


class GraspBlock0:
    """A policy that moves the open gripper over block 0 (at its goal), down onto it, closes on
    it and holds it there."""

    def predict(self, obs, deterministic=True):
        blocks, gripper = split_goal(obs["achieved_goal"])
        offset = blocks[0] - gripper
        if np.linalg.norm(offset) < 0.01:
            return np.array([0.0, 0.0, 0.0, -1.0], dtype=np.float32), None
        if np.linalg.norm(offset[:2]) > 0.005:
            offset[2] += 0.05  # over the block first
        return np.append(np.clip(10 * offset, -1, 1), 1.0).astype(np.float32), None
