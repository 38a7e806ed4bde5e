"""Reward values, success, and the batched compute_reward that HerReplayBuffer calls."""

import numpy as np
import pytest

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.envs.ids import REWARD_TYPES
from sb3_blocks.envs.rewards import compute_reward, is_success

TABLE_Z = 0.425


def goals(blocks, gripper=(1.3, 0.75, 0.6)):
    """(achieved with gripper, desired with zero slot) from block lists."""
    return np.concatenate([np.ravel(blocks), gripper]), np.concatenate([np.ravel(blocks), np.zeros(3)])


def test_exact_values_for_a_constructed_3_block_state():
    desired = np.array([[1.3, 0.7, TABLE_Z], [1.3, 0.7, TABLE_Z + 0.05], [1.3, 0.7, TABLE_Z + 0.1]])
    achieved = desired.copy()
    achieved[1, 0] += 0.049  # within eps
    achieved[2, 1] += 0.051  # misplaced
    far_gripper = (1.3, 0.95, 0.8)
    near_gripper = desired[2] + (0.0, 0.0, 0.09)  # within 2 eps of block 2's goal
    a_far = np.concatenate([achieved.ravel(), far_gripper])
    d = np.concatenate([desired.ravel(), np.zeros(3)])
    assert compute_reward(a_far, d, "Sparse") == -1.0
    assert compute_reward(a_far, d, "Incremental") == -1.0
    assert compute_reward(a_far, d, "Block1Only") == 0.0
    np.testing.assert_allclose(compute_reward(a_far, d, "Dense"), -(0.049 + 0.051))
    assert not is_success(a_far, d)
    achieved[2] = desired[2]
    a_far = np.concatenate([achieved.ravel(), far_gripper])
    a_near = np.concatenate([achieved.ravel(), near_gripper])
    assert is_success(a_far, d) and is_success(a_near, d)  # the gripper does not matter
    # All placed: +1 with the gripper away (more than 2 eps from every goal), 0 next to the tower.
    for reward in ("Sparse", "Incremental"):
        assert compute_reward(a_far, d, reward) == 1.0
        assert compute_reward(a_near, d, reward) == 0.0
    assert compute_reward(a_near, d, "Block1Only") == 0.0
    # Incremental counts misplaced blocks: -N when none is placed.
    a_none = np.concatenate([(desired + (0.2, 0.0, 0.0)).ravel(), far_gripper])
    assert compute_reward(a_none, d, "Incremental") == -3.0
    assert compute_reward(a_none, d, "Sparse") == -1.0
    assert compute_reward(a_none, d, "Block1Only") == -1.0


def test_gripper_away_needs_distance_from_every_goal():
    desired = np.array([[1.2, 0.7, TABLE_Z], [1.4, 0.8, TABLE_Z]])
    d = np.concatenate([desired.ravel(), np.zeros(3)])
    for gripper, expected in [
        (desired[0] + (0.0, 0.0, 0.099), 0.0),  # near goal 0
        (desired[1] + (0.0, 0.0, 0.099), 0.0),  # near goal 1 only
        (desired[1] + (0.0, 0.0, 0.101), 1.0),
    ]:
        a = np.concatenate([desired.ravel(), gripper])
        assert compute_reward(a, d, "Incremental") == expected


