"""Geometry of sampled goals and initial layouts (pure functions and through the env)."""

import itertools
import pickle

import numpy as np
import pytest

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.envs import goals as G

GEOMETRY = G.Geometry(gripper_xy=(1.342, 0.749), height_offset=0.4247)
TABLE_X, TABLE_Y = (1.05, 1.55), (0.40, 1.10)


def towers(goals):
    """Group goals by (x, y) column: {(x, y): sorted heights}."""
    columns = {}
    for g in goals:
        key = next((k for k in columns if np.hypot(k[0] - g[0], k[1] - g[1]) < 1e-9), (g[0], g[1]))
        columns.setdefault(key, []).append(g[2])
    return {k: sorted(v) for k, v in columns.items()}


def assert_stacked_from_table(column_heights):
    expected = GEOMETRY.height_offset + G.BLOCK_SIZE * np.arange(len(column_heights))
    np.testing.assert_allclose(column_heights, expected, atol=1e-9)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 17])
def test_stack_only_tower_is_vertical_with_5cm_steps(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        goals = G.single_tower(rng, GEOMETRY, n, stack_only=True)
        assert goals.shape == (n, 3)
        np.testing.assert_allclose(goals[:, :2] - goals[0, :2], 0.0)
        np.testing.assert_allclose(np.diff(goals[:, 2]), 0.05)
        assert goals[0, 2] == GEOMETRY.height_offset
        assert G.goals_inside(goals, GEOMETRY)


@pytest.mark.parametrize("n", [2, 4, 8, 17])
def test_non_stack_tower_goals(n):
    rng = np.random.default_rng(0)
    in_air = 0
    for _ in range(200):
        goals = G.single_tower(rng, GEOMETRY, n, stack_only=False)
        assert G.goals_inside(goals, GEOMETRY)
        assert GEOMETRY.height_offset <= goals[0, 2] <= GEOMETRY.height_offset + 0.45
        in_air += goals[0, 2] > GEOMETRY.height_offset
        rest = goals[1:]
        assert np.all(np.hypot(*(rest[:, :2] - goals[0, :2]).T) >= GEOMETRY.stack_distance)
        # Other goals form towers that rise from the table in 5 cm steps (heights counted once),
        # with bases at least stack_distance apart.
        columns = towers(rest)
        for heights in columns.values():
            assert_stacked_from_table(heights)
        for a, b in itertools.combinations(columns, 2):
            assert np.hypot(a[0] - b[0], a[1] - b[1]) >= GEOMETRY.stack_distance
    assert 60 < in_air < 140  # block 0 in the air with probability 0.5


def test_pyramid_shapes():
    assert G.pyramid_shape(1) == [(0, 0)]
    assert G.pyramid_shape(3) == [(0, 0), (0, 1), (1, 0)]
    assert G.pyramid_shape(6) == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (2, 0)]  # 3-2-1
    assert [level for level, _ in G.pyramid_shape(17)].count(0) == 6


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6, 10, 17])
def test_pyramid_goals(n):
    rng = np.random.default_rng(n)
    for _ in range(50):
        goals = G.pyramid(rng, GEOMETRY, n)
        assert G.goals_inside(goals, GEOMETRY)
        np.testing.assert_allclose(goals[:, 0] - goals[0, 0], 0.0)  # a row along +y
        levels = np.round((goals[:, 2] - GEOMETRY.height_offset) / 0.05).astype(int)
        np.testing.assert_allclose(goals[:, 2], GEOMETRY.height_offset + 0.05 * levels)
        for level in range(1, levels.max() + 1):
            below = np.sort(goals[levels == level - 1, 1])
            here = np.sort(goals[levels == level, 1])
            np.testing.assert_allclose(np.diff(below), 0.06)
            assert len(here) < len(below)
            # Each block rests on the gap between two blocks of the level below.
            for y in here:
                assert np.isclose(np.abs(below - y), 0.03).sum() == 2


