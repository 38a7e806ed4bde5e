"""Rewards and success: the only place where they are computed.

Pure numpy, vectorised over any leading batch axes.  The env's ``step`` and the batched
``compute_reward`` that HerReplayBuffer calls both go through :func:`compute_reward`, so
the two can never disagree.

Goal layout (``3M + 3`` entries for ``M`` block slots): the ``M`` block positions, then the
gripper slot.  In ``achieved_goal`` the gripper slot holds the gripper position; in
``desired_goal`` it holds zeros and is never compared.  A block slot whose achieved AND
desired entries are exactly zero is padding (no real block rests at the world origin) and
counts neither as placed nor as misplaced, so rewards stay right when HER relabels padded
goals: the relabelled goal comes from the same episode and has the same padding.

With ``d_i = ||achieved_i - desired_i||``, ``eps = distance_threshold`` and ``far`` = the
gripper is more than ``2 eps`` from every real block goal:

* ``Sparse``: ``-1`` if any ``d_i > eps``, else ``+1`` if ``far`` else ``0``.
* ``Incremental``: ``-(number of blocks with d_i > eps)``; when that is 0, ``+1`` if ``far``
  else ``0``.  Values in ``{-N, ..., 0, +1}``.
* With ``gripper_away=False`` the ``+1`` of ``Sparse`` and ``Incremental`` is never paid
  (every block placed gives ``0``, wherever the gripper is).  Under HER's relabelled goals
  (mostly "the blocks stay where they are") the ``+1`` rewards keeping the gripper away
  from every block, which a policy learning to reach a block has to unlearn.
* With ``supported_only=True`` ``Incremental`` counts a block as placed only when every
  block whose goal lies beneath its goal (within a block's width in x and y, lower by at
  least half a block) is placed too: a tower pays for its levels bottom-up.  Without it,
  a block held in the air at its goal above an empty base pays as much as the base block
  placed, and a policy settles there (run PRN, BENCHMARKS.md).  Success is unchanged (every
  block placed), and so are the other reward types.
* With ``held_penalty = p > 0`` ``Incremental`` counts a block that is at its goal but held
  by the gripper (``held``, from the fingers' contacts, see
  :meth:`~sb3_blocks.envs.robot.FetchBlocksBaseEnv.held_blocks`) as ``p`` of a misplaced
  block when its goal rests on another block's goal and some other block is still away
  from its goal: a tower level pays in full once it is let go of, so that the next block
  can be fetched.  Without it (``p = 0``, the original), a block held at its goal pays as
  much as one placed there, and policies keep holding it instead of fetching the next (run
  P2V3GP, BENCHMARKS.md).  Blocks whose goal is on the table pay while held, so that
  grasping a block and putting it down is never worse than leaving it; and once every block
  is placed nothing held costs, since the policies that reach it never let the last block go
  (P2V3GC: a penalty there too, at ``p = 1``, lowered every finished tower to what two
  released levels pay and collapsed the run).
* With ``release_bonus = b > 0`` ``Incremental`` pays ``b`` more than a placed block for such
  a block (at its goal, on another block's goal, while some other block is away from its
  goal) when the gripper does *not* hold it: letting go of a tower level is paid for, and
  the states the policies reach (holding it) keep their value, where ``held_penalty``
  lowers them.  A finished construction stays the maximum as long as ``b`` times the
  number of such levels an unfinished construction can have is below 1 (the env checks
  ``b (N - 2) < 1`` with ``supported_only``, ``b (N - 1) < 1`` without).  The two options
  add up.
  Holding is a property of the state, not of the goal, so hindsight relabelling keeps it
  (HerReplayBuffer must store each transition's info: ``copy_info_dict=True``).
* ``Block1Only``: ``-1`` if ``d_0 > eps`` else ``0``.
* ``Dense``: ``-sum_i d_i`` over real blocks (batch-safe, unlike the original).
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from sb3_blocks.envs.goals import BLOCK_SIZE
from sb3_blocks.envs.layout import GOAL_DIM, GRIPPER_GOAL_DIM, goal_dim

#: A block is at its goal when its centre is within this distance (metres).
DISTANCE_THRESHOLD = 0.05


def split_goal(goal: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """``(..., 3M + 3)`` -> block positions ``(..., M, 3)`` and gripper slot ``(..., 3)``."""
    goal = np.asarray(goal, dtype=np.float64)
    size = goal.shape[-1] if goal.ndim else 0
    if size < goal_dim(1) or (size - GRIPPER_GOAL_DIM) % GOAL_DIM != 0:
        raise ValueError(f"a goal has 3 * n_blocks + 3 entries (n_blocks >= 1); got shape {goal.shape}")
    blocks = goal[..., :-GRIPPER_GOAL_DIM].reshape(goal.shape[:-1] + (-1, GOAL_DIM))
    return blocks, goal[..., -GRIPPER_GOAL_DIM:]


def beneath(desired: np.ndarray, real: np.ndarray) -> np.ndarray:
    """``(..., M, M)``: entry ``(i, j)`` is True when block ``j``'s goal lies beneath block
    ``i``'s: less than :data:`BLOCK_SIZE` apart in x and y, and lower by more than half a block.

    :param desired: block goals ``(..., M, 3)``
    :param real: ``(..., M)``, False for padded slots
    """
    dxy = desired[..., :, None, :2] - desired[..., None, :, :2]  # (..., i, j, 2)
    column = np.einsum("...k,...k->...", dxy, dxy) < BLOCK_SIZE**2
    lower = desired[..., None, :, 2] < desired[..., :, None, 2] - 0.5 * BLOCK_SIZE  # j lower than i
    return column & lower & real[..., None, :] & real[..., :, None]


def unsupported(desired: np.ndarray, misplaced: np.ndarray, real: np.ndarray) -> np.ndarray:
    """Blocks ``(..., M)`` with a misplaced block beneath their goal (see :func:`beneath`).

    :param desired: block goals ``(..., M, 3)``
    :param misplaced: ``(..., M)``, whether each block is away from its goal
    :param real: ``(..., M)``, False for padded slots
    """
    return np.any(beneath(desired, real) & misplaced[..., None, :], axis=-1)


def reward_and_success(
    achieved_goal: np.ndarray,
    desired_goal: np.ndarray,
    reward_type: str,
    distance_threshold: float = DISTANCE_THRESHOLD,
    gripper_away: bool = True,
    supported_only: bool = False,
    held_penalty: float = 0.0,
    held: Optional[np.ndarray] = None,
    release_bonus: float = 0.0,
) -> Tuple[np.ndarray, np.ndarray]:
    """:func:`compute_reward` and :func:`is_success` together, from one pass over the
    distances (the arguments of :func:`compute_reward`)."""
    achieved, gripper = split_goal(achieved_goal)
    desired, _ = split_goal(desired_goal)
    if achieved.shape != desired.shape:
        raise ValueError(
            f"achieved_goal and desired_goal shapes differ: {np.shape(achieved_goal)} vs {np.shape(desired_goal)}"
        )
    diff = achieved - desired
    distances = np.sqrt(np.einsum("...i,...i->...", diff, diff))
    real = np.any(achieved != 0.0, axis=-1) | np.any(desired != 0.0, axis=-1)
    misplaced = (distances > distance_threshold) & real
    success = ~np.any(misplaced, axis=-1)
    if reward_type == "Dense":
        return -np.sum(np.where(real, distances, 0.0), axis=-1), success
    if reward_type == "Block1Only":
        return -misplaced[..., 0].astype(np.float64), success
    if reward_type not in ("Sparse", "Incremental"):
        raise ValueError(f"unknown reward type {reward_type!r}; valid values: Sparse, Incremental, Block1Only, Dense")
    if supported_only and reward_type == "Incremental":
        misplaced = misplaced | unsupported(desired, misplaced, real)
    count = np.sum(misplaced, axis=-1).astype(np.float64)
    if (held_penalty > 0 or release_bonus > 0) and reward_type == "Incremental":
        if held is None:
            raise ValueError(
                "held_penalty and release_bonus need held (which blocks the gripper holds, one entry per block slot)"
            )
        held = np.asarray(held, dtype=np.float64)
        if held.shape != real.shape:
            raise ValueError(f"held must have one entry per block slot, shape {real.shape}; got shape {held.shape}")
        # tower levels at their goals while the construction is unfinished (a finished one pays in full)
        levels = np.any(beneath(desired, real), axis=-1) & ~misplaced & ~success[..., None]
        gripped = held != 0
        count = (
            count
            + held_penalty * np.sum(levels & gripped, axis=-1)
            - release_bonus * np.sum(levels & ~gripped, axis=-1)
        )
    if not gripper_away:
        if reward_type == "Sparse":
            return np.where(success, 0.0, -1.0), success
        return -count, success
    to_gripper = desired - gripper[..., None, :]
    near = np.einsum("...i,...i->...", to_gripper, to_gripper) <= (2.0 * distance_threshold) ** 2
    far = ~np.any(near & real, axis=-1)
    if reward_type == "Sparse":
        return np.where(success, far.astype(np.float64), -1.0), success
    return np.where(count == 0, far.astype(np.float64), -count), success


def is_success(
    achieved_goal: np.ndarray, desired_goal: np.ndarray, distance_threshold: float = DISTANCE_THRESHOLD
) -> np.ndarray:
    """Whether every real block is within ``distance_threshold`` of its goal (gripper ignored)."""
    return reward_and_success(achieved_goal, desired_goal, "Dense", distance_threshold)[1]


def compute_reward(
    achieved_goal: np.ndarray,
    desired_goal: np.ndarray,
    reward_type: str,
    distance_threshold: float = DISTANCE_THRESHOLD,
    gripper_away: bool = True,
    supported_only: bool = False,
    held_penalty: float = 0.0,
    held: Optional[np.ndarray] = None,
    release_bonus: float = 0.0,
) -> np.ndarray:
    """The reward of each sample, shape = the leading axes of the goals (``()`` for one goal).

    :param achieved_goal: ``(..., 3M + 3)``
    :param desired_goal: ``(..., 3M + 3)``
    :param reward_type: ``"Sparse"``, ``"Incremental"``, ``"Block1Only"`` or ``"Dense"``
    :param distance_threshold: ``eps``, metres
    :param gripper_away: pay ``Sparse``'s and ``Incremental``'s ``+1`` (all placed, gripper away)
    :param supported_only: ``Incremental`` counts a block only once the blocks beneath its goal
        are placed (see the module docstring)
    :param held_penalty: ``Incremental`` counts a held block at its goal, when that goal rests
        on another block's goal and another block is misplaced, as this much of a misplaced
        block (see the module docstring)
    :param held: ``(..., M)``, nonzero where the gripper holds the block (needed when
        ``held_penalty > 0`` or ``release_bonus > 0``)
    :param release_bonus: ``Incremental`` pays this much more for such a block when the
        gripper does not hold it (see the module docstring)
    """
    return reward_and_success(
        achieved_goal,
        desired_goal,
        reward_type,
        distance_threshold,
        gripper_away,
        supported_only,
        held_penalty,
        held,
        release_bonus,
    )[0]
