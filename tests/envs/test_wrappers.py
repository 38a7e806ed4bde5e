"""ScriptedTakeover: when the script takes over, what it reports, and the extra steps;
ReleaseTakeover: when it releases a block held at its goal, what it sends and reports."""

import gymnasium as gym
import numpy as np
import pytest

from sb3_blocks.envs.rewards import split_goal
from sb3_blocks.envs.scripted import PickAndPlaceScript
from sb3_blocks.envs.wrappers import EXECUTED_ACTION, ReleaseTakeover, ScriptedTakeover, held_placed_block
from tests.envs.helpers import GraspBlock0, Recorder, env_id

E1 = env_id(1, reward_type="Incremental")
E3 = env_id(3, reward_type="Incremental", stack_only=True)
STILL = np.zeros(4, dtype=np.float32)  # an agent that never moves: the reward never rises
SIMPLE2 = env_id(2, reward_type="Incremental", stack_only=True, simple_case=True)  # block 0 starts at its goal


@pytest.mark.parametrize("funnel", [False, True], ids=["script", "funnel script"])
def test_a_stalled_guided_episode_is_taken_over_after_stall_steps(funnel):
    """The first step sets the best reward; ``stall_steps`` more without a better one and the
    script (its teaching version with ``funnel``) acts from the next step on, reporting the
    action that reached the env."""
    inner = Recorder(gym.make(E3))
    env = ScriptedTakeover(inner, probability=1.0, stall_steps=7, noise=0.0, funnel=funnel)
    quiet = PickAndPlaceScript(table_height=env.unwrapped.height_offset, funnel=funnel)
    other = PickAndPlaceScript(table_height=env.unwrapped.height_offset, funnel=not funnel)
    obs, _ = env.reset(seed=0)
    scripted, differs = [], False
    for _ in range(30):
        expected = quiet(obs)
        differs = differs or (env.active and not np.allclose(other(obs), expected))
        obs, _, _, _, info = env.step(STILL)
        scripted.append(bool(info.get("scripted")))
        if info.get("scripted"):
            np.testing.assert_array_equal(info[EXECUTED_ACTION], inner.actions[-1])
            np.testing.assert_array_equal(info[EXECUTED_ACTION], expected)
        else:
            assert EXECUTED_ACTION not in info
            np.testing.assert_array_equal(inner.actions[-1], STILL)
    assert scripted.index(True) == 8, "steps 1..8 are the agent's (best at step 1, 7 steps without better)"
    assert all(scripted[8:]), "once taken over, the script acts to the episode's end"
    assert differs, "the other version of the script would have acted alike"


def test_probability_zero_never_takes_over_and_changes_nothing():
    plain, wrapped = gym.make(E3), ScriptedTakeover(gym.make(E3), probability=0.0, stall_steps=1)
    a, _ = plain.reset(seed=5)
    b, _ = wrapped.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(40):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        a, *_, info_a = plain.step(action)
        b, *_, info_b = wrapped.step(action)
        np.testing.assert_array_equal(a["observation"], b["observation"])
        assert "scripted" not in info_b
    assert not wrapped.guided


def test_the_share_of_guided_episodes_and_the_env_starts_are_kept():
    """About ``probability`` of the resets are guided, the same seeds draw the same ones, and
    the wrapper's draws leave the env's own starts as they are unwrapped."""
    plain, env = gym.make(E3), ScriptedTakeover(gym.make(E3), probability=0.3)
    guided = []
    for seed in range(200):
        obs, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(obs["observation"], plain.reset(seed=seed)[0]["observation"])
        guided.append(env.guided)
    again = ScriptedTakeover(gym.make(E3), probability=0.3)
    assert guided == [(again.reset(seed=s), again.guided)[1] for s in range(200)]
    assert 0.2 < np.mean(guided) < 0.4, np.mean(guided)