@pytest.mark.parametrize("n, expected", [(1, 1), (2, 1), (3, 2), (5, 2), (6, 3), (17, 3)])
def test_multitower_counts_and_shape(n, expected):
    assert G.n_towers(n) == expected
    rng = np.random.default_rng(n)
    for _ in range(50):
        goals = G.multitower(rng, GEOMETRY, n)
        columns = towers(goals)
        assert len(columns) == expected
        sizes = sorted(len(h) for h in columns.values())
        assert sizes[-1] - sizes[0] <= 1  # round robin: heights differ by at most one
        for heights in columns.values():
            assert_stacked_from_table(heights)
        for a, b in itertools.combinations(columns, 2):
            assert np.hypot(a[0] - b[0], a[1] - b[1]) >= 0.06
        assert G.goals_inside(goals, GEOMETRY)


@pytest.mark.parametrize("n", [1, 4, 12, 17])
def test_initial_blocks_are_apart_and_away_from_the_gripper(n):
    rng = np.random.default_rng(n)
    for _ in range(10):
        xy = np.array(G.sample_initial_xy(rng, GEOMETRY, n))
        assert xy.shape == (n, 2)
        for a, b in itertools.combinations(xy, 2):
            assert np.hypot(*(a - b)) >= 0.06
        assert np.all(np.hypot(*(xy - GEOMETRY.gripper_xy).T) >= 0.10)
        assert np.all(np.abs(xy - GEOMETRY.gripper_xy) <= 0.15)


@pytest.mark.parametrize("case", ["Singletower", "Pyramid", "Multitower", "All"])
@pytest.mark.parametrize("n", [1, 3, 17])
def test_env_goals_and_blocks_lie_on_the_table(case, n):
    env = FetchBlockConstructionEnv(n_blocks=n, case=case, stack_only=True)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        goal = obs["desired_goal"][:-3].reshape(n, 3)
        blocks = obs["achieved_goal"][:-3].reshape(n, 3)
        for points in (goal, blocks):
            assert np.all((TABLE_X[0] < points[:, 0]) & (points[:, 0] < TABLE_X[1]))
            assert np.all((TABLE_Y[0] < points[:, 1]) & (points[:, 1] < TABLE_Y[1]))
            assert np.all(points[:, 2] >= env.height_offset - 1e-6)
        for a, b in itertools.combinations(blocks, 2):
            assert np.hypot(*(a[:2] - b[:2])) >= 0.06
        np.testing.assert_allclose(blocks[:, 2], env.height_offset, atol=1e-9)


def test_simple_case_starts_one_block_at_its_goal():
    env = FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental", simple_case=True)
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        d = np.linalg.norm(obs["achieved_goal"][:6].reshape(2, 3) - obs["desired_goal"][:6].reshape(2, 3), axis=1)
        assert len(env.blocks_at_goal) == 1
        assert d[env.blocks_at_goal[0]] < 1e-9
        # The block at its goal is on the table, never in the air.
        assert abs(obs["desired_goal"][3 * env.blocks_at_goal[0] + 2] - env.height_offset) < 1e-9
    # It stays there: the first step does not disturb it.
    obs, *_ = env.step(np.zeros(4))
    i = env.blocks_at_goal[0]
    assert np.linalg.norm(obs["achieved_goal"][3 * i : 3 * i + 3] - env.goal[i]) < 0.005


def test_start_at_goal_builds_partial_towers_bottom_up():
    env = FetchBlockConstructionEnv(n_blocks=4, case="Singletower", stack_only=True, p_start_at_goal=1.0)
    counts = set()
    for seed in range(30):
        env.reset(seed=seed)
        placed = sorted(env.blocks_at_goal)
        counts.add(len(placed))
        assert placed == list(range(len(placed)))  # a tower is built from its base
        np.testing.assert_allclose(env.block_positions()[placed], env.goal[placed], atol=1e-9)
    assert counts == {1, 2, 3}
    never = FetchBlockConstructionEnv(n_blocks=4, p_start_at_goal=0.0)
    for seed in range(10):
        never.reset(seed=seed)
        assert never.blocks_at_goal == []


def test_start_in_gripper_holds_the_block():
    env = FetchBlockConstructionEnv(n_blocks=2, p_start_in_gripper=1.0)
    obs, _ = env.reset(seed=5)
    held = env.block_in_gripper
    assert held is not None
    np.testing.assert_allclose(obs["observation"][10 + 15 * held : 13 + 15 * held], obs["observation"][:3], atol=1e-6)
    for _ in range(10):
        obs, *_ = env.step(np.array([0.0, 0.0, 1.0, -1.0]))
    block_z = obs["observation"][12 + 15 * held]
    assert block_z > env.height_offset + 0.2  # lifted with the gripper


