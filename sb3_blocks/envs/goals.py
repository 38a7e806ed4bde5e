"""Goal and initial-layout samplers: pure functions of a seeded generator and the geometry.

Nothing here touches MuJoCo, so every sampler can be tested on its own.  All positions are
block *centres* in world coordinates (metres).

Sampling region: the square ``gripper_xy +/- Geometry.region`` on the table.
"""

from __future__ import annotations

import dataclasses
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np

#: Edge length of a block (5 cm cube).
BLOCK_SIZE = 0.05


@dataclasses.dataclass(frozen=True)
class Geometry:
    """Where goals and blocks may go.

    :param gripper_xy: the gripper's initial (x, y); the sampling square is centred on it
    :param height_offset: z of a block resting on the table
    :param region: half-width of the sampling square
    :param air_height: goals "in the air" rise by up to this much above the table
    :param min_block_distance: initial blocks are at least this far apart (xy)
    :param min_gripper_distance: initial blocks are at least this far from the gripper (xy)
    :param stack_distance: in a non-stack-only single tower, a table goal closer than this to an
        earlier table goal is stacked on it; other goals keep this distance from block 0's goal
    :param tower_base_distance: multitower bases are at least this far apart
    :param pyramid_spacing: distance between neighbours in a pyramid row
    """

    gripper_xy: Tuple[float, float]
    height_offset: float
    region: float = 0.15
    air_height: float = 0.45
    min_block_distance: float = 0.06
    min_gripper_distance: float = 0.10
    stack_distance: float = 0.071
    tower_base_distance: float = 0.06
    pyramid_spacing: float = 0.06

    def uniform_xy(self, rng: np.random.Generator) -> np.ndarray:
        """A point drawn uniformly from the sampling square."""
        return np.asarray(self.gripper_xy) + rng.uniform(-self.region, self.region, size=2)


class SamplingError(RuntimeError):
    """A layout could not be sampled within the attempt budget."""


def sample_separated_xy(
    rng: np.random.Generator,
    geometry: Geometry,
    count: int,
    distance: float,
    avoid: Sequence[Tuple[np.ndarray, float]] = (),
    max_attempts: int = 200,
    max_restarts: int = 200,
) -> List[np.ndarray]:
    """``count`` points in the sampling square, pairwise ``>= distance`` apart and at least
    ``d`` from every ``(point, d)`` of ``avoid``, by rejection sampling.

    A point that cannot be placed within ``max_attempts`` draws restarts the whole layout
    (sequential rejection can jam for many blocks); after ``max_restarts`` restarts a
    :class:`SamplingError` is raised.
    """
    fixed = [(np.asarray(p, dtype=float), d) for p, d in avoid]
    for _ in range(max_restarts):
        points: List[np.ndarray] = []
        for _ in range(count):
            for _ in range(max_attempts):
                xy = geometry.uniform_xy(rng)
                if all(np.hypot(*(xy - p)) >= distance for p in points) and all(
                    np.hypot(*(xy - p)) >= d for p, d in fixed
                ):
                    points.append(xy)
                    break
            else:
                break
        if len(points) == count:
            return points
    raise SamplingError(
        f"could not place {count} points {distance} apart in a square of half-width "
        f"{geometry.region} after {max_restarts} restarts"
    )


def sample_initial_xy(
    rng: np.random.Generator,
    geometry: Geometry,
    count: int,
    occupied: Union[np.ndarray, Sequence[np.ndarray]] = (),
) -> List[np.ndarray]:
    """Initial (x, y) of ``count`` blocks on the table.

    Each is ``>= min_gripper_distance`` from the gripper and ``>= min_block_distance`` from
    every other block and every point of ``occupied`` (blocks already placed elsewhere).
    """
    avoid = [(np.asarray(geometry.gripper_xy), geometry.min_gripper_distance)]
    avoid += [(np.asarray(p)[:2], geometry.min_block_distance) for p in occupied]
    return sample_separated_xy(rng, geometry, count, geometry.min_block_distance, avoid=avoid)


