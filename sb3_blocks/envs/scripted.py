"""A hand-written pick-and-place controller that reads only the observation.

:class:`PickAndPlaceScript` builds what a ``FetchBlockConstruction`` goal asks for, one block at
a time, from whatever state it is handed: the blocks left to place go lowest goal first; for
each it rises to a travel height, moves over the block with the fingers open, descends, closes,
lifts, moves over the goal, descends and lets go.  A block that lies in the way of the base of a
tower still to be built (a table goal with a goal above it, within :data:`CROWDING` of it) is
first carried :data:`PARK` away from it and put down.  It keeps no memory between steps (every
decision is read off the observation), so it can take over an episode at any step, e.g. from
the state where a learning policy stalls (:class:`sb3_blocks.envs.wrappers.ScriptedTakeover`).

It needs the Dictstate layout (:mod:`sb3_blocks.envs.layout`): the gripper position and
finger joints at ``observation[:5]``, each block's position and its position relative to the
gripper at ``observation[10 + 15 i :][:6]``, the goals in ``desired_goal``, and, padded,
``block_mask``.  Goals in the air with nothing beneath them (stack False) are held where they
are, never let go of.  It is not a policy to learn from blindly: its grasps fail now and then
(a block knocked, a corner caught), as a learner's would, and its moves are straight lines.
``funnel=True`` gives a version to learn from: it moves down a funnel instead (its motion
changes continuously with the state, up to the grasp and the release); it builds 3-block
towers about as often (0.960 against 0.967 of 300 fresh starts) and 4-block ones less often
(0.84 against 0.94 of 50: its slanted descent can catch a finished tower with the open
fingers; BENCHMARKS.md, forty-ninth session).

Usage::

    script = PickAndPlaceScript()
    obs, _ = env.reset(seed=0)
    for _ in range(150):
        obs, reward, terminated, truncated, info = env.step(script(obs))
"""

from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import numpy as np

from sb3_blocks.envs.goals import BLOCK_SIZE
from sb3_blocks.envs.layout import BLOCK_OBS_DIM, ROBOT_OBS_DIM

#: A block counts as placed for the script within this distance of its goal (metres; tighter
#: than the task's 5 cm, so that the next block has a level base).
PLACED = 0.02
#: Fingers (the sum of the two joints) closed to below this width hold a block between them
#: (open: 0.1; on a 5 cm block: ~0.048; on nothing: ~0).
HOLD_WIDTH = 0.07
#: Fingers wider than this are open (ready to descend over a block).
OPEN_WIDTH = 0.09
#: A block is between the fingers within this distance of the grip site (metres).
IN_HAND = 0.02
#: The grip site counts as at a point within this distance (metres).
AT = 0.008
#: The grip site is over a point within this horizontal distance (metres).
OVER = 0.012
#: Centre height of a block on the table in the shipped scene (the env's ``height_offset``).
TABLE_HEIGHT = 0.4247
#: Height above the tallest block (or a goal) at which to travel (metres).
CLEARANCE = 0.06
#: A block still to be placed that lies within this distance (x, y) of another block's table
#: goal with a goal above it (a tower's base) is in the way: it is moved away first (metres;
#: the env's crowded starts use 7 cm).
CROWDING = 0.08
#: How far from that goal (x, y) it is put down, on the line from the goal through the block.
PARK = 0.12
#: ``funnel=True``: within this horizontal distance of its target the moved point (the grip
#: site, or a held block) may be level with the target (metres) ...
FUNNEL_MOUTH = 0.012
#: ... and farther out it keeps above the target by this much per metre, up to the travel height.
FUNNEL_SLOPE = 4.0
#: ... and its horizontal motion fades out linearly over this depth below that height (metres).
FUNNEL_DEPTH = 0.02