def test_start_near_block_puts_the_open_gripper_just_above_a_block():
    env = FetchBlockConstructionEnv(n_blocks=3, p_start_near_block=1.0)
    heights, offsets = [], []
    for seed in range(12):
        obs, _ = env.reset(seed=seed)
        near = env.block_near_gripper
        assert near is not None and env.block_in_gripper is None
        grip, block = obs["observation"][:3], obs["observation"][10 + 15 * near : 13 + 15 * near]
        np.testing.assert_allclose(block[2], env.height_offset, atol=1e-3)  # still on the table
        offsets.append(np.abs(grip[:2] - block[:2]).max())
        heights.append(grip[2] - block[2])
        np.testing.assert_allclose(obs["observation"][3:5], 0.05, atol=2e-3)  # fingers open
        assert np.abs(obs["observation"][5:8]).max() < 1e-3, "the gripper has stopped"
    assert max(offsets) <= 0.02 + 2e-3 and min(heights) >= -2e-3 and max(heights) <= 0.1 + 2e-3
    assert max(heights) - min(heights) > 0.05  # spread over the height range
    # Closing and lifting from there picks the block up.
    env.reset(seed=0)
    near = env.block_near_gripper
    for action in [[0, 0, -1.0, 1]] * 5 + [[0, 0, 0, -1.0]] * 4 + [[0, 0, 1.0, -1.0]] * 6:
        obs, *_ = env.step(np.array(action))
    assert obs["observation"][12 + 15 * near] > env.height_offset + 0.1
    # A block in the gripper takes precedence; off (the default), resets are the usual ones.
    both = FetchBlockConstructionEnv(n_blocks=1, p_start_in_gripper=1.0, p_start_near_block=1.0)
    both.reset(seed=0)
    assert both.block_in_gripper == 0 and both.block_near_gripper is None
    default, off = FetchBlockConstructionEnv(n_blocks=3), FetchBlockConstructionEnv(n_blocks=3, p_start_near_block=0.0)
    for seed in range(5):
        a, _ = default.reset(seed=seed)
        b, _ = off.reset(seed=seed)
        np.testing.assert_array_equal(a["observation"], b["observation"])
        assert off.block_near_gripper is None


def test_near_block_height_raises_the_near_block_start_and_nothing_else():
    high = FetchBlockConstructionEnv(n_blocks=3, p_start_near_block=1.0, near_block_height=0.25)
    low = FetchBlockConstructionEnv(n_blocks=3, p_start_near_block=1.0)
    heights = []
    for seed in range(12):
        a, _ = high.reset(seed=seed)
        b, _ = low.reset(seed=seed)
        near = high.block_near_gripper
        assert near == low.block_near_gripper, "the height draws no extra random number"
        block = slice(10 + 15 * near, 13 + 15 * near)
        np.testing.assert_allclose(a["observation"][block], b["observation"][block], atol=1e-6)  # same blocks
        np.testing.assert_allclose(a["observation"][:2], b["observation"][:2], atol=5e-3)  # same x, y
        heights.append(a["observation"][2] - a["observation"][block][2])
        # Same uniform draw, scaled: 2.5 times as high above the block as at the default 10 cm.
        np.testing.assert_allclose(heights[-1], 2.5 * (b["observation"][2] - b["observation"][block][2]), atol=5e-3)
    assert min(heights) >= -5e-3 and max(heights) <= 0.25 + 5e-3
    assert max(heights) > 0.15, f"no start above the default 10 cm: {max(heights):.3f}"
    # Off, the height changes nothing.
    plain = FetchBlockConstructionEnv(n_blocks=3)
    moved = FetchBlockConstructionEnv(n_blocks=3, near_block_height=0.25)
    for seed in range(3):
        np.testing.assert_array_equal(
            plain.reset(seed=seed)[0]["observation"], moved.reset(seed=seed)[0]["observation"]
        )