def test_without_gripper_away_every_placed_block_gives_zero_wherever_the_gripper_is():
    desired = np.array([[1.2, 0.7, TABLE_Z], [1.4, 0.8, TABLE_Z]])
    d = np.concatenate([desired.ravel(), np.zeros(3)])
    far = np.concatenate([desired.ravel(), (1.3, 0.95, 0.8)])
    near = np.concatenate([desired.ravel(), desired[1] + (0.0, 0.0, 0.03)])
    misplaced = np.concatenate([(desired + (0.0, 0.2, 0.0)).ravel(), (1.3, 0.95, 0.8)])
    one_off = np.concatenate([desired.ravel(), (1.3, 0.95, 0.8)])
    one_off[1] += 0.06
    for reward, placed, one, none in (("Incremental", 0.0, -1.0, -2.0), ("Sparse", 0.0, -1.0, -1.0)):
        assert compute_reward(far, d, reward) == 1.0  # the default pays the +1
        assert compute_reward(far, d, reward, gripper_away=False) == placed
        assert compute_reward(near, d, reward, gripper_away=False) == placed
        assert compute_reward(one_off, d, reward, gripper_away=False) == one
        assert compute_reward(misplaced, d, reward, gripper_away=False) == none
    for reward in ("Block1Only", "Dense"):  # they have no +1: the flag changes nothing
        for a in (far, near, one_off, misplaced):
            assert compute_reward(a, d, reward, gripper_away=False) == compute_reward(a, d, reward)
    env = FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental", gripper_away=False)
    batch = np.stack([far, near, one_off, misplaced])
    np.testing.assert_array_equal(env.compute_reward(batch, np.stack([d] * 4), [{}] * 4), [0.0, 0.0, -1.0, -2.0])


def test_gripper_away_must_be_a_bool():
    with pytest.raises(ValueError, match="gripper_away must be True or False, got 'no'"):
        FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental", gripper_away="no")


def test_supported_only_counts_a_tower_bottom_up():
    tower = np.array([[1.3, 0.7, TABLE_Z], [1.3, 0.7, TABLE_Z + 0.05], [1.3, 0.7, TABLE_Z + 0.1]])
    aside = np.array([1.15, 0.9, TABLE_Z])
    d = np.concatenate([tower.ravel(), np.zeros(3)])
    grip = (1.3, 0.95, 0.8)

    def state(*moved):
        blocks = tower.copy()
        for i in moved:
            blocks[i] = aside + (0.07 * i, 0.0, 0.0)
        return np.concatenate([blocks.ravel(), grip])

    # (blocks away from their goals) -> (original count, bottom-up count)
    cases = {
        (): (0.0, 0.0),
        (2,): (-1.0, -1.0),  # the top missing: the two below count
        (0,): (-1.0, -3.0),  # blocks 1 and 2 held above an empty base: neither counts
        (1,): (-1.0, -2.0),  # block 2 above a gap: only block 0 counts
        (0, 2): (-2.0, -3.0),
        (0, 1, 2): (-3.0, -3.0),
    }
    for moved, (original, bottom_up) in cases.items():
        a = state(*moved)
        assert compute_reward(a, d, "Incremental", gripper_away=False) == original, moved
        assert compute_reward(a, d, "Incremental", gripper_away=False, supported_only=True) == bottom_up, moved
        for reward in ("Sparse", "Block1Only", "Dense"):  # only Incremental counts blocks
            assert compute_reward(a, d, reward, supported_only=True) == compute_reward(a, d, reward), (reward, moved)
        assert is_success(a, d) == (not moved)
    # with the +1: a complete tower with the gripper away still pays it
    assert compute_reward(state(), d, "Incremental", supported_only=True) == 1.0
    # goals side by side on the table, or a goal in the air beside a block: nothing is beneath
    row = np.array([[1.3, 0.7, TABLE_Z], [1.36, 0.7, TABLE_Z], [1.45, 0.7, TABLE_Z + 0.2]])
    d_row = np.concatenate([row.ravel(), np.zeros(3)])
    a_row = np.concatenate([(row + ((0.2, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))).ravel(), grip])
    assert compute_reward(a_row, d_row, "Incremental", supported_only=True) == -1.0
    # batched through the env, as HerReplayBuffer calls it, padded slots included
    env = FetchBlockConstructionEnv(
        n_blocks=3, reward_type="Incremental", gripper_away=False, supported_only=True, max_blocks=4
    )
    pad = np.zeros(3)
    batch_a = np.stack([np.concatenate([state(*m)[:-3], pad, grip]) for m in cases])
    batch_d = np.stack([np.concatenate([d[:-3], pad, pad])] * len(cases))
    expected = [bottom_up for _, bottom_up in cases.values()]
    np.testing.assert_array_equal(env.compute_reward(batch_a, batch_d, [{}] * len(cases)), expected)


