"""Save the simulator states of a model's failed episodes, to train from them (``start_states``).

A policy that fails in some episodes fails in states of its own making: block 0 placed and
the next block against the tower, a block held above the tower, the gripper hovering.  Drawn
starts do not reproduce those states (BENCHMARKS.md, forty-first session).  This runs a model
(deterministic) on ``--episodes`` fresh episodes of an env (reset seeds ``--seed``,
``--seed + 1``, ...), and from every episode that does not end in success keeps the state
of every ``--every``-th step from the first step at which ``--after`` blocks are at their
goals (default 1: after the first block is placed) to the last step, and writes them to
``--output`` (:class:`sb3_blocks.envs.snapshots.StartStates`, atomically).  The env
options ``start_states: OUTPUT`` and ``p_start_from_states: p`` then start a share ``p`` of
training episodes from them::

    E3=FetchBlockConstruction_3Blocks_IncrementalReward_DictstateObs_42Rendersize_TrueStackonly_SingletowerCase-v1
    python benchmarks/failure_states.py MODEL_ZIP --env $E3 --env-kwargs max_blocks:3 \\
        --episodes 500 --seed 40000 --output failures.npz

It prints the episodes run, the failures, the failures with states kept and the states
written.  A failed episode in which fewer than ``--after`` blocks ever reach their goals
keeps no state.  The model zip is a pickle: only for models you trust.
"""

from __future__ import annotations

import argparse
from typing import Dict, List, Optional, Tuple

import gymnasium as gym
import numpy as np
import torch

import sb3_blocks  # noqa: F401  (registers the envs)
from sb3_blocks.envs.rewards import DISTANCE_THRESHOLD, split_goal
from sb3_blocks.envs.snapshots import StartStates
from sb3_blocks.evaluation.suite import load_model, policy_for
from sb3_blocks.training.config import parse_overrides


def failure_states(
    model_path: str,
    env_id: str,
    episodes: int,
    seed: int,
    env_kwargs: Dict,
    every: int = 10,
    after: int = 1,
) -> Tuple[Optional[StartStates], Dict[str, int]]:
    """The states of the failed episodes (``None`` when none is kept) and the counts printed
    by the script (``episodes``, ``failures``, ``failures_kept``, ``states``).

    :param model_path: a model zip
    :param env_id: the env to run (a registered id)
    :param episodes: number of episodes, reset seeds ``seed ..  seed + episodes - 1``
    :param seed: the first reset seed
    :param env_kwargs: keyword arguments of the env
    :param every: keep every ``every``-th step's state (``>= 1``)
    :param after: keep states from the first step with at least this many blocks at their
        goals (``>= 0``; 0 keeps them from the first step)
    """
    if every < 1:
        raise ValueError(f"--every must be >= 1, got {every}")
    if after < 0:
        raise ValueError(f"--after must be >= 0, got {after}")
    env = gym.make(env_id, **env_kwargs)
    base = env.unwrapped
    if not hasattr(base, "snapshot"):
        raise ValueError(f"{env_id} is not a FetchBlockConstruction env (it cannot save its states)")
    policy = policy_for(load_model(model_path), env.observation_space)
    kept: List[StartStates] = []
    failures = failures_kept = 0
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        n = int(info.get("n_blocks", 0)) or split_goal(obs["desired_goal"])[0].shape[0]
        episode: List[StartStates] = []
        first: Optional[int] = None
        step, done = 0, False
        while not done:
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            step += 1
            blocks, _ = split_goal(obs["achieved_goal"])
            goals, _ = split_goal(obs["desired_goal"])
            placed = int((np.linalg.norm(blocks[:n] - goals[:n], axis=-1) < DISTANCE_THRESHOLD).sum())
            if first is None and placed >= after:
                first = step
            if first is not None and (step - first) % every == 0:
                episode.append(base.snapshot(seed + k, step))
        if info["is_success"]:
            continue
        failures += 1
        if episode:
            failures_kept += 1
            kept.extend(episode)
    counts = {"episodes": episodes, "failures": failures, "failures_kept": failures_kept, "states": len(kept)}
    return (StartStates.concatenate(kept) if kept else None), counts


def main(argv: Optional[List[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="a model zip")
    parser.add_argument("--env", required=True, help="env id")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=40000, help="reset seed of the first episode")
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE")
    parser.add_argument("--every", type=int, default=10, help="keep every N-th step's state")
    parser.add_argument("--after", type=int, default=1, help="from the first step with this many blocks placed")
    parser.add_argument("--output", required=True, help="the .npz file to write")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    env_kwargs = parse_overrides(args.env_kwargs, "env kwarg")
    states, counts = failure_states(args.model, args.env, args.episodes, args.seed, env_kwargs, args.every, args.after)
    print("  ".join(f"{key}={value}" for key, value in counts.items()))
    if states is None:
        print(f"no state kept; {args.output} not written")
        return
    states.save(args.output)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
