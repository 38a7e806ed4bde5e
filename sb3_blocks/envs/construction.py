"""The FetchBlockConstruction task: place N blocks into towers, pyramids or several towers."""

from __future__ import annotations

import os
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import mujoco
import numpy as np
from gymnasium.utils import EzPickle

from sb3_blocks.envs import goals as goal_lib
from sb3_blocks.envs import rewards, snapshots
from sb3_blocks.envs.ids import CASES, OBS_TYPES, REWARD_TYPES, STEPS_PER_BLOCK, check_n_blocks
from sb3_blocks.envs.robot import FetchBlocksBaseEnv

#: ``p_start_near_block``: largest x and y offset of the gripper from the block (metres).
NEAR_XY = 0.02
#: ``p_start_near_block``: default largest height of the gripper above the block's centre
#: (metres; ``near_block_height`` sets it per env).
NEAR_HEIGHT = 0.10
#: ``near_block_height``: the highest it may be set (metres): the arm still reaches it.
MAX_NEAR_HEIGHT = 0.30
#: ``p_start_above_tower``: largest x and y offset of the gripper from the top placed block (metres).
ABOVE_XY = 0.05
#: ``p_start_above_tower``: range of the gripper's height above the top placed block's centre
#: (metres): where 3-block policies hover after placing block 0 (BENCHMARKS.md, twenty-fourth session).
ABOVE_HEIGHT = (0.10, 0.25)
#: ``p_start_crowded``: default distance (x, y, metres) within which a block crowds another
#: block's table goal: below it a learned 3-block policy succeeds about half as often
#: (BENCHMARKS.md, thirty-third session).
CROWDED_RADIUS = 0.07
#: ``crowded_radius``: the largest it may be set (metres).
MAX_CROWDED_RADIUS = 0.30
#: ``p_start_crowded`` and ``p_start_beside_tower``: layouts drawn before giving up and keeping the last one.
CROWDED_TRIES = 1000


def _probability(name: str, value: float) -> float:
    value = float(value)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value}")
    return value


