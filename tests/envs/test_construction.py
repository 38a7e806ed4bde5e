"""The environment: API conformance, layout, seeding, pickling, variants, bad input, rendering."""

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.envs.ids import CASES, REWARD_TYPES
from sb3_blocks.envs.scripted import PickAndPlaceScript
from tests.envs.helpers import env_id, make

SAMPLE = [(n, case, reward) for n in (1, 2, 4) for case in CASES for reward in REWARD_TYPES]


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("n, case, reward", SAMPLE)
def test_gymnasium_and_sb3_checkers_pass(n, case, reward):
    env = make(n, case=case, reward_type=reward, stack_only=n % 2 == 0)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=False)
    obs, info = env.reset(seed=1)
    assert obs["observation"].shape == (10 + 15 * n,)
    assert obs["achieved_goal"].shape == obs["desired_goal"].shape == (3 * n + 3,)
    assert set(info) == {"is_success", "n_blocks", "held"}
    np.testing.assert_array_equal(info["held"], np.zeros(n))  # nothing between the fingers at the start


def test_observation_layout_matches_the_simulation():
    env = make(3, case="Singletower", stack_only=True).unwrapped
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.array([0.3, -0.2, 0.1, 0.5]))
    o = obs["observation"]
    grip = env.data.site_xpos[env._grip_site]
    np.testing.assert_array_equal(o[:3], grip)
    np.testing.assert_array_equal(obs["achieved_goal"][-3:], grip)
    np.testing.assert_array_equal(obs["desired_goal"][-3:], 0.0)
    blocks = o[10:].reshape(3, 15)
    np.testing.assert_array_equal(blocks[:, :3], env.block_positions())
    np.testing.assert_allclose(blocks[:, 3:6], env.block_positions() - grip)
    np.testing.assert_array_equal(obs["achieved_goal"][:9].reshape(3, 3), env.block_positions())
    np.testing.assert_array_equal(obs["desired_goal"][:9].reshape(3, 3), env.goal)
    # Blocks rest flat at reset: zero Euler angles and velocities.
    obs, _ = env.reset(seed=4)
    blocks = obs["observation"][10:].reshape(3, 15)
    np.testing.assert_allclose(blocks[:, 6:9], 0.0, atol=1e-12)
    np.testing.assert_allclose(blocks[:, 12:15], 0.0, atol=1e-12)


def test_actions_move_the_gripper_and_fingers():
    env = make(1)
    obs, _ = env.reset(seed=0)
    start = obs["observation"][:3].copy()
    for _ in range(4):
        obs, *_ = env.step(np.array([1.0, 0.0, 0.0, 1.0]))
    moved = obs["observation"][:3] - start
    assert 0.1 < moved[0] < 0.21, moved  # up to 0.05 m per step
    assert abs(moved[1]) < 0.01 and abs(moved[2]) < 0.01
    assert obs["observation"][3] > 0.04 and obs["observation"][4] > 0.04  # fingers open
    for _ in range(4):
        obs, *_ = env.step(np.array([0.0, 0.0, 0.0, -1.0]))
    assert obs["observation"][3] < 0.005  # fingers closed
    # Out-of-range actions are clipped, not rejected.
    clipped, *_ = env.step(np.array([5.0, 0.0, 0.0, 0.0]))
    assert np.all(np.isfinite(clipped["observation"]))


def rollout(env, seed, steps=50):
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(steps):
        obs, reward, _, _, info = env.step(env.action_space.sample())
        out.append({**obs, "reward": np.array(reward), "success": np.array(info["is_success"])})
    return out


@pytest.mark.parametrize("case", ["All", "Multitower"])
def test_seeding_reproduces_a_50_step_rollout(case):
    first = rollout(make(2, case=case, reward_type="Incremental"), seed=7)
    np.random.seed(0)  # the global RNG must not matter
    second = rollout(make(2, case=case, reward_type="Incremental"), seed=7)
    np.random.seed(123)
    for a, b in zip(first, second):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    other = rollout(make(2, case=case, reward_type="Incremental"), seed=8)
    assert not np.array_equal(first[0]["desired_goal"], other[0]["desired_goal"])