def test_start_holding_top_closes_the_fingers_on_the_highest_placed_block_where_it_rests():
    env = FetchBlockConstructionEnv(
        n_blocks=3, stack_only=True, reward_type="Incremental", p_start_at_goal=1.0, p_start_holding_top=1.0
    )
    placed_counts = set()
    for seed in range(6):
        obs, _ = env.reset(seed=seed)
        placed, top = env.blocks_at_goal, env.block_in_gripper
        placed_counts.add(len(placed))
        assert top == max(placed, key=lambda i: env.goal[i, 2]), "the highest placed block is held"
        assert env.block_near_gripper is None
        blocks = obs["achieved_goal"][:9].reshape(3, 3)
        distances = np.linalg.norm(blocks - env.goal[:3], axis=1)
        assert distances[placed].max() < 2e-3, f"the tower moved while the fingers closed: {distances}"
        np.testing.assert_allclose(blocks[top], obs["observation"][:3], atol=2e-3)  # between the fingers
        start_z = blocks[top, 2]
        for _ in range(4):
            obs, *_ = env.step(np.array([0.0, 0.0, 1.0, -1.0]))
        blocks = obs["achieved_goal"][:9].reshape(3, 3)
        assert blocks[top, 2] > start_z + 0.1, "the held block rises with the gripper"
        for i in placed:
            if i != top:
                assert np.linalg.norm(blocks[i] - env.goal[i]) < 2e-3, f"block {i} beneath the held one moved"
    assert placed_counts == {1, 2}
    # No block at its goal: nothing to hold, the other starts apply; off, resets are the usual ones.
    bare = FetchBlockConstructionEnv(n_blocks=3, p_start_holding_top=1.0)
    bare.reset(seed=0)
    assert bare.blocks_at_goal == [] and bare.block_in_gripper is None
    default = FetchBlockConstructionEnv(n_blocks=3, p_start_at_goal=0.5, p_start_in_gripper=0.5)
    off = FetchBlockConstructionEnv(n_blocks=3, p_start_at_goal=0.5, p_start_in_gripper=0.5, p_start_holding_top=0.0)
    for seed in range(5):
        a, _ = default.reset(seed=seed)
        b, _ = off.reset(seed=seed)
        np.testing.assert_array_equal(a["observation"], b["observation"])


def test_help_next_block_helps_with_the_block_the_tower_needs_next():
    def helped(**kwargs):
        """{(blocks at goal, block in the gripper or under it)} over 40 resets."""
        env = FetchBlockConstructionEnv(n_blocks=3, case="Singletower", stack_only=True, **kwargs)
        seen = set()
        for seed in range(40):
            env.reset(seed=seed)
            block = env.block_in_gripper if env.block_in_gripper is not None else env.block_near_gripper
            assert block is not None and block not in env.blocks_at_goal
            seen.add((len(env.blocks_at_goal), block))
        return seen

    for start in ({"p_start_in_gripper": 1.0}, {"p_start_near_block": 1.0}):
        # with nothing placed the next block is the base (block 0); with k placed, block k
        assert helped(help_next_block=True, **start) == {(0, 0)}
        assert helped(help_next_block=True, p_start_at_goal=1.0, **start) == {(1, 1), (2, 2)}
        # the default takes any free block
        assert {block for _, block in helped(**start)} == {0, 1, 2}
    # goals on the table only (stack False, the last block's goal maybe in the air): any free block
    flat = FetchBlockConstructionEnv(n_blocks=3, stack_only=False, p_start_in_gripper=1.0, help_next_block=True)
    held = set()
    for seed in range(30):
        flat.reset(seed=seed)
        held.add(flat.block_in_gripper)
    assert held == {0, 1, 2}
    # off, resets are draw for draw the usual ones
    plain = FetchBlockConstructionEnv(n_blocks=3, p_start_in_gripper=0.3, p_start_near_block=0.4)
    off = FetchBlockConstructionEnv(n_blocks=3, p_start_in_gripper=0.3, p_start_near_block=0.4, help_next_block=False)
    for seed in range(5):
        np.testing.assert_array_equal(plain.reset(seed=seed)[0]["observation"], off.reset(seed=seed)[0]["observation"])
    with pytest.raises(ValueError, match="help_next_block must be True or False"):
        FetchBlockConstructionEnv(n_blocks=2, help_next_block="yes")


