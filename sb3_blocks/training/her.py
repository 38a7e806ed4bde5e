"""Hindsight relabelling that does not teach "leave the blocks alone".

In an episode where the gripper never touches a block, every goal HER relabels with is
"the blocks stay where they are", and it pays at every step as long as nothing is
touched.  With ``n_sampled_goal=4`` that is 80% of the samples of such episodes, and the
easiest way to achieve those goals is to keep away from the blocks.  On the first
FetchBlockConstruction stage the policies we trained with SB3's buffer did just that
(BENCHMARKS.md, first stage); this buffer is there to test whether that is why they did
not learn to pick the block up.  :class:`MovedGoalHerReplayBuffer` keeps SB3's relabelling but gives a
relabelled goal back its real goal when the blocks at that goal are where they are now
(no block moved by more than ``static_threshold``), except with probability
``p_keep_static``.

Use it like SB3's buffer::

    SAC(GraphSACPolicy, env, replay_buffer_class=MovedGoalHerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"))

or, in a config file, ``replay_buffer_class: sb3_blocks.training.her.MovedGoalHerReplayBuffer``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.her import HerReplayBuffer

from sb3_blocks.envs.layout import GOAL_DIM, GRIPPER_GOAL_DIM


class MovedGoalHerReplayBuffer(HerReplayBuffer):
    """SB3's :class:`~stable_baselines3.HerReplayBuffer`, minus the "nothing moved" goals.

    A relabelled goal ``g'`` of a transition whose achieved goal is ``g_t`` is *static*
    when every block entry of ``g'`` is within ``static_threshold`` of ``g_t`` (the gripper
    slot, the last 3 entries, is ignored).  A static goal is replaced by the transition's
    real desired goal, except with probability ``p_keep_static``; the reward is then
    computed for the goal kept, as SB3 does.  Every other argument is SB3's.

    :param args: positional arguments of :class:`~stable_baselines3.HerReplayBuffer`
    :param static_threshold: largest block displacement (metres, per block) for which a
        relabelled goal counts as static
    :param p_keep_static: probability of keeping a static relabelled goal (1: SB3's HER)
    :param kwargs: keyword arguments of :class:`~stable_baselines3.HerReplayBuffer`
    :raises ValueError: for a negative threshold or a probability outside [0, 1]
    """

    def __init__(self, *args: Any, static_threshold: float = 0.01, p_keep_static: float = 0.0, **kwargs: Any) -> None:
        if not static_threshold >= 0:
            raise ValueError(f"static_threshold must be >= 0 (metres), got {static_threshold}")
        if not 0.0 <= p_keep_static <= 1.0:
            raise ValueError(f"p_keep_static must be a probability in [0, 1], got {p_keep_static}")
        super().__init__(*args, **kwargs)
        self.static_threshold = float(static_threshold)
        self.p_keep_static = float(p_keep_static)

    def _sample_goals(self, batch_indices: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        goals = super()._sample_goals(batch_indices, env_indices)
        achieved = self.observations["achieved_goal"][batch_indices, env_indices]
        blocks = goals.shape[-1] - GRIPPER_GOAL_DIM
        moved = np.abs(goals[:, :blocks] - achieved[:, :blocks]).reshape(len(goals), -1, GOAL_DIM)
        static = np.linalg.norm(moved, axis=-1).max(axis=-1) <= self.static_threshold
        if self.p_keep_static > 0:
            static &= np.random.random(len(goals)) >= self.p_keep_static
        if static.any():
            goals = goals.copy()
            goals[static] = self.observations["desired_goal"][batch_indices[static], env_indices[static]]
        return goals
