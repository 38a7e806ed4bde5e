"""Where each block ends up, and where the gripper goes, on fresh episodes of a model.

Success alone does not say which step of a tower fails.  This runs a model (deterministic;
``--stochastic`` samples its actions, torch seeded with ``--seed``) on ``--episodes`` fresh
episodes of an env (reset seeds ``--seed``, ``--seed + 1``, ...) and prints the share of
episodes in which

* ``start0``: block 0 starts within 5 cm of its goal (the standard start's random layout),
* ``ever0`` / ``end0``: block 0 is at its goal at some step / at the last step,
* ``end1``: block 1 is at its goal at the last step (with block 0 away from its own, a
  block held in the air above an empty base),
* ``lift0``: block 0 is lifted more than 2.5 cm above the table at some step,
* ``first0``: the first block lifted (more than 2.5 cm) is block 0,
* ``swapped``: at the last step a block is within 2.5 cm of another block's goal (e.g.
  block 2 on block 0 where block 1 belongs),
* ``held_end``: both fingers touch a block at the last step (``info["held"]``),
* ``failed_held``: the episode fails with a block still held at the last step (a block
  kept in the gripper instead of the next one fetched),
* ``held_at_goal``: ``failed_held``, and the held block is at its own goal (it counts as
  placed, yet is never let go of),
* ``held_centred``: ``held_at_goal``, and the held block is within half a block (2.5 cm) of its
  goal horizontally, where it would stand if let go,
* ``stuck0``: over the last ``50 (N - 1)`` steps (the time budget of the blocks after block 0),
  block 0 is at its goal and no other block is, at every step,
* ``hover``: ``stuck0``, and the gripper stays more than 10 cm from every other block over
  those steps (block 0 placed, then the gripper kept clear of the blocks still to place),
* ``success``: every block is at its goal at the last step,
* ``crowded``: at the start a block lies within ``crowded_radius`` (7 cm) in x and y of the
  table goal of another block not at its goal (e.g. block 2 on the tower's base: the layouts
  the env's ``p_start_crowded`` draws), and ``success_crowded`` / ``success_clear``: the
  success share among those starts and among the others (``nan`` where there are none),

the mean number of blocks at their own goals at the last step (``placed``), and the mean
closest and final distance of the gripper to block 0 (metres)::

    E2=FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    python benchmarks/placement_by_block.py MODEL_ZIP --env $E2 --episodes 100 \\
        [--env-kwargs p_start_in_gripper:1.0 help_next_block:True] [--actor-pool-node 0]

``--actor-pool-node K`` is a diagnostic: the actor's attention pooling returns node K's
embedding instead of its weighted sum (as if the policy looked at block K alone, the others
still sending messages in the graph rounds), to tell a pooling that looks at the wrong block
from a network that cannot act on the right one.

The model zip is a pickle: only for models you trust.
"""

from __future__ import annotations

import argparse
from typing import Dict, List, Optional

import gymnasium as gym
import numpy as np
import torch

import sb3_blocks  # noqa: F401  (registers the envs)
from sb3_blocks.envs.construction import CROWDED_RADIUS
from sb3_blocks.envs.goals import BLOCK_SIZE, crowds_a_table_goal
from sb3_blocks.envs.ids import STEPS_PER_BLOCK
from sb3_blocks.envs.rewards import DISTANCE_THRESHOLD, split_goal
from sb3_blocks.evaluation.suite import load_model, policy_for
from sb3_blocks.training.config import parse_overrides

LIFTED = 0.025  # metres above the resting height
AWAY = 0.10  # metres from the gripper to a block, for ``hover``


