"""benchmarks/placement_by_block.py counts the hover after block 0 (``stuck0``, ``hover``) and
the failures with a block held at its goal (``held_at_goal``, ``held_centred``)."""

import numpy as np
import pytest

import sb3_blocks  # noqa: F401  (registers the envs)
from sb3_blocks.envs.rewards import split_goal
from tests.benchmarks.helpers import load_script
from tests.envs.helpers import GraspBlock0

SIMPLE2 = (
    "FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase_Simple-v1"
)


class StandStill:
    """A policy that never moves: block 0 stays at its goal, the gripper where it starts."""

    def predict(self, obs, deterministic=True):
        return np.zeros(4, dtype=np.float32), None


class GoAboveBlock1:
    """A policy that moves the open gripper to 5 cm above block 1 and stays there."""

    def predict(self, obs, deterministic=True):
        blocks, gripper = split_goal(obs["achieved_goal"])
        target = blocks[1] + np.array([0.0, 0.0, 0.05])
        return np.append(np.clip(10 * (target - gripper), -1, 1), 1.0).astype(np.float32), None


@pytest.mark.parametrize("policy, hover", [(StandStill(), 1.0), (GoAboveBlock1(), 0.0)])
def test_block_0_alone_at_its_goal_is_stuck_and_a_gripper_clear_of_block_1_hovers(monkeypatch, policy, hover):
    """Block 0 starts at its goal (the Simple case) and block 1 never reaches its own: every
    episode is ``stuck0``; it hovers when the gripper stays where it starts (15 cm or more from
    block 1), not when it waits 5 cm above block 1."""
    script = load_script("placement_by_block")
    monkeypatch.setattr(script, "load_model", lambda path: None)
    monkeypatch.setattr(script, "policy_for", lambda model, space: policy)
    result = script.placement("unused.zip", SIMPLE2, 3, 30, {})
    assert result["stuck0"] == 1.0, f"block 0 stays at its goal alone, got stuck0={result['stuck0']}"
    assert result["hover"] == hover, f"expected hover={hover}, got {result['hover']}"
    assert result["success"] == 0.0, f"block 1 never reaches its goal, got success={result['success']}"


@pytest.mark.parametrize("policy, held", [(StandStill(), 0.0), (GraspBlock0(), 1.0)])
def test_a_failure_holding_block_0_at_its_goal_counts_as_held_at_goal_and_centred(monkeypatch, policy, held):
    """Block 0 starts at its goal; a policy that grasps it there and never lets go fails every
    episode with the block held at its goal, within 2.5 cm of it (``held_centred``); one that
    never touches it holds nothing."""
    script = load_script("placement_by_block")
    monkeypatch.setattr(script, "load_model", lambda path: None)
    monkeypatch.setattr(script, "policy_for", lambda model, space: policy)
    result = script.placement("unused.zip", SIMPLE2, 3, 30, {})
    for key in ("failed_held", "held_at_goal", "held_centred"):
        assert result[key] == held, f"expected {key}={held}, got {result[key]} ({result})"


def test_crowded_starts_are_counted_apart(monkeypatch):
    """``crowded`` reads the start layout: the env's crowded starts are crowded (but for a base
    too close to the gripper to crowd), a tower's Simple case, whose only table goal is taken,
    never is, and the success of an empty group is nan."""
    script = load_script("placement_by_block")
    monkeypatch.setattr(script, "load_model", lambda path: None)
    monkeypatch.setattr(script, "policy_for", lambda model, space: StandStill())
    env3 = "FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1"
    result = script.placement("unused.zip", env3, 8, 0, {"p_start_crowded": 1.0})
    assert result["crowded"] >= 0.75, f"crowded starts drawn, got crowded={result['crowded']}"
    assert result["success_crowded"] == 0.0, f"standing still succeeds nowhere, got {result}"
    assert result["success_clear"] == 0.0 or np.isnan(result["success_clear"]), result
    simple = script.placement("unused.zip", SIMPLE2, 3, 30, {})
    assert simple["crowded"] == 0.0, f"block 0 holds the only table goal, got crowded={simple['crowded']}"
    assert np.isnan(simple["success_crowded"]) and simple["success_clear"] == 0.0, simple