def test_supported_only_must_be_a_bool():
    with pytest.raises(ValueError, match="supported_only must be True or False, got 1"):
        FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental", supported_only=1)


def test_held_penalty_counts_a_held_level_of_an_unfinished_tower_as_part_misplaced():
    tower = np.array([[1.3, 0.7, TABLE_Z], [1.3, 0.7, TABLE_Z + 0.05], [1.3, 0.7, TABLE_Z + 0.1]])
    d = np.concatenate([tower.ravel(), np.zeros(3)])
    grip = tower[1] + (0.0, 0.0, 0.01)
    two = np.concatenate([tower[:2].ravel(), (1.15, 0.9, TABLE_Z), grip])  # blocks 0, 1 placed, 2 away
    done = np.concatenate([tower.ravel(), grip])  # every block placed
    # (held, p) -> reward with blocks 0 and 1 placed and block 2 away: block 1 held at its goal
    # on block 0 counts p; block 0 (goal on the table) and block 2 (already misplaced) count no more
    for held, extra in {(0, 0, 0): 0.0, (1, 0, 0): 0.0, (0, 1, 0): 1.0, (0, 0, 1): 0.0, (0, 1, 1): 1.0}.items():
        for p in (1.0, 0.5, 0.25):
            reward = compute_reward(two, d, "Incremental", gripper_away=False, held_penalty=p, held=np.array(held))
            assert reward == -1.0 - p * extra, (held, p)
        assert compute_reward(two, d, "Incremental", gripper_away=False, held=np.array(held)) == -1.0  # option off
        # finished: holding costs nothing, and success never depends on the fingers
        assert compute_reward(done, d, "Incremental", gripper_away=False, held_penalty=1.0, held=np.array(held)) == 0
        assert is_success(done, d) and not is_success(two, d)
    # with the +1 of gripper_away: a finished tower pays it whenever the gripper is away
    far = np.concatenate([tower.ravel(), (1.3, 0.95, 0.8)])
    assert compute_reward(far, d, "Incremental", held_penalty=1.0, held=np.array([0, 0, 1])) == 1.0
    assert compute_reward(two, d, "Incremental", held_penalty=0.5, held=np.array([0, 1, 0])) == -1.5
    # with supported_only: block 2 held at its goal above a missing block 1 is misplaced once
    gap = np.concatenate([tower[0], (1.15, 0.9, TABLE_Z), tower[2], grip])
    kwargs = dict(gripper_away=False, held_penalty=0.5)
    assert compute_reward(gap, d, "Incremental", held=np.array([0, 0, 1]), **kwargs) == -1.5
    assert compute_reward(gap, d, "Incremental", supported_only=True, held=np.array([0, 0, 1]), **kwargs) == -2.0
    # goals side by side on the table: holding never costs
    row = np.array([[1.3, 0.7, TABLE_Z], [1.36, 0.7, TABLE_Z], [1.5, 0.7, TABLE_Z]])
    a_row, d_row = goals(row)
    a_row[6] += 0.2  # block 2 away
    assert compute_reward(a_row, d_row, "Incremental", held_penalty=1.0, held=np.ones(3)) == -1.0
    # batched: one held row per sample
    held = np.array([[0, 0, 0], [0, 1, 0], [0, 1, 0]])
    batch = compute_reward(np.stack([two, two, done]), np.stack([d] * 3), "Incremental", held=held, **kwargs)
    np.testing.assert_array_equal(batch, [-1.0, -1.5, 0.0])
    with pytest.raises(ValueError, match="held_penalty and release_bonus need held"):
        compute_reward(two, d, "Incremental", held_penalty=1.0)
    with pytest.raises(ValueError, match=r"held must have one entry per block slot, shape \(3,\); got shape \(2,\)"):
        compute_reward(two, d, "Incremental", held_penalty=1.0, held=np.zeros(2))