def pool_on_node(pool: torch.nn.Module, node: int) -> None:
    """Make the attention pooling module ``pool`` return its value projection of node
    ``node`` alone (this instance only)."""
    if getattr(pool, "value", None) is None:
        raise SystemExit("--actor-pool-node needs the actor's attention pooling")

    def forward(h: torch.Tensor, mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        h = h.unsqueeze(0) if h.dim() == 3 else h  # (K, B, N, F)
        if not 0 <= node < h.shape[2]:
            raise SystemExit(f"--actor-pool-node {node}: the graph has {h.shape[2]} nodes")
        return pool.value(h[:, :, node])

    pool.forward = forward  # type: ignore[method-assign]


def placement(
    model_path: str,
    env_id: str,
    episodes: int,
    seed: int,
    env_kwargs: Dict,
    pool_node: Optional[int] = None,
    deterministic: bool = True,
) -> Dict[str, float]:
    """The shares and distances of the module docstring, over ``episodes`` episodes
    (``pool_node``: see ``--actor-pool-node``; ``deterministic`` False samples actions)."""
    torch.manual_seed(seed)
    env = gym.make(env_id, **env_kwargs)
    policy = policy_for(load_model(model_path), env.observation_space)
    if pool_node is not None:
        pool_on_node(policy.actor.features_extractor.gnn.pool, pool_node)
    rows: List[List[float]] = []
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        n = int(info.get("n_blocks", 0)) or split_goal(obs["desired_goal"])[0].shape[0]
        goals = split_goal(obs["desired_goal"])[0][:n]
        blocks = split_goal(obs["achieved_goal"])[0][:n]
        rest = env.unwrapped.height_offset
        start0 = float(np.linalg.norm(blocks[0] - goals[0]) < DISTANCE_THRESHOLD)
        misplaced = np.flatnonzero(np.linalg.norm(blocks - goals, axis=-1) >= DISTANCE_THRESHOLD)
        crowded = crowds_a_table_goal(goals, rest, blocks, range(n), misplaced.tolist(), CROWDED_RADIUS)
        ever0, lift0, closest, first = 0.0, 0.0, np.inf, -1
        alone0: List[bool] = []  # per step: block 0 alone at its goal
        away: List[bool] = []  # per step: the gripper more than AWAY from every other block
        done = False
        while not done:
            action, _ = policy.predict(obs, deterministic=deterministic)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            blocks, gripper = split_goal(obs["achieved_goal"])
            at_goal = np.linalg.norm(blocks[:n] - goals, axis=-1) < DISTANCE_THRESHOLD
            ever0 = max(ever0, float(at_goal[0]))
            lifted = np.flatnonzero(blocks[:n, 2] > rest + LIFTED)
            lift0 = max(lift0, float(0 in lifted))
            if first < 0 and lifted.size:
                first = int(lifted[np.argmax(blocks[lifted, 2])])
            closest = min(closest, float(np.linalg.norm(gripper - blocks[0])))
            alone0.append(bool(at_goal[0] and not at_goal[1:].any()))
            away.append(bool(n < 2 or np.linalg.norm(blocks[1:n] - gripper, axis=-1).min() > AWAY))
        window = STEPS_PER_BLOCK * (n - 1)
        stuck0 = float(n > 1 and len(alone0) >= window and all(alone0[-window:]))
        hover = float(stuck0 and all(away[-window:]))
        end1 = float(at_goal[1]) if n > 1 else 0.0
        final = float(np.linalg.norm(gripper - blocks[0]))
        # block i within half the threshold of goal j: the goals of a tower are one threshold apart
        near = np.linalg.norm(blocks[:n, None] - goals[None], axis=-1) < DISTANCE_THRESHOLD / 2
        swapped = float((near & ~np.eye(n, dtype=bool)).any())
        held_by_block = np.asarray(info["held"], dtype=float).reshape(-1)[:n]
        held = float(np.any(held_by_block > 0))
        success = float(info["is_success"])
        grasped = int(np.argmax(held_by_block))  # the held block, where one is held
        held_at_goal = held * (1.0 - success) * float(at_goal[grasped])
        centred = float(np.linalg.norm(blocks[grasped, :2] - goals[grasped, :2]) < BLOCK_SIZE / 2)
        rows.append(
            [start0, ever0, float(at_goal[0]), end1, lift0, float(first == 0), swapped, float(at_goal.sum())]
            + [closest, final, held, held * (1.0 - success), held_at_goal, held_at_goal * centred]
            + [stuck0, hover, success, float(crowded)]
        )
    names = ["start0", "ever0", "end0", "end1", "lift0", "first0", "swapped", "placed"]
    names += ["closest_gripper_to_block0", "final_gripper_to_block0", "held_end", "failed_held"]
    names += ["held_at_goal", "held_centred", "stuck0", "hover"]
    table = np.asarray(rows)
    result = dict(zip(names + ["success", "crowded"], table.mean(axis=0).tolist()))
    for name, where in (("success_crowded", table[:, -1] == 1), ("success_clear", table[:, -1] == 0)):
        result[name] = float(table[where, -2].mean()) if where.any() else float("nan")
    return result


def main(argv: Optional[List[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="a model zip")
    parser.add_argument("--env", required=True, help="env id")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1000, help="reset seed of the first episode")
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE")
    parser.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    parser.add_argument("--actor-pool-node", type=int, default=None, metavar="K", help="diagnostic, see above")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    env_kwargs = parse_overrides(args.env_kwargs, "env kwarg")
    result = placement(
        args.model, args.env, args.episodes, args.seed, env_kwargs, args.actor_pool_node, not args.stochastic
    )
    print("  ".join(f"{key}={value:.2f}" for key, value in result.items()))


if __name__ == "__main__":
    main()