class PickAndPlaceScript:
    """The controller: ``script(obs)`` is the action ``(4,)`` in ``[-1, 1]`` for ``obs``.

    :param gain: action per metre of position error (``a = gain * error``, clipped to
        ``[-1, 1]``; one unit moves the gripper 5 cm): 10 reaches a point in ~10 steps
    :param noise: standard deviation of Gaussian noise added to the three motion components
        (before clipping), so that repeated takeovers do not replay one path; 0: none
    :param seed: seed of the noise
    :param table_height: the centre height of a block resting on the table (metres; the env's
        ``height_offset``, ~0.425 for the shipped scene): goals there need no support
    :param funnel: move in a funnel (a teaching version): the target height of the moved point
        is a continuous function of its horizontal distance to the target (level with it within
        :data:`FUNNEL_MOUTH`, rising at :data:`FUNNEL_SLOPE` to the travel height), and its
        horizontal motion fades out over :data:`FUNNEL_DEPTH` below that height, so the motion
        is continuous in the state up to the grasp and up to the release, where the default
        switches between "rise", "move level" and "descend" (whose labels point against each
        other at the switch, a fixed point for a smooth learner imitating them)
    """

    def __init__(
        self,
        gain: float = 10.0,
        noise: float = 0.0,
        seed: Optional[int] = None,
        table_height: float = TABLE_HEIGHT,
        funnel: bool = False,
    ) -> None:
        if not gain > 0:
            raise ValueError(f"gain must be > 0 (action per metre of error), got {gain!r}")
        if not noise >= 0:
            raise ValueError(f"noise must be >= 0 (a standard deviation of the motion action), got {noise!r}")
        self.gain = float(gain)
        self.table_height = float(table_height)
        self.noise = float(noise)
        self.funnel = bool(funnel)
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: Optional[int]) -> None:
        """Reseed the noise."""
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: Dict[str, np.ndarray]) -> np.ndarray:
        motion, fingers = self.plan(obs)
        if self.noise > 0:
            motion = motion + self.rng.normal(0.0, self.noise, 3)
        return np.clip(np.r_[motion, fingers], -1.0, 1.0).astype(np.float32)

    def _towards(self, grip: np.ndarray, target: np.ndarray) -> np.ndarray:
        return self.gain * (target - grip)

    def plan(self, obs: Dict[str, np.ndarray]) -> Tuple[np.ndarray, float]:
        """The noiseless action as ``(motion (3,), fingers)``: what :meth:`__call__` adds noise to."""
        o = np.asarray(obs["observation"], dtype=np.float64)
        mask = obs.get("block_mask")
        slots = (len(o) - ROBOT_OBS_DIM) // BLOCK_OBS_DIM
        n = int(np.sum(mask)) if mask is not None else slots
        grip, width = o[:3], float(o[3] + o[4])
        block_obs = o[ROBOT_OBS_DIM : ROBOT_OBS_DIM + BLOCK_OBS_DIM * n].reshape(n, BLOCK_OBS_DIM)
        blocks, relative = block_obs[:, :3], block_obs[:, 3:6]
        goals = np.asarray(obs["desired_goal"], dtype=np.float64)[: 3 * n].reshape(n, 3)
        placed = np.linalg.norm(blocks - goals, axis=1) < PLACED
        between = np.linalg.norm(relative, axis=1) < IN_HAND
        held = between & (width < HOLD_WIDTH)
        tallest = float(blocks[:, 2].max()) if n else 0.0
        table_goals = [  # the bases still to be filled: table goals with a goal above them
            i
            for i in range(n)
            if not placed[i]
            and goals[i, 2] < self.table_height + 0.25 * BLOCK_SIZE
            and np.any(
                (goals[:, 2] > goals[i, 2] + 0.5 * BLOCK_SIZE)
                & (np.linalg.norm(goals[:, :2] - goals[i, :2], axis=1) < 0.5 * BLOCK_SIZE)
            )
        ]
        if held.any():
            i = int(np.flatnonzero(held)[0])
            others = np.delete(blocks[:, 2], i)
            tallest = float(others.max()) if len(others) else self.table_height
            supported = self._supported(i, goals, placed)
            if placed[i] and supported:
                return np.zeros(3), 1.0  # let go
            park = self._park(i, blocks, goals, table_goals)
            if park is not None:
                return self._carry(grip, blocks[i], park, relative[i], tallest), -1.0  # out of the way
            if placed[i]:
                return self._towards(grip, goals[i] - relative[i]), -1.0  # hold it in the air
            if not self._placeable(i, goals, placed):
                return np.zeros(3), 1.0  # the wrong block: drop it
            return self._carry(grip, blocks[i], goals[i], relative[i], tallest), -1.0
        todo = [i for i in np.argsort(goals[:, 2], kind="stable") if not placed[i]]
        if not todo:
            return np.array([0.0, 0.0, 0.5]), 1.0  # done: up and away
        in_way = [j for j in todo if self._crowds(j, blocks, goals, table_goals) is not None]
        i = int(in_way[0] if in_way else next((j for j in todo if self._placeable(j, goals, placed)), todo[0]))
        block = blocks[i]
        travel = max(tallest, float(block[2])) + CLEARANCE
        if self.funnel:  # closed fingers (a grasp on nothing) raise the funnel while they open
            closed = float(np.clip((OPEN_WIDTH - width) / (OPEN_WIDTH - HOLD_WIDTH), 0.0, 1.0))
            lifted = np.r_[block[:2], block[2] + 0.5 * CLEARANCE * closed]
            at = np.linalg.norm(grip - block) < 2 * AT
            return self._funnel(grip, lifted, travel), -1.0 if at else 1.0
        if np.linalg.norm(grip - block) < 2 * AT:
            return np.zeros(3), -1.0  # at the block: close
        above = np.r_[block[:2], block[2] + 0.5 * CLEARANCE]
        if np.linalg.norm(grip[:2] - block[:2]) > OVER:
            return self._travel(grip, above, travel), 1.0
        if width < OPEN_WIDTH:
            return np.zeros(3), 1.0  # open before descending
        return self._towards(grip, block), 1.0

    def _travel(self, grip: np.ndarray, target: np.ndarray, height: float) -> np.ndarray:
        """Rise to ``height`` first where the gripper is below it, then move level to over
        ``target`` and down to it."""
        far = np.linalg.norm(grip[:2] - target[:2]) > OVER
        if far and grip[2] < height - 0.01:
            return self._towards(grip, np.r_[grip[:2], height + 0.01])
        if far:
            return self._towards(grip, np.r_[target[:2], max(height, float(target[2]))])
        return self._towards(grip, target)

    def _carry(
        self, grip: np.ndarray, block: np.ndarray, goal: np.ndarray, relative: np.ndarray, tallest: float
    ) -> np.ndarray:
        """Move a held block to its goal: up to a travel height, over, down."""
        height = max(tallest, float(goal[2])) + CLEARANCE + BLOCK_SIZE * 0.5
        if self.funnel:
            return self._funnel(block, goal, height)
        offset = -relative  # grip site minus block centre
        if np.linalg.norm(block[:2] - goal[:2]) > OVER:
            return self._travel(grip, np.r_[goal[:2] + offset[:2], goal[2] + 0.5 * CLEARANCE], height)
        return self._towards(block, goal)

    def _funnel(self, point: np.ndarray, target: np.ndarray, height: float) -> np.ndarray:
        """The motion that takes ``point`` to ``target`` down a funnel around it (``funnel=True``):
        towards the funnel's wall, at ``target``'s height within :data:`FUNNEL_MOUTH` (x, y) of
        it and :data:`FUNNEL_SLOPE` higher per metre beyond, up to ``height``; the horizontal
        part fades out over :data:`FUNNEL_DEPTH` below the wall (rise before moving over)."""
        distance = float(np.linalg.norm(point[:2] - target[:2]))
        top = max(height, float(target[2]))
        wall = min(top, float(target[2]) + FUNNEL_SLOPE * max(distance - FUNNEL_MOUTH, 0.0))
        level = float(np.clip(1.0 - (wall - point[2]) / FUNNEL_DEPTH, 0.0, 1.0))
        error = np.r_[(target[:2] - point[:2]) * level, wall - point[2]]
        return self.gain * error

    @staticmethod
    def _crowds(
        j: int, blocks: np.ndarray, goals: np.ndarray, table_goals: List[int], radius: float = CROWDING
    ) -> Optional[int]:
        """The table goal (an index among ``table_goals``, other than block ``j``'s own) that
        block ``j`` lies within ``radius`` (x, y) of, the nearest; None if none."""
        near = [(float(np.linalg.norm(blocks[j, :2] - goals[i, :2])), i) for i in table_goals if i != j]
        near = [(d, i) for d, i in near if d < radius]
        return min(near)[1] if near else None

    def _park(self, j: int, blocks: np.ndarray, goals: np.ndarray, table_goals: List[int]) -> Optional[np.ndarray]:
        """Where held block ``j`` is to be put down out of the way of a table goal: on the
        table, :data:`PARK` from that goal on the line from it through the block.  None unless
        ``j`` lies nearer than ``PARK - OVER`` to such a goal (still in the way), or is lifted
        and nearer than ``PARK + OVER`` (on its way down there)."""
        lifted = blocks[j, 2] > self.table_height + 0.01
        g = self._crowds(j, blocks, goals, table_goals, PARK + OVER if lifted else PARK - OVER)
        if g is None:
            return None
        away = blocks[j, :2] - goals[g, :2]
        length = float(np.linalg.norm(away))
        direction = away / length if length > 1e-3 else np.array([0.0, 1.0])
        return np.r_[goals[g, :2] + PARK * direction, self.table_height]

    def _supported(self, i: int, goals: np.ndarray, placed: np.ndarray) -> bool:
        """Whether goal ``i`` rests on the table or on a placed block's goal."""
        return bool(goals[i, 2] < self.table_height + 0.25 * BLOCK_SIZE) or bool(
            np.any(
                placed
                & (np.abs(goals[:, 2] - (goals[i, 2] - BLOCK_SIZE)) < 0.25 * BLOCK_SIZE)
                & (np.linalg.norm(goals[:, :2] - goals[i, :2], axis=1) < 0.5 * BLOCK_SIZE)
            )
        )

    @staticmethod
    def _placeable(i: int, goals: np.ndarray, placed: np.ndarray) -> bool:
        """Whether block ``i`` can go to its goal now: the goal is on the table or on a placed
        block, or it is in the air with nothing beneath it (held there)."""
        beneath = (goals[:, 2] < goals[i, 2] - 0.5 * BLOCK_SIZE) & (
            np.linalg.norm(goals[:, :2] - goals[i, :2], axis=1) < 0.5 * BLOCK_SIZE
        )
        return bool(np.all(placed[beneath]))
