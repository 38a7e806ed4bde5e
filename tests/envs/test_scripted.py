"""The observation-only pick-and-place controller (:mod:`sb3_blocks.envs.scripted`)."""

import gymnasium as gym
import numpy as np
import pytest

from sb3_blocks.envs.scripted import PickAndPlaceScript
from tests.envs.helpers import env_id, make


def run(env, script, seed, max_steps=None):
    obs, _ = env.reset(seed=seed)
    steps, done, info = 0, False, {}
    while not done and (max_steps is None or steps < max_steps):
        obs, reward, terminated, truncated, info = env.step(script(obs))
        steps += 1
        done = terminated or truncated
    return info, steps


@pytest.mark.parametrize(
    "n_blocks, kwargs, at_least",
    [
        (2, {}, 0.8),
        (3, {}, 0.8),
        (3, {"p_start_at_goal": 1.0, "p_start_above_tower": 1.0}, 0.8),
        (3, {"p_start_at_goal": 1.0, "p_start_holding_top": 1.0}, 0.8),
        (2, {"max_blocks": 4}, 0.8),
    ],
    ids=["2-block tower", "3-block tower", "from above a partial tower", "holding a placed block", "padded"],
)
def test_the_script_builds_towers_from_any_start(n_blocks, kwargs, at_least):
    """From the standard start and from the partial starts a learner stalls in (gripper above
    the placed blocks, or holding the top one), within the time limit; padded slots ignored."""
    env = gym.make(env_id(n_blocks, reward_type="Incremental", stack_only=True), **kwargs)
    script = PickAndPlaceScript(table_height=env.unwrapped.height_offset)
    successes = [run(env, script, seed)[0]["is_success"] for seed in range(10)]
    assert np.mean(successes) >= at_least, f"scripted success {np.mean(successes):.2f} < {at_least}"


def test_a_block_in_the_way_of_the_base_is_moved_away_first():
    """Crowded starts (a block within 7 cm of the tower's base goal): the script lifts that
    block first, puts it down out of the way (``PARK`` from the goal), then builds the tower
    (the script without this rule put the base on the crowding block: 0.74 of such starts)."""
    from sb3_blocks.envs.scripted import CROWDING, PARK

    env = gym.make(env_id(3, reward_type="Incremental", stack_only=True), p_start_crowded=1.0)
    script = PickAndPlaceScript(table_height=env.unwrapped.height_offset)
    rest = env.unwrapped.height_offset
    solved = 0
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        base = obs["desired_goal"][:2]
        blocks = obs["achieved_goal"][:9].reshape(3, 3)
        crowding = {j for j in (1, 2) if np.linalg.norm(blocks[j, :2] - base) < CROWDING}
        assert crowding, f"seed {seed}: p_start_crowded=1 must put block 1 or 2 near the base goal"
        first, parked, done = None, False, False
        while not done:
            obs, _, terminated, truncated, info = env.step(script(obs))
            done = terminated or truncated
            blocks = obs["achieved_goal"][:9].reshape(3, 3)
            lifted = np.flatnonzero(blocks[:, 2] > rest + 0.025)
            if first is None and lifted.size:
                first = int(lifted[0])
            if first in crowding and blocks[first, 2] < rest + 0.005:
                parked = parked or np.linalg.norm(blocks[first, :2] - base) > PARK - 0.03
        assert first in crowding and parked, f"seed {seed}: first lifted block {first}, crowding {crowding}"
        solved += bool(info["is_success"])
    assert solved >= 6, f"scripted success on crowded starts {solved}/10"


def test_a_goal_in_the_air_is_held_there():
    """Stack False, one block: half the goals are in the air; the script must hold the block
    there to the end (letting go would drop it)."""
    env = make(1, reward_type="Incremental")
    script = PickAndPlaceScript(table_height=env.unwrapped.height_offset)
    in_air = solved = 0
    for seed in range(12):
        obs, _ = env.reset(seed=seed)
        air = obs["desired_goal"][2] > env.unwrapped.height_offset + 0.02
        info, _ = run(env, script, seed)
        in_air += air
        solved += bool(info["is_success"]) and air
    assert in_air >= 3, "the seeds must draw some goals in the air"
    assert solved >= in_air - 1, f"held {solved} of {in_air} goals in the air to the end"


