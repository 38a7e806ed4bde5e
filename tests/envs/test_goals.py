"""Geometry of sampled goals and initial layouts (pure functions and through the env)."""

import itertools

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


def test_start_near_gripper_fills_the_region_the_usual_placement_leaves_out():
    env = FetchBlockConstructionEnv(n_blocks=3, p_start_near_gripper=1.0)
    gripper_xy = env.initial_gripper_xpos[:2]
    nearest = []
    for seed in range(40):
        env.reset(seed=seed)
        positions = env.block_positions()
        distances = np.linalg.norm(positions[:, :2] - gripper_xy, axis=1)
        near = np.flatnonzero(distances < 0.1)
        assert len(near) == 1, f"seed {seed}: expected exactly one block within 10 cm, got {distances}"
        np.testing.assert_allclose(positions[:, 2], env.height_offset, atol=1e-9)  # on the table
        others = np.delete(positions, near, axis=0)
        gaps = np.linalg.norm(others[:, None, :2] - positions[None, near, :2], axis=-1)
        assert gaps.min() >= 0.06 - 1e-9, "the other blocks keep their distance from the near one"
        nearest.append(distances.min())
    assert min(nearest) < 0.02 and max(nearest) > 0.08  # spread over [0, 10 cm)
    # Off (the default), the reset stream is the usual one: 10 cm or more from the gripper.
    default, off = (
        FetchBlockConstructionEnv(n_blocks=3),
        FetchBlockConstructionEnv(n_blocks=3, p_start_near_gripper=0.0),
    )
    for seed in range(5):
        a, _ = default.reset(seed=seed)
        b, _ = off.reset(seed=seed)
        np.testing.assert_array_equal(a["observation"], b["observation"])
        assert np.linalg.norm(default.block_positions()[:, :2] - gripper_xy, axis=1).min() >= 0.1