def test_all_case_draws_every_case_from_the_seeded_rng():
    env = make(3, case="All").unwrapped
    seen = set()
    for seed in range(30):
        env.reset(seed=seed)
        seen.add(env.goal_case)
    assert seen == {"Singletower", "Pyramid", "Multitower"}


def test_pickle_and_deepcopy_keep_every_argument():
    env = FetchBlockConstructionEnv(
        n_blocks=3,
        reward_type="Incremental",
        case="Pyramid",
        stack_only=True,
        render_size=84,
        max_blocks=5,
        simple_case=True,
        p_start_at_goal=0.25,
        p_start_in_gripper=0.5,
        p_start_near_block=0.5,
        distance_threshold=0.04,
        gripper_away=False,
        supported_only=True,
        help_next_block=True,
        p_start_holding_top=0.5,
        held_penalty=0.5,
        release_bonus=0.25,
        p_start_above_tower=0.5,
        near_block_height=0.25,
        p_start_crowded=0.5,
        crowded_radius=0.1,
        p_start_beside_tower=0.5,
    )
    names = [
        "n_blocks_range",
        "reward_type",
        "case",
        "stack_only",
        "render_size",
        "max_blocks",
        "simple_case",
        "p_start_at_goal",
        "p_start_in_gripper",
        "p_start_near_block",
        "distance_threshold",
        "gripper_away",
        "supported_only",
        "help_next_block",
        "p_start_holding_top",
        "held_penalty",
        "release_bonus",
        "p_start_above_tower",
        "near_block_height",
        "p_start_crowded",
        "crowded_radius",
        "p_start_beside_tower",
    ]
    for clone in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        for name in names:
            assert getattr(clone, name) == getattr(env, name), name
        a, _ = env.reset(seed=3)
        b, _ = clone.reset(seed=3)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    registered = make(4, case="Pyramid")
    clone = pickle.loads(pickle.dumps(registered))
    assert clone.unwrapped.case == "Pyramid"
    clone.reset(seed=0)
    truncations = [clone.step(np.zeros(4))[3] for _ in range(200)]
    assert truncations == [False] * 199 + [True]  # the time limit survives the round trip


def test_time_limit_is_a_truncation_at_50_n():
    env = make(2)
    env.reset(seed=0)
    for t in range(1, 101):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (t == 100)


def test_padded_observation_equals_unpadded_on_real_slots():
    plain, padded = make(2, reward_type="Incremental"), make(2, reward_type="Incremental", max_blocks=5)
    a, _ = plain.reset(seed=11)
    b, _ = padded.reset(seed=11)
    for step in range(20):
        if step:
            action = np.array([0.5, -0.5, -0.2, 0.3]) * np.cos(step)
            a, ra, *_ = plain.step(action)
            b, rb, *_ = padded.step(action)
            assert ra == rb
        np.testing.assert_array_equal(b["observation"][: 10 + 30], a["observation"])
        np.testing.assert_array_equal(b["observation"][40:], 0.0)
        for key in ("achieved_goal", "desired_goal"):
            np.testing.assert_array_equal(b[key][:6], a[key][:6])
            np.testing.assert_array_equal(b[key][6:15], 0.0)
            np.testing.assert_array_equal(b[key][15:], a[key][6:])
        np.testing.assert_array_equal(b["block_mask"], [1, 1, 0, 0, 0])
    assert padded.observation_space["observation"].shape == (85,)


def test_diversified_variant_draws_several_n_and_truncates_at_50_n():
    env = make(4, n_blocks_min=1, case="Singletower", stack_only=True)
    assert env.observation_space["observation"].shape == (70,)
    lengths = {}
    for seed in range(12):
        obs, info = env.reset(seed=seed)
        n = info["n_blocks"]
        assert obs["block_mask"].sum() == n
        np.testing.assert_array_equal(obs["desired_goal"][3 * n : 12], 0.0)
        steps = 0
        while True:
            obs, _, terminated, truncated, info = env.step(env.action_space.sample())
            steps += 1
            assert info["n_blocks"] == n
            if terminated or truncated:
                break
        lengths.setdefault(n, set()).add(steps)
    assert len(lengths) >= 3
    assert all(steps == {50 * n} for n, steps in lengths.items()), lengths