def test_extra_steps_let_the_script_finish_past_the_time_limit():
    """One block, 50-step limit, taken over at step 42: without extra steps the episode ends
    at 50 unsolved; with them it goes on until the block is placed."""
    lengths, solved = {}, {}
    for extra in (0, 60):
        env = ScriptedTakeover(gym.make(E1), probability=1.0, stall_steps=40, noise=0.0, extra_steps=extra)
        env.reset(seed=1)
        done, steps = False, 0
        while not done:
            _, _, terminated, truncated, info = env.step(STILL)
            steps += 1
            done = terminated or truncated
        lengths[extra], solved[extra] = steps, info["is_success"]
    assert lengths[0] == 50 and solved[0] == 0.0
    assert 50 < lengths[60] < 110 and solved[60] == 1.0, (lengths, solved)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"probability": 1.5}, "probability must be a share of episodes in \\[0, 1\\], got 1.5"),
        ({"stall_steps": 0}, "stall_steps must be a positive integer, got 0"),
        ({"extra_steps": -1}, "extra_steps must be an integer >= 0, got -1"),
    ],
)
def test_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ScriptedTakeover(gym.make(E1), **kwargs)


def test_a_non_construction_env_is_refused():
    with pytest.raises(ValueError, match="needs a FetchBlockConstruction env"):
        ScriptedTakeover(gym.make("Pendulum-v1"))


def _grasp_episode(env, seed=30):
    """GraspBlock0 through ``env`` for one episode: per step, whether the wrapper scripted it,
    the executed action it reported, the held placed block after it, the observation after
    it, and the agent's proposed action."""
    policy, rows = GraspBlock0(), []
    obs, _ = env.reset(seed=seed)
    done = False
    while not done:
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        rows.append((bool(info.get("scripted")), info.get(EXECUTED_ACTION), held_placed_block(obs, info), obs, action))

    return rows


def test_held_placed_block_names_the_block_held_at_its_goal_while_another_is_misplaced():
    """Block 0 starts at its goal and block 1 is misplaced: nothing is held until GraspBlock0
    closes on block 0 (step 15 from seed 30), then block 0 is the held placed block."""
    rows = _grasp_episode(gym.make(SIMPLE2))
    held = [row[2] for row in rows]
    assert held[:14] == [-1] * 14 and held[14:40] == [0] * 26, held[:40]


def test_held_placed_block_is_none_when_every_block_is_at_its_goal():
    env = gym.make(SIMPLE2)
    obs, info = env.reset(seed=0)
    obs = {**obs, "achieved_goal": obs["desired_goal"].copy()}
    assert held_placed_block(obs, {**info, "held": np.array([1.0, 0.0])}) == -1
    assert held_placed_block(obs, {**info, "held": np.array([0.0, 0.0])}) == -1


def test_a_block_held_at_its_goal_for_hold_steps_is_released_then_the_agent_acts_again():
    """Held from step 15: after 10 held steps (15-24) steps 25-27 open the fingers without
    motion and 28-30 rise with them open, each sent to the env and reported; block 0 stays at
    its goal, and from step 31 the agent's own actions reach the env again."""
    inner = Recorder(gym.make(SIMPLE2))
    env = ReleaseTakeover(inner, probability=1.0, hold_steps=10)
    rows = _grasp_episode(env)
    scripted = [t + 1 for t, row in enumerate(rows) if row[0]]
    assert scripted == [25, 26, 27, 28, 29, 30], scripted
    opening, rising = np.array([0, 0, 0, 1], np.float32), np.array([0, 0, 0.5, 1], np.float32)
    for t, expected in zip(scripted, [opening] * 3 + [rising] * 3):
        np.testing.assert_array_equal(rows[t - 1][1], expected)
        np.testing.assert_array_equal(inner.actions[t - 1], expected)
    assert env.releases == 1 and env.released_block == 0 and not env.releasing
    blocks, goals = split_goal(rows[29][3]["achieved_goal"])[0], split_goal(rows[29][3]["desired_goal"])[0]
    assert np.linalg.norm(blocks[0] - goals[0]) < 0.05, "block 0 rests at its goal after the release"
    assert all(row[1] is None for row in rows[30:]), "after the release the wrapper reports nothing"
    for t in range(30, len(rows)):
        np.testing.assert_array_equal(inner.actions[t], rows[t][4], err_msg=f"step {t + 1} is the agent's")


