"""Small builders shared by the env tests."""

from __future__ import annotations

from typing import Any, Dict

import gymnasium as gym
import numpy as np

import sb3_blocks  # noqa: F401  (registers the ids)
from sb3_blocks.envs import EnvId, format_env_id


def env_id(n_blocks: int = 1, **fields: Any) -> str:
    """The canonical id with the given fields (defaults: Sparse, Singletower, stack False)."""
    return format_env_id(EnvId(n_blocks=n_blocks, **fields))


def make(n_blocks: int = 1, **fields: Any) -> gym.Env:
    return gym.make(env_id(n_blocks, **fields))


def scripted_action(obs: Dict[str, np.ndarray], state: Dict[str, Any]) -> np.ndarray:
    """A hand-written pick-and-place controller, to show that the tasks are physically solvable.

    Moves the blocks one by one, lowest goal first: above the block with the fingers open,
    down, close, up, above the goal, down to it, open, up.  ``state`` is a dict the
    controller keeps between calls of one episode (start each episode with ``{}``).
    """
    o, goals = obs["observation"], obs["desired_goal"][:-3].reshape(-1, 3)
    n = len(goals)
    blocks = o[10 : 10 + 15 * n].reshape(n, 15)[:, :3]
    grip = o[:3]
    order = state.setdefault("order", list(np.argsort(goals[:, 2], kind="stable")))
    while order and np.linalg.norm(blocks[order[0]] - goals[order[0]]) < 0.02 and state.get("phase", 0) == 0:
        order.pop(0)  # already in place
    if not order:
        return np.array([0.0, 0.0, 0.5, -1.0])
    i = order[0]
    phase = state.get("phase", 0)
    block, goal = blocks[i], goals[i]
    hover = 0.08
    targets = {
        0: (np.r_[block[:2], block[2] + hover], 1.0),  # above the block, open
        1: (block, 1.0),  # down to it
        2: (block, -1.0),  # close
        3: (np.r_[block[:2], state.setdefault("lift", max(goal[2], block[2]) + hover)], -1.0),  # lift
        4: (np.r_[goal[:2], goal[2] + hover * 0.5], -1.0),  # above the goal
        5: (goal, -1.0),  # down to it
        6: (goal, 1.0),  # release
        7: (np.r_[goal[:2], goal[2] + hover], 1.0),  # up, then the next block
    }
    below = goals[:, 2] < goal[2] - 0.03
    supported = goal[2] < 0.44 or bool(np.any(below & (np.linalg.norm(goals[:, :2] - goal[:2], axis=1) < 0.02)))
    if phase == 5 and not supported:  # a goal in the air: hold the block there
        return np.r_[np.clip((goal - grip) * 10.0, -1.0, 1.0), -1.0]
    target, fingers = targets[phase]
    error = target - grip
    state["ticks"] = state.get("ticks", 0) + 1
    reached = np.linalg.norm(error) < (0.008 if phase in (1, 5) else 0.015)
    if phase in (2, 6):
        reached = state["ticks"] > 4
    if reached:
        state["phase"], state["ticks"] = (phase + 1) % 8, 0
        if phase == 7:
            order.pop(0)
            state.pop("lift")
    return np.r_[np.clip(error * 10.0, -1.0, 1.0), fingers]