def test_n_blocks_weights_sets_how_often_each_number_of_blocks_is_drawn():
    counts = {2: 0, 3: 0}
    env = FetchBlockConstructionEnv(n_blocks=(2, 3), n_blocks_weights=[7, 3])
    np.testing.assert_allclose(env.n_blocks_weights, [0.7, 0.3])
    for seed in range(200):
        _, info = env.reset(seed=seed)
        counts[info["n_blocks"]] += 1
    assert 120 <= counts[2] <= 160, counts  # 140 expected; +-3 standard deviations
    only_two = FetchBlockConstructionEnv(n_blocks=(2, 3), n_blocks_weights=[1.0, 0.0])
    assert {only_two.reset(seed=seed)[1]["n_blocks"] for seed in range(20)} == {2}
    clone = pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(clone.n_blocks_weights, env.n_blocks_weights)
    # Uniform by default: the draws are what they were before the option.
    uniform = FetchBlockConstructionEnv(n_blocks=(2, 3))
    assert uniform.n_blocks_weights is None
    draws = [uniform.reset(seed=seed)[1]["n_blocks"] for seed in range(40)]
    expected = [2 + int(np.random.default_rng(seed).integers(0, 2)) for seed in range(40)]
    assert draws == expected


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(n_blocks=3, n_blocks_weights=[1.0]), r"needs a \(min, max\) range of blocks; n_blocks is 3"),
        (dict(n_blocks=(2, 3), n_blocks_weights=[1.0]), r"must have 2 entries \(for 2\.\.3 blocks\), got \[1\.0\]"),
        (dict(n_blocks=(2, 3), n_blocks_weights=[1.0, -1.0]), "must be non-negative numbers, not all zero"),
        (dict(n_blocks=(2, 3), n_blocks_weights=[0, 0]), "must be non-negative numbers, not all zero"),
        (dict(n_blocks=(2, 3), n_blocks_weights="heavy"), "n_blocks_weights must be a list of numbers"),
    ],
)
def test_bad_n_blocks_weights_say_what_to_fix(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FetchBlockConstructionEnv(**kwargs)


def test_inactive_blocks_take_no_part():
    env = make(3, n_blocks_min=1).unwrapped
    for seed in range(20):
        _, info = env.reset(seed=seed)
        if info["n_blocks"] == 1:
            break
    assert env.n_active == 1
    assert np.all(env.model.geom_contype[env._block_geom[1:]] == 0)
    assert np.all(env.model.geom_rgba[env._block_geom[1:], 3] == 0)
    parked = env.data.qpos[env._block_qpos[1:, :3]].copy()
    for _ in range(10):
        env.step(env.action_space.sample())
    np.testing.assert_allclose(env.data.qpos[env._block_qpos[1:, :3]], parked, atol=1e-9)
    # Back to three blocks: everything is restored.
    for seed in range(20):
        _, info = env.reset(seed=100 + seed)
        if info["n_blocks"] == 3:
            break
    assert np.all(env.model.geom_contype[env._block_geom] == env._contype)
    assert np.all(env.block_positions()[:, 2] > 0.4)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(case="Castle"), "unknown case 'Castle'; valid values: Singletower, Pyramid, Multitower, All"),
        (dict(reward_type="Shaped"), "valid values: Sparse, Incremental, Block1Only, Dense"),
        (dict(obs_type="Image"), "unknown obs_type 'Image'; valid values: Dictstate"),
        (dict(n_blocks=0), r"n_blocks must be an integer in 1\.\.17"),
        (dict(n_blocks=18), r"n_blocks must be an integer in 1\.\.17"),
        (dict(n_blocks=2.5), "n_blocks must be an integer"),
        (dict(n_blocks=(3, 2)), "min <= max"),
        (dict(n_blocks=4, max_blocks=3), r"max_blocks \(3\) must be >= the number of blocks \(4\)"),
        (dict(n_blocks=1, simple_case=True), "simple_case needs n_blocks >= 2"),
        (dict(p_start_at_goal=1.5), r"p_start_at_goal must be a probability in \[0, 1\]"),
        (dict(p_start_near_block=-0.1), r"p_start_near_block must be a probability in \[0, 1\]"),
        (dict(p_start_holding_top=2), r"p_start_holding_top must be a probability in \[0, 1\]"),
        (dict(near_block_height=0.0), r"near_block_height must be a height in metres in \(0, 0\.3\], got 0\.0"),
        (dict(near_block_height=0.5), r"near_block_height must be a height in metres in \(0, 0\.3\], got 0\.5"),
        (dict(near_block_height="high"), r"near_block_height must be a height in metres"),
        (dict(render_mode="video"), "unknown render_mode 'video'"),
        (dict(stack_only="yes"), "stack_only must be True or False"),
    ],
)
def test_bad_constructor_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FetchBlockConstructionEnv(**kwargs)


