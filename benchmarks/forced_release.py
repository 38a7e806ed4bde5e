"""Would the policy do better if it let go of the block it holds at its goal?

A failure mode of the 3-block models: a block placed at its own goal and held there to the end
while another block is still misplaced (``held_at_goal`` of ``placement_by_block.py``).  This
runs a model (deterministic) on ``--episodes`` fresh episodes (reset seeds ``--seed``,
``--seed + 1``, ...) twice: as is, and with one forced release.  The first time a block has
been held at its own goal for ``--hold-steps`` steps while another block is misplaced, the
fingers open for 3 steps (no motion), the gripper rises for 3 more with the fingers open, and
the policy acts again: :class:`sb3_blocks.envs.wrappers.ReleaseTakeover` with its defaults in
every episode, the release that training can use.  It prints

* ``forced``: the episodes with a forced release,
* ``stayed``: of those, the ones whose released block is still at its goal after the 6 steps,
* ``forced_success_as_is`` / ``forced_success_forced``: of those, the successes without and
  with the release,
* ``success_as_is`` / ``success_forced``: the share of all episodes that succeed.

If releasing raises success while the critics rate holding higher at those states, the
critics are wrong there (BENCHMARKS.md, twenty-eighth session)::

    E3=FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    python benchmarks/forced_release.py MODEL_ZIP --env $E3 --env-kwargs max_blocks:3 \\
        --episodes 100 --seed 2000

The model zip is a pickle: only for models you trust.
"""

from __future__ import annotations

import argparse
from typing import Any, Dict, List, Optional

import gymnasium as gym
import numpy as np
import torch

import sb3_blocks  # noqa: F401  (registers the envs)
from sb3_blocks.envs.rewards import DISTANCE_THRESHOLD, split_goal
from sb3_blocks.envs.wrappers import ReleaseTakeover
from sb3_blocks.evaluation.suite import load_model, policy_for
from sb3_blocks.training.config import parse_overrides


def run_episode(env: ReleaseTakeover, policy: Any, seed: int) -> Dict[str, bool]:
    """One episode from reset seed ``seed`` through ``env`` (a :class:`ReleaseTakeover`, whose
    ``probability`` 1 forces the release and 0 never does).  Returns ``success``, ``forced``
    and ``stayed``."""
    obs, info = env.reset(seed=seed)
    goals = split_goal(obs["desired_goal"])[0]
    stayed, done = False, False
    while not done:
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        if info.get("scripted") and not env.releasing:  # the release's last step
            offset = split_goal(obs["achieved_goal"])[0][env.released_block] - goals[env.released_block]
            stayed = bool(np.linalg.norm(offset) < DISTANCE_THRESHOLD)
    return {"success": bool(info["is_success"]), "forced": env.releases > 0, "stayed": stayed}


def forced_release(
    model_path: str, env_id: str, episodes: int, seed: int, env_kwargs: Dict, hold_steps: int = 10
) -> Dict[str, float]:
    """The counts and shares of the module docstring over ``episodes`` episodes."""
    if hold_steps < 1:
        raise SystemExit(f"--hold-steps must be at least 1, got {hold_steps}")
    plain = ReleaseTakeover(gym.make(env_id, **env_kwargs), probability=0.0)
    forcing = ReleaseTakeover(gym.make(env_id, **env_kwargs), probability=1.0, hold_steps=hold_steps)
    policy = policy_for(load_model(model_path), plain.observation_space)
    rows: List[List[float]] = []
    for k in range(episodes):
        as_is = run_episode(plain, policy, seed + k)
        forced = run_episode(forcing, policy, seed + k)
        f = float(forced["forced"])
        rows.append([f, f * forced["stayed"], f * as_is["success"], f * forced["success"]])
        rows[-1] += [float(as_is["success"]), float(forced["success"])]
    sums = np.sum(rows, axis=0)
    names = ["forced", "stayed", "forced_success_as_is", "forced_success_forced"]
    result = dict(zip(names, sums[:4].tolist()))
    result.update(success_as_is=sums[4] / episodes, success_forced=sums[5] / episodes)
    return result


def main(argv: Optional[List[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="a model zip")
    parser.add_argument("--env", required=True, help="env id")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=2000, help="reset seed of the first episode")
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE")
    parser.add_argument("--hold-steps", type=int, default=10, help="steps held at its goal before the release")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    env_kwargs = parse_overrides(args.env_kwargs, "env kwarg")
    result = forced_release(args.model, args.env, args.episodes, args.seed, env_kwargs, args.hold_steps)
    print("  ".join(f"{key}={value:g}" for key, value in result.items()))


if __name__ == "__main__":
    main()