def test_release_bonus_pays_a_released_level_of_an_unfinished_tower_more_than_a_held_one():
    tower = np.array([[1.3, 0.7, TABLE_Z], [1.3, 0.7, TABLE_Z + 0.05], [1.3, 0.7, TABLE_Z + 0.1]])
    d = np.concatenate([tower.ravel(), np.zeros(3)])
    grip = tower[1] + (0.0, 0.0, 0.01)
    two = np.concatenate([tower[:2].ravel(), (1.15, 0.9, TABLE_Z), grip])  # blocks 0, 1 placed, 2 away
    done = np.concatenate([tower.ravel(), grip])
    kwargs = dict(gripper_away=False, supported_only=True)
    # (held) -> reward with blocks 0 and 1 placed, block 2 away, bonus b: block 1 let go of
    # pays b more; block 0 (goal on the table) and block 2 (misplaced) never get it
    for b in (0.5, 0.25):
        for held, reward in {(0, 0, 0): -1.0 + b, (1, 0, 0): -1.0 + b, (0, 1, 0): -1.0, (0, 0, 1): -1.0 + b}.items():
            assert compute_reward(two, d, "Incremental", release_bonus=b, held=np.array(held), **kwargs) == reward
            # finished: 0 held or not, above every unfinished reward
            assert compute_reward(done, d, "Incremental", release_bonus=b, held=np.array(held), **kwargs) == 0.0
        # with held_penalty too: the two add up
        both = dict(release_bonus=b, held_penalty=0.5, **kwargs)
        assert compute_reward(two, d, "Incremental", held=np.array([0, 1, 0]), **both) == -1.5
        assert compute_reward(two, d, "Incremental", held=np.zeros(3), **both) == -1.0 + b
    # block 0 alone placed: no level on a block is placed, so no bonus
    one = np.concatenate([tower[0], (1.15, 0.9, TABLE_Z), (1.2, 0.6, TABLE_Z), grip])
    assert compute_reward(one, d, "Incremental", release_bonus=0.5, held=np.zeros(3), **kwargs) == -2.0
    # with supported_only, block 2 resting at its goal above a missing block 1 gets no bonus
    gap = np.concatenate([tower[0], (1.15, 0.9, TABLE_Z), tower[2], grip])
    assert compute_reward(gap, d, "Incremental", release_bonus=0.5, held=np.zeros(3), **kwargs) == -2.0
    assert compute_reward(gap, d, "Incremental", release_bonus=0.5, held=np.zeros(3), gripper_away=False) == -0.5
    # batched, and the +1 of gripper_away still only for a finished tower with the gripper away
    far = np.concatenate([tower.ravel(), (1.3, 0.95, 0.8)])
    held = np.array([[0, 0, 0], [0, 1, 0], [0, 0, 0]])
    batch = compute_reward(
        np.stack([two, two, far]), np.stack([d] * 3), "Incremental", release_bonus=0.5, held=held, supported_only=True
    )
    np.testing.assert_array_equal(batch, [-0.5, -1.0, 1.0])
    with pytest.raises(ValueError, match="held_penalty and release_bonus need held"):
        compute_reward(two, d, "Incremental", release_bonus=0.5)