@pytest.mark.parametrize(
    "action, message",
    [
        (np.array([0.0, 0.0, np.nan, 0.0]), "finite"),
        (np.array([0.0, np.inf, 0.0, 0.0]), "finite"),
        (np.zeros(3), r"shape \(4,\)"),
        (np.zeros((1, 4)), r"shape \(4,\)"),
        ("left", "numeric array of shape"),
    ],
)
def test_bad_actions_are_rejected_before_mujoco(action, message):
    env = make(2)
    env.reset(seed=0)
    before = env.unwrapped.physics_state()
    with pytest.raises(ValueError, match=message):
        env.step(action)
    after = env.unwrapped.physics_state()
    np.testing.assert_array_equal(before[0], after[0])
    env.step(np.zeros(4))  # still usable


@pytest.mark.parametrize("size", [42, 84])
def test_rendered_frame_has_the_requested_size_and_shows_the_scene(size):
    env = make(3, render_size=size, case="Pyramid")
    env = gym.make(env_id(3, render_size=size, case="Pyramid"), render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (size, size, 3) and frame.dtype == np.uint8
    assert frame.std() > 10, "blank frame"
    # The goal markers are drawn: moving them changes the picture.
    env.unwrapped.goal[:] += np.array([0.0, 0.1, 0.1])
    assert np.abs(env.render().astype(int) - frame.astype(int)).sum() > 0
    env.close()


def test_rendering_does_not_change_the_episode():
    """A recorded evaluation episode must be the episode that was evaluated."""
    actions = np.random.default_rng(0).uniform(-1, 1, (40, 4))
    finals = []
    for render_mode in (None, "rgb_array"):
        env = FetchBlockConstructionEnv(
            n_blocks=2, p_start_in_gripper=1.0, render_mode=render_mode, width=32, height=32
        )
        obs, _ = env.reset(seed=3)
        for action in actions:
            obs, *_ = env.step(action)
            env.render()
        finals.append(obs["observation"])
        env.close()
    np.testing.assert_array_equal(finals[0], finals[1])


def test_render_custom_size():
    env = gym.make(env_id(1), render_mode="rgb_array", width=64, height=48)
    env.reset(seed=0)
    assert env.render().shape == (48, 64, 3)


@pytest.mark.parametrize(
    "n_blocks, stack_only, at_least",
    [(1, False, 0.9), (2, True, 0.8)],
    ids=["1 block, table or air", "2-block tower"],
)
def test_a_scripted_controller_solves_the_task(n_blocks, stack_only, at_least):
    """The physics allow what the agent must learn: grasp from the table, carry, hold in the
    air, stack.  (A learning run that fails cannot blame the simulation.)"""
    env = make(n_blocks, reward_type="Incremental", stack_only=stack_only)
    script = PickAndPlaceScript(table_height=env.unwrapped.height_offset)
    successes = []
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        terminated = truncated = False
        while not (terminated or truncated):
            obs, reward, terminated, truncated, info = env.step(script(obs))
        assert not terminated, "FetchBlockConstruction episodes only end by truncation"
        successes.append(info["is_success"])
        if info["is_success"]:
            assert reward in (0.0, 1.0), f"a solved episode's last incremental reward is 0 or +1, got {reward}"
    assert np.mean(successes) >= at_least, f"scripted success {np.mean(successes):.2f} < {at_least}"