def test_start_above_tower_puts_the_open_gripper_over_the_highest_placed_block():
    env = FetchBlockConstructionEnv(
        n_blocks=3, stack_only=True, reward_type="Incremental", p_start_at_goal=1.0, p_start_above_tower=1.0
    )
    heights, counts = [], set()
    for seed in range(12):
        obs, info = env.reset(seed=seed)
        assert env.blocks_at_goal and env.block_in_gripper is None and env.block_near_gripper is None
        top = max(env.blocks_at_goal, key=lambda i: env.goal[i, 2])
        grip = obs["observation"][:3]
        assert np.abs(grip[:2] - env.goal[top, :2]).max() <= 0.05 + 2e-3
        heights.append(grip[2] - env.goal[top, 2])
        np.testing.assert_allclose(obs["observation"][3:5], 0.05, atol=2e-3)  # fingers open
        np.testing.assert_array_equal(info["held"], np.zeros(3))
        for i in env.blocks_at_goal:  # the move there leaves the placed blocks where they are
            assert np.linalg.norm(obs["observation"][10 + 15 * i : 13 + 15 * i] - env.goal[i]) < 0.01, (seed, i)
        counts.add(len(env.blocks_at_goal))
    assert min(heights) >= 0.10 - 2e-3 and max(heights) <= 0.25 + 2e-3 and max(heights) - min(heights) > 0.07
    assert counts == {1, 2}
    # nothing placed: the usual start; holding the top block takes precedence; off, resets are the usual ones
    none_placed = FetchBlockConstructionEnv(n_blocks=3, p_start_above_tower=1.0)
    plain = FetchBlockConstructionEnv(n_blocks=3)
    np.testing.assert_array_equal(none_placed.reset(seed=0)[0]["observation"], plain.reset(seed=0)[0]["observation"])
    both = FetchBlockConstructionEnv(n_blocks=3, p_start_at_goal=1.0, p_start_holding_top=1.0, p_start_above_tower=1.0)
    both.reset(seed=0)
    assert both.block_in_gripper is not None
    partial = FetchBlockConstructionEnv(n_blocks=3, p_start_at_goal=0.5)
    off = FetchBlockConstructionEnv(n_blocks=3, p_start_at_goal=0.5, p_start_above_tower=0.0)
    for seed in range(5):
        np.testing.assert_array_equal(
            partial.reset(seed=seed)[0]["observation"], off.reset(seed=seed)[0]["observation"]
        )
    with pytest.raises(ValueError, match="p_start_above_tower"):
        FetchBlockConstructionEnv(n_blocks=3, p_start_above_tower=1.5)


def test_crowds_a_table_goal_reads_only_other_blocks_table_goals():
    goals = np.array([[1.3, 0.7, 0.42], [1.3, 0.7, 0.47], [1.1, 0.6, 0.42]])
    near_base = np.array([[1.34, 0.7]])
    assert G.crowds_a_table_goal(goals, 0.42, near_base, [1], [0, 1, 2], 0.05)
    assert not G.crowds_a_table_goal(goals, 0.42, near_base, [1], [0, 1, 2], 0.03)  # farther than the radius
    assert not G.crowds_a_table_goal(goals, 0.42, near_base, [0], [0, 1, 2], 0.05)  # a block's own goal
    assert not G.crowds_a_table_goal(goals, 0.42, near_base, [2], [1, 2], 0.05)  # block 0 at its goal already
    # block 1's goal is in the air: standing under it crowds nothing
    assert not G.crowds_a_table_goal(goals[[1, 2]], 0.42, near_base, [1], [0, 1], 0.05)