def test_release_bonus_env_checks_that_a_finished_construction_pays_most():
    env = FetchBlockConstructionEnv(
        n_blocks=3,
        reward_type="Incremental",
        stack_only=True,
        gripper_away=False,
        supported_only=True,
        release_bonus=0.5,
    )
    assert env.reward_reads_info
    tower = np.array([[1.3, 0.7, TABLE_Z], [1.3, 0.7, TABLE_Z + 0.05]])
    a = np.concatenate([tower.ravel(), (1.15, 0.9, TABLE_Z), tower[1]])
    d = np.concatenate([tower.ravel(), tower[1] + (0.0, 0.0, 0.05), np.zeros(3)])
    infos = [{"held": np.array([0.0, 1.0, 0.0])}, {"held": np.zeros(3)}]
    np.testing.assert_array_equal(env.compute_reward(np.stack([a] * 2), np.stack([d] * 2), infos), [-1.0, -0.5])
    with pytest.raises(ValueError, match=r"info\['held'\].*copy_info_dict=True"):
        env.compute_reward(a, d, {})
    # 4 blocks with supported_only: two levels can be placed while the top is not, so b < 0.5
    FetchBlockConstructionEnv(n_blocks=4, reward_type="Incremental", supported_only=True, release_bonus=0.45)
    with pytest.raises(ValueError, match=r"release_bonus 0.5 times the 2 tower levels .* use release_bonus < 0.5"):
        FetchBlockConstructionEnv(n_blocks=4, reward_type="Incremental", supported_only=True, release_bonus=0.5)
    # without supported_only a level can count above a misplaced base: one more level
    with pytest.raises(ValueError, match=r"release_bonus 0.5 times the 2 tower levels .* 3 blocks"):
        FetchBlockConstructionEnv(n_blocks=3, reward_type="Incremental", release_bonus=0.5)
    with pytest.raises(ValueError, match="release_bonus changes the Incremental reward only; reward_type is 'Sparse'"):
        FetchBlockConstructionEnv(n_blocks=2, reward_type="Sparse", release_bonus=0.5)
    for bad in (1.0, -0.1, True, "half"):
        with pytest.raises(ValueError, match=r"release_bonus must be a number in \[0, 1\)"):
            FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental", release_bonus=bad)
    assert not FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental", release_bonus=0.0).reward_reads_info


def test_held_penalty_env_reads_held_from_each_info_and_names_the_fix_without_it():
    env = FetchBlockConstructionEnv(
        n_blocks=3, reward_type="Incremental", stack_only=True, gripper_away=False, held_penalty=1.0
    )
    assert env.reward_reads_info
    tower = np.array([[1.3, 0.7, TABLE_Z], [1.3, 0.7, TABLE_Z + 0.05]])
    a = np.concatenate([tower.ravel(), (1.15, 0.9, TABLE_Z), tower[1]])
    d = np.concatenate([tower.ravel(), tower[1] + (0.0, 0.0, 0.05), np.zeros(3)])
    infos = np.array([{"held": np.array([0.0, 1.0, 0.0])}, {"held": np.zeros(3)}, {"held": np.array([1.0, 0, 0])}])
    np.testing.assert_array_equal(env.compute_reward(np.stack([a] * 3), np.stack([d] * 3), infos), [-2.0, -1.0, -1.0])
    assert env.compute_reward(a, d, infos[0]) == -2.0
    with pytest.raises(ValueError, match=r"info\['held'\].*copy_info_dict=True"):
        env.compute_reward(np.stack([a] * 2), np.stack([d] * 2), [{}, {}])
    assert not FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental").reward_reads_info
    assert not FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental", held_penalty=0.0).reward_reads_info
    with pytest.raises(ValueError, match="held_penalty changes the Incremental reward only; reward_type is 'Sparse'"):
        FetchBlockConstructionEnv(n_blocks=2, reward_type="Sparse", held_penalty=0.5)
    for bad in (1.5, -0.1, True, "half"):
        with pytest.raises(ValueError, match=r"held_penalty must be a number in \[0, 1\]"):
            FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental", held_penalty=bad)


@pytest.mark.parametrize("reward", REWARD_TYPES)
def test_batched_equals_per_sample_including_the_plus_one_case(reward):
    rng = np.random.default_rng(0)
    n, batch = 3, 512
    desired = rng.uniform([1.2, 0.6, TABLE_Z], [1.5, 0.9, 0.7], size=(batch, n, 3))
    noise = rng.normal(scale=0.04, size=(batch, n, 3)) * (rng.uniform(size=(batch, 1, 1)) < 0.7)
    achieved = desired + noise
    gripper = desired[:, 0] + rng.uniform(-0.3, 0.3, size=(batch, 3))
    ach = np.concatenate([achieved.reshape(batch, -1), gripper], axis=1)
    des = np.concatenate([desired.reshape(batch, -1), np.zeros((batch, 3))], axis=1)
    env = FetchBlockConstructionEnv(n_blocks=n, reward_type=reward)
    batched = env.compute_reward(ach, des, [{}] * batch)
    assert batched.shape == (batch,)
    single = np.array([env.compute_reward(ach[i], des[i], {}) for i in range(batch)])
    np.testing.assert_array_equal(batched, single)
    if reward in ("Sparse", "Incremental"):
        values = set(batched.tolist())
        assert 1.0 in values and 0.0 in values and -1.0 in values, values


