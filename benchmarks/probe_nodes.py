"""Can a graph policy tell the blocks apart?  Node embeddings and pooling weights of its actor.

For each of ``--episodes`` fresh resets of ``--env`` this reads, at the first step, the node
embeddings that reach the actor's pooling and the pooling's softmax weights, and prints

* the relative distance between the embeddings of the nodes of one observation,
  ``max_ij |h_i - h_j| / mean_i |h_i|`` (0: every node carries the same vector, the pooling
  and the policy cannot tell the blocks apart);
* the pooling weight of the blocks that are not at their goals (``0.5`` for two blocks
  means no preference);
* the pooling weight of the blocks that can be placed next (free, with a goal on the table
  or on a placed block; block 0 at the standard start of a tower), where those are some but
  not all of the blocks.

Usage (BENCHMARKS.md, issue 13)::

    ENV=FetchBlockConstruction_2Blocks_IncrementalReward_DictstateObs_42Rendersize_FalseStackonly_SingletowerCase_Simple-v1
    OMP_NUM_THREADS=1 python benchmarks/probe_nodes.py --model models/first_stage/model.zip --env $ENV
"""

from __future__ import annotations

import argparse
import sys
from typing import List, Optional

import gymnasium as gym
import numpy as np
import torch

import sb3_blocks  # noqa: F401  (registers the environments)
from sb3_blocks.envs.goals import placeable_blocks
from sb3_blocks.evaluation import load_model, policy_for
from sb3_blocks.models.graph import BLOCK_DIM, GOAL_DIM, ROBOT_DIM


def probe(model_path: str, env_id: str, episodes: int, seed: int) -> dict:
    """Node spread and free-block pooling weight over ``episodes`` resets.

    :param model_path: a model zip or run folder
    :param env_id: a FetchBlockConstruction id with at least two blocks
    :param episodes: number of resets
    :param seed: seed of the first reset
    :return: ``{"spread": [...], "free_weight": [...], "next_weight": [...]}`` per reset
    """
    model = load_model(model_path)
    env = gym.make(env_id)
    policy = policy_for(model, env.observation_space)
    gnn = policy.actor.features_extractor.gnn
    if not hasattr(gnn, "pool") or getattr(gnn.pool, "gate", None) is None:
        raise SystemExit(f"{model_path}: the actor has no attention pooling to probe")
    seen: List[torch.Tensor] = []
    handle = gnn.pool.register_forward_pre_hook(lambda _m, args: seen.append(args[0].detach()))
    spread, free_weight, next_weight = [], [], []
    height_offset = env.unwrapped.height_offset
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        n = (obs["observation"].shape[0] - ROBOT_DIM) // BLOCK_DIM
        if n < 2:
            raise SystemExit(f"{env_id} has one block: nothing to tell apart")
        seen.clear()
        policy.predict(obs, deterministic=True)
        h = seen[-1].reshape(-1, n, seen[-1].shape[-1])[0]  # (N, F) of the one observation
        norms = h.norm(dim=-1).mean()
        spread.append(float(torch.cdist(h, h).max() / norms))
        with torch.no_grad():
            beta = torch.softmax(gnn.pool.gate(h.unsqueeze(0).unsqueeze(0))[0, 0, :, 0], dim=0).numpy()
        blocks = obs["observation"][ROBOT_DIM:].reshape(n, BLOCK_DIM)[:, :3]
        goals = obs["desired_goal"][:-GOAL_DIM].reshape(n, GOAL_DIM)
        free = np.linalg.norm(blocks - goals, axis=1) >= 0.05
        if free.any() and not free.all():
            free_weight.append(float(beta[free].sum()))
        placed = [i for i in range(n) if not free[i]]
        following = placeable_blocks(goals, height_offset, placed, [i for i in range(n) if free[i]])
        if 0 < len(following) < n:
            next_weight.append(float(beta[following].sum()))
    handle.remove()
    return {"spread": spread, "free_weight": free_weight, "next_weight": next_weight}


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True, help="model zip or run folder")
    p.add_argument("--env", required=True, help="env id with at least two blocks")
    p.add_argument("--episodes", type=int, default=20, help="resets to probe (default: 20)")
    p.add_argument("--seed", type=int, default=7000, help="seed of the first reset (default: 7000)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    result = probe(args.model, args.env, args.episodes, args.seed)
    spread = np.array(result["spread"])
    print(f"node spread max|h_i - h_j| / mean|h_i|: median {np.median(spread):.3g}, max {spread.max():.3g}")
    if result["free_weight"]:
        w = np.array(result["free_weight"])
        print(
            f"pooling weight of the blocks not at their goals: mean {w.mean():.3f} "
            f"(min {w.min():.3f}, max {w.max():.3f})"
        )
    if result["next_weight"]:
        w = np.array(result["next_weight"])
        print(
            f"pooling weight of the blocks that can be placed next: mean {w.mean():.3f} "
            f"(min {w.min():.3f}, max {w.max():.3f}, {len(w)} resets)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