def test_crowded_start_draws_the_standard_layouts_with_a_block_on_anothers_base():
    def min_distance_to_base(env, seed):
        obs, _ = env.reset(seed=seed)
        blocks = obs["observation"][10:].reshape(-1, 15)[:, :3]
        return float(np.linalg.norm(blocks[1:, :2] - env.goal[0, :2], axis=1).min()), blocks

    crowded = FetchBlockConstructionEnv(n_blocks=3, stack_only=True, reward_type="Incremental", p_start_crowded=1.0)
    plain = FetchBlockConstructionEnv(n_blocks=3, stack_only=True, reward_type="Incremental")
    distances, reachable = [], []
    for seed in range(40):
        distances.append(min_distance_to_base(crowded, seed)[0])
        # blocks start >= 10 cm from the gripper: a base within 3 cm of it cannot be crowded
        gap = np.linalg.norm(crowded.goal[0, :2] - np.asarray(crowded.geometry.gripper_xy))
        reachable.append(gap > crowded.geometry.min_gripper_distance - crowded.crowded_radius + 0.005)
    distances = np.array(distances)
    assert distances[reachable].max() < 0.07 and distances.min() < 0.03 and sum(reachable) >= 30, distances
    assert (distances[~np.array(reachable)] >= 0.07).all()  # those keep the last layout drawn
    standard = [min_distance_to_base(plain, seed)[0] for seed in range(40)]
    assert 0.05 < np.mean(np.array(standard) < 0.07) < 0.5  # the standard start has some, not most
    for seed in range(10):  # still the standard start's rules: blocks on the table, 6 cm apart
        _, blocks = min_distance_to_base(crowded, seed)
        np.testing.assert_allclose(blocks[:, 2], crowded.height_offset, atol=2e-3)
        gaps = [np.linalg.norm(blocks[i, :2] - blocks[j, :2]) for i, j in itertools.combinations(range(3), 2)]
        assert min(gaps) >= 0.06 - 1e-3, (seed, gaps)
    wide = FetchBlockConstructionEnv(n_blocks=3, stack_only=True, p_start_crowded=1.0, crowded_radius=0.12)
    assert max(min_distance_to_base(wide, seed)[0] for seed in range(20)) < 0.12
    # half the time: some standard draws; off, resets are draw for draw the usual ones
    half = FetchBlockConstructionEnv(n_blocks=3, stack_only=True, p_start_crowded=0.5)
    assert max(min_distance_to_base(half, seed)[0] for seed in range(40)) > 0.07
    off = FetchBlockConstructionEnv(n_blocks=3, stack_only=True, reward_type="Incremental", p_start_crowded=0.0)
    for seed in range(5):
        np.testing.assert_array_equal(plain.reset(seed=seed)[0]["observation"], off.reset(seed=seed)[0]["observation"])
    # a partial stack with the base placed: no table goal left to crowd, the usual layout is kept
    partial = FetchBlockConstructionEnv(n_blocks=3, stack_only=True, p_start_at_goal=1.0, p_start_crowded=1.0)
    partial.reset(seed=0)
    assert 0 in partial.blocks_at_goal
    with pytest.raises(ValueError, match="p_start_crowded"):
        FetchBlockConstructionEnv(n_blocks=3, p_start_crowded=2.0)
    with pytest.raises(ValueError, match=r"crowded_radius must be a distance in metres in \(0, 0.3\]"):
        FetchBlockConstructionEnv(n_blocks=3, crowded_radius=0.0)


def test_beside_placed_blocks_reads_only_the_candidates():
    placed_xy = np.array([[1.3, 0.7, 0.42]])
    positions = np.array([[1.365, 0.7], [1.2, 0.6]])
    assert G.beside_placed_blocks(placed_xy, positions, [1, 2], [1], 0.07)
    assert not G.beside_placed_blocks(placed_xy, positions, [1, 2], [1], 0.06)  # 6.5 cm away
    assert not G.beside_placed_blocks(placed_xy, positions, [1, 2], [2], 0.07)  # block 2 is far
    assert not G.beside_placed_blocks(placed_xy[:0], positions, [1, 2], [1, 2], 0.07)  # nothing placed


def _next_block_distance(env, seed):
    """Distance (x, y) from the tower's base to the lowest block not at its goal, the blocks'
    positions, and the blocks at their goals, after ``env.reset(seed=seed)``."""
    obs, _ = env.reset(seed=seed)
    blocks = obs["observation"][10:].reshape(-1, 15)[:, :3]
    following = len(env.blocks_at_goal)  # a stack is placed bottom-up: blocks 0..k-1
    return float(np.linalg.norm(blocks[following, :2] - env.goal[0, :2])), blocks, list(env.blocks_at_goal)