def test_padded_slots_count_as_neither_placed_nor_misplaced():
    real = np.array([[1.3, 0.7, TABLE_Z], [1.35, 0.8, TABLE_Z]])
    a, d = goals(real, gripper=(1.3, 0.95, 0.8))
    pad_a = np.concatenate([real.ravel(), np.zeros(9), (1.3, 0.95, 0.8)])
    pad_d = np.concatenate([real.ravel(), np.zeros(12)])
    for reward in REWARD_TYPES:
        assert compute_reward(pad_a, pad_d, reward) == compute_reward(a, d, reward)
    assert is_success(pad_a, pad_d)


def test_reward_rejects_goals_of_the_wrong_size():
    with pytest.raises(ValueError, match="3 \\* n_blocks \\+ 3 entries"):
        compute_reward(np.zeros(7), np.zeros(7), "Sparse")
    with pytest.raises(ValueError, match="shapes differ"):
        compute_reward(np.zeros(6), np.zeros(9), "Sparse")
    with pytest.raises(ValueError, match="unknown reward type"):
        compute_reward(np.ones(6), np.ones(6), "Shaped")


def test_step_reward_equals_compute_reward_on_its_goals():
    env = FetchBlockConstructionEnv(n_blocks=2, reward_type="Incremental", p_start_at_goal=1.0)
    env.reset(seed=0)
    rewards = set()
    for t in range(60):
        obs, reward, _, _, info = env.step(np.array([0.0, 0.0, 1.0 if t < 10 else 0.0, 0.0]))
        assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        rewards.add(reward)
    assert rewards <= {-2.0, -1.0, 0.0, 1.0}


@pytest.mark.parametrize(
    "option, held_extra, released_extra",
    [({"held_penalty": 1.0}, -1.0, 0.0), ({"release_bonus": 0.5}, 0.0, 0.5)],
    ids=["held_penalty", "release_bonus"],
)
def test_held_comes_from_both_fingers_touching_and_a_released_level_pays_more(option, held_extra, released_extra):
    env = FetchBlockConstructionEnv(
        n_blocks=3,
        reward_type="Incremental",
        stack_only=True,
        p_start_at_goal=1.0,
        p_start_holding_top=1.0,
        gripper_away=False,
        supported_only=True,
        **option,
    )
    seen = set()
    for seed in range(4):
        obs, info = env.reset(seed=seed)
        placed, top = env.blocks_at_goal, env.block_in_gripper
        expected = np.zeros(3)
        expected[top] = 1.0
        np.testing.assert_array_equal(info["held"], expected)  # the block beneath is touched by neither finger
        seen.add(len(placed))
        obs, reward, *_, info = env.step(np.zeros(4))  # still holding
        np.testing.assert_array_equal(info["held"], expected)
        on_block = len(placed) >= 2  # the held top rests on block 0 (else it is block 0, on the table)
        assert reward == -(3 - len(placed)) + held_extra * on_block
        assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        for _ in range(8):  # open the fingers: the block stays at its goal and is no longer held
            obs, reward, *_, info = env.step(np.array([0.0, 0.0, 0.0, 1.0]))
        np.testing.assert_array_equal(info["held"], np.zeros(3))
        assert reward == -(3 - len(placed)) + released_extra * on_block
        assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        assert np.linalg.norm(obs["achieved_goal"][3 * top : 3 * top + 3] - env.goal[top]) < env.distance_threshold
    assert seen == {1, 2}
