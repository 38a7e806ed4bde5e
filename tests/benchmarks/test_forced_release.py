"""benchmarks/forced_release.py forces one release of a block held at its goal."""

import pytest

import sb3_blocks  # noqa: F401  (registers the envs)
from tests.benchmarks.helpers import load_script
from tests.benchmarks.test_placement_by_block import SIMPLE2, StandStill
from tests.envs.helpers import GraspBlock0


@pytest.mark.parametrize("policy, forced", [(StandStill(), 0.0), (GraspBlock0(), 2.0)])
def test_a_block_held_at_its_goal_is_released_once_and_stays(monkeypatch, policy, forced):
    """Block 0 starts at its goal and block 1 is never placed: a policy that grasps block 0 and
    holds it gets one forced release per episode, after which block 0 is still at its goal (it
    rests on the table); one that never touches it gets none.  Neither succeeds."""
    script = load_script("forced_release")
    monkeypatch.setattr(script, "load_model", lambda path: None)
    monkeypatch.setattr(script, "policy_for", lambda model, space: policy)
    result = script.forced_release("unused.zip", SIMPLE2, 2, 30, {}, hold_steps=10)
    assert result["forced"] == forced, f"expected {forced} forced releases, got {result}"
    assert result["stayed"] == forced, f"block 0 rests on the table at its goal, got {result}"
    assert result["success_as_is"] == result["success_forced"] == 0.0, f"block 1 is never placed, got {result}"


def test_a_hold_of_zero_steps_is_refused():
    script = load_script("forced_release")
    with pytest.raises(SystemExit, match="--hold-steps must be at least 1"):
        script.forced_release("unused.zip", SIMPLE2, 1, 0, {}, hold_steps=0)