def single_tower(rng: np.random.Generator, geometry: Geometry, n_blocks: int, stack_only: bool) -> np.ndarray:
    """Single-tower goals, shape ``(n_blocks, 3)``.

    ``stack_only=True``: a tower on a uniformly drawn base, block ``i`` at height ``i``.
    ``stack_only=False``: block 0's goal is the base, lifted into the air by ``U(0, air_height)``
    with probability 0.5; every other goal lies on the table at least ``stack_distance`` (xy)
    from block 0's goal, and a goal that lands within ``stack_distance`` of an earlier table
    goal is stacked on top of the nearest such tower (each tower's height counted once).
    """
    base = np.append(geometry.uniform_xy(rng), geometry.height_offset)
    if stack_only:
        heights = np.arange(n_blocks) * BLOCK_SIZE
        return base + np.stack([np.zeros(n_blocks), np.zeros(n_blocks), heights], axis=1)

    goals = np.empty((n_blocks, 3))
    goals[0] = base
    if rng.uniform() < 0.5:
        goals[0, 2] += rng.uniform(0.0, geometry.air_height)
    towers: List[List[float]] = []  # [x, y, number of blocks in the tower]
    for i in range(1, n_blocks):
        for _ in range(10_000):
            xy = geometry.uniform_xy(rng)
            if np.linalg.norm(xy - goals[0, :2]) >= geometry.stack_distance:
                break
        else:  # pragma: no cover - the square is far larger than the exclusion disc
            raise SamplingError("could not place a goal away from block 0's goal")
        distances = [np.linalg.norm(xy - np.asarray(t[:2])) for t in towers]
        if distances and min(distances) < geometry.stack_distance:
            tower = towers[int(np.argmin(distances))]
            goals[i] = (tower[0], tower[1], geometry.height_offset + tower[2] * BLOCK_SIZE)
            tower[2] += 1
        else:
            goals[i] = (xy[0], xy[1], geometry.height_offset)
            towers.append([xy[0], xy[1], 1])
    return goals


def pyramid_shape(n_blocks: int) -> List[Tuple[int, int]]:
    """(level, position in row) of each block of a pyramid of ``n_blocks``.

    The bottom row is the smallest ``w`` with ``w (w + 1) / 2 >= n_blocks``; rows are filled
    bottom-up and each row has one block fewer than the row below it (N = 6: 3-2-1).
    """
    width = 1
    while width * (width + 1) // 2 < n_blocks:
        width += 1
    cells = [(level, pos) for level in range(width) for pos in range(width - level)]
    return cells[:n_blocks]


def pyramid(rng: np.random.Generator, geometry: Geometry, n_blocks: int) -> np.ndarray:
    """Pyramid goals, shape ``(n_blocks, 3)``: rows along +y, ``pyramid_spacing`` apart, one
    block height per level, each level centred on the gaps of the level below.  The corner is
    drawn so that the whole pyramid stays inside the sampling square."""
    cells = pyramid_shape(n_blocks)
    width = max(pos for level, pos in cells if level == 0) + 1
    span = geometry.pyramid_spacing * (width - 1)
    gx, gy = geometry.gripper_xy
    if span > 2 * geometry.region + 1e-9:
        raise SamplingError(f"a pyramid of {n_blocks} blocks does not fit in the sampling square")
    corner_x = rng.uniform(gx - geometry.region, gx + geometry.region)
    corner_y = rng.uniform(gy - geometry.region, gy + geometry.region - span)
    goals = np.empty((n_blocks, 3))
    for i, (level, pos) in enumerate(cells):
        goals[i] = (
            corner_x,
            corner_y + geometry.pyramid_spacing * (pos + 0.5 * level),
            geometry.height_offset + BLOCK_SIZE * level,
        )
    return goals


def n_towers(n_blocks: int) -> int:
    """Number of towers of a multitower goal: 1 below 3 blocks, 2 for 3..5, 3 from 6 on."""
    if n_blocks < 3:
        return 1
    return 2 if n_blocks <= 5 else 3