def test_actions_are_in_the_box_and_noise_is_seeded():
    env = make(3, reward_type="Incremental", stack_only=True)
    obs, _ = env.reset(seed=0)
    quiet = PickAndPlaceScript()
    a, b = PickAndPlaceScript(noise=0.5, seed=3), PickAndPlaceScript(noise=0.5, seed=3)
    for _ in range(30):
        action = a(obs)
        assert action.shape == (4,) and action.dtype == np.float32
        assert np.all(np.abs(action) <= 1.0)
        np.testing.assert_array_equal(action, b(obs))
        assert action[3] == quiet(obs)[3], "noise moves the arm, never the fingers"
        obs, *_ = env.step(action)
    assert not np.allclose(PickAndPlaceScript(noise=0.5, seed=4)(obs), PickAndPlaceScript(noise=0.5, seed=3)(obs))


@pytest.mark.parametrize("kwargs, at_least", [({}, 0.8), ({"p_start_crowded": 1.0}, 0.6)], ids=["standard", "crowded"])
def test_the_funnel_version_builds_towers_too(kwargs, at_least):
    """The teaching version (``funnel=True``) builds as the default does (300 standard starts,
    seeds 24000-24299: 0.960, the default 0.967)."""
    env = gym.make(env_id(3, reward_type="Incremental", stack_only=True), **kwargs)
    script = PickAndPlaceScript(table_height=env.unwrapped.height_offset, funnel=True)
    successes = [run(env, script, seed)[0]["is_success"] for seed in range(10)]
    assert np.mean(successes) >= at_least, f"funnel script's success {np.mean(successes):.2f} < {at_least}"


def _moved(obs, grip, width, block=None, at=None):
    """``obs`` with the gripper at ``grip`` (fingers ``width`` apart) and block ``block`` at
    ``at``; the blocks' positions relative to the gripper follow."""
    o = obs["observation"].copy()
    o[:3], o[3:5] = grip, width / 2
    for i in range((len(o) - 10) // 15):
        if i == block:
            o[10 + 15 * i : 13 + 15 * i] = at
        o[13 + 15 * i : 16 + 15 * i] = o[10 + 15 * i : 13 + 15 * i] - grip
    return {**obs, "observation": o}


def test_the_funnel_moves_continuously_towards_the_grasp_and_the_goal():
    """Along a line through the points where the default script switches from "rise first"
        to "descend" (12 mm off the block, 1 cm up, or a held block 12 mm off its goal, 2.5 cm up,
    out of reach of the release at 2 cm), the funnel
        version's motion changes by less than 0.1 per 0.5 mm, the default's jumps by more than 0.5;
        and the funnel's motion vanishes only at its target (nowhere to stall but there)."""
    env = make(3, reward_type="Incremental", stack_only=True)
    obs, _ = env.reset(seed=0)
    funnel, straight = PickAndPlaceScript(funnel=True), PickAndPlaceScript()
    goals = obs["desired_goal"][:9].reshape(3, 3)
    first = int(np.argmin(goals[:, 2]))  # the base: the block both scripts go for first
    block = obs["observation"][10 + 15 * first : 13 + 15 * first].copy()
    line = np.arange(0.0, 0.04, 0.0005)
    approach = [_moved(obs, block + [d, 0.0, 0.01], 0.1) for d in line]
    carry = [(lambda p: _moved(obs, p, 0.048, first, p))(goals[first] + [d, 0.0, 0.025]) for d in line]
    for states, what in ((approach, "approach"), (carry, "carry")):
        for script, bound in ((funnel, "<"), (straight, ">")):
            motion = np.array([script.plan(state)[0] for state in states]).clip(-1, 1)
            jump = float(np.abs(np.diff(motion, axis=0)).max())
            assert (jump < 0.1) if bound == "<" else (jump > 0.5), f"{what}, funnel={script.funnel}: jump {jump:.2f}"
    rng = np.random.default_rng(0)
    for point in block + rng.uniform([-0.1, -0.1, -0.02], [0.1, 0.1, 0.12], size=(300, 3)):
        motion = funnel.plan(_moved(obs, point, 0.1))[0].clip(-1, 1)
        distance = float(np.linalg.norm(point - block))
        assert np.linalg.norm(motion) >= 0.15 * min(1.0, funnel.gain * distance), (point - block, motion)


@pytest.mark.parametrize(
    "kwargs, message",
    [({"gain": 0}, "gain must be > 0"), ({"noise": -0.1}, "noise must be >= 0")],
)
def test_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PickAndPlaceScript(**kwargs)
