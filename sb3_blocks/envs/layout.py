r"""The layout of a FetchBlockConstruction observation, defined once.

With ``M`` block slots (``M = N``, or ``max_blocks`` when padded):

* ``observation`` ``(10 + 15 M,)``: the robot part (gripper position 3, finger positions 2,
  gripper velocity 3, finger velocities 2), then 15 entries per block (position 3, position
  relative to the gripper 3, rotation 3, linear velocity 3, angular velocity 3);
* ``achieved_goal`` / ``desired_goal`` ``(3 M + 3,)``: one position per block, then the
  gripper's slot (its position in ``achieved_goal``; HER may relabel it into ``desired_goal``).

The env (:mod:`sb3_blocks.envs.robot`), the rewards, the graph view of the models
(:mod:`sb3_blocks.models.graph`), HER (:mod:`sb3_blocks.training.her`) and the evaluation
read these sizes from here.
"""

from __future__ import annotations

#: Robot part of ``observation``.
ROBOT_OBS_DIM = 10
#: Per-block part of ``observation``.
BLOCK_OBS_DIM = 15
#: Per-block part of the goals: a position.
GOAL_DIM = 3
#: The gripper's slot at the end of the goals.
GRIPPER_GOAL_DIM = 3
#: Where the velocities lie in the robot part (gripper 3, fingers 2) ...
ROBOT_VELOCITIES = tuple(range(5, 10))
#: ... and in each block's part (linear 3, angular 3).
BLOCK_VELOCITIES = tuple(range(9, 15))


def observation_dim(n_slots: int) -> int:
    """Size of ``observation`` for ``n_slots`` block slots."""
    return ROBOT_OBS_DIM + BLOCK_OBS_DIM * n_slots


def goal_dim(n_slots: int) -> int:
    """Size of ``achieved_goal`` and ``desired_goal`` for ``n_slots`` block slots."""
    return GOAL_DIM * n_slots + GRIPPER_GOAL_DIM


__all__ = [
    "BLOCK_OBS_DIM",
    "BLOCK_VELOCITIES",
    "GOAL_DIM",
    "GRIPPER_GOAL_DIM",
    "ROBOT_OBS_DIM",
    "ROBOT_VELOCITIES",
    "goal_dim",
    "observation_dim",
]