def multitower(rng: np.random.Generator, geometry: Geometry, n_blocks: int) -> np.ndarray:
    """Multitower goals, shape ``(n_blocks, 3)``: :func:`n_towers` bases at least
    ``tower_base_distance`` apart; block ``i`` goes onto tower ``i % towers`` (round robin)."""
    count = n_towers(n_blocks)
    bases = sample_separated_xy(rng, geometry, count, geometry.tower_base_distance)
    goals = np.empty((n_blocks, 3))
    for i in range(n_blocks):
        x, y = bases[i % count]
        goals[i] = (x, y, geometry.height_offset + BLOCK_SIZE * (i // count))
    return goals


#: Cases that :func:`sample_goals` draws from for ``case="All"``.
CONCRETE_CASES = ("Singletower", "Pyramid", "Multitower")


def sample_goals(
    rng: np.random.Generator, geometry: Geometry, n_blocks: int, case: str, stack_only: bool
) -> Tuple[np.ndarray, str]:
    """Goals for one episode and the concrete case used (``All`` picks one uniformly)."""
    if case == "All":
        case = CONCRETE_CASES[int(rng.integers(len(CONCRETE_CASES)))]
    if case == "Singletower":
        return single_tower(rng, geometry, n_blocks, stack_only), case
    if case == "Pyramid":
        return pyramid(rng, geometry, n_blocks), case
    if case == "Multitower":
        return multitower(rng, geometry, n_blocks), case
    raise ValueError(f"unknown case {case!r}; valid values: {', '.join(CONCRETE_CASES + ('All',))}")


def _rests_on(goals: np.ndarray, i: int, j: int, tolerance: float = 1e-6) -> bool:
    """Whether goal ``i`` sits exactly on top of goal ``j``."""
    return bool(
        np.linalg.norm(goals[i, :2] - goals[j, :2]) < tolerance
        and abs(goals[i, 2] - BLOCK_SIZE - goals[j, 2]) < tolerance
    )


def placeable_blocks(
    goals: np.ndarray, height_offset: float, placed: Sequence[int], candidates: Sequence[int]
) -> List[int]:
    """The ``candidates`` that can be placed now: a goal on the table, or resting on the goal
    of a block in ``placed``."""
    return [
        i for i in candidates if abs(goals[i, 2] - height_offset) < 1e-6 or any(_rests_on(goals, i, j) for j in placed)
    ]


def choose_blocks_at_goal(rng: np.random.Generator, goals: np.ndarray, height_offset: float, count: int) -> List[int]:
    """Up to ``count`` blocks that can start at their goals, drawn at random among those that
    can be placed: a goal on the table, or on a goal already chosen.  Towers are thus built
    bottom-up (a partial stack) and no block is left in the air."""
    chosen: List[int] = []
    for _ in range(count):
        placeable = placeable_blocks(goals, height_offset, chosen, [i for i in range(len(goals)) if i not in chosen])
        if not placeable:
            break
        chosen.append(placeable[int(rng.integers(len(placeable)))])
    return chosen


def crowds_a_table_goal(
    goals: np.ndarray,
    height_offset: float,
    positions: np.ndarray,
    blocks: Sequence[int],
    targets: Sequence[int],
    radius: float,
) -> bool:
    """Whether one of ``blocks`` (at ``positions``, one row each) lies within ``radius``
    (x, y) of the table goal of another block among ``targets``: a block in the way of a
    block still to be placed on the table (e.g. block 2 on the base of a tower)."""
    table = [i for i in targets if abs(goals[i, 2] - height_offset) < 1e-6]
    return any(
        np.linalg.norm(np.asarray(p)[:2] - goals[i, :2]) < radius
        for j, p in zip(blocks, positions)
        for i in table
        if i != j
    )


def beside_placed_blocks(
    placed_xy: np.ndarray,
    positions: np.ndarray,
    blocks: Sequence[int],
    candidates: Sequence[int],
    radius: float,
) -> bool:
    """Whether one of the ``candidates`` among ``blocks`` (at ``positions``, one row each)
    lies within ``radius`` (x, y) of a placed block (``placed_xy``, one row each): the next
    block to place against the base of a partial tower."""
    rows = [p for j, p in zip(blocks, positions) if j in candidates]
    return any(np.linalg.norm(np.asarray(p)[:2] - np.asarray(q)[:2]) < radius for p in rows for q in placed_xy)


def goals_inside(goals: np.ndarray, geometry: Geometry, margin: float = 1e-9) -> bool:
    """Whether every goal's (x, y) lies inside the sampling square."""
    centre = np.asarray(geometry.gripper_xy)
    return bool(np.all(np.abs(goals[:, :2] - centre) <= geometry.region + margin))


def draw_count(rng: np.random.Generator, low: int, high: int, probability: float) -> Optional[int]:
    """With ``probability``, an integer drawn uniformly from ``low..high``; else ``None``."""
    if probability <= 0.0 or high < low or rng.uniform() >= probability:
        return None
    return int(rng.integers(low, high + 1))