def test_a_scripted_hold_keeps_the_fingers_closed_before_the_release():
    """hold_steps 1, scripted_hold 5: from step 16 (block 0 held since step 15) the wrapper
    closes the fingers without motion for 5 steps, then opens (21-23) and rises (24-26)."""
    env = ReleaseTakeover(gym.make(SIMPLE2), probability=1.0, hold_steps=1, scripted_hold=5)
    rows = _grasp_episode(env)
    scripted = [t + 1 for t, row in enumerate(rows) if row[0]]
    assert scripted == list(range(16, 27)), scripted
    grips = [float(rows[t - 1][1][3]) for t in scripted]
    assert grips == [-1.0] * 5 + [1.0] * 6, grips
    assert all(held == 0 for _, _, held, _, _ in rows[15:20]), "block 0 stays held at its goal while the wrapper holds"


def test_max_releases_bounds_the_releases_of_an_episode():
    """GraspBlock0 grasps block 0 again after each release: one release by default, three with
    max_releases 3, each after 10 more held steps."""
    scripted = {}
    for most in (1, 3):
        env = ReleaseTakeover(gym.make(SIMPLE2), probability=1.0, max_releases=most)
        scripted[most] = [t + 1 for t, row in enumerate(_grasp_episode(env)) if row[0]]
        assert env.releases == most, (most, env.releases)
    assert scripted[1] == list(range(25, 31)), scripted[1]
    assert scripted[3] == list(range(25, 31)) + list(range(47, 53)) + list(range(69, 75)), scripted[3]


def test_probability_zero_never_releases_and_changes_nothing():
    plain, wrapped = gym.make(SIMPLE2), ReleaseTakeover(gym.make(SIMPLE2), probability=0.0)
    rows = _grasp_episode(wrapped)
    assert not any(row[0] for row in rows) and wrapped.releases == 0
    for row, plain_row in zip(rows, _grasp_episode(plain)):
        np.testing.assert_array_equal(row[3]["observation"], plain_row[3]["observation"])


class _MarkScripted(gym.Wrapper):
    """Marks every step as another wrapper's scripted step."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "scripted": True}


def test_steps_another_wrapper_scripted_do_not_count_towards_a_release():
    env = ReleaseTakeover(_MarkScripted(gym.make(SIMPLE2)), probability=1.0)
    rows = _grasp_episode(env)
    assert env.releases == 0 and all(row[1] is None for row in rows), "no release while another wrapper acts"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"probability": -0.1}, "ReleaseTakeover probability must be a share of episodes in \\[0, 1\\], got -0.1"),
        ({"hold_steps": 0}, "ReleaseTakeover hold_steps must be an integer >= 1, got 0"),
        ({"open_steps": 0}, "ReleaseTakeover open_steps must be an integer >= 1, got 0"),
        ({"rise_steps": -1}, "ReleaseTakeover rise_steps must be an integer >= 0, got -1"),
        ({"max_releases": 1.5}, "ReleaseTakeover max_releases must be an integer >= 1, got 1.5"),
        ({"scripted_hold": -1}, "ReleaseTakeover scripted_hold must be an integer >= 0, got -1"),
        ({"rise_speed": 0.0}, "ReleaseTakeover rise_speed must be in \\(0, 1\\], got 0.0"),
    ],
)
def test_release_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ReleaseTakeover(gym.make(E1), **kwargs)


def test_release_refuses_a_non_construction_env():
    with pytest.raises(ValueError, match="ReleaseTakeover needs a FetchBlockConstruction env"):
        ReleaseTakeover(gym.make("Pendulum-v1"))