def _check_metres(name: str, value: Any, kind: str, high: float) -> None:
    """Raise unless ``value`` is a number of metres in ``(0, high]``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= high:
        raise ValueError(f"{name} must be {kind} in metres in (0, {high}], got {value!r}")


def _block_range(n_blocks: Union[int, Sequence[int]]) -> Tuple[int, int]:
    if isinstance(n_blocks, (int, np.integer)) and not isinstance(n_blocks, bool):
        check_n_blocks(int(n_blocks))
        return int(n_blocks), int(n_blocks)
    try:
        low, high = (int(v) for v in n_blocks)  # type: ignore[union-attr]
    except (TypeError, ValueError) as error:
        raise ValueError(f"n_blocks must be an integer in 1..17 or a (min, max) pair, got {n_blocks!r}") from error
    check_n_blocks(low, "the smallest number of blocks")
    check_n_blocks(high, "the largest number of blocks")
    if low > high:
        raise ValueError(f"n_blocks range ({low}, {high}) must have min <= max")
    return low, high


def _block_weights(weights: Optional[Sequence[float]], low: int, high: int) -> Optional[np.ndarray]:
    """``n_blocks_weights`` checked and normalised to probabilities of ``low..high`` blocks."""
    if weights is None:
        return None
    if low == high:
        raise ValueError(f"n_blocks_weights needs a (min, max) range of blocks; n_blocks is {low}")
    try:
        values = np.asarray(weights, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"n_blocks_weights must be a list of numbers, got {weights!r}") from error
    if values.shape != (high - low + 1,):
        raise ValueError(
            f"n_blocks_weights must have {high - low + 1} entries (for {low}..{high} blocks), got {weights!r}"
        )
    if not np.all(np.isfinite(values)) or (values < 0).any() or values.sum() <= 0:
        raise ValueError(f"n_blocks_weights must be non-negative numbers, not all zero, got {weights!r}")
    return values / values.sum()


def held_from_info(info: Any, batch_ndim: int) -> np.ndarray:
    """The ``"held"`` entries of one info dict (``batch_ndim`` 0) or of a sequence of them
    (``batch_ndim`` 1), stacked: ``(M,)`` or ``(B, M)``.

    :raises ValueError: when an info has no ``"held"`` (e.g. a HerReplayBuffer that does not
        store infos), naming the fix
    """
    infos = [info] if batch_ndim == 0 else list(info if info is not None else [])
    try:
        held = np.stack([np.asarray(item["held"], dtype=np.float64) for item in infos])
    except (KeyError, TypeError) as error:
        raise ValueError(
            "held_penalty and release_bonus compute rewards from each transition's info['held']; got infos "
            "without it: "
            "give HerReplayBuffer copy_info_dict=True (replay_buffer_kwargs)"
        ) from error
    return held[0] if batch_ndim == 0 else held


class FetchBlockConstructionEnv(FetchBlocksBaseEnv, EzPickle):
    """Stack, arrange or build with N blocks using a Fetch arm.

    A re-implementation of Li et al.'s ``FetchBlockConstruction`` on Gymnasium, the
    ``mujoco`` bindings and gymnasium-robotics' Fetch assets, with the additions of Azize 2021.

    **Action Space**

    ``Box(-1, 1, (4,), float32)``.  ``a[:3] * 0.05`` m is added to the gripper position
    (through a mocap weld, orientation fixed, pointing down); ``a[3]`` is added to the
    position target of both fingers (position actuators, targets clipped to ``[0, 0.2]``).
    Actions outside the box are clipped; a NaN/inf or wrong-shape action raises ``ValueError``.

    **Observation Space**

    ``Dict`` of float64 boxes, with ``M`` block slots (``M = N``, or ``max_blocks``):

    * ``observation`` ``(10 + 15 M,)``: gripper position (3), finger positions (2), gripper
      velocity * dt (3), finger velocities * dt (2); then for each block: position (3),
      position relative to the gripper (3), Euler angles (3), velocity relative to the
      gripper * dt (3), angular velocity * dt (3).  ``dt = 0.04``.
    * ``achieved_goal`` ``(3 M + 3,)``: block positions, then the gripper position.
    * ``desired_goal`` ``(3 M + 3,)``: block goals, then ``(0, 0, 0)``.  The last three
      entries (the gripper slot) never enter the reward; networks should drop them, since
      HER relabels them with gripper positions.
    * ``block_mask`` ``(M,)`` (padded form only): 1 for a real block, 0 for a padded slot.
      Padded slots of the other entries are exactly zero.

    **Rewards**

    With ``d_i`` the distance of block ``i`` to its goal and ``eps = 0.05`` m
    (see :mod:`sb3_blocks.envs.rewards`): ``Sparse``: -1 while any block is misplaced;
    ``Incremental``: minus the number of misplaced blocks; with every block placed both give
    +1 when the gripper is more than ``2 eps`` from every goal ("gripper away", Azize 2021,
    section 6.3) and 0 otherwise (``gripper_away=False``: always 0).  With
    ``supported_only=True``, ``Incremental`` counts a block as placed only when the blocks
    beneath its goal are placed too (a tower pays bottom-up; a block held in the air above an
    empty base pays nothing).  With ``held_penalty = p > 0``, ``Incremental`` counts a block at
    its goal as ``p`` of a misplaced block while the gripper holds it (both fingers touch it)
    if its goal rests on another block's goal and another block is still misplaced: a tower
    level pays in full once let go of (a finished construction always does).  With
    ``release_bonus = b > 0`` such a level, let go of, pays ``b`` more than a placed block.
    Success never depends on these options.  ``Block1Only``: -1 while block 0 is misplaced, else 0.
    ``Dense``: ``-sum_i d_i``.  :meth:`compute_reward` takes batches ``(B, 3M + 3)``.

    **Starting State**

    The arm starts above the table centre.  Blocks lie on the table at uniformly drawn
    positions in a 30 cm square around the gripper, at least 6 cm apart and 10 cm from the
    gripper.  Goals per case: ``Singletower`` (with ``stack_only`` a full tower, else block
    0's goal on the table or, with probability 0.5, in the air and the others on the table,
    stacking when they land close), ``Pyramid`` (rows 6 cm apart, 3-2-1 for N = 6),
    ``Multitower`` (1, 2 or 3 towers for N < 3, <= 5, >= 6) or ``All`` (one of the three,
    drawn per episode).  Options: ``simple_case`` (one block starts at its goal);
    ``p_start_at_goal`` (with this probability 1..N-1 blocks start at their goals, towers
    built bottom-up: a partial stack); ``p_start_in_gripper`` (with this probability one
    block starts between the fingers); ``p_start_near_block`` (with this probability the
    gripper starts open just above a block on the table, within 2 cm of it in x and y and
    0 to ``near_block_height`` (10 cm) above its centre: the states before a grasp, met early).  Those two starts
    take any free block, or with ``help_next_block`` one that can be placed next (its goal on
    the table or on a block already at its goal; any free block when none can).
    ``p_start_holding_top`` (with this probability, when some blocks start at their goals, the
    fingers start closed on the highest of them where it rests, in place of the two starts
    above: the state just after a block is placed, before letting go of it);
    ``p_start_above_tower`` (with this probability, when some blocks start at their goals and
    no other gripper start was drawn, the gripper starts open 10-25 cm above the highest of
    them: the state after letting go, before fetching the next block); ``p_start_crowded``
    (with this probability the blocks on the table are redrawn, the same way, until one of
    them lies within ``crowded_radius`` (7 cm) in x and y of the table goal of another block
    not at its goal, e.g. block 2 on or beside the base of the tower: the standard start
    conditioned on its hardest layouts; after 1,000 draws the last one is kept);
    ``p_start_beside_tower`` (with this probability, when some blocks start at their goals, the
    blocks on the table are redrawn, the same way, until one that can be placed next, or any
    of them when none can, lies within ``crowded_radius`` in x and y of a placed block: the next
    block against the base of a partial tower, as failed crowded 3-block episodes end
    (BENCHMARKS.md, fortieth session); the standard start keeps blocks 6 cm from placed ones,
    so with the default 7 cm it lies 1-2 cm from the tower; drawn with ``p_start_crowded``, a
    layout meets both, or only this one when no table goal is left to crowd; after 1,000
    draws the last one is kept); ``p_start_from_states`` (with this probability the episode
    starts from one of the saved simulator states of ``start_states``, drawn uniformly, in
    place of everything above: its number of blocks, goals, block poses and velocities and
    the arm as they were at that step of the episode they were saved from, e.g. the states
    after block 0 of failed episodes; :mod:`sb3_blocks.envs.snapshots`).

    **Episode End**

    Never terminates.  Truncated after ``50 * N`` steps: by the ``TimeLimit`` of the
    registered ids; with a drawn number of blocks, by the env itself at ``50 * N`` for the
    drawn ``N`` (``info["n_blocks"]``).  ``info["is_success"]`` is 1.0 when every block is
    within ``eps`` of its goal.  ``info["held"]`` ``(M,)`` is 1.0 for each block that both
    fingers touch (from MuJoCo's contacts), else 0.0.

    **Arguments**

    :param n_blocks: number of blocks (1..17), or a ``(min, max)`` pair to draw the number
        uniformly at every reset (diversified batching, Azize 2021, section 5.4; padded to ``max``)
    :param reward_type: ``"Sparse"``, ``"Incremental"``, ``"Block1Only"`` or ``"Dense"``
    :param case: ``"Singletower"``, ``"Pyramid"``, ``"Multitower"`` or ``"All"``
    :param stack_only: single-tower goals are a full tower (True) or mostly on the table
    :param obs_type: ``"Dictstate"`` (the only observation type)
    :param render_size: default width and height of rendered frames
    :param render_mode: ``None``, ``"rgb_array"``, ``"depth_array"`` or ``"human"``
    :param max_blocks: pad observations and goals to this many slots (``>= n_blocks``) and
        add ``block_mask``; ``None`` (default) keeps the original layout
    :param simple_case: one block starts at its goal (needs ``n_blocks >= 2``)
    :param p_start_at_goal: probability that some blocks start at their goals
    :param p_start_in_gripper: probability that a block starts in the gripper
    :param p_start_near_block: probability that the gripper starts open above a block on the
        table (offsets uniform in +-2 cm in x and y, 0..``near_block_height`` in height; when
        no block starts in the gripper)
    :param distance_threshold: ``eps``, metres
    :param gripper_away: ``Sparse`` and ``Incremental`` pay +1 when every block is placed and
        the gripper is away (True, the original); False: 0 once every block is placed
    :param help_next_block: in-gripper and near-block starts take a block that can be placed
        next (False, the default: any free block)
    :param supported_only: ``Incremental`` counts a block as placed only when every block
        whose goal lies beneath its goal is placed (False, the original, counts each block alone)
    :param p_start_above_tower: probability that, when some blocks start at their goals and no
        other gripper start was drawn, the gripper starts open 10-25 cm above the highest
        placed block (within 5 cm in x and y): the states after a release, from which the
        next block is to be fetched
    :param p_start_holding_top: probability that, when some blocks start at their goals, the
        gripper starts holding the highest of them at its goal (``block_in_gripper``)
    :param held_penalty: in [0, 1]: ``Incremental`` counts a held block at its goal, when that
        goal rests on another block's goal and another block is misplaced, as this much of a
        misplaced block (0, the original, pays it as placed; 1 pays only released levels);
        above 0 its
        :meth:`compute_reward` reads ``info["held"]``, so a HerReplayBuffer needs
        ``copy_info_dict=True`` (:attr:`reward_reads_info`)
    :param release_bonus: in [0, 1): ``Incremental`` pays this much more than a placed block
        for a block at its goal on another block's goal, while another block is misplaced,
        when the gripper does not hold it (0, the original); ``b (N - 2) < 1`` with
        ``supported_only`` (``b (N - 1) < 1`` without) so that a finished construction pays
        most; reads ``info["held"]`` as ``held_penalty`` does
    :param width: frame width (default ``render_size``)
    :param height: frame height (default ``render_size``)
    :param camera_config: free-camera settings for rendering
    :param n_blocks_weights: with a ``(min, max)`` ``n_blocks``, the relative frequencies of
        ``min, min + 1, ..., max`` blocks per episode (non-negative, not all zero; normalised),
        e.g. ``[0.7, 0.3]`` for 2-block episodes in 7 of 10 draws of ``2to3Blocks``; ``None``
        (default): uniform
    :param near_block_height: ``p_start_near_block``'s largest height of the gripper above
        the block's centre, metres, in ``(0, 0.3]`` (default 0.10, just above it; 0.25 reaches
        where 3-block policies hover over a table block without descending)
    :param p_start_crowded: probability that the table blocks are redrawn until one crowds
        another block's table goal (see **Starting State**)
    :param crowded_radius: ``p_start_crowded``'s and ``p_start_beside_tower``'s distance,
        metres, in ``(0, 0.3]``
    :param p_start_beside_tower: probability that, when some blocks start at their goals, the
        table blocks are redrawn until the next block to place lies beside the placed tower
        (see **Starting State**)
    :param start_states: a file of saved states (``.npz``, :class:`~sb3_blocks.envs.snapshots.StartStates`,
        written by ``benchmarks/failure_states.py``), or a list of them, from a scene of as many
        block slots as this env's, with block counts this env draws; ``None`` (default): none
    :param p_start_from_states: probability that an episode starts from a saved state of
        ``start_states`` (needs it when above 0)

    **Version History**

    * v1: this implementation; same ids, layout and rewards as the original v1, with its
      bugs fixed (pickling keeps every argument, seeded RNG only, tower heights counted
      once, time limit as truncation, block velocities zeroed at reset).  Later options
      (``p_start_*``, ``help_next_block``, ``gripper_away``, ``supported_only``) default to the original behaviour.
      ``p_start_holding_top`` came last (issue 13); at 0 it draws no random number, so resets
      with a given seed are what they were before it.  ``info["held"]`` and ``held_penalty``
      (issue 13, twenty-third session), ``release_bonus`` and ``p_start_above_tower``
      (twenty-fourth), ``near_block_height`` and ``n_blocks_weights`` (twenty-sixth),
      ``p_start_crowded`` and ``crowded_radius`` (thirty-third), ``p_start_beside_tower``
      (forty-first), ``start_states`` and ``p_start_from_states`` (forty-second) change no
      reward, start or seed at their defaults.
    """

    def __init__(
        self,
        n_blocks: Union[int, Sequence[int]] = 1,
        reward_type: str = "Sparse",
        case: str = "Singletower",
        stack_only: bool = False,
        obs_type: str = "Dictstate",
        render_size: int = 42,
        render_mode: Optional[str] = None,
        max_blocks: Optional[int] = None,
        simple_case: bool = False,
        p_start_at_goal: float = 0.0,
        p_start_in_gripper: float = 0.0,
        p_start_near_block: float = 0.0,
        distance_threshold: float = rewards.DISTANCE_THRESHOLD,
        width: Optional[int] = None,
        height: Optional[int] = None,
        camera_config: Optional[Dict[str, Any]] = None,
        gripper_away: bool = True,
        supported_only: bool = False,
        help_next_block: bool = False,
        p_start_holding_top: float = 0.0,
        held_penalty: float = 0.0,
        release_bonus: float = 0.0,
        p_start_above_tower: float = 0.0,
        near_block_height: float = NEAR_HEIGHT,
        n_blocks_weights: Optional[Sequence[float]] = None,
        p_start_crowded: float = 0.0,
        crowded_radius: float = CROWDED_RADIUS,
        p_start_beside_tower: float = 0.0,
        start_states: Optional[Union[str, Sequence[str]]] = None,
        p_start_from_states: float = 0.0,
    ) -> None:
        EzPickle.__init__(
            self,
            n_blocks,
            reward_type,
            case,
            stack_only,
            obs_type,
            render_size,
            render_mode,
            max_blocks,
            simple_case,
            p_start_at_goal,
            p_start_in_gripper,
            p_start_near_block,
            distance_threshold,
            width,
            height,
            camera_config,
            gripper_away,
            supported_only,
            help_next_block,
            p_start_holding_top,
            held_penalty,
            release_bonus,
            p_start_above_tower,
            near_block_height,
            n_blocks_weights,
            p_start_crowded,
            crowded_radius,
            p_start_beside_tower,
            start_states,
            p_start_from_states,
        )
        low, high = _block_range(n_blocks)
        for name, value, valid in (
            ("reward_type", reward_type, REWARD_TYPES),
            ("case", case, CASES),
            ("obs_type", obs_type, OBS_TYPES),
        ):
            if value not in valid:
                raise ValueError(f"unknown {name} {value!r}; valid values: {', '.join(valid)}")
        for flag, setting in (
            ("stack_only", stack_only),
            ("gripper_away", gripper_away),
            ("supported_only", supported_only),
            ("help_next_block", help_next_block),
        ):
            if not isinstance(setting, (bool, np.bool_)):
                raise ValueError(f"{flag} must be True or False, got {setting!r}")
        if max_blocks is not None:
            check_n_blocks(max_blocks, "max_blocks")
            if max_blocks < high:
                raise ValueError(f"max_blocks ({max_blocks}) must be >= the number of blocks ({high})")
        elif low != high:
            max_blocks = high  # a drawn number of blocks always needs padding
        if simple_case and low < 2:
            raise ValueError("simple_case needs n_blocks >= 2 (one block starts at its goal)")
        for name, share, high_ok, unit in (
            ("held_penalty", held_penalty, True, "misplaced"),
            ("release_bonus", release_bonus, False, "placed"),
        ):
            if (
                isinstance(share, bool)
                or not isinstance(share, (int, float))
                or not (0 <= share <= 1 if high_ok else 0 <= share < 1)
            ):
                bounds = "[0, 1]" if high_ok else "[0, 1)"
                raise ValueError(f"{name} must be a number in {bounds} (a share of a {unit} block), got {share!r}")
            if share > 0 and reward_type != "Incremental":
                raise ValueError(f"{name} changes the Incremental reward only; reward_type is {reward_type!r}")
        if release_bonus > 0:
            levels = max(high - (2 if supported_only else 1), 0)
            if release_bonus * levels >= 1:
                raise ValueError(
                    f"release_bonus {release_bonus} times the {levels} tower levels an unfinished construction of "
                    f"{high} blocks can have placed must be < 1, so that a finished one pays most; "
                    f"use release_bonus < {1 / levels:.3g}"
                )
        _check_metres("near_block_height", near_block_height, "a height", MAX_NEAR_HEIGHT)
        _check_metres("crowded_radius", crowded_radius, "a distance", MAX_CROWDED_RADIUS)
        self.n_blocks_weights = _block_weights(n_blocks_weights, low, high)
        if not distance_threshold > 0:
            raise ValueError(f"distance_threshold must be > 0, got {distance_threshold}")
        self.n_blocks_range = (low, high)
        self.reward_type = reward_type
        self.case = case
        self.stack_only = bool(stack_only)
        self.obs_type = obs_type
        self.render_size = int(render_size)
        self.max_blocks = max_blocks
        self.simple_case = bool(simple_case)
        self.p_start_at_goal = _probability("p_start_at_goal", p_start_at_goal)
        self.p_start_in_gripper = _probability("p_start_in_gripper", p_start_in_gripper)
        self.p_start_near_block = _probability("p_start_near_block", p_start_near_block)
        self.p_start_holding_top = _probability("p_start_holding_top", p_start_holding_top)
        self.p_start_above_tower = _probability("p_start_above_tower", p_start_above_tower)
        self.p_start_crowded = _probability("p_start_crowded", p_start_crowded)
        self.crowded_radius = float(crowded_radius)
        self.p_start_beside_tower = _probability("p_start_beside_tower", p_start_beside_tower)
        self.p_start_from_states = _probability("p_start_from_states", p_start_from_states)
        if self.p_start_from_states > 0 and not start_states:
            raise ValueError(
                "p_start_from_states > 0 needs start_states: a file (or list of files) of saved states, "
                "e.g. from benchmarks/failure_states.py"
            )
        self.distance_threshold = float(distance_threshold)
        self.gripper_away = bool(gripper_away)
        self.supported_only = bool(supported_only)
        self.help_next_block = bool(help_next_block)
        self.held_penalty = float(held_penalty)
        self.release_bonus = float(release_bonus)
        self.near_block_height = float(near_block_height)
        size = self.render_size
        super().__init__(
            n_scene_blocks=high,
            max_blocks=max_blocks,
            render_mode=render_mode,
            width=size if width is None else width,
            height=size if height is None else height,
            camera_config=camera_config,
        )
        self.geometry = goal_lib.Geometry(
            gripper_xy=(float(self.initial_gripper_xpos[0]), float(self.initial_gripper_xpos[1])),
            height_offset=self.height_offset,
        )
        self.goal_case = case
        self.blocks_at_goal: List[int] = []
        self.block_in_gripper: Optional[int] = None
        self.block_near_gripper: Optional[int] = None
        self._elapsed_steps = 0
        self.start_states = self._load_start_states(start_states)

    def _load_start_states(self, paths: Optional[Union[str, Sequence[str]]]) -> Optional[snapshots.StartStates]:
        """The saved states of ``start_states`` (one file or several), checked against this scene."""
        if not paths:
            return None
        files = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
        states = snapshots.StartStates.concatenate([snapshots.StartStates.load(f) for f in files])
        states.check_scene(", ".join(map(str, files)), self.model, self.n_scene_blocks, self.n_blocks_range)
        return states

    # ------------------------------------------------------------------ hooks
    @property
    def n_blocks(self) -> int:
        """Blocks in the current episode."""
        return self.n_active

    def _draw_n_blocks(self) -> int:
        low, high = self.n_blocks_range
        if low == high:
            return low
        if self.n_blocks_weights is None:
            return int(self.np_random.integers(low, high + 1))
        return low + int(self.np_random.choice(high - low + 1, p=self.n_blocks_weights))

    def _sample_goal(self, n_blocks: int) -> np.ndarray:
        """Goals ``(n_blocks, 3)`` of the episode (sets :attr:`goal_case`)."""
        goal, self.goal_case = goal_lib.sample_goals(
            self.np_random, self.geometry, n_blocks, self.case, self.stack_only
        )
        return goal

    def _place_blocks(self) -> None:
        """Initial block poses: some at their goals (Simple case, smart initialisation), maybe
        one in the gripper (a free one, or the top placed one), the rest scattered on the table."""
        n, rng = self.n_active, self.np_random
        count = 1 if self.simple_case else goal_lib.draw_count(rng, 1, max(1, n - 1), self.p_start_at_goal)
        self.blocks_at_goal = (
            goal_lib.choose_blocks_at_goal(rng, self.goal[:n], self.height_offset, count) if count else []
        )
        self.set_block_poses(self.goal[self.blocks_at_goal], self.blocks_at_goal)
        free = [i for i in range(n) if i not in self.blocks_at_goal]
        helped = self._helped_blocks(free)
        in_gripper = None
        holding_top = (
            bool(self.blocks_at_goal) and self.p_start_holding_top > 0 and rng.uniform() < self.p_start_holding_top
        )
        if not holding_top and helped and self.p_start_in_gripper > 0 and rng.uniform() < self.p_start_in_gripper:
            in_gripper = helped[int(rng.integers(len(helped)))]
            free.remove(in_gripper)
        xy = self._table_layout(free)
        positions = np.array([[x, y, self.height_offset] for x, y in xy]).reshape(-1, 3)
        self.set_block_poses(positions, free)
        self.block_near_gripper = None
        if holding_top:
            in_gripper = self._top_placed()
            self.grasp_block_in_place(in_gripper)
        elif in_gripper is not None:
            self.grasp_block(in_gripper)
        elif helped and self.p_start_near_block > 0 and rng.uniform() < self.p_start_near_block:
            block = helped[int(rng.integers(len(helped)))]
            offset = np.r_[rng.uniform(-NEAR_XY, NEAR_XY, 2), rng.uniform(0.0, self.near_block_height)]
            self.move_gripper(positions[free.index(block)] + offset)
            self.block_near_gripper = block
        elif self.blocks_at_goal and self.p_start_above_tower > 0 and rng.uniform() < self.p_start_above_tower:
            offset = np.r_[rng.uniform(-ABOVE_XY, ABOVE_XY, 2), rng.uniform(*ABOVE_HEIGHT)]
            self.move_gripper(self.goal[self._top_placed()] + offset)
        self.block_in_gripper = in_gripper

    def _restore_saved_start(self) -> None:
        """Start from one of :attr:`start_states`, drawn uniformly: its blocks, goals and
        simulator state (the arm, the fingers, every block's pose and velocity)."""
        states = self.start_states
        assert states is not None, "_restore_saved_start needs start_states"
        k = int(self.np_random.integers(len(states)))
        self._activate_blocks(int(states.n_blocks[k]))
        self.goal = states.goal[k].copy()
        snapshots.set_state(self.model, self.data, states.state[k])
        n = self.n_active
        positions = self.data.site_xpos[self._block_site[:n]]
        distance = np.linalg.norm(positions - self.goal[:n], axis=-1)
        self.blocks_at_goal = np.flatnonzero(distance < self.distance_threshold).tolist()
        self.block_in_gripper = None
        self.block_near_gripper = None

    def snapshot(self, seed: int = -1, step: int = -1) -> snapshots.StartStates:
        """This moment of the episode as one saved start (``seed`` and ``step`` say where it
        comes from); :meth:`snapshots.StartStates.concatenate` joins them into a file's worth."""
        return snapshots.StartStates(
            snapshots.get_state(self.model, self.data)[None],
            self.goal[None].copy(),
            np.array([self.n_active]),
            np.array([seed]),
            np.array([step]),
        )

    def _table_layout(self, free: List[int]) -> List[np.ndarray]:
        """(x, y) of the ``free`` blocks on the table, redrawn until the layout meets what was
        drawn: with ``p_start_crowded``, one of them crowds the table goal of another block not
        at its goal; with ``p_start_beside_tower``, the next block to place lies beside a
        placed one."""
        rng, placed = self.np_random, self.blocks_at_goal
        occupied = self.goal[placed]
        crowded = self.p_start_crowded > 0 and rng.uniform() < self.p_start_crowded
        beside = bool(placed and free) and self.p_start_beside_tower > 0 and rng.uniform() < self.p_start_beside_tower
        targets = [i for i in range(self.n_active) if i not in placed]
        if beside and not goal_lib.placeable_blocks(self.goal, self.height_offset, [], targets):
            crowded = False  # no table goal left to crowd (the base is placed): beside only
        nearby = (
            (goal_lib.placeable_blocks(self.goal, self.height_offset, placed, free) or list(free)) if beside else []
        )

        def meets(xy: List[np.ndarray]) -> bool:
            positions = np.asarray(xy).reshape(-1, 2)
            return (
                not crowded
                or goal_lib.crowds_a_table_goal(
                    self.goal, self.height_offset, positions, free, targets, self.crowded_radius
                )
            ) and (not beside or goal_lib.beside_placed_blocks(occupied, positions, free, nearby, self.crowded_radius))

        for _ in range(CROWDED_TRIES if crowded or beside else 1):
            xy = goal_lib.sample_initial_xy(rng, self.geometry, len(free), occupied=occupied)
            if meets(xy):
                break
        return xy

    def _top_placed(self) -> int:
        """The highest of the blocks that start at their goals (the last index on a tie)."""
        return max(self.blocks_at_goal, key=lambda i: (self.goal[i, 2], i))

    def _helped_blocks(self, free: List[int]) -> List[int]:
        """The free blocks an in-gripper or near-block start may take: all of them, or with
        ``help_next_block`` those that can be placed next (when any can)."""
        if not self.help_next_block:
            return list(free)
        placeable = goal_lib.placeable_blocks(self.goal, self.height_offset, self.blocks_at_goal, free)
        return placeable or list(free)

    @property
    def reward_reads_info(self) -> bool:
        """Whether :meth:`compute_reward` reads ``info`` (``held_penalty > 0`` or
        ``release_bonus > 0``: ``info["held"]``); a HerReplayBuffer must then store every
        transition's info (``copy_info_dict=True``)."""
        return self.held_penalty > 0 or self.release_bonus > 0

    def _reward_and_success(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, held: Optional[np.ndarray] = None
    ) -> Tuple[Any, Any]:
        """The one reward hook: rewards and successes of goals ``(..., 3M + 3)`` (``held``:
        ``(..., M)``, read when :attr:`reward_reads_info`).  Step, :meth:`compute_reward` and
        :meth:`_is_success` all go through it."""
        return rewards.reward_and_success(
            achieved_goal,
            desired_goal,
            self.reward_type,
            self.distance_threshold,
            self.gripper_away,
            self.supported_only,
            self.held_penalty,
            held,
            self.release_bonus,
        )

    def _is_success(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> Any:
        held = self.held_blocks() if self.reward_reads_info else None
        return self._reward_and_success(achieved_goal, desired_goal, held)[1]

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> Any:
        """Rewards for goals of shape ``(3M + 3,)`` or batches ``(B, 3M + 3)``.

        ``info`` is read only when :attr:`reward_reads_info`: one step's info dict, or one per row of
        the batch (what SB3's HerReplayBuffer passes with ``copy_info_dict=True``), each with
        the ``"held"`` entry that :meth:`step` puts there."""
        held = held_from_info(info, np.ndim(achieved_goal) - 1) if self.reward_reads_info else None
        return self._reward_and_success(achieved_goal, desired_goal, held)[0]

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        return False

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        """Episodes with a drawn number of blocks end at ``50 * N`` for the drawn ``N``."""
        low, high = self.n_blocks_range
        return low != high and self._elapsed_steps >= STEPS_PER_BLOCK * self.n_active

    # ------------------------------------------------------------- Env API
    def reset(
        self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
        super().reset(seed=seed)
        self._restore_initial_state()
        if (
            self.start_states is not None
            and self.p_start_from_states > 0
            and self.np_random.uniform() < self.p_start_from_states
        ):
            self._restore_saved_start()
        else:
            self._activate_blocks(self._draw_n_blocks())
            self.goal = np.zeros((self.n_scene_blocks, 3))
            self.goal[: self.n_active] = self._sample_goal(self.n_active)
            self._place_blocks()
            mujoco.mj_forward(self.model, self.data)
        self._elapsed_steps = 0
        obs = self._get_obs()
        if self.render_mode == "human":
            self.render()
        return obs, self._info(obs)

    def step(self, action: Any) -> Tuple[Dict[str, np.ndarray], float, bool, bool, Dict[str, Any]]:
        action = self._validate_action(action)
        self._set_action(action)
        self._simulate()
        self._elapsed_steps += 1
        obs = self._get_obs()
        held = self.held_blocks()
        reward, success = self._reward_and_success(obs["achieved_goal"], obs["desired_goal"], held)
        info = {"is_success": float(success), "n_blocks": self.n_active, "held": held}
        terminated = self.compute_terminated(obs["achieved_goal"], obs["desired_goal"], info)
        truncated = self.compute_truncated(obs["achieved_goal"], obs["desired_goal"], info)
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), terminated, truncated, info

    def _info(self, obs: Dict[str, np.ndarray]) -> Dict[str, Any]:
        return {
            "is_success": float(self._is_success(obs["achieved_goal"], obs["desired_goal"])),
            "n_blocks": self.n_active,
            "held": self.held_blocks(),
        }