def test_beside_tower_start_puts_the_next_block_against_the_partial_tower():
    kwargs = dict(n_blocks=3, stack_only=True, reward_type="Incremental", p_start_at_goal=1.0)
    beside = FetchBlockConstructionEnv(p_start_beside_tower=1.0, **kwargs)
    plain = FetchBlockConstructionEnv(**kwargs)
    distances, reachable = [], []
    for seed in range(40):
        distance, blocks, placed = _next_block_distance(beside, seed)
        assert placed == list(range(len(placed))) and 1 <= len(placed) <= 2, placed
        distances.append(distance)
        gap = np.linalg.norm(beside.goal[0, :2] - np.asarray(beside.geometry.gripper_xy))
        reachable.append(gap > beside.geometry.min_gripper_distance - beside.crowded_radius + 0.005)
        free = blocks[len(placed) :]  # still the standard start's rules on the table
        np.testing.assert_allclose(free[:, 2], beside.height_offset, atol=2e-3)
        assert np.linalg.norm(free[:, :2] - beside.goal[0, :2], axis=1).min() >= 0.06 - 1e-3, (seed, distance)
    distances = np.array(distances)
    assert sum(reachable) >= 30 and distances[reachable].max() < 0.07, distances
    assert (distances[~np.array(reachable)] >= 0.07).all()  # those keep the last layout drawn
    standard = np.array([_next_block_distance(plain, seed)[0] for seed in range(40)])
    assert np.mean(standard < 0.07) < 0.2, standard  # rare in the standard start
    # reproducible from the seed, and pickled with the env
    clone = pickle.loads(pickle.dumps(beside))
    for seed in range(3):
        np.testing.assert_array_equal(
            beside.reset(seed=seed)[0]["observation"], clone.reset(seed=seed)[0]["observation"]
        )
    # half the time: some standard layouts
    half = FetchBlockConstructionEnv(p_start_beside_tower=0.5, **kwargs)
    assert max(_next_block_distance(half, seed)[0] for seed in range(40)) > 0.07
    # a wider radius is read too
    wide = FetchBlockConstructionEnv(p_start_beside_tower=1.0, crowded_radius=0.12, **kwargs)
    assert max(_next_block_distance(wide, seed)[0] for seed in range(20)) < 0.12


def test_beside_tower_start_changes_nothing_without_a_partial_tower_or_at_zero():
    standard = dict(n_blocks=3, stack_only=True, reward_type="Incremental")
    plain = FetchBlockConstructionEnv(**standard)
    no_tower = FetchBlockConstructionEnv(p_start_beside_tower=1.0, **standard)  # nothing placed
    off = FetchBlockConstructionEnv(p_start_at_goal=0.5, p_start_beside_tower=0.0, **standard)
    at_goal = FetchBlockConstructionEnv(p_start_at_goal=0.5, **standard)
    for seed in range(5):
        expected = plain.reset(seed=seed)[0]["observation"]
        np.testing.assert_array_equal(expected, no_tower.reset(seed=seed)[0]["observation"])
        np.testing.assert_array_equal(
            at_goal.reset(seed=seed)[0]["observation"], off.reset(seed=seed)[0]["observation"]
        )
    with pytest.raises(ValueError, match="p_start_beside_tower"):
        FetchBlockConstructionEnv(n_blocks=3, p_start_beside_tower=1.5)


def test_beside_tower_with_crowded_starts_meets_both_or_only_beside_once_the_base_is_placed():
    env = FetchBlockConstructionEnv(
        n_blocks=3, stack_only=True, p_start_at_goal=0.5, p_start_beside_tower=1.0, p_start_crowded=1.0
    )
    partial = 0
    for seed in range(30):
        distance, blocks, placed = _next_block_distance(env, seed)
        gap = np.linalg.norm(env.goal[0, :2] - np.asarray(env.geometry.gripper_xy))
        if gap <= env.geometry.min_gripper_distance - env.crowded_radius + 0.005:
            continue  # a base this near the gripper's start cannot have a block within 7 cm
        if placed:  # the base is placed: no table goal to crowd, the next block beside the tower
            partial += 1
            assert distance < 0.07, (seed, distance)
        else:  # standard start: p_start_crowded alone, a block on or beside the base's goal
            assert np.linalg.norm(blocks[1:, :2] - env.goal[0, :2], axis=1).min() < 0.07, seed
    assert 5 <= partial <= 25, partial
